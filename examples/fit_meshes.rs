//! Fits the human model to scans of an animated character: point clouds sampled from
//! posed skin meshes (one PLY per frame, world frame, metres; 4,000 points each, uniform
//! on the surface), and reports how far the character's vertices lie from the fitted
//! skin.
//!
//! ```sh
//! cargo run --release --example fit_meshes -- ../shared/data/rendered/cesiumman_walk_trinocular/gt/meshes z [--frames N]
//! ```
//!
//! `z` says the meshes' world is z-up. See [`softcap::pipeline::fit_sequence`] for the
//! schedule (four key frames for the shape, then tracking).

use std::path::PathBuf;

use rand::{SeedableRng, rngs::StdRng};
use softcap::field::PosedModel;
use softcap::io::ply;
use softcap::mesh::sample_triangles;
use softcap::model::Model;
use softcap::observation::PointCloud;
use softcap::pipeline::{fit_sequence, skin_distances};
use softcap::skeleton::Axis;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = PathBuf::from(
        args.first()
            .map(String::as_str)
            .unwrap_or("../shared/data/rendered/cesiumman_walk_trinocular/gt/meshes"),
    );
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
    let t = std::time::Instant::now();
    let result = fit_sequence(&model, &clouds, 4);
    let elapsed = t.elapsed().as_secs_f64();
    println!(
        "shape (key frames {:?}): {}",
        result.keys,
        result
            .shape
            .coefficients
            .iter()
            .map(|c| format!("{c:.3}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    let (mut total, mut count, mut lost) = (0.0, 0usize, 0usize);
    for (k, (frame, mesh)) in result.frames.iter().zip(&meshes).enumerate() {
        let posed = PosedModel::new(&model, &frame.pose, &result.shape);
        let (d, l) = skin_distances(&posed, &mesh.vertices);
        lost += l;
        total += d.iter().sum::<f64>();
        count += d.len();
        println!(
            "frame {k:>3}: mean vertex distance {:.1} mm, {:.0} % of points within 2 cm, {} iterations{}",
            d.iter().sum::<f64>() / d.len().max(1) as f64 * 1e3,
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
        "{} frames: mean distance of {count} vertices to the fitted skin {:.1} mm ({lost} too far to measure); {:.1} s in all",
        result.frames.len(),
        total / count.max(1) as f64 * 1e3,
        elapsed
    );
    Ok(())
}
