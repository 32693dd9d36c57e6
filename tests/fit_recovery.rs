//! Synthetic recovery: known bodies, sampled with noise and outliers, fitted from
//! perturbed starts. What is asserted is what docs/method.md §3 and the estimator's contract
//! promise; the figures are recorded in BENCHMARKS.md by `cargo run --release --example
//! basin`.

use rand::{Rng, SeedableRng, rngs::StdRng};
use softcap::field::PosedModel;
use softcap::fit::track::{TrackOptions, track};
use softcap::fit::{FitOptions, FitProblem, Frame, Residual, SequenceLayout, fit};
use softcap::model::Model;
use softcap::observation::PointCloud;
use softcap::synthetic::{PoseTrial, noisy_cloud, perturb_pose, random_pose};

/// A DOF counts as determined by the data when its marginal standard deviation at the
/// optimum is below this (degrees).
const DETERMINED_DEG: f64 = 0.5;

struct Outcome {
    cost_ratio: f64,
    angle_rms_deg: f64,
    determined: usize,
    root_error_m: f64,
}

fn recover_pose(seed: u64, max_deg: f64, max_shift: f64) -> Outcome {
    let model = Model::human();
    let layout = model.layout();
    let mut rng = StdRng::seed_from_u64(seed);
    let PoseTrial {
        truth,
        cloud,
        start,
    } = softcap::synthetic::pose_trial(&model, &mut rng, 0.7, max_deg.to_radians(), max_shift);
    let shape = model.neutral_shape();
    let frames = [Frame {
        observations: vec![&cloud],
    }];
    let seq = SequenceLayout::new(&model, 1);
    let init = seq.assemble(&[start.to_params(&shape)]);
    let truth_params = seq.assemble(&[truth.to_params(&shape)]);
    let free = seq.in_every_frame(&(0..layout.pose_len()).collect::<Vec<_>>());
    let result = fit(&model, &frames, &init, &free, &FitOptions::default());
    assert!(result.failure.is_none(), "{:?}", result.failure);
    let mut problem = FitProblem::new(&model, &frames, Residual::Field, None, true);
    problem.set_weights(result.weights.clone());
    let cost_ratio = problem.objective(&result.params) / problem.objective(&truth_params);
    let std = problem.marginal_std(&result.params, &free);
    let (mut sq, mut determined) = (0.0, 0);
    for k in 0..layout.n_angles() {
        let g = seq.global(0, layout.angle(k));
        let s = std[free.iter().position(|&f| f == g).unwrap()].to_degrees();
        if s < DETERMINED_DEG {
            sq += (result.params[g] - truth_params[g]).to_degrees().powi(2);
            determined += 1;
        }
    }
    let root_error_m = (0..3)
        .map(|k| (result.params[seq.global(0, k)] - truth_params[seq.global(0, k)]).powi(2))
        .sum::<f64>()
        .sqrt();
    Outcome {
        cost_ratio,
        angle_rms_deg: (sq / determined.max(1) as f64).sqrt(),
        determined,
        root_error_m,
    }
}

/// `n` noisy skin points (neutral shape, `noise` m, `outliers` fraction in the bounding
/// box grown by 10 cm) of the model at each of `poses`.
fn clouds_of(
    model: &Model,
    poses: &[softcap::pose::Pose],
    n: usize,
    noise: f64,
    outliers: f64,
    rng: &mut StdRng,
) -> Vec<PointCloud> {
    poses
        .iter()
        .map(|p| {
            let posed = PosedModel::new(model, p, &model.neutral_shape());
            PointCloud::new(
                noisy_cloud(&posed, n, noise, outliers, 0.1, rng).0,
                "synthetic",
            )
            .unwrap()
        })
        .collect()
}

#[test]
fn pose_is_recovered_from_noisy_points_with_outliers() {
    // 4,000 skin points, 5 mm noise, 10 % outliers, start up to 20° per joint and 5 cm
    // off. Not every start that far converges (BENCHMARKS.md: 90 % of 20 random trials
    // at this distance, 100 % at 15°); these six (fits are deterministic) all must.
    let outcomes: Vec<Outcome> = (0..6).map(|seed| recover_pose(seed, 20.0, 0.05)).collect();
    let reached: Vec<&Outcome> = outcomes.iter().filter(|o| o.cost_ratio <= 1.01).collect();
    assert!(
        reached.len() == outcomes.len(),
        "cost ratios {:?}",
        outcomes.iter().map(|o| o.cost_ratio).collect::<Vec<_>>()
    );
    for o in reached {
        assert!(o.root_error_m < 0.005, "root error {} m", o.root_error_m);
        assert!(o.determined >= 15, "only {} DOFs determined", o.determined);
        assert!(
            o.angle_rms_deg < 1.0,
            "angle RMS {}° over {} DOFs",
            o.angle_rms_deg,
            o.determined
        );
    }
}

