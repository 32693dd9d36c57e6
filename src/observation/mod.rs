//! Observations: measurements that say where the skin `F = L` must be (docs/method.md §3,
//! paper §4).
//!
//! An observation set is one *type* of measurement (stereo 3-D points, silhouette rays,
//! …). Each observation reports, at a posed model, a field value and its sparse
//! derivative with respect to the model's parameters; the estimator ([`crate::fit`])
//! turns them into residuals, weights each type by Eq. 6 and solves. New types plug in
//! by implementing [`ObservationSet`]; the solver does not change.

mod inside;
mod joints;
mod keypoints;
mod rays;
mod sight;

use nalgebra::Point3;

pub use inside::{INSIDE_MARGIN_PX, MaskInclusion, SignedDistance, SkinSamples};
pub use joints::{JointTarget, JointTargets};
pub use keypoints::{Keypoint, Keypoints};
pub use rays::{Ray, RayPeak, RaySet};
pub use sight::SightLines;

use crate::field::PosedModel;

/// What an observation asks of the field at its point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// `F = L`: the point lies on the skin (3-D points, silhouette rays).
    Level,
    /// `F ≤ L`: the point lies outside the body (background rays); no residual otherwise.
    AtMostLevel,
    /// The observation's value is already its residual (metres, e.g. a joint's distance
    /// to where it was seen along one axis); the field residuals' transformations do not
    /// apply to it.
    Residual,
    /// The value is a residual (as [`Target::Residual`]) that only counts where it is
    /// positive, a one-sided constraint (a skin point at most on a mask's outline). Its
    /// derivative is given everywhere, so that Eq. 6 weighs the type by its whole
    /// potential, not by the few observations violated at the start of a solve.
    AtMostZero,
}

/// Reusable buffers of [`ObservationSet::linearize`].
#[derive(Debug, Default)]
pub struct Scratch {
    pub columns: Vec<usize>,
    pub derivatives: Vec<f64>,
}

/// One observation linearised at a posed model: the field value and its derivatives at
/// the parameters `columns` (indices of the model's layout, unique; empty when the
/// observation misses every segment).
#[derive(Debug)]
pub struct Linearized<'a> {
    pub value: f64,
    pub columns: &'a [usize],
    pub derivatives: &'a [f64],
}

/// A set of observations of one type.
pub trait ObservationSet: Sync {
    /// The type's name, e.g. `points` (reports and per-type weights).
    fn kind(&self) -> &str;
    /// Number of observations.
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The user weight `λ_type ∈ (0, 1]` of Eq. 6.
    fn lambda(&self) -> f64;
    /// What the observations ask of the field.
    fn target(&self) -> Target {
        Target::Level
    }
    /// Per-observation weight (default 1).
    fn weight(&self, _i: usize) -> f64 {
        1.0
    }
    /// How large a residual of this type is, relative to a field residual `F − L` of
    /// 1 (default 1): a robust loss's scale, given for field residuals, is multiplied by
    /// it, so that a stage's loss means the same for pixels or metres.
    fn residual_scale(&self) -> f64 {
        1.0
    }
    /// The field at observation `i` (0 where the observation misses every segment).
    fn value(&self, posed: &PosedModel, i: usize) -> f64;
    /// The field and its sparse derivative at observation `i`, in `scratch`.
    fn linearize<'s>(
        &self,
        posed: &PosedModel,
        i: usize,
        scratch: &'s mut Scratch,
    ) -> Linearized<'s>;
    /// Approximate distance (m) from observation `i` to the skin, `|F − L| / ‖∇ₓF‖`
    /// (∞ where the field is flat); used to judge whether a fit succeeded.
    fn skin_distance(&self, posed: &PosedModel, i: usize) -> f64;
}

