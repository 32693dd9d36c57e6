//! The ceiling of a capture: the model fitted directly to the capture's true meshes
//! (`gt/meshes/<frame>.ply`, sampled as clean scans of 4,000 points all round the body),
//! with the same pipeline as `softcap capture` (initialization, tracking, global fit of
//! shape and motion), then scored like a capture: silhouette IoU in every camera
//! (held-out ones included), surface distance both ways, joint-centre error. What the
//! model's shape space allows on perfect data, against which capture figures are read.
//!
//! ```sh
//! cargo run --release --example fit_meshes -- ../shared/data/rendered/cesiumman_walk_trinocular [--frames N] [--model quadruped] [--result OUT/result.json]
//! ```
//!
//! `--result` also writes the fit as a `result.json` (for `softcap evaluate`, `softcap
//! model measure --shape`, or `examples/measure_meshes.rs`).

use std::path::PathBuf;

use rand::{SeedableRng, rngs::StdRng};
use softcap::capture::Capture;
use softcap::io::ply;
use softcap::mesh::sample_triangles;
use softcap::model::Model;
use softcap::observation::{FrameObservations, PointCloud};
use softcap::pipeline::evaluate::{JOINT_MAPS_TOML, evaluate, parse_joint_maps};
use softcap::pipeline::{CaptureOptions, ObservedSequence, reconstruct_sequence};
use softcap::skeleton::Axis;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = PathBuf::from(
        args.first()
            .map(String::as_str)
            .unwrap_or("../shared/data/rendered/cesiumman_walk_trinocular"),
    );
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
    };
    let limit: usize = flag("--frames")
        .and_then(|v| v.parse().ok())
        .unwrap_or(usize::MAX);
    let model = match flag("--model").map(String::as_str) {
        Some("quadruped") => Model::quadruped(),
        _ => Model::human(),
    }
    .with_up(Axis::Z);
    let capture = Capture::open(&root)?;
    let names: Vec<String> = capture.frames().iter().take(limit).cloned().collect();
    let mut rng = StdRng::seed_from_u64(0);
    let mut frames = Vec::with_capacity(names.len());
    for name in &names {
        let path = root.join("gt/meshes").join(format!("{name}.ply"));
        let mesh = ply::read_mesh(&path)?;
        frames.push(FrameObservations {
            points: Some(PointCloud::new(
                sample_triangles(&mesh, 4000, &mut rng),
                &path.display().to_string(),
            )?),
            ..Default::default()
        });
    }
    let mut sequence = ObservedSequence::scans(frames);
    sequence.names = names.clone();
    let t = std::time::Instant::now();
    let result = reconstruct_sequence(&sequence, &model, &CaptureOptions::default(), &mut |_| {})?;
    let maps = parse_joint_maps(
        JOINT_MAPS_TOML,
        std::path::Path::new("models/joint_maps.toml"),
    )?;
    let frames: Vec<(String, _)> = result
        .frames
        .iter()
        .map(|f| (f.name.clone(), f.pose.clone()))
        .collect();
    let e = evaluate(&capture, &model, &frames, &result.shape, &maps)?;
    println!(
        "{}: {} frames of true meshes fitted in {:.1} s",
        root.display(),
        names.len(),
        t.elapsed().as_secs_f64()
    );
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    println!(
        "IoU: capture views mean {:.3} ({:?}), held-out views mean {:.3} ({:?})",
        mean(&e.iou),
        e.iou
            .iter()
            .map(|v| (v * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>(),
        mean(&e.holdout_iou),
        e.holdout_iou
            .iter()
            .map(|v| (v * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>()
    );
    println!("{}", e.surface_summary());
    if let (Some(mean), Some(max)) = (e.joint_mean_mm, e.joint_max_mm) {
        println!(
            "joint centres: mean {mean:.1} mm, max {max:.1} mm ({} joints)",
            e.joints_matched
        );
    }
    println!(
        "shape: {}",
        softcap::io::pose::describe_shape(&model, &result.shape)
    );
    println!("frames flagged: {}", result.flagged().count());
    if let Some(path) = flag("--result") {
        let info = softcap::io::result::RunInfo {
            fps: softcap::capture::DEFAULT_FPS,
            fps_from: "default".into(),
            run: serde_json::json!({
                "command": std::env::args().collect::<Vec<_>>(),
                "observations": "the capture's true meshes, 4,000 points each",
            }),
        };
        let file = softcap::io::result::ResultFile::new(&model, &result, &info);
        let path = PathBuf::from(path);
        softcap::io::result::write_result(&path, &file)?;
        println!("{}: the fit as a result file", path.display());
    }
    Ok(())
}
