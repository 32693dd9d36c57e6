//! The estimator: shape and motion from observations by weighted, bounded
//! Levenberg–Marquardt (docs/method.md §3, paper §4).
//!
//! Parameters of a fit over `K` frames form one vector
//!
//! ```text
//! [ shape (2 per shape group) | pose of frame 0 | pose of frame 1 | … ]
//! ```
//!
//! ([`SequenceLayout`]); any subset may be free (pose only, shape only, both). Each
//! observation `i` of type `t` contributes `c_t² wᵢ ρ(rᵢ)` to the cost, with
//!
//! * the residual `rᵢ = F(xᵢ) − L` (paper Eq. 5), or, in a first *wide* stage,
//!   `rᵢ = ½ ln(F(xᵢ)/L)`: near the skin the two agree up to the factor `1/(2L)`, but the
//!   logarithm keeps a gradient out to the metaballs' bounds, where `F − L` has none
//!   (the exponential's tail is too short to pull a limb that is off by a few cm);
//! * the per-type normalisation of Eq. 6, `c_t = λ_t / G_t` with
//!   `G_t = sqrt(Σᵢ ‖∇_Θ F(xᵢ)‖²)` over the free parameters, computed when a stage
//!   starts, so that every type's share of the normal matrix has trace `λ_t²`
//!   whatever its number of observations. (Dividing `G_t` by `n_t` as well, as the
//!   paper's notation suggests, makes a type's share grow as `n_t²`: 12,000 stereo points
//!   then outweigh 900 silhouette rays 180 : 1 and the silhouettes change nothing; see
//!   docs/method.md §3.)
//! * `ρ(r) = ½ r²`, or the Cauchy loss `½ σ² ln(1 + r²/σ²)` (solved as iteratively
//!   reweighted least squares) where outliers would dominate the wide stage.
//!
//! Two optional terms join the data (both stiffnesses are relative to the mean diagonal
//! of the data's normal matrix at the start of a stage, so they mean the same whatever
//! the number and weight of the observations):
//!
//! * a weak prior `½ s Σ (x_k − x_k⁰)²` holding each free parameter near a reference
//!   (pose and shape parameters each with their own stiffness, a shape coefficient's
//!   weighted by its model file's prior standard deviation), for the directions the
//!   data do not determine;
//! * the constant-angular-speed prior of the global fit (paper §5),
//!   `½ s Σ_f Σ_k (x_{f+1,k} − 2 x_{f,k} + x_{f−1,k})²` over every pose parameter of
//!   consecutive frames.
//!
//! Normal equations are assembled from sparse rows (a point's field depends only on the
//! parameters of its segment's chain), in parallel over fixed chunks reduced in order, so
//! results do not depend on the thread count. They are stored as a [`BlockArrow`]: one
//! block per frame's pose, coupled to its neighbours only by the smoothness prior, and
//! the shared shape as the border — so a fit over hundreds of frames costs time linear
//! in their number.

pub mod global;
pub mod track;

use std::collections::BTreeMap;

use nalgebra::DVector;
use rand::{Rng, SeedableRng, rngs::StdRng};
use rayon::prelude::*;

use crate::field::PosedModel;
use crate::model::Model;
use crate::observation::{ObservationSet, Scratch, Target};
use crate::pose::{Pose, Shape, TRANSLATION_LEN};
use crate::primitive::LEVEL;
use crate::solver::{self, BlockArrow, LmOptions, NormalEquations, NormalMatrix, Problem, Report};

/// The residual each observation's field value is turned into.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Residual {
    /// `F − L` (paper Eq. 5): the objective whose optimum is reported.
    Field,
    /// `½ ln(F / L)`: a wide basin for the first stage.
    LogField,
}

/// One solve of a staged fit.
#[derive(Debug, Clone)]
pub struct Stage {
    pub residual: Residual,
    /// Cauchy loss scale σ (in units of the field residual; each observation type
    /// scales it by its [`ObservationSet::residual_scale`]); `None` for plain least
    /// squares.
    pub robust_scale: Option<f64>,
    /// Free only the joints at most this deep in the skeleton (the root is depth 0) and
    /// no shape: errors compound down the kinematic chains, so the trunk is placed before
    /// the limbs. `None`: every free parameter.
    pub max_depth: Option<usize>,
    /// Use every `subsample`-th observation of each set (1: all), keeping at least 256
    /// of a set. Early stages only need the gist of the data.
    pub subsample: usize,
    pub lm: LmOptions,
}

impl Stage {
    /// A wide-basin stage on `½ ln(F/L)` with a Cauchy loss, up to `max_depth`.
    pub fn wide(max_depth: Option<usize>, max_iterations: usize) -> Stage {
        Stage {
            residual: Residual::LogField,
            robust_scale: Some(0.5),
            max_depth,
            subsample: 1,
            lm: LmOptions {
                max_iterations,
                cost_tolerance: 1e-4,
                step_tolerance: 1e-4,
                ..LmOptions::default()
            },
        }
    }