#[test]
fn shape_is_recovered_by_a_multi_pose_fit() {
    let model = Model::human();
    let layout = model.layout();
    let mut rng = StdRng::seed_from_u64(3);
    let shape = model.neutral_shape();
    let poses: Vec<_> = (0..4)
        .map(|_| random_pose(&model, &mut rng, 0.8, 0.0))
        .collect();
    // 2 mm noise, no outliers: at 5 mm with 10 % outliers the noise alone moves some
    // coefficients by 1–2 % (BENCHMARKS.md).
    let clouds = clouds_of(&model, &poses, 4000, 0.002, 0.0, &mut rng);
    let frames: Vec<Frame> = clouds
        .iter()
        .map(|c| Frame {
            observations: vec![c],
        })
        .collect();
    let seq = SequenceLayout::new(&model, poses.len());
    let mut start_shape = shape.clone();
    for c in start_shape.coefficients.iter_mut() {
        *c *= if rng.random_bool(0.5) { 1.1 } else { 0.9 };
    }
    let starts: Vec<Vec<f64>> = poses
        .iter()
        .map(|p| perturb_pose(&model, p, &mut rng, 3f64.to_radians(), 0.01).to_params(&start_shape))
        .collect();
    let free: Vec<usize> = (0..seq.len()).collect();
    let result = fit(
        &model,
        &frames,
        &seq.assemble(&starts),
        &free,
        &FitOptions::default(),
    );
    let mut problem = FitProblem::new(&model, &frames, Residual::Field, None, true);
    problem.set_weights(result.weights.clone());
    let std = problem.marginal_std(&result.params, &free);
    let mut determined = 0;
    for (g, sd) in std.iter().enumerate().take(layout.shape_len()) {
        let name = &layout.names()[layout.pose_len() + g];
        let error = result.params[g] - 1.0;
        assert!(error.abs() < 0.1, "{name}: {error:+.3} from 10 % off");
        // The hand is 2–3 cm thick and the forearm 6–8 cm wide: noise biases the
        // `F − L` estimate of their widths by more than its statistical spread (hand
        // −1.7 %, forearm −1.3 % at 2 mm noise, 5 of their standard deviations), so they
        // get 3 %.
        if name == "hand.width" || name == "forearm.width" {
            assert!(error.abs() < 0.03, "{name}: {:+.2} %", error * 100.0);
        } else if *sd < 0.003 {
            determined += 1;
            assert!(
                error.abs() < 0.01,
                "{name}: {:+.2} % (std {:.2} %)",
                error * 100.0,
                sd * 100.0
            );
        }
    }
    assert!(
        determined >= 20,
        "only {determined} of 23 coefficients determined"
    );
}

#[test]
fn tracking_follows_a_moving_body() {
    let model = Model::human();
    let shape = model.neutral_shape();
    let mut rng = StdRng::seed_from_u64(21);
    let a = random_pose(&model, &mut rng, 0.5, 0.0);
    let b = random_pose(&model, &mut rng, 0.5, 0.0);
    // Five frames along a straight line in pose space: about 3° per frame per joint.
    let poses: Vec<_> = (0..5)
        .map(|k| {
            let t = k as f64 / 20.0;
            let mut p = a.clone();
            for (x, y) in p.angles.iter_mut().zip(&b.angles) {
                *x += t * (y - *x);
            }
            p.translation.x += 0.02 * k as f64;
            p
        })
        .collect();
    let clouds = clouds_of(&model, &poses, 3000, 0.005, 0.05, &mut rng);
    let frames: Vec<Vec<&dyn softcap::observation::ObservationSet>> = clouds
        .iter()
        .map(|c| vec![c as &dyn softcap::observation::ObservationSet])
        .collect();
    let mut seen = Vec::new();
    let tracked = track(
        &model,
        &shape,
        &frames,
        &poses[0],
        &TrackOptions::default(),
        |k, _| seen.push(k),
    );
    assert_eq!(seen, vec![0, 1, 2, 3, 4]);
    let predicted = track(
        &model,
        &shape,
        &frames,
        &poses[0],
        &TrackOptions {
            constant_velocity: true,
            ..TrackOptions::default()
        },
        |_, _| {},
    );
    for (k, (t, truth)) in predicted.iter().zip(&poses).enumerate() {
        assert!(
            (t.pose.translation - truth.translation).norm() < 0.005,
            "constant velocity, frame {k}"
        );
    }
    for (k, (t, truth)) in tracked.iter().zip(&poses).enumerate() {
        assert!(t.fit.failure.is_none(), "frame {k}: {:?}", t.fit.failure);
        assert!(
            (t.pose.translation - truth.translation).norm() < 0.005,
            "frame {k}"
        );
        // The trunk and legs are well observed: within 2° each.
        for name in [
            "pelvis.y",
            "abdomen.x",
            "l_thigh.x",
            "r_thigh.x",
            "l_shin.x",
            "r_shin.x",
        ] {
            let i = model.layout().index_of(name).unwrap() - 3;
            let e = (t.pose.angles[i] - truth.angles[i]).to_degrees();
            assert!(e.abs() < 2.0, "frame {k}, {name}: {e:.2}°");
        }
    }
}

