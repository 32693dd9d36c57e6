use rand::{SeedableRng, rngs::StdRng};
use softcap::field::PosedModel;
use softcap::fit::{FitOptions, Frame, SequenceLayout, fit};
use softcap::model::Model;
use softcap::observation::PointCloud;
use softcap::synthetic::*;
fn main() {
    let seed: u64 = std::env::args().nth(1).unwrap().parse().unwrap();
    let model = Model::human();
    let layout = model.layout();
    let mut rng = StdRng::seed_from_u64(seed);
    let truth = random_pose(&model, &mut rng, 0.7, 0.0);
    let shape = model.neutral_shape();
    let posed = PosedModel::new(&model, &truth, &shape);
    let (pts, _) = noisy_cloud(&posed, 4000, 0.005, 0.1, 0.1, &mut rng);
    let cloud = PointCloud::new(pts, "synthetic").unwrap();
    let frames = [Frame {
        observations: vec![&cloud],
    }];
    let start = perturb_pose(&model, &truth, &mut rng, 20f64.to_radians(), 0.05);
    let seq = SequenceLayout::new(&model, 1);
    let init = seq.assemble(&[start.to_params(&shape)]);
    let free: Vec<usize> = seq.in_every_frame(&(0..layout.pose_len()).collect::<Vec<_>>());
    let full = FitOptions::default();
    let show = |p: &[f64]| -> String {
        (0..layout.n_angles())
            .filter_map(|k| {
                let e = (p[seq.global(0, 3 + k)] - truth.angles[k]).to_degrees();
                (e.abs() > 5.0).then(|| format!("{} {:.0}", layout.names()[3 + k], e))
            })
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!("start: {}", show(&init));
    for n in 1..=full.stages.len() {
        let opts = FitOptions {
            stages: full.stages[..n].to_vec(),
            ..full.clone()
        };
        let r = fit(&model, &frames, &init, &free, &opts);
        println!(
            "after stage {n} ({:?}): {}",
            r.stages.last().map(|s| (s.1.iterations, s.1.termination)),
            show(&r.params)
        );
    }
}
