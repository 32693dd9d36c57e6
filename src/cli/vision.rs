//! `softcap disparity` and `softcap stereo`: correlation stereo on a rectified pair or on
//! a frame of a capture directory.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;

use softcap::capture::Capture;
use softcap::io::pfm::write_pfm;
use softcap::io::ply::write_points;
use softcap::stereo::{CloudOptions, GreyImage, MatchOptions, StereoRig, match_rectified};

/// Matching options shared by both commands; each overrides the command's preset.
#[derive(Args)]
pub struct MatchArgs {
    /// Half-size of the correlation window (window = 2r+1 pixels).
    #[arg(long)]
    window_radius: Option<usize>,
    /// Smallest accepted NCC score.
    #[arg(long, allow_negative_numbers = true)]
    min_ncc: Option<f32>,
    /// Uniqueness margin (0 disables).
    #[arg(long, allow_negative_numbers = true)]
    uniqueness: Option<f32>,
    /// Smallest standard deviation of a window's signal.
    #[arg(long, allow_negative_numbers = true)]
    min_texture: Option<f32>,
    /// Shiftable-window radius, pixels (0 = centred windows only).
    #[arg(long)]
    window_shift: Option<usize>,
    /// Clip of the Sobel prefilter (0 = correlate grey levels).
    #[arg(long, allow_negative_numbers = true)]
    prefilter_cap: Option<f32>,
}

impl MatchArgs {
    /// Checks each given value's range, naming the option as the user typed it.
    fn check(&self) -> anyhow::Result<()> {
        use softcap::stereo::ncc::{MAX_RADIUS, MAX_SHIFT};
        if let Some(r) = self.window_radius {
            anyhow::ensure!(
                (1..=MAX_RADIUS).contains(&r),
                "--window-radius {r}: must be 1 to {MAX_RADIUS} pixels (the window is 2r+1 pixels wide)"
            );
        }
        if let Some(v) = self.min_ncc {
            anyhow::ensure!(
                (-1.0..=1.0).contains(&v),
                "--min-ncc {v}: must be a correlation score from -1 to 1"
            );
        }
        if let Some(v) = self.uniqueness {
            anyhow::ensure!(
                v.is_finite() && (0.0..1.0).contains(&v),
                "--uniqueness {v}: must be a margin in [0, 1) (0 disables the test)"
            );
        }
        if let Some(v) = self.min_texture {
            anyhow::ensure!(
                v.is_finite() && v >= 0.0,
                "--min-texture {v}: must be a standard deviation ≥ 0"
            );
        }
        if let Some(v) = self.window_shift {
            anyhow::ensure!(
                v <= MAX_SHIFT,
                "--window-shift {v}: must be 0 to {MAX_SHIFT} pixels"
            );
        }
        if let Some(v) = self.prefilter_cap {
            anyhow::ensure!(
                v.is_finite() && v >= 0.0,
                "--prefilter-cap {v}: must be a number ≥ 0 (0 correlates grey levels)"
            );
        }
        Ok(())
    }

    fn options(&self, base: MatchOptions, min_disparity: i32, max_disparity: i32) -> MatchOptions {
        let mut o = base;
        o.min_disparity = min_disparity;
        o.max_disparity = max_disparity;
        if let Some(v) = self.window_radius {
            o.window_radius = v;
        }
        if let Some(v) = self.min_ncc {
            o.min_ncc = v;
        }
        if let Some(v) = self.uniqueness {
            o.uniqueness = v;
        }
        if let Some(v) = self.min_texture {
            o.min_texture = v;
        }
        if let Some(v) = self.window_shift {
            o.window_shift = v;
        }
        if let Some(v) = self.prefilter_cap {
            o.prefilter_cap = v;
        }
        o
    }
}

/// `softcap disparity LEFT RIGHT`.
#[derive(Args)]
pub struct DisparityArgs {
    /// Left image of a rectified pair.
    left: PathBuf,
    /// Right image of the same pair (same size).
    right: PathBuf,
    /// Largest disparity searched, pixels (the search is [min-disp, max-disp)).
    #[arg(long, allow_negative_numbers = true)]
    max_disp: i32,
    /// Smallest disparity searched, pixels.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    min_disp: i32,
    #[command(flatten)]
    matching: MatchArgs,
    /// Output disparity map (PFM, +inf where no disparity).
    #[arg(short, long)]
    output: PathBuf,
}