    /// The paper's `F − L` stage over every free parameter.
    pub fn field(max_iterations: usize) -> Stage {
        Stage {
            residual: Residual::Field,
            robust_scale: None,
            max_depth: None,
            subsample: 1,
            lm: LmOptions {
                max_iterations,
                cost_tolerance: 1e-6,
                step_tolerance: 1e-5,
                ..LmOptions::default()
            },
        }
    }
}

/// Options of [`fit`].
#[derive(Debug, Clone)]
pub struct FitOptions {
    /// Solves run one after the other, each from the previous one's result.
    /// Default: wide stages on `½ ln(F/L)` with a Cauchy loss (σ = 0.5) freeing the
    /// skeleton from the root outwards (depth ≤ 1, ≤ 3, all), then the paper's `F − L`.
    pub stages: Vec<Stage>,
    /// Use every core (results are the same either way). Default true.
    pub parallel: bool,
    /// A frame fails when fewer than this fraction of its points lie within
    /// `inlier_distance` of the fitted skin. Default 0.5.
    pub min_inlier_fraction: f64,
    /// Default 0.02 m.
    pub inlier_distance: f64,
    /// Judge the inlier fraction on every this-many-th observation. Default 1.
    pub inlier_subsample: usize,
    /// Stiffness of a weak prior holding every free pose parameter near its initial
    /// value, relative to the mean diagonal of the data's normal matrix over the free
    /// pose parameters at the start of each stage. It keeps directions the data cannot
    /// determine (the twist of a round segment) where they were instead of letting them
    /// drift; well-observed parameters move by a negligible fraction of this. Default 0
    /// (off); tracking uses 1e-3.
    pub prior_stiffness: f64,
    /// The same for the free shape coefficients, relative to the mean diagonal over them:
    /// a coefficient the data barely see (a hand's width) stays where it started instead
    /// of running to a bound. Default 0 (off).
    pub shape_prior_stiffness: f64,
    /// Stiffness of the constant-angular-speed prior over consecutive frames (second
    /// differences of every pose parameter), relative to the mean diagonal over the free
    /// pose parameters. Only meaningful when the frames are consecutive frames of one
    /// sequence (the global fit). Default 0 (off).
    pub smoothness: f64,
    /// Basin hopping against local minima of the limbs (a knee folded the wrong way, an
    /// elbow's flexion traded for its twist): after the fit, this many times, every free
    /// joint angle of the best result so far is moved by a random amount up to
    /// `restart_spread` and the stages run again from there; a result replaces the best
    /// when its `F − L` objective (with the first result's Eq. 6 weights) is lower.
    /// Seeded, so fits stay deterministic. Default 2 (0 for tracking, which starts near
    /// the answer).
    pub restarts: usize,
    /// Radians. Default 15°.
    pub restart_spread: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            stages: vec![
                Stage::wide(Some(1), 20),
                Stage::wide(Some(2), 20),
                Stage::wide(Some(3), 20),
                Stage::wide(Some(4), 20),
                Stage::wide(Some(5), 20),
                Stage::wide(None, 30),
                Stage::field(50),
            ],
            parallel: true,
            min_inlier_fraction: 0.5,
            inlier_distance: 0.02,
            inlier_subsample: 1,
            prior_stiffness: 0.0,
            shape_prior_stiffness: 0.0,
            smoothness: 0.0,
            restarts: 2,
            restart_spread: 15f64.to_radians(),
        }
    }
}

impl FitOptions {
    /// Only the paper's `F − L` stage (for starts already close to the answer).
    pub fn field_only() -> FitOptions {
        FitOptions {
            stages: vec![Stage::field(50)],
            restarts: 0,
            ..FitOptions::default()
        }
    }
}

/// The observations of one frame.
pub struct Frame<'a> {
    pub observations: Vec<&'a dyn ObservationSet>,
}

/// Layout of the parameter vector of a fit over several frames with one shape.
#[derive(Debug, Clone, Copy)]
pub struct SequenceLayout {
    pub shape_len: usize,
    pub pose_len: usize,
    pub frames: usize,
}

impl SequenceLayout {
    pub fn new(model: &Model, frames: usize) -> SequenceLayout {
        SequenceLayout {
            shape_len: model.layout().shape_len(),
            pose_len: model.layout().pose_len(),
            frames,
        }
    }

