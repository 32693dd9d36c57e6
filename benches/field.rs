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

/// Pose-only tracking of one frame: 4,000 noisy skin points (5 mm, 10 % outliers), all
/// 47 pose parameters, from the previous frame's pose (every angle up to 3° and the root up
/// to 1 cm away), with the default tracking stages; `threads` = rayon pool size.
#[divan::bench(args = [1, 2])]
fn track_one_frame(bencher: Bencher, threads: usize) {
    track_frame(bencher, threads, false);
}

/// [`track_one_frame`] on 2 threads with the silhouette rays of four views added
/// ([`silhouette_ray_sets`]): the difference is what silhouettes cost a frame.
#[divan::bench]
fn track_one_frame_with_silhouettes(bencher: Bencher) {
    track_frame(bencher, 2, true);
}

fn track_frame(bencher: Bencher, threads: usize, silhouettes: bool) {
    use softcap::fit::track::TrackOptions;
    use softcap::fit::{Frame, SequenceLayout, fit};
    use softcap::observation::ObservationSet;
    use softcap::observation::PointCloud;
    use softcap::synthetic::{noisy_cloud, perturb_pose};
    let (model, pose, _) = setup();
    let shape = model.neutral_shape();
    let posed = PosedModel::new(&model, &pose, &shape);
    let mut rng = StdRng::seed_from_u64(9);
    let (points, _) = noisy_cloud(&posed, POINTS, 0.005, 0.1, 0.1, &mut rng);
    let cloud = PointCloud::new(points, "bench").unwrap();
    let previous = perturb_pose(&model, &pose, &mut rng, 3f64.to_radians(), 0.01);
    let seq = SequenceLayout::new(&model, 1);
    let init = seq.assemble(&[previous.to_params(&shape)]);
    let free = seq.in_every_frame(&(0..model.layout().pose_len()).collect::<Vec<_>>());
    let options = TrackOptions::default().fit;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let rays = if silhouettes {
        silhouette_ray_sets(&model, &pose)
    } else {
        Vec::new()
    };
    let mut observations: Vec<&dyn ObservationSet> = vec![&cloud];
    observations.extend(rays.iter().map(|r| r as &dyn ObservationSet));
    let frames = [Frame { observations }];
    let iterations = fit(&model, &frames, &init, &free, &options).iterations();
    eprintln!("track_one_frame (silhouettes: {silhouettes}): {iterations} solver iterations");
    bencher.bench_local(|| {
        pool.install(|| divan::black_box(fit(&model, &frames, &init, &free, &options).params[0]))
    });
}

/// One assembly of the pose-only normal equations (47 × 47) from 4,000 points: the
/// work of one solver iteration.
#[divan::bench]
fn normal_equations_4000(bencher: Bencher) {
    use softcap::fit::{FitProblem, Frame, Residual, SequenceLayout};
    use softcap::observation::PointCloud;
    use softcap::solver::Problem;
    let (model, pose, points) = setup();
    let cloud = PointCloud::new(points, "bench").unwrap();
    let frames = [Frame {
        observations: vec![&cloud],
    }];
    let seq = SequenceLayout::new(&model, 1);
    let params = seq.assemble(&[pose.to_params(&model.neutral_shape())]);
    let free = seq.in_every_frame(&(0..model.layout().pose_len()).collect::<Vec<_>>());
    let mut problem = FitProblem::new(&model, &frames, Residual::Field, None, true);
    bencher.bench_local(|| divan::black_box(problem.normal_equations(&params, &free).cost));
}

