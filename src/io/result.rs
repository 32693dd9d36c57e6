//! `result.json`: a reconstruction as a file, for people, for `softcap evaluate` and for
//! a later run that keeps its shape (`capture --shape-from`).
//!
//! ```json
//! {
//!   "format": "softcap-result", "version": 4, "softcap": "0.1.0", "complete": true,
//!   "status": "flagged", "flagged_frames": ["000007"],
//!   "model": "human", "model_sha256": "9f2c…", "up": "z", "cameras": ["01", "02", "03"],
//!   "fps": 25.0, "fps_from": "capture.json",
//!   "run": { "command": ["softcap", "capture", …], "options": { "frames": null, … } },
//!   "shape": { "thigh.length": 1.02, … },
//!   "frames": [ {
//!     "name": "000000", "translation_m": [x, y, z], "angles_deg": { "l_shin.x": 12.5, … },
//!     "joints_m": { "pelvis": [x, y, z], … },
//!     "points": 11872, "points_from": "stereo", "rays": [310, 305, 298],
//!     "iou": [0.91, 0.90, 0.92], "iou_from": "masks", "inliers": 0.83,
//!     "residual_rms": { "points": 0.08, "silhouette": 0.11 }, "iterations": 12,
//!     "trusted": false, "flags": [ { "kind": "silhouette_mismatch", "camera": "02", "iou": 0.55, "needed": 0.6 } ],
//!     "views_per_joint": { "pelvis": 3, "l_hand": 1, … }, "inferred": ["l_hand"]
//!   }, … ],
//!   "initialization": { "frame": "000000", "clicks": null, "score": 0.82, "hypotheses": [ … ] },
//!   "sequence_flags": [ … ], "notes": [ … ],
//!   "timings_s": { "stereo_s": 4.1, … },
//!   "measurements": { "segments": [ { "name": "l_thigh", "length_cm": 42.1, "volume_l": 6.2,
//!     "mass_kg": 6.5, "com_m": [x, y, z], "inertia_kg_m2": [[…], …], … }, … ],
//!     "circumferences": [ { "name": "waist", "circumference_cm": 78.3, … }, … ],
//!     "body": { "volume_l": 70.9, "mass_kg": 72.4, … }, … }
//! }
//! ```
//!
//! Units: metres and degrees; positions in the capture's world frame (OpenCV camera
//! conventions for the calibration, the world's up axis as `up`). `iou_from` is `masks`
//! or `points` (a capture without masks: the views' point masks, a ranking aid only).
//! `trusted` is true exactly when `flags` is empty; the file's `status` is `trusted` (the
//! run finished and every frame is trusted), `flagged` (it finished, and the frames
//! `flagged_frames` names are not trusted, or the sequence itself is flagged) or
//! `unfinished`.
//!
//! While a run goes on the file is rewritten (atomically) as frames are tracked, with
//! `"complete": false` and every frame flagged `unfinished` (its pose is tracking's, not
//! yet the global fit's, and it has not been scored); the finished run rewrites it with
//! `"complete": true`. A killed run therefore leaves a valid file of the frames done.
//! The full schema is in docs/results.md.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::pose::{angles_by_name, pose_from_names, shape_by_name, shape_from_names};
use super::{IoError, write_atomic};
use crate::field::PosedModel;
use crate::measure::Measurements;
use crate::model::Model;
use crate::pipeline::init::Hypothesis;
use crate::pipeline::{Flag, PointSource, Reconstruction, Timings};
use crate::pose::{Pose, Shape};

/// The format's name and version in every file.
pub const FORMAT: &str = "softcap-result";
pub const VERSION: u32 = 4;
/// The oldest version this softcap still reads (its missing fields take defaults).
pub const OLDEST_VERSION: u32 = 1;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ResultFile {
    pub format: String,
    pub version: u32,
    /// The softcap version that wrote the file.
    pub softcap: String,
    /// Whether the run finished; `false` in a file written while it goes on.
    #[serde(default = "yes")]
    pub complete: bool,
    /// `trusted`, `flagged` or `unfinished` (see the module documentation); empty in
    /// files before version 3.
    #[serde(default)]
    pub status: String,
    /// The frames that are not trusted.
    #[serde(default)]
    pub flagged_frames: Vec<String>,
    pub model: String,
    /// SHA-256 (hex) of the model file's text, so a result can be matched to the model
    /// it was fitted with.
    #[serde(default)]
    pub model_sha256: String,
    pub up: String,
    pub cameras: Vec<String>,
    /// Frames per second of the capture, and where that came from (`capture.json`,
    /// `--fps` or `default`).
    #[serde(default = "default_fps")]
    pub fps: f64,
    #[serde(default)]
    pub fps_from: String,
    /// How the result was made: the command line and the options in effect.
    #[serde(default)]
    pub run: serde_json::Value,
    pub shape: BTreeMap<String, f64>,
    pub frames: Vec<ResultFrame>,
    pub initialization: ResultInit,
    pub sequence_flags: Vec<Flag>,
    pub notes: Vec<String>,
    pub timings_s: Timings,
    /// The fitted body's measurements (lengths, circumferences, volumes, masses, centres
    /// of mass, inertias; [`crate::measure`]), in the model's rest pose; absent in a
    /// partial result and in files before version 4.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub measurements: Option<Measurements>,
}

