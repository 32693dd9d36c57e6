//! Field and Jacobian throughput on the shipped human model (231 metaballs, 71
//! parameters) at 4,000 skin points of a random pose.
//!
//! `cargo bench --bench field`; figures go to BENCHMARKS.md.

use divan::{Bencher, counter::ItemsCount};
use nalgebra::Point3;
use rand::{SeedableRng, rngs::StdRng};
use softcap::field::PosedModel;
use softcap::model::Model;
use softcap::pose::Pose;
use softcap::synthetic::{random_pose, sample_surface};

const POINTS: usize = 4000;

fn main() {
    divan::main();
}

fn setup() -> (Model, Pose, Vec<Point3<f64>>) {
    let model = Model::human();
    let mut rng = StdRng::seed_from_u64(42);
    let pose = random_pose(&model, &mut rng, 0.6, 0.0);
    let posed = PosedModel::new(&model, &pose, &model.neutral_shape());
    let points = sample_surface(&posed, POINTS, &mut rng)
        .into_iter()
        .map(|p| p.0)
        .collect();
    (model, pose, points)
}

/// `F(x)` and `∇ₓF` at 4,000 skin points (argmax over segments included).
#[divan::bench]
fn field_with_gradient_4000(bencher: Bencher) {
    let (model, pose, points) = setup();
    let posed = PosedModel::new(&model, &pose, &model.neutral_shape());
    bencher.counter(ItemsCount::new(POINTS)).bench(|| {
        let mut acc = 0.0;
        for p in &points {
            let (f, g) = posed.field_with_gradient(p);
            acc += f.value + g.x;
        }
        divan::black_box(acc)
    });
}

/// Full Jacobian rows (all 71 parameters) of 4,000 skin points, one thread.
#[divan::bench]
fn jacobian_4000_single_thread(bencher: Bencher) {
    let (model, pose, points) = setup();
    let posed = PosedModel::new(&model, &pose, &model.neutral_shape());
    let mut rows = vec![0.0; POINTS * model.layout().len()];
    bencher
        .counter(ItemsCount::new(POINTS))
        .bench_local(|| divan::black_box(posed.jacobian_rows(&points, &mut rows, false)));
}

/// Full Jacobian rows of 4,000 skin points with rayon on every core.
#[divan::bench]
fn jacobian_4000_rayon(bencher: Bencher) {
    let (model, pose, points) = setup();
    let posed = PosedModel::new(&model, &pose, &model.neutral_shape());
    let mut rows = vec![0.0; POINTS * model.layout().len()];
    bencher
        .counter(ItemsCount::new(POINTS))
        .bench_local(|| divan::black_box(posed.jacobian_rows(&points, &mut rows, true)));
}

/// Posing the model (forward kinematics, bounds, Jacobian terms): done once per solver
/// iteration.
#[divan::bench]
fn pose_model(bencher: Bencher) {
    let (model, pose, _) = setup();
    let shape = model.neutral_shape();
    bencher.bench(|| divan::black_box(PosedModel::new(&model, &pose, &shape).params().len()));
}
