//! The Python side: the reference environment, created under the asset cache on first use,
//! and one run of the reference script.

use super::frames::write_file;
use super::{PYTHON_ENV, ROUNDS, SCRIPT, requirements};
use crate::bench::perception::BenchError;
use perception_proc::fetch;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The reference environment's interpreter, created under the asset cache on first use
/// (`python3 -m venv`, then `pip install` of [`requirements`]); a marker file records what
/// was installed, so a changed pin reinstalls.
pub fn ensure_python() -> Result<PathBuf, BenchError> {
    let dir = fetch::cache_dir().join("python").join("venv");
    let python = dir.join("bin").join("python");
    let marker = dir.join("dinobot-requirements.txt");
    let wanted = requirements().join("\n");
    if python.is_file() && std::fs::read_to_string(&marker).is_ok_and(|m| m.trim() == wanted) {
        return Ok(python);
    }
    let base = std::env::var(PYTHON_ENV).unwrap_or_else(|_| "python3".into());
    eprintln!(
        "setting up the Python reference environment in {} (first use: {} -m venv, pip install {}) ...",
        dir.display(),
        base,
        requirements().join(" ")
    );
    if dir.exists() {
        // A half-made environment (no marker) is made again, not patched.
        std::fs::remove_dir_all(&dir).map_err(|source| BenchError::Write {
            path: dir.clone(),
            source,
        })?;
    }
    let venv = Command::new(&base).arg("-m").arg("venv").arg(&dir).output();
    check_command(venv, &format!("`{base} -m venv {}`", dir.display()), || {
        format!(
            "install python3 with its venv module (Debian: python3-venv) or point ${PYTHON_ENV} at one"
        )
    })?;
    let pip = Command::new(&python)
        .args(["-m", "pip", "install", "--disable-pip-version-check", "-q"])
        .args(requirements())
        .status();
    let ok = pip.as_ref().is_ok_and(|s| s.success());
    if !ok {
        return Err(BenchError::Python(format!(
            "pip install {} into {} failed ({}). Fix: check that PyPI is reachable (pip's own \
             message is above), then run the bench again",
            requirements().join(" "),
            dir.display(),
            match pip {
                Ok(s) => s.to_string(),
                Err(e) => e.to_string(),
            }
        )));
    }
    write_file(&marker, wanted.as_bytes())?;
    eprintln!("Python reference environment ready");
    Ok(python)
}

fn check_command(
    out: std::io::Result<std::process::Output>,
    what: &str,
    fix: impl FnOnce() -> String,
) -> Result<(), BenchError> {
    match out {
        Ok(o) if o.status.success() => Ok(()),
        Ok(o) => Err(BenchError::Python(format!(
            "{what} failed ({}): {}. Fix: {}",
            o.status,
            String::from_utf8_lossy(&o.stderr).trim(),
            fix()
        ))),
        Err(e) => Err(BenchError::Python(format!(
            "{what} could not start: {e}. Fix: {}",
            fix()
        ))),
    }
}

/// Runs the reference on `frames`, calling `between(r)` before each of its [`ROUNDS`]
/// shares (after its warm-up), and returns its JSON report.
pub(super) fn run_python(
    python: &Path,
    frames: &Path,
    out: &Path,
    mut between: impl FnMut(usize),
) -> Result<Value, BenchError> {
    use std::io::{BufRead, BufReader, Write};
    let script = Path::new(SCRIPT);
    if !script.is_file() {
        return Err(BenchError::Python(format!(
            "the reference script `{}` is missing: run the bench from a checkout of the repository",
            script.display()
        )));
    }
    let what = format!("`{} {}`", python.display(), script.display());
    let mut child = Command::new(python)
        .arg(script)
        .arg(frames)
        .arg(out)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| BenchError::Python(format!("cannot start {what}: {e}")))?;
    let mut stdin = child.stdin.take().expect("stdin is piped");
    let mut lines = BufReader::new(child.stdout.take().expect("stdout is piped")).lines();
    let mut expect = |word: &str| -> Result<(), BenchError> {
        match lines.next() {
            Some(Ok(line)) if line.trim() == word => Ok(()),
            other => Err(BenchError::Python(format!(
                "{what} said {other:?} where `{word}` was expected; its message is above"
            ))),
        }
    };
    let mut rounds = || -> Result<(), BenchError> {
        expect("ready")?;
        for r in 0..ROUNDS {
            between(r);
            writeln!(stdin, "go")
                .and_then(|()| stdin.flush())
                .map_err(|e| BenchError::Python(format!("{what} stopped reading: {e}")))?;
            expect("done")?;
        }
        Ok(())
    };
    let outcome = rounds();
    if outcome.is_err() {
        // It failed or hangs: do not wait on it.
        let _ = child.kill();
    }
    let status = child.wait();
    outcome?;
    match status {
        Ok(s) if s.success() => {}
        Ok(s) => {
            return Err(BenchError::Python(format!(
                "{what} failed ({s}); its message is above"
            )));
        }
        Err(e) => return Err(BenchError::Python(format!("waiting for {what}: {e}"))),
    }
    let text = std::fs::read_to_string(out).map_err(|e| {
        BenchError::Python(format!(
            "reading the reference's output {}: {e}",
            out.display()
        ))
    })?;
    serde_json::from_str(&text).map_err(|e| {
        BenchError::Python(format!(
            "the reference's output {} is not JSON: {e}",
            out.display()
        ))
    })
}
