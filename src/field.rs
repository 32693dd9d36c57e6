//! The field of a posed model and its analytic derivatives (docs/method.md §1–2, paper
//! Eqs. 1–5).
//!
//! For segment `s` with world pose `(R_s, p_s)`, length `ℓ`, width `w`, depth `d` and
//! profile `τ` (the segment's *shape map*, docs/method.md §1):
//!
//! ```text
//! y      = R_sᵀ (x − p_s)                         world point in the segment frame   (S_Θ)
//! v      = y_y / ℓ                                 bone coordinate, shape undone
//! z      = (y_x / (w τ(v)), v, y_z / (d τ(v)))     the model file's frame             (Q_Θ)
//! F_s(x) = Σ_{i ∈ s} exp(−2 ‖A_i z − b_i‖²)                                           (Eq. 2–4)
//! F(x)   = max_s F_s(x), s* = argmax                                                  (Eq. 5)
//! ```
//!
//! `τ` is 1 for a group without profile coefficients, else the quadratic through
//! `(0, p₀)`, `(½, 1)`, `(1, p₁)` in the fraction `σ = (v − a)/(b − a)` between the
//! segment's proximal and distal metaball centres `a`, `b` (constant beyond them); a
//! group without a depth has `d = w`. A child joint's offset `o` (model file) sits at
//! `y = (o_x w τ(o_y), o_y ℓ, o_z d τ(o_y))` in its parent's frame: the skeleton follows
//! the flesh (wider hips carry the thighs apart).
//!
//! Derivatives, with `G = ∇_z F_s`, `q = G_x z_x + G_z z_z` and the local gradient
//! `∇_y F_s = (G_x/(wτ), G_y/ℓ − q τ'/(τℓ), G_z/(dτ))`, `g = ∇ₓF_s = R_s ∇_y F_s`:
//!
//! * root translation: `∂F/∂t = −g`;
//! * rotational DOF `k` (world axis `ω_k` through `q_k`) of any joint on the chain from
//!   the root to `s`: `∂F/∂θ_k = −g · (ω_k × (x − q_k))`;
//! * the segment's own coefficients: `∂F/∂ℓ = −z_y (∇_y F_s)_y`, `∂F/∂w = −G_x z_x / w`,
//!   `∂F/∂d = −G_z z_z / d` (without a depth, `w` takes both terms), `∂F/∂p_k = −q B_k / τ`
//!   with `B_k = ∂τ/∂p_k`;
//! * a coefficient `c` of an ancestor `a` whose child `c'` lies on the chain: the subtree
//!   translates by `R_a ∂y_{c'}/∂c` per unit, so `∂F/∂c = −g · R_a ∂y_{c'}/∂c`.
//!
//! Derivatives of tied parameters (left/right limbs) add up. Every segment is bounded by
//! the box holding its metaballs' cutoff ellipsoids mapped through its shape, and by a
//! world sphere around it; points outside never evaluate the segment. The per-point cost
//! is one ∇ₓF over the candidate segments' metaballs plus one cross/dot product per
//! ancestor DOF and offset term.

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;

use crate::model::Model;
use crate::pose::{Pose, Shape, ShapeKind};
use crate::primitive::LEVEL;
use crate::skeleton::PosedSkeleton;

/// The value of `F = max_s F_s` at a point and the segment `s*` that attains it
/// (`None` when no segment's bound contains the point: `F = 0`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldSample {
    pub value: f64,
    pub segment: Option<usize>,
}

impl FieldSample {
    /// No segment near: `F = 0`.
    pub const OUTSIDE: FieldSample = FieldSample {
        value: 0.0,
        segment: None,
    };

    /// The point residual `F − L` of Eq. 5.
    pub fn residual(&self) -> f64 {
        self.value - LEVEL
    }
}

/// A rotational DOF on a segment's chain: slot in the segment's column list, world
/// axis, pivot.
#[derive(Debug, Clone, Copy)]
struct AngleTerm {
    slot: usize,
    axis: Vector3<f64>,
    pivot: Vector3<f64>,
}

/// A shape coefficient of an ancestor that moves a child joint on the chain: slot in the
/// segment's column list and the world translation of the subtree per unit coefficient.
#[derive(Debug, Clone, Copy)]
struct OffsetTerm {
    slot: usize,
    direction: Vector3<f64>,
}

/// The profile `τ` of a segment's cross-section along its bone (module docs).
#[derive(Debug, Clone, Copy)]
struct Profile {
    p0: f64,
    p1: f64,
    /// Bone coordinate of the proximal metaball centre, and `1 / (b − a)`.
    a: f64,
    inv_span: f64,
}

/// `τ` at a bone coordinate, its derivative `dτ/dv` and `B_k = ∂τ/∂p_k`.
#[derive(Debug, Clone, Copy)]
struct ProfileAt {
    tau: f64,
    dtau_dv: f64,
    basis: [f64; 2],
}

impl ProfileAt {
    const FLAT: ProfileAt = ProfileAt {
        tau: 1.0,
        dtau_dv: 0.0,
        basis: [0.0, 0.0],
    };
}

impl Profile {
    #[inline(always)]
    fn at(&self, v: f64) -> ProfileAt {
        let t = (v - self.a) * self.inv_span;
        if t <= 0.0 {
            return ProfileAt {
                tau: self.p0,
                dtau_dv: 0.0,
                basis: [1.0, 0.0],
            };
        }
        if t >= 1.0 {
            return ProfileAt {
                tau: self.p1,
                dtau_dv: 0.0,
                basis: [0.0, 1.0],
            };
        }
        // Lagrange basis on the nodes 0, ½, 1.
        let l0 = 2.0 * (t - 0.5) * (t - 1.0);
        let l1 = 4.0 * t * (1.0 - t);
        let l2 = 2.0 * t * (t - 0.5);
        let d = self.p0 * (4.0 * t - 3.0) + (4.0 - 8.0 * t) + self.p1 * (4.0 * t - 1.0);
        ProfileAt {
            tau: self.p0 * l0 + l1 + self.p1 * l2,
            dtau_dv: d * self.inv_span,
            basis: [l0, l2],
        }
    }

    /// The least and largest `τ` over bone coordinates between `v0` and `v1`.
    fn range(&self, v0: f64, v1: f64) -> (f64, f64) {
        let t0 = ((v0 - self.a) * self.inv_span).clamp(0.0, 1.0);
        let t1 = ((v1 - self.a) * self.inv_span).clamp(0.0, 1.0);
        let (lo, hi) = (t0.min(t1), t0.max(t1));
        let tau = |t: f64| self.at(self.a + t / self.inv_span).tau;
        let mut values = vec![tau(lo), tau(hi)];
        // τ(t) = A t² + B t + p₀.
        let a2 = 2.0 * self.p0 - 4.0 + 2.0 * self.p1;
        let b1 = -3.0 * self.p0 + 4.0 - self.p1;
        if a2 != 0.0 {
            let vertex = -b1 / (2.0 * a2);
            if vertex > lo && vertex < hi {
                values.push(tau(vertex));
            }
        }
        values
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            })
    }
}

