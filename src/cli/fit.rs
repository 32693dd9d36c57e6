//! `softcap fit`: fit a model to one point cloud.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args as ClapArgs, ValueEnum};
use softcap::io::{ply, pose as pose_io};
use softcap::observation::{FrameObservations, PointCloud};
use softcap::pipeline::{
    CaptureOptions, Flag, InitOptions, InitSource, ObservedSequence, Progress, ShapePolicy,
    reconstruct_sequence,
};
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

/// Fits the cloud by the capture's own pipeline on a one-frame sequence of points all
/// round the body (`softcap::pipeline::reconstruct_sequence`): the same initialization,
/// robust global fit, priors, bounds and trust as `softcap capture`, so a scan is fitted
/// as well-posed as a capture is.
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
    let (init_source, shape) = match &args.init {
        Some(p) => {
            let (pose, shape) = pose_io::read_pose(p, &model)?;
            let policy = if args.shape {
                ShapePolicy::Fit
            } else {
                ShapePolicy::Fixed(shape.clone())
            };
            (InitSource::Given { pose, shape }, policy)
        }
        None if args.shape => (InitSource::Automatic, ShapePolicy::Fit),
        None => (
            InitSource::Automatic,
            ShapePolicy::Fixed(model.neutral_shape()),
        ),
    };
    let free_pose: Option<Vec<usize>> = match &args.preset {
        Some(name) => Some(
            model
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
        ),
        None => None,
    };
    let free = free_pose.as_ref().map_or(layout.pose_len(), Vec::len)
        + if args.shape { layout.shape_len() } else { 0 };
    let needed = POINTS_PER_PARAMETER * free;
    anyhow::ensure!(
        cloud.points().len() >= needed,
        "{}: {} usable points for a fit of {free} parameters; it needs at least {needed} ({POINTS_PER_PARAMETER} per parameter)",
        args.cloud.display(),
        cloud.points().len(),
    );
    let defaults = CaptureOptions::default();
    let options = CaptureOptions {
        init_source,
        shape,
        free_pose,
        // A start is always found; the fit's trust decides whether it is kept.
        init: InitOptions {
            min_score: 0.0,
            ..defaults.init.clone()
        },
        keypoints: None,
        ..defaults
    };
    let n_points = cloud.points().len();
    let sequence = ObservedSequence::scans(vec![FrameObservations {
        points: Some(cloud),
        ..Default::default()
    }]);
    let result = reconstruct_sequence(&sequence, &model, &options, &mut |p| {
        if let Progress::Stage { stage, .. } = p {
            eprintln!("{stage}…");
        }
    })
    .with_context(|| format!("fitting {}", args.cloud.display()))?;
    let frame = &result.frames[0];
    println!(
        "{n_points} points, {:.1} % within {:.0} mm of the fitted skin",
        frame.agreement.inliers.unwrap_or(f64::NAN) * 100.0,
        options.trust.inlier_distance * 1e3,
    );
    // A failed fit writes no pose file: one would look like a result. A shape
    // coefficient on its bound is said, and the pose written.
    let fatal: Vec<String> = frame
        .flags
        .iter()
        .filter(|f| !matches!(f, Flag::ShapeOnBound { .. }))
        .map(ToString::to_string)
        .collect();
    for flag in frame
        .flags
        .iter()
        .filter(|f| matches!(f, Flag::ShapeOnBound { .. }))
    {
        eprintln!("warning: {flag}");
    }
    if !fatal.is_empty() {
        anyhow::bail!(
            "the fit failed: {}; no pose written to {}",
            fatal.join("; "),
            args.output.display()
        );
    }
    pose_io::write_pose(&args.output, &model, &frame.pose, &result.shape)?;
    println!("pose written to {}", args.output.display());
    Ok(())
}
