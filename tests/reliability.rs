//! A run killed after its initialization and resumed ends with the files of a run that
//! was never interrupted, byte for byte (but for timings and the command line); a run
//! stopped by SIGTERM exits with status 130 and says what it saved; the same run on
//! another number of threads agrees within 1e-9; no number is NaN.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn softcap(dir: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_softcap"));
    c.args(args)
        .current_dir(dir)
        .env("RUST_BACKTRACE", "0")
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

fn run(dir: &Path, args: &[&str]) {
    let out = softcap(dir, args).output().expect("run softcap");
    assert!(
        out.status.success(),
        "softcap {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Four frames of the trinocular CesiumMan capture, masks included, into `dir/cap`.
fn capture(dir: &Path) {
    common::copy_capture("rendered/cesiumman_walk_trinocular", dir, 4);
}

/// result.json without what may differ between runs: timings and the command line.
fn result(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("result.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let o = v.as_object_mut().unwrap();
    o.remove("timings_s");
    o["run"].as_object_mut().unwrap().remove("command");
    o["run"]["options"]
        .as_object_mut()
        .unwrap()
        .remove("threads");
    v
}

/// Every file under `dir` but result.json and report.html (which state timings), by
/// relative path.
fn files(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if !["result.json", "report.html"]
                .contains(&p.file_name().unwrap().to_str().unwrap())
            {
                out.push((
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

/// The largest relative difference between the numbers of two JSON values of one shape.
fn max_relative(a: &serde_json::Value, b: &serde_json::Value, at: &str) -> f64 {
    use serde_json::Value;
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!(x.is_finite() && y.is_finite(), "{at}: {x} {y}");
            (x - y).abs() / x.abs().max(y.abs()).max(1e-300)
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{at}");
            x.iter()
                .zip(y)
                .enumerate()
                .map(|(i, (x, y))| max_relative(x, y, &format!("{at}[{i}]")))
                .fold(0.0, f64::max)
        }
        (Value::Object(x), Value::Object(y)) => {
            assert_eq!(
                x.keys().collect::<Vec<_>>(),
                y.keys().collect::<Vec<_>>(),
                "{at}"
            );
            x.iter()
                .map(|(k, v)| max_relative(v, &y[k], &format!("{at}.{k}")))
                .fold(0.0, f64::max)
        }
        _ => {
            assert_eq!(a, b, "{at}");
            0.0
        }
    }
}

#[test]
fn a_killed_run_resumes_to_the_same_files_and_threads_do_not_change_the_result() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("reliability");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    capture(&dir);

    run(
        &dir,
        &["capture", "cap", "--threads", "2", "-q", "-o", "whole"],
    );
    let whole = result(&dir.join("whole"));
    assert_eq!(whole["status"], "trusted");

    // Killed (SIGKILL: nothing is saved at the end) once the initialization is saved.
    let mut child = softcap(
        &dir,
        &["capture", "cap", "--threads", "2", "-q", "-o", "cut"],
    )
    .spawn()
    .expect("start softcap");
    let checkpoint = dir.join("cut/checkpoint.json");
    let start = Instant::now();
    while !checkpoint.exists() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before it saved a checkpoint"
        );
        assert!(start.elapsed() < Duration::from_secs(600));
        std::thread::sleep(Duration::from_millis(10));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let partial = result(&dir.join("cut"));
    assert_eq!(partial["complete"], false);
    assert_eq!(partial["status"], "unfinished");
    run(
        &dir,
        &[
            "capture",
            "cap",
            "--threads",
            "2",
            "-q",
            "--resume",
            "-o",
            "cut",
        ],
    );
    assert!(!checkpoint.exists(), "a finished run leaves no checkpoint");
    assert_eq!(result(&dir.join("cut")), whole, "result.json differs");
    let (a, b) = (files(&dir.join("whole")), files(&dir.join("cut")));
    assert_eq!(
        a.iter().map(|(p, _)| p).collect::<Vec<_>>(),
        b.iter().map(|(p, _)| p).collect::<Vec<_>>()
    );
    for ((path, x), (_, y)) in a.iter().zip(&b) {
        assert!(x == y, "{} differs", path.display());
    }

    // SIGTERM during the initialization: exit 130, saying that nothing was saved yet.
    let child = softcap(&dir, &["capture", "cap", "-q", "-o", "term"])
        .spawn()
        .expect("start softcap");
    std::thread::sleep(Duration::from_millis(1500));
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(
        stderr.contains("interrupted during initialization: nothing was saved"),
        "{stderr}"
    );
    assert!(!dir.join("term/checkpoint.json").exists());

    run(
        &dir,
        &["capture", "cap", "--threads", "1", "-q", "-o", "one"],
    );
    let d = max_relative(&whole, &result(&dir.join("one")), "result");
    assert!(d <= 1e-9, "1 thread against 2: relative difference {d:e}");
}

/// A run resumed in the middle of tracking (from the checkpoint an interruption after a
/// given frame leaves) ends exactly as the uninterrupted run: the tracked frames' state,
/// their failures included, carries the rest of the sequence as it did.
#[test]
fn a_run_resumed_in_the_middle_of_tracking_ends_as_the_uninterrupted_run() {
    use softcap::pipeline::{Checkpoint, FrameState};
    use softcap::{CaptureOptions, Progress, capture::Capture, model::Model, reconstruct};

    let capture = Capture::open(&common::shared("rendered/cesiumman_walk_trinocular")).unwrap();
    let model = Model::human().with_up(softcap::skeleton::Axis::Z);
    let options = CaptureOptions {
        max_frames: Some(14),
        threads: Some(2),
        ..CaptureOptions::default()
    };
    let mut checkpoint: Option<Checkpoint> = None;
    let mut order: Vec<(usize, FrameState)> = Vec::new();
    let whole = reconstruct(&capture, &model, &options, &mut |p| match p {
        Progress::Checkpoint(c) => checkpoint = Some(c.clone()),
        Progress::Tracked { index, state, .. } => order.push((index, state.clone())),
        _ => {}
    })
    .unwrap();
    let mut cut = checkpoint.expect("a checkpoint after initialization");
    let initialized = cut.tracked_count();
    // Interrupted after the initialization's frames and three more.
    let kept = initialized + 3;
    assert!(kept < order.len(), "{kept} of {} frames", order.len());
    for (index, state) in &order[initialized..kept] {
        cut.tracked[*index] = Some(state.clone());
    }
    // Through the file, as --resume reads it.
    let text = serde_json::to_string(&cut).unwrap();
    let resumed = reconstruct(
        &capture,
        &model,
        &CaptureOptions {
            resume: Some(serde_json::from_str(&text).unwrap()),
            ..options
        },
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(
        format!("{:?}", resumed.frames),
        format!("{:?}", whole.frames)
    );
    assert_eq!(resumed.shape, whole.shape);
    assert_eq!(resumed.initialization, whole.initialization);
    assert_eq!(
        format!("{:?}", resumed.sequence_flags),
        format!("{:?}", whole.sequence_flags)
    );
}