    pub fn len(&self) -> usize {
        self.shape_len + self.frames * self.pose_len
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Global index of index `i` of the model's one-frame layout in frame `f`.
    pub fn global(&self, f: usize, i: usize) -> usize {
        if i < self.pose_len {
            self.shape_len + f * self.pose_len + i
        } else {
            i - self.pose_len
        }
    }

    /// Frame `f`'s one-frame parameter vector (pose, then shape).
    pub fn frame_params(&self, params: &[f64], f: usize) -> Vec<f64> {
        let start = self.shape_len + f * self.pose_len;
        let mut v = params[start..start + self.pose_len].to_vec();
        v.extend_from_slice(&params[..self.shape_len]);
        v
    }

    /// The global vector from per-frame one-frame vectors (shape taken from the first).
    pub fn assemble(&self, frames: &[Vec<f64>]) -> Vec<f64> {
        let mut v = frames[0][self.pose_len..].to_vec();
        for f in frames {
            v.extend_from_slice(&f[..self.pose_len]);
        }
        v
    }

    /// Global bounds from the model's per-frame bounds.
    pub fn bounds(&self, model: &Model) -> (Vec<f64>, Vec<f64>) {
        let l = model.layout();
        let mut lo = vec![0.0; self.len()];
        let mut hi = vec![0.0; self.len()];
        for f in 0..self.frames {
            for i in 0..l.len() {
                lo[self.global(f, i)] = l.lower()[i];
                hi[self.global(f, i)] = l.upper()[i];
            }
        }
        (lo, hi)
    }

    /// Global indices of one-frame indices `local` in every frame (deduplicated, sorted).
    pub fn in_every_frame(&self, local: &[usize]) -> Vec<usize> {
        let mut v: Vec<usize> = (0..self.frames)
            .flat_map(|f| local.iter().map(move |&i| self.global(f, i)))
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    }
}

/// The least-squares problem of a fit, for the generic solver.
pub struct FitProblem<'a> {
    model: &'a Model,
    frames: &'a [Frame<'a>],
    layout: SequenceLayout,
    residual: Residual,
    robust_scale: Option<f64>,
    stride: usize,
    /// `c_t` per frame and observation set; computed by the first assembly (Eq. 6 at the
    /// start of the solve) unless set.
    weights: Option<Vec<Vec<f64>>>,
    parallel: bool,
    prior: Option<Prior>,
    smoothness: Option<Smoothness>,
}

/// `½ Σ_k s_k (x_k − reference_k)²` over the free parameters, with one `s` for pose
/// parameters and one for shape coefficients, each of these times its
/// [`prior_weight`].
struct Prior {
    reference: Vec<f64>,
    pose_relative: f64,
    shape_relative: f64,
    /// `(s_pose, s_shape)`, fixed at the first assembly.
    stiffness: Option<(f64, f64)>,
}

/// The weight of a shape coefficient's prior, `(σ₀ / σ)²` for its model file's standard
/// deviation `σ` ([`crate::pose::ShapeCoefficient::prior_sd`]) against the default
/// `σ₀`: a coefficient that varies less among bodies is held more firmly.
fn prior_weight(sd: f64) -> f64 {
    (crate::pose::DEFAULT_PRIOR_SD / sd).powi(2)
}

/// `½ s Σ_f Σ_k (x_{f+1,k} − 2 x_{f,k} + x_{f−1,k})²` over the pose parameters.
struct Smoothness {
    relative: f64,
    /// `s`, fixed at the first assembly.
    stiffness: Option<f64>,
}

const CHUNK: usize = 256;
/// Subsampling keeps at least this many observations of a set.
const MIN_SUBSAMPLED: usize = 256;

/// Residual and its derivative scale `dr/dF`; `None` when the observation carries no
/// information in this residual (log of a vanishing field).
#[inline]
fn residual_of(kind: Residual, target: Target, f: f64) -> Option<(f64, f64)> {
    match target {
        Target::Residual => return Some((f, 1.0)),
        Target::AtMostZero => return Some(if f > 0.0 { (f, 1.0) } else { (0.0, 0.0) }),
        _ => {}
    }
    let (r, dr) = match kind {
        Residual::Field => (f - LEVEL, 1.0),
        Residual::LogField => {
            if f < 1e-9 {
                return None;
            }
            (0.5 * (f / LEVEL).ln(), 0.5 / f)
        }
    };
    match target {
        Target::AtMostLevel if r <= 0.0 => Some((0.0, 0.0)),
        _ => Some((r, dr)),
    }
}

/// `(ρ(r), ρ'(r))` of the loss.
#[inline]
fn loss(robust_scale: Option<f64>, r: f64) -> (f64, f64) {
    match robust_scale {
        None => (0.5 * r * r, 1.0),
        Some(s) => {
            let q = r * r / (s * s);
            (0.5 * s * s * q.ln_1p(), 1.0 / (1.0 + q))
        }
    }
}

/// Unweighted (`c_t = 1`) normal equations of one observation set over a frame's
/// compact parameters, plus `Σᵢ ‖∇_Θ F(xᵢ)‖²` over them for Eq. 6.
struct Accumulator {
    h: Vec<f64>,
    g: Vec<f64>,
    cost: f64,
    grad_sq: f64,
}

