use rand::{Rng, SeedableRng, rngs::StdRng};
use softcap::field::PosedModel;
use softcap::fit::{FitOptions, Frame, SequenceLayout, fit};
use softcap::model::Model;
use softcap::observation::PointCloud;
use softcap::synthetic::*;
use std::time::Instant;
fn main() {
    let args: Vec<f64> = std::env::args()
        .skip(1)
        .map(|a| a.parse().unwrap())
        .collect();
    let noise = *args.first().unwrap_or(&0.005);
    let outl = *args.get(1).unwrap_or(&0.1);
    let k = *args.get(2).unwrap_or(&4.0) as usize;
    let model = Model::human();
    let layout = model.layout();
    let mut rng = StdRng::seed_from_u64(3);
    let shape = model.neutral_shape();
    let poses: Vec<_> = (0..k)
        .map(|_| random_pose(&model, &mut rng, 0.8, 0.0))
        .collect();
    let clouds: Vec<PointCloud> = poses
        .iter()
        .map(|p| {
            let posed = PosedModel::new(&model, p, &shape);
            PointCloud::new(noisy_cloud(&posed, 4000, noise, outl, 0.1, &mut rng).0, "s").unwrap()
        })
        .collect();
    let frames: Vec<Frame> = clouds
        .iter()
        .map(|c| Frame {
            observations: vec![c],
        })
        .collect();
    let seq = SequenceLayout::new(&model, k);
    let mut start_shape = shape.clone();
    for c in start_shape.coefficients.iter_mut() {
        *c *= if rng.random_bool(0.5) { 1.1 } else { 0.9 };
    }
    let starts: Vec<Vec<f64>> = poses
        .iter()
        .map(|p| perturb_pose(&model, p, &mut rng, 3f64.to_radians(), 0.01).to_params(&start_shape))
        .collect();
    let init = seq.assemble(&starts);
    let free: Vec<usize> = (0..seq.len()).collect();
    let t = Instant::now();
    let r = fit(&model, &frames, &init, &free, &FitOptions::default());
    println!(
        "{:.0} ms, {:?}",
        t.elapsed().as_secs_f64() * 1e3,
        r.stages
            .iter()
            .map(|s| (s.1.iterations, s.1.termination))
            .collect::<Vec<_>>()
    );
    for g in 0..layout.shape_len() {
        println!(
            "{:<18} start {:.3} fit {:.4} err {:+.2} %",
            layout.names()[layout.pose_len() + g],
            start_shape.coefficients[g],
            r.params[g],
            (r.params[g] - 1.0) * 100.0
        );
    }
}
