//! Agreement with another system's 3-D keypoints: a TRC marker file (OpenSim's layout,
//! as Pose2Sim, OpenCap or a marker system write it) of the same capture. It is not
//! ground truth — another estimate of roughly the same points — so the figures are
//! agreement, reported beside the same figure for the reference itself where one exists:
//!
//! * **joint centres**: the distance from each model joint to the reference marker the
//!   joint map pairs it with (`models/joint_maps.toml`), per joint and over all frames;
//! * **reprojection**: the mean pixel distance from the projected model joints to the
//!   detector's keypoints of the subject (when the capture has keypoints), beside the
//!   same distance for the projected reference markers.
//!
//! A TRC file does not say how its axes relate to the capture's world: `axes` gives,
//! for each world axis x, y, z, the file's column (`X`, `Y`, `Z`, each optionally
//! negated). Pose2Sim writes a z-up world as (y, z, x), read back with `Z,X,Y`; softcap's
//! own `joints.trc` of a z-up world with `X,-Z,Y`. Row `k` (from 0) is the capture's frame
//! number `k + OrigDataStartFrame`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::Point3;

use super::detections::Detections;
use super::evaluate::JointMap;
use crate::field::PosedModel;
use crate::io::IoError;
use crate::io::openpose::last_number;
use crate::model::Model;
use crate::pose::{Pose, Shape};

/// Markers of a TRC file, in its own axes.
#[derive(Debug, Clone, PartialEq)]
pub struct Markers {
    pub names: Vec<String>,
    /// The capture frame number of the first row.
    pub first_frame: u64,
    /// Per row, per marker; `None` where the file leaves it empty.
    pub rows: Vec<Vec<Option<Point3<f64>>>>,
    /// Metres per file unit.
    pub scale: f64,
}

/// Reads a TRC file (tab-separated; OpenSim's layout).
pub fn read_trc(path: &Path) -> Result<Markers, IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::os(path, e))?;
    parse_trc(&text, path)
}

/// Parses the text of a TRC file; `path` names it in errors.
pub fn parse_trc(text: &str, path: &Path) -> Result<Markers, IoError> {
    let lines: Vec<&str> = text.lines().collect();
    if lines.len() < 5 || !lines[0].starts_with("PathFileType") {
        return Err(IoError::format(
            path,
            "not a TRC file: it starts with PathFileType, then a header of 4 lines",
        ));
    }
    let keys: Vec<&str> = lines[1].split('\t').map(str::trim).collect();
    let values: Vec<&str> = lines[2].split('\t').map(str::trim).collect();
    let field = |name: &str| {
        keys.iter()
            .position(|k| *k == name)
            .and_then(|i| values.get(i))
            .copied()
    };
    let scale = match field("Units") {
        Some("m") => 1.0,
        Some("mm") => 1e-3,
        Some("cm") => 1e-2,
        other => {
            return Err(IoError::format(
                path,
                format!("line 3: Units {other:?}: expected m, cm or mm"),
            ));
        }
    };
    let first_frame = field("OrigDataStartFrame")
        .and_then(|v| v.parse::<u64>().ok())
        .unwrap_or(0);
    let names: Vec<String> = lines[3]
        .split('\t')
        .skip(2)
        .map(str::trim)
        .filter(|n| !n.is_empty())
        .map(String::from)
        .collect();
    if names.is_empty() {
        return Err(IoError::format(path, "line 4: no marker names"));
    }
    let mut rows = Vec::new();
    for (i, line) in lines.iter().enumerate().skip(5) {
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split('\t').collect();
        let mut row = Vec::with_capacity(names.len());
        for (m, name) in names.iter().enumerate() {
            let coord = |c: usize| -> Result<Option<f64>, IoError> {
                match cells.get(2 + 3 * m + c).map(|s| s.trim()) {
                    None | Some("") => Ok(None),
                    Some(s) => match s.parse::<f64>() {
                        Ok(v) if v.is_finite() => Ok(Some(v)),
                        _ => Err(IoError::format(
                            path,
                            format!("line {}: marker {name}: `{s}` is not a number", i + 1),
                        )),
                    },
                }
            };
            row.push(match (coord(0)?, coord(1)?, coord(2)?) {
                (Some(x), Some(y), Some(z)) => Some(Point3::new(x, y, z)),
                _ => None,
            });
        }
        rows.push(row);
    }
    Ok(Markers {
        names,
        first_frame,
        rows,
        scale,
    })
}

