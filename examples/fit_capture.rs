//! The capture figures: `softcap capture`'s pipeline ([`reconstruct`]) on a capture
//! folder, once with tracking alone and once with the global fit of shape and motion
//! (the default), each scored against the capture's ground truth (`gt/`, which fitting
//! never reads): IoU in the capture's views and in the held-out ones, surface distance
//! both ways, joint-centre error, frames flagged, and the time per stage.
//!
//! ```sh
//! cargo run --release --example fit_capture -- ../shared/data/rendered/riggedfigure_walk_tri_plus2 [--frames N] [--model quadruped|FILE] [--global-only] [--shape-prior S]
//! ```
//!
//! `--global-only` runs the default pipeline only (not tracking alone first);
//! `--shape-prior S` sets the global fit's shape stiffness (`softcap capture
//! --shape-prior`).

use std::path::PathBuf;

use softcap::capture::Capture;
use softcap::model::Model;
use softcap::pipeline::evaluate::{Evaluation, JOINT_MAPS_TOML, evaluate, parse_joint_maps};
use softcap::pipeline::{CaptureOptions, Reconstruction, reconstruct};
use softcap::skeleton::Axis;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = PathBuf::from(
        args.first()
            .map(String::as_str)
            .unwrap_or("../shared/data/rendered/riggedfigure_walk_tri_plus2"),
    );
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
    };
    let model = match flag("--model").map(String::as_str) {
        Some("quadruped") => Model::quadruped(),
        Some(m) if m != "human" => Model::from_toml_file(std::path::Path::new(m))?,
        _ => Model::human(),
    }
    .with_up(Axis::Z);
    let capture = Capture::open(&root)?;
    let maps = parse_joint_maps(
        JOINT_MAPS_TOML,
        std::path::Path::new("models/joint_maps.toml"),
    )?;
    let max_frames = flag("--frames").and_then(|v| v.parse().ok());
    println!("{}", root.display());
    println!(
        "run | IoU capture views | IoU held-out views | truth→skin mean / p90 (mm) | skin→truth mean / p90 (mm) | joints mean / max (mm) | flagged | s per frame"
    );
    let mut held_out: Vec<Vec<f64>> = Vec::new();
    let runs: &[(&str, bool)] = if args.iter().any(|a| a == "--global-only") {
        &[("with the global fit", true)]
    } else {
        &[("tracking alone", false), ("with the global fit", true)]
    };
    for &(label, global) in runs {
        let mut defaults = CaptureOptions::default();
        if let (Some(s), Some(g)) = (flag("--shape-prior"), defaults.global.as_mut()) {
            g.fit.shape_prior_stiffness = s.parse()?;
        }
        let options = CaptureOptions {
            max_frames,
            global: if global {
                defaults.global.clone()
            } else {
                None
            },
            ..defaults
        };
        let result = reconstruct(&capture, &model, &options, &mut |_| {})?;
        let frames: Vec<_> = result
            .frames
            .iter()
            .map(|f| (f.name.clone(), f.pose.clone()))
            .collect();
        let e = evaluate(&capture, &model, &frames, &result.shape, &maps)?;
        row(label, &result, &e);
        held_out.push(
            e.frames
                .iter()
                .map(|f| f.holdout_iou.iter().sum::<f64>() / f.holdout_iou.len().max(1) as f64)
                .collect(),
        );
    }
    if let [tracking, global] = held_out.as_slice() {
        let worse = tracking
            .iter()
            .zip(global)
            .filter(|(t, g)| **g < **t - 0.01)
            .count();
        println!(
            "frames whose held-out IoU the global fit lowered by more than 0.01: {worse} of {}",
            tracking.len()
        );
    }
    Ok(())
}

fn row(label: &str, r: &Reconstruction, e: &Evaluation) {
    let list = |v: &[f64]| {
        if v.is_empty() {
            "–".to_string()
        } else {
            v.iter()
                .map(|x| format!("{x:.3}"))
                .collect::<Vec<_>>()
                .join(" / ")
        }
    };
    let n = r.frames.len().max(1) as f64;
    println!(
        "{label} | {} | {} | {:.1} / {:.1} | {:.1} / {:.1} | {} | {} of {} | {:.2} ({})",
        list(&e.iou),
        list(&e.holdout_iou),
        e.truth_to_skin.mean_mm,
        e.truth_to_skin.p90_mm,
        e.skin_to_truth.mean_mm,
        e.skin_to_truth.p90_mm,
        match (e.joint_mean_mm, e.joint_max_mm) {
            (Some(a), Some(b)) => format!("{a:.1} / {b:.1}"),
            _ => "–".into(),
        },
        r.flagged().count(),
        r.frames.len(),
        r.timings.total_s / n,
        r.timings.per_frame(r.frames.len()),
    );
}
