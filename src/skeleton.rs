//! The kinematic skeleton: a tree of joints with rotational degrees of freedom, and its
//! forward kinematics (docs/method.md §1).
//!
//! Frames: every joint carries a rigid frame, `world_from_joint`, built top-down as
//!
//! ```text
//! world_from_joint = world_from_parent · T(L_parent · offset) · R_rest · R_a1(θ1) · R_a2(θ2) · R_a3(θ3)
//! ```
//!
//! where `offset` is the rest offset in the parent's frame, `L_parent` scales it as the
//! parent segment's shape scales its flesh (along the bone axis, the local **y** axis,
//! by its length; across it by its width, depth and profile: `crate::field`), `R_rest` is the joint's rest orientation and `a1 a2 a3` its DOF
//! axis sequence (e.g. `zxy`, which maps one-to-one onto BVH channels). The root joint's
//! position is the pose's root translation instead of an offset.
//!
//! The world axis of DOF *k* is the joint's axis after the preceding rotations of the
//! same joint, `ω_k = R_world_parent · R_rest · R_a1 … R_a(k−1) · e_ak`, through the joint
//! origin. Units: metres, radians.

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// The index of the bone axis in a segment frame: segments extend along local **y**.
pub const BONE_AXIS: usize = 1;

/// A rotation axis of a joint DOF, in the joint's frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Axis {
    X,
    Y,
    Z,
}

impl Axis {
    /// Parses one axis letter (`x`, `y`, `z`, either case).
    pub fn from_char(c: char) -> Option<Axis> {
        match c.to_ascii_lowercase() {
            'x' => Some(Axis::X),
            'y' => Some(Axis::Y),
            'z' => Some(Axis::Z),
            _ => None,
        }
    }

    /// The lower-case letter of the axis.
    pub fn letter(self) -> char {
        match self {
            Axis::X => 'x',
            Axis::Y => 'y',
            Axis::Z => 'z',
        }
    }

    /// The unit vector of the axis.
    pub fn unit(self) -> Vector3<f64> {
        match self {
            Axis::X => Vector3::x(),
            Axis::Y => Vector3::y(),
            Axis::Z => Vector3::z(),
        }
    }

    /// The rotation by `angle` radians about this axis.
    pub fn rotation(self, angle: f64) -> Rotation3<f64> {
        Rotation3::from_axis_angle(&nalgebra::Unit::new_unchecked(self.unit()), angle)
    }
}

/// One rotational degree of freedom of a joint. Angles in radians.
#[derive(Debug, Clone, PartialEq)]
pub struct Dof {
    /// `<joint>.<axis>`, e.g. `l_knee.x`; the name used in pose files and presets.
    pub name: String,
    pub axis: Axis,
    /// Lower joint limit, radians (−∞ when unbounded).
    pub lower: f64,
    /// Upper joint limit, radians (+∞ when unbounded).
    pub upper: f64,
}

/// A joint of the skeleton; its frame is the frame of the body segment of the same index.
#[derive(Debug, Clone)]
pub struct Joint {
    pub name: String,
    /// Parent joint index; `None` for the root. Parents always precede children.
    pub parent: Option<usize>,
    /// Rest offset of the joint origin in the parent's frame, metres (for the root: the
    /// rest position of the root in the world).
    pub offset: Vector3<f64>,
    /// Rest orientation of the joint frame relative to the parent frame.
    pub rest_rotation: Rotation3<f64>,
    /// Rotational DOFs, applied in order (intrinsic Euler sequence).
    pub dofs: Vec<Dof>,
    /// Index of this joint's first DOF in the pose's angle vector.
    pub first_angle: usize,
}

/// A tree of joints in topological order (every parent before its children).
#[derive(Debug, Clone)]
pub struct Skeleton {
    joints: Vec<Joint>,
    n_angles: usize,
    /// For each joint, the chain of joints from the root down to it (inclusive).
    chains: Vec<Vec<usize>>,
}

/// World frames of every joint for one pose and shape: the result of forward kinematics.
#[derive(Debug, Clone)]
pub struct PosedSkeleton {
    /// `world_from_joint` for each joint.
    pub world_from_joint: Vec<Isometry3<f64>>,
    /// World axis ω_k of every angle k (same indexing as the pose's angle vector).
    pub dof_axes: Vec<Vector3<f64>>,
    /// World point q_k the axis of angle k passes through (its joint's origin).
    pub dof_pivots: Vec<Point3<f64>>,
}

impl Skeleton {
    /// Builds a skeleton from joints already in topological order with `first_angle`
    /// assigned consecutively. The model loader guarantees both; this checks them.
    pub(crate) fn new(joints: Vec<Joint>) -> Skeleton {
        let mut chains: Vec<Vec<usize>> = Vec::with_capacity(joints.len());
        let mut n_angles = 0;
        for (j, joint) in joints.iter().enumerate() {
            debug_assert_eq!(joint.first_angle, n_angles);
            n_angles += joint.dofs.len();
            let mut chain = match joint.parent {
                Some(p) => {
                    debug_assert!(p < j, "parents precede children");
                    chains[p].clone()
                }
                None => Vec::new(),
            };
            chain.push(j);
            chains.push(chain);
        }
        Skeleton {
            joints,
            n_angles,
            chains,
        }
    }