/// Why observations could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ObservationError {
    #[error("{source_name}: the point cloud is empty")]
    Empty { source_name: String },
    #[error("{source_name}: none of the {count} points is finite")]
    NoFinitePoints { source_name: String, count: usize },
    #[error("{source_name}: no rays")]
    NoRays { source_name: String },
    #[error("{source_name}: λ = {lambda} is not in (0, 1]")]
    BadLambda { source_name: String, lambda: f64 },
    #[error("{source_name}: no joint targets")]
    NoJoints { source_name: String },
    #[error("{source_name}: joint index {joint} is not in the model ({count} joints)")]
    UnknownJoint {
        source_name: String,
        joint: usize,
        count: usize,
    },
    #[error("{source_name}: the target of joint `{joint}` is not finite")]
    NonFiniteJoint { source_name: String, joint: String },
    #[error("{source_name}: camera index {camera} is not among the {count} cameras")]
    UnknownCamera {
        source_name: String,
        camera: usize,
        count: usize,
    },
}

/// `lambda` when it is a valid Eq. 6 user weight, in (0, 1].
fn checked_lambda(lambda: f64, kind: &str) -> Result<f64, ObservationError> {
    if lambda > 0.0 && lambda <= 1.0 {
        Ok(lambda)
    } else {
        Err(ObservationError::BadLambda {
            source_name: kind.into(),
            lambda,
        })
    }
}

/// Checks that joint `joint` of a set named `source_name` exists in `model` and that
/// the observation's `values` are finite.
fn check_joint(
    model: &crate::model::Model,
    joint: usize,
    values: impl IntoIterator<Item = f64>,
    source_name: &str,
) -> Result<(), ObservationError> {
    let joints = model.skeleton().joints();
    let Some(j) = joints.get(joint) else {
        return Err(ObservationError::UnknownJoint {
            source_name: source_name.into(),
            joint,
            count: joints.len(),
        });
    };
    if values.into_iter().all(f64::is_finite) {
        Ok(())
    } else {
        Err(ObservationError::NonFiniteJoint {
            source_name: source_name.into(),
            joint: j.name.clone(),
        })
    }
}

/// The observation sets of one frame, by type: what a capture frame, a scan or a
/// synthetic frame contributes to a fit.
#[derive(Debug, Clone, Default)]
pub struct FrameObservations {
    /// 3-D points on the skin (stereo, a depth sensor, a visual hull's surface).
    pub points: Option<PointCloud>,
    /// Silhouette rays, one set per view.
    pub silhouettes: Vec<RaySet>,
    /// Lines of sight through background pixels (near the silhouettes, or where a
    /// predicted model stands outside them), which must miss the body
    /// ([`RaySet::background`]), one set per view.
    pub background: Vec<RaySet>,
    /// Lines of sight to the points, which the body must not block.
    pub free_space: Option<SightLines>,
    /// The skin inside every view's mask (a silhouette term of its own, on with
    /// masks).
    pub inside: Option<MaskInclusion>,
    /// 3-D joint positions (e.g. triangulated detections from a wide-baseline rig).
    pub joints: Option<JointTargets>,
    /// 2-D joint positions in the views (an initialization's clicks).
    pub keypoints: Option<Keypoints>,
}

impl FrameObservations {
    /// The positions of the 3-D points; empty when there are none.
    pub fn point_positions(&self) -> &[Point3<f64>] {
        self.points.as_ref().map_or(&[], |p| p.points())
    }

    /// Every set, as the estimator takes them.
    pub fn sets(&self) -> Vec<&dyn ObservationSet> {
        self.collect(true)
    }

    /// The sets without the silhouette terms (contour and background rays, the skin
    /// inside the masks).
    pub fn without_silhouettes(&self) -> Vec<&dyn ObservationSet> {
        self.collect(false)
    }

