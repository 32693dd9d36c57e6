//! Pose and shape of a model as flat vectors with a named layout.
//!
//! One frame's parameter vector Θ is laid out as
//!
//! ```text
//! [ t_x t_y t_z | θ_0 … θ_{n−1} | ℓ_0 w_0 ℓ_1 w_1 … ]
//!   root (m)      joint angles     length and width coefficient of each shape group
//!                 (rad)            (unitless, 1 = as in the model file)
//! ```
//!
//! Angle `k` is the `k`-th DOF of the skeleton in joint order; shape group `g` owns the
//! coefficients at `pose_len + 2g` (length) and `pose_len + 2g + 1` (width).

use nalgebra::Vector3;

/// Names and bounds of every parameter of one frame.
#[derive(Debug, Clone)]
pub struct ParamLayout {
    names: Vec<String>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    n_angles: usize,
    n_shape: usize,
}

/// Number of root-translation parameters at the start of every frame's vector (metres);
/// the joint angles follow.
pub const TRANSLATION_LEN: usize = 3;

/// Lower bound of a shape coefficient: a segment never shrinks below a fifth of its size.
pub const SHAPE_MIN: f64 = 0.2;
/// Upper bound of a shape coefficient.
pub const SHAPE_MAX: f64 = 5.0;

impl ParamLayout {
    pub(crate) fn new(
        root_name: &str,
        dofs: &[(String, f64, f64)],
        shape_groups: &[String],
    ) -> ParamLayout {
        let mut names: Vec<String> = ["tx", "ty", "tz"]
            .iter()
            .map(|t| format!("{root_name}.{t}"))
            .collect();
        let mut lower = vec![f64::NEG_INFINITY; TRANSLATION_LEN];
        let mut upper = vec![f64::INFINITY; TRANSLATION_LEN];
        for (name, lo, hi) in dofs {
            names.push(name.clone());
            lower.push(*lo);
            upper.push(*hi);
        }
        for g in shape_groups {
            for what in ["length", "width"] {
                names.push(format!("{g}.{what}"));
                lower.push(SHAPE_MIN);
                upper.push(SHAPE_MAX);
            }
        }
        ParamLayout {
            names,
            lower,
            upper,
            n_angles: dofs.len(),
            n_shape: 2 * shape_groups.len(),
        }
    }

    /// Total number of parameters of one frame (pose + shape).
    pub fn len(&self) -> usize {
        self.names.len()
    }

    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    /// Number of pose parameters (3 + number of angles); shape follows.
    pub fn pose_len(&self) -> usize {
        TRANSLATION_LEN + self.n_angles
    }

    pub fn n_angles(&self) -> usize {
        self.n_angles
    }

    /// Number of shape coefficients (two per shape group).
    pub fn shape_len(&self) -> usize {
        self.n_shape
    }

    /// Parameter names: `<root>.tx`, DOF names like `l_knee.x`, `<group>.length`.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// Box constraints (joint limits, shape bounds) per parameter, radians or unitless.
    pub fn lower(&self) -> &[f64] {
        &self.lower
    }

    pub fn upper(&self) -> &[f64] {
        &self.upper
    }

    /// Index of angle `k`.
    pub fn angle(&self, k: usize) -> usize {
        TRANSLATION_LEN + k
    }

    /// Index of the length coefficient of shape group `g`.
    pub fn length(&self, g: usize) -> usize {
        self.pose_len() + 2 * g
    }

    /// Index of the width coefficient of shape group `g`.
    pub fn width(&self, g: usize) -> usize {
        self.pose_len() + 2 * g + 1
    }

    /// Whether parameter `i` is an angle (radians).
    pub fn is_angle(&self, i: usize) -> bool {
        (TRANSLATION_LEN..self.pose_len()).contains(&i)
    }
}

/// Root position (m, world) and joint angles (rad) of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    pub translation: Vector3<f64>,
    pub angles: Vec<f64>,
}

/// Length and width coefficients of every shape group (1 = as in the model file).
#[derive(Debug, Clone, PartialEq)]
pub struct Shape {
    pub coefficients: Vec<f64>,
}

impl Shape {
    /// The model's own shape: every coefficient 1.
    pub fn neutral(layout: &ParamLayout) -> Shape {
        Shape {
            coefficients: vec![1.0; layout.shape_len()],
        }
    }
}

impl Pose {
    /// Writes this pose and `shape` into a flat parameter vector.
    pub fn to_params(&self, shape: &Shape) -> Vec<f64> {
        let mut v =
            Vec::with_capacity(TRANSLATION_LEN + self.angles.len() + shape.coefficients.len());
        v.extend(self.translation.iter());
        v.extend(&self.angles);
        v.extend(&shape.coefficients);
        v
    }

    /// Splits a flat parameter vector of `layout` into pose and shape.
    pub fn from_params(layout: &ParamLayout, params: &[f64]) -> (Pose, Shape) {
        let n = layout.pose_len();
        (
            Pose {
                translation: Vector3::new(params[0], params[1], params[2]),
                angles: params[TRANSLATION_LEN..n].to_vec(),
            },
            Shape {
                coefficients: params[n..n + layout.shape_len()].to_vec(),
            },
        )
    }

    /// Clamps every angle into its joint limits.
    pub fn clamp_to_limits(&mut self, layout: &ParamLayout) {
        for (k, a) in self.angles.iter_mut().enumerate() {
            let i = layout.angle(k);
            *a = a.clamp(layout.lower()[i], layout.upper()[i]);
        }
    }
}
