//! The bench object file: which clip-art objects the tabletop protocol uses, their class and
//! whether each is a training object (demonstrated) or an unseen test object.

use super::TabletopError;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Training objects are demonstrated; unseen ones are only tested.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Gets demonstrations.
    Train,
    /// Tested only: another object of a class that has training objects.
    Unseen,
}

/// One object of the bench.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BenchObject {
    /// Class name ("apple"); retrieval is right when the retrieved demo has this class.
    pub class: String,
    /// Image: `openclipart:<category>/<file>.png` or a path relative to the bench file.
    pub image: String,
    /// Width of the image on the table, metres.
    pub width: f64,
    /// Height of the card's top face above the table, metres.
    pub height: f64,
    /// `train` or `unseen`.
    pub role: Role,
    /// Which way the drawn object's own up points, degrees counter-clockwise from the
    /// image's up (a pear drawn leaning left: positive); 0 for an upright drawing. With the
    /// footprint's centroid it defines the object's frame, the ground truth (`frame`).
    #[serde(default)]
    pub upright_deg: f64,
}

impl BenchObject {
    /// A short name for tables: the image's file stem.
    pub fn name(&self) -> String {
        let file = self.image.rsplit(['/', ':']).next().unwrap_or(&self.image);
        file.trim_end_matches(".png").to_string()
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BenchFile {
    object: Vec<BenchObject>,
}

/// The objects of a bench file, with relative image paths made absolute.
#[derive(Debug, Clone)]
pub struct BenchObjects {
    /// The file they came from.
    pub path: PathBuf,
    /// In file order.
    pub objects: Vec<BenchObject>,
}

impl BenchObjects {
    /// Reads and checks a bench file.
    pub fn load(path: &Path) -> Result<Self, TabletopError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            TabletopError::Invalid(format!(
                "reading the bench object file {}: {e}",
                path.display()
            ))
        })?;
        Self::parse(&text, path)
    }

    /// Parses bench file text as if it were the file at `path`.
    pub fn parse(text: &str, path: &Path) -> Result<Self, TabletopError> {
        let bad = |m: String| TabletopError::Invalid(format!("{}: {m}", path.display()));
        let file: BenchFile = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let mut objects = file.object;
        for (i, o) in objects.iter_mut().enumerate() {
            let sane = |v: f64, lo: f64, hi: f64| v.is_finite() && v > lo && v <= hi;
            if !sane(o.width, 0.0, 0.3) {
                return Err(bad(format!(
                    "object[{i}].width must be in (0, 0.3] m, got {}",
                    o.width
                )));
            }
            if !sane(o.height, 0.0, 0.2) {
                return Err(bad(format!(
                    "object[{i}].height must be in (0, 0.2] m, got {}",
                    o.height
                )));
            }
            if !(o.upright_deg.is_finite() && o.upright_deg.abs() <= 180.0) {
                return Err(bad(format!(
                    "object[{i}].upright_deg must be in [-180, 180] degrees, got {}",
                    o.upright_deg
                )));
            }
            if o.class.trim().is_empty() {
                return Err(bad(format!("object[{i}].class is empty")));
            }
            if !o.image.starts_with("openclipart:") && Path::new(&o.image).is_relative() {
                o.image = dir.join(&o.image).to_string_lossy().into_owned();
            }
        }
        let train: Vec<&BenchObject> = objects.iter().filter(|o| o.role == Role::Train).collect();
        if train.is_empty() {
            return Err(bad(
                "no object has role = \"train\"; DINOBot needs a demonstration".into(),
            ));
        }
        for o in objects.iter().filter(|o| o.role == Role::Unseen) {
            if !train.iter().any(|t| t.class == o.class) {
                return Err(bad(format!(
                    "unseen object {} has class `{}`, which no training object has",
                    o.image, o.class
                )));
            }
        }
        Ok(Self {
            path: path.to_path_buf(),
            objects,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_rejects_with_reasons() {
        let ok = r#"
[[object]]
class = "apple"
image = "openclipart:food/fruit/apple.png"
width = 0.12
height = 0.03
role = "train"
[[object]]
class = "apple"
image = "mine.png"
width = 0.1
height = 0.03
role = "unseen"
"#;
        let b = BenchObjects::parse(ok, Path::new("/x/bench.toml")).unwrap();
        assert_eq!(b.objects.len(), 2);
        assert_eq!(b.objects[1].image, "/x/mine.png");
        assert_eq!(b.objects[0].name(), "apple");
        let orphan = ok.replacen(
            "class = \"apple\"\nimage = \"mine",
            "class = \"pear\"\nimage = \"mine",
            1,
        );
        let e = BenchObjects::parse(&orphan, Path::new("b.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("class `pear`"), "{e}");
        let wide = ok.replacen("0.12", "2.0", 1);
        let e = BenchObjects::parse(&wide, Path::new("b.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("object[0].width"), "{e}");
        let e = BenchObjects::parse("[[object]]\nclass = 1", Path::new("b.toml")).unwrap_err();
        assert!(e.to_string().contains("b.toml"));
    }
}
