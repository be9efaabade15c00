//! The font the plots' text is drawn with: DejaVu Sans from the system, or from the Debian
//! package `fonts-dejavu-core` fetched into the cache on first use (the way the simulator
//! fetches its clip-art). Nothing fetched is committed.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Debian package holding the font.
pub const FONT_PACKAGE: &str = "fonts-dejavu-core";
/// The font file below the package's (or the system's) root.
const FONT_FILE: &str = "usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// Why no font could be had.
#[derive(Debug, thiserror::Error)]
pub enum FontError {
    /// No cache folder.
    #[error("font: {0}")]
    Cache(#[from] sim::cache::CacheError),
    /// A step of the fetch failed.
    #[error(
        "font: {step} failed: {detail}\n  fix: install `{FONT_PACKAGE}` (apt-get install \
         {FONT_PACKAGE}), or make the Debian registry reachable so it can be fetched into \
         the cache"
    )]
    Fetch {
        /// The step.
        step: String,
        /// What went wrong.
        detail: String,
    },
}

/// The font file's bytes, leaked once: the plotting library keeps fonts for the process's life.
pub fn load() -> Result<&'static [u8], FontError> {
    let path = locate()?;
    let bytes = fs::read(&path).map_err(|e| FontError::Fetch {
        step: format!("reading {}", path.display()),
        detail: e.to_string(),
    })?;
    Ok(Box::leak(bytes.into_boxed_slice()))
}

fn locate() -> Result<PathBuf, FontError> {
    let system = Path::new("/").join(FONT_FILE);
    if system.is_file() {
        return Ok(system);
    }
    let root = sim::cache::cache_root()?;
    let done = root.join("fonts-dejavu");
    let cached = done.join(FONT_FILE);
    if cached.is_file() {
        return Ok(cached);
    }
    fetch_into(&root, &done)?;
    Ok(cached)
}

fn fetch_into(root: &Path, done: &Path) -> Result<(), FontError> {
    let work = root.join(format!("fonts-dejavu.partial-{}", std::process::id()));
    let _ = fs::remove_dir_all(&work);
    fs::create_dir_all(&work).map_err(|e| fetch_err("creating the work folder", e))?;
    eprintln!("supervisor: fetching `{FONT_PACKAGE}` (about 1 MB) for the plots' text ...");
    let result = (|| {
        run(Command::new("apt-get")
            .arg("download")
            .arg(FONT_PACKAGE)
            .current_dir(&work))?;
        let deb = fs::read_dir(&work)
            .map_err(|e| fetch_err("listing the work folder", e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .find(|p| p.extension().is_some_and(|x| x == "deb"))
            .ok_or_else(|| fetch_err("apt-get download", "no .deb file appeared"))?;
        let tree = work.join("tree");
        run(Command::new("dpkg").arg("-x").arg(&deb).arg(&tree))?;
        if !tree.join(FONT_FILE).is_file() {
            return Err(fetch_err(
                "dpkg -x",
                format!("the package has no {FONT_FILE}"),
            ));
        }
        // Renamed into place: a folder that exists is whole. A concurrent fetch that won
        // the race is as good as ours.
        match fs::rename(&tree, done) {
            Ok(()) => Ok(()),
            Err(_) if done.join(FONT_FILE).is_file() => Ok(()),
            Err(e) => Err(fetch_err("moving the font into the cache", e)),
        }
    })();
    let _ = fs::remove_dir_all(&work);
    result
}

fn run(cmd: &mut Command) -> Result<(), FontError> {
    let step = format!("{cmd:?}");
    let out = cmd.output().map_err(|e| fetch_err(&step, e))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(fetch_err(
            &step,
            String::from_utf8_lossy(&out.stderr).trim(),
        ))
    }
}

fn fetch_err(step: &str, detail: impl std::fmt::Display) -> FontError {
    FontError::Fetch {
        step: step.to_string(),
        detail: detail.to_string(),
    }
}
