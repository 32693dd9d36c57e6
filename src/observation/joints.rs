//! Joint targets: where some of the model's joints were seen in 3-D (triangulated from
//! clicks or detections in several views, paper §5 "initialization"). Each target gives
//! three residuals, the joint's world position minus the target along x, y and z
//! (metres), with the joint-position derivatives of [`PosedModel::joint_position_with_jacobian`].
//! They enter the same estimator and the same Eq. 6 normalisation as points and
//! silhouettes.

use nalgebra::{Point3, Vector3};

use super::{Linearized, ObservationError, ObservationSet, Scratch, Target};
use crate::field::PosedModel;
use crate::model::Model;

/// One joint seen at a world position (metres).
#[derive(Debug, Clone, PartialEq)]
pub struct JointTarget {
    /// Joint (= segment) index in the model.
    pub joint: usize,
    pub position: Point3<f64>,
    /// Relative confidence, ≥ 0 (1 for a click).
    pub weight: f64,
}

/// Joint targets of one frame (kind `joints`).
#[derive(Debug, Clone)]
pub struct JointTargets {
    targets: Vec<JointTarget>,
    lambda: f64,
}

impl JointTargets {
    /// Checks that every joint exists in `model` and every target is finite.
    pub fn new(
        targets: Vec<JointTarget>,
        model: &Model,
        source_name: &str,
    ) -> Result<JointTargets, ObservationError> {
        if targets.is_empty() {
            return Err(ObservationError::NoJoints {
                source_name: source_name.into(),
            });
        }
        for t in &targets {
            let values = t.position.iter().copied().chain([t.weight]);
            super::check_joint(model, t.joint, values, source_name)?;
        }
        Ok(JointTargets {
            targets,
            lambda: 1.0,
        })
    }

    /// Sets `λ_joints` of Eq. 6.
    pub fn with_lambda(mut self, lambda: f64) -> Result<JointTargets, ObservationError> {
        self.lambda = super::checked_lambda(lambda, "joints")?;
        Ok(self)
    }

    pub fn targets(&self) -> &[JointTarget] {
        &self.targets
    }
}

impl ObservationSet for JointTargets {
    fn kind(&self) -> &str {
        "joints"
    }
    fn len(&self) -> usize {
        3 * self.targets.len()
    }
    fn lambda(&self) -> f64 {
        self.lambda
    }
    fn target(&self) -> Target {
        Target::Residual
    }
    fn weight(&self, i: usize) -> f64 {
        self.targets[i / 3].weight
    }
    /// A joint 10 cm off counts as a field residual of 1 (a robust stage's σ = 0.5 is
    /// then 5 cm).
    fn residual_scale(&self) -> f64 {
        0.1
    }
    fn value(&self, posed: &PosedModel, i: usize) -> f64 {
        let t = &self.targets[i / 3];
        posed.joint_position(t.joint)[i % 3] - t.position[i % 3]
    }
    fn linearize<'s>(
        &self,
        posed: &PosedModel,
        i: usize,
        scratch: &'s mut Scratch,
    ) -> Linearized<'s> {
        let t = &self.targets[i / 3];
        let axis = i % 3;
        let mut jacobian: Vec<Vector3<f64>> = Vec::new();
        let p = posed.joint_position_with_jacobian(t.joint, &mut jacobian);
        scratch.columns.clear();
        scratch
            .columns
            .extend_from_slice(posed.segment_columns(t.joint));
        scratch.derivatives.clear();
        scratch.derivatives.extend(jacobian.iter().map(|d| d[axis]));
        Linearized {
            value: p[axis] - t.position[axis],
            columns: &scratch.columns,
            derivatives: &scratch.derivatives,
        }
    }
    fn skin_distance(&self, posed: &PosedModel, i: usize) -> f64 {
        let t = &self.targets[i / 3];
        (posed.joint_position(t.joint) - t.position).norm()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::{FitOptions, fit_pose};
    use crate::synthetic::{perturb_pose, random_pose};
    use rand::{SeedableRng, rngs::StdRng};

    #[test]
    fn joint_targets_pull_the_pose_onto_them() {
        let model = Model::human();
        let mut rng = StdRng::seed_from_u64(2);
        let truth = random_pose(&model, &mut rng, 0.5, 0.0);
        let shape = model.neutral_shape();
        let posed = PosedModel::new(&model, &truth, &shape);
        let targets: Vec<JointTarget> = (0..model.segments().len())
            .map(|j| JointTarget {
                joint: j,
                position: posed.joint_position(j),
                weight: 1.0,
            })
            .collect();
        let set = JointTargets::new(targets, &model, "test").unwrap();
        let start = perturb_pose(&model, &truth, &mut rng, 0.2, 0.05);
        let (pose, result) = fit_pose(
            &model,
            &[&set],
            &start,
            &shape,
            None,
            &FitOptions::field_only(),
        );
        assert!(result.failure.is_none(), "{:?}", result.failure);
        let fitted = PosedModel::new(&model, &pose, &shape);
        for j in 0..model.segments().len() {
            let e = (fitted.joint_position(j) - posed.joint_position(j)).norm();
            assert!(e < 1e-4, "joint {j}: {e} m");
        }
    }

    #[test]
    fn bad_targets_are_refused() {
        let model = Model::human();
        let t = |joint: usize, x: f64| JointTarget {
            joint,
            position: Point3::new(x, 0.0, 0.0),
            weight: 1.0,
        };
        let e = JointTargets::new(vec![], &model, "init.json").unwrap_err();
        assert!(e.to_string().contains("init.json"), "{e}");
        let e = JointTargets::new(vec![t(500, 0.0)], &model, "init.json").unwrap_err();
        assert!(e.to_string().contains("500"), "{e}");
        let neck = model.skeleton().joint_index("neck").unwrap();
        let e = JointTargets::new(vec![t(neck, f64::NAN)], &model, "init.json").unwrap_err();
        assert!(e.to_string().contains("neck"), "{e}");
    }
}
