//! The motion the exporters write: the fitted shape once and one pose per frame, with
//! the frame rate. Built from a [`Reconstruction`] (what `softcap capture` exports) or
//! from a `result.json` read back, so a library user and the command line write the
//! same files.
//!
//! Poses are in the capture's world frame (metres, radians; the model's `up` axis is the
//! world's); each exporter states the units and axes it converts to.

use crate::field::PosedModel;
use crate::model::Model;
use crate::pipeline::Reconstruction;
use crate::pose::{Pose, Shape};
use std::path::Path;

use nalgebra::{Isometry3, Point3};

/// Shape and per-frame poses of one model at a frame rate.
#[derive(Debug, Clone)]
pub struct Motion {
    pub shape: Shape,
    /// Frame names (the capture's, e.g. `000012`) and poses, in capture order.
    pub frames: Vec<(String, Pose)>,
    /// Frames per second of the capture.
    pub fps: f64,
}

impl Motion {
    /// The motion of `reconstruction` at `fps` frames per second.
    pub fn of(reconstruction: &Reconstruction, fps: f64) -> Motion {
        Motion {
            shape: reconstruction.shape.clone(),
            frames: reconstruction
                .frames
                .iter()
                .map(|f| (f.name.clone(), f.pose.clone()))
                .collect(),
            fps,
        }
    }

    /// World frame of every joint (`world_from_joint`, metres) in frame `k`.
    pub fn joint_frames(&self, model: &Model, k: usize) -> Vec<Isometry3<f64>> {
        PosedModel::new(model, &self.frames[k].1, &self.shape)
            .skeleton()
            .world_from_joint
            .clone()
    }

    /// World position of every joint (metres) in frame `k`.
    pub fn joint_positions(&self, model: &Model, k: usize) -> Vec<Point3<f64>> {
        self.joint_frames(model, k)
            .iter()
            .map(|iso| Point3::from(iso.translation.vector))
            .collect()
    }
}

/// The turn from the capture's world into the y-up, right-handed frame that animation
/// and biomechanics tools expect: a z-up world's (x, y, z) becomes (x, z, −y) (the
/// body's front, world −y, becomes +z); a y-up world is unchanged.
pub fn y_up_from_world(up: crate::skeleton::Axis) -> nalgebra::Rotation3<f64> {
    match up {
        crate::skeleton::Axis::Z => crate::skeleton::Axis::X.rotation(-std::f64::consts::FRAC_PI_2),
        _ => nalgebra::Rotation3::identity(),
    }
}

/// Checks what the exporters need of a motion: at least one frame, a finite positive
/// frame rate, shape and poses of `model`'s layout, finite values throughout.
pub fn check_motion(path: &Path, model: &Model, motion: &Motion) -> Result<(), super::IoError> {
    let layout = model.layout();
    if motion.frames.is_empty() {
        return Err(super::IoError::format(path, "the motion has no frames"));
    }
    if !(motion.fps.is_finite() && motion.fps > 0.0) {
        return Err(super::IoError::format(
            path,
            format!(
                "the frame rate must be a positive number, not {}",
                motion.fps
            ),
        ));
    }
    let coefficients = &motion.shape.coefficients;
    if coefficients.len() != layout.shape_len() || !coefficients.iter().all(|c| c.is_finite()) {
        return Err(super::IoError::format(
            path,
            format!(
                "the shape has {} coefficients (all finite expected), model `{}` has {}",
                coefficients.len(),
                model.name,
                layout.shape_len()
            ),
        ));
    }
    for (name, pose) in &motion.frames {
        let finite = pose
            .translation
            .iter()
            .chain(&pose.angles)
            .all(|v| v.is_finite());
        if pose.angles.len() != layout.n_angles() || !finite {
            return Err(super::IoError::format(
                path,
                format!(
                    "frame `{name}`: {} angles (all finite expected), model `{}` has {}",
                    pose.angles.len(),
                    model.name,
                    layout.n_angles()
                ),
            ));
        }
    }
    Ok(())
}

/// World frames of every joint of `motion` in frame `k`, turned into the y-up world
/// (metres).
pub fn y_up_joint_frames(model: &Model, motion: &Motion, k: usize) -> Vec<Isometry3<f64>> {
    let turn = Isometry3::from_parts(
        nalgebra::Translation3::identity(),
        nalgebra::UnitQuaternion::from_rotation_matrix(&y_up_from_world(model.up())),
    );
    motion
        .joint_frames(model, k)
        .iter()
        .map(|f| turn * f)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::Axis;
    use nalgebra::Vector3;

    #[test]
    fn z_up_worlds_turn_onto_y_up() {
        let r = y_up_from_world(Axis::Z);
        let p = r * Vector3::new(1.0, 2.0, 3.0);
        assert!((p - Vector3::new(1.0, 3.0, -2.0)).norm() < 1e-12, "{p}");
        assert_eq!(y_up_from_world(Axis::Y), nalgebra::Rotation3::identity());
    }
}
