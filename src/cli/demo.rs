//! `softcap demo`: the product end to end on a capture softcap renders itself — render
//! the built-in synthetic capture ([`softcap::synthetic::scene`]), run `softcap capture`
//! on its images exactly as a user would, then score the written result against the
//! scene's truth.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::Args as ClapArgs;
use clap::Parser;
use softcap::capture::Capture;
use softcap::contour::iou;
use softcap::field::PosedModel;
use softcap::io::result::read_result;
use softcap::render::model_silhouettes;
use softcap::synthetic::scene::Scene;

use super::capture::CaptureArgs;

#[derive(ClapArgs)]
pub struct DemoArgs {
    /// Folder for the outputs: capture/ (the rendered capture), result/ (what `softcap
    /// capture` writes) and scores.json.
    #[arg(short, long, default_value = "out/demo")]
    output: PathBuf,
    /// Frames of the synthetic capture.
    #[arg(long, default_value_t = 20)]
    frames: usize,
    /// Seed of the body's shape, its motion's phases and the textures.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// No progress bars.
    #[arg(long, short)]
    quiet: bool,
}

/// The figures the demo aims at.
const JOINT_GOAL_MM: f64 = 15.0;
const SHAPE_GOAL_PERCENT: f64 = 2.0;
const HOLDOUT_GOAL_IOU: f64 = 0.9;
/// A shape coefficient further off than this means the shape fit is broken, and the
/// demo fails; between the goal and this it only reports the goal missed (thin segments
/// seen by three frontal 640 × 400 cameras are not measured to 2 % yet: BENCHMARKS.md).
const SHAPE_FAILURE_PERCENT: f64 = 12.0;

#[derive(Parser)]
struct CaptureCommand {
    #[command(flatten)]
    args: CaptureArgs,
}

pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.frames >= 2,
        "--frames {}: the demo needs at least 2 frames",
        args.frames
    );
    let out = &args.output;
    let capture_dir = out.join("capture");
    let result_dir = out.join("result");
    let scene = Scene::demo(args.frames, args.seed)?;
    println!(
        "demo: rendering a synthetic capture: {} frames at {} fps of a body whose proportions the fit does not know, {} cameras {}×{} (+ {} held out) → {}",
        args.frames,
        scene.fps,
        scene.cameras.len(),
        scene.width,
        scene.height,
        scene.holdout.len(),
        capture_dir.display()
    );
    if capture_dir.exists() {
        // The demo's own folder from an earlier run: replaced whole, so no frame of a
        // longer earlier run is left beside the new ones.
        anyhow::ensure!(
            capture_dir.join("gt").join("truth.json").is_file(),
            "{}: exists and is not a demo capture; give the demo another -o folder",
            capture_dir.display()
        );
        std::fs::remove_dir_all(&capture_dir).with_context(|| {
            format!(
                "removing the earlier demo capture {}",
                capture_dir.display()
            )
        })?;
    }
    let t = Instant::now();
    let bar = super::progress::bar(args.quiet, "rendering", args.frames);
    scene.write(&capture_dir, &|_| bar.inc(1))?;
    bar.finish_and_clear();
    let render_s = t.elapsed().as_secs_f64();
    println!(
        "demo: rendered in {render_s:.1} s; running `softcap capture {} -o {}`",
        capture_dir.display(),
        result_dir.display()
    );
    let mut argv: Vec<String> = vec![
        "capture".into(),
        capture_dir.display().to_string(),
        "-o".into(),
        result_dir.display().to_string(),
        "--keep-going".into(),
        "--overwrite".into(),
    ];
    if args.quiet {
        argv.push("--quiet".into());
    }
    let command = CaptureCommand::try_parse_from(&argv).context("the demo's capture arguments")?;
    let t = Instant::now();
    super::capture::run(command.args)?;
    let capture_s = t.elapsed().as_secs_f64();
    let scores = score(&scene, &capture_dir, &result_dir.join("result.json"))?;
    println!(
        "demo: against the truth: joint centres {:.1} mm mean ({:.1} mm worst frame), joint angles {:.1}° RMS, shape coefficients {:.2} % off at most ({:.2} % mean), held-out views IoU {:.3} (worst frame {:.3}); {} of {} frames flagged",
        scores.joint_mm,
        scores.worst_joint_mm,
        scores.angle_rms_deg,
        scores.worst_shape_percent,
        scores.mean_shape_percent,
        scores.holdout_iou,
        scores.worst_holdout_iou,
        scores.flagged,
        args.frames
    );
    println!("demo: time: rendering {render_s:.1} s, capture {capture_s:.1} s");
    let json = serde_json::json!({
        "frames": args.frames,
        "seed": args.seed,
        "joint_error_mm": scores.joint_mm,
        "worst_frame_joint_error_mm": scores.worst_joint_mm,
        "joint_angle_rms_deg": scores.angle_rms_deg,
        "shape_error_percent_max": scores.worst_shape_percent,
        "shape_error_percent_mean": scores.mean_shape_percent,
        "shape_error_percent": scores.shape_percent,
        "holdout_iou": scores.holdout_iou,
        "worst_frame_holdout_iou": scores.worst_holdout_iou,
        "flagged_frames": scores.flagged,
        "render_s": render_s,
        "capture_s": capture_s,
        "goals": { "joint_error_mm": JOINT_GOAL_MM, "shape_error_percent": SHAPE_GOAL_PERCENT, "holdout_iou": HOLDOUT_GOAL_IOU },
    });
    softcap::io::write_atomic(&out.join("scores.json"), |w| {
        w.write_all(
            serde_json::to_string_pretty(&json)
                .unwrap_or_default()
                .as_bytes(),
        )
    })?;
    println!(
        "demo: outputs in {} (open {})",
        result_dir.display(),
        result_dir.join("report.html").display()
    );
    if scores.worst_shape_percent > SHAPE_GOAL_PERCENT {
        println!(
            "demo: goal missed: a shape coefficient is {:.2} % off the truth (goal ≤ {SHAPE_GOAL_PERCENT} %)",
            scores.worst_shape_percent
        );
    }
    let mut failed = Vec::new();
    if scores.joint_mm >= JOINT_GOAL_MM {
        failed.push(format!(
            "joint error {:.1} mm (goal < {JOINT_GOAL_MM} mm)",
            scores.joint_mm
        ));
    }
    if scores.holdout_iou < HOLDOUT_GOAL_IOU {
        failed.push(format!(
            "held-out IoU {:.3} (goal ≥ {HOLDOUT_GOAL_IOU})",
            scores.holdout_iou
        ));
    }
    if scores.worst_shape_percent > SHAPE_FAILURE_PERCENT {
        failed.push(format!(
            "a shape coefficient {:.2} % off",
            scores.worst_shape_percent
        ));
    }
    if scores.flagged > 0 {
        failed.push(format!("{} frames flagged", scores.flagged));
    }
    anyhow::ensure!(
        failed.is_empty(),
        "the demo capture was not recovered: {} — see {}",
        failed.join("; "),
        out.join("scores.json").display()
    );
    Ok(())
}