impl Accumulator {
    fn new(m: usize) -> Accumulator {
        Accumulator {
            h: vec![0.0; m * m],
            g: vec![0.0; m],
            cost: 0.0,
            grad_sq: 0.0,
        }
    }
    fn add(mut self, other: Accumulator) -> Accumulator {
        self.h.iter_mut().zip(&other.h).for_each(|(a, b)| *a += b);
        self.g.iter_mut().zip(&other.g).for_each(|(a, b)| *a += b);
        self.cost += other.cost;
        self.grad_sq += other.grad_sq;
        self
    }
}

impl<'a> FitProblem<'a> {
    /// A problem over `frames`. The Eq. 6 weights are computed at the first point the
    /// solver evaluates, over the parameters it frees.
    pub fn new(
        model: &'a Model,
        frames: &'a [Frame<'a>],
        residual: Residual,
        robust_scale: Option<f64>,
        parallel: bool,
    ) -> FitProblem<'a> {
        FitProblem {
            model,
            frames,
            layout: SequenceLayout::new(model, frames.len()),
            residual,
            robust_scale,
            stride: 1,
            weights: None,
            parallel,
            prior: None,
            smoothness: None,
        }
    }

    /// Uses every `stride`-th observation only.
    pub fn with_stride(mut self, stride: usize) -> FitProblem<'a> {
        self.stride = stride.max(1);
        self
    }

    /// Adds the weak prior towards `reference` (see [`FitOptions::prior_stiffness`] and
    /// [`FitOptions::shape_prior_stiffness`]).
    pub fn with_prior(
        mut self,
        reference: &[f64],
        pose_relative: f64,
        shape_relative: f64,
    ) -> FitProblem<'a> {
        if pose_relative > 0.0 || shape_relative > 0.0 {
            self.prior = Some(Prior {
                reference: reference.to_vec(),
                pose_relative,
                shape_relative,
                stiffness: None,
            });
        }
        self
    }

    /// Adds the constant-angular-speed prior over consecutive frames (see
    /// [`FitOptions::smoothness`]).
    pub fn with_smoothness(mut self, relative: f64) -> FitProblem<'a> {
        if relative > 0.0 && self.frames.len() >= 3 {
            self.smoothness = Some(Smoothness {
                relative,
                stiffness: None,
            });
        }
        self
    }

    /// The per-type weights `c_t` (frame, set), once computed.
    pub fn weights(&self) -> Option<&[Vec<f64>]> {
        self.weights.as_deref()
    }

    /// Fixes the weights (to evaluate one objective at several states).
    pub fn set_weights(&mut self, weights: Vec<Vec<f64>>) {
        self.weights = Some(weights);
    }

    pub fn layout(&self) -> &SequenceLayout {
        &self.layout
    }

    /// `work` over ranges of `CHUNK` observations, in parallel when asked; results in
    /// chunk order, so reductions over them are deterministic.
    fn map_chunks<T: Send>(
        &self,
        n: usize,
        work: impl Fn(std::iter::StepBy<std::ops::Range<usize>>) -> T + Sync,
    ) -> Vec<T> {
        // Each chunk holds CHUNK used observations; with a stride they are spread out.
        // A set is never thinned below MIN_SUBSAMPLED observations (a few clicks must
        // all count).
        let stride = self.stride.min((n / MIN_SUBSAMPLED).max(1));
        let span = CHUNK * stride;
        let make = |k: usize| (k * span..((k + 1) * span).min(n)).step_by(stride);
        let count = n.div_ceil(span);
        if self.parallel {
            (0..count).into_par_iter().map(|k| work(make(k))).collect()
        } else {
            (0..count).map(|k| work(make(k))).collect()
        }
    }

    /// The objective at `params`.
    ///
    /// # Panics
    /// When the weights were neither computed (by a solve) nor set.
    pub fn objective(&self, params: &[f64]) -> f64 {
        let weights = self
            .weights
            .as_ref()
            .expect("weights computed by a solve or set");
        let mut total = 0.0;
        for (f, frame) in self.frames.iter().enumerate() {
            let local = self.layout.frame_params(params, f);
            let posed = PosedModel::from_params(self.model, &local);
            for (j, set) in frame.observations.iter().enumerate() {
                let target = set.target();
                let robust = self.robust_scale.map(|s| s * set.residual_scale());
                let parts: Vec<f64> = self.map_chunks(set.len(), |range| {
                    let mut s = 0.0;
                    for i in range {
                        if let Some((r, _)) =
                            residual_of(self.residual, target, set.value(&posed, i))
                        {
                            s += set.weight(i) * loss(robust, r).0;
                        }
                    }
                    s
                });
                total += weights[f][j].powi(2) * parts.iter().sum::<f64>();
            }
        }
        total
    }

    /// Eq. 6 from per-set sums of squared field gradients: `G_t = sqrt(Σ)`, pooled over
    /// frames per observation kind, `c_t = λ_t / G_t`.
    fn eq6_weights(&self, grad_sq: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let mut pooled: BTreeMap<&str, f64> = BTreeMap::new();
        for (f, frame) in self.frames.iter().enumerate() {
            for (j, set) in frame.observations.iter().enumerate() {
                *pooled.entry(set.kind()).or_insert(0.0) += grad_sq[f][j];
            }
        }
        self.frames
            .iter()
            .map(|frame| {
                frame
                    .observations
                    .iter()
                    .map(|set| {
                        let g = pooled[set.kind()].sqrt();
                        if g > 0.0 { set.lambda() / g } else { 0.0 }
                    })
                    .collect()
            })
            .collect()
    }

    /// Normal equations at `params` over `free`.
    fn assemble(&mut self, params: &[f64], free: &[usize]) -> NormalEquations<BlockArrow> {
        let n = free.len();
        let mut pos_of_global = vec![usize::MAX; self.layout.len()];
        for (k, &i) in free.iter().enumerate() {
            pos_of_global[i] = k;
        }
        let n_local = self.model.layout().len();
        // Per frame: compact positions; per set: its unweighted accumulator.
        let mut per_frame: Vec<(Vec<usize>, Vec<Accumulator>)> =
            Vec::with_capacity(self.frames.len());
        for (f, frame) in self.frames.iter().enumerate() {
            let local = self.layout.frame_params(params, f);
            let posed = PosedModel::from_params(self.model, &local);
            let mut compact_of_local = vec![usize::MAX; n_local];
            let mut compact_pos = Vec::new();
            for (i, c) in compact_of_local.iter_mut().enumerate() {
                let p = pos_of_global[self.layout.global(f, i)];
                if p != usize::MAX {
                    *c = compact_pos.len();
                    compact_pos.push(p);
                }
            }
            let m = compact_pos.len();
            let mut sets = Vec::with_capacity(frame.observations.len());
            for set in &frame.observations {
                let target = set.target();
                let robust = self.robust_scale.map(|s| s * set.residual_scale());
                let parts: Vec<Accumulator> = self.map_chunks(set.len(), |range| {
                    let mut a = Accumulator::new(m);
                    let mut scratch = Scratch::default();
                    let mut d = Vec::new();
                    let mut k = Vec::new();
                    for i in range {
                        let lin = set.linearize(&posed, i, &mut scratch);
                        let Some((r, dr)) = residual_of(self.residual, target, lin.value) else {
                            continue;
                        };
                        let (rho, w_rho) = loss(robust, r);
                        let w = set.weight(i);
                        a.cost += w * rho;
                        d.clear();
                        k.clear();
                        for (c, v) in lin.columns.iter().zip(lin.derivatives) {
                            if compact_of_local[*c] != usize::MAX {
                                k.push(compact_of_local[*c]);
                                d.push(*v);
                            }
                        }
                        a.grad_sq += d.iter().map(|v| v * v).sum::<f64>();
                        let wt = w * w_rho * dr * dr;
                        for (ia, &ka) in k.iter().enumerate() {
                            let da = d[ia] * wt;
                            a.g[ka] += d[ia] * (w * w_rho * dr) * r;
                            let row = &mut a.h[ka * m..(ka + 1) * m];
                            for (ib, &kb) in k.iter().enumerate().skip(ia) {
                                row[kb] += da * d[ib];
                            }
                        }
                    }
                    a
                });
                sets.push(
                    parts
                        .into_iter()
                        .fold(Accumulator::new(m), Accumulator::add),
                );
            }
            per_frame.push((compact_pos, sets));
        }
        if self.weights.is_none() {
            let grad_sq: Vec<Vec<f64>> = per_frame
                .iter()
                .map(|(_, s)| s.iter().map(|a| a.grad_sq).collect())
                .collect();
            self.weights = Some(self.eq6_weights(&grad_sq));
        }
        let weights = self.weights.as_ref().expect("weights just computed");
        let mut hessian = self.structure(free);
        let mut gradient = DVector::zeros(n);
        let mut cost = 0.0;
        for (f, (compact_pos, sets)) in per_frame.iter().enumerate() {
            let m = compact_pos.len();
            for (j, acc) in sets.iter().enumerate() {
                let c2 = weights[f][j].powi(2);
                cost += c2 * acc.cost;
                // Each pair was added once, at (ka, kb) in list order.
                for ka in 0..m {
                    gradient[compact_pos[ka]] += c2 * acc.g[ka];
                    for kb in 0..m {
                        let v = acc.h[ka * m + kb];
                        if v != 0.0 {
                            hessian.add(compact_pos[ka], compact_pos[kb], c2 * v);
                        }
                    }
                }
            }
        }
        let is_shape: Vec<bool> = free.iter().map(|&i| i < self.layout.shape_len).collect();
        let diagonal = hessian.diagonal_entries();
        let mean_diagonal = |shape: bool| {
            let (sum, count) = (0..n)
                .filter(|&k| is_shape[k] == shape)
                .fold((0.0, 0usize), |(s, c), k| (s + diagonal[k], c + 1));
            sum / count.max(1) as f64
        };
        if let Some(prior) = self.prior.as_mut() {
            let (s_pose, s_shape) = *prior.stiffness.get_or_insert_with(|| {
                (
                    prior.pose_relative * mean_diagonal(false),
                    prior.shape_relative * mean_diagonal(true),
                )
            });
            let coefficients = self.model.layout().shape_coefficients();
            for (k, &i) in free.iter().enumerate() {
                let s = if is_shape[k] {
                    s_shape * prior_weight(coefficients[i].prior_sd)
                } else {
                    s_pose
                };
                if s == 0.0 {
                    continue;
                }
                let d = params[i] - prior.reference[i];
                hessian.add(k, k, s);
                gradient[k] += s * d;
                cost += 0.5 * s * d * d;
            }
        }
        if let Some(smooth) = self.smoothness.as_mut() {
            let s = *smooth
                .stiffness
                .get_or_insert_with(|| smooth.relative * mean_diagonal(false));
            let l = self.layout;
            for i in 0..l.pose_len {
                for f in 1..l.frames - 1 {
                    let g = [l.global(f - 1, i), l.global(f, i), l.global(f + 1, i)];
                    let r = params[g[0]] - 2.0 * params[g[1]] + params[g[2]];
                    cost += 0.5 * s * r * r;
                    const C: [f64; 3] = [1.0, -2.0, 1.0];
                    for a in 0..3 {
                        let pa = pos_of_global[g[a]];
                        if pa == usize::MAX {
                            continue;
                        }
                        gradient[pa] += s * C[a] * r;
                        for b in a..3 {
                            let pb = pos_of_global[g[b]];
                            if pb != usize::MAX {
                                hessian.add(pa, pb, s * C[a] * C[b]);
                            }
                        }
                    }
                }
            }
        }
        NormalEquations {
            hessian,
            gradient,
            cost,
        }
    }

    /// The zero normal matrix over `free`: one block per frame (its free pose
    /// parameters), the free shape coefficients as the border, neighbouring frames
    /// coupled up to two apart when the smoothness prior is on.
    fn structure(&self, free: &[usize]) -> BlockArrow {
        let l = &self.layout;
        let mut blocks = vec![Vec::new(); l.frames];
        let mut border = Vec::new();
        for (k, &i) in free.iter().enumerate() {
            if i < l.shape_len {
                border.push(k);
            } else {
                blocks[(i - l.shape_len) / l.pose_len].push(k);
            }
        }
        let bandwidth = if self.smoothness.is_some() { 2 } else { 0 };
        BlockArrow::new(blocks, border, bandwidth)
            .unwrap_or_else(|e| unreachable!("free indices are distinct: {e}"))
    }

    /// Marginal standard deviation of each free parameter at `params` (see
    /// [`solver::marginal_std`]), with the residual variance estimated robustly (median
    /// absolute weighted residual of the observations that touch the body, so that
    /// outliers do not inflate it).
    pub fn marginal_std(&mut self, params: &[f64], free: &[usize]) -> Vec<f64> {
        let ne = self.assemble(params, free);
        let weights = self.weights.clone().unwrap_or_default();
        let mut abs_r = Vec::new();
        for (f, frame) in self.frames.iter().enumerate() {
            let posed = PosedModel::from_params(self.model, &self.layout.frame_params(params, f));
            for (j, set) in frame.observations.iter().enumerate() {
                let c = weights[f][j];
                let mut scratch = Scratch::default();
                for i in 0..set.len() {
                    let lin = set.linearize(&posed, i, &mut scratch);
                    if lin.columns.is_empty() {
                        continue;
                    }
                    if let Some((r, _)) = residual_of(self.residual, set.target(), lin.value) {
                        abs_r.push((c * r * set.weight(i).sqrt()).abs());
                    }
                }
            }
        }
        if abs_r.is_empty() {
            return vec![f64::INFINITY; free.len()];
        }
        abs_r.sort_by(f64::total_cmp);
        let sigma = 1.4826 * abs_r[abs_r.len() / 2];
        let dense = NormalEquations {
            hessian: ne.hessian.to_dense(),
            gradient: ne.gradient,
            cost: ne.cost,
        };
        solver::marginal_std(&dense, sigma * sigma)
    }
}

