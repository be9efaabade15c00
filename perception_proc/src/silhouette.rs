//! Which cells of a sampled frame region are the object: the grid the outline cues
//! ([`crate::cues`]) read handle openings and mirror axes from, and the simulator draws
//! its ground truth into.

/// Which cells of a sampled region belong to the object (row-major, `width` x `height`).
#[derive(Debug, Clone, PartialEq)]
pub struct Silhouette {
    /// Cells per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Whether each cell is the object.
    pub object: Vec<bool>,
}
