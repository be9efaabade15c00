//! Keeping tests' DDS traffic on this machine: a test reruns itself inside a network
//! namespace of its own that holds only `lo` (multicast switched on), so no packet of it can
//! leave through another interface, whatever the DDS library does. Needs root (as here and
//! in CI) and `unshare`/`ip` (util-linux, iproute2); without them the test runs where it is,
//! on [`crate::Network::Loopback`] (unicast discovery to 127.0.0.1, multicast only on `lo`).

use std::process::Command;

/// Set inside the namespace, so the rerun runs the test's body.
const INSIDE: &str = "DINOBOT_PRIVATE_NETWORK";

/// Whether this process runs inside the private namespace [`isolate`] made.
pub fn inside() -> bool {
    std::env::var_os(INSIDE).is_some()
}

/// Reruns the test `name` (its full path, `module::test`) of this test binary inside a private
/// network namespace and asserts that it passed there: returns `true`, and the caller returns.
/// Returns `false` when the caller should run the body itself: it is the rerun, or no
/// namespace can be made here (said on stderr).
pub fn isolate(name: &str) -> bool {
    if inside() {
        return false;
    }
    if !may_unshare() {
        eprintln!(
            "no private network namespace here (needs root and unshare): {name} runs on the loopback-only config"
        );
        return false;
    }
    let exe = std::env::current_exe().expect("the test binary's path");
    let out = Command::new("unshare")
        .args(["--net", "--", "sh", "-c"])
        .arg("ip link set lo up && ip link set lo multicast on && exec \"$0\" --exact \"$1\" --nocapture --test-threads=1")
        .arg(exe)
        .arg(name)
        .env(INSIDE, "1")
        .output()
        .expect("running unshare");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("{text}");
    assert!(
        out.status.success(),
        "{name} failed inside its private network namespace"
    );
    assert!(
        text.contains("1 passed"),
        "{name} was not found by the rerun: {text}"
    );
    true
}

fn may_unshare() -> bool {
    Command::new("unshare")
        .args(["--net", "true"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}
