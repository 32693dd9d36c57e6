//! The command line on the shipped models: outputs exist and are what they claim; bad
//! input fails with a message naming the file, never a panic.

mod common;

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
fn model_measure_prints_writes_and_refuses_bad_input() {
    let json = tmp("measures.json");
    let pose = tmp("longer_thighs.json");
    let model = softcap::model::Model::human();
    let mut shape = model.neutral_shape();
    let thigh = model.layout().index_of("thigh.length").unwrap() - model.layout().pose_len();
    shape.coefficients[thigh] = 1.1;
    softcap::io::pose::write_pose(&pose, &model, &model.rest_pose(), &shape).unwrap();
    let out = softcap(&[
        "model",
        "measure",
        "human",
        "--shape",
        pose.to_str().unwrap(),
        "--mass",
        "70",
        "--json",
        json.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for words in [
        "segment lengths (cm)",
        "waist",
        "hips",
        "volume l",
        "to the total mass",
    ] {
        assert!(stdout.contains(words), "`{words}` in:\n{stdout}");
    }
    let measured: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!((measured["body"]["mass_kg"].as_f64().unwrap() - 70.0).abs() < 1e-6);
    let segments = measured["segments"].as_array().unwrap();
    let l_thigh = segments.iter().find(|s| s["name"] == "l_thigh").unwrap();
    let rest = model.skeleton().joints()[model.segment_index("l_shin").unwrap()]
        .offset
        .norm();
    assert!(
        (l_thigh["length_cm"].as_f64().unwrap() - 110.0 * rest).abs() < 1e-6,
        "{l_thigh}"
    );

    let refused = |args: &[&str], message: &str| {
        let out = softcap(args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(
            stderr.contains(message),
            "{args:?}: `{message}` in {stderr}"
        );
    };
    refused(
        &["model", "measure", "human", "--mass", "-3"],
        "--mass -3: total body mass -3 kg: give a positive, finite number of kilograms",
    );
    refused(
        &["model", "measure", "human", "--mass", "0"],
        "give a positive, finite number of kilograms",
    );
    let quadruped = tmp("quadruped_pose.json");
    let q = softcap::model::Model::quadruped();
    softcap::io::pose::write_pose(&quadruped, &q, &q.rest_pose(), &q.neutral_shape()).unwrap();
    refused(
        &[
            "model",
            "measure",
            "human",
            "--shape",
            quadruped.to_str().unwrap(),
        ],
        "a pose file of model `quadruped`, not of `human`; measure it with its own model",
    );
    refused(
        &[
            "model",
            "measure",
            "human",
            "--shape",
            "no_such_result.json",
        ],
        "--shape no_such_result.json: cannot read it",
    );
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

fn shared(path: &str) -> String {
    common::shared(path).to_string_lossy().into_owned()
}

/// Runs `softcap capture ARGS -o OUT`, which must succeed, and returns its standard
/// output and `OUT/result.json`.
fn capture_run(args: &[&str], out: &std::path::Path) -> (String, serde_json::Value) {
    let mut all = vec!["capture"];
    all.extend_from_slice(args);
    all.extend(["-o", out.to_str().unwrap()]);
    let run = softcap(&all);
    let stdout = String::from_utf8_lossy(&run.stdout).to_string();
    assert!(
        run.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let result = std::fs::read_to_string(out.join("result.json")).unwrap();
    (stdout, serde_json::from_str(&result).unwrap())
}

/// Every frame's silhouette IoU per view, from a result.json.
fn ious(result: &serde_json::Value) -> Vec<f64> {
    result["frames"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|f| {
            f["iou"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
        })
        .collect()
}

#[test]
fn capture_command_fits_a_rendered_capture_and_writes_its_result() {
    let capture = shared("rendered/cesiumman_walk_trinocular");
    let out_dir = tmp("capture");
    let (_, result) = capture_run(&[&capture, "--frames", "2", "--overlays"], &out_dir);
    assert!(out_dir.join("poses/000001.json").exists());
    assert!(out_dir.join("overlays/03/000001.png").exists());
    assert_eq!(result["format"], "softcap-result");
    assert_eq!(result["frames"].as_array().unwrap().len(), 2);
    // Found automatically (no init.json) and fitted well in every view.
    assert!(
        ious(&result).iter().all(|&v| v > 0.8),
        "{:?}",
        ious(&result)
    );
    for f in result["frames"].as_array().unwrap() {
        assert_eq!(f["trusted"], true, "{}", f["flags"]);
        assert!(f["joints_m"]["l_shin"].is_array());
    }

    // `evaluate` reads the result back and scores it against the capture's truth.
    let eval = softcap(&[
        "evaluate",
        &capture,
        out_dir.join("result.json").to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&eval.stdout);
    assert!(
        eval.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&eval.stderr)
    );
    assert!(
        text.contains("true surface -> fitted skin") && text.contains("joint centres"),
        "{text}"
    );

    // A later run keeps that shape and fits the motion only.
    let again = tmp("capture_again");
    let (_, second) = capture_run(
        &[
            &capture,
            "--frames",
            "2",
            "--no-global",
            "--shape-from",
            out_dir.join("result.json").to_str().unwrap(),
        ],
        &again,
    );
    assert_eq!(second["shape"], result["shape"]);

    // A wide camera ring gives no stereo: the masks' visual hull stands in for it, and
    // the quadruped model fits the fox through its silhouettes.
    let fox_out = out_dir.join("fox");
    let (stdout, fox) = capture_run(
        &[
            &shared("rendered/fox_walk_ring5"),
            "--model",
            "quadruped",
            "--frames",
            "2",
            "--keep-going",
        ],
        &fox_out,
    );
    assert!(stdout.contains("VisualHull"), "{stdout}");
    assert!(ious(&fox).iter().all(|&v| v > 0.5), "{:?}", ious(&fox));

    let missing = softcap(&[
        "capture",
        "/nonexistent/capture",
        "-o",
        out_dir.to_str().unwrap(),
    ]);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/nonexistent/capture"));
}

#[test]
fn capture_without_masks_finds_contours_in_the_images() {
    // As if there were no masks: stereo over the whole scene cut down to the subject,
    // contours found in the images; the masks only score the result.
    let capture = shared("rendered/cesiumman_walk_trinocular");
    let out = tmp("capture_no_masks");
    let (_, result) = capture_run(
        &[&capture, "--frames", "2", "--ignore-masks", "--keep-going"],
        &out,
    );
    let frame = &result["frames"][0];
    assert_eq!(frame["points_from"], "stereo_subject");
    assert_eq!(frame["iou_from"], "points");
    assert!(
        frame["rays"]
            .as_array()
            .unwrap()
            .iter()
            .any(|r| r.as_u64().unwrap() > 30)
    );
    // Scored against the masks it did not use.
    let eval = softcap(&[
        "evaluate",
        &capture,
        out.join("result.json").to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&eval.stdout).to_string();
    let iou: Vec<f64> = text
        .lines()
        .find(|l| l.starts_with("IoU, capture views"))
        .unwrap()
        .split_whitespace()
        .filter_map(|w| w.trim_end_matches(',').parse().ok())
        .filter(|v: &f64| *v < 1.0)
        .collect();
    assert!(iou.len() == 3 && iou.iter().all(|&v| v > 0.6), "{text}");
}

#[test]
fn bad_initialization_files_name_the_file_and_the_problem() {
    let capture = shared("rendered/cesiumman_walk_trinocular");
    let cases = [
        ("not json", "{ frame", "not an initialization file"),
        (
            "unknown joint",
            r#"{"frame": "000000", "views": {"01": {"l_knee": [300, 200]}, "02": {"l_knee": [280, 200]}}}"#,
            "l_knee",
        ),
        (
            "unknown camera",
            r#"{"frame": "000000", "views": {"07": {"l_shin": [300, 200]}}}"#,
            "`07`",
        ),
        (
            "outside the image",
            r#"{"frame": "000000", "views": {"01": {"l_shin": [900, 200]}, "02": {"l_shin": [280, 200]}}}"#,
            "outside",
        ),
        (
            "one view",
            r#"{"frame": "000000", "views": {"01": {"l_shin": [300, 200]}, "02": {"r_shin": [280, 200]}}}"#,
            "one more camera",
        ),
        (
            "too few joints",
            r#"{"frame": "000000", "views": {"01": {"l_shin": [310, 300]}, "02": {"l_shin": [285, 300]}}}"#,
            "at least 4",
        ),
        (
            "unknown frame",
            r#"{"frame": "009999", "views": {}}"#,
            "009999",
        ),
    ];
    for (what, text, expected) in cases {
        let file = tmp(&format!("init_{}.json", what.replace(' ', "_")));
        std::fs::write(&file, text).unwrap();
        let run = softcap(&[
            "capture",
            &capture,
            "--frames",
            "1",
            "--init",
            file.to_str().unwrap(),
            "-o",
            tmp("init_out").to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success(), "{what}: accepted");
        assert!(
            err.contains(file.file_name().unwrap().to_str().unwrap()) && err.contains(expected),
            "{what}: {err}"
        );
        assert!(!err.contains("panicked"), "{what}: {err}");
    }
}

/// The README's first command, short: the demo renders its synthetic capture, runs
/// `softcap capture` on the images (the demo exits non-zero when the capture is not
/// recovered), writes every output and scores it against its truth.
#[test]
fn demo_renders_captures_and_recovers_its_synthetic_capture() {
    let dir = tmp("demo");
    let out = softcap(&["demo", "--frames", "5", "-o", dir.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let result_dir = dir.join("result");
    let result = softcap::io::result::read_result(&result_dir.join("result.json")).unwrap();
    assert!(result.complete);
    assert_eq!(result.frames.len(), 5);
    assert_eq!(
        (result.fps, result.fps_from.as_str()),
        (25.0, "capture.json")
    );
    assert_eq!(result.model_sha256.len(), 64);
    assert!(result.frames.iter().all(|f| f.trusted));
    for file in [
        "joints.trc",
        "joints.csv",
        "joints.c3d",
        "motion.bvh",
        "body.glb",
        "report.html",
        "poses/000004.json",
    ] {
        assert!(result_dir.join(file).is_file(), "{file}");
    }
    let scores: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("scores.json")).unwrap()).unwrap();
    assert!(
        scores["joint_error_mm"].as_f64().unwrap() < 15.0,
        "{scores}"
    );
    assert!(scores["holdout_iou"].as_f64().unwrap() >= 0.9, "{scores}");
    // A capture's pose (z-up world) meshes and draws with no --up: the file says so.
    let pose = result_dir.join("poses/000000.json");
    for (cmd, file) in [("mesh", "pose.ply"), ("picture", "pose.png")] {
        let out = softcap(&[
            "model",
            cmd,
            "human",
            "--pose",
            pose.to_str().unwrap(),
            "-o",
            dir.join(file).to_str().unwrap(),
        ]);
        assert!(
            out.status.success(),
            "model {cmd}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // An earlier run's outputs are not mixed with a new run's: refused without --overwrite.
    let capture = dir.join("capture");
    let out = softcap(&[
        "capture",
        capture.to_str().unwrap(),
        "--frames",
        "2",
        "-o",
        result_dir.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--overwrite"),
        "{err}"
    );
    // Bad frame rates and an output folder that cannot be made fail before any work,
    // naming what is wrong.
    let info = capture.join("capture.json");
    let good = std::fs::read_to_string(&info).unwrap();
    let blocker = dir.join("a_file");
    std::fs::write(&blocker, "x").unwrap();
    let cases: [(&str, Option<&str>, Vec<String>, &str); 4] = [
        (
            "fps -1 in capture.json",
            Some("{ \"fps\": -1 }"),
            vec![],
            "capture.json",
        ),
        (
            "capture.json not JSON",
            Some("fps = 25"),
            vec![],
            "capture.json",
        ),
        ("--fps 0", None, vec!["--fps".into(), "0".into()], "--fps 0"),
        (
            "-o below a file",
            None,
            vec!["-o".into(), blocker.join("out").display().to_string()],
            "cannot create the output folder",
        ),
    ];
    for (what, text, extra, expected) in cases {
        if let Some(t) = text {
            std::fs::write(&info, t).unwrap();
        }
        let mut argv: Vec<String> = vec!["capture".into(), capture.display().to_string()];
        if !extra.iter().any(|a| a == "-o") {
            argv.extend(["-o".into(), dir.join("bad_out").display().to_string()]);
        }
        argv.extend(extra);
        let out = Command::new(env!("CARGO_BIN_EXE_softcap"))
            .args(&argv)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(expected),
            "{what}: {err}"
        );
        assert!(!err.contains("panicked"), "{what}: {err}");
        std::fs::write(&info, &good).unwrap();
    }
    // Nothing was started: not even the output folder exists.
    assert!(!dir.join("bad_out").exists());
    // A second demo into the same folder replaces the first.
    let again = softcap(&["demo", "--frames", "2", "-q", "-o", dir.to_str().unwrap()]);
    let _ = again;
    let result = softcap::io::result::read_result(&result_dir.join("result.json")).unwrap();
    assert_eq!(result.frames.len(), 2);
    assert!(!dir.join("capture/images/01/000004.png").exists());
}
