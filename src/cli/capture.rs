//! `softcap capture`: shape and motion from a capture folder — arguments to
//! [`CaptureOptions`], [`reconstruct`], then the files.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args as ClapArgs;
use softcap::capture::Capture;
use softcap::field::PosedModel;
use softcap::io::pose as pose_io;
use softcap::io::result::{ResultFile, read_result, write_result};
use softcap::model::Model;
use softcap::pipeline::{
    CaptureOptions, InitSource, Progress, Reconstruction, ShapePolicy, SilhouetteSource,
    reconstruct,
};

use super::fit::Up;

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Contours {
    Masks,
    Images,
    None,
}

#[derive(ClapArgs)]
pub struct CaptureArgs {
    /// Capture folder: intri.yml, extri.yml, images/<cam>/<frame>, optional masks/ and
    /// init.json.
    capture: PathBuf,
    /// Model file, or `human` / `quadruped`.
    #[arg(long, default_value = "human")]
    model: PathBuf,
    /// The world's up axis (the public multi-view datasets are z-up).
    #[arg(long, value_enum, default_value_t = Up::Z)]
    up: Up,
    /// Use only the first N frames.
    #[arg(long)]
    frames: Option<usize>,
    /// Where the silhouette contours come from: the capture's masks, the images (an
    /// active contour around the model), or nowhere (3-D points only). Default: masks
    /// when the capture has them, else images.
    #[arg(long, value_enum)]
    contours: Option<Contours>,
    /// Fit as if the capture had no masks (stereo over the whole scene, cut down to the
    /// subject; contours from the images); the masks then only score the fit.
    #[arg(long)]
    ignore_masks: bool,
    /// Joint clicks for initialization (default: the capture's init.json when present).
    #[arg(long, conflicts_with = "auto_init")]
    init: Option<PathBuf>,
    /// Initialize automatically even when the capture has an init.json.
    #[arg(long)]
    auto_init: bool,
    /// Keep the shape of an earlier result (its result.json) and fit the motion only.
    #[arg(long)]
    shape_from: Option<PathBuf>,
    /// Fit only the pose parameters of this model preset (e.g. `upper_body`, the paper's
    /// 27 degrees of freedom); the others keep their initial values.
    #[arg(long)]
    preset: Option<String>,
    /// Eq. 6 weight λ of the stereo (or visual-hull) points, in (0, 1].
    #[arg(long, default_value_t = 1.0)]
    lambda_points: f64,
    /// Eq. 6 weight λ of the silhouette rays, in (0, 1].
    #[arg(long, default_value_t = 1.0)]
    lambda_silhouettes: f64,
    /// Eq. 6 weight λ of init.json's clicked joints, in (0, 1].
    #[arg(long, default_value_t = 1.0)]
    lambda_keypoints: f64,
    /// Stiffness of the global fit's constant-angular-speed prior, relative to the data.
    #[arg(long)]
    smoothness: Option<f64>,
    /// Stiffness of the global fit's prior holding the shape near the initialization's,
    /// relative to the data (default 0.1). Lower (e.g. 0.001) lets the sequence refine the
    /// shape: better when cameras surround the body, worse with frontal cameras only,
    /// where the body then grows where no camera sees it.
    #[arg(long)]
    shape_prior: Option<f64>,
    /// Keep tracking's result: no global fit of shape and motion over the sequence.
    #[arg(long)]
    no_global: bool,
    /// With contours from the images: rounds of (contours around the fitted model,
    /// global fit).
    #[arg(long, default_value_t = 1)]
    rounds: usize,
    /// Worker threads (default: every core).
    #[arg(long)]
    threads: Option<usize>,
    /// Also write, per camera and frame, the image with the fitted model's outline
    /// (green) and the mask's (red).
    #[arg(long)]
    overlays: bool,
    /// Exit with status 0 even when frames are flagged.
    #[arg(long)]
    keep_going: bool,
    /// Output folder: result.json, poses/<frame>.json, overlays/<cam>/<frame>.png.
    #[arg(short, long)]
    output: PathBuf,
}

fn lambda(name: &str, v: f64) -> anyhow::Result<f64> {
    anyhow::ensure!(
        v > 0.0 && v <= 1.0,
        "--{name} {v}: λ must be in (0, 1] (1 = full weight)"
    );
    Ok(v)
}

