use rand::{SeedableRng, rngs::StdRng};
use softcap::field::PosedModel;
use softcap::fit::{FitOptions, Frame, SequenceLayout, Stage, fit};
use softcap::model::Model;
use softcap::observation::PointCloud;
use softcap::synthetic::*;
use std::time::Instant;
fn main() {
    let model = Model::human();
    let mut rng = StdRng::seed_from_u64(42);
    let pose = random_pose(&model, &mut rng, 0.6, 0.0);
    let shape = model.neutral_shape();
    let posed = PosedModel::new(&model, &pose, &shape);
    let (points, _) = noisy_cloud(&posed, 4000, 0.005, 0.1, 0.1, &mut rng);
    let cloud = PointCloud::new(points, "bench").unwrap();
    let previous = perturb_pose(&model, &pose, &mut rng, 3f64.to_radians(), 0.01);
    let seq = SequenceLayout::new(&model, 1);
    let init = seq.assemble(&[previous.to_params(&shape)]);
    let free = seq.in_every_frame(&(0..model.layout().pose_len()).collect::<Vec<_>>());
    let frames = [Frame {
        observations: vec![&cloud],
    }];
    for (name, opts) in [
        (
            "wide8+field20",
            FitOptions {
                stages: vec![Stage::wide(None, 8), Stage::field(20)],
                prior_stiffness: 1e-3,
                ..FitOptions::default()
            },
        ),
        (
            "field20",
            FitOptions {
                stages: vec![Stage::field(20)],
                prior_stiffness: 1e-3,
                ..FitOptions::default()
            },
        ),
    ] {
        let t = Instant::now();
        let r = fit(&model, &frames, &init, &free, &opts);
        let el = t.elapsed();
        let err: f64 = (0..model.layout().n_angles())
            .map(|k| (r.params[seq.global(0, 3 + k)] - pose.angles[k]).powi(2))
            .sum::<f64>()
            / model.layout().n_angles() as f64;
        let names = model.layout().names();
        let bad: Vec<String> = (0..model.layout().n_angles())
            .filter_map(|k| {
                let e = (r.params[seq.global(0, 3 + k)] - pose.angles[k]).to_degrees();
                (e.abs() > 3.0).then(|| format!("{} {:.0}", names[3 + k], e))
            })
            .collect();
        println!("{bad:?}");
        println!(
            "{name}: {:.1} ms, stages {:?}, rms err {:.2} deg",
            el.as_secs_f64() * 1e3,
            r.stages
                .iter()
                .map(|s| (
                    s.1.iterations,
                    s.1.accepted,
                    s.1.termination,
                    s.1.final_cost
                ))
                .collect::<Vec<_>>(),
            err.sqrt().to_degrees()
        );
    }
}
