//! The articulated soft object: a skeleton, the metaballs each segment carries, the
//! shape coefficients that scale segments, and named presets of free parameters
//! (docs/method.md §1).
//!
//! A model is immutable data loaded from a file ([`Model::from_toml_file`]); a pose and a
//! shape are flat vectors with the named layout of [`crate::pose::ParamLayout`], passed
//! into evaluation ([`crate::field::PosedModel`]).

mod file;

use std::collections::BTreeMap;
use std::ops::Range;

use nalgebra::Vector3;

pub use file::{MeasureLevel, ModelError, ModelErrorKind};

use crate::pose::{ParamLayout, Pose, Shape};
use crate::primitive::Metaball;
use crate::skeleton::{Axis, Skeleton};

/// A body segment: the rigid frame of one joint (same index) and the metaballs on it.
/// Only metaballs of one segment blend with each other (paper Eq. 2).
#[derive(Debug, Clone)]
pub struct Segment {
    pub name: String,
    /// Index of the shape group whose length and width coefficients scale this segment;
    /// left and right limbs share a group.
    pub shape_group: usize,
    /// The segment's metaballs, as a range of [`Model::primitives`].
    pub primitives: Range<usize>,
    /// Axis-aligned box, in the segment's unscaled frame (`z`, the model file's), holding
    /// every metaball's cutoff ellipsoid; empty segments have `min > max`.
    pub bound_min: Vector3<f64>,
    pub bound_max: Vector3<f64>,
    /// Where the segment's profile (`proximal`, `distal` coefficients) is anchored: the
    /// bone-axis coordinates (m, unscaled frame) of its metaball centres nearest to and
    /// farthest from the joint, `(proximal, distal)`; `None` when they lie within 1 mm of
    /// each other (a profile needs an extent along the bone).
    pub axial_span: Option<(f64, f64)>,
}

/// An articulated soft object model. Units: metres and radians.
#[derive(Debug, Clone)]
pub struct Model {
    pub name: String,
    pub description: String,
    skeleton: Skeleton,
    segments: Vec<Segment>,
    primitives: Vec<Metaball>,
    shape_groups: Vec<String>,
    presets: BTreeMap<String, Vec<usize>>,
    /// Named poses: (angle index, radians) pairs over the rest pose.
    poses: BTreeMap<String, Vec<(usize, f64)>>,
    layout: ParamLayout,
    up: Axis,
    /// SHA-256 (hex) of the model file's text.
    source_sha256: String,
    /// Body measurement levels (`[[measure]]`), see [`Model::measure_levels`].
    measure_levels: Vec<MeasureLevel>,
}

/// The human model shipped with softcap (`models/human.toml`).
pub const HUMAN_TOML: &str = include_str!("../../models/human.toml");
/// The quadruped model shipped with softcap (`models/quadruped.toml`).
pub const QUADRUPED_TOML: &str = include_str!("../../models/quadruped.toml");

impl Model {
    /// The built-in human body model.
    pub fn human() -> Model {
        Model::from_toml_str(HUMAN_TOML, "models/human.toml")
            .unwrap_or_else(|e| unreachable!("the shipped human model is valid: {e}"))
    }

    /// The built-in quadruped model.
    pub fn quadruped() -> Model {
        Model::from_toml_str(QUADRUPED_TOML, "models/quadruped.toml")
            .unwrap_or_else(|e| unreachable!("the shipped quadruped model is valid: {e}"))
    }

    pub fn skeleton(&self) -> &Skeleton {
        &self.skeleton
    }

    /// One segment per joint, same index.
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    pub fn primitives(&self) -> &[Metaball] {
        &self.primitives
    }

    /// Shape group names; the coefficients of group `g` are the
    /// [`crate::pose::ShapeCoefficient`]s of the layout with `group == g`.
    pub fn shape_groups(&self) -> &[String] {
        &self.shape_groups
    }

    /// The parameter layout of one frame's state (root translation, angles, shape).
    pub fn layout(&self) -> &ParamLayout {
        &self.layout
    }

