//! The perception process over real shared memory: frames in, goal set by command,
//! embeddings and alignment estimates out, heartbeats throughout, clean shutdown.

use evaluation::scenario::{self, Motion};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use shm_types::RgbdImage;
use shm_types::bus::Ipc;
use shm_types::topics::{Alignments, Commands, Embeddings, Frames, Heartbeats};
use shm_types::{
    Bus, CommandKind, EstimateStatus, FixedStr, ProcessState, RgbdFrame, Stage, SupervisorCommand,
};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A perception process in `namespace` on a config in `dir` whose `[perception]` table holds
/// `keys`.
fn start_perception(namespace: &str, dir: &std::path::Path, keys: &str) -> Kill {
    let config = dir.join("dinobot.toml");
    std::fs::write(&config, format!("[perception]\n{keys}")).unwrap();
    Kill(
        Command::new(env!("CARGO_BIN_EXE_perception_proc"))
            .args(["--config", config.to_str().unwrap(), "--name", "perception"])
            .env(shm_types::bus::NAMESPACE_ENV, namespace)
            .spawn()
            .unwrap(),
    )
}

/// Sends `image` as frame `seq` and wakes the listeners.
fn send_frame(
    frames: &Publisher<Ipc, RgbdFrame, ()>,
    ready: &Notifier<Ipc>,
    image: &RgbdImage,
    seq: u64,
) {
    let mut sample = frames.loan_uninit().unwrap();
    let frame = RgbdFrame::init_in_place(sample.payload_mut(), seq);
    image.copy_into(frame).unwrap();
    frame.trace.stamp(Stage::Captured);
    frame.trace.stamp(Stage::Published);
    // SAFETY: header written by init_in_place, pixels by copy_into.
    unsafe { sample.assume_init() }.send().unwrap();
    ready.notify().unwrap();
}