#[derive(Debug, Clone)]
struct PosedSegment {
    /// `world_from_segment` rotation and origin.
    rotation: Matrix3<f64>,
    origin: Vector3<f64>,
    /// `(w, ℓ, d)` and its inverse.
    scale: Vector3<f64>,
    inv_scale: Vector3<f64>,
    profile: Option<Profile>,
    /// The least `τ` over the segment's bound.
    tau_min: f64,
    /// Bound in the (scaled) segment frame `y`.
    y_min: Vector3<f64>,
    y_max: Vector3<f64>,
    /// World bounding sphere.
    centre: Vector3<f64>,
    radius2: f64,
    empty: bool,
    /// The parameters `F_s` can depend on, as a range of `PosedModel::columns`; slots
    /// 0–2 are the root translation.
    columns: std::ops::Range<usize>,
    length_slot: usize,
    width_slot: usize,
    /// `None`: the depth is the width.
    depth_slot: Option<usize>,
    profile_slots: [Option<usize>; 2],
    angle_terms: std::ops::Range<usize>,
    offset_terms: std::ops::Range<usize>,
}

/// A model in one pose and shape: forward kinematics done, bounds placed, ready for
/// field and Jacobian queries. Cheap to build (microseconds); rebuild it whenever the
/// parameters change.
#[derive(Debug, Clone)]
pub struct PosedModel<'m> {
    model: &'m Model,
    skeleton: PosedSkeleton,
    segments: Vec<PosedSegment>,
    angle_terms: Vec<AngleTerm>,
    offset_terms: Vec<OffsetTerm>,
    columns: Vec<usize>,
    params: Vec<f64>,
}

/// The slot of `param` in a segment's column list, appending it when new (tied
/// parameters appear once).
fn slot_of(columns: &mut Vec<usize>, start: usize, param: usize) -> usize {
    match columns[start..].iter().position(|&c| c == param) {
        Some(k) => k,
        None => {
            columns.push(param);
            columns.len() - 1 - start
        }
    }
}

/// Per-segment evaluation result in the segment frame.
struct Local {
    value: f64,
    grad_z: Vector3<f64>,
    z: Vector3<f64>,
    profile: ProfileAt,
}

/// One segment's shape map before posing: its coefficients' values and indices.
struct SegmentShape {
    scale: Vector3<f64>,
    profile: Option<Profile>,
    depth: Option<usize>,
    profile_index: [Option<usize>; 2],
}

impl SegmentShape {
    fn of(model: &Model, s: usize, params: &[f64]) -> SegmentShape {
        let layout = model.layout();
        let seg = &model.segments()[s];
        let g = seg.shape_group;
        let w = params[layout.width(g)];
        let depth = layout.shape_index(g, ShapeKind::Depth);
        let d = depth.map_or(w, |i| params[i]);
        let profile_index = [
            layout.shape_index(g, ShapeKind::Proximal),
            layout.shape_index(g, ShapeKind::Distal),
        ];
        let profile = match (seg.axial_span, profile_index) {
            (Some((a, b)), [p0, p1]) if p0.is_some() || p1.is_some() => Some(Profile {
                p0: p0.map_or(1.0, |i| params[i]),
                p1: p1.map_or(1.0, |i| params[i]),
                a,
                inv_span: 1.0 / (b - a),
            }),
            _ => None,
        };
        SegmentShape {
            scale: Vector3::new(w, params[layout.length(g)], d),
            profile,
            depth,
            profile_index,
        }
    }

    fn profile_at(&self, v: f64) -> ProfileAt {
        self.profile.map_or(ProfileAt::FLAT, |p| p.at(v))
    }

    /// `y` of a point `z` of the model file's frame.
    fn y_of(&self, z: &Vector3<f64>) -> Vector3<f64> {
        let tau = self.profile_at(z.y).tau;
        Vector3::new(
            z.x * self.scale.x * tau,
            z.y * self.scale.y,
            z.z * self.scale.z * tau,
        )
    }

    /// The range of `τ` over bone coordinates `v0..v1` (1 without a profile).
    fn tau_range(&self, v0: f64, v1: f64) -> (f64, f64) {
        self.profile.map_or((1.0, 1.0), |p| p.range(v0, v1))
    }

    /// The `y` box holding every image of the `z` box `lo..hi`.
    fn y_box(&self, lo: &Vector3<f64>, hi: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let (t_lo, t_hi) = self.tau_range(lo.y, hi.y);
        let across = |k: usize| {
            let s = self.scale[k];
            let ends = [lo[k] * t_lo, lo[k] * t_hi, hi[k] * t_lo, hi[k] * t_hi];
            let min = ends.iter().copied().fold(f64::INFINITY, f64::min);
            let max = ends.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            (min * s, max * s)
        };
        let (x0, x1) = across(0);
        let (z0, z1) = across(2);
        (
            Vector3::new(x0, lo.y * self.scale.y, z0),
            Vector3::new(x1, hi.y * self.scale.y, z1),
        )
    }
}

