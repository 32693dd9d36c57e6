//! Shape and motion from a capture folder (DESIGN.md §6): trinocular stereo clouds and,
//! where the capture has masks, silhouette rays from every camera; then the silhouette
//! agreement (IoU of the fitted model's projection with the masks, per view) and, when
//! the capture has `gt/meshes/`, the distance of the true skin's vertices to the fitted
//! skin, and the IoU in the cameras held out under `gt/holdout/`. Runs twice: stereo
//! alone, and stereo with silhouettes. Where the rig gives no stereo (a wide ring), the
//! masks' visual hull stands in for the stereo points.
//!
//! ```sh
//! cargo run --release --example fit_capture -- ../shared/data/rendered/cesiumman_walk_trinocular [--frames N]
//! cargo run --release --example fit_capture -- ../shared/data/rendered/fox_walk_ring5 --model quadruped
//! ```

use std::path::PathBuf;

use softcap::capture::Capture;
use softcap::contour::{ContourOptions, iou};
use softcap::field::PosedModel;
use softcap::model::Model;
use softcap::pipeline::{
    CaptureObservations, PointSource, fit_observed_sequence, model_silhouettes, skin_distances,
    standing_at_median, standing_behind_surface,
};
use softcap::skeleton::Axis;
use softcap::stereo::CloudOptions;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = PathBuf::from(
        args.first()
            .map(String::as_str)
            .unwrap_or("../shared/data/rendered/cesiumman_walk_trinocular"),
    );
    let limit: usize = args
        .iter()
        .position(|a| a == "--frames")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(usize::MAX);
    let capture = Capture::open(&root)?;
    let names: Vec<String> = capture.frames().iter().take(limit).cloned().collect();
    let model = match args
        .iter()
        .position(|a| a == "--model")
        .and_then(|i| args.get(i + 1))
    {
        Some(m) if m == "quadruped" => Model::quadruped(),
        Some(m) if m != "human" => Model::from_toml_file(std::path::Path::new(m))?,
        _ => Model::human(),
    }
    .with_up(Axis::Z);
    // Cameras the fit never sees, when the capture holds some out (`gt/holdout/`).
    let holdout = root.join("gt/holdout");
    let holdout = holdout
        .join("intri.yml")
        .exists()
        .then(|| Capture::open(&holdout))
        .transpose()?;
    let t = std::time::Instant::now();
    let seen = CaptureObservations::load(
        &capture,
        &names,
        &CloudOptions::default(),
        &ContourOptions::default(),
        model.up(),
        |_, _, _, _| {},
    )?;
    let (clouds, rays) = (&seen.clouds, &seen.rays);
    println!(
        "{} frames: {:.0} {} and {:.0} silhouette rays per frame on average ({:.1} s)",
        names.len(),
        clouds.iter().map(|c| c.points().len()).sum::<usize>() as f64 / names.len() as f64,
        if seen.sources.contains(&PointSource::VisualHull) {
            "visual-hull points (no stereo match)"
        } else {
            "stereo points"
        },
        rays.iter()
            .map(|r| r.iter().map(|s| s.rays().len()).sum::<usize>())
            .sum::<usize>() as f64
            / names.len() as f64,
        t.elapsed().as_secs_f64()
    );
    let calib = capture.calibration();
    for with_silhouettes in [false, true] {
        let observations = seen.sets(with_silhouettes);
        let t = std::time::Instant::now();
        let eye = calib
            .camera(&calib.names[0])
            .map(|c| c.centre())
            .unwrap_or_default();
        let result = fit_observed_sequence(&model, &observations, 3, |k| match seen.sources[k] {
            PointSource::Stereo | PointSource::StereoSubject => {
                standing_behind_surface(&model, &clouds[k], &eye, 0.1)
            }
            PointSource::VisualHull => standing_at_median(&model, &clouds[k]),
        });
        let elapsed = t.elapsed().as_secs_f64();
        for (k, fr) in result.frames.iter().enumerate() {
            println!(
                "  frame {k}: {:.0} % of points within 2 cm, {} iterations{}",
                fr.fit.inlier_fraction[0] * 100.0,
                fr.fit.iterations(),
                fr.fit
                    .failure
                    .as_ref()
                    .map(|f| format!(", FAILED: {f}"))
                    .unwrap_or_default()
            );
        }
        let mut ious = vec![0.0; calib.names.len()];
        let held_names = holdout
            .as_ref()
            .map(|h| h.calibration().names.clone())
            .unwrap_or_default();
        let mut held = vec![0.0; held_names.len()];
        let (mut dist, mut count) = (0.0, 0usize);
        for (f, frame) in names.iter().zip(&result.frames) {
            let posed = PosedModel::new(&model, &frame.pose, &result.shape);
            add_ious(&posed, &capture, f, &mut ious)?;
            if let Some(h) = &holdout {
                add_ious(&posed, h, f, &mut held)?;
            }
            let gt = root.join("gt/meshes").join(format!("{f}.ply"));
            if gt.exists() {
                let mesh = softcap::io::ply::read_mesh(&gt)?;
                let (d, _) = skin_distances(&posed, &mesh.vertices);
                dist += d.iter().sum::<f64>();
                count += d.len();
            }
        }
        let n = names.len() as f64;
        println!(
            "{}: IoU per view {} (mean {:.3}); true-skin vertices to fitted skin {:.1} mm; fit {:.1} s",
            if with_silhouettes {
                "stereo + silhouettes"
            } else {
                "stereo alone"
            },
            calib
                .names
                .iter()
                .zip(&ious)
                .map(|(c, v)| format!("{c}: {:.3}", v / n))
                .collect::<Vec<_>>()
                .join(", "),
            ious.iter().sum::<f64>() / (n * ious.len() as f64),
            dist / count.max(1) as f64 * 1e3,
            elapsed
        );
        if !held.is_empty() {
            println!(
                "  held-out views: IoU {}",
                held_names
                    .iter()
                    .zip(&held)
                    .map(|(c, v)| format!("{c}: {:.3}", v / n))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }
    Ok(())
}

/// Adds to `sums[k]` the IoU of `posed`'s silhouette with camera `k`'s mask of frame `f`
/// of `capture`, for every camera with a mask.
fn add_ious(
    posed: &PosedModel,
    capture: &Capture,
    f: &str,
    sums: &mut [f64],
) -> anyhow::Result<()> {
    let loaded = capture.load_frame(f)?;
    if let Some(masks) = &loaded.masks {
        let calib = capture.calibration();
        let views: Vec<_> = calib
            .names
            .iter()
            .zip(masks)
            .filter_map(|(name, m)| Some((calib.camera(name)?, m.width(), m.height())))
            .collect();
        for (k, (mask, silhouette)) in masks
            .iter()
            .zip(model_silhouettes(posed, &views))
            .enumerate()
        {
            sums[k] += iou(mask, &silhouette);
        }
    }
    Ok(())
}