#[test]
fn process_aligns_frames_to_the_commanded_goal() {
    let namespace = format!("perc_test_{}", std::process::id());
    let _purge = shm_types::bus::PurgeOnDrop(namespace.clone());
    let dir = tempfile::tempdir().unwrap();
    let (_, image, _, width) = scenario::OBJECTS[0];
    let trial = scenario::trial(
        image,
        image,
        width,
        (0.0, 0.0, 0.0),
        Motion {
            dx: 0.04,
            dy: -0.02,
            yaw_deg: 0.0,
        },
    )
    .unwrap();
    let demo = dir.path().join("demo");
    std::fs::create_dir_all(&demo).unwrap();
    shm_types::save_rgbd(&demo, "bottleneck", &trial.bottleneck).unwrap();

    let bus = Bus::with_namespace("perception_test_driver", &namespace, true).unwrap();
    let frames = bus.publisher::<Frames>().unwrap();
    let frames_ready = bus.notifier::<Frames>().unwrap();
    let commands = bus.publisher::<Commands>().unwrap();
    let alignments = bus.subscriber::<Alignments>().unwrap();
    let embeddings = bus.subscriber::<Embeddings>().unwrap();
    let heartbeats = bus.subscriber::<Heartbeats>().unwrap();

    let mut child = start_perception(&namespace, dir.path(), "input_size = 224\nthreads = 2\n");
    let send_frame = |seq: u64| send_frame(&frames, &frames_ready, &trial.live, seq);
    let send_command = |kind: CommandKind, arg: u64, path: &str| {
        let mut cmd = SupervisorCommand::new("perception", kind);
        cmd.arg = arg;
        cmd.path = FixedStr::new(path);
        commands.send_copy(cmd).unwrap();
    };

    // Running heartbeat first (the model loads before the loop starts). Frames keep coming
    // meanwhile, as from a camera: without any for half a second perception reports Degraded.
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut running = false;
    let mut seq = 0;
    while !running && Instant::now() < deadline {
        while let Some(hb) = heartbeats.receive().unwrap() {
            running |= hb.process.as_str() == "perception" && hb.state == ProcessState::Running;
        }
        seq += 1;
        send_frame(seq);
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(running, "no Running heartbeat within 60 s");

    send_command(CommandKind::SetGoal, 7, demo.to_str().unwrap());
    let mut valid = None;
    let mut embedding = None;
    let deadline = Instant::now() + Duration::from_secs(30);
    while valid.is_none() && Instant::now() < deadline {
        seq += 1;
        send_frame(seq);
        std::thread::sleep(Duration::from_millis(150));
        while let Some(e) = embeddings.receive().unwrap() {
            embedding = Some(*e.payload());
        }
        while let Some(a) = alignments.receive().unwrap() {
            if a.goal_id == 7 && a.status == EstimateStatus::Valid {
                valid = Some(*a.payload());
            }
        }
    }
    let est = valid.expect("a valid estimate for goal 7");
    assert!(
        est.trace.seq >= 1 && est.trace.seq <= seq,
        "trace copied from a frame we sent"
    );
    for stage in [
        Stage::Published,
        Stage::Received,
        Stage::Processed,
        Stage::ResultPublished,
    ] {
        assert!(est.trace.at(stage).is_some(), "{stage:?} stamped");
    }
    assert!(
        est.trace
            .span_ns(Stage::Received, Stage::ResultPublished)
            .unwrap()
            > 0
    );
    let (t, _) = scenario::errors(
        &est.camera_delta.to_isometry(),
        &trial.truth,
        &trial.object_in_bottleneck,
    );
    assert!(t < 0.016, "estimate {:.1} mm off", t * 1e3);
    assert!(est.inliers >= 3 && est.inliers <= est.pairs && est.residual_m.is_finite());

    let emb = embedding.expect("an embedding per processed frame");
    assert_eq!(emb.dim, 384);
    assert_ne!(emb.model_tag, 0);
    let norm: f32 = emb.as_slice().iter().map(|v| v * v).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-3, "unit CLS, got norm {norm}");

    // A goal folder that does not exist: no transform, a typed status, the process lives on.
    send_command(CommandKind::SetGoal, 8, "/nonexistent/demo");
    let mut no_goal = false;
    let deadline = Instant::now() + Duration::from_secs(20);
    while !no_goal && Instant::now() < deadline {
        seq += 1;
        send_frame(seq);
        std::thread::sleep(Duration::from_millis(150));
        while let Some(a) = alignments.receive().unwrap() {
            no_goal |= a.status == EstimateStatus::NoGoal && a.trace.seq > est.trace.seq;
        }
    }
    assert!(no_goal, "a rejected goal leaves no goal (NoGoal estimates)");

    send_command(CommandKind::Shutdown, 0, "");
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        if let Some(status) = child.0.try_wait().unwrap() {
            assert!(status.success(), "exit status {status}");
            break;
        }
        assert!(Instant::now() < deadline, "no exit within 10 s of Shutdown");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Idle is idle: with no goal set and nobody subscribed to the embeddings, frames come in but
/// the model does not run; the heartbeat says so, and names the execution provider in use. A
/// subscriber to the embeddings wakes it.
#[test]
fn without_a_goal_or_an_embedding_subscriber_the_model_stays_idle() {
    let namespace = format!("perc_idle_{}", std::process::id());
    let _purge = shm_types::bus::PurgeOnDrop(namespace.clone());
    let dir = tempfile::tempdir().unwrap();
    let (_, image, _, width) = scenario::OBJECTS[0];
    let still = Motion {
        dx: 0.0,
        dy: 0.0,
        yaw_deg: 0.0,
    };
    let trial = scenario::trial(image, image, width, (0.0, 0.0, 0.0), still).unwrap();

    let bus = Bus::with_namespace("perception_idle_driver", &namespace, true).unwrap();
    let frames = bus.publisher::<Frames>().unwrap();
    let frames_ready = bus.notifier::<Frames>().unwrap();
    let alignments = bus.subscriber::<Alignments>().unwrap();
    let heartbeats = bus.subscriber::<Heartbeats>().unwrap();
    let _child = start_perception(&namespace, dir.path(), "input_size = 224\nthreads = 1\n");
    let mut seq = 0;
    let mut send_frame = || {
        seq += 1;
        send_frame(&frames, &frames_ready, &trial.live, seq);
    };
    // Frames at about 7 Hz for `for_s`; the Running heartbeats' details and the estimates.
    let watch = |for_s: f64, send: &mut dyn FnMut()| {
        let end = Instant::now() + Duration::from_secs_f64(for_s);
        let (mut details, mut estimates) = (Vec::new(), 0);
        while Instant::now() < end {
            send();
            std::thread::sleep(Duration::from_millis(150));
            while let Some(hb) = heartbeats.receive().unwrap() {
                if hb.process.as_str() == "perception" && hb.state == ProcessState::Running {
                    details.push(hb.detail.as_str().to_string());
                }
            }
            while alignments.receive().unwrap().is_some() {
                estimates += 1;
            }
        }
        (details, estimates)
    };
    let deadline = Instant::now() + Duration::from_secs(60);
    while watch(0.3, &mut send_frame).0.is_empty() {
        assert!(
            Instant::now() < deadline,
            "no Running heartbeat within 60 s"
        );
    }
    let (details, estimates) = watch(2.0, &mut send_frame);
    assert_eq!(
        estimates, 0,
        "the model ran with nobody asking: {details:?}"
    );
    let last = details.last().expect("heartbeats while idle");
    assert!(last.contains("idle"), "{last}");
    assert!(last.starts_with("cpu: "), "the provider in use: {last}");

    let embeddings = bus.subscriber::<Embeddings>().unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut got = false;
    while !got && Instant::now() < deadline {
        watch(0.3, &mut send_frame);
        got = embeddings.receive().unwrap().is_some();
    }
    assert!(
        got,
        "a subscriber to the embeddings did not wake perception"
    );
}