    /// The same skeleton with the root's rest frame and rest position turned by `turn`
    /// (a fixed change of world frame).
    pub(crate) fn with_root_turned(&self, turn: &Rotation3<f64>) -> Skeleton {
        let mut s = self.clone();
        s.joints[0].rest_rotation = turn * s.joints[0].rest_rotation;
        s.joints[0].offset = turn * s.joints[0].offset;
        s
    }

    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    /// Number of rotational DOFs (length of a pose's angle vector).
    pub fn n_angles(&self) -> usize {
        self.n_angles
    }

    /// Joint index by name.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// The joints from the root down to `joint`, inclusive.
    pub fn chain(&self, joint: usize) -> &[usize] {
        &self.chains[joint]
    }

    /// Iterates over all DOFs with their angle index.
    pub fn dofs(&self) -> impl Iterator<Item = (usize, &Dof)> {
        self.joints.iter().flat_map(|j| {
            j.dofs
                .iter()
                .enumerate()
                .map(move |(k, d)| (j.first_angle + k, d))
        })
    }

    /// Forward kinematics. `root_translation` is the root joint's world position (m),
    /// `angles` the DOF angles (rad) and `offsets[j]` joint `j`'s offset in its parent's
    /// frame after the parent segment's shape (m; the root's is unused): the rest offset
    /// scaled as the parent's flesh is (`crate::field`).
    pub fn pose(
        &self,
        root_translation: &Vector3<f64>,
        angles: &[f64],
        offsets: &[Vector3<f64>],
    ) -> PosedSkeleton {
        let mut world_from_joint: Vec<Isometry3<f64>> = Vec::with_capacity(self.joints.len());
        let mut dof_axes = vec![Vector3::zeros(); self.n_angles];
        let mut dof_pivots = vec![Point3::origin(); self.n_angles];
        for (j, joint) in self.joints.iter().enumerate() {
            let (origin, mut rotation) = match joint.parent {
                Some(p) => {
                    let parent = &world_from_joint[p];
                    (
                        parent.transform_point(&Point3::from(offsets[j])),
                        parent.rotation
                            * UnitQuaternion::from_rotation_matrix(&joint.rest_rotation),
                    )
                }
                None => (
                    Point3::from(*root_translation),
                    UnitQuaternion::from_rotation_matrix(&joint.rest_rotation),
                ),
            };
            for (k, dof) in joint.dofs.iter().enumerate() {
                let index = joint.first_angle + k;
                dof_axes[index] = rotation * dof.axis.unit();
                dof_pivots[index] = origin;
                rotation *= UnitQuaternion::from_rotation_matrix(&dof.axis.rotation(angles[index]));
            }
            world_from_joint.push(Isometry3::from_parts(
                Translation3::from(origin.coords),
                rotation,
            ));
        }
        PosedSkeleton {
            world_from_joint,
            dof_axes,
            dof_pivots,
        }
    }
}

/// Rotation from rest-orientation angles as written in model files: degrees about the
/// parent's fixed x, then y, then z axes (`R = Rz · Ry · Rx`).
pub fn rest_rotation_from_degrees(xyz: [f64; 3]) -> Rotation3<f64> {
    let [x, y, z] = xyz.map(f64::to_radians);
    Axis::Z.rotation(z) * Axis::Y.rotation(y) * Axis::X.rotation(x)
}

/// The angles `(θ1, θ2, θ3)` with `r = R_a1(θ1) · R_a2(θ2) · R_a3(θ3)` for three distinct
/// axes (a Tait–Bryan sequence such as a root joint's `yxz`); `θ2` in `[−π/2, π/2]`.
/// `None` when the axes are not distinct.
pub fn euler_angles(axes: [Axis; 3], r: &Rotation3<f64>) -> Option<[f64; 3]> {
    let index = |a: Axis| match a {
        Axis::X => 0,
        Axis::Y => 1,
        Axis::Z => 2,
    };
    let (i, j, k) = (index(axes[0]), index(axes[1]), index(axes[2]));
    if i == j || j == k || i == k {
        return None;
    }
    // +1 for an even permutation of (x, y, z), −1 for an odd one.
    let sign = if (j + 3 - i) % 3 == 1 { 1.0 } else { -1.0 };
    let m = r.matrix();
    let t2 = (sign * m[(i, k)]).clamp(-1.0, 1.0).asin();
    let t1 = (-sign * m[(j, k)]).atan2(m[(k, k)]);
    let t3 = (-sign * m[(i, j)]).atan2(m[(i, i)]);
    Some([t1, t2, t3])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_angles_invert_every_sequence() {
        let all = [Axis::X, Axis::Y, Axis::Z];
        let angles = [0.7, -0.4, 2.1];
        for a in all {
            for b in all {
                for c in all {
                    let axes = [a, b, c];
                    let r = a.rotation(angles[0]) * b.rotation(angles[1]) * c.rotation(angles[2]);
                    match euler_angles(axes, &r) {
                        None => assert!(a == b || b == c || a == c),
                        Some(t) => {
                            let back = a.rotation(t[0]) * b.rotation(t[1]) * c.rotation(t[2]);
                            assert!((back.matrix() - r.matrix()).amax() < 1e-12, "{axes:?}");
                            for (x, y) in t.iter().zip(angles) {
                                assert!((x - y).abs() < 1e-12, "{axes:?} {t:?}");
                            }
                        }
                    }
                }
            }
        }
    }
}
