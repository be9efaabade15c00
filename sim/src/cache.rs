//! The clip-art package, fetched into the download cache on first use (see `node::cache`).

use node::cache::DebianPackage;
pub use node::cache::{CacheError, cache_dir};
use std::path::{Path, PathBuf};

/// Debian package holding the clip-art images.
pub const CLIPART_PACKAGE: &str = "openclipart-png";
/// Where the package keeps its PNGs, below the extraction root.
const CLIPART_PNG_DIR: &str = "usr/share/openclipart/png";
/// Prefix of image paths that name clip-art (`openclipart:food/fruit/an_apple_01.png`).
pub const CLIPART_PREFIX: &str = "openclipart:";

/// The folder of clip-art category folders (`food/`, `tools/`, ...), fetching the package on
/// first use.
pub fn clipart_dir() -> Result<PathBuf, CacheError> {
    // The package installed system-wide serves as well as our own copy.
    let system = Path::new("/").join(CLIPART_PNG_DIR);
    if system.is_dir() {
        return Ok(system);
    }
    let root = DebianPackage {
        package: CLIPART_PACKAGE,
        folder: "openclipart",
        needs: CLIPART_PNG_DIR,
        size: "about 130 MB",
        who: "camera_proc",
    }
    .ensure()?;
    Ok(root.join(CLIPART_PNG_DIR))
}

/// Resolves `openclipart:<category>/<file>.png` to a file in the cache.
pub fn resolve_clipart(name: &str) -> Result<PathBuf, CacheError> {
    Ok(clipart_dir()?.join(name.trim_start_matches('/')))
}