    fn collect(&self, silhouettes: bool) -> Vec<&dyn ObservationSet> {
        let mut v: Vec<&dyn ObservationSet> = Vec::new();
        if let Some(p) = &self.points {
            v.push(p);
        }
        if silhouettes {
            v.extend(self.silhouettes.iter().map(|s| s as &dyn ObservationSet));
            v.extend(self.background.iter().map(|s| s as &dyn ObservationSet));
            if let Some(i) = &self.inside {
                v.push(i);
            }
        }
        if let Some(f) = &self.free_space {
            v.push(f);
        }
        if let Some(j) = &self.joints {
            v.push(j);
        }
        if let Some(k) = &self.keypoints {
            v.push(k);
        }
        v
    }

    /// Number of silhouette rays over every view.
    pub fn ray_count(&self) -> usize {
        self.silhouettes.iter().map(|s| s.rays().len()).sum()
    }

    /// Number of 3-D points.
    pub fn point_count(&self) -> usize {
        self.points.as_ref().map_or(0, |p| p.points().len())
    }
}

/// 3-D points (stereo, depth sensors) that should lie on the skin: residual
/// `F_{s*}(x) − L` with `s*` re-chosen at every evaluation (Eq. 5). World frame, metres.
#[derive(Debug, Clone)]
pub struct PointCloud {
    points: Vec<Point3<f64>>,
    weights: Option<Vec<f64>>,
    lambda: f64,
    /// Points dropped at construction because a coordinate was not finite.
    pub dropped: usize,
}

impl PointCloud {
    /// Builds a point set from `points`, dropping non-finite ones. `source_name` (a file
    /// name, usually) names the cloud in errors.
    pub fn new(
        points: Vec<Point3<f64>>,
        source_name: &str,
    ) -> Result<PointCloud, ObservationError> {
        if points.is_empty() {
            return Err(ObservationError::Empty {
                source_name: source_name.into(),
            });
        }
        let count = points.len();
        let points: Vec<Point3<f64>> = points
            .into_iter()
            .filter(|p| p.iter().all(|c| c.is_finite()))
            .collect();
        if points.is_empty() {
            return Err(ObservationError::NoFinitePoints {
                source_name: source_name.into(),
                count,
            });
        }
        Ok(PointCloud {
            dropped: count - points.len(),
            points,
            weights: None,
            lambda: 1.0,
        })
    }

    /// Sets `λ_points` of Eq. 6.
    pub fn with_lambda(mut self, lambda: f64) -> Result<PointCloud, ObservationError> {
        self.lambda = checked_lambda(lambda, "points")?;
        Ok(self)
    }

    /// Sets per-point weights (same length as the points, non-negative).
    pub fn with_weights(mut self, weights: Vec<f64>) -> PointCloud {
        assert_eq!(weights.len(), self.points.len());
        self.weights = Some(weights);
        self
    }

    pub fn points(&self) -> &[Point3<f64>] {
        &self.points
    }
}

impl ObservationSet for PointCloud {
    fn kind(&self) -> &str {
        "points"
    }
    fn len(&self) -> usize {
        self.points.len()
    }
    fn lambda(&self) -> f64 {
        self.lambda
    }
    fn weight(&self, i: usize) -> f64 {
        self.weights.as_ref().map_or(1.0, |w| w[i])
    }
    fn value(&self, posed: &PosedModel, i: usize) -> f64 {
        posed.field(&self.points[i]).value
    }
    fn linearize<'s>(
        &self,
        posed: &PosedModel,
        i: usize,
        scratch: &'s mut Scratch,
    ) -> Linearized<'s> {
        let sample = posed.sparse_jacobian_row(&self.points[i], &mut scratch.derivatives);
        scratch.columns.clear();
        if let Some(s) = sample.segment {
            scratch.columns.extend_from_slice(posed.segment_columns(s));
        }
        let value = sample.value;
        Linearized {
            value,
            columns: &scratch.columns,
            derivatives: &scratch.derivatives,
        }
    }
    fn skin_distance(&self, posed: &PosedModel, i: usize) -> f64 {
        let (sample, g) = posed.field_with_gradient(&self.points[i]);
        let n = g.norm();
        if n > 1e-12 {
            sample.residual().abs() / n
        } else {
            f64::INFINITY
        }
    }
}