impl Problem for FitProblem<'_> {
    type Matrix = BlockArrow;
    fn normal_equations(&mut self, params: &[f64], free: &[usize]) -> NormalEquations<BlockArrow> {
        self.assemble(params, free)
    }
}

/// The outcome of a fit.
#[derive(Debug, Clone)]
pub struct FitResult {
    /// The fitted parameters ([`SequenceLayout`]).
    pub params: Vec<f64>,
    /// One solver report per stage.
    pub stages: Vec<(Residual, Report)>,
    /// Per frame: fraction of the observations that should lie on the skin (points,
    /// silhouette rays) within `inlier_distance` of the fitted skin; NaN for a frame
    /// with none (only joint targets), which is not judged.
    pub inlier_fraction: Vec<f64>,
    /// Why the fit failed, when it did.
    pub failure: Option<FitFailure>,
    /// The Eq. 6 weights of the last stage (frame, set).
    pub weights: Vec<Vec<f64>>,
}

impl FitResult {
    /// Solver iterations over all stages.
    pub fn iterations(&self) -> usize {
        self.stages.iter().map(|s| s.1.iterations).sum()
    }
}

/// Why a fit is not to be trusted. Not converging within the iteration cap is not a
/// failure by itself (see the stage reports); these are.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum FitFailure {
    /// Nothing was free to fit.
    NothingFree,
    /// The cost or its derivatives were not finite at the start of a stage.
    NonFinite { initial_cost: f64 },
    /// Too few of a frame's points lie near the fitted skin.
    TooFewInliers {
        frame: usize,
        /// Fraction of the frame's points within `distance_m` of the skin.
        fraction: f64,
        needed: f64,
        distance_m: f64,
    },
}