impl<'m> PosedModel<'m> {
    /// Poses `model` at `pose` with `shape`.
    pub fn new(model: &'m Model, pose: &Pose, shape: &Shape) -> PosedModel<'m> {
        PosedModel::from_params(model, &pose.to_params(shape))
    }

    /// Poses `model` at a flat parameter vector of [`Model::layout`].
    pub fn from_params(model: &'m Model, params: &[f64]) -> PosedModel<'m> {
        let layout = model.layout();
        assert_eq!(
            params.len(),
            layout.len(),
            "parameter vector of the model's layout"
        );
        let skel = model.skeleton();
        let joints = skel.joints();
        let segs = model.segments();
        let shapes: Vec<SegmentShape> = (0..segs.len())
            .map(|s| SegmentShape::of(model, s, params))
            .collect();
        // Each joint's offset in its parent's scaled frame.
        let offsets: Vec<Vector3<f64>> = joints
            .iter()
            .map(|j| match j.parent {
                Some(p) => shapes[p].y_of(&j.offset),
                None => j.offset,
            })
            .collect();
        let posed = skel.pose(
            &Vector3::new(params[0], params[1], params[2]),
            &params[crate::pose::TRANSLATION_LEN..layout.pose_len()],
            &offsets,
        );
        let mut angle_terms = Vec::new();
        let mut offset_terms = Vec::new();
        let mut columns = Vec::new();
        let mut segments = Vec::with_capacity(segs.len());
        for (s, seg) in segs.iter().enumerate() {
            let iso = &posed.world_from_joint[s];
            let rotation = *iso.rotation.to_rotation_matrix().matrix();
            let origin = iso.translation.vector;
            let shape = &shapes[s];
            let empty = seg.primitives.is_empty();
            let (y_min, y_max) = if empty {
                (Vector3::zeros(), Vector3::zeros())
            } else {
                shape.y_box(&seg.bound_min, &seg.bound_max)
            };
            let tau_min = if empty {
                1.0
            } else {
                shape.tau_range(seg.bound_min.y, seg.bound_max.y).0
            };
            let centre_y = (y_min + y_max) * 0.5;
            let radius2 = ((y_max - y_min) * 0.5).norm_squared();
            let chain = skel.chain(s);
            let c0 = columns.len();
            columns.extend([0, 1, 2]);
            let a0 = angle_terms.len();
            for &j in chain {
                let joint = &joints[j];
                for k in 0..joint.dofs.len() {
                    let a = joint.first_angle + k;
                    angle_terms.push(AngleTerm {
                        slot: slot_of(&mut columns, c0, layout.angle(a)),
                        axis: posed.dof_axes[a],
                        pivot: posed.dof_pivots[a].coords,
                    });
                }
            }
            let o0 = offset_terms.len();
            for pair in chain.windows(2) {
                let (a, c) = (pair[0], pair[1]);
                let ra = posed.world_from_joint[a].rotation;
                for (param, local) in offset_derivatives(model, &shapes[a], a, &joints[c].offset) {
                    if local != Vector3::zeros() {
                        offset_terms.push(OffsetTerm {
                            slot: slot_of(&mut columns, c0, param),
                            direction: ra * local,
                        });
                    }
                }
            }
            let g = seg.shape_group;
            segments.push(PosedSegment {
                rotation,
                origin,
                scale: shape.scale,
                inv_scale: shape.scale.map(|v| 1.0 / v),
                profile: shape.profile,
                tau_min,
                y_min,
                y_max,
                centre: origin + rotation * centre_y,
                radius2,
                empty,
                length_slot: slot_of(&mut columns, c0, layout.length(g)),
                width_slot: slot_of(&mut columns, c0, layout.width(g)),
                depth_slot: shape.depth.map(|i| slot_of(&mut columns, c0, i)),
                profile_slots: shape.profile_index.map(|i| {
                    i.filter(|_| shape.profile.is_some())
                        .map(|i| slot_of(&mut columns, c0, i))
                }),
                columns: c0..columns.len(),
                angle_terms: a0..angle_terms.len(),
                offset_terms: o0..offset_terms.len(),
            });
        }
        PosedModel {
            model,
            skeleton: posed,
            segments,
            angle_terms,
            offset_terms,
            columns,
            params: params.to_vec(),
        }
    }

    pub fn model(&self) -> &'m Model {
        self.model
    }

    /// The flat parameter vector this model is posed at.
    pub fn params(&self) -> &[f64] {
        &self.params
    }

    /// Forward kinematics of the pose.
    pub fn skeleton(&self) -> &PosedSkeleton {
        &self.skeleton
    }

    /// `world_from_segment` of segment `s` as rotation and origin.
    pub fn segment_frame(&self, s: usize) -> (Matrix3<f64>, Vector3<f64>) {
        (self.segments[s].rotation, self.segments[s].origin)
    }

    /// Bound of segment `s` in its scaled frame `y` (min, max corners); `None` if empty.
    pub fn segment_bound(&self, s: usize) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let seg = &self.segments[s];
        (!seg.empty).then_some((seg.y_min, seg.y_max))
    }

    /// `y` of a world point in segment `s`'s frame, if inside the segment's bound.
    #[inline(always)]
    fn to_segment(&self, s: usize, x: &Vector3<f64>) -> Option<Vector3<f64>> {
        let seg = &self.segments[s];
        if seg.empty || (x - seg.centre).norm_squared() > seg.radius2 {
            return None;
        }
        let y = seg.rotation.tr_mul(&(x - seg.origin));
        let inside = (0..3).all(|k| y[k] >= seg.y_min[k] && y[k] <= seg.y_max[k]);
        inside.then_some(y)
    }

    /// `z` (the model file's frame) of a point `y` of segment `s`'s scaled frame, and the
    /// profile there.
    #[inline(always)]
    fn z_of(&self, s: usize, y: &Vector3<f64>) -> (Vector3<f64>, ProfileAt) {
        let seg = &self.segments[s];
        let v = y.y * seg.inv_scale.y;
        let at = seg.profile.map_or(ProfileAt::FLAT, |p| p.at(v));
        let inv_tau = 1.0 / at.tau;
        (
            Vector3::new(
                y.x * seg.inv_scale.x * inv_tau,
                v,
                y.z * seg.inv_scale.z * inv_tau,
            ),
            at,
        )
    }

    /// `F_s` at a point `y` of segment `s`'s (scaled) frame, ignoring bounds.
    pub fn segment_field_local(&self, s: usize, y: &Vector3<f64>) -> f64 {
        let z = self.z_of(s, y).0;
        self.model.primitives()[self.model.segments()[s].primitives.clone()]
            .iter()
            .map(|m| m.field(&z))
            .sum()
    }

    #[inline(always)]
    fn local_with_gradient(&self, s: usize, y: &Vector3<f64>) -> Local {
        let (z, profile) = self.z_of(s, y);
        let mut value = 0.0;
        let mut grad_z = Vector3::zeros();
        for m in &self.model.primitives()[self.model.segments()[s].primitives.clone()] {
            let (f, g) = m.field_with_gradient(&z);
            value += f;
            grad_z += g;
        }
        Local {
            value,
            grad_z,
            z,
            profile,
        }
    }

    /// `F_s(x)` for one segment at a world point (0 outside its bound).
    pub fn segment_field(&self, s: usize, x: &Point3<f64>) -> f64 {
        match self.to_segment(s, &x.coords) {
            Some(y) => self.segment_field_local(s, &y),
            None => 0.0,
        }
    }

    /// `F(x) = max_s F_s(x)` and the segment attaining it.
    pub fn field(&self, x: &Point3<f64>) -> FieldSample {
        let mut best = FieldSample::OUTSIDE;
        for s in 0..self.segments.len() {
            if let Some(y) = self.to_segment(s, &x.coords) {
                let v = self.segment_field_local(s, &y);
                if v > best.value {
                    best = FieldSample {
                        value: v,
                        segment: Some(s),
                    };
                }
            }
        }
        best
    }

    /// The best segment at `x` with its local evaluation.
    #[inline(always)]
    fn best_local(&self, x: &Vector3<f64>) -> Option<(usize, Local)> {
        let mut best: Option<(usize, Local)> = None;
        for s in 0..self.segments.len() {
            if let Some(y) = self.to_segment(s, x) {
                let local = self.local_with_gradient(s, &y);
                if local.value > best.as_ref().map_or(0.0, |b| b.1.value) {
                    best = Some((s, local));
                }
            }
        }
        best
    }

    /// `∇_y F_s` (module docs).
    #[inline(always)]
    fn local_gradient(&self, s: usize, local: &Local) -> Vector3<f64> {
        let seg = &self.segments[s];
        let (g, z) = (&local.grad_z, &local.z);
        let inv_tau = 1.0 / local.profile.tau;
        let q = g.x * z.x + g.z * z.z;
        Vector3::new(
            g.x * seg.inv_scale.x * inv_tau,
            (g.y - q * local.profile.dtau_dv * inv_tau) * seg.inv_scale.y,
            g.z * seg.inv_scale.z * inv_tau,
        )
    }

