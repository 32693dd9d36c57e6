//! `softcap capture`: shape and motion from a capture folder — arguments to
//! [`CaptureOptions`], [`reconstruct`], then the files.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::Context;
use clap::Args as ClapArgs;
use indicatif::ProgressBar;
use softcap::capture::Capture;
use softcap::io::checkpoint::{self as checkpoint_io, CheckpointFile};
use softcap::io::outputs::{OWNED, OutputOptions, OverlayStyle, write_outputs};
use softcap::io::pose as pose_io;
use softcap::io::result::{ResultFile, RunInfo, read_result, write_result};
use softcap::model::Model;
use softcap::pipeline::{
    CaptureOptions, Checkpoint, InitSource, Progress, Reconstruction, ShapePolicy,
    SilhouetteSource, StageKind, reconstruct,
};
use softcap::pose::Pose;
use softcap::skeleton::Axis;

use super::fit::Up;
use super::progress;

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Contours {
    Masks,
    Images,
    /// Masks by background subtraction around a first fit from the keypoints.
    Background,
    None,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Style {
    Outline,
    Shaded,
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
    /// Initialize automatically even when the capture has an init.json (a detector's
    /// keypoints, when the capture has them, still observe every frame).
    #[arg(long)]
    auto_init: bool,
    /// Ignore the capture's 2-D keypoints (a detector's `<camera>_json/` files): by
    /// default they initialize the body when there is no init.json and observe every
    /// frame.
    #[arg(long)]
    no_keypoints: bool,
    /// Do not search a limb again in tracking when it stands outside a view's mask or a
    /// view's mask is suddenly left uncovered: faster (the demo in half the time), but a
    /// limb the fit loses behind the trunk stays lost.
    #[arg(long)]
    no_limb_recovery: bool,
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
    /// Eq. 6 weight λ of the 2-D keypoints (a detector's, or init.json's clicks), in (0, 1].
    #[arg(long, default_value_t = 1.0)]
    lambda_keypoints: f64,
    /// Weight λ of the skin samples that must project inside every mask, in (0, 1].
    #[arg(long, default_value_t = softcap::pipeline::evidence::INSIDE_LAMBDA)]
    lambda_inside: f64,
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
    /// Also write, per camera and frame, the image with the fitted model drawn over it
    /// (see --overlay-style) and the mask's outline (red): overlays/<cam>/<frame>.png.
    #[arg(long)]
    overlays: bool,
    /// How overlays draw the model: its outline (green), or shaded and semi-transparent.
    #[arg(long, value_enum, default_value_t = Style::Outline)]
    overlay_style: Style,
    /// Also write the skin of every frame, world frame: meshes/<frame>.ply.
    #[arg(long)]
    meshes: bool,
    /// The subject's body mass, kg: the measured segments' default densities are scaled
    /// so that their masses add up to it (result.json `measurements`, the report).
    #[arg(long)]
    mass: Option<f64>,
    /// Frames per second of the capture (default: the capture's capture.json, else 30).
    #[arg(long)]
    fps: Option<f64>,
    /// Exit with status 0 even when frames are flagged.
    #[arg(long)]
    keep_going: bool,
    /// Replace the outputs of an earlier run in the output folder.
    #[arg(long, conflicts_with = "resume")]
    overwrite: bool,
    /// Continue the interrupted run whose outputs are in the output folder (its
    /// checkpoint.json), with the same options: the initialization and the frames it
    /// tracked are not done again, and the result is the uninterrupted run's.
    #[arg(long)]
    resume: bool,
    /// Only check the capture and the options (every file's header and end, sizes,
    /// masks, the cameras' geometry), print what was found, and stop.
    #[arg(long)]
    check: bool,
    /// No progress bars or stage lines (errors and the summary still print).
    #[arg(long, short)]
    quiet: bool,
    /// Output folder: result.json, poses/, joints.trc/.csv/.c3d, motion.bvh, body.glb,
    /// report.html, and meshes/ and overlays/ when asked for (docs/results.md).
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

/// The most worker threads `--threads` may ask for.
const MAX_THREADS: usize = 1024;

/// The most refinement rounds `--rounds` may ask for.
const MAX_ROUNDS: usize = 20;

/// The options the arguments ask for.
fn options(args: &CaptureArgs, capture: &Capture, model: &Model) -> anyhow::Result<CaptureOptions> {
    let mut options = CaptureOptions {
        max_frames: args.frames,
        rounds: args.rounds,
        threads: args.threads,
        ..CaptureOptions::default()
    };
    anyhow::ensure!(args.frames != Some(0), "--frames 0: use at least 1 frame");
    if let Some(kg) = args.mass {
        softcap::measure::check_mass(kg).map_err(|e| anyhow::anyhow!("--mass {kg}: {e}"))?;
    }
    if let Some(n) = args.frames {
        let has = capture.frames().len();
        anyhow::ensure!(
            n <= has,
            "--frames {n}: {} has only {has} frame{}; give at most {has}, or leave --frames out to use them all",
            args.capture.display(),
            if has == 1 { "" } else { "s" }
        );
    }
    if let Some(n) = args.threads {
        anyhow::ensure!(
            (1..=MAX_THREADS).contains(&n),
            "--threads {n}: use 1 to {MAX_THREADS} worker threads"
        );
    }
    anyhow::ensure!(
        args.rounds <= MAX_ROUNDS,
        "--rounds {}: use 0 to {MAX_ROUNDS} rounds of contours and global fit",
        args.rounds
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
        Some(Contours::Background) => {
            anyhow::ensure!(
                !capture.has_masks() || args.ignore_masks,
                "{}: --contours background, but the capture has masks/ already; use them (--contours masks) or add --ignore-masks",
                args.capture.display()
            );
            ev.use_masks = true;
            SilhouetteSource::Masks
        }
        Some(Contours::None) => SilhouetteSource::None,
        None if masked => SilhouetteSource::Masks,
        None => SilhouetteSource::Images,
    };
    ev.lambdas.points = lambda("lambda-points", args.lambda_points)?;
    ev.lambdas.silhouettes = lambda("lambda-silhouettes", args.lambda_silhouettes)?;
    ev.lambdas.keypoints = lambda("lambda-keypoints", args.lambda_keypoints)?;
    ev.lambdas.inside = lambda("lambda-inside", args.lambda_inside)?;
    if args.no_keypoints {
        options.keypoints = None;
    }
    if args.no_limb_recovery {
        options.limb_recovery = None;
    }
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

/// Where the frame rate comes from: `--fps`, the capture's `capture.json`, or the default.
fn frame_rate(args: &CaptureArgs, capture: &Capture) -> anyhow::Result<(f64, &'static str)> {
    match (args.fps, capture.fps()) {
        (Some(f), _) => {
            anyhow::ensure!(
                f.is_finite() && f > 0.0 && f <= 10_000.0,
                "--fps {f}: must be a frame rate in (0, 10000] frames per second"
            );
            Ok((f, "--fps"))
        }
        (None, Some(f)) => Ok((f, capture.fps_source())),
        (None, None) => Ok((softcap::capture::DEFAULT_FPS, "default")),
    }
}

/// Checks the output folder before any work: not an input, not a file, and not holding
/// an earlier run's outputs unless `--overwrite` (which then removes them).
fn prepare_output(args: &CaptureArgs) -> anyhow::Result<()> {
    let out = &args.output;
    anyhow::ensure!(
        !out.is_file(),
        "-o {}: is a file; give a folder for the outputs",
        out.display()
    );
    let same = |a: &std::path::Path, b: &std::path::Path| match (a.canonicalize(), b.canonicalize())
    {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    anyhow::ensure!(
        !same(out, &args.capture),
        "-o {}: is the capture folder itself; give another folder for the outputs",
        out.display()
    );
    let model = Some(args.model.clone()).filter(|m| m.exists());
    for input in [&args.init, &args.shape_from, &model].into_iter().flatten() {
        anyhow::ensure!(
            !same(out, input) && !same(&out.join("result.json"), input),
            "-o {}: would overwrite the input {}; give another folder",
            out.display(),
            input.display()
        );
    }
    let earlier: Vec<&str> = OWNED
        .iter()
        .copied()
        .filter(|f| out.join(f).exists())
        .collect();
    if args.resume {
        // The folder's outputs are the interrupted run's own; a file it was writing when
        // it was killed (`result.json.<pid>.tmp`) is left over and goes.
        if !args.check {
            remove_stale_temporaries(out)?;
        }
        return Ok(());
    }
    if !earlier.is_empty() {
        anyhow::ensure!(
            args.overwrite,
            "-o {}: holds the outputs of an earlier run ({}); pass --overwrite to replace them, or choose another folder",
            out.display(),
            earlier.join(", ")
        );
        if args.check {
            // Checking only: nothing is removed or made.
            return Ok(());
        }
        for f in earlier {
            let path = out.join(f);
            let removed = if path.is_dir() {
                std::fs::remove_dir_all(&path)
            } else {
                std::fs::remove_file(&path)
            };
            removed.with_context(|| format!("removing the earlier run's {}", path.display()))?;
        }
    }
    if args.check {
        return Ok(());
    }
    // Made now, so an output folder that cannot be written is found before the work.
    std::fs::create_dir_all(out)
        .with_context(|| format!("-o {}: cannot create the output folder", out.display()))?;
    Ok(())
}

/// Removes the temporaries (`NAME.<pid>.tmp`, [`softcap::io::write_atomic`]) that a killed
/// run left beside the files it rewrites while it works (`OWNED` names them).
fn remove_stale_temporaries(out: &Path) -> anyhow::Result<()> {
    let Ok(entries) = std::fs::read_dir(out) else {
        return Ok(());
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        let stale = name
            .strip_suffix(".tmp")
            .and_then(|rest| rest.rsplit_once('.'))
            .is_some_and(|(base, pid)| {
                !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()) && OWNED.contains(&base)
            });
        if stale && entry.path().is_file() {
            std::fs::remove_file(entry.path()).with_context(|| {
                format!(
                    "removing {}, left by the interrupted run",
                    entry.path().display()
                )
            })?;
        }
    }
    Ok(())
}

/// The interrupted run's checkpoint in the output folder, which must have been made
/// with the same options (`--threads` may differ).
fn checkpoint_to_resume(args: &CaptureArgs, run: &serde_json::Value) -> anyhow::Result<Checkpoint> {
    let path = args.output.join(checkpoint_io::FILE_NAME);
    if !path.is_file() {
        let finished = read_result(&args.output.join("result.json")).is_ok_and(|r| r.complete);
        anyhow::bail!(
            "--resume: {} does not exist, so there is no interrupted run to continue{}",
            path.display(),
            if finished {
                " (the run in that folder finished; pass --overwrite to run again)"
            } else {
                "; run without --resume"
            }
        );
    }
    let file = checkpoint_io::read_checkpoint(&path)?;
    let strip = |v: &serde_json::Value| {
        let mut o = v.get("options").cloned().unwrap_or_default();
        if let Some(map) = o.as_object_mut() {
            map.remove("threads");
        }
        o
    };
    let (was, now) = (strip(&file.run), strip(run));
    if was != now {
        let differ: Vec<String> = now
            .as_object()
            .into_iter()
            .flatten()
            .filter(|(k, v)| was.get(k.as_str()) != Some(v))
            .map(|(k, v)| {
                format!(
                    "{k} {} (was {})",
                    v,
                    was.get(k.as_str()).unwrap_or(&serde_json::Value::Null)
                )
            })
            .collect();
        anyhow::bail!(
            "--resume: {} belongs to a run with other options ({}); resume with the options it was started with, or pass --overwrite to start again",
            path.display(),
            differ.join(", ")
        );
    }
    Ok(file.checkpoint)
}

/// The run's state so far, saved as result.json (the tracked poses, `complete: false`)
/// and checkpoint.json while the run goes on: after initialization, at most every two
/// seconds while tracking, and when the run is interrupted.
struct Partial {
    dir: PathBuf,
    model: Model,
    cameras: Vec<String>,
    info: RunInfo,
    checkpoint: Option<Checkpoint>,
    /// Frames were tracked since the last save.
    dirty: bool,
}

/// Where a run is, for the interruption handler (read without the lock).
const RUNNING: u8 = 0;
/// The final outputs are being written: the checkpoint holds every tracked frame.
const WRITING: u8 = 1;
/// The outputs are written: nothing is left to save, and the run's own exit status
/// stands.
const FINISHED: u8 = 2;

impl Partial {
    fn save(&self) -> anyhow::Result<()> {
        let Some(checkpoint) = &self.checkpoint else {
            return Ok(());
        };
        let done: Vec<(String, Pose)> = checkpoint
            .tracked
            .iter()
            .zip(&checkpoint.frames)
            .filter_map(|(t, name)| Some((name.clone(), t.as_ref()?.pose())))
            .collect();
        let file = ResultFile::unfinished(
            &self.model,
            &self.cameras,
            &checkpoint.shape(),
            &done,
            &self.info,
        );
        write_result(&self.dir.join("result.json"), &file)?;
        // Last: a checkpoint on disk always has its partial result beside it.
        checkpoint_io::write_checkpoint(
            &self.dir.join(checkpoint_io::FILE_NAME),
            &CheckpointFile {
                run: self.info.run.clone(),
                checkpoint: checkpoint.clone(),
            },
        )?;
        Ok(())
    }
}

/// Saves the run's state on SIGINT, SIGTERM or SIGHUP, then exits with status 130.
fn save_when_interrupted(partial: Arc<Mutex<Partial>>, phase: Arc<AtomicU8>) -> anyhow::Result<()> {
    ctrlc::set_handler(move || {
        match phase.load(Ordering::SeqCst) {
            FINISHED => return,
            WRITING => {
                eprintln!(
                    "\ninterrupted while writing the outputs: the checkpoint keeps every tracked frame; rerun the same command with --resume to fit and write them again"
                );
                std::process::exit(130);
            }
            _ => {}
        }
        let state = partial.lock().unwrap_or_else(|e| e.into_inner());
        match (&state.checkpoint, state.save()) {
            (Some(c), Ok(())) => eprintln!(
                "\ninterrupted: {} of {} frames tracked are saved in {}; rerun the same command with --resume to continue",
                c.tracked_count(),
                c.frames.len(),
                state.dir.join(checkpoint_io::FILE_NAME).display()
            ),
            (None, _) => eprintln!(
                "\ninterrupted during initialization: nothing was saved to resume from"
            ),
            (Some(_), Err(e)) => eprintln!("\ninterrupted, and saving the run failed: {e:#}"),
        }
        std::process::exit(130);
    })
    .context("installing the interruption handler")
}

/// The command line and the options that shape the result, for result.json.
fn run_record(args: &CaptureArgs, fps: f64) -> serde_json::Value {
    serde_json::json!({
        "command": std::env::args().collect::<Vec<_>>(),
        "options": {
            "capture": args.capture.display().to_string(),
            "model": args.model.display().to_string(),
            "up": Axis::from(args.up).letter().to_string(),
            "frames": args.frames,
            "contours": args.contours.map(|c| match c { Contours::Masks => "masks", Contours::Images => "images", Contours::Background => "background", Contours::None => "none" }),
            "ignore_masks": args.ignore_masks,
            "init": args.init.as_ref().map(|p| p.display().to_string()),
            "auto_init": args.auto_init,
            "shape_from": args.shape_from.as_ref().map(|p| p.display().to_string()),
            "preset": args.preset,
            "lambda_points": args.lambda_points,
            "lambda_silhouettes": args.lambda_silhouettes,
            "lambda_keypoints": args.lambda_keypoints,
            "lambda_inside": args.lambda_inside,
            "no_keypoints": args.no_keypoints,
            "no_limb_recovery": args.no_limb_recovery,
            "smoothness": args.smoothness,
            "shape_prior": args.shape_prior,
            "no_global": args.no_global,
            "rounds": args.rounds,
            "threads": args.threads,
            "fps": fps,
        }
    })
}

pub fn run(args: CaptureArgs) -> anyhow::Result<()> {
    let model = super::load_model(&args.model)?.with_up(args.up.into());
    anyhow::ensure!(
        args.capture.is_dir(),
        "{}: no such capture folder (it must hold intri.yml, extri.yml and images/<camera>/)",
        args.capture.display()
    );
    let capture = super::progress::open_capture(args.quiet, &args.capture)?;
    let options = options(&args, &capture, &model)?;
    let (fps, fps_from) = frame_rate(&args, &capture)?;
    // The whole capture is checked before the output folder is touched.
    let scope = softcap::preflight::CheckScope {
        frames: options.max_frames,
        masks: capture.has_masks(),
    };
    let warnings = softcap::preflight::check_capture(&capture, scope)?;
    for warning in &warnings {
        eprintln!("warning: {warning}");
    }
    // The clicks are read now, so a bad init.json stops the run before the output folder.
    let clicks = match &options.init_source {
        InitSource::File(p) => Some(p.clone()),
        InitSource::Auto => Some(args.capture.join("init.json")).filter(|p| p.is_file()),
        InitSource::Automatic | InitSource::Given { .. } => None,
    };
    if let Some(path) = clicks {
        softcap::pipeline::read_clicks(&path, &capture, &model)?;
    }
    // So are the keypoint files and their map.
    if let Some(o) = &options.keypoints {
        softcap::pipeline::detections::Detections::from_capture(
            &capture,
            &model,
            o.clone(),
            &mut |_| {},
        )?;
    }
    prepare_output(&args)?;
    if args.check {
        let frames = options.max_frames.unwrap_or(capture.frames().len());
        println!(
            "{}: {} cameras, {frames} frames{}: every image readable and complete, one size per camera{}; the options and the output folder are valid",
            args.capture.display(),
            capture.calibration().len(),
            if capture.has_masks() {
                " with masks"
            } else {
                ""
            },
            if capture.has_masks() {
                ", every mask beside its image"
            } else {
                ""
            }
        );
        return Ok(());
    }
    let info = RunInfo {
        fps,
        fps_from: fps_from.into(),
        run: run_record(&args, fps),
    };
    let mut options = options;
    if args.resume {
        options.resume = Some(checkpoint_to_resume(&args, &info.run)?);
    }
    let capture = if args.contours == Some(Contours::Background) {
        background_pass(&args, capture, &model, &options)?
    } else {
        capture
    };
    let quiet = args.quiet;
    let partial = Arc::new(Mutex::new(Partial {
        dir: args.output.clone(),
        model: model.clone(),
        cameras: capture.calibration().names(),
        info: info.clone(),
        checkpoint: options.resume.clone(),
        dirty: false,
    }));
    let phase = Arc::new(AtomicU8::new(RUNNING));
    save_when_interrupted(partial.clone(), phase.clone())?;
    let lock = || partial.lock().unwrap_or_else(|e| e.into_inner());
    // The next save: right after initialization, then every two seconds, or less often
    // when saving takes long (a long sequence), so that it costs at most 5 % of the run.
    let mut save_now = false;
    let mut next_save = Instant::now();
    let mut write_error: Option<anyhow::Error> = None;
    let mut bar: Option<ProgressBar> = None;
    let mut progress = |p: Progress| match p {
        Progress::Stage { stage, steps } => {
            if let Some(b) = bar.take() {
                b.finish_and_clear();
            }
            // Tracking is over: every tracked frame is saved before the global fit.
            if !matches!(stage, StageKind::Initialization | StageKind::Tracking)
                && write_error.is_none()
            {
                let mut state = lock();
                if state.dirty
                    && let Err(e) = state.save()
                {
                    write_error = Some(e);
                }
                state.dirty = false;
            }
            bar = Some(progress::bar(quiet, &stage.to_string(), steps));
        }
        Progress::Step { frame, .. } => {
            if let Some(b) = &bar {
                b.set_message(format!("frame {frame}"));
                b.inc(1);
            }
        }
        Progress::Checkpoint(checkpoint) => {
            let mut state = lock();
            state.checkpoint = Some(checkpoint.clone());
            // Initialization is the costliest stage: saved at once.
            save_now = true;
        }
        Progress::Tracked {
            index,
            state: tracked,
            ..
        } => {
            let mut state = lock();
            if let Some(slot) = state
                .checkpoint
                .as_mut()
                .and_then(|c| c.tracked.get_mut(index))
            {
                *slot = Some(tracked.clone());
            }
            state.dirty = true;
            // A killed run keeps what was saved.
            if (save_now || Instant::now() >= next_save) && write_error.is_none() {
                let t = Instant::now();
                if let Err(e) = state.save() {
                    write_error = Some(e);
                }
                state.dirty = false;
                let took = t.elapsed();
                next_save = Instant::now() + (took * 20).max(std::time::Duration::from_secs(2));
                save_now = false;
            }
        }
        // The check's warnings, repeated by the library, were printed already.
        Progress::Note(n) if warnings.contains(&n) => {}
        Progress::Note(n) => progress::note(quiet, bar.as_ref(), &n),
    };
    let result = reconstruct(&capture, &model, &options, &mut progress)
        .with_context(|| args.capture.display().to_string());
    if let Some(b) = bar.take() {
        b.finish_and_clear();
    }
    if let Some(e) = write_error {
        return Err(e.context("writing the result while the run went on"));
    }
    let result = result?;
    let outputs = OutputOptions {
        meshes: args.meshes,
        measure: Some(softcap::measure::MeasureOptions {
            total_mass_kg: args.mass,
            ..Default::default()
        }),
        overlays: args.overlays,
        overlay_style: match args.overlay_style {
            Style::Outline => OverlayStyle::Outline,
            Style::Shaded => OverlayStyle::Shaded,
        },
        ..OutputOptions::default()
    };
    let t = Instant::now();
    let mut writing: Option<ProgressBar> = None;
    phase.store(WRITING, Ordering::SeqCst);
    write_outputs(
        &args.output,
        &model,
        &result,
        Some(&capture),
        &info,
        &outputs,
        &mut |what, done, of| {
            let b = writing.get_or_insert_with(|| progress::bar(quiet, "writing", 0));
            b.set_length(of as u64);
            b.set_position(done as u64);
            b.set_message(what.to_string());
        },
    )
    .with_context(|| format!("writing the outputs into {}", args.output.display()))?;
    if let Some(b) = writing {
        b.finish_and_clear();
    }
    phase.store(FINISHED, Ordering::SeqCst);
    let checkpoint = args.output.join(checkpoint_io::FILE_NAME);
    if checkpoint.exists() {
        std::fs::remove_file(&checkpoint)
            .with_context(|| format!("removing the finished run's {}", checkpoint.display()))?;
    }
    let write_s = t.elapsed().as_secs_f64();
    report(&model, &result);
    println!("writing the outputs: {write_s:.1} s");
    let flagged: Vec<&str> = result.flagged().map(|f| f.name.as_str()).collect();
    println!("result in {}", args.output.join("result.json").display());
    if !flagged.is_empty() && !args.keep_going {
        return Err(super::Untrusted(format!(
            "{} of {} frames are flagged (not trusted): {} — see their flags above and in result.json; pass --keep-going to exit 0 anyway",
            flagged.len(),
            result.frames.len(),
            summarize(&flagged)
        ))
        .into());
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

/// `--contours background`: a first fit from the other cues (the keypoints), the
/// masks by background subtraction around it (OUT/masks/), and the capture with them.
fn background_pass(
    args: &CaptureArgs,
    capture: Capture,
    model: &Model,
    options: &CaptureOptions,
) -> anyhow::Result<Capture> {
    use softcap::pipeline::masks::{MaskOptions, background_masks};
    let mut first = options.clone();
    first.evidence.silhouettes = SilhouetteSource::None;
    first.evidence.use_masks = false;
    first.global = None;
    first.resume = None;
    let t = Instant::now();
    let mut bar: Option<ProgressBar> = None;
    let first_fit = reconstruct(&capture, model, &first, &mut |p| {
        if let Progress::Stage { stage, steps } = p {
            if let Some(b) = bar.take() {
                b.finish_and_clear();
            }
            bar = Some(progress::bar(
                args.quiet,
                &format!("first fit: {stage}"),
                steps,
            ));
        } else if let (Progress::Step { .. }, Some(b)) = (p, &bar) {
            b.inc(1);
        }
    })
    .with_context(|| {
        format!(
            "{}: the first fit for --contours background (from the keypoints or init.json)",
            args.capture.display()
        )
    })?;
    if let Some(b) = bar.take() {
        b.finish_and_clear();
    }
    let fit_s = t.elapsed().as_secs_f64();
    let frames: Vec<(String, softcap::pose::Pose)> = first_fit
        .frames
        .iter()
        .map(|f| (f.name.clone(), f.pose.clone()))
        .collect();
    let dir = args.output.join("masks");
    let t = Instant::now();
    let b = progress::bar(
        args.quiet,
        "background masks",
        frames.len() * capture.calibration().len(),
    );
    background_masks(
        &capture,
        model,
        &frames,
        &first_fit.shape,
        &dir,
        &MaskOptions::default(),
        &mut |_, _, _| b.inc(1),
    )?;
    b.finish_and_clear();
    progress::note(
        args.quiet,
        None,
        &format!(
            "silhouettes: masks by background subtraction in {} ({:.2} s a frame for the first fit, {:.2} s for the masks)",
            dir.display(),
            fit_s / frames.len().max(1) as f64,
            t.elapsed().as_secs_f64() / frames.len().max(1) as f64
        ),
    );
    Ok(capture.with_masks(&dir))
}
