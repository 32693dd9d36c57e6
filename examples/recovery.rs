//! Synthetic recovery experiment (development aid).
use rand::{SeedableRng, rngs::StdRng};
use softcap::field::PosedModel;
use softcap::fit::{FitOptions, FitProblem, Frame, SequenceLayout, fit};
use softcap::model::Model;
use softcap::observation::PointCloud;
use softcap::synthetic::*;
use std::time::Instant;

fn main() {
    let model = Model::human();
    let layout = model.layout();
    let args: Vec<f64> = std::env::args()
        .skip(1)
        .map(|a| a.parse().unwrap())
        .collect();
    let max_deg = *args.first().unwrap_or(&20.0);
    let shift = *args.get(1).unwrap_or(&0.05);
    let trials = *args.get(2).unwrap_or(&5.0) as u64;
    for seed in 0..trials {
        let mut rng = StdRng::seed_from_u64(seed);
        let truth = random_pose(&model, &mut rng, 0.7, 0.0);
        let shape = model.neutral_shape();
        let posed = PosedModel::new(&model, &truth, &shape);
        let (pts, _) = noisy_cloud(&posed, 4000, 0.005, 0.1, 0.1, &mut rng);
        let cloud = PointCloud::new(pts, "synthetic").unwrap();
        let frames = [Frame {
            observations: vec![&cloud],
        }];
        let start = perturb_pose(&model, &truth, &mut rng, max_deg.to_radians(), shift);
        let seq = SequenceLayout::new(&model, 1);
        let init = seq.assemble(&[start.to_params(&shape)]);
        let truth_params = seq.assemble(&[truth.to_params(&shape)]);
        let free: Vec<usize> = seq.in_every_frame(&(0..layout.pose_len()).collect::<Vec<_>>());
        let t = Instant::now();
        let result = fit(&model, &frames, &init, &free, &FitOptions::default());
        let el = t.elapsed();
        let mut problem = FitProblem::new(
            &model,
            &frames,
            softcap::fit::Residual::Field,
            None,
            softcap::observation::FieldMode::Max,
            true,
        );
        problem.set_weights(result.weights.clone());
        let c_fit = problem.objective(&result.params);
        let c_true = problem.objective(&truth_params);
        let std = problem.marginal_std(&result.params, &free);
        let mut sq = 0.0;
        let mut n = 0;
        let mut undetermined = vec![];
        for k in 0..layout.n_angles() {
            let gi = seq.global(0, layout.angle(k));
            let e = (result.params[gi] - truth_params[gi]).to_degrees();
            let s = std[free.iter().position(|&f| f == gi).unwrap()].to_degrees();
            if s < 0.5 {
                sq += e * e;
                n += 1;
            } else {
                undetermined.push(format!(
                    "{}({:.1}°,err {:.1}°)",
                    layout.names()[layout.angle(k)],
                    s,
                    e
                ));
            }
        }
        let root = (0..3)
            .map(|k| (result.params[seq.global(0, k)] - truth_params[seq.global(0, k)]).powi(2))
            .sum::<f64>()
            .sqrt();
        println!(
            "seed {seed}: cost ratio {:.4}, angle RMS {:.2}° over {n}, root {:.1} mm, {} iters {:?}, {:.0} ms, inliers {:.2}, undetermined {:?}",
            c_fit / c_true,
            (sq / n as f64).sqrt(),
            root * 1e3,
            result.iterations(),
            result
                .stages
                .iter()
                .map(|s| (s.1.iterations, s.1.termination))
                .collect::<Vec<_>>(),
            el.as_secs_f64() * 1e3,
            result.inlier_fraction[0],
            undetermined
        );
    }
}
