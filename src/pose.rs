//! Pose and shape of a model as flat vectors with a named layout.
//!
//! One frame's parameter vector Θ is laid out as
//!
//! ```text
//! [ t_x t_y t_z | θ_0 … θ_{n−1} | c_0 c_1 … ]
//!   root (m)      joint angles     shape coefficients, group by group
//!                 (rad)            (unitless, 1 = as in the model file)
//! ```
//!
//! Angle `k` is the `k`-th DOF of the skeleton in joint order. Each shape group owns the
//! coefficients its model file declares ([`ShapeKind`]: always a length and a width;
//! optionally a depth and a proximal and distal profile), in the order of
//! [`ShapeKind::ALL`]; [`ParamLayout::shape_index`] finds one.

use nalgebra::Vector3;

/// What a shape coefficient scales, in its segment's frame (bone along local y, the
/// subject's left along x, front along z; docs/method.md §1, the shape map).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ShapeKind {
    /// `ℓ`: along the bone (metaballs and child offsets along y).
    Length,
    /// `w`: across the bone, left–right (x); front–back too when the group has no
    /// [`ShapeKind::Depth`].
    Width,
    /// `d`: across the bone, front–back (z).
    Depth,
    /// `p₀`: the cross-section's scale at the segment's proximal end relative to its
    /// middle (the profile `τ`).
    Proximal,
    /// `p₁`: the same at the distal end.
    Distal,
}

impl ShapeKind {
    /// Every kind, in the order a group's coefficients are laid out.
    pub const ALL: [ShapeKind; 5] = [
        ShapeKind::Length,
        ShapeKind::Width,
        ShapeKind::Depth,
        ShapeKind::Proximal,
        ShapeKind::Distal,
    ];

    /// The name used in parameter names (`thigh.depth`) and model files.
    pub fn name(self) -> &'static str {
        match self {
            ShapeKind::Length => "length",
            ShapeKind::Width => "width",
            ShapeKind::Depth => "depth",
            ShapeKind::Proximal => "proximal",
            ShapeKind::Distal => "distal",
        }
    }

    /// The kind of a name written in a model file.
    pub fn from_name(name: &str) -> Option<ShapeKind> {
        ShapeKind::ALL.into_iter().find(|k| k.name() == name)
    }

    /// Whether the coefficient scales the body's size (length, width, depth), as
    /// opposed to its profile (proximal, distal), which a change of overall size
    /// leaves at 1.
    pub fn is_size(self) -> bool {
        matches!(
            self,
            ShapeKind::Length | ShapeKind::Width | ShapeKind::Depth
        )
    }

    fn slot(self) -> usize {
        self as usize
    }
}

/// One shape coefficient: its group, what it scales, its bounds and its prior.
#[derive(Debug, Clone, PartialEq)]
pub struct ShapeCoefficient {
    /// Index of the shape group (`Model::shape_groups`).
    pub group: usize,
    pub kind: ShapeKind,
    /// Box constraint, unitless (1 = as in the model file).
    pub lower: f64,
    pub upper: f64,
    /// Standard deviation of the coefficient among the bodies the model describes
    /// (unitless): how far the data must pull it from its reference before it moves.
    pub prior_sd: f64,
}

/// Names and bounds of every parameter of one frame.
#[derive(Debug, Clone)]
pub struct ParamLayout {
    names: Vec<String>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    n_angles: usize,
    shape: Vec<ShapeCoefficient>,
    /// Per group, the index (in `shape`) of each kind's coefficient.
    group_slots: Vec<[Option<usize>; 5]>,
}

/// Number of root-translation parameters at the start of every frame's vector (metres);
/// the joint angles follow.
pub const TRANSLATION_LEN: usize = 3;

/// The bounds of a shape coefficient a model file does not bound (files without
/// `[shape.<group>]` tables): a segment between a fifth and five times its size.
pub const SHAPE_MIN: f64 = 0.2;
/// See [`SHAPE_MIN`].
pub const SHAPE_MAX: f64 = 5.0;
/// The prior standard deviation of a coefficient a model file gives none.
pub const DEFAULT_PRIOR_SD: f64 = 0.15;

impl ParamLayout {
    /// The layout of a skeleton's `dofs` (name, lower, upper) and the shape groups
    /// (name, their coefficients); every group must have a length and a width (the
    /// model loader checks).
    pub(crate) fn new(
        root_name: &str,
        dofs: &[(String, f64, f64)],
        groups: &[(String, Vec<ShapeCoefficient>)],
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
        let mut shape = Vec::new();
        let mut group_slots = Vec::with_capacity(groups.len());
        for (g, (group, coefficients)) in groups.iter().enumerate() {
            let mut slots = [None; 5];
            let mut sorted = coefficients.clone();
            sorted.sort_by_key(|c| c.kind);
            for c in sorted {
                slots[c.kind.slot()] = Some(shape.len());
                names.push(format!("{group}.{}", c.kind.name()));
                lower.push(c.lower);
                upper.push(c.upper);
                shape.push(ShapeCoefficient { group: g, ..c });
            }
            group_slots.push(slots);
        }
        ParamLayout {
            names,
            lower,
            upper,
            n_angles: dofs.len(),
            shape,
            group_slots,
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

    /// Number of shape coefficients.
    pub fn shape_len(&self) -> usize {
        self.shape.len()
    }

    /// The shape coefficients, in layout order (coefficient `k` is parameter
    /// `pose_len() + k`).
    pub fn shape_coefficients(&self) -> &[ShapeCoefficient] {
        &self.shape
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

    /// Index (in the one-frame layout) of shape group `g`'s coefficient of `kind`, when
    /// the group has one.
    pub fn shape_index(&self, g: usize, kind: ShapeKind) -> Option<usize> {
        self.group_slots[g][kind.slot()].map(|k| self.pose_len() + k)
    }

    /// Index of the length coefficient of shape group `g` (every group has one).
    pub fn length(&self, g: usize) -> usize {
        self.shape_index(g, ShapeKind::Length)
            .unwrap_or_else(|| unreachable!("the model loader gives every group a length"))
    }

    /// Index of the width coefficient of shape group `g` (every group has one).
    pub fn width(&self, g: usize) -> usize {
        self.shape_index(g, ShapeKind::Width)
            .unwrap_or_else(|| unreachable!("the model loader gives every group a width"))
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

/// The shape coefficients of every group, in the order of
/// [`ParamLayout::shape_coefficients`] (1 = as in the model file).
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

    /// The model's own proportions at `factor` times its size: every length, width and
    /// depth at `factor`, the profiles at 1.
    pub fn uniform(layout: &ParamLayout, factor: f64) -> Shape {
        Shape {
            coefficients: layout
                .shape_coefficients()
                .iter()
                .map(|c| if c.kind.is_size() { factor } else { 1.0 })
                .collect(),
        }
    }

    /// This shape with every coefficient inside its bounds.
    pub fn clamped(mut self, layout: &ParamLayout) -> Shape {
        for (c, k) in self
            .coefficients
            .iter_mut()
            .zip(layout.shape_coefficients())
        {
            *c = c.clamp(k.lower, k.upper);
        }
        self
    }

    /// This shape with every size coefficient (length, width, depth) times `factor`.
    pub fn scaled(mut self, layout: &ParamLayout, factor: f64) -> Shape {
        for (c, k) in self
            .coefficients
            .iter_mut()
            .zip(layout.shape_coefficients())
        {
            if k.kind.is_size() {
                *c *= factor;
            }
        }
        self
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