#[test]
fn a_cloud_nowhere_near_the_body_is_reported_as_a_failed_fit() {
    let model = Model::human();
    let shape = model.neutral_shape();
    let mut rng = StdRng::seed_from_u64(5);
    let points: Vec<_> = (0..2000)
        .map(|_| {
            nalgebra::Point3::new(
                10.0 + rng.random_range(0.0..1.0),
                rng.random_range(0.0..1.0),
                rng.random_range(0.0..1.0),
            )
        })
        .collect();
    let cloud = PointCloud::new(points, "far.ply").unwrap();
    let frames = [Frame {
        observations: vec![&cloud],
    }];
    let seq = SequenceLayout::new(&model, 1);
    let init = seq.assemble(&[model.rest_pose().to_params(&shape)]);
    let free = seq.in_every_frame(&(0..model.layout().pose_len()).collect::<Vec<_>>());
    let result = fit(&model, &frames, &init, &free, &FitOptions::default());
    let why = result.failure.expect("a failed fit");
    assert!(
        matches!(why, softcap::fit::FitFailure::TooFewInliers { fraction, .. } if fraction == 0.0),
        "{why}"
    );
    assert!(why.to_string().contains("0 %"), "{why}");
}

#[test]
fn empty_and_all_nan_clouds_are_errors() {
    let e = PointCloud::new(vec![], "empty.ply")
        .unwrap_err()
        .to_string();
    assert!(e.contains("empty.ply") && e.contains("empty"), "{e}");
    let nan = nalgebra::Point3::new(f64::NAN, 0.0, 0.0);
    let e = PointCloud::new(vec![nan; 10], "nan.ply")
        .unwrap_err()
        .to_string();
    assert!(e.contains("nan.ply") && e.contains("finite"), "{e}");
    let c = PointCloud::new(vec![nan, nalgebra::Point3::origin()], "some.ply").unwrap();
    assert_eq!((c.points().len(), c.dropped), (1, 1));
}

#[test]
fn fits_are_deterministic_and_independent_of_the_thread_count() {
    let model = Model::human();
    let shape = model.neutral_shape();
    let mut rng = StdRng::seed_from_u64(17);
    let truth = random_pose(&model, &mut rng, 0.5, 0.0);
    let posed = PosedModel::new(&model, &truth, &shape);
    let cloud = PointCloud::new(
        noisy_cloud(&posed, 2000, 0.005, 0.1, 0.1, &mut rng).0,
        "synthetic",
    )
    .unwrap();
    let frames = [Frame {
        observations: vec![&cloud],
    }];
    let seq = SequenceLayout::new(&model, 1);
    let start = perturb_pose(&model, &truth, &mut rng, 0.1, 0.02);
    let init = seq.assemble(&[start.to_params(&shape)]);
    let free = seq.in_every_frame(&(0..model.layout().pose_len()).collect::<Vec<_>>());
    let run = |parallel: bool| {
        fit(
            &model,
            &frames,
            &init,
            &free,
            &FitOptions {
                parallel,
                ..FitOptions::default()
            },
        )
        .params
    };
    let a = run(true);
    assert_eq!(a, run(true));
    assert_eq!(a, run(false));
}
