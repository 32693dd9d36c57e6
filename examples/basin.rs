//! Convergence basin of the pose fit on synthetic data: from how far the fit still
//! reaches the optimum. For each start distance (degrees per joint, cm at the root),
//! `TRIALS` random bodies (4,000 skin points, 5 mm noise, 10 % outliers) are fitted from
//! random starts; a trial reaches the optimum when its final `F − L` cost is within 1 %
//! of the cost at the true pose. Compares the paper's objective alone with softcap's
//! staged schedule and its restarts.
//!
//! `cargo run --release --example basin [TRIALS [RESTARTS [SPREAD_DEGREES]]]` (the
//! defaults: 20 trials, [`FitOptions`]'s restarts and spread)

use std::time::Instant;

use rand::{SeedableRng, rngs::StdRng};
use softcap::fit::{FitOptions, FitProblem, Frame, Residual, SequenceLayout, fit};
use softcap::model::Model;
use softcap::synthetic::{PoseTrial, pose_trial};

fn main() {
    let trials: u64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(20);
    let defaults = FitOptions::default();
    let restarts: usize = std::env::args()
        .nth(2)
        .and_then(|a| a.parse().ok())
        .unwrap_or(defaults.restarts);
    let spread: f64 = std::env::args()
        .nth(3)
        .and_then(|a| a.parse::<f64>().ok())
        .map_or(defaults.restart_spread, f64::to_radians);
    let model = Model::human();
    let layout = model.layout();
    let seq = SequenceLayout::new(&model, 1);
    let free = seq.in_every_frame(&(0..layout.pose_len()).collect::<Vec<_>>());
    println!("| start (deg per joint / cm root) | schedule | reached optimum | median time |");
    println!("|---|---|---|---|");
    for (deg, cm) in [
        (5.0, 1.0),
        (10.0, 2.0),
        (15.0, 3.0),
        (20.0, 5.0),
        (30.0, 5.0),
    ] {
        for (name, options) in [
            ("F − L only (paper)", FitOptions::field_only()),
            (
                "staged",
                FitOptions {
                    restarts,
                    restart_spread: spread,
                    ..FitOptions::default()
                },
            ),
        ] {
            let mut reached = 0;
            let mut times = Vec::new();
            for seed in 0..trials {
                let mut rng = StdRng::seed_from_u64(1000 + seed);
                let PoseTrial {
                    truth,
                    cloud,
                    start,
                } = pose_trial(&model, &mut rng, 0.7, f64::to_radians(deg), cm / 100.0);
                let shape = model.neutral_shape();
                let frames = [Frame {
                    observations: vec![&cloud],
                }];
                let init = seq.assemble(&[start.to_params(&shape)]);
                let t = Instant::now();
                let result = fit(&model, &frames, &init, &free, &options);
                times.push(t.elapsed().as_secs_f64());
                let mut problem = FitProblem::new(&model, &frames, Residual::Field, None, true);
                problem.set_weights(result.weights.clone());
                let ratio = problem.objective(&result.params)
                    / problem.objective(&seq.assemble(&[truth.to_params(&shape)]));
                if ratio <= 1.01 {
                    reached += 1;
                }
            }
            times.sort_by(f64::total_cmp);
            println!(
                "| {deg:.0}° / {cm:.0} cm | {name}{} | {reached}/{trials} ({:.0} %) | {:.0} ms |",
                if options.restarts > 0 {
                    format!(", {} restarts", options.restarts)
                } else {
                    String::new()
                },
                100.0 * reached as f64 / trials as f64,
                times[times.len() / 2] * 1e3
            );
        }
    }
}
