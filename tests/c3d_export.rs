//! Joint centres exported as C3D (`joints.c3d`) read back by third-party readers: ezc3d
//! (Python), the reader OpenSim builds on, and the `c3dio` crate. The test installs ezc3d
//! with pip into the target folder when it is missing (Python 3 and pip are needed).

use std::path::{Path, PathBuf};
use std::process::Command;

use rand::{SeedableRng, rngs::StdRng};
use softcap::io::c3d::write_c3d;
use softcap::io::motion::{Motion, y_up_from_world};
use softcap::model::Model;
use softcap::pose::Shape;
use softcap::skeleton::Axis;
use softcap::synthetic::smooth_motion;

/// Python and a site folder where `import ezc3d` works.
fn python_with_ezc3d() -> (String, PathBuf) {
    let site = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("py");
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    let has = |site: &Path| {
        Command::new(&python)
            .env("PYTHONPATH", site)
            .args(["-c", "import ezc3d"])
            .status()
            .is_ok_and(|s| s.success())
    };
    if !has(&site) {
        let status = Command::new(&python)
            .args(["-m", "pip", "install", "--quiet", "--target"])
            .arg(&site)
            .arg("ezc3d")
            .status()
            .expect("this test needs Python 3 with pip (python3 -m pip)");
        assert!(status.success(), "pip install ezc3d failed");
    }
    (python, site)
}

/// The human model in a z-up world, a non-neutral shape, 7 frames at 25 fps named from
/// `000010`.
fn fixture() -> (Model, Motion) {
    let model = Model::human().with_up(Axis::Z);
    let mut rng = StdRng::seed_from_u64(4);
    let shape = Shape {
        coefficients: (0..model.layout().shape_len())
            .map(|k| if k % 2 == 0 { 1.06 } else { 0.95 })
            .collect(),
    };
    let poses = smooth_motion(&model, &mut rng, 7, 25.0, 0.4);
    let motion = Motion {
        shape,
        frames: poses
            .into_iter()
            .enumerate()
            .map(|(k, p)| (format!("{:06}", 10 + k), p))
            .collect(),
        fps: 25.0,
    };
    (model, motion)
}

/// Every joint centre of `motion` per frame, y up, millimetres.
fn expected_mm(model: &Model, motion: &Motion) -> Vec<Vec<[f64; 3]>> {
    let turn = y_up_from_world(model.up());
    (0..motion.frames.len())
        .map(|k| {
            motion
                .joint_positions(model, k)
                .iter()
                .map(|p| (turn * p.coords * 1000.0).into())
                .collect()
        })
        .collect()
}

#[test]
fn c3d_reads_back_in_ezc3d_and_c3dio() {
    let (model, motion) = fixture();
    let names: Vec<&str> = model
        .skeleton()
        .joints()
        .iter()
        .map(|j| j.name.as_str())
        .collect();
    let expected = expected_mm(&model, &motion);
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("c3d_export");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("joints.c3d");
    write_c3d(&path, &model, &motion).unwrap();

    let (python, site) = python_with_ezc3d();
    let script = r#"
import json, sys
import ezc3d
c = ezc3d.c3d(sys.argv[1])
p = c["parameters"]["POINT"]
points = c["data"]["points"]  # 4 x points x frames, homogeneous
print(json.dumps({
    "header_points": c["header"]["points"]["size"],
    "header_rate": c["header"]["points"]["frame_rate"],
    "first": c["header"]["points"]["first_frame"],
    "last": c["header"]["points"]["last_frame"],
    "used": int(p["USED"]["value"][0]),
    "frames": int(p["FRAMES"]["value"][0]),
    "rate": float(p["RATE"]["value"][0]),
    "units": p["UNITS"]["value"],
    "labels": p["LABELS"]["value"],
    "x_screen": p["X_SCREEN"]["value"],
    "y_screen": p["Y_SCREEN"]["value"],
    "shape": list(points.shape),
    "points": [[[float(points[a, j, k]) for a in range(3)] for j in range(points.shape[1])]
               for k in range(points.shape[2])],
}))
"#;
    let out = Command::new(&python)
        .env("PYTHONPATH", &site)
        .args(["-c", script])
        .arg(&path)
        .output()
        .expect("run python3");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let read: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(read["header_points"], names.len());
    assert_eq!(read["used"], names.len());
    assert_eq!(read["frames"], 7);
    assert_eq!(read["rate"], 25.0);
    assert_eq!(read["header_rate"], 25.0);
    // ezc3d counts the header's frames from 0.
    assert_eq!(
        read["last"].as_u64().unwrap() - read["first"].as_u64().unwrap(),
        6
    );
    assert_eq!(read["units"], serde_json::json!(["mm"]));
    assert_eq!(read["x_screen"], serde_json::json!(["+X"]));
    assert_eq!(read["y_screen"], serde_json::json!(["+Y"]));
    let labels: Vec<&str> = read["labels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l.as_str().unwrap())
        .collect();
    assert_eq!(labels, names);
    assert_eq!(read["shape"], serde_json::json!([4, names.len(), 7]));
    let mut worst = 0.0f64;
    for (k, frame) in read["points"].as_array().unwrap().iter().enumerate() {
        for (j, p) in expected[k].iter().enumerate() {
            for a in 0..3 {
                let d = (frame[j][a].as_f64().unwrap() - p[a]).abs();
                worst = worst.max(d);
                assert!(d < 0.1, "ezc3d frame {k} joint {}: {d} mm", names[j]);
            }
        }
    }
    eprintln!("ezc3d: largest deviation {worst:.2e} mm");
    assert!(worst < 1e-3, "ezc3d: {worst} mm");

    let c3d = c3dio::C3d::load_path(path).unwrap();
    assert_eq!(c3d.points.labels, names);
    assert_eq!(c3d.points.frame_rate, 25.0);
    assert_eq!((c3d.points.rows(), c3d.points.cols()), (7, names.len()));
    let mut worst = 0.0f64;
    for (k, frame) in expected.iter().enumerate() {
        for (j, p) in frame.iter().enumerate() {
            for (got, want) in c3d.points[k][j].point.iter().zip(p) {
                let d = (*got as f64 - want).abs();
                worst = worst.max(d);
                assert!(d < 0.1, "c3dio frame {k} joint {}: {d} mm", names[j]);
            }
        }
    }
    eprintln!("c3dio: largest deviation {worst:.2e} mm");
    assert!(worst < 1e-3, "c3dio: {worst} mm");
}

#[test]
fn an_empty_motion_or_a_bad_frame_rate_names_the_file() {
    let model = Model::human();
    let motion = Motion {
        shape: model.neutral_shape(),
        frames: vec![("0".into(), model.rest_pose())],
        fps: 0.0,
    };
    let path = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("bad.c3d");
    let err = write_c3d(&path, &model, &motion).unwrap_err().to_string();
    assert!(
        err.contains("bad.c3d") && err.contains("frame rate"),
        "{err}"
    );
    let empty = Motion {
        frames: Vec::new(),
        fps: 30.0,
        ..motion
    };
    let err = write_c3d(&path, &model, &empty).unwrap_err().to_string();
    assert!(
        err.contains("bad.c3d") && err.contains("no frames"),
        "{err}"
    );
    assert!(!path.exists());
}
