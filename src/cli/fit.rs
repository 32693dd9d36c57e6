//! `softcap fit`: fit a model to one point cloud.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args as ClapArgs, ValueEnum};
use softcap::fit::{FitOptions, Frame, SequenceLayout, fit};
use softcap::io::{ply, pose as pose_io};
use softcap::observation::PointCloud;
use softcap::pose::Pose;
use softcap::skeleton::Axis;

/// The world's up axis.
#[derive(Clone, Copy, ValueEnum)]
pub enum Up {
    Y,
    Z,
}

impl From<Up> for Axis {
    fn from(u: Up) -> Axis {
        match u {
            Up::Y => Axis::Y,
            Up::Z => Axis::Z,
        }
    }
}

#[derive(ClapArgs)]
pub struct FitArgs {
    /// Point cloud (PLY, world frame, metres).
    cloud: PathBuf,
    /// Model file, or `human` / `quadruped`.
    #[arg(long, default_value = "human")]
    model: PathBuf,
    /// Starting pose (JSON); default: the rest pose standing at the cloud's median.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Also fit the shape (segment lengths and widths).
    #[arg(long)]
    shape: bool,
    /// Free only the parameters of this model preset (e.g. `upper_body`).
    #[arg(long)]
    preset: Option<String>,
    /// The world's up axis.
    #[arg(long, value_enum, default_value_t = Up::Y)]
    up: Up,
    /// Output pose file (JSON).
    #[arg(short, long)]
    output: PathBuf,
}

/// Points a fit needs per free parameter: fewer leave the pose undetermined.
const POINTS_PER_PARAMETER: usize = 3;

pub fn run(args: FitArgs) -> anyhow::Result<()> {
    let mut inputs = vec![args.cloud.as_path(), args.model.as_path()];
    inputs.extend(args.init.as_deref());
    super::distinct_output(&args.output, &inputs)?;
    let model = super::load_model(&args.model)?.with_up(args.up.into());
    let layout = model.layout();
    let points = ply::read_points(&args.cloud)?;
    let cloud = PointCloud::new(points, &args.cloud.display().to_string())?;
    if cloud.dropped > 0 {
        eprintln!(
            "{}: ignored {} non-finite points",
            args.cloud.display(),
            cloud.dropped
        );
    }
    let (start, shape) = match &args.init {
        Some(p) => pose_io::read_pose(p, &model)?,
        None => {
            // Automatic initialization on the cloud alone: facings and start poses,
            // ranked by the share of points near the skin.
            let observations = softcap::observation::FrameObservations {
                points: Some(cloud.clone()),
                ..Default::default()
            };
            let judge = softcap::pipeline::Judge::new(Vec::new(), None, Some(&cloud), 0.02);
            let neutral = (!args.shape).then(|| model.neutral_shape());
            let frame = softcap::pipeline::init::InitFrame {
                name: &args.cloud.display().to_string(),
                observations: &observations,
                judge: &judge,
                seen_from: None,
                clicks: None,
                shape: neutral.as_ref(),
                extra_starts: Vec::new(),
            };
            let found = softcap::pipeline::init::initialize(
                &model,
                &frame,
                &softcap::pipeline::InitOptions {
                    min_score: 0.0,
                    ..Default::default()
                },
            )
            .with_context(|| args.cloud.display().to_string())?;
            (found.best.pose, found.best.shape)
        }
    };
    let mut free: Vec<usize> = match &args.preset {
        Some(name) => model
            .preset(name)
            .with_context(|| {
                format!(
                    "model `{}` has no preset `{name}` (it has: {})",
                    model.name,
                    model.preset_names().collect::<Vec<_>>().join(", ")
                )
            })?
            .iter()
            .copied()
            .filter(|&i| i < layout.pose_len())
            .collect(),
        None => (0..layout.pose_len()).collect(),
    };
    if args.shape {
        free.extend(layout.pose_len()..layout.len());
    }
    let needed = POINTS_PER_PARAMETER * free.len();
    anyhow::ensure!(
        cloud.points().len() >= needed,
        "{}: {} usable points for a fit of {} parameters; it needs at least {needed} ({POINTS_PER_PARAMETER} per parameter)",
        args.cloud.display(),
        cloud.points().len(),
        free.len()
    );
    let seq = SequenceLayout::new(&model, 1);
    let frames = [Frame {
        observations: vec![&cloud],
    }];
    let result = fit(
        &model,
        &frames,
        &seq.assemble(&[start.to_params(&shape)]),
        &seq.in_every_frame(&free),
        &FitOptions::default(),
    );
    let (pose, shape) = Pose::from_params(layout, &seq.frame_params(&result.params, 0));
    for (residual, r) in &result.stages {
        println!(
            "stage {residual:?}: {} iterations, cost {:.4e} -> {:.4e}, {:?}",
            r.iterations, r.initial_cost, r.final_cost, r.termination
        );
    }
    println!(
        "{} points, {:.1} % within {:.0} mm of the fitted skin",
        cloud.points().len(),
        result.inlier_fraction[0] * 100.0,
        FitOptions::default().inlier_distance * 1e3,
    );
    // A failed fit writes no pose file: one would look like a result.
    if let Some(why) = result.failure {
        anyhow::bail!(
            "the fit failed: {why}; no pose written to {}",
            args.output.display()
        );
    }
    pose_io::write_pose(&args.output, &model, &pose, &shape)?;
    println!("pose written to {}", args.output.display());
    Ok(())
}
