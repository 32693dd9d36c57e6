//! `softcap evaluate`: a result against a capture's ground truth (`gt/`).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args as ClapArgs;
use softcap::capture::Capture;
use softcap::io::result::read_result;
use softcap::pipeline::evaluate::{JOINT_MAPS_TOML, evaluate, parse_joint_maps};

use super::fit::Up;

#[derive(ClapArgs)]
pub struct EvaluateArgs {
    /// Capture folder with a gt/ folder (meshes/, joints.json, holdout/).
    capture: PathBuf,
    /// The result.json of `softcap capture`.
    result: PathBuf,
    /// Model file, or `human` / `quadruped` (default: the one the result names).
    #[arg(long)]
    model: Option<PathBuf>,
    /// The world's up axis (default: the result's).
    #[arg(long, value_enum)]
    up: Option<Up>,
    /// Joint maps (TOML, the layout of models/joint_maps.toml) from the character's
    /// joints in gt/joints.json to the model's; default: the shipped maps.
    #[arg(long)]
    joint_map: Option<PathBuf>,
    /// Also write the scores as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// A reference's 3-D keypoints of the same capture (a TRC file, e.g. Pose2Sim's
    /// pose-3d/*.trc): joint centres and reprojection compared with it instead of gt/.
    #[arg(long)]
    reference: Option<PathBuf>,
    /// For each world axis x, y, z, the reference file's column, optionally negated:
    /// `Z,X,Y` for Pose2Sim's TRC of a z-up world, `X,-Z,Y` for softcap's own joints.trc.
    #[arg(long, default_value = "X,Y,Z", allow_hyphen_values = true)]
    reference_axes: String,
    /// Also write overlays of the fit on every capture and held-out camera here
    /// (<dir>/<camera>/<frame>.png; fitted outline green, true mask red).
    #[arg(long)]
    overlays: Option<PathBuf>,
}

pub fn run(args: EvaluateArgs) -> anyhow::Result<()> {
    let result = read_result(&args.result)?;
    let model_arg = args
        .model
        .clone()
        .unwrap_or_else(|| PathBuf::from(&result.model));
    let up = match (args.up, result.up.as_str()) {
        (Some(u), _) => u.into(),
        (None, "y") => softcap::skeleton::Axis::Y,
        _ => softcap::skeleton::Axis::Z,
    };
    let model = super::load_model(&model_arg)?.with_up(up);
    let (shape, frames) = result
        .poses(&model)
        .map_err(|e| anyhow::anyhow!("{}: {e}", args.result.display()))?;
    let capture = super::progress::open_capture(false, &args.capture)?;
    let maps = match &args.joint_map {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| p.display().to_string())?;
            parse_joint_maps(&text, p)?
        }
        None => parse_joint_maps(
            JOINT_MAPS_TOML,
            std::path::Path::new("models/joint_maps.toml"),
        )?,
    };
    if let Some(reference) = &args.reference {
        return compare_reference(&args, reference, &capture, &model, &frames, &shape, &maps);
    }
    let e = evaluate(&capture, &model, &frames, &shape, &maps)?;
    let views = |names: &[String], v: &[f64]| {
        names
            .iter()
            .zip(v)
            .map(|(n, v)| format!("{n} {v:.3}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!("{} frames of {}", e.frames.len(), args.capture.display());
    println!("IoU, capture views: {}", views(&e.cameras, &e.iou));
    if !e.holdout_cameras.is_empty() {
        println!(
            "IoU, held-out views: {}",
            views(&e.holdout_cameras, &e.holdout_iou)
        );
    }
    if e.truth_to_skin.count > 0 {
        println!("{}", e.surface_summary());
    }
    match (&e.joint_map, e.joint_mean_mm, e.joint_max_mm) {
        (Some(map), Some(mean), Some(max)) => println!(
            "joint centres ({} joints, map `{map}`): mean {mean:.1} mm, max {max:.1} mm",
            e.joints_matched
        ),
        _ => println!(
            "joint centres: not scored (no joint map matches gt/joints.json; pass --joint-map)"
        ),
    }
    let flagged = result.frames.iter().filter(|f| !f.trusted).count();
    println!(
        "frames flagged by the fit: {flagged} of {}",
        result.frames.len()
    );
    if let Some(dir) = &args.overlays {
        let holdout_dir = args.capture.join("gt/holdout");
        let holdout = holdout_dir
            .join("intri.yml")
            .is_file()
            .then(|| Capture::open(&holdout_dir))
            .transpose()?;
        for (name, pose) in &frames {
            let posed = softcap::field::PosedModel::new(&model, pose, &shape);
            super::write_overlays(dir, &capture, &posed, name)?;
            if let Some(h) = &holdout {
                super::write_overlays(dir, h, &posed, name)?;
            }
        }
        println!("overlays in {}", dir.display());
    }
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&e)?;
        softcap::io::write_atomic(path, |w| w.write_all(text.as_bytes()))?;
    }
    Ok(())
}

/// `--reference`: agreement with another system's 3-D keypoints.
fn compare_reference(
    args: &EvaluateArgs,
    reference: &std::path::Path,
    capture: &Capture,
    model: &softcap::model::Model,
    frames: &[(String, softcap::pose::Pose)],
    shape: &softcap::pose::Shape,
    maps: &std::collections::BTreeMap<String, softcap::pipeline::evaluate::JointMap>,
) -> anyhow::Result<()> {
    use softcap::pipeline::detections::{DetectionOptions, Detections};
    use softcap::pipeline::reference::{Axes, Reference, compare};
    let axes: Axes = args
        .reference_axes
        .parse()
        .map_err(|e| anyhow::anyhow!("--reference-axes {e}"))?;
    let reference = Reference::read(reference, axes)?;
    let detections =
        Detections::from_capture(capture, model, DetectionOptions::default(), &mut |n| {
            eprintln!("  note: {n}")
        })?;
    let a = compare(&reference, model, frames, shape, maps, detections.as_ref())?;
    println!(
        "{} frames against {} (map `{}`)",
        a.frames,
        reference.path.display(),
        a.joint_map
    );
    println!(
        "joint centres: mean {:.1} mm, max {:.1} mm over {} joints",
        a.mean_mm,
        a.max_mm,
        a.joints.len()
    );
    for j in &a.joints {
        let px = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.1}"));
        println!(
            "  {:<12} {:<10} mean {:6.1} mm  max {:6.1} mm   reprojection {} px (reference {} px)",
            j.joint,
            j.marker,
            j.mean_mm,
            j.max_mm,
            px(j.model_px),
            px(j.reference_px)
        );
    }
    match (a.model_px, a.reference_px) {
        (Some((m, n)), Some((r, _))) => println!(
            "reprojection to the detector's keypoints ({n}): model joints {m:.1} px, reference markers {r:.1} px"
        ),
        (Some((m, n)), None) => {
            println!("reprojection to the detector's keypoints ({n}): model joints {m:.1} px")
        }
        _ => println!("reprojection: not measured (the capture has no keypoints)"),
    }
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&a)?;
        softcap::io::write_atomic(path, |w| w.write_all(text.as_bytes()))?;
    }
    Ok(())
}
