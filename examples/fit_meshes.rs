//! Fits the human model to scans of an animated character: point clouds sampled from
//! posed skin meshes (one PLY per frame, world frame, metres), and reports how far the
//! character's vertices lie from the fitted skin.
//!
//! ```sh
//! cargo run --release --example fit_meshes -- ../shared/data/rendered/cesiumman_walk_trinocular/gt/meshes [--up z] [--frames N]
//! ```
//!
//! Shape and pose are fitted jointly on four frames spread over the clip (each first
//! posed alone from the rest pose standing at the scan's median), then every frame is
//! tracked from the previous one with that shape.

use std::path::PathBuf;

use rand::{SeedableRng, rngs::StdRng};
use softcap::field::PosedModel;
use softcap::fit::{FitOptions, Frame, SequenceLayout, fit};
use softcap::io::ply;
use softcap::mesh::sample_triangles;
use softcap::model::Model;
use softcap::observation::{ObservationSet, PointCloud};
use softcap::pose::Pose;
use softcap::skeleton::Axis;
use softcap::track::{TrackOptions, track};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = PathBuf::from(args.first().expect("a folder of PLY meshes"));
    let up = if args.iter().any(|a| a == "z") {
        Axis::Z
    } else {
        Axis::Y
    };
    let limit: usize = args
        .iter()
        .position(|a| a == "--frames")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(usize::MAX);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "ply"))
        .collect();
    files.sort();
    files.truncate(limit);
    let meshes: Vec<_> = files
        .iter()
        .map(|f| ply::read_mesh(f))
        .collect::<Result<_, _>>()?;
    let model = Model::human().with_up(up);
    let mut rng = StdRng::seed_from_u64(0);
    let clouds: Vec<PointCloud> = meshes
        .iter()
        .zip(&files)
        .map(|(m, f)| {
            PointCloud::new(
                sample_triangles(m, 4000, &mut rng),
                &f.display().to_string(),
            )
        })
        .collect::<Result<_, _>>()?;
    let layout = model.layout();
    let pose_free: Vec<usize> = (0..layout.pose_len()).collect();

    // 1. Each key frame alone, from the rest pose at the scan's median.
    let keys: Vec<usize> = (0..4).map(|k| k * (clouds.len() - 1) / 3).collect();
    let one = SequenceLayout::new(&model, 1);
    let mut key_params = Vec::new();
    for &k in &keys {
        let start = standing_at_median(&model, &clouds[k]);
        let frames = [Frame {
            observations: vec![&clouds[k]],
        }];
        let r = fit(
            &model,
            &frames,
            &one.assemble(&[start.to_params(&model.neutral_shape())]),
            &one.in_every_frame(&pose_free),
            &FitOptions::default(),
        );
        key_params.push(one.frame_params(&r.params, 0));
    }
    // 2. Shape and the key poses together.
    let seq = SequenceLayout::new(&model, keys.len());
    let frames: Vec<Frame> = keys
        .iter()
        .map(|&k| Frame {
            observations: vec![&clouds[k]],
        })
        .collect();
    let all: Vec<usize> = (0..seq.len()).collect();
    let joint = fit(
        &model,
        &frames,
        &seq.assemble(&key_params),
        &all,
        &FitOptions::field_only(),
    );
    let (first, shape) = Pose::from_params(layout, &seq.frame_params(&joint.params, 0));
    println!(
        "shape: {}",
        shape
            .coefficients
            .iter()
            .map(|c| format!("{c:.3}"))
            .collect::<Vec<_>>()
            .join(" ")
    );

    // 3. Track every frame from the first key pose.
    let observations: Vec<Vec<&dyn ObservationSet>> = clouds
        .iter()
        .map(|c| vec![c as &dyn ObservationSet])
        .collect();
    let t = std::time::Instant::now();
    let tracked = track(
        &model,
        &shape,
        &observations,
        &first,
        &TrackOptions::default(),
        |_, _| {},
    );
    let per_frame = t.elapsed().as_secs_f64() / clouds.len() as f64;
    let mut total = 0.0;
    let mut count = 0usize;
    let mut lost = 0usize;
    for (k, (frame, mesh)) in tracked.iter().zip(&meshes).enumerate() {
        let posed = PosedModel::new(&model, &frame.pose, &shape);
        let d: Vec<f64> = mesh
            .vertices
            .iter()
            .filter_map(|v| posed.distance_to_skin(v))
            .collect();
        lost += mesh.vertices.len() - d.len();
        let mean = d.iter().sum::<f64>() / d.len().max(1) as f64;
        total += d.iter().sum::<f64>();
        count += d.len();
        println!(
            "frame {k:>3}: mean vertex distance {:.1} mm, {:.0} % of points within 2 cm, {} iterations{}",
            mean * 1e3,
            frame.fit.inlier_fraction[0] * 100.0,
            frame.fit.iterations(),
            frame
                .fit
                .failure
                .as_ref()
                .map(|f| format!(", FAILED: {f}"))
                .unwrap_or_default()
        );
    }
    println!(
        "{} frames: mean distance of {} vertices to the fitted skin {:.1} mm ({} vertices too far to measure); tracking {:.0} ms/frame",
        tracked.len(),
        count,
        total / count.max(1) as f64 * 1e3,
        lost,
        per_frame * 1e3
    );
    Ok(())
}

fn standing_at_median(model: &Model, cloud: &PointCloud) -> Pose {
    let median = |k: usize| {
        let mut v: Vec<f64> = cloud.points().iter().map(|p| p[k]).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mut pose = model.rest_pose();
    let posed = PosedModel::new(model, &pose, &model.neutral_shape());
    let n = model.segments().len() as f64;
    let centre = (0..model.segments().len())
        .map(|s| posed.segment_frame(s).1)
        .sum::<nalgebra::Vector3<f64>>()
        / n;
    pose.translation += nalgebra::Vector3::new(median(0), median(1), median(2)) - centre;
    pose
}
