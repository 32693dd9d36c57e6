//! The ceiling of a capture: the model fitted directly to the capture's true meshes
//! (`gt/meshes/<frame>.ply`, sampled as clean scans of 4,000 points all round the body),
//! with the same pipeline as `softcap capture` (initialization, tracking, global fit of
//! shape and motion), then scored like a capture: silhouette IoU in every camera
//! (held-out ones included), surface distance both ways, joint-centre error. What the
//! model's shape space allows on perfect data, against which capture figures are read.
//!
//! ```sh
//! cargo run --release --example fit_meshes -- ../shared/data/rendered/cesiumman_walk_trinocular [--frames N] [--model quadruped|FILE] [--shape-prior S] [--result OUT/result.json] [--noise-mm S --outliers P [--cloud FILE.ply]]
//! ```
//!
//! `--model` takes `human` (default), `quadruped` or a model file; `--shape-prior` sets
//! the global fit's shape stiffness (`softcap capture --shape-prior`);
//! `--global-iterations K` multiplies its iteration caps by K (is the ceiling the
//! shape space's or the solve's?); `--by-segment` also prints the true surface's
//! distance to the skin per fitted segment (each point of the true surface counted for
//! the segment whose field is largest there), which shows where the shape space falls
//! short; `--result` also writes the fit as a `result.json` (for `softcap evaluate`,
//! `softcap model measure --shape`, or `examples/measure_meshes.rs`).
//!
//! `--noise-mm S` adds Gaussian noise of S mm to every sample and `--outliers P` replaces a
//! share P of them by points drawn uniformly in the body's bounding box grown by 0.5 m:
//! a scan as a depth sensor or a photogrammetry tool gives it. With `--frames 1` this is
//! `softcap fit --shape` on that cloud (the same `reconstruct_sequence` on a one-frame
//! scan); `--cloud FILE.ply` also writes the first frame's cloud, for `softcap fit`.

