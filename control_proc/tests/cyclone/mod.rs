//! The independent peer's environment: Eclipse Cyclone DDS's Python binding (PyPI
//! `cyclonedds`, whose wheel bundles the C library), installed into a venv under the asset
//! cache on first use, as the model is fetched; and the Cyclone configuration that keeps
//! it on loopback.

use std::path::PathBuf;
use std::process::Command;

/// What is installed; a changed pin makes the environment again.
pub const REQUIREMENT: &str = "cyclonedds==11.0.1";

/// Cyclone on 127.0.0.1 only, multicast there, and unicast discovery to this host's
/// participants as well (RustDDS's well-known ports): nothing leaves through another
/// interface, with or without multicast on `lo`.
pub const LOOPBACK_CONFIG: &str = "<CycloneDDS><Domain><General><Interfaces>\
    <NetworkInterface address=\"127.0.0.1\" multicast=\"true\"/></Interfaces>\
    <AllowMulticast>true</AllowMulticast></General><Discovery>\
    <ParticipantIndex>auto</ParticipantIndex><Peers><Peer address=\"127.0.0.1\"/></Peers>\
    </Discovery></Domain></CycloneDDS>";

/// The peer script beside this file (found from any crate of the workspace: the `tests`
/// crate includes this module too).
pub fn script(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../control_proc/tests/cyclone")
        .join(name)
}

/// The environment's interpreter, made on first use (`python3 -m venv`, `pip install
/// cyclonedds`); panics with what to fix when that fails.
pub fn ensure_python() -> PathBuf {
    let dir = node::cache::cache_dir().join("python").join("cyclonedds");
    let python = dir.join("bin").join("python");
    let marker = dir.join("dinobot-requirements.txt");
    if python.is_file() && std::fs::read_to_string(&marker).is_ok_and(|m| m.trim() == REQUIREMENT) {
        return python;
    }
    eprintln!(
        "setting up the Cyclone DDS peer's Python environment in {} (first use: python3 -m \
         venv, pip install {REQUIREMENT}, about 10 MB) ...",
        dir.display()
    );
    if dir.exists() {
        // A half-made environment (no marker) is made again, not patched.
        std::fs::remove_dir_all(&dir).unwrap();
    }
    let venv = Command::new("python3")
        .arg("-m")
        .arg("venv")
        .arg(&dir)
        .status();
    assert!(
        venv.is_ok_and(|s| s.success()),
        "python3 -m venv {} failed. Fix: install python3 with its venv module (Debian: \
         python3-venv)",
        dir.display()
    );
    let pip = Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "--disable-pip-version-check",
            "-q",
            REQUIREMENT,
        ])
        .status();
    assert!(
        pip.is_ok_and(|s| s.success()),
        "pip install {REQUIREMENT} into {} failed. Fix: make PyPI reachable (pip's message is \
         above) and run the test again",
        dir.display()
    );
    std::fs::write(&marker, REQUIREMENT).unwrap();
    eprintln!("Cyclone DDS peer environment ready");
    python
}

/// The Cyclone arm peer (`arm_peer.py` with `args`) started on `python`, on loopback, with a
/// thread collecting the lines it prints (joined after the peer ends).
pub fn spawn_arm_peer(
    python: &std::path::Path,
    args: &[String],
) -> (std::process::Child, std::thread::JoinHandle<Vec<String>>) {
    use std::io::{BufRead, BufReader};
    let mut peer = Command::new(python)
        .arg(script("arm_peer.py"))
        .args(args)
        .env("CYCLONEDDS_URI", LOOPBACK_CONFIG)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("starting the Cyclone DDS arm peer");
    let stdout = peer.stdout.take().expect("piped");
    let lines = std::thread::spawn(move || {
        BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
            .collect::<Vec<_>>()
    });
    (peer, lines)
}
