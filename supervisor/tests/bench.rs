//! `supervisor bench transport` end to end: two real processes, both transports, and a JSON
//! report whose figures are finite and positive.

use std::process::{Command, Stdio};

fn number(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut at = v;
    for key in path {
        at = &at[*key];
    }
    at.as_f64()
        .unwrap_or_else(|| panic!("{} is not a number in {v:#}", path.join(".")))
}

#[test]
fn transport_bench_writes_finite_positive_figures() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("transport.json");
    let child = Command::new(env!("CARGO_BIN_EXE_supervisor"))
        .args(["bench", "transport", "--frames", "30", "--json"])
        .arg(&json)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "bench failed: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("ZERO-COPY") && stdout.contains("ratio"),
        "{stdout}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["frames"], 30);
    assert_eq!(
        (v["width"].as_u64(), v["height"].as_u64()),
        (Some(640), Some(480))
    );
    for key in ["latency_ratio_median", "latency_ratio_median_flat_out"] {
        let r = number(&v, &[key]);
        assert!(r.is_finite() && r > 0.0, "{key} = {r}");
    }
    for case in ["paced", "flat_out"] {
        for side in ["zero_copy", "socket"] {
            for figure in [
                &["latency", "median_us"][..],
                &["latency", "p99_us"],
                &["read_latency", "median_us"],
                &["throughput_fps"],
            ] {
                let path: Vec<&str> = [case, side].iter().chain(figure).copied().collect();
                let x = number(&v, &path);
                assert!(x.is_finite() && x > 0.0, "{} = {x}", path.join("."));
            }
            let received = number(&v, &[case, side, "received"]);
            assert!(
                (1.0..=30.0).contains(&received),
                "{case}.{side}.received = {received}"
            );
        }
        // The socket applies back-pressure: it never drops a frame.
        assert_eq!(number(&v, &[case, "socket", "dropped"]), 0.0);
    }
    // The paced runs are at 30 Hz: about a second each, so throughput near 30 fps.
    let fps = number(&v, &["paced", "socket", "throughput_fps"]);
    assert!(
        (20.0..40.0).contains(&fps),
        "paced socket throughput {fps} fps"
    );
    // Nothing of the private namespace is left in shared memory.
    let left: Vec<String> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&format!("iox2_bench_{pid}_")))
        .collect();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}

#[test]
fn bad_arguments_are_clear_errors() {
    let out = Command::new(env!("CARGO_BIN_EXE_supervisor"))
        .args(["bench", "transport", "--frames", "1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--frames 1"), "{err}");
}