impl std::fmt::Display for FitFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FitFailure::NothingFree => write!(f, "no free parameter"),
            FitFailure::NonFinite { initial_cost } => {
                write!(f, "the cost was not finite (initial cost {initial_cost})")
            }
            FitFailure::TooFewInliers {
                frame,
                fraction,
                needed,
                distance_m,
            } => write!(
                f,
                "frame {frame}: only {:.0} % of the points lie within {:.0} mm of the fitted skin (need {:.0} %)",
                fraction * 100.0,
                distance_m * 1e3,
                needed * 100.0
            ),
        }
    }
}

/// Skeleton depth of each global parameter (root translation 0, an angle its joint's
/// depth, shape `usize::MAX`).
fn param_depths(model: &Model, layout: &SequenceLayout) -> Vec<usize> {
    let skel = model.skeleton();
    let mut local = vec![usize::MAX; model.layout().len()];
    local[..TRANSLATION_LEN].fill(0);
    for (j, joint) in skel.joints().iter().enumerate() {
        for k in 0..joint.dofs.len() {
            local[model.layout().angle(joint.first_angle + k)] = skel.chain(j).len() - 1;
        }
    }
    let mut out = vec![usize::MAX; layout.len()];
    for f in 0..layout.frames {
        for (i, &d) in local.iter().enumerate() {
            if i < layout.pose_len {
                out[layout.global(f, i)] = d;
            }
        }
    }
    out
}

