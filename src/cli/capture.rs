//! `softcap capture`: shape and motion from a capture folder.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args as ClapArgs;
use softcap::camera::Camera;
use softcap::capture::Capture;
use softcap::contour::{ContourOptions, iou};
use softcap::field::PosedModel;
use softcap::io::pose as pose_io;
use softcap::pipeline::{
    CaptureObservations, ImageContourOptions, PipelineError, PointSource, View,
    fit_observed_sequence, fit_sequence_with_image_contours, model_silhouettes, standing_at_median,
    standing_behind_surface,
};
use softcap::stereo::CloudOptions;

use super::fit::Up;

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Contours {
    Masks,
    Images,
    None,
}

#[derive(ClapArgs)]
pub struct CaptureArgs {
    /// Capture folder: intri.yml, extri.yml, images/<cam>/<frame>, optional masks/.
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
    /// Key frames for the shape fit.
    #[arg(long, default_value_t = 3)]
    keys: usize,
    /// Where the silhouette contours come from: the capture's masks, the images (an
    /// active contour around the fitted model, then a final refinement fit), or nowhere
    /// (stereo points only). Default: masks when the capture has them, else images.
    #[arg(long, value_enum)]
    contours: Option<Contours>,
    /// Fit as if the capture had no masks (stereo over the whole scene, cut down to the
    /// subject; contours from the images); the masks then only score the fit (IoU).
    #[arg(long)]
    ignore_masks: bool,
    /// Contour-and-fit rounds of the final refinement with `--contours images`.
    #[arg(long, default_value_t = 2)]
    refinements: usize,
    /// Also write, per camera and frame, the image with the fitted model's outline (green)
    /// and the observed contour (red: the mask's, or the one found in the image).
    #[arg(long)]
    overlays: bool,
    /// Output folder: poses/<frame>.json, overlays/<cam>/<frame>.png.
    #[arg(short, long)]
    output: PathBuf,
}