    #[inline(always)]
    fn world_gradient(&self, s: usize, local: &Local) -> Vector3<f64> {
        self.segments[s].rotation * self.local_gradient(s, local)
    }

    /// `F(x)` and `∇ₓF_{s*}(x)`.
    pub fn field_with_gradient(&self, x: &Point3<f64>) -> (FieldSample, Vector3<f64>) {
        match self.best_local(&x.coords) {
            Some((s, local)) => (
                FieldSample {
                    value: local.value,
                    segment: Some(s),
                },
                self.world_gradient(s, &local),
            ),
            None => (FieldSample::OUTSIDE, Vector3::zeros()),
        }
    }

    /// `F_s(x)` and `∇ₓF_s(x)` for a given segment (zero outside its bound).
    pub fn segment_field_with_gradient(&self, s: usize, x: &Point3<f64>) -> (f64, Vector3<f64>) {
        match self.to_segment(s, &x.coords) {
            Some(y) => {
                let local = self.local_with_gradient(s, &y);
                (local.value, self.world_gradient(s, &local))
            }
            None => (0.0, Vector3::zeros()),
        }
    }

    /// Writes `∂F_{s*}(x)/∂Θ` for every parameter of the layout into `row` (length
    /// [`crate::pose::ParamLayout::len`]) and returns `F(x)` with `s*`. A point outside every
    /// bound gets a zero row.
    pub fn jacobian_row(&self, x: &Point3<f64>, row: &mut [f64]) -> FieldSample {
        row.fill(0.0);
        match self.best_local(&x.coords) {
            Some((s, local)) => {
                self.fill_row(s, &x.coords, &local, row);
                FieldSample {
                    value: local.value,
                    segment: Some(s),
                }
            }
            None => FieldSample::OUTSIDE,
        }
    }

    /// Like [`PosedModel::jacobian_row`] but for a chosen segment (used by observations
    /// whose segment is fixed during a step, and by the derivative checks).
    pub fn segment_jacobian_row(&self, s: usize, x: &Point3<f64>, row: &mut [f64]) -> f64 {
        row.fill(0.0);
        match self.to_segment(s, &x.coords) {
            Some(y) => {
                let local = self.local_with_gradient(s, &y);
                self.fill_row(s, &x.coords, &local, row);
                local.value
            }
            None => 0.0,
        }
    }

    #[inline(always)]
    fn fill_row(&self, s: usize, x: &Vector3<f64>, local: &Local, row: &mut [f64]) {
        let columns = &self.columns[self.segments[s].columns.clone()];
        self.fill_slots(s, x, local, |slot, v| row[columns[slot]] += v);
    }

    /// Calls `add(slot, ∂F_s/∂Θ_column)` for every term of the derivative (docs/method.md §2);
    /// tied parameters receive several calls.
    #[inline(always)]
    fn fill_slots(
        &self,
        s: usize,
        x: &Vector3<f64>,
        local: &Local,
        mut add: impl FnMut(usize, f64),
    ) {
        let seg = &self.segments[s];
        let gy = self.local_gradient(s, local);
        let g = seg.rotation * gy;
        add(0, -g.x);
        add(1, -g.y);
        add(2, -g.z);
        for t in &self.angle_terms[seg.angle_terms.clone()] {
            add(t.slot, -t.axis.dot(&(x - t.pivot).cross(&g)));
        }
        for t in &self.offset_terms[seg.offset_terms.clone()] {
            add(t.slot, -g.dot(&t.direction));
        }
        let (gz, z) = (&local.grad_z, &local.z);
        add(seg.length_slot, -z.y * gy.y);
        let (across_x, across_z) = (gz.x * z.x, gz.z * z.z);
        match seg.depth_slot {
            Some(depth) => {
                add(seg.width_slot, -across_x * seg.inv_scale.x);
                add(depth, -across_z * seg.inv_scale.z);
            }
            None => add(seg.width_slot, -(across_x + across_z) * seg.inv_scale.x),
        }
        let inv_tau = 1.0 / local.profile.tau;
        for (slot, b) in seg.profile_slots.iter().zip(local.profile.basis) {
            if let Some(slot) = slot {
                add(*slot, -(across_x + across_z) * b * inv_tau);
            }
        }
    }

    /// The sparse Jacobian row of `F_s` for a chosen segment, in the order of
    /// [`PosedModel::segment_columns`]; returns `F_s(x)` (0 and an empty row outside the
    /// segment's bound).
    pub fn segment_sparse_row(&self, s: usize, x: &Point3<f64>, values: &mut Vec<f64>) -> f64 {
        values.clear();
        match self.to_segment(s, &x.coords) {
            Some(y) => {
                let local = self.local_with_gradient(s, &y);
                values.resize(self.segments[s].columns.len(), 0.0);
                self.fill_slots(s, &x.coords, &local, |slot, v| values[slot] += v);
                local.value
            }
            None => 0.0,
        }
    }

    /// For each metaball of segment `s` that the line `origin + t dir` passes within its
    /// cutoff, `(t, d)`: where the line comes closest to the metaball's centre in the
    /// metaball's own metric and the `d` of Eq. 4 there (`d(t)` is quadratic in `t`).
    /// The peak of `F_s` along the line lies near one of them. Appends to `out`.
    pub fn segment_closest_approaches(
        &self,
        s: usize,
        origin: &Point3<f64>,
        dir: &Vector3<f64>,
        out: &mut Vec<(f64, f64)>,
    ) {
        let seg = &self.segments[s];
        let y0 = seg.rotation.tr_mul(&(origin.coords - seg.origin));
        let dy = seg.rotation.tr_mul(dir);
        for m in &self.model.primitives()[self.model.segments()[s].primitives.clone()] {
            // The line in the metaball's `z`, with the profile taken at its centre.
            let tau = seg.profile.map_or(1.0, |p| p.at(m.centre().y).tau);
            let inv = Vector3::new(
                seg.inv_scale.x / tau,
                seg.inv_scale.y,
                seg.inv_scale.z / tau,
            );
            let (z0, w) = (y0.component_mul(&inv), dy.component_mul(&inv));
            let u0 = m.normalised(&z0);
            let a = m.normalised(&(z0 + w)) - u0;
            let aa = a.norm_squared();
            if aa > 0.0 {
                let t = -u0.dot(&a) / aa;
                let d = (u0 + a * t).norm_squared();
                if d <= crate::primitive::CUTOFF_D {
                    out.push((t, d));
                }
            }
        }
    }

    /// The world bounding sphere of segment `s` (centre, radius); `None` if empty.
    pub fn segment_sphere(&self, s: usize) -> Option<(Point3<f64>, f64)> {
        let seg = &self.segments[s];
        (!seg.empty).then(|| (Point3::from(seg.centre), seg.radius2.sqrt()))
    }

