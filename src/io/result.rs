//! `result.json`: a reconstruction as a file, for people, for `softcap evaluate` and for
//! a later run that keeps its shape (`capture --shape-from`).
//!
//! ```json
//! {
//!   "format": "softcap-result", "version": 1, "softcap": "0.1.0",
//!   "model": "human", "up": "z", "cameras": ["01", "02", "03"],
//!   "shape": { "thigh.length": 1.02, … },
//!   "frames": [ {
//!     "name": "000000", "translation_m": [x, y, z], "angles_deg": { "l_shin.x": 12.5, … },
//!     "joints_m": { "pelvis": [x, y, z], … },
//!     "points": 11872, "points_from": "stereo", "rays": [310, 305, 298],
//!     "iou": [0.91, 0.90, 0.92], "iou_from": "masks", "inliers": 0.83,
//!     "residual_rms": { "points": 0.08, "silhouette": 0.11 }, "iterations": 12,
//!     "trusted": false, "flags": [ { "kind": "silhouette_mismatch", "camera": "02", "iou": 0.55, "needed": 0.6 } ]
//!   }, … ],
//!   "initialization": { "frame": "000000", "clicks": null, "score": 0.82, "hypotheses": [ … ] },
//!   "sequence_flags": [ … ], "notes": [ … ],
//!   "timings_s": { "stereo_s": 4.1, … }
//! }
//! ```
//!
//! Units: metres and degrees; positions in the capture's world frame (OpenCV camera
//! conventions for the calibration, the world's up axis as `up`). `iou_from` is `masks`
//! or `points` (a capture without masks: the views' point masks, a ranking aid only).
//! `trusted` is true exactly when `flags` is empty.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::pose::{angles_by_name, pose_from_names, shape_by_name, shape_from_names};
use super::{IoError, write_atomic};
use crate::field::PosedModel;
use crate::model::Model;
use crate::pipeline::init::Hypothesis;
use crate::pipeline::{Flag, PointSource, Reconstruction, Timings};
use crate::pose::{Pose, Shape};

/// The format's name and version in every file.
pub const FORMAT: &str = "softcap-result";
pub const VERSION: u32 = 1;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ResultFile {
    pub format: String,
    pub version: u32,
    /// The softcap version that wrote the file.
    pub softcap: String,
    pub model: String,
    pub up: String,
    pub cameras: Vec<String>,
    pub shape: BTreeMap<String, f64>,
    pub frames: Vec<ResultFrame>,
    pub initialization: ResultInit,
    pub sequence_flags: Vec<Flag>,
    pub notes: Vec<String>,
    pub timings_s: Timings,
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
    pub residual_rms: BTreeMap<String, f64>,
    pub iterations: usize,
    pub reinitialized: bool,
    pub trusted: bool,
    pub flags: Vec<Flag>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ResultInit {
    pub frame: String,
    pub clicks: Option<String>,
    pub score: f64,
    pub hypotheses: Vec<Hypothesis>,
}

impl ResultFile {
    /// The file of `reconstruction` of `model`.
    pub fn new(model: &Model, reconstruction: &Reconstruction) -> ResultFile {
        let frames = reconstruction
            .frames
            .iter()
            .map(|f| {
                let posed = PosedModel::new(model, &f.pose, &reconstruction.shape);
                ResultFrame {
                    name: f.name.clone(),
                    translation_m: f.pose.translation.into(),
                    angles_deg: angles_by_name(model, &f.pose),
                    joints_m: model
                        .skeleton()
                        .joints()
                        .iter()
                        .enumerate()
                        .map(|(j, joint)| {
                            (joint.name.clone(), posed.joint_position(j).coords.into())
                        })
                        .collect(),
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
                    residual_rms: f.residual_rms.clone(),
                    iterations: f.tracking_iterations,
                    reinitialized: f.reinitialized,
                    trusted: f.trusted(),
                    flags: f.flags.clone(),
                }
            })
            .collect();
        ResultFile {
            format: FORMAT.into(),
            version: VERSION,
            softcap: env!("CARGO_PKG_VERSION").into(),
            model: model.name.clone(),
            up: model.up().letter().to_string(),
            cameras: reconstruction.cameras.clone(),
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

/// Writes `result.json` atomically.
pub fn write_result(path: &Path, file: &ResultFile) -> Result<(), IoError> {
    let text = serde_json::to_string_pretty(file)
        .map_err(|e| IoError::format(path, format!("cannot serialise the result: {e}")))?;
    write_atomic(path, |out| out.write_all(text.as_bytes()))
}

/// Reads a `result.json`.
pub fn read_result(path: &Path) -> Result<ResultFile, IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::os(path, e))?;
    let file: ResultFile = serde_json::from_str(&text)
        .map_err(|e| IoError::format(path, format!("not a softcap result file: {e}")))?;
    if file.format != FORMAT || file.version != VERSION {
        return Err(IoError::format(
            path,
            format!(
                "format `{}` version {}, but this softcap reads `{FORMAT}` version {VERSION}",
                file.format, file.version
            ),
        ));
    }
    Ok(file)
}
