//! The global fit (paper §5) on a synthetic sequence: a body of unknown proportions moves
//! smoothly in front of a ring of four cameras; each frame gives the front pair's noisy
//! stereo points and every view's silhouette rays. The capture pipeline
//! ([`reconstruct_sequence`], what `softcap capture` runs) initializes the first frame
//! automatically and tracks the others; then shape and all poses are fitted together with
//! the constant-angular-speed prior. Printed per sequence length, with tracking alone and
//! after the global fit: the joint-centre error (mm; what the data determine), the
//! joint-angle RMS error (every angle, and the median over angles of each angle's RMS:
//! the twists of round segments the data barely see dominate the first), the shape error,
//! and the time of each.
//!
//! ```sh
//! cargo run --release --example global_fit [-- FRAMES[,FRAMES…] [SEED]]    # default 30,100,300
//! ```

use std::time::Instant;

use nalgebra::Point3;
use rand::{Rng, SeedableRng, rngs::StdRng};
use softcap::field::PosedModel;
use softcap::model::Model;
use softcap::pipeline::{CaptureOptions, ObservedSequence, reconstruct_sequence};
use softcap::pose::{Pose, Shape};
use softcap::synthetic::{observed_sequence, ring_cameras, smooth_motion};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let lengths: Vec<usize> = args
        .first()
        .map(String::as_str)
        .unwrap_or("30,100,300")
        .split(',')
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    let seed: u64 = args.get(1).map(|a| a.parse()).transpose()?.unwrap_or(1);
    let frames = lengths.iter().copied().max().unwrap_or(0);
    anyhow::ensure!(frames >= 3, "at least 3 frames");
    let model = Model::human();
    let layout = model.layout();
    let mut rng = StdRng::seed_from_u64(seed);
    // A body 8 % off the model on every coefficient, in random directions.
    let truth_shape = Shape {
        coefficients: (0..layout.shape_len())
            .map(|_| 1.0 + if rng.random_bool(0.5) { 0.08 } else { -0.08 })
            .collect(),
    };
    let truth = smooth_motion(&model, &mut rng, frames, 30.0, 20f64.to_radians());
    let cameras = ring_cameras(4, 3.0, 0.3, Point3::new(0.0, 0.95, 0.0))?;
    let t = Instant::now();
    let all = observed_sequence(
        &model,
        &truth_shape,
        &truth,
        &cameras,
        0.35,
        3000,
        0.005,
        seed * 1_000_003,
    )?;
    println!(
        "{frames} synthetic frames at 30 fps ({:.0} points, {:.0} rays per frame) made in {:.1} s",
        all.frames.iter().map(|f| f.point_count()).sum::<usize>() as f64 / frames as f64,
        all.frames.iter().map(|f| f.ray_count()).sum::<usize>() as f64 / frames as f64,
        t.elapsed().as_secs_f64()
    );
    println!(
        "frames | joint error mean tracking → global (mm) | angle RMS, all (median DOF) tracking → global (°) | shape error tracking → global (%) | pipeline without global fit s | global fit s | global ms/frame | iterations"
    );
    for &n in &lengths {
        let sequence = ObservedSequence {
            names: all.names[..n].to_vec(),
            frames: all.frames[..n].to_vec(),
            masks: all.masks[..n].to_vec(),
            cameras: all.cameras.clone(),
            ..all.clone()
        };
        let tracking = reconstruct_sequence(
            &sequence,
            &model,
            &CaptureOptions {
                global: None,
                ..CaptureOptions::default()
            },
            &mut |_| {},
        )?;
        let tracking_s = tracking.timings.total_s;
        let poses: Vec<Pose> = tracking.frames.iter().map(|f| f.pose.clone()).collect();
        let global =
            reconstruct_sequence(&sequence, &model, &CaptureOptions::default(), &mut |_| {})?;
        let global_s = global.timings.global_fit_s;
        let global_poses: Vec<Pose> = global.frames.iter().map(|f| f.pose.clone()).collect();
        // RMS over every angle of every frame, and the median over the angles of each
        // angle's own RMS (a few twists the data barely see dominate the first).
        let angle_rms = |poses: &[Pose]| {
            let per_dof: Vec<f64> = (0..layout.n_angles())
                .map(|k| {
                    let sum: f64 = poses
                        .iter()
                        .zip(&truth)
                        .map(|(p, q)| (p.angles[k] - q.angles[k]).powi(2))
                        .sum();
                    (sum / poses.len() as f64).sqrt().to_degrees()
                })
                .collect();
            let all = (per_dof.iter().map(|r| r * r).sum::<f64>() / per_dof.len() as f64).sqrt();
            let mut sorted = per_dof.clone();
            sorted.sort_by(f64::total_cmp);
            (all, sorted[sorted.len() / 2])
        };
        let shape_error = |shape: &Shape| {
            shape
                .coefficients
                .iter()
                .zip(&truth_shape.coefficients)
                .map(|(a, b)| ((a - b) / b).abs())
                .sum::<f64>()
                / shape.coefficients.len() as f64
                * 100.0
        };
        let (before, after) = (angle_rms(&poses), angle_rms(&global_poses));
        let joint_error = |poses: &[Pose], shape: &Shape| {
            let (mut sum, mut count) = (0.0, 0usize);
            for (p, q) in poses.iter().zip(&truth) {
                let (a, b) = (
                    PosedModel::new(&model, p, shape),
                    PosedModel::new(&model, q, &truth_shape),
                );
                for j in 0..model.segments().len() {
                    sum += (a.joint_position(j) - b.joint_position(j)).norm();
                    count += 1;
                }
            }
            sum / count.max(1) as f64 * 1e3
        };
        println!(
            "{n:>6} | {:.1} → {:.1} | {:.2} ({:.2}) → {:.2} ({:.2}) | {:>6.2} → {:<6.2} | {tracking_s:>8.1} | {global_s:>7.1} | {:>7.1} | {}",
            joint_error(&poses, &tracking.shape),
            joint_error(&global_poses, &global.shape),
            before.0,
            before.1,
            after.0,
            after.1,
            shape_error(&tracking.shape),
            shape_error(&global.shape),
            global_s * 1e3 / n as f64,
            global.global_iterations
        );
    }
    Ok(())
}