    /// The smallest metaball semi-axis of segment `s` after shape scaling (m): the scale
    /// on which its field varies.
    pub fn segment_min_radius(&self, s: usize) -> f64 {
        let seg = &self.segments[s];
        let scale = Vector3::new(
            seg.scale.x * seg.tau_min,
            seg.scale.y,
            seg.scale.z * seg.tau_min,
        );
        self.model.primitives()[self.model.segments()[s].primitives.clone()]
            .iter()
            .map(|m| m.radii().component_mul(&scale).min())
            .fold(f64::INFINITY, f64::min)
    }

    /// The parameters `F_s` can depend on (indices of the layout), in slot order.
    pub fn segment_columns(&self, s: usize) -> &[usize] {
        &self.columns[self.segments[s].columns.clone()]
    }

    /// The sparse Jacobian row of `F_{s*}` at `x`: fills `values` (resized to the
    /// segment's column count) in the order of [`PosedModel::segment_columns`] of
    /// `s*`. Returns `F(x)` and `s*`; `values` is empty when no segment contains `x`.
    pub fn sparse_jacobian_row(&self, x: &Point3<f64>, values: &mut Vec<f64>) -> FieldSample {
        values.clear();
        match self.best_local(&x.coords) {
            Some((s, local)) => {
                values.resize(self.segments[s].columns.len(), 0.0);
                self.fill_slots(s, &x.coords, &local, |slot, v| values[slot] += v);
                FieldSample {
                    value: local.value,
                    segment: Some(s),
                }
            }
            None => FieldSample::OUTSIDE,
        }
    }

    /// Jacobian rows of many points into `rows` (row-major, `points.len() ×
    /// layout.len()`), in parallel when `parallel`; returns the samples. Results do
    /// not depend on the thread count.
    pub fn jacobian_rows(
        &self,
        points: &[Point3<f64>],
        rows: &mut [f64],
        parallel: bool,
    ) -> Vec<FieldSample> {
        let n = self.model.layout().len();
        assert_eq!(
            rows.len(),
            points.len() * n,
            "rows must be points × parameters"
        );
        let mut samples = vec![FieldSample::OUTSIDE; points.len()];
        const CHUNK: usize = 64;
        if parallel {
            rows.par_chunks_mut(CHUNK * n)
                .zip(samples.par_chunks_mut(CHUNK))
                .zip(points.par_chunks(CHUNK))
                .for_each(|((r, sm), p)| {
                    for ((row, out), x) in r.chunks_mut(n).zip(sm.iter_mut()).zip(p) {
                        *out = self.jacobian_row(x, row);
                    }
                });
        } else {
            for ((row, out), x) in rows.chunks_mut(n).zip(samples.iter_mut()).zip(points) {
                *out = self.jacobian_row(x, row);
            }
        }
        samples
    }

    /// Distance (m) from `x` to the skin `F = L`, by Newton steps along `∇ₓF` (each at
    /// most 1 cm) until `|F − L| < 1e-6`; `None` when `x` is so far that the field is
    /// flat there (outside every segment's bound) or the iteration does not settle.
    pub fn distance_to_skin(&self, x: &Point3<f64>) -> Option<f64> {
        let mut p = *x;
        for _ in 0..60 {
            let (f, g) = self.field_with_gradient(&p);
            let r = f.residual();
            if r.abs() < 1e-6 {
                return Some((p - x).norm());
            }
            let n2 = g.norm_squared();
            if n2 < 1e-18 {
                return None;
            }
            let mut step = g * (-r / n2);
            let len = step.norm();
            if len > 0.01 {
                step *= 0.01 / len;
            }
            p += step;
        }
        None
    }

    /// [`PosedModel::distance_to_skin`] of many points (in parallel), and how many were
    /// too far from the skin to measure.
    pub fn distances_to_skin(&self, points: &[Point3<f64>]) -> (Vec<f64>, usize) {
        let d: Vec<f64> = points
            .par_iter()
            .filter_map(|p| self.distance_to_skin(p))
            .collect();
        let lost = points.len() - d.len();
        (d, lost)
    }

    /// Scale of segment `s`: `(w, ℓ, d)` (the cross-section's at the middle of its
    /// profile).
    pub fn segment_scale(&self, s: usize) -> Vector3<f64> {
        self.segments[s].scale
    }

    /// A point `z` of segment `s`'s model-file frame in its scaled frame `y` (the shape
    /// map of the module docs, inverted).
    pub fn segment_point(&self, s: usize, z: &Vector3<f64>) -> Vector3<f64> {
        let seg = &self.segments[s];
        let tau = seg.profile.map_or(1.0, |p| p.at(z.y).tau);
        Vector3::new(
            z.x * seg.scale.x * tau,
            z.y * seg.scale.y,
            z.z * seg.scale.z * tau,
        )
    }

    /// The world position of the point `z` of segment `s`'s model-file frame (what
    /// [`PosedModel::point_with_jacobian`] returns, without its derivatives).
    pub fn point(&self, s: usize, z: &Vector3<f64>) -> Point3<f64> {
        let seg = &self.segments[s];
        Point3::from(seg.origin + seg.rotation * self.segment_point(s, z))
    }

    /// The box of segment `s`'s scaled frame `y` that holds every image of the box
    /// `lo..hi` of its model-file frame `z`.
    pub fn segment_box(
        &self,
        s: usize,
        lo: &Vector3<f64>,
        hi: &Vector3<f64>,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let seg = &self.segments[s];
        SegmentShape {
            scale: seg.scale,
            profile: seg.profile,
            depth: None,
            profile_index: [None, None],
        }
        .y_box(lo, hi)
    }

    /// The world position of a point `z` of segment `s`'s model-file frame (a point that
    /// moves with the segment and its shape: a skin sample), and its derivative with
    /// respect to each parameter of [`PosedModel::segment_columns`]`(s)`, in that order,
    /// into `jacobian`: as [`PosedModel::joint_position_with_jacobian`], plus the
    /// segment's own shape, `R_s ∂y/∂c` (`∂y/∂ℓ = (0, z_y, 0)`, `∂y/∂w = (z_x τ, 0, 0)`,
    /// `∂y/∂d = (0, 0, z_z τ)`, `∂y/∂p_k = (z_x w, 0, z_z d) B_k`).
    pub fn point_with_jacobian(
        &self,
        s: usize,
        z: &Vector3<f64>,
        jacobian: &mut Vec<Vector3<f64>>,
    ) -> Point3<f64> {
        let seg = &self.segments[s];
        let x = self.point(s, z).coords;
        jacobian.clear();
        jacobian.resize(seg.columns.len(), Vector3::zeros());
        for (k, column) in jacobian.iter_mut().take(3).enumerate() {
            column[k] += 1.0;
        }
        for t in &self.angle_terms[seg.angle_terms.clone()] {
            jacobian[t.slot] += t.axis.cross(&(x - t.pivot));
        }
        for t in &self.offset_terms[seg.offset_terms.clone()] {
            jacobian[t.slot] += t.direction;
        }
        let shape = SegmentShape {
            scale: seg.scale,
            profile: seg.profile,
            depth: seg.depth_slot.map(|_| usize::MAX),
            profile_index: seg.profile_slots.map(|p| p.map(|_| usize::MAX)),
        };
        let own = point_derivatives(&shape, z);
        jacobian[seg.length_slot] += seg.rotation * own.length;
        jacobian[seg.width_slot] += seg.rotation * own.width;
        if let (Some(slot), Some(d)) = (seg.depth_slot, own.depth) {
            jacobian[slot] += seg.rotation * d;
        }
        for (slot, d) in seg.profile_slots.iter().zip(own.profile) {
            if let (Some(slot), Some(d)) = (slot, d) {
                jacobian[*slot] += seg.rotation * d;
            }
        }
        Point3::from(x)
    }

