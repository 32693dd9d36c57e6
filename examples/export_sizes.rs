//! Size and write time of every output of a long result: a synthetic 300-frame motion of
//! the human model (z-up world, 3 cameras' worth of statistics) written by
//! `io::outputs::write_outputs`, with meshes.
//!
//! `cargo run --release --example export_sizes -- [FRAMES]`

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use rand::{SeedableRng, rngs::StdRng};
use softcap::io::outputs::{OutputOptions, write_outputs};
use softcap::io::result::RunInfo;
use softcap::model::Model;
use softcap::pipeline::{Agreement, FrameResult, InitReport, PointSource, Reconstruction, Timings};
use softcap::skeleton::Axis;

fn size(path: &Path) -> u64 {
    if path.is_dir() {
        std::fs::read_dir(path)
            .map(|d| d.flatten().map(|e| size(&e.path())).sum())
            .unwrap_or(0)
    } else {
        path.metadata().map(|m| m.len()).unwrap_or(0)
    }
}

fn main() -> anyhow::Result<()> {
    let frames: usize = std::env::args()
        .nth(1)
        .map(|a| a.parse())
        .transpose()?
        .unwrap_or(300);
    let model = Model::human().with_up(Axis::Z);
    let mut rng = StdRng::seed_from_u64(2);
    let poses = softcap::synthetic::smooth_motion(&model, &mut rng, frames, 25.0, 0.4);
    let cameras: Vec<String> = ["01", "02", "03"].map(String::from).to_vec();
    let reconstruction = Reconstruction {
        model: model.name.clone(),
        shape: model.neutral_shape(),
        frames: poses
            .into_iter()
            .enumerate()
            .map(|(k, pose)| FrameResult {
                name: format!("{k:06}"),
                pose,
                source: PointSource::Stereo,
                points: 15_000,
                rays: vec![1000; 3],
                tracking_iterations: 8,
                tracking_agreement: None,
                agreement: Agreement {
                    iou: vec![Some(0.9); 3],
                    point_masks: false,
                    inliers: Some(0.95),
                    keypoints: None,
                    uncovered: vec![Some(0.02); 3],
                    protrusion: Vec::new(),
                },
                residual_rms: BTreeMap::from([
                    ("points".into(), 0.05),
                    ("silhouette".into(), 0.08),
                ]),
                reinitialized: false,
                flags: Vec::new(),
                joint_views: vec![3; model.segments().len()],
            })
            .collect(),
        cameras,
        initialization: InitReport {
            frame: "000000".into(),
            clicks: None,
            hypotheses: Vec::new(),
            score: 0.9,
        },
        sequence_flags: Vec::new(),
        notes: Vec::new(),
        timings: Timings::default(),
        global_iterations: 10,
    };
    let dir = std::env::temp_dir().join(format!("softcap-export-sizes-{}", std::process::id()));
    let info = RunInfo {
        fps: 25.0,
        fps_from: "--fps".into(),
        run: serde_json::json!({}),
    };
    let options = OutputOptions {
        meshes: true,
        ..OutputOptions::default()
    };
    // Each report comes after the work it names: the time since the previous report is
    // that output's.
    let mut times: Vec<(String, f64)> = Vec::new();
    let mut last = Instant::now();
    let start = Instant::now();
    write_outputs(
        &dir,
        &model,
        &reconstruction,
        None,
        &info,
        &options,
        &mut |what, _, _| {
            let dt = last.elapsed().as_secs_f64();
            last = Instant::now();
            match times.last_mut() {
                Some((w, t)) if w == what => *t += dt,
                _ => times.push((what.to_string(), dt)),
            }
        },
    )?;
    let result_s = last.elapsed().as_secs_f64();
    let total = start.elapsed().as_secs_f64();
    println!("{frames} frames, written in {total:.1} s:");
    println!("| output | size | write time |\n|---|---|---|");
    for (what, seconds) in &times {
        println!(
            "| {what} | {:.2} MB | {seconds:.2} s |",
            size(&dir.join(what)) as f64 / 1e6
        );
    }
    // result.json is written last and not reported by progress.
    println!(
        "| result.json | {:.2} MB | {result_s:.2} s |",
        size(&dir.join("result.json")) as f64 / 1e6
    );
    std::fs::remove_dir_all(&dir)?;
    Ok(())
}
