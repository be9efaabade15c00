//! The font the plots' text is drawn with: DejaVu Sans from the system, or from the Debian
//! package `fonts-dejavu-core` fetched into the cache on first use (the way the simulator
//! fetches its clip-art). Nothing fetched is committed.

use std::fs;
use std::path::{Path, PathBuf};

/// Debian package holding the font.
pub const FONT_PACKAGE: &str = "fonts-dejavu-core";
/// The font file below the package's (or the system's) root.
const FONT_FILE: &str = "usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// Why no font could be had.
#[derive(Debug, thiserror::Error)]
pub enum FontError {
    /// Fetching or reading it failed.
    #[error("font: {0}")]
    Cache(#[from] node::cache::CacheError),
}

/// The font file's bytes, leaked once: the plotting library keeps fonts for the process's life.
pub fn load() -> Result<&'static [u8], FontError> {
    let path = locate()?;
    let bytes = fs::read(&path).map_err(node::cache::io_err("cannot read", &path))?;
    Ok(Box::leak(bytes.into_boxed_slice()))
}

fn locate() -> Result<PathBuf, FontError> {
    let system = Path::new("/").join(FONT_FILE);
    if system.is_file() {
        return Ok(system);
    }
    let root = node::cache::DebianPackage {
        package: FONT_PACKAGE,
        folder: "fonts-dejavu",
        needs: FONT_FILE,
        size: "about 1 MB",
        who: "supervisor (the plots' text)",
    }
    .ensure()?;
    Ok(root.join(FONT_FILE))
}
