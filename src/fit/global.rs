//! Global fitting (paper §5): the shape and every frame's pose solved together, after
//! tracking, with the constant-angular-speed prior tying each frame to its neighbours.
//!
//! The objective is the tracking objective summed over all frames (each observation
//! type normalised by Eq. 6 over the whole sequence), plus
//!
//! ```text
//! ½ s Σ_f Σ_k (θ_{f+1,k} − 2 θ_{f,k} + θ_{f−1,k})²      every pose parameter k
//! ```
//!
//! and the weak priors of [`crate::fit::FitOptions`] (shape coefficients the data barely
//! see stay where they were), under the joint limits. Its normal matrix is block-banded
//! (bandwidth two frames) with the shape as a dense border; [`crate::solver::BlockArrow`]
//! solves it by block elimination with a Schur complement onto the shape, in time
//! linear in the number of frames.

use super::{FitOptions, FitResult, Frame, SequenceLayout, Stage, fit};
use crate::model::Model;
use crate::observation::ObservationSet;
use crate::pose::{Pose, Shape};
use crate::solver::LmOptions;

/// Options of [`fit_global`].
#[derive(Debug, Clone)]
pub struct GlobalOptions {
    /// The solve. Default: `F − L` under a Cauchy loss (σ = 0.25) on every 4th
    /// observation (at most 8 iterations), then on every observation (at most 6), with
    /// the smoothness prior at 1e-2, a weak pose prior at 1e-3 and a shape prior at 1e-1
    /// (all relative to the data, see [`FitOptions`]). The shape prior holds the shape
    /// near the initialization's: measured on three captures (BENCHMARKS.md), at 1e-3
    /// the sequence's frontal evidence let the body grow where no camera sees it (skin
    /// → truth 17.5 → 34.3 mm and a lower held-out IoU in 28 of 30 frames on one of
    /// them), at 1e-1 no capture lost held-out IoU.
    pub fit: FitOptions,
    /// Parameters of the model's one-frame pose layout to fit in every frame; every pose
    /// parameter when `None` (e.g. a preset's pose part).
    pub free_pose: Option<Vec<usize>>,
    /// Fit the shape too (default true); false keeps it as given (motion only).
    pub fit_shape: bool,
}

impl Default for GlobalOptions {
    fn default() -> Self {
        let stage = |subsample: usize, iterations: usize| Stage {
            robust_scale: Some(0.25),
            subsample,
            lm: LmOptions {
                cost_tolerance: 1e-5,
                ..Stage::field(iterations).lm
            },
            ..Stage::field(iterations)
        };
        GlobalOptions {
            fit: FitOptions {
                stages: vec![stage(4, 8), stage(1, 6)],
                prior_stiffness: 1e-3,
                shape_prior_stiffness: 1e-1,
                smoothness: 1e-2,
                restarts: 0,
                inlier_subsample: 4,
                ..FitOptions::default()
            },
            free_pose: None,
            fit_shape: true,
        }
    }
}

/// The result of [`fit_global`].
#[derive(Debug, Clone)]
pub struct GlobalFit {
    pub shape: Shape,
    /// One pose per frame.
    pub poses: Vec<Pose>,
    /// The solve (its parameters in the [`SequenceLayout`] of all frames).
    pub fit: FitResult,
}

/// Fits the shape and every frame's pose to `frames` (each a list of observation sets)
/// together, from `poses` (one per frame, e.g. from tracking) and `shape`.
///
/// # Panics
/// When `poses` and `frames` differ in length.
pub fn fit_global(
    model: &Model,
    frames: &[Vec<&dyn ObservationSet>],
    poses: &[Pose],
    shape: &Shape,
    options: &GlobalOptions,
) -> GlobalFit {
    assert_eq!(frames.len(), poses.len(), "one starting pose per frame");
    let seq = SequenceLayout::new(model, frames.len());
    let all_pose: Vec<usize> = (0..model.layout().pose_len()).collect();
    let mut free = seq.in_every_frame(options.free_pose.as_deref().unwrap_or(&all_pose));
    if options.fit_shape {
        free.extend(0..seq.shape_len);
        free.sort_unstable();
    }
    let problem_frames: Vec<Frame> = frames
        .iter()
        .map(|observations| Frame {
            observations: observations.clone(),
        })
        .collect();
    let start: Vec<Vec<f64>> = poses.iter().map(|p| p.to_params(shape)).collect();
    let result = fit(
        model,
        &problem_frames,
        &seq.assemble(&start),
        &free,
        &options.fit,
    );
    let layout = model.layout();
    let poses = (0..frames.len())
        .map(|f| Pose::from_params(layout, &seq.frame_params(&result.params, f)).0)
        .collect();
    let shape = Shape {
        coefficients: result.params[..seq.shape_len].to_vec(),
    };
    GlobalFit {
        shape,
        poses,
        fit: result,
    }
}
