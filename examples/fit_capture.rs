//! Shape and motion from a capture folder (DESIGN.md §6): trinocular stereo clouds and,
//! where the capture has masks, silhouette rays from every camera; then the silhouette
//! agreement (IoU of the fitted model's projection with the masks, per view) and, when
//! the capture has `gt/meshes/`, the distance of the true skin's vertices to the fitted
//! skin. Runs twice: stereo alone, and stereo with silhouettes.
//!
//! ```sh
//! cargo run --release --example fit_capture -- ../shared/data/rendered/cesiumman_walk_trinocular [--frames N]
//! ```

use std::path::PathBuf;

use softcap::capture::Capture;
use softcap::contour::{ContourOptions, iou};
use softcap::field::PosedModel;
use softcap::model::Model;
use softcap::pipeline::{
    CaptureObservations, fit_observed_sequence, model_silhouettes, skin_distances,
    standing_behind_surface,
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
    let model = Model::human().with_up(Axis::Z);
    let t = std::time::Instant::now();
    let seen = CaptureObservations::load(
        &capture,
        &names,
        &CloudOptions::default(),
        &ContourOptions::default(),
        |_, _, _| {},
    )?;
    let (clouds, rays) = (&seen.clouds, &seen.rays);
    println!(
        "{} frames: {:.0} stereo points and {:.0} silhouette rays per frame on average ({:.1} s)",
        names.len(),
        clouds.iter().map(|c| c.points().len()).sum::<usize>() as f64 / names.len() as f64,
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
        let result = fit_observed_sequence(&model, &observations, 3, |k| {
            standing_behind_surface(&model, &clouds[k], &eye, 0.1)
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
        let (mut dist, mut count) = (0.0, 0usize);
        for (f, frame) in names.iter().zip(&result.frames) {
            let posed = PosedModel::new(&model, &frame.pose, &result.shape);
            let loaded = capture.load_frame(f)?;
            if let Some(masks) = &loaded.masks {
                let views: Vec<_> = calib
                    .names
                    .iter()
                    .zip(masks)
                    .filter_map(|(name, m)| Some((calib.camera(name)?, m.width(), m.height())))
                    .collect();
                for (k, (mask, silhouette)) in masks
                    .iter()
                    .zip(model_silhouettes(&posed, &views))
                    .enumerate()
                {
                    ious[k] += iou(mask, &silhouette);
                }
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
    }
    Ok(())
}
