//! Automatic initialization on random synthetic starts: a body of random proportions
//! (every coefficient up to 10 % off the model's), facing a random direction, its limbs
//! in a random pose within the joint limits (up to `MAX_ANGLE` per joint), seen by the
//! synthetic ring of four cameras (the front pair's stereo points, every view's
//! silhouette). The capture pipeline initializes the frame with no hint; a trial succeeds
//! when the first frame's joint centres lie within 50 mm of the truth on average.
//!
//! By default only the limbs (arms, legs: the joints named `l_…`, `r_…`) are random and
//! the trunk, neck and head stay upright; `--trunk` makes every joint random (a spine
//! bent up to twice `MAX_ANGLE` as well).
//!
//! ```sh
//! cargo run --release --example init_eval [-- TRIALS [SEED]] [--trunk]   # default 50 trials
//! ```

use std::f64::consts::TAU;
use std::time::Instant;

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng, rngs::StdRng};
use softcap::field::PosedModel;
use softcap::model::Model;
use softcap::pipeline::{CaptureOptions, reconstruct_sequence};
use softcap::pose::Shape;
use softcap::synthetic::{observed_sequence, random_pose, ring_cameras};

/// Largest angle of any joint from the rest pose, radians.
const MAX_ANGLE: f64 = 0.6;
/// A trial succeeds below this mean joint-centre error, metres.
const SUCCESS: f64 = 0.05;

fn main() -> anyhow::Result<()> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let trunk = args.iter().any(|a| a == "--trunk");
    args.retain(|a| a != "--trunk");
    let trials: usize = args.first().map(|a| a.parse()).transpose()?.unwrap_or(50);
    let seed: u64 = args.get(1).map(|a| a.parse()).transpose()?.unwrap_or(0);
    let model = Model::human();
    let cameras = ring_cameras(4, 3.0, 0.3, Point3::new(0.0, 0.95, 0.0))?;
    let root = model.rest_pose().translation;
    let mut rng = StdRng::seed_from_u64(seed);
    let options = CaptureOptions {
        global: None,
        ..CaptureOptions::default()
    };
    let (mut successes, mut errors) = (0, Vec::new());
    let t = Instant::now();
    for trial in 0..trials {
        let shape = Shape {
            coefficients: (0..model.layout().shape_len())
                .map(|_| rng.random_range(0.9..1.1))
                .collect(),
        };
        let mut limbs = random_pose(&model, &mut rng, MAX_ANGLE, 0.0);
        if !trunk {
            let rest = model.rest_pose();
            let layout = model.layout();
            for (k, a) in limbs.angles.iter_mut().enumerate() {
                let name = &layout.names()[layout.angle(k)];
                if !(name.starts_with("l_") || name.starts_with("r_")) {
                    *a = rest.angles[k];
                }
            }
        }
        let facing = rng.random_range(0.0..TAU);
        let truth = model
            .turn_about_up(&limbs, facing, &root)
            .ok_or_else(|| anyhow::anyhow!("the model's root cannot turn"))?;
        let sequence = observed_sequence(
            &model,
            &shape,
            std::slice::from_ref(&truth),
            &cameras,
            0.35,
            3000,
            0.005,
            seed * 1000 + trial as u64,
        )?;
        let result = reconstruct_sequence(&sequence, &model, &options, &mut |_| {});
        let error = match &result {
            Ok(r) => {
                let (a, b) = (
                    PosedModel::new(&model, &r.frames[0].pose, &r.shape),
                    PosedModel::new(&model, &truth, &shape),
                );
                let n = model.segments().len();
                (0..n)
                    .map(|j| (a.joint_position(j) - b.joint_position(j)).norm())
                    .sum::<f64>()
                    / n as f64
            }
            Err(_) => f64::INFINITY,
        };
        if error < SUCCESS {
            successes += 1;
        }
        errors.push(error);
        let heading = Vector3::new(facing.sin(), 0.0, facing.cos());
        println!(
            "trial {trial:>3}: facing ({:+.2}, {:+.2}), joint error {:>7.1} mm{}",
            heading.x,
            heading.z,
            error * 1e3,
            match &result {
                Err(e) => format!(" (failed: {e})"),
                Ok(_) if error < SUCCESS => String::new(),
                Ok(_) => " — wrong".into(),
            }
        );
    }
    errors.sort_by(f64::total_cmp);
    println!(
        "{successes} of {trials} initializations within {:.0} mm ({:.0} %); median joint error {:.1} mm; {:.1} s per trial",
        SUCCESS * 1e3,
        100.0 * successes as f64 / trials.max(1) as f64,
        errors.get(errors.len() / 2).copied().unwrap_or(0.0) * 1e3,
        t.elapsed().as_secs_f64() / trials.max(1) as f64
    );
    Ok(())
}