/// For each world axis, the file column (0, 1, 2) and its sign.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Axes(pub [(usize, f64); 3]);

impl std::str::FromStr for Axes {
    type Err = String;
    /// `Z,X,Y` (world x is the file's Z, …), each optionally negated (`X,-Z,Y`).
    fn from_str(s: &str) -> Result<Axes, String> {
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        let bad = || {
            format!("`{s}`: give the file's column for world x, y and z, e.g. `Z,X,Y` or `X,-Z,Y`")
        };
        if parts.len() != 3 {
            return Err(bad());
        }
        let mut out = [(0, 1.0); 3];
        for (k, p) in parts.iter().enumerate() {
            let (sign, axis) = match p.strip_prefix('-') {
                Some(a) => (-1.0, a),
                None => (1.0, *p),
            };
            let column = match axis.to_ascii_uppercase().as_str() {
                "X" => 0,
                "Y" => 1,
                "Z" => 2,
                _ => return Err(bad()),
            };
            out[k] = (column, sign);
        }
        let mut used: Vec<usize> = out.iter().map(|a| a.0).collect();
        used.sort();
        if used != [0, 1, 2] {
            return Err(bad());
        }
        Ok(Axes(out))
    }
}

impl Axes {
    /// A file point `p` (in file units, `scale` metres each) in the world frame.
    pub fn world(&self, p: &Point3<f64>, scale: f64) -> Point3<f64> {
        let c = |k: usize| p[self.0[k].0] * self.0[k].1 * scale;
        Point3::new(c(0), c(1), c(2))
    }
}

/// Agreement of one model joint with its reference marker.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct JointAgreement {
    pub joint: String,
    pub marker: String,
    pub mean_mm: f64,
    pub max_mm: f64,
    /// Mean pixel distance of the detector's keypoint to the projected joint, and to
    /// the projected marker.
    pub model_px: Option<f64>,
    pub reference_px: Option<f64>,
}

/// Agreement of a reconstruction with a reference (module documentation).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ReferenceAgreement {
    pub reference: PathBuf,
    pub joint_map: String,
    pub frames: usize,
    /// Over every joint of every frame.
    pub mean_mm: f64,
    pub max_mm: f64,
    pub joints: Vec<JointAgreement>,
    /// Mean pixel distance of the projected model joints to the detector's keypoints,
    /// and how many keypoints; `None` without keypoints.
    pub model_px: Option<(f64, usize)>,
    /// The same for the projected reference markers.
    pub reference_px: Option<(f64, usize)>,
}

/// Why a reference could not be compared.
#[derive(Debug, thiserror::Error)]
pub enum ReferenceError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{path}: {message}")]
    Mismatch { path: PathBuf, message: String },
}

/// A reference: the markers of the file `path`, whose axes are `axes`.
#[derive(Debug, Clone)]
pub struct Reference {
    pub path: PathBuf,
    pub markers: Markers,
    pub axes: Axes,
}

impl Reference {
    /// Reads the TRC file `path`, whose axes are `axes`.
    pub fn read(path: &Path, axes: Axes) -> Result<Reference, IoError> {
        Ok(Reference {
            path: path.to_path_buf(),
            markers: read_trc(path)?,
            axes,
        })
    }
}