/// `softcap stereo CAPTURE`.
#[derive(Args)]
pub struct StereoArgs {
    /// Capture directory (intri.yml, extri.yml, images/, optional masks/).
    capture: PathBuf,
    /// Frame name (file stem, e.g. 000000).
    #[arg(long)]
    frame: String,
    /// Reference camera paired with every other one (default: the first camera).
    #[arg(long)]
    reference: Option<String>,
    /// Nearest depth kept, metres.
    #[arg(long)]
    near: Option<f64>,
    /// Farthest depth kept, metres.
    #[arg(long)]
    far: Option<f64>,
    /// Largest disparity searched when no depth range is given, pixels.
    #[arg(long, default_value_t = 128)]
    max_disp: i32,
    /// Ignore the capture's masks.
    #[arg(long)]
    no_masks: bool,
    #[command(flatten)]
    matching: MatchArgs,
    /// Output point cloud (PLY, world frame, metres).
    #[arg(short, long)]
    output: PathBuf,
}

fn grey(path: &PathBuf) -> anyhow::Result<GreyImage> {
    let img = image::open(path)
        .map_err(|e| anyhow::anyhow!("{}: cannot read the image: {e}", path.display()))?;
    Ok(GreyImage::from_rgb(&img.to_rgb8()))
}

pub fn disparity(args: DisparityArgs) -> anyhow::Result<()> {
    args.matching.check()?;
    anyhow::ensure!(
        args.max_disp > args.min_disp,
        "--max-disp {}: must be larger than --min-disp {} (the search is [min-disp, max-disp))",
        args.max_disp,
        args.min_disp
    );
    super::distinct_output(&args.output, &[&args.left, &args.right])?;
    let left = grey(&args.left)?;
    let right = grey(&args.right)?;
    anyhow::ensure!(
        (left.width, left.height) == (right.width, right.height),
        "{} is {}×{} pixels but {} is {}×{}: the images of a rectified pair have one size",
        args.left.display(),
        left.width,
        left.height,
        args.right.display(),
        right.width,
        right.height
    );
    let options = args
        .matching
        .options(MatchOptions::default(), args.min_disp, args.max_disp - 1);
    let disp = match_rectified(&left, &right, &options, None).with_context(|| {
        format!(
            "matching {} against {}",
            args.left.display(),
            args.right.display()
        )
    })?;
    let valid = disp.data.iter().filter(|d| d.is_finite()).count();
    write_pfm(&args.output, &disp)?;
    println!(
        "{}: {}x{}, {:.1} % of pixels with a disparity",
        args.output.display(),
        disp.width,
        disp.height,
        100.0 * valid as f64 / disp.data.len().max(1) as f64
    );
    Ok(())
}

pub fn stereo(args: StereoArgs) -> anyhow::Result<()> {
    args.matching.check()?;
    anyhow::ensure!(
        args.max_disp > 0,
        "--max-disp {}: must be at least 1 pixel",
        args.max_disp
    );
    if let (Some(n), Some(f)) = (args.near, args.far) {
        anyhow::ensure!(
            n.is_finite() && f.is_finite() && n > 0.0 && f > n,
            "--near {n} --far {f}: give depths in metres with 0 < near < far"
        );
    }
    let capture = Capture::open(&args.capture)?;
    let frame = capture.load_frame(&args.frame)?;
    let depth_range = match (args.near, args.far) {
        (Some(n), Some(f)) => Some((n, f)),
        (None, None) => None,
        _ => bail!("give both --near and --far, or neither"),
    };
    let options = CloudOptions {
        matching: args
            .matching
            .options(MatchOptions::textured_surface(), 0, args.max_disp - 1),
        depth_range,
        use_masks: !args.no_masks,
        ..CloudOptions::default()
    };
    let calib = capture.calibration();
    let reference = args
        .reference
        .clone()
        .or_else(|| calib.names().into_iter().next())
        .context("the calibration has no cameras")?;
    let sizes: Vec<(usize, usize)> = frame
        .images
        .iter()
        .map(|i| (i.width() as usize, i.height() as usize))
        .collect();
    let rig = StereoRig::reference_pairs(calib, &sizes, &reference)?;
    let (points, reports) = rig
        .cloud(&frame, &options)
        .with_context(|| format!("stereo on frame {}", args.frame))?;
    for r in &reports {
        println!(
            "pair {}-{}: {} pixels matched, {} points kept",
            r.left, r.right, r.matched, r.kept
        );
    }
    write_points(&args.output, &points)?;
    println!("{}: {} points", args.output.display(), points.len());
    Ok(())
}
