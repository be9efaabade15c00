//! Frame sources: the simulator fills frames from a robot pose, recordings round-trip through
//! the folder format, and broken recordings are rejected with the files named.

// The simulator's scene fixtures, shared with its own tests.
#[path = "../../sim/tests/common/mod.rs"]
mod common;

use camera_proc::dir_source::DirSource;
use camera_proc::sim_source::SimSource;
use camera_proc::{FrameSource, RobotView};
use common::{apple_scene_text, scene_from, top_down};
use nalgebra::{Isometry3, Vector3};
use shm_types::rgbd::{frame_paths, list_frames, load_rgbd_files};
use shm_types::{DirWriter, RgbdImage, load_rgbd};
use shm_types::{RgbdFrame, Stage};
use sim::RenderOptions;
use sim::noise::NoiseModel;

fn new_frame() -> Box<RgbdFrame> {
    let mut slot = Box::<RgbdFrame>::new_zeroed();
    RgbdFrame::init_in_place(&mut slot, 1);
    // SAFETY: zeroed memory is a valid frame (integers and plain structs) and the header was
    // written by `init_in_place`.
    unsafe { slot.assume_init() }
}

fn sim(noise: bool) -> SimSource {
    let scene = scene_from(&apple_scene_text(0.02, -0.01, 15.0));
    SimSource::new(
        scene,
        RenderOptions::default(),
        noise.then_some((NoiseModel::D435, 5)),
    )
    .unwrap()
}

#[test]
fn sim_uses_robot_pose_or_start_pose() {
    let mut source = sim(false);
    let mut frame = new_frame();
    source.capture(None, &mut frame).unwrap();
    assert_eq!((frame.width, frame.height), (640, 480));
    assert!(frame.trace.at(Stage::Captured).is_some());
    assert_eq!(frame.robot_state_seq, 0);
    let start = frame.world_from_camera.to_isometry();
    assert!(
        (start.translation.z - 0.4).abs() < 1e-9,
        "start pose from the scene's [arm]"
    );
    let at_start = frame.rgb().to_vec();

    let robot = RobotView {
        world_from_ee: top_down(0.03, 0.0, 0.35),
        ee_from_camera: Isometry3::translation(0.0, 0.05, 0.0),
        seq: 42,
    };
    source.capture(Some(&robot), &mut frame).unwrap();
    assert_eq!(frame.robot_state_seq, 42);
    let cam = frame.world_from_camera.to_isometry();
    let expected = robot.world_from_camera();
    assert!((cam.translation.vector - expected.translation.vector).norm() < 1e-9);
    assert!((cam.translation.vector - Vector3::new(0.03, -0.05, 0.35)).norm() < 1e-9);
    assert_ne!(frame.rgb(), &at_start[..]);

    source.set_object_pose(0, 0.3, 0.3, 0.0).unwrap();
    assert!(source.set_object_pose(5, 0.0, 0.0, 0.0).is_err());
}

#[test]
fn noisy_sim_is_deterministic_and_has_holes() {
    let (mut a, mut b) = (sim(true), sim(true));
    let (mut fa, mut fb) = (new_frame(), new_frame());
    for _ in 0..2 {
        a.capture(None, &mut fa).unwrap();
        b.capture(None, &mut fb).unwrap();
        assert_eq!(fa.depth(), fb.depth());
        assert_eq!(fa.rgb(), fb.rgb());
    }
    let mut clean = sim(false);
    let mut fc = new_frame();
    clean.capture(None, &mut fc).unwrap();
    let holes = fa.depth().iter().filter(|&&d| d == 0).count();
    assert!(holes > 100 && holes < 20_000, "{holes} holes");
    assert_ne!(fa.depth(), fc.depth());
}

#[test]
fn dir_round_trip_and_playback() {
    let dir = tempfile::tempdir().unwrap();
    let mut source = sim(true);
    let mut writer = DirWriter::create(dir.path()).unwrap();
    let mut recorded = Vec::new();
    let mut frame = new_frame();
    for i in 0..3 {
        let robot = RobotView {
            world_from_ee: top_down(0.01 * i as f64, 0.0, 0.4),
            ee_from_camera: Isometry3::identity(),
            seq: i,
        };
        source.capture(Some(&robot), &mut frame).unwrap();
        let stem = writer.write_frame(&frame).unwrap();
        recorded.push((stem, RgbdImage::from_frame(&frame)));
    }
    assert_eq!(
        list_frames(dir.path()).unwrap(),
        vec!["000001", "000002", "000003"]
    );
    for (stem, image) in &recorded {
        let back = load_rgbd(dir.path(), stem).unwrap();
        assert_eq!(back.rgb, image.rgb);
        assert_eq!(back.depth, image.depth);
        assert_eq!(back.intrinsics, image.intrinsics);
        let (p, q) = (
            back.world_from_camera.unwrap(),
            image.world_from_camera.unwrap(),
        );
        assert!((p.translation.vector - q.translation.vector).norm() < 1e-12);
        assert!(p.rotation.angle_to(&q.rotation) < 1e-9);
    }
    // A second writer continues the numbering.
    assert_eq!(
        DirWriter::create(dir.path())
            .unwrap()
            .write_image(&recorded[0].1)
            .unwrap(),
        "000004"
    );

    let mut player = DirSource::open(dir.path(), false).unwrap();
    let mut out = new_frame();
    for (_, image) in recorded.iter().chain([&recorded[0]]) {
        player.capture(None, &mut out).unwrap();
        assert_eq!(out.rgb(), &image.rgb[..]);
        assert_eq!(out.depth(), &image.depth[..]);
        assert_eq!(out.intrinsics, image.intrinsics);
    }
    let end = player.capture(None, &mut out).unwrap_err();
    assert!(end.to_string().contains("finished"), "{end}");
    let mut looping = DirSource::open(dir.path(), true).unwrap();
    for _ in 0..6 {
        looping.capture(None, &mut out).unwrap();
    }
}

#[test]
fn mismatched_rgb_and_depth_sizes_are_rejected_naming_the_files() {
    let dir = tempfile::tempdir().unwrap();
    let mut source = sim(false);
    let mut frame = new_frame();
    source.capture(None, &mut frame).unwrap();
    let stem = DirWriter::create(dir.path())
        .unwrap()
        .write_frame(&frame)
        .unwrap();
    let (rgb, depth, meta) = frame_paths(dir.path(), &stem);
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(320, 240, vec![400u16; 320 * 240])
        .unwrap()
        .save(&depth)
        .unwrap();
    let err = load_rgbd_files(&rgb, &depth, &meta)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("size mismatch") && err.contains(".rgb.png") && err.contains(".depth.png"),
        "{err}"
    );
    assert!(
        err.contains("(640, 480)") && err.contains("(320, 240)"),
        "{err}"
    );
    let err = DirSource::open(dir.path(), true).unwrap_err().to_string();
    assert!(err.contains("size mismatch"), "rejected at open: {err}");

    // An 8-bit depth image is refused too: depth must be 16-bit.
    image::GrayImage::from_raw(640, 480, vec![1u8; 640 * 480])
        .unwrap()
        .save(&depth)
        .unwrap();
    let err = load_rgbd_files(&rgb, &depth, &meta)
        .unwrap_err()
        .to_string();
    assert!(err.contains("16-bit"), "{err}");
    assert!(
        DirSource::open(tempfile::tempdir().unwrap().path(), true).is_err(),
        "empty folder"
    );
}
