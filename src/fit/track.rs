//! Tracking: fit each frame's pose starting from the previous frame's (docs/method.md §5,
//! paper §5.1), with an optional constant-velocity prediction.
//!
//! Shape is held fixed; every frame is an independent pose-only fit of
//! [`crate::fit::fit`], so a frame that fails is reported and the next one starts from the
//! last good pose instead of from garbage.

use super::{FitOptions, FitResult, Stage, fit_pose};
use crate::model::Model;
use crate::observation::ObservationSet;
use crate::pose::{Pose, Shape};
use crate::solver::LmOptions;

/// Options of [`track`].
#[derive(Debug, Clone)]
pub struct TrackOptions {
    /// The per-frame fit. Default: at most 6 wide iterations over all DOFs on every 16th
    /// point, at most 5 of `F − L` on every 8th point, then one on all points (each stage
    /// stopping at a 1e-4 relative cost decrease), with the weak prior holding
    /// undetermined DOFs at the prediction; the inlier check on every 4th point.
    pub fit: FitOptions,
    /// Predict each start as `θ_t + (θ_t − θ_{t−1})` (clamped to the limits) instead of
    /// `θ_t`. Default false.
    pub constant_velocity: bool,
    /// Indices (in the model's layout) of the pose parameters to fit; default every pose
    /// parameter.
    pub free: Option<Vec<usize>>,
}

impl Default for TrackOptions {
    fn default() -> Self {
        TrackOptions {
            fit: FitOptions {
                stages: vec![
                    Stage {
                        subsample: 16,
                        ..Stage::wide(None, 6)
                    },
                    Stage {
                        subsample: 8,
                        lm: LmOptions {
                            cost_tolerance: 1e-4,
                            ..Stage::field(5).lm
                        },
                        ..Stage::field(5)
                    },
                    Stage {
                        lm: LmOptions {
                            cost_tolerance: 1e-4,
                            ..Stage::field(1).lm
                        },
                        ..Stage::field(1)
                    },
                ],
                prior_stiffness: 1e-3,
                inlier_subsample: 4,
                restarts: 0,
                ..FitOptions::default()
            },
            constant_velocity: false,
            free: None,
        }
    }
}

/// One tracked frame.
#[derive(Debug, Clone)]
pub struct TrackedFrame {
    pub pose: Pose,
    pub fit: FitResult,
}

/// Tracks `frames` (each a list of observation sets) from `initial`, with `shape` fixed.
/// `progress(k, frame)` is called after frame `k`.
pub fn track(
    model: &Model,
    shape: &Shape,
    frames: &[Vec<&dyn ObservationSet>],
    initial: &Pose,
    options: &TrackOptions,
    mut progress: impl FnMut(usize, &TrackedFrame),
) -> Vec<TrackedFrame> {
    let mut out: Vec<TrackedFrame> = Vec::with_capacity(frames.len());
    let mut last_good: Vec<Pose> = vec![initial.clone()];
    for (k, observations) in frames.iter().enumerate() {
        let current = &last_good[last_good.len() - 1];
        let start = match (options.constant_velocity, last_good.len() >= 2) {
            (true, true) => predict(model, &last_good[last_good.len() - 2], current),
            _ => current.clone(),
        };
        let (pose, result) = fit_pose(
            model,
            observations,
            &start,
            shape,
            options.free.as_deref(),
            &options.fit,
        );
        if result.failure.is_none() {
            last_good.push(pose.clone());
            if last_good.len() > 2 {
                last_good.remove(0);
            }
        }
        let tracked = TrackedFrame { pose, fit: result };
        progress(k, &tracked);
        out.push(tracked);
    }
    out
}

/// Constant-velocity prediction `b + (b − a)`, clamped to the joint limits.
pub fn predict(model: &Model, a: &Pose, b: &Pose) -> Pose {
    let mut p = Pose {
        translation: b.translation * 2.0 - a.translation,
        angles: a
            .angles
            .iter()
            .zip(&b.angles)
            .map(|(x, y)| 2.0 * y - x)
            .collect(),
    };
    p.clamp_to_limits(model.layout());
    p
}
