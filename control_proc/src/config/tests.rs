//! The config tables' parsing and checks.

use super::*;
use motion::geometry::pose_from_xyz_rpy_deg;

pub const ARM_TOML: &str = r#"
[arm]
start_pose = { xyz = [0.0, 0.0, 0.45], rpy_deg = [180.0, 0.0, 0.0] }
ee_from_camera = { xyz = [0.0, 0.0, 0.0], rpy_deg = [0.0, 0.0, 0.0] }
workspace = { min = [-0.5, -0.5, 0.05], max = [0.5, 0.5, 0.8] }
limits = { linear_mps = 0.5, angular_dps = 120.0, linear_accel_mps2 = 2.0 }
"#;

#[test]
fn loads_config_and_scene_relative_to_config_folder() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("scenes")).unwrap();
    let scene = format!("[table]\nsize = [1.0, 1.0]\n{ARM_TOML}");
    std::fs::write(dir.path().join("scenes/tabletop.toml"), scene).unwrap();
    let cfg = "[sim]\nscene = \"scenes/tabletop.toml\"\nseed = 3\n\n[control]\nrate_hz = 1000\n\n[control.goto]\ngain_linear = 2.0\n\n[camera]\nfps = 30\n";
    std::fs::write(dir.path().join("dinobot.toml"), cfg).unwrap();
    let s = load(&dir.path().join("dinobot.toml")).unwrap();
    assert_eq!(s.control.rate_hz, 1000.0);
    assert_eq!(s.control.period_ns(), 1_000_000);
    assert_eq!(s.control.goto.gain_linear, 2.0);
    assert_eq!(s.arm.limits().linear_speed, 0.5);
    assert!((s.arm.limits().angular_speed - 120f64.to_radians()).abs() < 1e-12);
    assert!((s.arm.limits().angular_accel - 360f64.to_radians()).abs() < 1e-12);
    assert_eq!(s.arm.gripper_speed, 2.0);
}

#[test]
fn unknown_arm_key_is_an_error_naming_it() {
    let text = ARM_TOML.replace("linear_mps", "lin_mps");
    let err = parse_arm(Path::new("scene.toml"), &text)
        .unwrap_err()
        .to_string();
    assert!(err.contains("lin_mps"), "{err}");
}

#[test]
fn bad_ranges_are_errors() {
    let text = ARM_TOML.replace("linear_accel_mps2 = 2.0", "linear_accel_mps2 = -1.0");
    let err = parse_arm(Path::new("s.toml"), &text)
        .unwrap_err()
        .to_string();
    assert!(err.contains("arm.limits.linear_accel_mps2"), "{err}");
    let text = ARM_TOML.replace("[0.0, 0.0, 0.45]", "[0.0, 0.0, 1.45]");
    let err = parse_arm(Path::new("s.toml"), &text)
        .unwrap_err()
        .to_string();
    assert!(err.contains("outside the workspace"), "{err}");
    let c = ControlConfig {
        rate_hz: 5.0,
        ..ControlConfig::default()
    };
    assert!(
        c.validate(Path::new("d.toml"))
            .unwrap_err()
            .to_string()
            .contains("rate_hz")
    );
    // At 1 kHz a 600 us spin would leave too little of the cycle; 500 us is the limit.
    let spin = |spin_us| ControlConfig {
        rate_hz: 1000.0,
        spin_us,
        ..ControlConfig::default()
    };
    let err = spin(600).validate(Path::new("d.toml")).unwrap_err();
    assert!(err.to_string().contains("control.spin_us"), "{err}");
    assert!(spin(500).validate(Path::new("d.toml")).is_ok());
}

#[test]
fn the_give_up_times_are_zero_to_disable_never_negative_or_nan() {
    let with = |[stall_s, unsure_s, blind_s]: [f64; 3]| ControlConfig {
        servo: ServoConfig {
            stall_s,
            unsure_s,
            blind_s,
            ..ServoConfig::default()
        },
        ..ControlConfig::default()
    };
    for ok in [0.0, 4.0] {
        assert!(with([ok; 3]).validate(Path::new("d.toml")).is_ok());
    }
    for bad in [-1.0, f64::NAN, f64::INFINITY] {
        for (i, field) in ["stall_s", "unsure_s", "blind_s"].iter().enumerate() {
            let mut v = [1.0; 3];
            v[i] = bad;
            let err = with(v).validate(Path::new("d.toml")).unwrap_err();
            assert!(err.to_string().contains(field), "{err}");
        }
    }
}

fn hand_eye(spec: &str) -> Result<Isometry3<f64>, ConfigError> {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("scenes")).unwrap();
    std::fs::write(dir.path().join("scenes/t.toml"), ARM_TOML).unwrap();
    let cfg = format!("[sim]\nscene = \"scenes/t.toml\"\n\n[control]\nee_from_camera = {spec}\n");
    std::fs::write(dir.path().join("d.toml"), cfg).unwrap();
    load(&dir.path().join("d.toml")).map(|s| s.ee_from_camera)
}

#[test]
fn the_hand_eye_calibration_is_read_in_any_of_its_three_forms() {
    let want = pose_from_xyz_rpy_deg([0.01, 0.06, -0.1], [0.0, 0.0, 90.0]);
    let forms = [
        "{ xyz = [0.01, 0.06, -0.1], rpy_deg = [0.0, 0.0, 90.0] }",
        "{ xyz = [0.01, 0.06, -0.1], quat_xyzw = [0.0, 0.0, 0.7071067811865476, 0.7071067811865476] }",
        "{ xyz = [0.01, 0.06, -0.1], rotation = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]] }",
    ];
    for form in forms {
        let got = hand_eye(form).unwrap();
        let (lin, ang) = motion::geometry::pose_error(&want, &got);
        assert!(lin.norm() < 1e-12 && ang.norm() < 1e-9, "{form}: {got}");
    }
}

