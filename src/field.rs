//! The field of a posed model and its analytic derivatives (docs/method.md §1–2, paper
//! Eqs. 1–5).
//!
//! For segment `s` with world pose `(R_s, p_s)` and shape `D_s = diag(w, ℓ, w)`:
//!
//! ```text
//! y      = R_sᵀ (x − p_s)            world point in the segment frame       (S_Θ)
//! z      = D_s⁻¹ y                   shape undone                            (Q_Θ)
//! F_s(x) = Σ_{i ∈ s} exp(−2 ‖A_i z − b_i‖²)                                  (Eq. 2–4)
//! F(x)   = max_s F_s(x), s* = argmax                                         (Eq. 5)
//! ```
//!
//! Derivatives, with `g = ∇ₓF_s = R_s D_s⁻¹ ∇_z F_s`:
//!
//! * root translation: `∂F/∂t = −g`;
//! * rotational DOF `k` (world axis `ω_k` through `q_k`) of any joint on the chain from
//!   the root to `s`: `∂F/∂θ_k = −g · (ω_k × (x − q_k))`;
//! * length `ℓ_s` and width `w_s` of `s` itself: `∂z/∂ℓ = −(1/ℓ) e (e·z)`, so
//!   `∂F/∂ℓ_s = −(1/ℓ) (∇_zF)_y z_y` and `∂F/∂w_s = −(1/w) ((∇_zF)_x z_x + (∇_zF)_z z_z)`;
//! * length `ℓ_a` of an ancestor `a` whose child `c` lies on the chain: the subtree
//!   translates by `R_a e (e·o_c)` per unit `ℓ_a`, so `∂F/∂ℓ_a = −g · R_a e (e·o_c)`.
//!
//! Derivatives of tied parameters (left/right limbs) add up. Every segment is bounded by
//! the box holding its metaballs' cutoff ellipsoids, and by a world sphere around it;
//! points outside never evaluate the segment. The per-point cost is one ∇ₓF over the
//! candidate segments' metaballs plus one cross/dot product per ancestor DOF.

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;

use crate::model::Model;
use crate::pose::{Pose, Shape};
use crate::primitive::LEVEL;
use crate::skeleton::{BONE_AXIS, PosedSkeleton};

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

/// An ancestor's length coefficient: slot in the segment's column list and the world
/// translation of the segment per unit coefficient.
#[derive(Debug, Clone, Copy)]
struct LengthTerm {
    slot: usize,
    direction: Vector3<f64>,
}