fn yes() -> bool {
    true
}

fn default_fps() -> f64 {
    crate::capture::DEFAULT_FPS
}

/// What a result file records about its run besides the reconstruction.
#[derive(Debug, Clone, Default)]
pub struct RunInfo {
    pub fps: f64,
    pub fps_from: String,
    /// The command line and options (any JSON).
    pub run: serde_json::Value,
}

/// SHA-256 (hex) of a model file's text.
pub fn model_sha256(text: &str) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(text.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ResultFrame {
    pub name: String,
    pub translation_m: [f64; 3],
    pub angles_deg: BTreeMap<String, f64>,
    pub joints_m: BTreeMap<String, [f64; 3]>,
    pub points: usize,
    pub points_from: PointSource,
    pub rays: Vec<usize>,
    pub iou: Vec<Option<f64>>,
    pub iou_from: String,
    pub inliers: Option<f64>,
    /// Mean distance of the detector's keypoints to the projected joints, as a fraction
    /// of the image height (captures with keypoints).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keypoint_error: Option<f64>,
    pub residual_rms: BTreeMap<String, f64>,
    pub iterations: usize,
    pub reinitialized: bool,
    pub trusted: bool,
    pub flags: Vec<Flag>,
    /// Per joint, how many views saw it (silhouette rays grazing its segment or its
    /// parent's, keypoints of it, stereo points on those segments counting as two).
    #[serde(default)]
    pub views_per_joint: BTreeMap<String, usize>,
    /// The joints fewer than two views saw: inferred (from the priors and the
    /// neighbouring frames), not measured, in this frame.
    #[serde(default)]
    pub inferred: Vec<String>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ResultInit {
    pub frame: String,
    pub clicks: Option<String>,
    pub score: f64,
    pub hypotheses: Vec<Hypothesis>,
}

impl ResultFile {
    /// The file of `reconstruction` of `model`, made as `info` says.
    pub fn new(model: &Model, reconstruction: &Reconstruction, info: &RunInfo) -> ResultFile {
        let frames = reconstruction
            .frames
            .iter()
            .map(|f| ResultFrame {
                name: f.name.clone(),
                translation_m: f.pose.translation.into(),
                angles_deg: angles_by_name(model, &f.pose),
                joints_m: joints_by_name(model, &f.pose, &reconstruction.shape),
                points: f.points,
                points_from: f.source,
                rays: f.rays.clone(),
                iou: f.agreement.iou.clone(),
                iou_from: if f.agreement.point_masks {
                    "points"
                } else {
                    "masks"
                }
                .into(),
                inliers: f.agreement.inliers,
                keypoint_error: f.agreement.keypoints,
                residual_rms: f.residual_rms.clone(),
                iterations: f.tracking_iterations,
                reinitialized: f.reinitialized,
                trusted: f.trusted(),
                flags: f.flags.clone(),
                views_per_joint: model
                    .skeleton()
                    .joints()
                    .iter()
                    .zip(&f.joint_views)
                    .map(|(j, v)| (j.name.clone(), *v))
                    .collect(),
                inferred: f
                    .inferred_joints()
                    .map(|j| model.skeleton().joints()[j].name.clone())
                    .collect(),
            })
            .collect();
        ResultFile {
            format: FORMAT.into(),
            version: VERSION,
            softcap: env!("CARGO_PKG_VERSION").into(),
            complete: true,
            status: if reconstruction.flagged().next().is_none()
                && reconstruction.sequence_flags.is_empty()
            {
                "trusted"
            } else {
                "flagged"
            }
            .into(),
            flagged_frames: reconstruction.flagged().map(|f| f.name.clone()).collect(),
            model: model.name.clone(),
            model_sha256: model.source_sha256().to_string(),
            up: model.up().letter().to_string(),
            cameras: reconstruction.cameras.clone(),
            fps: info.fps,
            fps_from: info.fps_from.clone(),
            run: info.run.clone(),
            shape: shape_by_name(model, &reconstruction.shape),
            frames,
            initialization: ResultInit {
                frame: reconstruction.initialization.frame.clone(),
                clicks: reconstruction
                    .initialization
                    .clicks
                    .as_ref()
                    .map(|p| p.display().to_string()),
                score: reconstruction.initialization.score,
                hypotheses: reconstruction.initialization.hypotheses.clone(),
            },
            sequence_flags: reconstruction.sequence_flags.clone(),
            notes: reconstruction.notes.clone(),
            timings_s: reconstruction.timings.clone(),
            measurements: None,
        }
    }

    /// The file of a run still going on: `frames` (name, tracked pose) so far, in capture
    /// order, each flagged [`Flag::Unfinished`].
    pub fn unfinished(
        model: &Model,
        cameras: &[String],
        shape: &Shape,
        frames: &[(String, Pose)],
        info: &RunInfo,
    ) -> ResultFile {
        ResultFile {
            format: FORMAT.into(),
            version: VERSION,
            softcap: env!("CARGO_PKG_VERSION").into(),
            complete: false,
            status: "unfinished".into(),
            flagged_frames: frames.iter().map(|(name, _)| name.clone()).collect(),
            model: model.name.clone(),
            model_sha256: model.source_sha256().to_string(),
            up: model.up().letter().to_string(),
            cameras: cameras.to_vec(),
            fps: info.fps,
            fps_from: info.fps_from.clone(),
            run: info.run.clone(),
            shape: shape_by_name(model, shape),
            frames: frames
                .iter()
                .map(|(name, pose)| ResultFrame {
                    name: name.clone(),
                    translation_m: pose.translation.into(),
                    angles_deg: angles_by_name(model, pose),
                    joints_m: joints_by_name(model, pose, shape),
                    points: 0,
                    points_from: PointSource::Stereo,
                    rays: Vec::new(),
                    iou: Vec::new(),
                    iou_from: String::new(),
                    inliers: None,
                    keypoint_error: None,
                    residual_rms: BTreeMap::new(),
                    iterations: 0,
                    reinitialized: false,
                    trusted: false,
                    flags: vec![Flag::Unfinished],
                    views_per_joint: BTreeMap::new(),
                    inferred: Vec::new(),
                })
                .collect(),
            initialization: ResultInit {
                frame: String::new(),
                clicks: None,
                score: 0.0,
                hypotheses: Vec::new(),
            },
            sequence_flags: Vec::new(),
            notes: Vec::new(),
            timings_s: Timings::default(),
            measurements: None,
        }
    }

    /// The shape and every frame's pose, for `model` (which must be the file's, in the
    /// file's world).
    pub fn poses(&self, model: &Model) -> Result<(Shape, Vec<(String, Pose)>), String> {
        if self.model != model.name {
            return Err(format!(
                "result of model `{}`, not of `{}` (pass --model {})",
                self.model, model.name, self.model
            ));
        }
        if self.up != model.up().letter().to_string() {
            return Err(format!(
                "result for a {}-up world, but the model is {}-up",
                self.up,
                model.up().letter()
            ));
        }
        let shape = shape_from_names(model, &self.shape)?;
        let frames = self
            .frames
            .iter()
            .map(|f| {
                pose_from_names(model, f.translation_m, &f.angles_deg)
                    .map(|p| (f.name.clone(), p))
                    .map_err(|e| format!("frame {}: {e}", f.name))
            })
            .collect::<Result<_, _>>()?;
        Ok((shape, frames))
    }
}

/// World position of every joint (metres), by joint name.
pub fn joints_by_name(model: &Model, pose: &Pose, shape: &Shape) -> BTreeMap<String, [f64; 3]> {
    let posed = PosedModel::new(model, pose, shape);
    model
        .skeleton()
        .joints()
        .iter()
        .enumerate()
        .map(|(j, joint)| (joint.name.clone(), posed.joint_position(j).coords.into()))
        .collect()
}

/// Writes `result.json` atomically.
pub fn write_result(path: &Path, file: &ResultFile) -> Result<(), IoError> {
    let text = serde_json::to_string_pretty(file)
        .map_err(|e| IoError::format(path, format!("cannot serialise the result: {e}")))?;
    write_atomic(path, |out| out.write_all(text.as_bytes()))
}

/// Reads a `result.json`.
pub fn read_result(path: &Path) -> Result<ResultFile, IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::os(path, e))?;
    parse_result(&text, path)
}

/// Parses the text of a `result.json` (see [`read_result`]); `path` names it in errors.
pub fn parse_result(text: &str, path: &Path) -> Result<ResultFile, IoError> {
    let file: ResultFile = serde_json::from_str(text)
        .map_err(|e| IoError::format(path, format!("not a softcap result file: {e}")))?;
    if file.format != FORMAT || !(OLDEST_VERSION..=VERSION).contains(&file.version) {
        return Err(IoError::format(
            path,
            format!(
                "format `{}` version {}, but this softcap reads `{FORMAT}` versions {OLDEST_VERSION} to {VERSION}",
                file.format, file.version
            ),
        ));
    }
    Ok(file)
}
