//! One process's table of `dinobot.toml`, and the one error type every config reader returns.
//!
//! Each process owns one top-level table (`[camera]`, `[perception]`, `[control]`) and reads
//! it strictly: its struct carries `#[serde(deny_unknown_fields)]`, so a typo is an error that
//! names the key and quotes the line, never a silent default. The other tables belong to the
//! other processes and are skipped unread.
//!
//! ```
//! #[derive(serde::Deserialize, Default, Debug)]
//! #[serde(deny_unknown_fields, default)]
//! struct Camera { rate_hz: f64 }
//!
//! let path = std::path::Path::new("dinobot.toml");
//! let cam: Camera = node::config::table(path, "[camera]\nrate_hz = 30.0\n[other]\nx = 1\n", "camera")
//!     .unwrap()
//!     .unwrap_or_default();
//! assert_eq!(cam.rate_hz, 30.0);
//! let err = node::config::table::<Camera>(path, "[camera]\nrate = 30.0\n", "camera").unwrap_err();
//! assert!(err.to_string().contains("rate"), "{err}");
//! ```

use serde::de::{DeserializeOwned, DeserializeSeed, IgnoredAny, MapAccess, Visitor};
use std::marker::PhantomData;
use std::path::{Path, PathBuf};

/// Why a config file was rejected. Every message starts with the file; a key error names the
/// key as written in the file (dotted: `camera.rate_hz`).
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config `{path}`: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Malformed TOML, an unknown key or a value of the wrong type.
    #[error("config `{path}`: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// toml's message: it names the key and quotes the line.
        message: String,
    },
    /// A key's value is out of range, or a needed key is missing.
    #[error("config `{path}`: `{key}` {problem}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The dotted key, e.g. `perception.input_size`.
        key: String,
        /// What is wrong and how to fix it.
        problem: String,
    },
    /// A rule between several keys or tables is broken (the process graph, two processes'
    /// settings that must agree); the message names the keys.
    #[error("config `{path}`: {message}")]
    Rule {
        /// The file.
        path: PathBuf,
        /// Which keys disagree and how to fix it.
        message: String,
    },
}

impl ConfigError {
    /// `Invalid` for `key` of the file at `path`.
    pub fn invalid(path: &Path, key: impl Into<String>, problem: impl Into<String>) -> Self {
        Self::Invalid {
            path: path.to_path_buf(),
            key: key.into(),
            problem: problem.into(),
        }
    }

    /// `Rule` for the file at `path`.
    pub fn rule(path: &Path, message: impl Into<String>) -> Self {
        Self::Rule {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }

    /// `Parse` from toml's error.
    pub fn parse(path: &Path, error: impl std::fmt::Display) -> Self {
        Self::Parse {
            path: path.to_path_buf(),
            message: error.to_string(),
        }
    }
}

/// The file's text.
pub fn read(path: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// The whole document as `T` (a file with one meaning, such as a scene file).
pub fn parse<T: DeserializeOwned>(path: &Path, text: &str) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e| ConfigError::parse(path, e))
}

/// The top-level table `name` of the document `text` (read from `path`) as `T`, `None` when
/// the document has no such table. Parsed from the text, not from a sub-table, so toml's
/// error quotes the offending line and key.
pub fn table<T: DeserializeOwned>(
    path: &Path,
    text: &str,
    name: &str,
) -> Result<Option<T>, ConfigError> {
    let doc = toml::Deserializer::parse(text).map_err(|e| ConfigError::parse(path, e))?;
    Section {
        name,
        _t: PhantomData,
    }
    .deserialize(doc)
    .map_err(|e| ConfigError::parse(path, e))
}

/// [`table`] of the file at `path`.
pub fn load_table<T: DeserializeOwned>(path: &Path, name: &str) -> Result<Option<T>, ConfigError> {
    table(path, &read(path)?, name)
}

/// Picks one top-level key of a document and skips the others.
struct Section<'a, T> {
    name: &'a str,
    _t: PhantomData<T>,
}

impl<'de, T: DeserializeOwned> DeserializeSeed<'de> for Section<'_, T> {
    type Value = Option<T>;

    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<Option<T>, D::Error> {
        d.deserialize_map(self)
    }
}

impl<'de, T: DeserializeOwned> Visitor<'de> for Section<'_, T> {
    type Value = Option<T>;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(
            f,
            "a TOML document with an optional `[{}]` table",
            self.name
        )
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Option<T>, A::Error> {
        let mut found = None;
        while let Some(key) = map.next_key::<String>()? {
            if key == self.name {
                found = Some(map.next_value::<T>()?);
            } else {
                map.next_value::<IgnoredAny>()?;
            }
        }
        Ok(found)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Deserialize, Debug, Default, PartialEq)]
    #[serde(deny_unknown_fields, default)]
    struct T {
        rate_hz: f64,
        name: String,
    }

    #[test]
    fn a_table_is_read_and_the_others_are_skipped() {
        let p = Path::new("/etc/d.toml");
        let text = "[a]\nx = [1, 2]\n[t]\nrate_hz = 5.0\n[[process]]\nname = \"x\"\n";
        let t: T = table(p, text, "t").unwrap().unwrap();
        assert_eq!(t.rate_hz, 5.0);
        assert_eq!(table::<T>(p, "[a]\nx = 1\n", "t").unwrap(), None);
    }

    #[test]
    fn errors_name_the_file_and_the_key_and_quote_the_line() {
        let p = Path::new("/etc/d.toml");
        let e = table::<T>(p, "[t]\nrate_hz = \"fast\"\n", "t")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("/etc/d.toml") && e.contains("rate_hz") && e.contains("\"fast\""),
            "{e}"
        );
        let e = table::<T>(p, "[t]\nrat_hz = 1.0\n", "t")
            .unwrap_err()
            .to_string();
        assert!(e.contains("rat_hz"), "{e}");
        let e = ConfigError::invalid(p, "t.rate_hz", "must be positive").to_string();
        assert_eq!(e, "config `/etc/d.toml`: `t.rate_hz` must be positive");
        let e = read(Path::new("/nonexistent/d.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("cannot read config `/nonexistent/d.toml`"),
            "{e}"
        );
    }
}
