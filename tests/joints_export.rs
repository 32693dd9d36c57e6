//! Joint centres exported for biomechanics tools (`joints.trc`, `joints.csv`) read back
//! by third-party readers: pandas, reading the TRC as Pose2Sim does (tab-separated, the
//! marker names on the fourth line, data from the sixth), and Python's `csv` module.
//! The test installs pandas with pip into the target folder when it is missing (Python 3
//! and pip are needed).

use std::path::{Path, PathBuf};
use std::process::Command;

use rand::{SeedableRng, rngs::StdRng};
use softcap::io::joints::{write_csv, write_trc};
use softcap::io::motion::{Motion, y_up_from_world};
use softcap::model::Model;
use softcap::pose::Shape;
use softcap::skeleton::Axis;
use softcap::synthetic::smooth_motion;

fn python_with_pandas() -> (String, PathBuf) {
    let site = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("py");
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    let has = |site: &Path| {
        Command::new(&python)
            .env("PYTHONPATH", site)
            .args(["-c", "import pandas"])
            .status()
            .is_ok_and(|s| s.success())
    };
    if !has(&site) {
        let status = Command::new(&python)
            .args(["-m", "pip", "install", "--quiet", "--target"])
            .arg(&site)
            .arg("pandas")
            .status()
            .expect("this test needs Python 3 with pip (python3 -m pip)");
        assert!(status.success(), "pip install pandas failed");
    }
    (python, site)
}

#[test]
fn trc_and_csv_read_back_by_third_party_readers() {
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
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("joints_export");
    std::fs::create_dir_all(&dir).unwrap();
    let (trc, csv) = (dir.join("joints.trc"), dir.join("joints.csv"));
    write_trc(&trc, &model, &motion).unwrap();
    write_csv(&csv, &model, &motion).unwrap();

    let (python, site) = python_with_pandas();
    let script = r#"
import csv, json, sys
import pandas as pd
trc, csv_path = sys.argv[1], sys.argv[2]
with open(trc) as f:
    lines = f.read().split("\n")
header = dict(zip(lines[1].split("\t"), lines[2].split("\t")))
markers = [m for m in lines[3].split("\t")[2:] if m]
data = pd.read_csv(trc, sep="\t", skiprows=5, header=None)
frames = [[[float(row[2 + 3 * j + a]) for a in range(3)] for j in range(len(markers))]
          for _, row in data.iterrows()]
times = [float(t) for t in data[1]]
with open(csv_path) as f:
    rows = list(csv.DictReader(f))
csv_frames = [[[float(r[f"{m}_{a}"]) for a in "xyz"] for m in markers] for r in rows]
print(json.dumps({"header": header, "markers": markers, "frames": frames, "times": times,
                  "csv_names": [r["frame"] for r in rows], "csv_frames": csv_frames}))
"#;
    let out = Command::new(&python)
        .env("PYTHONPATH", &site)
        .args(["-c", script])
        .arg(&trc)
        .arg(&csv)
        .output()
        .expect("run python3");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let read: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let header = &read["header"];
    assert_eq!(header["DataRate"], "25");
    assert_eq!(header["NumFrames"], "7");
    assert_eq!(header["Units"], "m");
    let names: Vec<&str> = model
        .skeleton()
        .joints()
        .iter()
        .map(|j| j.name.as_str())
        .collect();
    let markers: Vec<&str> = read["markers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m.as_str().unwrap())
        .collect();
    assert_eq!(markers, names);
    let turn = y_up_from_world(Axis::Z);
    for key in ["frames", "csv_frames"] {
        let frames = read[key].as_array().unwrap();
        assert_eq!(frames.len(), 7, "{key}");
        for (k, frame) in frames.iter().enumerate() {
            for (j, p) in motion.joint_positions(&model, k).iter().enumerate() {
                let expected = turn * p.coords;
                let got = &frame[j];
                for a in 0..3 {
                    let d = (got[a].as_f64().unwrap() - expected[a]).abs();
                    assert!(d < 1e-4, "{key} frame {k} joint {}: {d} m", names[j]);
                }
            }
        }
    }
    let times: Vec<f64> = read["times"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_f64().unwrap())
        .collect();
    assert!((times[3] - 3.0 / 25.0).abs() < 1e-9, "{times:?}");
    assert_eq!(read["csv_names"][0], "000010");
}

#[test]
fn an_empty_motion_or_a_bad_frame_rate_names_the_file() {
    let model = Model::human();
    let motion = Motion {
        shape: model.neutral_shape(),
        frames: vec![("0".into(), model.rest_pose())],
        fps: 0.0,
    };
    let path = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("bad.trc");
    let err = write_trc(&path, &model, &motion).unwrap_err().to_string();
    assert!(
        err.contains("bad.trc") && err.contains("frame rate"),
        "{err}"
    );
    let empty = Motion {
        frames: Vec::new(),
        fps: 30.0,
        ..motion
    };
    let err = write_csv(&path, &model, &empty).unwrap_err().to_string();
    assert!(err.contains("no frames"), "{err}");
}
