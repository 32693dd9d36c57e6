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
    println!("outputs in {}", out.display());
    Ok(())
}
