//! Checkpoints: what a run has done so far (the initialization and every frame tracked),
//! enough for [`crate::reconstruct`] to continue an interrupted run
//! ([`crate::CaptureOptions::resume`]) and end with the same result as a run that was
//! never interrupted.
//!
//! A checkpoint stores the parameters themselves, not the result file's degrees, and
//! for each frame the pose its evidence was gathered around (the tracking prediction;
//! the silhouettes of contours found in the images follow it), so that the evidence of
//! a resumed frame is computed again exactly as it was. The global fit and scoring
//! always run again: a run cut short during them loses only that stage.

use serde::{Deserialize, Serialize};

use super::InitReport;
use super::quality::Agreement;
use crate::fit::FitFailure;
use crate::model::Model;
use crate::pose::{Pose, Shape};

/// The format name in every checkpoint file.
pub const FORMAT: &str = "softcap-checkpoint";
/// The checkpoint format's version; a checkpoint of another version is refused.
pub const VERSION: u32 = 2;

/// A run's state after initialization and some frames of tracking.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    pub format: String,
    pub version: u32,
    /// The model's name and the SHA-256 of its text: a checkpoint continues only the
    /// model it was made with.
    pub model: String,
    pub model_sha256: String,
    /// Every frame of the run, in order.
    pub frames: Vec<String>,
    /// The initialized frame (index into `frames`).
    pub first: usize,
    /// The shape tracking uses (the initialization's).
    pub shape: Vec<f64>,
    pub initialization: InitState,
    /// Per frame, its tracking state once tracked.
    pub tracked: Vec<Option<FrameState>>,
}

/// What the initialization chose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InitState {
    pub frame: String,
    pub clicks: Option<std::path::PathBuf>,
    pub hypotheses: Vec<super::init::Hypothesis>,
    pub score: f64,
    /// The pose the initialized frame's silhouettes were refined around (contours from
    /// the images), when they were.
    pub refined_around: Option<Vec<f64>>,
}

/// One tracked frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameState {
    /// The pose: root translation (m) then joint angles (rad).
    pub pose: Vec<f64>,
    /// The pose the frame's evidence was gathered around (`None`: the initialized
    /// frame, gathered without one).
    pub around: Option<Vec<f64>>,
    pub iterations: usize,
    pub agreement: Option<Agreement>,
    pub reinitialized: bool,
    /// Why the frame's fit is not to be trusted, if it is not.
    pub failure: Option<FailureState>,
}

impl FrameState {
    /// The frame's pose.
    pub fn pose(&self) -> Pose {
        pose_of(&self.pose)
    }
}

/// A [`FitFailure`] as a checkpoint holds it: a cost that was not finite is kept as its
/// bits, since JSON has no NaN or infinity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum FailureState {
    NothingFree,
    NonFinite {
        /// `f64::to_bits` of the initial cost.
        initial_cost_bits: u64,
    },
    TooFewInliers {
        frame: usize,
        fraction: f64,
        needed: f64,
        distance_m: f64,
    },
}

impl From<&FitFailure> for FailureState {
    fn from(f: &FitFailure) -> Self {
        match *f {
            FitFailure::NothingFree => FailureState::NothingFree,
            FitFailure::NonFinite { initial_cost } => FailureState::NonFinite {
                initial_cost_bits: initial_cost.to_bits(),
            },
            FitFailure::TooFewInliers {
                frame,
                fraction,
                needed,
                distance_m,
            } => FailureState::TooFewInliers {
                frame,
                fraction,
                needed,
                distance_m,
            },
        }
    }
}

impl FailureState {
    /// The failure it holds.
    pub fn failure(&self) -> FitFailure {
        match *self {
            FailureState::NothingFree => FitFailure::NothingFree,
            FailureState::NonFinite { initial_cost_bits } => FitFailure::NonFinite {
                initial_cost: f64::from_bits(initial_cost_bits),
            },
            FailureState::TooFewInliers {
                frame,
                fraction,
                needed,
                distance_m,
            } => FitFailure::TooFewInliers {
                frame,
                fraction,
                needed,
                distance_m,
            },
        }
    }
}

impl Checkpoint {
    /// The shape as the pipeline uses it.
    pub fn shape(&self) -> Shape {
        Shape {
            coefficients: self.shape.clone(),
        }
    }

