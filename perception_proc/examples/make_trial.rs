//! Writes a rendered bottleneck/live pair as two demo-style folders, for `visualize`.
//! Usage: make_trial OUT_DIR [dx dy yaw_deg] [same|class]
use evaluation::scenario::{self, Motion};
use std::path::PathBuf;

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let out = PathBuf::from(a.get(1).cloned().unwrap_or_else(|| "trial".into()));
    let f = |i: usize, d: f64| a.get(i).and_then(|s| s.parse().ok()).unwrap_or(d);
    let motion = Motion {
        dx: f(2, 0.05),
        dy: f(3, -0.03),
        yaw_deg: f(4, 20.0),
    };
    let (_, first, other, w) = scenario::OBJECTS[0];
    let live = if a.get(5).map(String::as_str) == Some("class") {
        other
    } else {
        first
    };
    let t = scenario::trial(first, live, w, (0.0, 0.0, 0.0), motion)?;
    for (name, img) in [("bottleneck", &t.bottleneck), ("live", &t.live)] {
        let dir = out.join(name);
        std::fs::create_dir_all(&dir)?;
        shm_types::save_rgbd(&dir, "bottleneck", img)?;
    }
    println!("truth camera_delta: {:?}", t.truth);
    Ok(())
}