struct Scores {
    joint_mm: f64,
    worst_joint_mm: f64,
    angle_rms_deg: f64,
    worst_shape_percent: f64,
    mean_shape_percent: f64,
    /// Per coefficient, by name.
    shape_percent: std::collections::BTreeMap<String, f64>,
    holdout_iou: f64,
    worst_holdout_iou: f64,
    flagged: usize,
}

/// The result file against the scene's truth.
fn score(scene: &Scene, capture_dir: &Path, result: &Path) -> anyhow::Result<Scores> {
    let model = &scene.model;
    let file = read_result(result)?;
    let (shape, frames) = file
        .poses(model)
        .map_err(|e| anyhow::anyhow!("{}: {e}", result.display()))?;
    anyhow::ensure!(
        frames.len() == scene.poses.len(),
        "{}: {} frames, the capture has {}",
        result.display(),
        frames.len(),
        scene.poses.len()
    );
    let holdout = Capture::open(&capture_dir.join("gt").join("holdout"))?;
    let joints = model.skeleton().joints().len();
    let mut joint_errors = Vec::new();
    let mut angle_sq = (0.0, 0usize);
    let mut ious = Vec::new();
    let root_angles = model.skeleton().joints()[0].dofs.len();
    for ((name, fitted), truth) in frames.iter().zip(&scene.poses) {
        let a = PosedModel::new(model, fitted, &shape);
        let b = PosedModel::new(model, truth, &scene.shape);
        joint_errors.push(
            (0..joints)
                .map(|j| (a.joint_position(j) - b.joint_position(j)).norm())
                .sum::<f64>()
                / joints as f64
                * 1e3,
        );
        for (x, y) in fitted.angles.iter().zip(&truth.angles).skip(root_angles) {
            angle_sq.0 += (x - y).to_degrees().powi(2);
            angle_sq.1 += 1;
        }
        let masks = holdout
            .load_masks(name)?
            .with_context(|| format!("{}: no held-out masks", holdout.root().display()))?;
        let views: Vec<_> = holdout
            .calibration()
            .cameras()
            .zip(&masks)
            .map(|(c, m)| (c, m.width(), m.height()))
            .collect();
        let silhouettes = model_silhouettes(&a, &views, softcap::pipeline::quality::SCORING_VOXEL);
        let frame_iou = silhouettes
            .iter()
            .zip(&masks)
            .map(|(s, m)| iou(s, m))
            .sum::<f64>()
            / masks.len() as f64;
        ious.push(frame_iou);
    }
    let shape_errors: Vec<f64> = shape
        .coefficients
        .iter()
        .zip(&scene.shape.coefficients)
        .map(|(f, t)| (f / t - 1.0).abs() * 100.0)
        .collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    Ok(Scores {
        joint_mm: mean(&joint_errors),
        worst_joint_mm: joint_errors.iter().copied().fold(0.0, f64::max),
        angle_rms_deg: (angle_sq.0 / angle_sq.1.max(1) as f64).sqrt(),
        worst_shape_percent: shape_errors.iter().copied().fold(0.0, f64::max),
        mean_shape_percent: mean(&shape_errors),
        shape_percent: model.layout().names()[model.layout().pose_len()..]
            .iter()
            .cloned()
            .zip(shape_errors.iter().copied())
            .collect(),
        holdout_iou: mean(&ious),
        worst_holdout_iou: ious.iter().copied().fold(1.0, f64::min),
        flagged: file.frames.iter().filter(|f| !f.trusted).count(),
    })
}