pub fn run(args: CaptureArgs) -> anyhow::Result<()> {
    let model = super::load_model(&args.model)?.with_up(args.up.into());
    let capture = Capture::open(&args.capture)?;
    let names: Vec<String> = capture
        .frames()
        .iter()
        .take(args.frames.unwrap_or(usize::MAX))
        .cloned()
        .collect();
    anyhow::ensure!(!names.is_empty(), "{}: no frames", args.capture.display());
    let seen = CaptureObservations::load(
        &capture,
        &names,
        &CloudOptions {
            use_masks: !args.ignore_masks,
            ..CloudOptions::default()
        },
        &ContourOptions::default(),
        model.up(),
        |f, c, r, source| {
            println!(
                "frame {f}: {} {}, {} silhouette rays",
                c.points().len(),
                match source {
                    PointSource::Stereo => "stereo points",
                    PointSource::StereoSubject => "stereo points on the subject",
                    PointSource::VisualHull => "visual-hull points (no stereo match)",
                },
                r.iter().map(|s| s.rays().len()).sum::<usize>()
            )
        },
    )
    .with_context(|| args.capture.display().to_string())?;
    let masked = capture.has_masks() && !args.ignore_masks;
    let contours = args.contours.unwrap_or(if masked {
        Contours::Masks
    } else {
        Contours::Images
    });
    anyhow::ensure!(
        contours != Contours::Masks || masked,
        "{}: --contours masks, but the capture has no masks/ (or --ignore-masks)",
        args.capture.display()
    );
    let observations = seen.sets(contours == Contours::Masks);
    let calib = capture.calibration();
    let eye = calib
        .names
        .first()
        .and_then(|n| calib.camera(n))
        .map(|c| c.centre())
        .context("the calibration has no cameras")?;
    // Stereo sees the near side of the body; the visual hull surrounds it.
    let start = |k: usize| match seen.sources[k] {
        PointSource::Stereo | PointSource::StereoSubject => {
            standing_behind_surface(&model, &seen.clouds[k], &eye, 0.1)
        }
        PointSource::VisualHull => standing_at_median(&model, &seen.clouds[k]),
    };
    let options = ImageContourOptions::default();
    let (result, found) = if contours == Contours::Images {
        let views = |k: usize| -> Result<Vec<View>, PipelineError> {
            let loaded = capture.load_frame(&names[k])?;
            calib
                .names
                .iter()
                .zip(loaded.images)
                .map(|(name, image)| {
                    let camera = calib
                        .camera(name)
                        .ok_or_else(|| PipelineError::NoCamera(name.clone()))?;
                    Ok((name.clone(), camera.clone(), image))
                })
                .collect()
        };
        let (fit, found) = fit_sequence_with_image_contours(
            &model,
            &seen.clouds,
            views,
            args.keys,
            start,
            &options,
            args.refinements,
        )
        .with_context(|| args.capture.display().to_string())?;
        (fit, Some(found))
    } else {
        (
            fit_observed_sequence(&model, &observations, args.keys, start),
            None,
        )
    };
    println!(
        "shape: {}",
        model
            .layout()
            .names()
            .iter()
            .skip(model.layout().pose_len())
            .zip(&result.shape.coefficients)
            .map(|(n, c)| format!("{n} {c:.3}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let mut ious = vec![(0.0, 0usize); calib.names.len()];
    for (k, (f, frame)) in names.iter().zip(&result.frames).enumerate() {
        let loaded = capture.load_frame(f)?;
        // Cameras with an image, in calibration order.
        let views: Vec<(usize, &str, &Camera, &image::RgbImage)> = calib
            .names
            .iter()
            .enumerate()
            .filter_map(|(k, name)| {
                Some((k, name.as_str(), calib.camera(name)?, loaded.images.get(k)?))
            })
            .collect();
        let pose = &frame.pose;
        let fit = &frame.fit;
        let found = found.as_ref().map(|c| &c[k]);
        if let Some(c) = found {
            println!(
                "frame {f}: image contours {}",
                c.iter()
                    .zip(&views)
                    .map(|(c, v)| format!(
                        "{}: {} of {} snaxels on an edge ({} rejected by depth, {} weak)",
                        v.1,
                        c.pixels.len(),
                        c.predicted,
                        c.rejected_by_depth,
                        c.without_edge
                    ))
                    .collect::<Vec<_>>()
                    .join("; ")
            );
        }
        pose_io::write_pose(
            &args.output.join("poses").join(format!("{f}.json")),
            &model,
            pose,
            &result.shape,
        )?;
        let posed = PosedModel::new(&model, pose, &result.shape);
        let sizes: Vec<_> = views
            .iter()
            .map(|v| (v.2, v.3.width(), v.3.height()))
            .collect();
        let silhouettes = model_silhouettes(&posed, &sizes);
        for (view, ((k, name, _, image), silhouette)) in
            views.into_iter().zip(&silhouettes).enumerate()
        {
            let mask = loaded.masks.as_ref().and_then(|m| m.get(k));
            if let Some(mask) = mask {
                ious[k].0 += iou(mask, silhouette);
                ious[k].1 += 1;
            }
            if args.overlays {
                let img = match found {
                    Some(c) => softcap::render::overlay_points(
                        &softcap::render::overlay_outlines(image, silhouette, None),
                        &c[view].pixels,
                        [230, 40, 40],
                    ),
                    None => softcap::render::overlay_outlines(
                        image,
                        silhouette,
                        mask.filter(|_| contours == Contours::Masks),
                    ),
                };
                let path = args
                    .output
                    .join("overlays")
                    .join(name)
                    .join(format!("{f}.png"));
                softcap::io::write_atomic(&path, |out| {
                    let mut buf = std::io::Cursor::new(Vec::new());
                    img.write_to(&mut buf, image::ImageFormat::Png)
                        .map_err(std::io::Error::other)?;
                    out.write_all(buf.get_ref())
                })?;
            }
        }
        println!(
            "frame {f}: {:.0} % of points within 2 cm of the skin, {} iterations{}",
            fit.inlier_fraction[0] * 100.0,
            fit.iterations(),
            fit.failure
                .as_ref()
                .map(|w| format!(", FAILED: {w}"))
                .unwrap_or_default()
        );
    }
    for (name, (sum, n)) in calib.names.iter().zip(&ious) {
        if *n > 0 {
            println!(
                "camera {name}: mean IoU of the fitted model with the masks {:.3}",
                sum / *n as f64
            );
        }
    }
    println!("poses in {}", args.output.join("poses").display());
    Ok(())
}