    /// World position of joint `j` (the origin of segment `j`), metres.
    pub fn joint_position(&self, j: usize) -> Point3<f64> {
        Point3::from(self.segments[j].origin)
    }

    /// World position of joint `j` and its derivative with respect to each parameter of
    /// [`PosedModel::segment_columns`]`(j)`, in that order, into `jacobian`:
    ///
    /// * root translation: `∂p/∂t = I`;
    /// * a rotational DOF `k` of an ancestor (axis `ω_k` through `q_k`):
    ///   `∂p/∂θ_k = ω_k × (p − q_k)` (the joint's own DOFs turn about `p` itself: 0);
    /// * a shape coefficient of an ancestor `a` whose child `c` is on the chain: the
    ///   subtree translates by `R_a ∂y_c/∂coefficient` per unit (module docs);
    /// * the joint's own shape: 0 (it scales the segment about its origin).
    pub fn joint_position_with_jacobian(
        &self,
        j: usize,
        jacobian: &mut Vec<Vector3<f64>>,
    ) -> Point3<f64> {
        let seg = &self.segments[j];
        let p = seg.origin;
        jacobian.clear();
        jacobian.resize(seg.columns.len(), Vector3::zeros());
        for (k, column) in jacobian.iter_mut().take(3).enumerate() {
            column[k] += 1.0;
        }
        for t in &self.angle_terms[seg.angle_terms.clone()] {
            jacobian[t.slot] += t.axis.cross(&(p - t.pivot));
        }
        for t in &self.offset_terms[seg.offset_terms.clone()] {
            jacobian[t.slot] += t.direction;
        }
        Point3::from(p)
    }
}

/// `∂y/∂c` of a point `o` of a segment's model-file frame in its scaled frame `y`, for
/// each of the segment's coefficients (module docs); `depth` is `None` where the width
/// is the depth (and takes both terms), a profile entry `None` where the group has no
/// such coefficient.
struct PointDerivatives {
    length: Vector3<f64>,
    width: Vector3<f64>,
    depth: Option<Vector3<f64>>,
    profile: [Option<Vector3<f64>>; 2],
}

fn point_derivatives(shape: &SegmentShape, o: &Vector3<f64>) -> PointDerivatives {
    let at = shape.profile_at(o.y);
    let (w, d) = (shape.scale.x, shape.scale.z);
    let (width, depth) = match shape.depth {
        Some(_) => (
            Vector3::new(o.x * at.tau, 0.0, 0.0),
            Some(Vector3::new(0.0, 0.0, o.z * at.tau)),
        ),
        None => (Vector3::new(o.x * at.tau, 0.0, o.z * at.tau), None),
    };
    let profile = std::array::from_fn(|k| {
        (shape.profile.is_some() && shape.profile_index[k].is_some())
            .then(|| Vector3::new(o.x * w, 0.0, o.z * d) * at.basis[k])
    });
    PointDerivatives {
        length: Vector3::new(0.0, o.y, 0.0),
        width,
        depth,
        profile,
    }
}

