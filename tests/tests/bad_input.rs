//! Bad input reaches a person as one clear message naming what to fix, through the real
//! binaries: a broken scene, a config with a wrong type, a recorded folder whose colour and
//! depth images disagree.

use std::time::Duration;
use tests::*;

fn camera_fails_with(env: &TestEnv, config: &std::path::Path) -> String {
    let mut p = Proc::spawn(
        env.command("camera_proc")
            .arg("--config")
            .arg(config)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped()),
    )
    .unwrap();
    let status = p.wait_timeout(Duration::from_secs(30)).unwrap();
    assert!(!status.success(), "camera_proc accepted bad input");
    let out = std::mem::replace(
        &mut p.child,
        std::process::Command::new("true").spawn().unwrap(),
    )
    .wait_with_output()
    .unwrap();
    String::from_utf8_lossy(&out.stderr).into_owned() + &String::from_utf8_lossy(&out.stdout)
}

fn scene_with(env: &TestEnv, edit: impl Fn(&str) -> String) -> std::path::PathBuf {
    let text = std::fs::read_to_string(repo_root().join("scenes/tabletop.toml")).unwrap();
    let path = env.dir.path().join("scene.toml");
    std::fs::write(&path, edit(&text)).unwrap();
    path
}

fn config_for_scene(env: &TestEnv, scene: &std::path::Path) -> std::path::PathBuf {
    let scene = scene.to_string_lossy().into_owned();
    env.config(|t| {
        t["sim"]
            .as_table_mut()
            .unwrap()
            .insert("scene".into(), toml::Value::String(scene));
    })
    .unwrap()
}

#[test]
fn scene_errors_name_the_field() {
    let env = TestEnv::new("badscene");
    type Edit = Box<dyn Fn(&str) -> String>;
    let cases: [(&str, Edit, &str); 3] = [
        (
            "missing image",
            Box::new(|s| s.replacen("an_apple_01.png", "no_such_apple.png", 1)),
            "no_such_apple.png",
        ),
        (
            "negative size",
            Box::new(|s| s.replacen("width = 0.12", "width = -0.12", 1)),
            "width",
        ),
        (
            "unknown key",
            Box::new(|s| s.replacen("[table]", "[table]\ncolor_typo = 1", 1)),
            "color_typo",
        ),
    ];
    for (what, edit, needle) in cases {
        let scene = scene_with(&env, edit);
        let config = config_for_scene(&env, &scene);
        let msg = camera_fails_with(&env, &config);
        assert!(
            msg.contains(needle),
            "{what}: message does not name `{needle}`:\n{msg}"
        );
        assert!(!msg.contains("panicked"), "{what}: panicked:\n{msg}");
    }
}

#[test]
fn a_config_with_a_wrong_type_names_the_key() {
    let env = TestEnv::new("badcfg");
    let config = env
        .config(|t| {
            t["camera"]
                .as_table_mut()
                .unwrap()
                .insert("rate_hz".into(), toml::Value::String("fast".into()));
        })
        .unwrap();
    let msg = camera_fails_with(&env, &config);
    assert!(
        msg.contains("rate_hz"),
        "message does not name rate_hz:\n{msg}"
    );
}

#[test]
fn a_recorded_folder_with_mismatched_sizes_is_rejected() {
    let env = TestEnv::new("baddir");
    let dir = env.dir.path().join("rec");
    std::fs::create_dir_all(&dir).unwrap();
    let img = camera_proc::rgbd_files::RgbdImage {
        width: 4,
        height: 3,
        intrinsics: shm_types::Intrinsics {
            fx: 5.0,
            fy: 5.0,
            cx: 2.0,
            cy: 1.5,
        },
        depth_scale: 0.001,
        rgb: vec![100; 36],
        depth: vec![500; 12],
        world_from_camera: None,
        world_from_ee: None,
        seq: 1,
    };
    camera_proc::rgbd_files::save_rgbd(&dir, "000001", &img).unwrap();
    // Overwrite the depth image with one of another size.
    let depth = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(2, 2, vec![500u16; 4]).unwrap();
    depth.save(dir.join("000001.depth.png")).unwrap();
    let dir_s = dir.to_string_lossy().into_owned();
    let config = env
        .config(|t| {
            let cam = t["camera"].as_table_mut().unwrap();
            cam.insert("source".into(), toml::Value::String("dir".into()));
            cam.insert("dir".into(), toml::Value::String(dir_s));
        })
        .unwrap();
    let msg = camera_fails_with(&env, &config);
    assert!(
        msg.contains("size mismatch"),
        "no size mismatch message:\n{msg}"
    );
    assert!(
        msg.contains("000001.depth.png"),
        "message does not name the file:\n{msg}"
    );
}