/// Silhouette rays of four views around the model at `pose` (the outer contours of its
/// own masks, one ray per 4 × 4 pixels, about 1,500 rays).
fn silhouette_ray_sets(model: &Model, pose: &Pose) -> Vec<softcap::observation::RaySet> {
    use softcap::contour::{ContourOptions, outer_contour, rays_through};
    use softcap::mesh::{self, MeshOptions};
    use softcap::observation::RaySet;
    let posed = PosedModel::new(model, pose, &model.neutral_shape());
    let skin = mesh::extract(&posed, &MeshOptions { voxel: 0.008 });
    softcap::synthetic::ring_cameras(4, 3.0, 0.3, Point3::new(0.0, 0.95, 0.0))
        .unwrap()
        .iter()
        .map(|camera| {
            let mask = softcap::render::silhouette(&skin, 480, 640, |p| camera.project(p));
            RaySet::contour(
                rays_through(camera, &outer_contour(&mask, &ContourOptions::default())),
                "bench",
            )
            .unwrap()
        })
        .collect()
}

/// One assembly of the pose-only normal equations from the silhouette rays of four
/// views ([`silhouette_ray_sets`]): compare with `normal_equations_4000` for what
/// silhouettes add to a solver iteration.
#[divan::bench]
fn normal_equations_silhouette_rays(bencher: Bencher) {
    use softcap::fit::{FitProblem, Frame, Residual, SequenceLayout};
    use softcap::observation::ObservationSet;
    use softcap::solver::Problem;
    let (model, pose, _) = setup();
    let sets = silhouette_ray_sets(&model, &pose);
    let rays: usize = sets.iter().map(|s| s.len()).sum();
    eprintln!("normal_equations_silhouette_rays: {rays} rays");
    let frames = [Frame {
        observations: sets.iter().map(|s| s as &dyn ObservationSet).collect(),
    }];
    let seq = SequenceLayout::new(&model, 1);
    let params = seq.assemble(&[pose.to_params(&model.neutral_shape())]);
    let free = seq.in_every_frame(&(0..model.layout().pose_len()).collect::<Vec<_>>());
    let mut problem = FitProblem::new(&model, &frames, Residual::Field, None, true);
    bencher.bench_local(|| divan::black_box(problem.normal_equations(&params, &free).cost));
}

/// Tracking one frame of a real-sized capture: CesiumMan's frame 1 in front of the
/// trinocular rig (`../shared/data/rendered/cesiumman_walk_trinocular`), its evidence
/// (stereo bounded by the prediction, mask contour rays of three views, lines of sight)
/// made from frame 0's reconstruction, fitted with the default tracking stages on 2
/// threads; without and with the silhouette rays.
#[divan::bench(args = [false, true])]
fn track_capture_frame(bencher: Bencher, silhouettes: bool) {
    use softcap::capture::Capture;
    use softcap::fit::fit_pose;
    use softcap::fit::track::TrackOptions;
    use softcap::pipeline::{CaptureOptions, CaptureSequence, Sequence, reconstruct};
    use softcap::skeleton::Axis;
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/rendered/cesiumman_walk_trinocular");
    let capture = Capture::open(&root).expect("the benchmark reads the shared data");
    let model = Model::human().with_up(Axis::Z);
    let options = CaptureOptions {
        max_frames: Some(1),
        ..CaptureOptions::default()
    };
    let first = reconstruct(&capture, &model, &options, &mut |_| {}).unwrap();
    let start = &first.frames[0].pose;
    let sequence = CaptureSequence::new(
        &capture,
        &model,
        &CaptureOptions {
            max_frames: Some(2),
            ..CaptureOptions::default()
        },
    )
    .unwrap();
    let predicted = PosedModel::new(&model, start, &first.shape);
    let evidence = sequence.frame(1, Some(&predicted)).unwrap();
    let sets = if silhouettes {
        evidence.observations.sets()
    } else {
        evidence.observations.without_silhouettes()
    };
    eprintln!(
        "track_capture_frame: {} points, {} rays",
        evidence.observations.point_count(),
        if silhouettes {
            evidence.observations.ray_count()
        } else {
            0
        }
    );
    let options = TrackOptions::default().fit;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    bencher.bench_local(|| {
        pool.install(|| {
            divan::black_box(
                fit_pose(&model, &sets, start, &first.shape, None, &options)
                    .0
                    .translation,
            )
        })
    });
}