/// Compares `frames` (name, pose) of `model` with `shape` against `reference`; `maps`
/// give the marker-to-joint pairing (the first whose markers are all in the file),
/// `detections` the keypoints to reproject.
pub fn compare(
    reference: &Reference,
    model: &Model,
    frames: &[(String, Pose)],
    shape: &Shape,
    maps: &BTreeMap<String, JointMap>,
    detections: Option<&Detections>,
) -> Result<ReferenceAgreement, ReferenceError> {
    let (path, markers, axes) = (&reference.path, &reference.markers, reference.axes);
    let mismatch = |message: String| ReferenceError::Mismatch {
        path: path.to_path_buf(),
        message,
    };
    let (map_name, pairs) = maps
        .iter()
        .filter(|(_, m)| m.model == model.name)
        .find(|(_, m)| m.joints.keys().all(|k| markers.names.contains(k)))
        .map(|(name, m)| {
            let pairs: Vec<(usize, usize)> = m
                .joints
                .iter()
                .filter_map(|(marker, joint)| {
                    Some((
                        markers.names.iter().position(|n| n == marker)?,
                        model.skeleton().joint_index(joint)?,
                    ))
                })
                .collect();
            (name.clone(), pairs)
        })
        .ok_or_else(|| {
            mismatch(format!(
                "no joint map pairs its markers ({}) with model `{}`'s joints; pass one with --joint-map",
                markers.names.join(", "),
                model.name
            ))
        })?;
    let mut per_joint: Vec<Vec<f64>> = vec![Vec::new(); pairs.len()];
    // Per model joint: (sum, count) of the model's and the reference's pixel distances.
    let mut px: BTreeMap<usize, [(f64, usize); 2]> = BTreeMap::new();
    let mut compared = 0;
    for (index, (name, pose)) in frames.iter().enumerate() {
        let Some(row) = last_number(name)
            .and_then(|n| n.checked_sub(markers.first_frame))
            .and_then(|k| markers.rows.get(k as usize))
        else {
            continue;
        };
        compared += 1;
        let posed = PosedModel::new(model, pose, shape);
        for (k, &(m, j)) in pairs.iter().enumerate() {
            if let Some(p) = &row[m] {
                let d = (axes.world(p, markers.scale) - posed.joint_position(j)).norm();
                per_joint[k].push(d * 1e3);
            }
        }
        if let Some(d) = detections {
            let positions: BTreeMap<usize, Point3<f64>> = pairs
                .iter()
                .filter_map(|&(m, j)| Some((j, axes.world(row[m].as_ref()?, markers.scale))))
                .collect();
            // Only the joints both define, so that the two figures count the same keypoints.
            let own = d.reprojection_of(index, &|j| {
                positions.contains_key(&j).then(|| posed.joint_position(j))
            });
            let other = d.reprojection_of(index, &|j| positions.get(&j).copied());
            for (which, list) in [own, other].into_iter().enumerate() {
                for (j, e) in list {
                    let s = &mut px.entry(j).or_default()[which];
                    s.0 += e;
                    s.1 += 1;
                }
            }
        }
    }
    if compared == 0 {
        return Err(mismatch(format!(
            "no row of the file is a frame of the result (rows from frame {}, {} rows)",
            markers.first_frame,
            markers.rows.len()
        )));
    }
    let all: Vec<f64> = per_joint.iter().flatten().copied().collect();
    let pooled = |which: usize| {
        let (sum, n) = px
            .values()
            .fold((0.0, 0), |a, s| (a.0 + s[which].0, a.1 + s[which].1));
        (n > 0).then(|| (sum / n as f64, n))
    };
    let joint_px = |j: usize, which: usize| {
        px.get(&j)
            .filter(|s| s[which].1 > 0)
            .map(|s| s[which].0 / s[which].1 as f64)
    };
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    Ok(ReferenceAgreement {
        reference: path.to_path_buf(),
        joint_map: map_name,
        frames: compared,
        mean_mm: mean(&all),
        max_mm: max(&all),
        joints: pairs
            .iter()
            .zip(&per_joint)
            .map(|(&(m, j), d)| JointAgreement {
                joint: model.skeleton().joints()[j].name.clone(),
                marker: markers.names[m].clone(),
                mean_mm: mean(d),
                max_mm: max(d),
                model_px: joint_px(j, 0),
                reference_px: joint_px(j, 1),
            })
            .collect(),
        model_px: pooled(0),
        reference_px: pooled(1),
    })
}