use std::path::PathBuf;

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng, rngs::StdRng};
use rand_distr::Distribution;
use softcap::capture::Capture;
use softcap::io::ply;
use softcap::mesh::sample_triangles;
use softcap::model::Model;
use softcap::observation::{FrameObservations, PointCloud};
use softcap::pipeline::evaluate::{JOINT_MAPS_TOML, evaluate, parse_joint_maps};
use softcap::pipeline::{CaptureOptions, ObservedSequence, reconstruct_sequence};
use softcap::skeleton::Axis;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = PathBuf::from(
        args.first()
            .map(String::as_str)
            .unwrap_or("../shared/data/rendered/cesiumman_walk_trinocular"),
    );
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
    };
    let limit: usize = flag("--frames")
        .and_then(|v| v.parse().ok())
        .unwrap_or(usize::MAX);
    let model = match flag("--model").map(String::as_str) {
        Some("quadruped") => Model::quadruped(),
        None | Some("human") => Model::human(),
        Some(file) => Model::from_toml_file(std::path::Path::new(file))?,
    }
    .with_up(Axis::Z);
    let mut options = CaptureOptions::default();
    if let (Some(s), Some(global)) = (flag("--shape-prior"), options.global.as_mut()) {
        global.fit.shape_prior_stiffness = s.parse()?;
    }
    if let (Some(k), Some(global)) = (flag("--global-iterations"), options.global.as_mut()) {
        let factor: usize = k.parse()?;
        for stage in &mut global.fit.stages {
            stage.lm.max_iterations *= factor;
        }
    }
    let capture = Capture::open(&root)?;
    let names: Vec<String> = capture.frames().iter().take(limit).cloned().collect();
    let mut rng = StdRng::seed_from_u64(0);
    let noise_m = flag("--noise-mm")
        .map(|v| v.parse::<f64>())
        .transpose()?
        .unwrap_or(0.0)
        * 1e-3;
    let outliers = flag("--outliers")
        .map(|v| v.parse::<f64>())
        .transpose()?
        .unwrap_or(0.0);
    anyhow::ensure!(
        noise_m >= 0.0 && (0.0..1.0).contains(&outliers),
        "--noise-mm must be ≥ 0 and --outliers in [0, 1)"
    );
    let noise = rand_distr::Normal::new(0.0, noise_m)?;
    let mut frames = Vec::with_capacity(names.len());
    for (f, name) in names.iter().enumerate() {
        let path = root.join("gt/meshes").join(format!("{name}.ply"));
        let mesh = ply::read_mesh(&path)?;
        let mut points = sample_triangles(&mesh, 4000, &mut rng);
        let (lo, hi) = points.iter().fold(
            (
                Vector3::repeat(f64::INFINITY),
                Vector3::repeat(f64::NEG_INFINITY),
            ),
            |(lo, hi), p| (lo.inf(&p.coords), hi.sup(&p.coords)),
        );
        let (lo, hi) = (lo.add_scalar(-0.5), hi.add_scalar(0.5));
        for p in &mut points {
            if rng.random::<f64>() < outliers {
                *p = Point3::from(lo.zip_map(&hi, |a, b| rng.random_range(a..b)));
            } else {
                *p += Vector3::from_fn(|_, _| noise.sample(&mut rng));
            }
        }
        if let (0, Some(out)) = (f, flag("--cloud")) {
            ply::write_points(std::path::Path::new(out), &points)?;
            println!("{out}: frame {name}'s cloud, {} points", points.len());
        }
        frames.push(FrameObservations {
            points: Some(PointCloud::new(points, &path.display().to_string())?),
            ..Default::default()
        });
    }
    let mut sequence = ObservedSequence::scans(frames);
    sequence.names = names.clone();
    let t = std::time::Instant::now();
    let result = reconstruct_sequence(&sequence, &model, &options, &mut |_| {})?;
    let maps = parse_joint_maps(
        JOINT_MAPS_TOML,
        std::path::Path::new("models/joint_maps.toml"),
    )?;
    let frames: Vec<(String, _)> = result
        .frames
        .iter()
        .map(|f| (f.name.clone(), f.pose.clone()))
        .collect();
    let e = evaluate(&capture, &model, &frames, &result.shape, &maps)?;
    println!(
        "{}: {} frames of true meshes fitted in {:.1} s",
        root.display(),
        names.len(),
        t.elapsed().as_secs_f64()
    );
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    println!(
        "IoU: capture views mean {:.3} ({:?}), held-out views mean {:.3} ({:?})",
        mean(&e.iou),
        e.iou
            .iter()
            .map(|v| (v * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>(),
        mean(&e.holdout_iou),
        e.holdout_iou
            .iter()
            .map(|v| (v * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>()
    );
    println!("{}", e.surface_summary());
    if let (Some(mean), Some(max)) = (e.joint_mean_mm, e.joint_max_mm) {
        println!(
            "joint centres: mean {mean:.1} mm, max {max:.1} mm ({} joints)",
            e.joints_matched
        );
    }
    println!(
        "shape: {}",
        softcap::io::pose::describe_shape(&model, &result.shape)
    );
    println!("frames flagged: {}", result.flagged().count());
    if let Some(path) = flag("--result") {
        let info = softcap::io::result::RunInfo {
            fps: softcap::capture::DEFAULT_FPS,
            fps_from: "default".into(),
            run: serde_json::json!({
                "command": std::env::args().collect::<Vec<_>>(),
                "observations": "the capture's true meshes, 4,000 points each",
            }),
        };
        let file = softcap::io::result::ResultFile::new(&model, &result, &info);
        let path = PathBuf::from(path);
        softcap::io::result::write_result(&path, &file)?;
        println!("{}: the fit as a result file", path.display());
    }
    if args.iter().any(|a| a == "--by-segment") {
        by_segment(&root, &model, &result)?;
    }
    Ok(())
}

/// Mean and 90th percentile of the true surface's distance to the skin, per segment.
fn by_segment(
    root: &std::path::Path,
    model: &Model,
    result: &softcap::Reconstruction,
) -> anyhow::Result<()> {
    use softcap::field::PosedModel;
    let mut per: Vec<Vec<f64>> = vec![Vec::new(); model.segments().len()];
    for f in &result.frames {
        let truth = ply::read_mesh(&root.join("gt/meshes").join(format!("{}.ply", f.name)))?;
        let posed = PosedModel::new(model, &f.pose, &result.shape);
        let (t2s, _) = softcap::pipeline::evaluate::surface_distances(&posed, &truth);
        let samples = softcap::pipeline::evaluate::truth_samples(&truth);
        for (v, d) in samples.iter().zip(t2s) {
            // The segment whose field is largest there, or, beyond every bound, whose
            // bounding sphere is nearest.
            let best = (0..model.segments().len())
                .map(|s| (s, posed.segment_field(s, v)))
                .fold((usize::MAX, 0.0), |b, c| if c.1 > b.1 { c } else { b })
                .0;
            let nearest = || {
                (0..model.segments().len())
                    .filter_map(|s| {
                        posed
                            .segment_sphere(s)
                            .map(|(c, r)| (s, (v - c).norm() - r))
                    })
                    .fold((0, f64::INFINITY), |b, c| if c.1 < b.1 { c } else { b })
                    .0
            };
            per[if best == usize::MAX { nearest() } else { best }].push(d * 1e3);
        }
    }
    println!("true surface -> skin by segment (mm): segment, points, mean, p90");
    for (s, mut d) in per.into_iter().enumerate() {
        if d.is_empty() {
            continue;
        }
        d.sort_by(f64::total_cmp);
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        println!(
            "  {:12} {:6} {:6.1} {:6.1}",
            model.segments()[s].name,
            d.len(),
            mean,
            d[(d.len() * 9) / 10]
        );
    }
    Ok(())
}
