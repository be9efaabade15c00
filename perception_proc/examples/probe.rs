use perception_proc::align::AlignConfig;
use perception_proc::model::DinoOptions;
use perception_proc::pipeline::{Perception, view_of};
use perception_proc::scenario::{self, Motion};

fn main() -> anyhow::Result<()> {
    let size: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(224);
    let mut p = Perception::new(
        DinoOptions {
            input_size: size,
            ..Default::default()
        },
        toml::from_str::<AlignConfig>(&std::env::var("PROBE_CFG").unwrap_or_default())?,
    )?;
    let motions = [
        (0.05, 0.0, 0.0),
        (0.0, -0.06, 20.0),
        (0.08, 0.05, -40.0),
        (-0.03, 0.02, 10.0),
        (0.0, 0.0, 30.0),
    ];
    let mut errs = Vec::new();
    let mut fails = 0;
    for (class, a, b, w) in scenario::OBJECTS {
        for live in [a, b] {
            for &(dx, dy, yaw) in &motions {
                let t = scenario::trial(
                    a,
                    live,
                    *w,
                    (0.0, 0.0, 0.0),
                    Motion {
                        dx,
                        dy,
                        yaw_deg: yaw,
                    },
                )?;
                let bn = p.bottleneck_from_image(t.bottleneck.clone())?;
                let out = p.step(
                    Some(&bn),
                    &view_of(&t.live),
                    t.live.world_from_camera.as_ref(),
                );
                match out.alignment {
                    Ok(al) => {
                        let (te, re) =
                            scenario::errors(&al.camera_delta, &t.truth, &t.object_in_bottleneck);
                        errs.push((te * 1e3, re, a == live));
                        println!(
                            "{class} same={} m=({dx},{dy},{yaw}) terr={:.1}mm rerr={:.1}deg inl={}/{} cand={} fgB={} fgL? thr={:.3} {:.0}ms pre={:.1} inf={:.1} match={:.1} fit={:.1}",
                            a == live,
                            te * 1e3,
                            re,
                            al.inliers,
                            al.pairs.len(),
                            al.candidates,
                            bn.view.mask.iter().filter(|m| **m).count(),
                            al.threshold_m,
                            out.timing.total_ms,
                            out.timing.preprocess_ms,
                            out.timing.inference_ms,
                            out.timing.matching_ms,
                            out.timing.fit_ms
                        );
                    }
                    Err(e) => {
                        fails += 1;
                        println!("{class} same={} m=({dx},{dy},{yaw}) ERR {e}", a == live)
                    }
                }
            }
        }
    }
    for same in [true, false] {
        let mut t: Vec<f64> = errs.iter().filter(|e| e.2 == same).map(|e| e.0).collect();
        let mut r: Vec<f64> = errs.iter().filter(|e| e.2 == same).map(|e| e.1).collect();
        t.sort_by(f64::total_cmp);
        r.sort_by(f64::total_cmp);
        if !t.is_empty() {
            println!(
                "same={same} n={} median terr {:.1} mm, rerr {:.1} deg",
                t.len(),
                t[t.len() / 2],
                r[r.len() / 2]
            );
        }
    }
    println!("failures {fails}");
    Ok(())
}
