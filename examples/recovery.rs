//! Per-DOF accuracy of the pose fit on synthetic data, and which DOFs the data cannot
//! determine. `TRIALS` random bodies (4,000 skin points, 5 mm noise, 10 % outliers),
//! each fitted from a start up to `DEGREES` per joint and `CM` away (default 20° and
//! 5 cm); for every DOF: the RMS error
//! over the trials that reached the optimum and the median marginal standard deviation
//! at the optimum (the spread the data leave it). A DOF is *determined* when that
//! spread is below 0.5°.
//!
//! `cargo run --release --example recovery [TRIALS [DEGREES [CM]]]`

use rand::{SeedableRng, rngs::StdRng};
use softcap::fit::{FitOptions, FitProblem, Frame, Residual, SequenceLayout, fit};
use softcap::model::Model;
use softcap::synthetic::{PoseTrial, pose_trial};

fn main() {
    let trials: u64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(10);
    let arg = |k: usize, default: f64| {
        std::env::args()
            .nth(k)
            .and_then(|a| a.parse().ok())
            .unwrap_or(default)
    };
    let (degrees, cm): (f64, f64) = (arg(2, 20.0), arg(3, 5.0));
    let model = Model::human();
    let layout = model.layout();
    let seq = SequenceLayout::new(&model, 1);
    let free = seq.in_every_frame(&(0..layout.pose_len()).collect::<Vec<_>>());
    let n = layout.n_angles();
    let mut sq = vec![0.0; n];
    let mut stds: Vec<Vec<f64>> = vec![Vec::new(); n];
    let (mut reached, mut root_sq, mut determined_sq, mut determined_n) = (0, 0.0, 0.0, 0);
    for seed in 0..trials {
        let mut rng = StdRng::seed_from_u64(seed);
        let PoseTrial {
            truth,
            cloud,
            start,
        } = pose_trial(&model, &mut rng, 0.7, degrees.to_radians(), cm / 100.0);
        let shape = model.neutral_shape();
        let frames = [Frame {
            observations: vec![&cloud],
        }];
        let truth_params = seq.assemble(&[truth.to_params(&shape)]);
        let result = fit(
            &model,
            &frames,
            &seq.assemble(&[start.to_params(&shape)]),
            &free,
            &FitOptions::default(),
        );
        let mut problem = FitProblem::new(&model, &frames, Residual::Field, None, true);
        problem.set_weights(result.weights.clone());
        let ratio = problem.objective(&result.params) / problem.objective(&truth_params);
        if ratio > 1.01 {
            println!("trial {seed}: did not reach the optimum (cost ratio {ratio:.3})");
            continue;
        }
        reached += 1;
        let std = problem.marginal_std(&result.params, &free);
        for k in 0..n {
            let g = seq.global(0, layout.angle(k));
            let e = (result.params[g] - truth_params[g]).to_degrees();
            let s = std[free.iter().position(|&f| f == g).unwrap_or(0)].to_degrees();
            sq[k] += e * e;
            stds[k].push(s);
            if s < 0.5 {
                determined_sq += e * e;
                determined_n += 1;
            }
        }
        root_sq += (0..3)
            .map(|k| (result.params[seq.global(0, k)] - truth_params[seq.global(0, k)]).powi(2))
            .sum::<f64>();
    }
    println!("{reached}/{trials} trials reached the optimum");
    println!(
        "root position RMS error {:.2} mm; angle RMS error over determined DOFs {:.2}° ({:.1} determined DOFs per trial)",
        (root_sq / reached as f64).sqrt() * 1e3,
        (determined_sq / determined_n.max(1) as f64).sqrt(),
        determined_n as f64 / reached as f64
    );
    println!("| DOF | RMS error | median marginal std | determined |");
    println!("|---|---|---|---|");
    for k in 0..n {
        let mut s = stds[k].clone();
        s.sort_by(f64::total_cmp);
        let median = s.get(s.len() / 2).copied().unwrap_or(f64::NAN);
        println!(
            "| {} | {:.2}° | {:.2}° | {} |",
            layout.names()[layout.angle(k)],
            (sq[k] / reached as f64).sqrt(),
            median,
            if median < 0.5 { "yes" } else { "no" }
        );
    }
}
