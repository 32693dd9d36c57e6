//! How much initialization's shape swings under small changes of its input: the first
//! frame of a capture initialized several times, each time with a different random tenth
//! of its 3-D points left out (weight 0), and once from each of the next frames; the
//! spread of every shape coefficient over the trials.
//!
//! ```sh
//! cargo run --release --example init_stability -- CAPTURE [--model quadruped|FILE] [--trials 5] [--shape sizes|all]
//! ```
//!
//! `--shape` chooses what initialization estimates (`InitShape::Sizes`, the default, or
//! `InitShape::All`). Prints, per coefficient, the mean and the standard deviation over
//! the trials (in % of the mean), then the largest and the median spread.

use std::path::PathBuf;

use rand::{Rng, SeedableRng, rngs::StdRng};
use softcap::capture::Capture;
use softcap::model::Model;
use softcap::pipeline::init::{InitFrame, initialize};
use softcap::pipeline::{CaptureOptions, CaptureSequence, InitShape, Judge, Sequence};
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
    let model = match flag("--model").map(String::as_str) {
        Some("quadruped") => Model::quadruped(),
        None | Some("human") => Model::human(),
        Some(file) => Model::from_toml_file(std::path::Path::new(file))?,
    }
    .with_up(Axis::Z);
    let trials: usize = flag("--trials").map_or(Ok(5), |v| v.parse())?;
    let mut options = CaptureOptions::default();
    options.init.shape = match flag("--shape").map(String::as_str) {
        Some("all") => InitShape::All,
        _ => InitShape::Sizes,
    };
    let capture = Capture::open(&root)?;
    let sequence = CaptureSequence::new(&capture, &model, &options)?;
    let mut rng = StdRng::seed_from_u64(1);
    let mut shapes: Vec<(String, Vec<f64>)> = Vec::new();
    let frames = sequence.frame_names().len();
    // Trials on frame 0 with a tenth of the points dropped, then frames 1, 2, … whole.
    let runs: Vec<(usize, bool)> = (0..trials)
        .map(|_| (0, true))
        .chain((1..=trials.min(frames.saturating_sub(1))).map(|f| (f, false)))
        .collect();
    for (frame, drop) in runs {
        let mut evidence = sequence.frame(frame, None)?;
        if drop && let Some(points) = evidence.observations.points.take() {
            let weights = (0..points.points().len())
                .map(|_| if rng.random_bool(0.1) { 0.0 } else { 1.0 })
                .collect();
            evidence.observations.points = Some(points.with_weights(weights));
        }
        let (views, masks) = sequence.views(frame)?;
        let judge = Judge::new(
            views,
            masks,
            evidence.observations.points.as_ref(),
            options.trust.inlier_distance,
        );
        let name = &sequence.frame_names()[frame];
        let init_frame = InitFrame {
            name,
            observations: &evidence.observations,
            judge: &judge,
            seen_from: sequence.seen_from(evidence.source),
            clicks: None,
            shape: None,
            extra_starts: Vec::new(),
        };
        let found = initialize(&model, &init_frame, &options.init)?;
        let label = format!(
            "frame {name}{}",
            if drop { ", 10 % of points dropped" } else { "" }
        );
        println!("{label}: score {:.3}", found.best.score);
        shapes.push((label, found.best.shape.coefficients));
    }
    let layout = model.layout();
    let names = &layout.names()[layout.pose_len()..];
    let mut spreads = Vec::new();
    println!(
        "coefficient | mean | sd (% of mean), frame 0 perturbed | sd (% of mean), frames 0–{trials}"
    );
    for (k, name) in names.iter().enumerate() {
        let stats = |rows: &[&Vec<f64>]| {
            let v: Vec<f64> = rows.iter().map(|s| s[k]).collect();
            let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
            let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len().max(1) as f64;
            (mean, 100.0 * var.sqrt() / mean.abs().max(1e-12))
        };
        let perturbed: Vec<&Vec<f64>> = shapes[..trials].iter().map(|s| &s.1).collect();
        let frames: Vec<&Vec<f64>> = std::iter::once(&shapes[0].1)
            .chain(shapes[trials..].iter().map(|s| &s.1))
            .collect();
        let (mean, sd_p) = stats(&perturbed);
        let (_, sd_f) = stats(&frames);
        spreads.push((sd_p, sd_f));
        println!("{name} | {mean:.3} | {sd_p:.2} | {sd_f:.2}");
    }
    let summary = |pick: fn(&(f64, f64)) -> f64| {
        let mut v: Vec<f64> = spreads.iter().map(pick).collect();
        v.sort_by(f64::total_cmp);
        (v.last().copied().unwrap_or(0.0), v[v.len() / 2])
    };
    let (max_p, median_p) = summary(|s| s.0);
    let (max_f, median_f) = summary(|s| s.1);
    println!(
        "spread of the coefficients (sd, % of mean): points perturbed max {max_p:.2} median {median_p:.2}; over frames max {max_f:.2} median {median_f:.2}"
    );
    Ok(())
}