/// `∂y/∂c` of a child offset `o` (model file) in parent segment `a`'s scaled frame, for
/// every coefficient `c` of `a`'s group (layout index, local direction).
fn offset_derivatives(
    model: &Model,
    shape: &SegmentShape,
    a: usize,
    o: &Vector3<f64>,
) -> Vec<(usize, Vector3<f64>)> {
    let layout = model.layout();
    let g = model.segments()[a].shape_group;
    let d = point_derivatives(shape, o);
    let mut out = vec![(layout.length(g), d.length), (layout.width(g), d.width)];
    if let (Some(i), Some(v)) = (shape.depth, d.depth) {
        out.push((i, v));
    }
    for (index, v) in shape.profile_index.iter().zip(d.profile) {
        if let (Some(i), Some(v)) = (index, v) {
            out.push((*i, v));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::{central_difference, compare_jacobians};
    use crate::synthetic::{pose_near_limits, random_direction, random_pose, sample_surface};
    use rand::{Rng, SeedableRng, rngs::StdRng};

    /// Analytic vs central-difference Jacobian of `F_{s*}` at points near the skin of
    /// `model` posed at `params`.
    fn check_state(model: &Model, params: &[f64], rng: &mut StdRng, n_points: usize) -> f64 {
        let posed = PosedModel::from_params(model, params);
        let mut points: Vec<(Point3<f64>, usize)> = sample_surface(&posed, n_points, rng);
        for (p, _) in points.iter_mut() {
            *p += random_direction(rng) * rng.random_range(0.0..0.01);
        }
        let cols = model.layout().len();
        let mut analytic = vec![0.0; points.len() * cols];
        let mut used = Vec::new();
        for (i, (p, _)) in points.iter().enumerate() {
            let sample = posed.jacobian_row(p, &mut analytic[i * cols..(i + 1) * cols]);
            used.push(sample.segment.expect("point near the skin has a segment"));
        }
        let mut numeric = vec![0.0; analytic.len()];
        for (i, (p, _)) in points.iter().enumerate() {
            let s = used[i];
            let d = central_difference(
                |q| PosedModel::from_params(model, q).segment_field(s, p),
                params,
                1e-6,
            );
            numeric[i * cols..(i + 1) * cols].copy_from_slice(&d);
        }
        let check = compare_jacobians(&analytic, &numeric, cols);
        assert!(
            check.max_relative_error < 1e-6,
            "{}: parameter {} of point {}: analytic {} vs numeric {} (error {:e})",
            model.name,
            model.layout().names()[check.worst.1],
            check.worst.0,
            check.worst_values.0,
            check.worst_values.1,
            check.max_relative_error
        );
        check.max_relative_error
    }

    fn random_shape(model: &Model, rng: &mut StdRng) -> Vec<f64> {
        (0..model.layout().shape_len())
            .map(|_| rng.random_range(0.8..1.25))
            .collect()
    }

    #[test]
    fn jacobian_matches_finite_differences_at_random_states() {
        let mut rng = StdRng::seed_from_u64(7);
        for model in [Model::human(), Model::quadruped()] {
            for trial in 0..4 {
                let pose = if trial % 2 == 0 {
                    random_pose(&model, &mut rng, 1.2, 0.3)
                } else {
                    pose_near_limits(&model, &mut rng, 2f64.to_radians())
                };
                let mut params = pose.to_params(&model.neutral_shape());
                let n = model.layout().pose_len();
                params[n..].copy_from_slice(&random_shape(&model, &mut rng));
                check_state(&model, &params, &mut rng, 40);
            }
        }
    }

    /// A small model that uses every kind of shape coefficient: a trunk with all five, an
    /// arm whose depth is its width (no `depth`) with a proximal profile only and a child
    /// offset off the bone axis, a hand with the default length and width.
    const SHAPED: &str = r#"
name = "shaped"
[[joint]]
name = "trunk"
offset = [0.0, 1.0, 0.0]
dofs = "yxz"
shape = "trunk"
primitives = [
  { centre = [-0.05, 0.0, 0.0], radii = [0.09, 0.07, 0.06] },
  { centre = [0.05, 0.05, 0.01], radii = [0.09, 0.07, 0.06], rotation = [10.0, 20.0, -15.0] },
  { centre = [0.0, 0.12, -0.01], radii = [0.10, 0.07, 0.07] },
  { centre = [0.0, 0.2, 0.0], radii = [0.08, 0.07, 0.06] },
]
[[joint]]
name = "arm"
parent = "trunk"
offset = [0.16, 0.15, 0.03]
rotation = [0.0, 0.0, 80.0]
dofs = "zxy"
limits = [[-90, 90], [-90, 90], [-60, 60]]
shape = "arm"
primitives = [
  { centre = [0.0, -0.02, 0.0], radii = [0.05, 0.06, 0.05] },
  { centre = [0.005, -0.12, 0.0], radii = [0.045, 0.06, 0.04] },
  { centre = [0.0, -0.22, 0.01], radii = [0.035, 0.06, 0.035] },
]
[[joint]]
name = "hand"
parent = "arm"
offset = [0.02, -0.28, -0.01]
dofs = "xz"
limits = [[-60, 60], [-30, 30]]
primitives = [
  { centre = [0.0, -0.04, 0.0], radii = [0.02, 0.05, 0.04] },
]
[shape.trunk]
length = { bounds = [0.5, 2.0] }
width = { bounds = [0.5, 2.0], prior = 0.1 }
depth = { bounds = [0.5, 2.0] }
proximal = { bounds = [0.6, 1.6] }
distal = { bounds = [0.6, 1.6] }
[shape.arm]
length = { bounds = [0.5, 2.0] }
width = { bounds = [0.5, 2.0] }
proximal = { bounds = [0.6, 1.6] }
"#;

    #[test]
    fn every_shape_coefficient_matches_finite_differences() {
        let model = Model::from_toml_str(SHAPED, "shaped.toml").expect("test model");
        let names = model.layout().names();
        for name in [
            "trunk.depth",
            "trunk.proximal",
            "trunk.distal",
            "arm.proximal",
            "hand.width",
        ] {
            assert!(names.iter().any(|n| n == name), "{name} in {names:?}");
        }
        assert!(!names.iter().any(|n| n == "arm.depth" || n == "arm.distal"));
        let mut rng = StdRng::seed_from_u64(23);
        let n = model.layout().pose_len();
        for trial in 0..6 {
            let pose = random_pose(&model, &mut rng, 0.8, 0.2);
            let mut params = pose.to_params(&model.neutral_shape());
            // Profiles well away from 1, sizes off 1 both ways.
            for (k, c) in model.layout().shape_coefficients().iter().enumerate() {
                params[n + k] = if c.kind.is_size() {
                    rng.random_range(0.75..1.3)
                } else if trial % 2 == 0 {
                    rng.random_range(0.65..0.9)
                } else {
                    rng.random_range(1.15..1.5)
                };
            }
            check_state(&model, &params, &mut rng, 60);
            check_joint_positions(&model, &params);
        }
    }

    #[test]
    fn body_points_match_finite_differences() {
        let shaped = Model::from_toml_str(SHAPED, "shaped.toml").expect("test model");
        let mut rng = StdRng::seed_from_u64(29);
        for model in [Model::human(), shaped] {
            let pose = random_pose(&model, &mut rng, 0.8, 0.2);
            let mut params = pose.to_params(&model.neutral_shape());
            let n = model.layout().pose_len();
            for p in &mut params[n..] {
                *p = rng.random_range(0.7..1.4);
            }
            let posed = PosedModel::from_params(&model, &params);
            let cols = model.layout().len();
            let mut jac = Vec::new();
            for s in 0..model.segments().len() {
                let z = Vector3::new(
                    rng.random_range(-0.05..0.05),
                    rng.random_range(-0.3..0.2),
                    rng.random_range(-0.05..0.05),
                );
                posed.point_with_jacobian(s, &z, &mut jac);
                let mut analytic = vec![0.0; 3 * cols];
                for (c, d) in posed.segment_columns(s).iter().zip(&jac) {
                    for k in 0..3 {
                        analytic[k * cols + c] += d[k];
                    }
                }
                let mut numeric = vec![0.0; 3 * cols];
                for k in 0..3 {
                    let d = central_difference(
                        |q| {
                            let p = PosedModel::from_params(&model, q);
                            p.point_with_jacobian(s, &z, &mut Vec::new())[k]
                        },
                        &params,
                        1e-6,
                    );
                    numeric[k * cols..(k + 1) * cols].copy_from_slice(&d);
                }
                let check = compare_jacobians(&analytic, &numeric, cols);
                assert!(
                    check.max_relative_error < 1e-6,
                    "{} {s}: {check:?}",
                    model.name
                );
            }
        }
    }

    #[test]
    fn wider_parent_carries_its_children_apart() {
        let model = Model::from_toml_str(SHAPED, "shaped.toml").expect("test model");
        let layout = model.layout();
        let arm = model.segment_index("arm").unwrap();
        let mut params = model.rest_pose().to_params(&model.neutral_shape());
        let before = PosedModel::from_params(&model, &params).joint_position(arm);
        let width = layout.index_of("trunk.width").unwrap();
        params[width] = 1.5;
        let after = PosedModel::from_params(&model, &params).joint_position(arm);
        // The shoulder is 0.16 m off the trunk's axis, at the profile's 1 (no profile set).
        assert!(
            (after.x - before.x - 0.08).abs() < 1e-9,
            "{before} -> {after}"
        );
        assert!((after.y - before.y).abs() < 1e-12 && (after.z - before.z).abs() < 1e-12);
    }

    #[test]
    fn spatial_gradient_matches_finite_differences() {
        let shaped = Model::from_toml_str(SHAPED, "shaped.toml").expect("test model");
        let mut rng = StdRng::seed_from_u64(3);
        for model in [Model::human(), shaped] {
            let pose = random_pose(&model, &mut rng, 0.8, 0.1);
            let shape = Shape {
                coefficients: (0..model.layout().shape_len())
                    .map(|_| rng.random_range(0.7..1.4))
                    .collect(),
            };
            spatial_gradient_at(&model, &PosedModel::new(&model, &pose, &shape), &mut rng);
        }
    }

    fn spatial_gradient_at(model: &Model, posed: &PosedModel, rng: &mut StdRng) {
        assert!(model.segments().len() == posed.model().segments().len());
        for (p, s) in sample_surface(posed, 50, rng) {
            let (_, g) = posed.segment_field_with_gradient(s, &p);
            let fd = central_difference(
                |q| posed.segment_field(s, &Point3::new(q[0], q[1], q[2])),
                p.coords.as_slice(),
                1e-7,
            );
            let check = compare_jacobians(g.as_slice(), &fd, 3);
            assert!(check.max_relative_error < 1e-6, "{check:?}");
        }
    }

    #[test]
    fn joint_positions_match_finite_differences() {
        let mut rng = StdRng::seed_from_u64(17);
        for model in [Model::human(), Model::quadruped()] {
            for trial in 0..3 {
                let pose = if trial == 0 {
                    random_pose(&model, &mut rng, 1.2, 0.3)
                } else {
                    pose_near_limits(&model, &mut rng, 2f64.to_radians())
                };
                let mut params = pose.to_params(&model.neutral_shape());
                let n = model.layout().pose_len();
                params[n..].copy_from_slice(&random_shape(&model, &mut rng));
                check_joint_positions(&model, &params);
            }
        }
    }

    /// Analytic vs central-difference Jacobian of every joint position at `params`.
    fn check_joint_positions(model: &Model, params: &[f64]) {
        let posed = PosedModel::from_params(model, params);
        let cols = model.layout().len();
        let mut jac = Vec::new();
        for j in 0..model.segments().len() {
            let p = posed.joint_position_with_jacobian(j, &mut jac);
            assert_eq!(p, posed.joint_position(j));
            let mut analytic = vec![0.0; 3 * cols];
            for (c, d) in posed.segment_columns(j).iter().zip(&jac) {
                for k in 0..3 {
                    analytic[k * cols + c] += d[k];
                }
            }
            let mut numeric = vec![0.0; 3 * cols];
            for k in 0..3 {
                let d = central_difference(
                    |q| PosedModel::from_params(model, q).joint_position(j)[k],
                    params,
                    1e-6,
                );
                numeric[k * cols..(k + 1) * cols].copy_from_slice(&d);
            }
            let check = compare_jacobians(&analytic, &numeric, cols);
            assert!(
                check.max_relative_error < 1e-6,
                "{} joint {}: {check:?}",
                model.name,
                model.skeleton().joints()[j].name
            );
        }
    }

    #[test]
    fn segments_do_not_blend() {
        // At a point inside two segments' bounds the field is the larger one, not the sum.
        let model = Model::human();
        let posed = PosedModel::new(&model, &model.rest_pose(), &model.neutral_shape());
        let knee = posed.skeleton().world_from_joint[model.segment_index("l_shin").unwrap()]
            .translation
            .vector;
        let x = Point3::from(knee);
        let thigh = posed.segment_field(model.segment_index("l_thigh").unwrap(), &x);
        let shin = posed.segment_field(model.segment_index("l_shin").unwrap(), &x);
        assert!(thigh > 0.1 && shin > 0.1, "{thigh} {shin}");
        let f = posed.field(&x);
        assert_eq!(f.value, thigh.max(shin));
        assert!(f.value < thigh + shin - 0.05);
    }

    #[test]
    fn symmetry_ties_move_both_sides() {
        let model = Model::human();
        let layout = model.layout();
        let g = model.segments()[model.segment_index("l_forearm").unwrap()].shape_group;
        let mut params = model.rest_pose().to_params(&model.neutral_shape());
        let base = PosedModel::from_params(&model, &params);
        params[layout.length(g)] = 1.2;
        let longer = PosedModel::from_params(&model, &params);
        for hand in ["l_hand", "r_hand"] {
            let j = model.segment_index(hand).unwrap();
            let a = base.skeleton().world_from_joint[j].translation.vector;
            let b = longer.skeleton().world_from_joint[j].translation.vector;
            // The forearm is ~0.255 m: 20 % longer moves the wrist ~5 cm down.
            assert!(
                (b - a).norm() > 0.045 && (b - a).norm() < 0.06,
                "{hand}: {}",
                (b - a).norm()
            );
            assert!(b.y < a.y);
        }
        let l = base.skeleton().world_from_joint[model.segment_index("l_hand").unwrap()]
            .translation
            .vector;
        let r = base.skeleton().world_from_joint[model.segment_index("r_hand").unwrap()]
            .translation
            .vector;
        assert!(
            (l.x + r.x).abs() < 1e-9 && (l.y - r.y).abs() < 1e-9,
            "mirror image"
        );
    }

    #[test]
    fn points_far_away_have_no_segment_and_zero_rows() {
        let model = Model::human();
        let posed = PosedModel::new(&model, &model.rest_pose(), &model.neutral_shape());
        let mut row = vec![1.0; model.layout().len()];
        let s = posed.jacobian_row(&Point3::new(5.0, 5.0, 5.0), &mut row);
        assert_eq!(s.segment, None);
        assert_eq!(s.residual(), -LEVEL);
        assert!(row.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn sparse_rows_equal_dense_rows() {
        let model = Model::human();
        let mut rng = StdRng::seed_from_u64(5);
        let pose = random_pose(&model, &mut rng, 0.5, 0.0);
        let posed = PosedModel::new(&model, &pose, &model.neutral_shape());
        let n = model.layout().len();
        let mut dense = vec![0.0; n];
        let mut values = Vec::new();
        for (p, _) in sample_surface(&posed, 200, &mut rng) {
            let a = posed.jacobian_row(&p, &mut dense);
            let b = posed.sparse_jacobian_row(&p, &mut values);
            assert_eq!(a, b);
            let cols = posed.segment_columns(b.segment.unwrap());
            let mut scattered = vec![0.0; n];
            for (c, v) in cols.iter().zip(&values) {
                scattered[*c] += v;
            }
            assert_eq!(scattered, dense);
        }
    }

    #[test]
    fn parallel_rows_equal_serial_rows() {
        let model = Model::human();
        let mut rng = StdRng::seed_from_u64(11);
        let pose = random_pose(&model, &mut rng, 0.5, 0.0);
        let posed = PosedModel::new(&model, &pose, &model.neutral_shape());
        let pts: Vec<_> = sample_surface(&posed, 500, &mut rng)
            .into_iter()
            .map(|p| p.0)
            .collect();
        let n = model.layout().len();
        let mut a = vec![0.0; pts.len() * n];
        let mut b = vec![0.0; pts.len() * n];
        let sa = posed.jacobian_rows(&pts, &mut a, false);
        let sb = posed.jacobian_rows(&pts, &mut b, true);
        assert_eq!(a, b);
        assert_eq!(sa, sb);
    }
}
