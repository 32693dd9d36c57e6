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