/// Fits `frames` from `init` (a [`SequenceLayout`] vector), freeing `free` (global
/// indices), through the stages of `options`, then hops out of local minima
/// ([`FitOptions::restarts`]).
pub fn fit(
    model: &Model,
    frames: &[Frame],
    init: &[f64],
    free: &[usize],
    options: &FitOptions,
) -> FitResult {
    let mut best = fit_stages(model, frames, init, init, free, options);
    if options.restarts == 0 || best.failure.is_some() {
        return best;
    }
    let layout = SequenceLayout::new(model, frames.len());
    let (lower, upper) = layout.bounds(model);
    let mut judge = FitProblem::new(model, frames, Residual::Field, None, options.parallel);
    judge.set_weights(best.weights.clone());
    let mut best_cost = judge.objective(&best.params);
    let mut rng = StdRng::seed_from_u64(RESTART_SEED);
    let angles: Vec<usize> = free
        .iter()
        .copied()
        .filter(|&i| {
            i >= layout.shape_len && (i - layout.shape_len) % layout.pose_len >= TRANSLATION_LEN
        })
        .collect();
    for _ in 0..options.restarts {
        let mut start = best.params.clone();
        for &i in &angles {
            let a = start[i] + rng.random_range(-1.0..=1.0) * options.restart_spread;
            start[i] = a.clamp(lower[i], upper[i]);
        }
        // The prior (if any) still holds the parameters near `init`.
        let candidate = fit_stages(model, frames, &start, init, free, options);
        if candidate.failure.is_some() {
            continue;
        }
        let cost = judge.objective(&candidate.params);
        if cost < best_cost {
            (best, best_cost) = (candidate, cost);
        }
    }
    best
}

/// Seed of the restarts' random moves.
const RESTART_SEED: u64 = 0x5eed;