    /// The initialization report of the run.
    pub fn init_report(&self) -> InitReport {
        InitReport {
            frame: self.initialization.frame.clone(),
            clicks: self.initialization.clicks.clone(),
            hypotheses: self.initialization.hypotheses.clone(),
            score: self.initialization.score,
        }
    }

    /// How many frames are tracked (the initialized one included).
    pub fn tracked_count(&self) -> usize {
        self.tracked.iter().flatten().count()
    }

    /// Why this checkpoint cannot continue a run of `model` over `frames`, if it cannot.
    pub fn mismatch(&self, model: &Model, frames: &[String]) -> Option<String> {
        if self.format != FORMAT || self.version != VERSION {
            return Some(format!(
                "format `{}` version {}, but this softcap continues `{FORMAT}` version {VERSION}",
                self.format, self.version
            ));
        }
        if self.model != model.name || self.model_sha256 != model.source_sha256() {
            return Some(format!(
                "made with model `{}` (SHA-256 {}), not with this `{}` (SHA-256 {})",
                self.model,
                short(&self.model_sha256),
                model.name,
                short(model.source_sha256())
            ));
        }
        if self.frames != frames {
            return Some(format!(
                "made for {} frames ({} … {}), but this run has {} ({} … {})",
                self.frames.len(),
                self.frames.first().map_or("", String::as_str),
                self.frames.last().map_or("", String::as_str),
                frames.len(),
                frames.first().map_or("", String::as_str),
                frames.last().map_or("", String::as_str),
            ));
        }
        let layout = model.layout();
        let bad_pose = |p: &[f64]| p.len() != layout.pose_len();
        if self.shape.len() != layout.shape_len()
            || self.first >= frames.len()
            || self.tracked.len() != frames.len()
            || self.tracked[self.first].is_none()
            || self
                .tracked
                .iter()
                .flatten()
                .any(|t| bad_pose(&t.pose) || t.around.as_deref().is_some_and(bad_pose))
            || self
                .initialization
                .refined_around
                .as_deref()
                .is_some_and(bad_pose)
        {
            return Some("its parameters do not fit the model's layout".into());
        }
        None
    }
}

fn short(sha: &str) -> &str {
    sha.get(..12).unwrap_or(sha)
}

/// A pose's parameters (translation, then angles).
pub(crate) fn pose_params(pose: &Pose) -> Vec<f64> {
    pose.translation
        .iter()
        .chain(&pose.angles)
        .copied()
        .collect()
}

/// The pose of parameters written by [`pose_params`] (checked by
/// [`Checkpoint::mismatch`]).
pub(crate) fn pose_of(params: &[f64]) -> Pose {
    Pose {
        translation: nalgebra::Vector3::new(params[0], params[1], params[2]),
        angles: params[crate::pose::TRANSLATION_LEN..].to_vec(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_fit_failure_survives_the_file() {
        let failures = [
            FitFailure::NothingFree,
            FitFailure::NonFinite {
                initial_cost: f64::NAN,
            },
            FitFailure::NonFinite {
                initial_cost: f64::NEG_INFINITY,
            },
            FitFailure::TooFewInliers {
                frame: 3,
                fraction: 0.1 + 0.2,
                needed: 0.5,
                distance_m: 0.02,
            },
        ];
        for f in failures {
            let state = FrameState {
                pose: vec![0.1 + 0.2, -1e-300, 3.0, std::f64::consts::PI],
                around: Some(vec![1.0 / 3.0; 4]),
                iterations: 7,
                agreement: Some(Agreement {
                    iou: vec![Some(0.9), None],
                    point_masks: false,
                    inliers: Some(2.0 / 3.0),
                    keypoints: Some(0.125),
                    uncovered: vec![Some(0.03), None],
                    protrusion: vec![Some(("l_hand".into(), 2.5)), None],
                }),
                reinitialized: true,
                failure: Some(FailureState::from(&f)),
            };
            let text = serde_json::to_string(&state).unwrap();
            let back: FrameState = serde_json::from_str(&text).unwrap();
            assert_eq!(
                back.pose.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                state.pose.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
            assert_eq!(back.around, state.around);
            assert_eq!(back.agreement, state.agreement);
            let again = back.failure.unwrap().failure();
            match (&again, &f) {
                (
                    FitFailure::NonFinite { initial_cost: a },
                    FitFailure::NonFinite { initial_cost: b },
                ) => assert_eq!(a.to_bits(), b.to_bits()),
                _ => assert_eq!(again, f),
            }
        }
    }
}
