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

/// The main job on a built-in synthetic capture: a body of unknown proportions (every
/// length and width 8 % off the model's, in random directions) walks through a smooth
/// random motion in front of four cameras; each frame has the noisy stereo points of a
/// front pair, their lines of sight and every camera's silhouette. [`reconstruct_sequence`]
/// — what `softcap capture` runs — initializes it automatically, tracks it and fits shape
/// and motion globally; the result is written as `softcap capture` writes it and scored
/// against the truth.
fn synthetic_fit(out: &std::path::Path, rng: &mut StdRng) -> anyhow::Result<()> {
    use nalgebra::Point3;
    use rand::Rng;
    use softcap::io::result::{ResultFile, write_result};
    use softcap::pipeline::{CaptureOptions, Progress, reconstruct_sequence};
    use softcap::pose::Shape;

    const FRAMES: usize = 12;
    let model = Model::human();
    let layout = model.layout();
    println!(
        "== synthetic capture: {FRAMES} frames of a walking human whose proportions are unknown, four cameras"
    );
    let truth_shape = Shape {
        coefficients: (0..layout.shape_len())
            .map(|_| if rng.random_bool(0.5) { 1.08 } else { 0.92 })
            .collect(),
    };
    let truth = synthetic::smooth_motion(&model, rng, FRAMES, 30.0, 20f64.to_radians());
    let cameras = synthetic::ring_cameras(4, 3.0, 0.3, Point3::new(0.0, 0.95, 0.0))?;
    let seed = rng.random::<u64>();
    let sequence = synthetic::observed_sequence(
        &model,
        &truth_shape,
        &truth,
        &cameras,
        0.35,
        3000,
        0.005,
        seed,
    )?;
    let mut progress = |p: Progress| match p {
        Progress::Stage { stage, steps } => println!("   {stage} ({steps} step(s))"),
        Progress::Note(n) => println!("   note: {n}"),
        Progress::Step { .. } => {}
    };
    let t = Instant::now();
    let result =
        reconstruct_sequence(&sequence, &model, &CaptureOptions::default(), &mut progress)?;
    let seconds = t.elapsed().as_secs_f64();
    let dir = out.join("synthetic_capture");
    write_result(&dir.join("result.json"), &ResultFile::new(&model, &result))?;
    let mut errors = Vec::new();
    for (frame, pose) in result.frames.iter().zip(&truth) {
        let fitted = PosedModel::new(&model, &frame.pose, &result.shape);
        let true_body = PosedModel::new(&model, pose, &truth_shape);
        let mean = (0..model.skeleton().joints().len())
            .map(|j| (fitted.joint_position(j) - true_body.joint_position(j)).norm())
            .sum::<f64>()
            / model.skeleton().joints().len() as f64;
        errors.push(mean * 1e3);
        pose_io::write_pose(
            &dir.join("poses").join(format!("{}.json", frame.name)),
            &model,
            &frame.pose,
            &result.shape,
        )?;
    }
    let mut shape_errors: Vec<f64> = result
        .shape
        .coefficients
        .iter()
        .zip(&truth_shape.coefficients)
        .map(|(f, t)| (f / t - 1.0).abs() * 100.0)
        .collect();
    shape_errors.sort_by(f64::total_cmp);
    let median_shape = shape_errors
        .get(shape_errors.len() / 2)
        .copied()
        .unwrap_or(0.0);
    let worst_shape = shape_errors.last().copied().unwrap_or(0.0);
    let mean_error = errors.iter().sum::<f64>() / errors.len().max(1) as f64;
    let worst = errors.iter().copied().fold(0.0, f64::max);
    let flagged = result.flagged().count();
    println!(
        "   joint centres against the truth: mean {mean_error:.1} mm, worst frame {worst:.1} mm; shape coefficients off the truth by {median_shape:.1} % (median), {worst_shape:.1} % (worst; the model starts 8 % off); {flagged} of {FRAMES} frames flagged"
    );
    println!(
        "   time per frame: {} ({seconds:.1} s in all)",
        result.timings.per_frame(result.frames.len())
    );
    if let Some(first) = result.frames.first() {
        super::model::write_picture(
            &model,
            &first.pose,
            &result.shape,
            &dir.join("frame0.png"),
            600,
        )?;
    }
    println!("   result in {}", dir.join("result.json").display());
    anyhow::ensure!(
        flagged == 0 && mean_error < 50.0,
        "the demo capture was not recovered ({flagged} frames flagged, joint error {mean_error:.1} mm): see {}",
        dir.join("result.json").display()
    );
    Ok(())
}
