//! `softcap demo`: what the project does end to end, on built-in data, in one command.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args as ClapArgs;
use rand::{SeedableRng, rngs::StdRng};
use softcap::check::{central_difference, compare_jacobians};
use softcap::field::PosedModel;
use softcap::io::{ply, pose as pose_io};
use softcap::mesh::{self, MeshOptions};
use softcap::model::Model;
use softcap::synthetic;

#[derive(ClapArgs)]
pub struct DemoArgs {
    /// Folder for the outputs.
    #[arg(short, long, default_value = "out/demo")]
    output: PathBuf,
    /// Seed of the synthetic data.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let out = &args.output;
    std::fs::create_dir_all(out)?;
    let mut rng = StdRng::seed_from_u64(args.seed);
    for model in [Model::human(), Model::quadruped()] {
        println!("== {}", model.name);
        print!(
            "{}",
            super::model::summary(&model)
                .lines()
                .next()
                .unwrap_or_default()
        );
        println!();
        let rest = PosedModel::new(&model, &model.rest_pose(), &model.neutral_shape());
        let mesh = mesh::extract(&rest, &MeshOptions::default());
        let topo = mesh::topology(&mesh);
        let (lo, hi) = softcap::render::bounds(&mesh);
        println!(
            "   rest mesh: {} vertices, {} triangles, {} open edges, {:.3} x {:.3} x {:.3} m",
            mesh.vertices.len(),
            mesh.triangles.len(),
            topo.open_or_bad_edges,
            hi.x - lo.x,
            hi.y - lo.y,
            hi.z - lo.z
        );
        ply::write_mesh(&out.join(format!("{}_rest.ply", model.name)), &mesh)?;
        super::model::write_picture(
            &model,
            &model.rest_pose(),
            &model.neutral_shape(),
            &out.join(format!("{}_rest.png", model.name)),
            600,
        )?;

        let pose = synthetic::random_pose(&model, &mut rng, 0.6, 0.0);
        let shape = model.neutral_shape();
        pose_io::write_pose(
            &out.join(format!("{}_pose.json", model.name)),
            &model,
            &pose,
            &shape,
        )?;
        super::model::write_picture(
            &model,
            &pose,
            &shape,
            &out.join(format!("{}_posed.png", model.name)),
            600,
        )?;
        let posed = PosedModel::new(&model, &pose, &shape);
        let points: Vec<_> = synthetic::sample_surface(&posed, 4000, &mut rng)
            .into_iter()
            .map(|p| p.0)
            .collect();
        ply::write_points(
            &out.join(format!("{}_surface_points.ply", model.name)),
            &points,
        )?;

        // Analytic Jacobian of the skin points, timed, and checked against central
        // differences on a subset.
        let n = model.layout().len();
        let mut rows = vec![0.0; points.len() * n];
        let t = Instant::now();
        let samples = posed.jacobian_rows(&points, &mut rows, true);
        let elapsed = t.elapsed();
        let params = posed.params().to_vec();
        let subset: Vec<usize> = (0..points.len()).step_by(200).collect();
        let mut analytic = Vec::new();
        let mut numeric = Vec::new();
        for &i in &subset {
            let s = samples[i].segment.unwrap_or(0);
            analytic.extend_from_slice(&rows[i * n..(i + 1) * n]);
            numeric.extend(central_difference(
                |q| PosedModel::from_params(&model, q).segment_field(s, &points[i]),
                &params,
                1e-6,
            ));
        }
        let check = compare_jacobians(&analytic, &numeric, n);
        println!(
            "   {} skin points at a random pose: Jacobian {} x {} in {:.2} ms; finite-difference check on {} rows: max relative error {:.1e}",
            points.len(),
            points.len(),
            n,
            elapsed.as_secs_f64() * 1e3,
            subset.len(),
            check.max_relative_error
        );
    }
    synthetic_fit(out, &mut rng)?;
    println!("outputs in {}", out.display());
    Ok(())
}