#[derive(Debug, Clone)]
struct PosedSegment {
    /// `world_from_segment` rotation and origin.
    rotation: Matrix3<f64>,
    origin: Vector3<f64>,
    /// `(w, ℓ, w)` and its inverse.
    scale: Vector3<f64>,
    inv_scale: Vector3<f64>,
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
    angle_terms: std::ops::Range<usize>,
    length_terms: std::ops::Range<usize>,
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
    length_terms: Vec<LengthTerm>,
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
        let length_of_joint: Vec<f64> = segs
            .iter()
            .map(|s| params[layout.length(s.shape_group)])
            .collect();
        let posed = skel.pose(
            &Vector3::new(params[0], params[1], params[2]),
            &params[crate::pose::TRANSLATION_LEN..layout.pose_len()],
            &length_of_joint,
        );
        let mut angle_terms = Vec::new();
        let mut length_terms = Vec::new();
        let mut columns = Vec::new();
        let mut segments = Vec::with_capacity(segs.len());
        for (s, seg) in segs.iter().enumerate() {
            let iso = &posed.world_from_joint[s];
            let rotation = *iso.rotation.to_rotation_matrix().matrix();
            let origin = iso.translation.vector;
            let l = params[layout.length(seg.shape_group)];
            let w = params[layout.width(seg.shape_group)];
            let scale = Vector3::new(w, l, w);
            let empty = seg.primitives.is_empty();
            let (y_min, y_max) = if empty {
                (Vector3::zeros(), Vector3::zeros())
            } else {
                (
                    seg.bound_min.component_mul(&scale),
                    seg.bound_max.component_mul(&scale),
                )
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
            let l0 = length_terms.len();
            for pair in chain.windows(2) {
                let (a, c) = (pair[0], pair[1]);
                let ra = posed.world_from_joint[a].rotation;
                let along = joints[c].offset[BONE_AXIS];
                if along != 0.0 {
                    length_terms.push(LengthTerm {
                        slot: slot_of(&mut columns, c0, layout.length(segs[a].shape_group)),
                        direction: ra * (Vector3::y() * along),
                    });
                }
            }
            segments.push(PosedSegment {
                rotation,
                origin,
                scale,
                inv_scale: scale.map(|v| 1.0 / v),
                y_min,
                y_max,
                centre: origin + rotation * centre_y,
                radius2,
                empty,
                length_slot: slot_of(&mut columns, c0, layout.length(seg.shape_group)),
                width_slot: slot_of(&mut columns, c0, layout.width(seg.shape_group)),
                columns: c0..columns.len(),
                angle_terms: a0..angle_terms.len(),
                length_terms: l0..length_terms.len(),
            });
        }
        PosedModel {
            model,
            skeleton: posed,
            segments,
            angle_terms,
            length_terms,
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

    /// `F_s` at a point `y` of segment `s`'s (scaled) frame, ignoring bounds.
    pub fn segment_field_local(&self, s: usize, y: &Vector3<f64>) -> f64 {
        let z = y.component_mul(&self.segments[s].inv_scale);
        self.model.primitives()[self.model.segments()[s].primitives.clone()]
            .iter()
            .map(|m| m.field(&z))
            .sum()
    }

    #[inline(always)]
    fn local_with_gradient(&self, s: usize, y: &Vector3<f64>) -> Local {
        let z = y.component_mul(&self.segments[s].inv_scale);
        let mut value = 0.0;
        let mut grad_z = Vector3::zeros();
        for m in &self.model.primitives()[self.model.segments()[s].primitives.clone()] {
            let (f, g) = m.field_with_gradient(&z);
            value += f;
            grad_z += g;
        }
        Local { value, grad_z, z }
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

    #[inline(always)]
    fn world_gradient(&self, s: usize, local: &Local) -> Vector3<f64> {
        let seg = &self.segments[s];
        seg.rotation * local.grad_z.component_mul(&seg.inv_scale)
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
        let g = self.world_gradient(s, local);
        add(0, -g.x);
        add(1, -g.y);
        add(2, -g.z);
        for t in &self.angle_terms[seg.angle_terms.clone()] {
            add(t.slot, -t.axis.dot(&(x - t.pivot).cross(&g)));
        }
        for t in &self.length_terms[seg.length_terms.clone()] {
            add(t.slot, -g.dot(&t.direction));
        }
        let (gz, z) = (&local.grad_z, &local.z);
        add(seg.length_slot, -gz.y * z.y * seg.inv_scale.y);
        add(seg.width_slot, -(gz.x * z.x + gz.z * z.z) * seg.inv_scale.x);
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
        let z0 = seg
            .rotation
            .tr_mul(&(origin.coords - seg.origin))
            .component_mul(&seg.inv_scale);
        let w = seg.rotation.tr_mul(dir).component_mul(&seg.inv_scale);
        for m in &self.model.primitives()[self.model.segments()[s].primitives.clone()] {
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
        let scale = &self.segments[s].scale;
        self.model.primitives()[self.model.segments()[s].primitives.clone()]
            .iter()
            .map(|m| m.radii().component_mul(scale).min())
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

    /// Scale of segment `s`: `(w, ℓ, w)`.
    pub fn segment_scale(&self, s: usize) -> Vector3<f64> {
        self.segments[s].scale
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
    /// * the length of an ancestor `a` whose child `c` is on the chain: the subtree
    ///   translates by `R_a e (e·o_c)` per unit coefficient;
    /// * the joint's own length and width: 0 (they scale the segment about its origin).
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
        for t in &self.length_terms[seg.length_terms.clone()] {
            jacobian[t.slot] += t.direction;
        }
        Point3::from(p)
    }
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

    #[test]
    fn spatial_gradient_matches_finite_differences() {
        let model = Model::human();
        let mut rng = StdRng::seed_from_u64(3);
        let pose = random_pose(&model, &mut rng, 0.8, 0.1);
        let posed = PosedModel::new(&model, &pose, &model.neutral_shape());
        for (p, s) in sample_surface(&posed, 50, &mut rng) {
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
                let posed = PosedModel::from_params(&model, &params);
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
                            |q| PosedModel::from_params(&model, q).joint_position(j)[k],
                            &params,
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
