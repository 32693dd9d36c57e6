//! Pose files (JSON): one frame's root position, joint angles and shape, by name.
//!
//! ```json
//! {
//!   "model": "human",
//!   "translation_m": [0.0, 0.95, 0.0],
//!   "angles_deg": { "l_knee.x": 30.0, "pelvis.y": 90.0 },
//!   "shape": { "thigh.length": 1.05 }
//! }
//! ```
//!
//! Angles are in degrees in the file (radians inside); omitted angles are 0 and omitted
//! shape coefficients 1. Names are those of the model's [`crate::pose::ParamLayout`];
//! an unknown name, a non-finite value or a file written for another model is an error
//! naming the file. Written files list every parameter in layout order.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::{IoError, write_atomic};
use crate::model::Model;
use crate::pose::{Pose, Shape, TRANSLATION_LEN};

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseFile {
    model: String,
    /// The world's up axis the pose is expressed in (`y` when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    up: Option<String>,
    translation_m: [f64; 3],
    #[serde(default)]
    angles_deg: BTreeMap<String, f64>,
    #[serde(default)]
    shape: BTreeMap<String, f64>,
}

/// Reads a pose file for `model`.
pub fn read_pose(path: &Path, model: &Model) -> Result<(Pose, Shape), IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::os(path, e))?;
    parse_pose(&text, model).map_err(|m| IoError::format(path, m))
}

/// The world's up axis a pose file states (`y` when it states none).
pub fn read_pose_up(path: &Path) -> Result<crate::skeleton::Axis, IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::os(path, e))?;
    parse_pose_up(&text).map_err(|m| IoError::format(path, m))
}

/// The world's up axis pose-file text states (`y` when it states none); the error is a
/// message without the file name.
pub fn parse_pose_up(text: &str) -> Result<crate::skeleton::Axis, String> {
    let file: PoseFile = serde_json::from_str(text).map_err(|e| format!("not a pose file: {e}"))?;
    match file.up.as_deref().unwrap_or("y") {
        "y" => Ok(crate::skeleton::Axis::Y),
        "z" => Ok(crate::skeleton::Axis::Z),
        other => Err(format!(
            "\"up\": \"{other}\": the world's up axis must be \"y\" or \"z\""
        )),
    }
}

/// Parses pose-file text for `model`; the error is a message without the file name.
pub fn parse_pose(text: &str, model: &Model) -> Result<(Pose, Shape), String> {
    let file: PoseFile = serde_json::from_str(text).map_err(|e| format!("not a pose file: {e}"))?;
    if file.model != model.name {
        return Err(format!(
            "pose written for model `{}`, not for `{}`",
            file.model, model.name
        ));
    }
    let up = file.up.as_deref().unwrap_or("y");
    if up != "y" && up != "z" {
        return Err(format!(
            "\"up\": \"{up}\": the world's up axis must be \"y\" or \"z\""
        ));
    }
    if up != model.up().letter().to_string() {
        return Err(format!(
            "pose written for a {up}-up world, but the model is {}-up (pass --up {up})",
            model.up().letter()
        ));
    }
    let pose = pose_from_names(model, file.translation_m, &file.angles_deg)?;
    let shape = shape_from_names(model, &file.shape)?;
    Ok((pose, shape))
}

/// A pose of `model` from a root position (m) and angles by name (degrees; omitted
/// angles 0). The error names the offending entry.
pub fn pose_from_names(
    model: &Model,
    translation_m: [f64; 3],
    angles_deg: &BTreeMap<String, f64>,
) -> Result<Pose, String> {
    if translation_m.iter().any(|v| !v.is_finite()) {
        return Err("translation_m is not finite".into());
    }
    let layout = model.layout();
    let mut pose = Pose {
        translation: Vector3::from(translation_m),
        angles: vec![0.0; layout.n_angles()],
    };
    for (name, value) in angles_deg {
        let i = layout
            .index_of(name)
            .filter(|&i| layout.is_angle(i))
            .ok_or_else(|| format!("`{name}` is not an angle of model `{}`", model.name))?;
        if !value.is_finite() {
            return Err(format!("angle `{name}` is not finite"));
        }
        pose.angles[i - TRANSLATION_LEN] = value.to_radians();
    }
    Ok(pose)
}

/// A shape of `model` from coefficients by name (omitted ones 1).
pub fn shape_from_names(
    model: &Model,
    coefficients: &BTreeMap<String, f64>,
) -> Result<Shape, String> {
    let layout = model.layout();
    let mut shape = Shape::neutral(layout);
    for (name, value) in coefficients {
        let i = layout
            .index_of(name)
            .filter(|&i| i >= layout.pose_len())
            .ok_or_else(|| {
                format!(
                    "`{name}` is not a shape coefficient of model `{}`",
                    model.name
                )
            })?;
        if !(value.is_finite() && *value > 0.0) {
            return Err(format!(
                "shape coefficient `{name}` = {value} is not a positive number"
            ));
        }
        shape.coefficients[i - layout.pose_len()] = *value;
    }
    Ok(shape)
}

/// The angles of `pose` by name, degrees, in layout order of names.
pub fn angles_by_name(model: &Model, pose: &Pose) -> BTreeMap<String, f64> {
    let layout = model.layout();
    pose.angles
        .iter()
        .enumerate()
        .map(|(k, a)| (layout.names()[layout.angle(k)].clone(), a.to_degrees()))
        .collect()
}

/// `shape` as text: `pelvis.length 1.020, pelvis.width 0.970, …`.
pub fn describe_shape(model: &Model, shape: &Shape) -> String {
    shape_by_name(model, shape)
        .iter()
        .map(|(n, c)| format!("{n} {c:.3}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The coefficients of `shape` by name.
pub fn shape_by_name(model: &Model, shape: &Shape) -> BTreeMap<String, f64> {
    let layout = model.layout();
    shape
        .coefficients
        .iter()
        .enumerate()
        .map(|(k, c)| (layout.names()[layout.pose_len() + k].clone(), *c))
        .collect()
}

/// Pose-file text for `model`.
pub fn pose_to_json(model: &Model, pose: &Pose, shape: &Shape) -> String {
    let file = PoseFile {
        model: model.name.clone(),
        up: (model.up() != crate::skeleton::Axis::Y).then(|| model.up().letter().to_string()),
        translation_m: pose.translation.into(),
        angles_deg: angles_by_name(model, pose),
        shape: shape_by_name(model, shape),
    };
    serde_json::to_string_pretty(&file).unwrap_or_default()
}

/// Writes a pose file atomically.
pub fn write_pose(path: &Path, model: &Model, pose: &Pose, shape: &Shape) -> Result<(), IoError> {
    let text = pose_to_json(model, pose, shape);
    write_atomic(path, |out| out.write_all(text.as_bytes()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let model = Model::human();
        let mut pose = model.rest_pose();
        pose.angles[5] = 0.3;
        let mut shape = model.neutral_shape();
        shape.coefficients[2] = 1.1;
        let text = pose_to_json(&model, &pose, &shape);
        let (p, s) = parse_pose(&text, &model).unwrap();
        assert!((p.angles[5] - 0.3).abs() < 1e-12);
        assert_eq!(s, shape);
        let quad = Model::quadruped();
        assert!(
            parse_pose(&text, &quad)
                .unwrap_err()
                .contains("model `human`")
        );
        let bad = text.replace("\"l_shin.x\"", "\"l_elbow.q\"");
        assert!(parse_pose(&bad, &model).unwrap_err().contains("l_elbow.q"));
        assert!(parse_pose("{", &model).is_err());
    }
}
