//! 2-D keypoints: where a joint of the model was seen in an image (a person's click, a
//! detector's keypoint). Each gives two residuals, the joint's reprojection minus the
//! seen pixel along the image's u and v (pixels), with the derivative
//! `∂π(p_j)/∂Θ = ∂π/∂X · ∂p_j/∂Θ` (the camera's projection Jacobian, distortion
//! included, times the joint-position derivatives of
//! [`PosedModel::joint_position_with_jacobian`]). Unlike 3-D targets triangulated from
//! the same pixels, they do not pretend to know depth a narrow-baseline rig cannot
//! measure: depth comes from the points and silhouettes.

use nalgebra::{Point2, Vector3};

use super::{Linearized, ObservationError, ObservationSet, Scratch, Target};
use crate::camera::Camera;
use crate::field::PosedModel;
use crate::model::Model;

/// One joint seen at one pixel of one camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Keypoint {
    /// Index into the set's cameras.
    pub camera: usize,
    /// Joint (= segment) index in the model.
    pub joint: usize,
    /// Pixel (column, row; OpenCV convention), in the distorted image.
    pub pixel: Point2<f64>,
    /// Relative confidence, ≥ 0.
    pub weight: f64,
}

/// Keypoints of one frame (kind `keypoints`).
#[derive(Debug, Clone)]
pub struct Keypoints {
    cameras: Vec<Camera>,
    keypoints: Vec<Keypoint>,
    lambda: f64,
}

impl Keypoints {
    /// Checks joints, cameras and values.
    pub fn new(
        cameras: Vec<Camera>,
        keypoints: Vec<Keypoint>,
        model: &Model,
        source_name: &str,
    ) -> Result<Keypoints, ObservationError> {
        if keypoints.is_empty() {
            return Err(ObservationError::NoJoints {
                source_name: source_name.into(),
            });
        }
        for k in &keypoints {
            if k.camera >= cameras.len() {
                return Err(ObservationError::UnknownCamera {
                    source_name: source_name.into(),
                    camera: k.camera,
                    count: cameras.len(),
                });
            }
            let values = k.pixel.iter().copied().chain([k.weight]);
            super::check_joint(model, k.joint, values, source_name)?;
        }
        Ok(Keypoints {
            cameras,
            keypoints,
            lambda: 1.0,
        })
    }

    /// Sets `λ_keypoints` of Eq. 6.
    pub fn with_lambda(mut self, lambda: f64) -> Result<Keypoints, ObservationError> {
        self.lambda = super::checked_lambda(lambda, "keypoints")?;
        Ok(self)
    }

    pub fn keypoints(&self) -> &[Keypoint] {
        &self.keypoints
    }

    /// Root-mean-square reprojection error (pixels) of the keypoints at `posed`.
    pub fn rms_px(&self, posed: &PosedModel) -> f64 {
        let n = self.keypoints.len().max(1) as f64;
        let sq: f64 = (0..self.len()).map(|i| self.value(posed, i).powi(2)).sum();
        (sq / n).sqrt()
    }
}

/// Pixels of reprojection error that count as a field residual of 1.
const KEYPOINT_SCALE_PX: f64 = 40.0;

/// Reprojection residuals larger than this (pixels) are capped: a joint behind a camera
/// or far off gives a bounded residual instead of an infinite one.
const MAX_RESIDUAL_PX: f64 = 1e4;

impl ObservationSet for Keypoints {
    fn kind(&self) -> &str {
        "keypoints"
    }
    fn len(&self) -> usize {
        2 * self.keypoints.len()
    }
    fn lambda(&self) -> f64 {
        self.lambda
    }
    fn target(&self) -> Target {
        Target::Residual
    }
    fn weight(&self, i: usize) -> f64 {
        self.keypoints[i / 2].weight
    }
    /// A click or detection off by 40 px counts as a field residual of 1 (a robust
    /// stage's σ = 0.5 is then 20 px).
    fn residual_scale(&self) -> f64 {
        KEYPOINT_SCALE_PX
    }
    fn value(&self, posed: &PosedModel, i: usize) -> f64 {
        let k = &self.keypoints[i / 2];
        let p = posed.joint_position(k.joint);
        match self.cameras[k.camera].project(&p) {
            Some(px) => (px[i % 2] - k.pixel[i % 2]).clamp(-MAX_RESIDUAL_PX, MAX_RESIDUAL_PX),
            None => MAX_RESIDUAL_PX,
        }
    }
    fn linearize<'s>(
        &self,
        posed: &PosedModel,
        i: usize,
        scratch: &'s mut Scratch,
    ) -> Linearized<'s> {
        let k = &self.keypoints[i / 2];
        let axis = i % 2;
        let mut jacobian: Vec<Vector3<f64>> = Vec::new();
        let p = posed.joint_position_with_jacobian(k.joint, &mut jacobian);
        scratch.columns.clear();
        scratch.derivatives.clear();
        let Some(projection) = self.cameras[k.camera].project_with_jacobian(&p) else {
            return Linearized {
                value: MAX_RESIDUAL_PX,
                columns: &scratch.columns,
                derivatives: &scratch.derivatives,
            };
        };
        scratch
            .columns
            .extend_from_slice(posed.segment_columns(k.joint));
        let row = projection.jacobian.row(axis);
        scratch
            .derivatives
            .extend(jacobian.iter().map(|d| (row * d)[0]));
        Linearized {
            value: projection.pixel[axis] - k.pixel[axis],
            columns: &scratch.columns,
            derivatives: &scratch.derivatives,
        }
    }
    fn skin_distance(&self, posed: &PosedModel, i: usize) -> f64 {
        self.value(posed, i).abs()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::check_observation_set;
    use crate::synthetic::{random_pose, ring_cameras};
    use rand::{SeedableRng, rngs::StdRng};

    #[test]
    fn keypoint_jacobian_matches_finite_differences() {
        let model = Model::human();
        let mut rng = StdRng::seed_from_u64(9);
        let cameras = ring_cameras(3, 3.0, 0.3, nalgebra::Point3::new(0.0, 0.95, 0.0)).unwrap();
        let truth = random_pose(&model, &mut rng, 0.6, 0.1);
        let mut params = truth.to_params(&model.neutral_shape());
        let n = model.layout().pose_len();
        for c in &mut params[n..] {
            *c = 1.1;
        }
        let keypoints: Vec<Keypoint> = (0..model.segments().len())
            .flat_map(|j| {
                (0..3).map(move |c| Keypoint {
                    camera: c,
                    joint: j,
                    pixel: Point2::new(200.0 + j as f64, 300.0 - c as f64),
                    weight: 1.0,
                })
            })
            .collect();
        let set = Keypoints::new(cameras, keypoints, &model, "test").unwrap();
        let rows: Vec<usize> = (0..set.len()).collect();
        let (check, value_error) = check_observation_set(&set, &model, &params, &rows, 1e-6);
        assert!(value_error < 1e-9, "{value_error}");
        assert!(check.max_relative_error < 1e-6, "{check:?}");
    }
}