/// The options the arguments ask for.
fn options(args: &CaptureArgs, capture: &Capture, model: &Model) -> anyhow::Result<CaptureOptions> {
    let mut options = CaptureOptions {
        max_frames: args.frames,
        rounds: args.rounds,
        threads: args.threads,
        ..CaptureOptions::default()
    };
    anyhow::ensure!(args.frames != Some(0), "--frames 0: use at least 1 frame");
    anyhow::ensure!(
        args.threads != Some(0),
        "--threads 0: use at least 1 thread"
    );
    let ev = &mut options.evidence;
    ev.use_masks = !args.ignore_masks;
    let masked = capture.has_masks() && ev.use_masks;
    ev.silhouettes = match args.contours {
        Some(Contours::Masks) => {
            anyhow::ensure!(
                masked,
                "{}: --contours masks, but the capture has no masks/ folder{}",
                args.capture.display(),
                if args.ignore_masks {
                    " in use (--ignore-masks)"
                } else {
                    ""
                }
            );
            SilhouetteSource::Masks
        }
        Some(Contours::Images) => SilhouetteSource::Images,
        Some(Contours::None) => SilhouetteSource::None,
        None if masked => SilhouetteSource::Masks,
        None => SilhouetteSource::Images,
    };
    ev.lambdas.points = lambda("lambda-points", args.lambda_points)?;
    ev.lambdas.silhouettes = lambda("lambda-silhouettes", args.lambda_silhouettes)?;
    ev.lambdas.keypoints = lambda("lambda-keypoints", args.lambda_keypoints)?;
    options.init_source = match (&args.init, args.auto_init) {
        (Some(p), _) => {
            anyhow::ensure!(p.is_file(), "--init {}: no such file", p.display());
            InitSource::File(p.clone())
        }
        (None, true) => InitSource::Automatic,
        (None, false) => InitSource::Auto,
    };
    if let Some(path) = &args.shape_from {
        let (shape, _) = read_result(path)?
            .poses(model)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        options.shape = ShapePolicy::Fixed(shape);
    }
    if let Some(name) = &args.preset {
        let free = model.preset(name).with_context(|| {
            format!(
                "--preset {name}: model `{}` has no such preset (it has: {})",
                model.name,
                model.preset_names().collect::<Vec<_>>().join(", ")
            )
        })?;
        options.free_pose = Some(
            free.iter()
                .copied()
                .filter(|&i| i < model.layout().pose_len())
                .collect(),
        );
    }
    if args.no_global {
        options.global = None;
    } else if let Some(g) = options.global.as_mut() {
        if let Some(s) = args.smoothness {
            anyhow::ensure!(
                s.is_finite() && s >= 0.0,
                "--smoothness {s}: must be a number ≥ 0 (0 turns the prior off)"
            );
            g.fit.smoothness = s;
        }
        if let Some(s) = args.shape_prior {
            anyhow::ensure!(
                s.is_finite() && s >= 0.0,
                "--shape-prior {s}: must be a number ≥ 0 (0 lets the shape move freely)"
            );
            g.fit.shape_prior_stiffness = s;
        }
    }
    Ok(options)
}

pub fn run(args: CaptureArgs) -> anyhow::Result<()> {
    let model = super::load_model(&args.model)?.with_up(args.up.into());
    anyhow::ensure!(
        args.capture.is_dir(),
        "{}: no such capture folder (it must hold intri.yml, extri.yml and images/<camera>/)",
        args.capture.display()
    );
    anyhow::ensure!(
        !args.output.is_file(),
        "-o {}: is a file; give a folder for the outputs",
        args.output.display()
    );
    let capture = Capture::open(&args.capture)?;
    let options = options(&args, &capture, &model)?;
    let mut progress = |p: Progress| match p {
        Progress::Stage { stage, steps } => eprintln!("{stage} ({steps} step(s))"),
        Progress::Step { stage, done, frame } => {
            if done % 10 == 0 {
                eprintln!("  {stage}: {done} done (frame {frame})");
            }
        }
        Progress::Note(n) => eprintln!("  note: {n}"),
    };
    let result = reconstruct(&capture, &model, &options, &mut progress)
        .with_context(|| args.capture.display().to_string())?;
    write_outputs(&args, &capture, &model, &result)?;
    report(&model, &result);
    let flagged: Vec<&str> = result.flagged().map(|f| f.name.as_str()).collect();
    println!("result in {}", args.output.join("result.json").display());
    if !flagged.is_empty() && !args.keep_going {
        anyhow::bail!(
            "{} of {} frames are flagged (not trusted): {} — see their flags above and in result.json; pass --keep-going to exit 0 anyway",
            flagged.len(),
            result.frames.len(),
            summarize(&flagged)
        );
    }
    Ok(())
}

/// `a, b, c … (n more)`.
fn summarize(names: &[&str]) -> String {
    let shown: Vec<&str> = names.iter().take(8).copied().collect();
    let mut s = shown.join(", ");
    if names.len() > shown.len() {
        s.push_str(&format!(" … ({} more)", names.len() - shown.len()));
    }
    s
}

fn write_outputs(
    args: &CaptureArgs,
    capture: &Capture,
    model: &Model,
    result: &Reconstruction,
) -> anyhow::Result<()> {
    write_result(
        &args.output.join("result.json"),
        &ResultFile::new(model, result),
    )?;
    for frame in &result.frames {
        pose_io::write_pose(
            &args
                .output
                .join("poses")
                .join(format!("{}.json", frame.name)),
            model,
            &frame.pose,
            &result.shape,
        )?;
        if args.overlays {
            let posed = PosedModel::new(model, &frame.pose, &result.shape);
            super::write_overlays(&args.output.join("overlays"), capture, &posed, &frame.name)?;
        }
    }
    Ok(())
}

/// The terminal summary: per frame what was used and how well it fits; shape; flags.
fn report(model: &Model, result: &Reconstruction) {
    for f in &result.frames {
        let iou = f
            .agreement
            .iou
            .iter()
            .zip(&result.cameras)
            .filter_map(|(v, c)| v.map(|v| format!("{c} {v:.2}")))
            .collect::<Vec<_>>()
            .join(" ");
        println!(
            "frame {}: {} points ({:?}), {} rays; {} IoU {iou}; {}{}",
            f.name,
            f.points,
            f.source,
            f.rays.iter().sum::<usize>(),
            if f.agreement.point_masks {
                "point-mask"
            } else {
                "mask"
            },
            f.agreement
                .inliers
                .map(|q| format!("{:.0} % of points within 2 cm", q * 100.0))
                .unwrap_or_default(),
            if f.trusted() {
                String::new()
            } else {
                format!(
                    "; FLAGGED: {}",
                    f.flags
                        .iter()
                        .map(ToString::to_string)
                        .collect::<Vec<_>>()
                        .join("; ")
                )
            }
        );
    }
    println!("shape: {}", pose_io::describe_shape(model, &result.shape));
    println!(
        "time per frame: {} (total {:.1} s)",
        result.timings.per_frame(result.frames.len()),
        result.timings.total_s
    );
}