    /// Names of the presets defined by the model file.
    pub fn preset_names(&self) -> impl Iterator<Item = &str> {
        self.presets.keys().map(String::as_str)
    }

    /// The parameter indices (in [`Model::layout`]) a preset frees, sorted.
    pub fn preset(&self, name: &str) -> Option<&[usize]> {
        self.presets.get(name).map(Vec::as_slice)
    }

    /// Names of the poses defined by the model file (`[poses.<name>]`).
    pub fn pose_names(&self) -> impl Iterator<Item = &str> {
        self.poses.keys().map(String::as_str)
    }

    /// A pose defined by the model file: the rest pose with the file's angles, clamped
    /// into the limits. Automatic initialization starts from each of them.
    pub fn named_pose(&self, name: &str) -> Option<Pose> {
        let angles = self.poses.get(name)?;
        let mut pose = self.rest_pose();
        for &(k, a) in angles {
            pose.angles[k] = a;
        }
        pose.clamp_to_limits(&self.layout);
        Some(pose)
    }

    /// The rest pose: the root at its rest position, every angle zero (clamped into its
    /// limits).
    pub fn rest_pose(&self) -> Pose {
        let mut pose = Pose {
            translation: self.skeleton.joints()[0].offset,
            angles: vec![0.0; self.skeleton.n_angles()],
        };
        pose.clamp_to_limits(&self.layout);
        pose
    }

    /// The neutral shape: every coefficient 1.
    pub fn neutral_shape(&self) -> Shape {
        Shape::neutral(&self.layout)
    }

    /// SHA-256 (hex) of the text of the model file this model was read from: a result
    /// records it, so it can be matched to its model.
    pub fn source_sha256(&self) -> &str {
        &self.source_sha256
    }

    /// The world axis the model's up (its file's +y) is turned onto: `Y` as loaded.
    pub fn up(&self) -> Axis {
        self.up
    }

    /// This model in a world whose up axis is `up` (`Y` or `Z`): the root's rest frame
    /// (and rest position) is turned so that the model's +y maps onto the world's `up`
    /// and its front (+z) onto world −y for a z-up world, as in the capture layouts of
    /// docs/method.md §6. Joint angles keep their meaning relative to the body.
    pub fn with_up(&self, up: Axis) -> Model {
        let mut m = self.clone();
        let turn = match up {
            Axis::Z => Axis::X.rotation(std::f64::consts::FRAC_PI_2),
            _ => nalgebra::Rotation3::identity(),
        };
        m.skeleton = self.skeleton.with_root_turned(&turn);
        m.up = up;
        m
    }

    /// `pose` turned by `angle` radians about the world's up axis through `centre` (a
    /// rigid turn of the whole body: joint angles unchanged, the root's rotation and
    /// position turned). `None` when the root does not carry three distinct rotational
    /// DOFs, which a turn needs.
    pub fn turn_about_up(&self, pose: &Pose, angle: f64, centre: &Vector3<f64>) -> Option<Pose> {
        let root = &self.skeleton.joints()[0];
        let axes: [Axis; 3] = match root.dofs.as_slice() {
            [a, b, c] => [a.axis, b.axis, c.axis],
            _ => return None,
        };
        let k = root.first_angle;
        let current = axes[0].rotation(pose.angles[k])
            * axes[1].rotation(pose.angles[k + 1])
            * axes[2].rotation(pose.angles[k + 2]);
        let turn = self.up.rotation(angle);
        let rest = root.rest_rotation;
        let turned = rest.inverse() * turn * rest * current;
        let t = crate::skeleton::euler_angles(axes, &turned)?;
        let mut out = pose.clone();
        out.angles[k..k + 3].copy_from_slice(&t);
        out.translation = centre + turn * (pose.translation - centre);
        Some(out)
    }

    /// Segment index by name.
    pub fn segment_index(&self, name: &str) -> Option<usize> {
        self.segments.iter().position(|s| s.name == name)
    }
}

#[cfg(test)]
mod tests;
