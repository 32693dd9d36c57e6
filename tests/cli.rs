//! The command line on the shipped models: outputs exist and are what they claim; bad
//! input fails with a message naming the file, never a panic.

use std::path::PathBuf;
use std::process::Command;

fn softcap(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_softcap"))
        .args(args)
        .output()
        .expect("run softcap")
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("softcap-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn model_mesh_and_picture() {
    let ply_path = tmp("q.ply");
    let out = softcap(&[
        "model",
        "mesh",
        "quadruped",
        "-o",
        ply_path.to_str().unwrap(),
        "--voxel",
        "0.01",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mesh = softcap::io::ply::read_mesh(&ply_path).unwrap();
    assert!(mesh.triangles.len() > 1000);

    let png = tmp("h.png");
    let out = softcap(&[
        "model",
        "picture",
        "human",
        "-o",
        png.to_str().unwrap(),
        "--height",
        "200",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let img = image::open(&png).unwrap();
    assert_eq!(img.height(), 200);

    let out = softcap(&["model", "check", "human"]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("231 metaballs"));
}

#[test]
fn bad_inputs_fail_cleanly() {
    let bad_model = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/bad_models/cycle.toml"
    );
    let out = softcap(&["model", "check", bad_model]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("cycle.toml") && err.contains("cycle"), "{err}");
    assert!(!err.contains("panicked"), "{err}");

    let pose = tmp("bad_pose.json");
    std::fs::write(
        &pose,
        r#"{"model": "quadruped", "translation_m": [0, 1, 0]}"#,
    )
    .unwrap();
    let out = softcap(&[
        "model",
        "mesh",
        "human",
        "-o",
        tmp("x.ply").to_str().unwrap(),
        "--pose",
        pose.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad_pose.json") && err.contains("quadruped"),
        "{err}"
    );

    let out = softcap(&["model", "check", "/nonexistent/model.toml"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/model.toml"));
}