/// One pass of [`fit`]'s stages from `init`, the prior holding parameters near
/// `reference`.
fn fit_stages(
    model: &Model,
    frames: &[Frame],
    init: &[f64],
    reference: &[f64],
    free: &[usize],
    options: &FitOptions,
) -> FitResult {
    let layout = SequenceLayout::new(model, frames.len());
    assert_eq!(
        init.len(),
        layout.len(),
        "initial parameters of the sequence layout"
    );
    let (lower, upper) = layout.bounds(model);
    let mut params = init.to_vec();
    let mut stages = Vec::new();
    let mut weights = Vec::new();
    let depth = param_depths(model, &layout);
    for stage in &options.stages {
        let stage_free: Vec<usize> = match stage.max_depth {
            None => free.to_vec(),
            Some(d) => free.iter().copied().filter(|&i| depth[i] <= d).collect(),
        };
        if stage_free.is_empty() {
            continue;
        }
        let mut problem = FitProblem::new(
            model,
            frames,
            stage.residual,
            stage.robust_scale,
            options.parallel,
        )
        .with_stride(stage.subsample)
        .with_prior(
            reference,
            options.prior_stiffness,
            options.shape_prior_stiffness,
        )
        .with_smoothness(options.smoothness);
        let report = solver::solve(
            &mut problem,
            &mut params,
            &stage_free,
            &lower,
            &upper,
            &stage.lm,
        );
        weights = problem.weights().map(<[_]>::to_vec).unwrap_or_default();
        stages.push((stage.residual, report));
    }
    let inlier_fraction: Vec<f64> = frames
        .iter()
        .enumerate()
        .map(|(f, frame)| {
            let local = layout.frame_params(&params, f);
            let posed = PosedModel::from_params(model, &local);
            let (mut inside, mut total) = (0usize, 0usize);
            for set in frame
                .observations
                .iter()
                .filter(|s| s.target() == Target::Level)
            {
                let step = options.inlier_subsample.max(1);
                let judged: Vec<usize> = (0..set.len()).step_by(step).collect();
                total += judged.len();
                let near = |i: &usize| set.skin_distance(&posed, *i) < options.inlier_distance;
                inside += if options.parallel {
                    judged.par_iter().filter(|i| near(i)).count()
                } else {
                    judged.iter().filter(|i| near(i)).count()
                };
            }
            if total == 0 {
                // Nothing that should lie on the skin (joint targets only): not judged.
                f64::NAN
            } else {
                inside as f64 / total as f64
            }
        })
        .collect();
    let failure = if free.is_empty() {
        Some(FitFailure::NothingFree)
    } else if let Some((_, r)) = stages
        .iter()
        .find(|(_, r)| r.termination == solver::Termination::NonFinite)
    {
        Some(FitFailure::NonFinite {
            initial_cost: r.initial_cost,
        })
    } else {
        inlier_fraction
            .iter()
            .enumerate()
            .find(|(_, q)| **q < options.min_inlier_fraction)
            .map(|(frame, &fraction)| FitFailure::TooFewInliers {
                frame,
                fraction,
                needed: options.min_inlier_fraction,
                distance_m: options.inlier_distance,
            })
    };
    FitResult {
        params,
        stages,
        inlier_fraction,
        failure,
        weights,
    }
}

/// A one-frame, pose-only fit of `observations` from `start` with `shape` held: the
/// plumbing of [`SequenceLayout`] for the common case. `free` lists parameters of the
/// model's one-frame layout to fit (every pose parameter when `None`). Returns the
/// fitted pose and the fit's report.
pub fn fit_pose(
    model: &Model,
    observations: &[&dyn ObservationSet],
    start: &Pose,
    shape: &Shape,
    free: Option<&[usize]>,
    options: &FitOptions,
) -> (Pose, FitResult) {
    let (pose, _, result) = fit_frame(model, observations, start, shape, free, &[], options);
    (pose, result)
}

/// [`fit_pose`] that also fits the shape coefficients `free_shape` (indices into
/// [`Shape::coefficients`]); returns the fitted pose and shape.
pub fn fit_frame(
    model: &Model,
    observations: &[&dyn ObservationSet],
    start: &Pose,
    shape: &Shape,
    free: Option<&[usize]>,
    free_shape: &[usize],
    options: &FitOptions,
) -> (Pose, Shape, FitResult) {
    let seq = SequenceLayout::new(model, 1);
    let all: Vec<usize> = (0..model.layout().pose_len()).collect();
    let mut free = seq.in_every_frame(free.unwrap_or(&all));
    // Shape coefficient k is global index k of a one-frame sequence.
    free.extend(free_shape.iter().copied().filter(|&k| k < seq.shape_len));
    free.sort_unstable();
    free.dedup();
    let frames = [Frame {
        observations: observations.to_vec(),
    }];
    let result = fit(
        model,
        &frames,
        &seq.assemble(&[start.to_params(shape)]),
        &free,
        options,
    );
    let (pose, fitted) = Pose::from_params(model.layout(), &seq.frame_params(&result.params, 0));
    (pose, fitted, result)
}