#[test]
fn a_hand_eye_that_is_not_a_proper_rotation_is_refused_at_start_up() {
    let cases = [
        // A mirror: one camera axis flipped.
        (
            "rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]",
            "reflection",
        ),
        // Scaled.
        (
            "rotation = [[1.01, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
            "not orthonormal",
        ),
        // Sheared.
        (
            "rotation = [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
            "not orthonormal",
        ),
        (
            "rotation = [[nan, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]",
            "finite",
        ),
        ("quat_xyzw = [0.0, 0.0, 0.0, 2.0]", "length 2"),
        ("rpy_deg = [0.0, 0.0, inf]", "finite"),
        (
            "rpy_deg = [0.0, 0.0, 0.0], quat_xyzw = [0.0, 0.0, 0.0, 1.0]",
            "exactly one",
        ),
    ];
    for (rotation, why) in cases {
        let err = hand_eye(&format!("{{ xyz = [0.0, 0.0, 0.0], {rotation} }}"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("control.ee_from_camera") && err.contains(why),
            "{rotation}: {err}"
        );
    }
    let err = hand_eye("{ xyz = [inf, 0.0, 0.0], rpy_deg = [0.0, 0.0, 0.0] }").unwrap_err();
    assert!(err.to_string().contains("xyz must be finite"), "{err}");
}

#[test]
fn without_a_hand_eye_key_the_scenes_mount_is_used() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("scenes")).unwrap();
    std::fs::write(dir.path().join("scenes/t.toml"), ARM_TOML).unwrap();
    std::fs::write(
        dir.path().join("d.toml"),
        "[sim]\nscene = \"scenes/t.toml\"\n",
    )
    .unwrap();
    let s = load(&dir.path().join("d.toml")).unwrap();
    assert_eq!(s.ee_from_camera, s.arm.ee_from_camera.isometry());
    assert_eq!(s.sim_arm().ee_from_camera(), s.ee_from_camera);
}

fn ros2_config(extra: &str) -> Result<Settings, ConfigError> {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("scenes")).unwrap();
    std::fs::write(dir.path().join("scenes/t.toml"), ARM_TOML).unwrap();
    let cfg = format!(
        "[sim]\nscene = \"scenes/t.toml\"\n\n[control]\nbackend = \"ros2\"\n\n[control.ros2]\n{extra}"
    );
    std::fs::write(dir.path().join("d.toml"), cfg).unwrap();
    load(&dir.path().join("d.toml"))
}

#[test]
fn the_ros2_backend_reads_its_topics_frames_and_qos() {
    let s = ros2_config(
        "pose_source = \"tf\"\ntool_frame = \"flange\"\npose_timeout_ms = 30\n\
         twist_qos = { reliability = \"best_effort\", depth = 1 }\n",
    )
    .unwrap();
    let r = &s.control.ros2;
    assert_eq!(r.pose_source, PoseSource::Tf);
    assert_eq!(r.pose_input(), "/tf");
    assert_eq!(r.tool_frame, "flange");
    assert_eq!(r.twist_topic, "/dinobot/twist");
    assert_eq!(r.twist_qos.depth, 1);
    assert_eq!(s.wire, ros2_io::WireConfig::default());
}

#[test]
fn bad_ros2_settings_are_errors_naming_the_key() {
    let cases = [
        (
            "twist_topic = \"dinobot/twist\"\n",
            "control.ros2.twist_topic",
        ),
        ("pose_timeout_ms = 500\n", "control.ros2.pose_timeout_ms"),
        ("pose_timeout_ms = 0\n", "control.ros2.pose_timeout_ms"),
        ("tool_frame = \"base_link\"\n", "control.ros2.tool_frame"),
        ("pose_source = \"odometry\"\n", "odometry"),
        (
            "pose_qos = { reliability = \"reliable\", depth = 0 }\n",
            "control.ros2.pose_qos",
        ),
        ("twist_topc = \"/x\"\n", "twist_topc"),
    ];
    for (extra, key) in cases {
        let err = ros2_config(extra).unwrap_err().to_string();
        assert!(err.contains(key), "{extra}: {err}");
    }
    let c = ControlConfig {
        backend: "ur_rtde".into(),
        ..ControlConfig::default()
    };
    let err = c.validate(Path::new("d.toml")).unwrap_err().to_string();
    assert!(err.contains("\"ros2\""), "{err}");
}

#[test]
fn the_repository_scene_parses() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes/tabletop.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let arm = parse_arm(&path, &text).unwrap();
    assert!(arm.limits().contains(&Vector3::from(arm.start_pose.xyz)));
}

#[test]
fn the_repository_config_loads_with_its_servo_keys() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../dinobot.toml");
    let s = load(&path).unwrap();
    let servo = &s.control.servo;
    // An estimate may end the servo from at least as far as the at-rest rule asks.
    assert!(servo.converge_from_mm >= servo.converge_mm);
    assert!(servo.converge_from_deg >= servo.converge_deg);
    assert!(servo.max_linear_speed <= s.arm.limits().linear_speed);
}

#[test]
fn missing_scene_key_says_how_to_fix() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("d.toml"), "[control]\n").unwrap();
    let err = load(&dir.path().join("d.toml")).unwrap_err().to_string();
    assert!(err.contains("[sim] scene"), "{err}");
}
