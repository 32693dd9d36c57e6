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

#[test]
fn fit_command_fits_and_reports_failures() {
    use rand::{SeedableRng, rngs::StdRng};
    use softcap::field::PosedModel;
    use softcap::model::Model;
    let model = Model::human();
    let mut rng = StdRng::seed_from_u64(2);
    let truth = softcap::synthetic::random_pose(&model, &mut rng, 0.3, 0.0);
    let posed = PosedModel::new(&model, &truth, &model.neutral_shape());
    let (points, _) = softcap::synthetic::noisy_cloud(&posed, 3000, 0.003, 0.05, 0.1, &mut rng);
    let cloud = tmp("cloud.ply");
    softcap::io::ply::write_points(&cloud, &points).unwrap();
    let start = tmp("start.json");
    let near = softcap::synthetic::perturb_pose(&model, &truth, &mut rng, 0.05, 0.01);
    softcap::io::pose::write_pose(&start, &model, &near, &model.neutral_shape()).unwrap();
    let fitted = tmp("fitted.json");
    let c = cloud.to_str().unwrap();
    let out = softcap(&[
        "fit",
        c,
        "--init",
        start.to_str().unwrap(),
        "-o",
        fitted.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (pose, _) = softcap::io::pose::read_pose(&fitted, &model).unwrap();
    assert!((pose.translation - truth.translation).norm() < 0.01);

    // A cloud far from where the body starts: a failed fit, said so, non-zero exit.
    let far: Vec<_> = points
        .iter()
        .map(|p| p + nalgebra::Vector3::new(3.0, 0.0, 0.0))
        .collect();
    let far_path = tmp("far.ply");
    softcap::io::ply::write_points(&far_path, &far).unwrap();
    let out = softcap(&[
        "fit",
        far_path.to_str().unwrap(),
        "--init",
        start.to_str().unwrap(),
        "-o",
        tmp("f.json").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("the fit failed"));

    // An empty cloud, and a pose written for another model.
    let empty = tmp("empty.ply");
    softcap::io::ply::write_points(&empty, &[]).unwrap();
    let out = softcap(&[
        "fit",
        empty.to_str().unwrap(),
        "-o",
        tmp("e.json").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("empty.ply") && err.contains("empty"),
        "{err}"
    );
    let quad_pose = tmp("quad.json");
    let quad = Model::quadruped();
    softcap::io::pose::write_pose(&quad_pose, &quad, &quad.rest_pose(), &quad.neutral_shape())
        .unwrap();
    let out = softcap(&[
        "fit",
        c,
        "--init",
        quad_pose.to_str().unwrap(),
        "-o",
        tmp("q.json").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("quad.json") && err.contains("quadruped"),
        "{err}"
    );
    assert!(!err.contains("panicked"));
}

/// Runs `softcap capture ARGS`, which must succeed, and returns its output and the IoU
/// it prints for each of the three views.
fn capture_run(args: &[&str]) -> (String, Vec<f64>) {
    let mut all = vec!["capture"];
    all.extend_from_slice(args);
    let out = softcap(&all);
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ious: Vec<f64> = stdout
        .lines()
        .filter_map(|l| l.split("with the masks ").nth(1))
        .map(|v| v.trim().parse().unwrap())
        .collect();
    assert_eq!(ious.len(), 3, "{stdout}");
    (stdout, ious)
}

#[test]
fn capture_command_fits_a_rendered_capture_and_draws_overlays() {
    let capture = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/rendered/cesiumman_walk_trinocular"
    );
    assert!(
        std::path::Path::new(capture).exists(),
        "{capture} is missing: the tests read the shared data"
    );
    let out_dir = tmp("capture");
    let out = out_dir.to_str().unwrap();
    let (_, ious) = capture_run(&[
        capture,
        "--frames",
        "2",
        "--keys",
        "1",
        "--overlays",
        "-o",
        out,
    ]);
    assert!(out_dir.join("poses/000001.json").exists());
    assert!(out_dir.join("overlays/03/000001.png").exists());
    // The fit must overlap the masks well.
    assert!(ious.iter().all(|&v| v > 0.6), "{ious:?}");

    // As if there were no masks: stereo over the whole scene cut down to the subject,
    // contours found in the images; the masks only score the result.
    let (stdout, ious) = capture_run(&[
        capture,
        "--frames",
        "2",
        "--keys",
        "1",
        "--ignore-masks",
        "-o",
        out,
    ]);
    assert!(stdout.contains("snaxels on an edge"), "{stdout}");
    assert!(stdout.contains("stereo points on the subject"), "{stdout}");
    assert!(ious.iter().all(|&v| v > 0.4), "{ious:?}");

    // A wide camera ring gives no stereo: the masks' visual hull stands in for it, and
    // the quadruped model fits the fox through its silhouettes.
    let fox = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/rendered/fox_walk_ring5"
    );
    let fox_out = out_dir.join("fox");
    let (stdout, ious) = capture_run(&[
        fox,
        "--model",
        "quadruped",
        "--frames",
        "2",
        "--keys",
        "1",
        "-o",
        fox_out.to_str().unwrap(),
    ]);
    assert!(stdout.contains("visual-hull points"), "{stdout}");
    assert!(ious.iter().all(|&v| v > 0.6), "{ious:?}");

    let missing = softcap(&[
        "capture",
        "/nonexistent/capture",
        "-o",
        out_dir.to_str().unwrap(),
    ]);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/nonexistent/capture"));
}