/// Shape and motion from synthetic scans: a body of unknown proportions (every length
/// and width 8 % off the model's) moves through five poses; a joint shape-and-pose fit
/// on the first frame's neighbourhood, then tracking, then the errors against the truth.
fn synthetic_fit(out: &std::path::Path, rng: &mut StdRng) -> anyhow::Result<()> {
    use softcap::fit::track::{TrackOptions, track};
    use softcap::fit::{FitOptions, Frame, SequenceLayout, fit};
    use softcap::observation::{ObservationSet, PointCloud};
    use softcap::pose::Pose;

    let model = Model::human();
    let layout = model.layout();
    println!("== synthetic capture: shape and motion of a human whose proportions are unknown");
    let mut truth_shape = model.neutral_shape();
    for (k, c) in truth_shape.coefficients.iter_mut().enumerate() {
        *c = if k % 2 == 0 { 1.08 } else { 0.92 };
    }
    let a = synthetic::random_pose(&model, rng, 0.5, 0.0);
    let b = synthetic::random_pose(&model, rng, 0.5, 0.0);
    let poses: Vec<Pose> = (0..5)
        .map(|k| {
            let t = k as f64 / 12.0;
            let mut p = a.clone();
            for (x, y) in p.angles.iter_mut().zip(&b.angles) {
                *x += t * (y - *x);
            }
            p
        })
        .collect();
    let clouds: Vec<PointCloud> = poses
        .iter()
        .map(|p| {
            let posed = PosedModel::new(&model, p, &truth_shape);
            let (points, _) = synthetic::noisy_cloud(&posed, 4000, 0.003, 0.05, 0.1, rng);
            PointCloud::new(points, "synthetic")
        })
        .collect::<Result<_, _>>()?;
    ply::write_points(&out.join("synthetic_frame0.ply"), clouds[0].points())?;

    // Shape and pose on frames 0, 2 and 4 together, from the model's own shape and
    // poses 5° off.
    let keys = [0, 2, 4];
    let seq = SequenceLayout::new(&model, keys.len());
    let starts: Vec<Vec<f64>> = keys
        .iter()
        .map(|&k| {
            synthetic::perturb_pose(&model, &poses[k], rng, 5f64.to_radians(), 0.02)
                .to_params(&model.neutral_shape())
        })
        .collect();
    let frames: Vec<Frame> = keys
        .iter()
        .map(|&k| Frame {
            observations: vec![&clouds[k]],
        })
        .collect();
    let t = Instant::now();
    let all: Vec<usize> = (0..seq.len()).collect();
    let joint = fit(
        &model,
        &frames,
        &seq.assemble(&starts),
        &all,
        &FitOptions::default(),
    );
    let (first, shape) = Pose::from_params(layout, &seq.frame_params(&joint.params, 0));
    let errors: Vec<f64> = shape
        .coefficients
        .iter()
        .zip(&truth_shape.coefficients)
        .map(|(f, t)| (f / t - 1.0).abs() * 100.0)
        .collect();
    let mut sorted = errors.clone();
    sorted.sort_by(f64::total_cmp);
    println!(
        "   shape fit (3 frames, 4,000 points each, 3 mm noise, 5 % outliers): {} iterations, {:.0} ms; coefficient errors median {:.2} %, worst {:.2} % ({})",
        joint.iterations(),
        t.elapsed().as_secs_f64() * 1e3,
        sorted[sorted.len() / 2],
        sorted[sorted.len() - 1],
        layout.names()[layout.pose_len()
            + errors
                .iter()
                .position(|e| *e == sorted[sorted.len() - 1])
                .unwrap_or(0)]
    );
    let observations: Vec<Vec<&dyn ObservationSet>> = clouds
        .iter()
        .map(|c| vec![c as &dyn ObservationSet])
        .collect();
    let t = Instant::now();
    let tracked = track(
        &model,
        &shape,
        &observations,
        &first,
        &TrackOptions::default(),
        |_, _| {},
    );
    let per_frame = t.elapsed().as_secs_f64() * 1e3 / tracked.len() as f64;
    for (k, (f, truth)) in tracked.iter().zip(&poses).enumerate() {
        let root = (f.pose.translation - truth.translation).norm() * 1e3;
        let knee = model.layout().index_of("l_shin.x").map_or(0.0, |i| {
            (f.pose.angles[i - 3] - truth.angles[i - 3]).to_degrees()
        });
        println!(
            "   frame {k}: root error {root:.1} mm, left knee error {knee:+.2}°, {:.0} % of points within 2 cm, {} iterations",
            f.fit.inlier_fraction[0] * 100.0,
            f.fit.iterations()
        );
        pose_io::write_pose(
            &out.join(format!("synthetic_fit_{k}.json")),
            &model,
            &f.pose,
            &shape,
        )?;
    }
    println!("   tracking: {per_frame:.0} ms per frame");
    super::model::write_picture(
        &model,
        &tracked[0].pose,
        &shape,
        &out.join("synthetic_fit_0.png"),
        600,
    )?;
    Ok(())
}
