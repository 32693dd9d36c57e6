//! Silhouette rays (paper §4.2.2, docs/method.md §3): lines of sight through contour pixels,
//! which must graze the skin.
//!
//! For a ray `o + t v` (world frame, `v` unit), the observation's point is where the
//! field is largest along the ray, `x* = o + t* v`, `t* = argmax_t F(o + t v)`; the
//! residual is `F(x*) − L`, negative when the ray misses the body and positive when it
//! cuts through it. Because `∂F/∂t = 0` at `t*`, the derivative of `F(x*(Θ))` with
//! respect to the parameters is `∂F/∂Θ` at `x*` (envelope theorem): the way `x*` slides
//! along the ray costs nothing to first order. The tests check this against central
//! differences that re-run the search.
//!
//! The search treats each segment separately (its `F_s` is smooth): `F_s` is sampled
//! where the ray passes closest to the segment's 4 nearest metaballs (in their own
//! metric); the slope `∂F_s/∂t = ∇ₓF_s · v` is bracketed around the best sample (or, when
//! it cannot be, around the best of a scan at half the smallest metaball radius over the
//! segment's bounding sphere) and the bracket refined by a safeguarded secant search. The
//! segment whose maximum is largest gives `x*`; segments are visited in decreasing order
//! of an upper bound on their field along the ray, and the search stops where that bound
//! cannot beat the best maximum found (see [`Ray::peak`]).

use nalgebra::{Point3, Unit, Vector3};

use super::{Linearized, ObservationError, ObservationSet, Scratch, Target};
use crate::field::PosedModel;
use crate::primitive::LEVEL;

/// Peak candidates evaluated per segment: the closest approaches to this many metaballs.
const CANDIDATES: usize = 4;

/// Where a ray crosses one segment's bounding sphere, with a bound on its field there.
struct SegmentSpan {
    s: usize,
    t0: f64,
    t1: f64,
    bound: f64,
    /// Its metaballs' closest approaches, in the search's buffer.
    approaches: std::ops::Range<usize>,
}

/// A line of sight: origin (a camera centre) and unit direction, world frame, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    pub origin: Point3<f64>,
    pub direction: Unit<Vector3<f64>>,
}

/// Where the field peaks along a ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayPeak {
    /// `F_s(x*)`, 0 when the ray passes no segment.
    pub value: f64,
    /// Ray parameter of `x*` (m from the origin).
    pub t: f64,
    pub segment: Option<usize>,
}

impl Ray {
    pub fn point(&self, t: f64) -> Point3<f64> {
        self.origin + self.direction.as_ref() * t
    }

    /// The peak of `F = max_s F_s` along the ray.
    ///
    /// Segments are searched in decreasing order of an upper bound on their field along
    /// the ray, `Σ_j exp(−2 d_j)` with `d_j` the closest approach to metaball `j` (each
    /// term of Eq. 3 is largest there), and the search stops at the first segment whose
    /// bound cannot beat the best peak found: the result is the same as searching all.
    pub fn peak(&self, posed: &PosedModel) -> RayPeak {
        self.peak_within(posed, f64::INFINITY)
    }

    /// [`Ray::peak`] over the part of the ray with `t ≤ reach`.
    pub fn peak_within(&self, posed: &PosedModel, reach: f64) -> RayPeak {
        let mut best = RayPeak {
            value: 0.0,
            t: 0.0,
            segment: None,
        };
        let mut approaches = Vec::with_capacity(64);
        let mut reached = self.spans(posed, reach, &mut approaches);
        reached.sort_by(|a, b| b.bound.total_cmp(&a.bound));
        for span in &reached {
            if span.bound <= best.value {
                break;
            }
            let candidates = &mut approaches[span.approaches.clone()];
            if let Some((t, value)) = self.segment_peak(posed, span, candidates) {
                if value > best.value {
                    best = RayPeak {
                        value,
                        t,
                        segment: Some(span.s),
                    };
                }
            }
        }
        best
    }

    /// Where the ray first enters the skin (`F = L`) before `reach`: the ray parameter
    /// and the segment entered; `None` when it stays outside up to `reach`. Each segment
    /// whose field can reach `L` along the ray is searched for its peak, and the rising
    /// side before the peak bisected for the crossing.
    pub fn entry_within(&self, posed: &PosedModel, reach: f64) -> Option<(f64, usize)> {
        let mut approaches = Vec::with_capacity(64);
        let mut reached = self.spans(posed, reach, &mut approaches);
        reached.sort_by(|a, b| a.t0.total_cmp(&b.t0));
        let mut best: Option<(f64, usize)> = None;
        for span in &reached {
            if span.bound <= LEVEL || best.is_some_and(|b| span.t0 >= b.0) {
                continue;
            }
            let candidates = &mut approaches[span.approaches.clone()];
            let Some((t_peak, f_peak)) = self.segment_peak(posed, span, candidates) else {
                continue;
            };
            if f_peak <= LEVEL {
                continue;
            }
            let f = |t: f64| posed.segment_field(span.s, &self.point(t)) - LEVEL;
            let (mut lo, mut hi) = (span.t0, t_peak);
            let entry = if f(lo) >= 0.0 {
                lo
            } else {
                // Bisection to a micrometre, then Newton steps (kept in the bracket) to
                // machine precision, so that the entry is a smooth function of the pose.
                while hi - lo > 1e-6 {
                    let mid = 0.5 * (lo + hi);
                    if f(mid) >= 0.0 {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                }
                let mut t = hi;
                for _ in 0..8 {
                    let (v, g) = posed.segment_field_with_gradient(span.s, &self.point(t));
                    let slope = g.dot(self.direction.as_ref());
                    if slope <= 0.0 {
                        break;
                    }
                    let next = t - (v - LEVEL) / slope;
                    if !(next >= lo && next <= hi) || (next - t).abs() < 1e-15 {
                        t = if next >= lo && next <= hi { next } else { t };
                        break;
                    }
                    t = next;
                }
                t
            };
            if best.is_none_or(|b| entry < b.0) {
                best = Some((entry, span.s));
            }
        }
        best
    }

    /// The segments whose bounding spheres the ray crosses before `reach`, with a bound
    /// on each segment's field along the ray; their metaballs' closest approaches are
    /// appended to `approaches`.
    fn spans(
        &self,
        posed: &PosedModel,
        reach: f64,
        approaches: &mut Vec<(f64, f64)>,
    ) -> Vec<SegmentSpan> {
        let v = *self.direction.as_ref();
        let mut reached: Vec<SegmentSpan> = Vec::with_capacity(8);
        for s in 0..posed.model().segments().len() {
            let Some((centre, radius)) = posed.segment_sphere(s) else {
                continue;
            };
            let oc = centre - self.origin;
            let along = oc.dot(&v);
            let miss2 = oc.norm_squared() - along * along;
            if miss2 >= radius * radius {
                continue;
            }
            let half = (radius * radius - miss2).sqrt();
            let (t0, t1) = ((along - half).max(0.0), (along + half).min(reach));
            if t1 <= t0 {
                continue;
            }
            let first = approaches.len();
            posed.segment_closest_approaches(s, &self.origin, &v, approaches);
            let bound: f64 = approaches[first..].iter().map(|a| (-2.0 * a.1).exp()).sum();
            if bound > 0.0 {
                reached.push(SegmentSpan {
                    s,
                    t0,
                    t1,
                    bound,
                    approaches: first..approaches.len(),
                });
            }
        }
        reached
    }

    /// The peak of `F_s` along the ray inside segment `span.s`'s bounding sphere, given
    /// the closest approaches to its metaballs.
    fn segment_peak(
        &self,
        posed: &PosedModel,
        span: &SegmentSpan,
        candidates: &mut [(f64, f64)],
    ) -> Option<(f64, f64)> {
        let SegmentSpan { s, t0, t1, .. } = *span;
        // Candidates: where the ray passes closest to each metaball, then a bracket of
        // the slope around the best one; a dense scan where no bracket is found.
        let v_vec = *self.direction.as_ref();
        let slope = |t: f64| {
            posed
                .segment_field_with_gradient(s, &self.point(t))
                .1
                .dot(&v_vec)
        };
        // The metaballs the ray passes closest to (in their own metric) decide the peak.
        candidates.sort_by(|a, b| a.1.total_cmp(&b.1));
        let (mut best_t, mut best_f) = (t0, -1.0);
        for &(t, _) in candidates.iter().take(CANDIDATES) {
            let t = t.clamp(t0, t1);
            let f = posed.segment_field(s, &self.point(t));
            if f > best_f {
                (best_t, best_f) = (t, f);
            }
        }
        if best_f <= 0.0 {
            return None;
        }
        let delta = 0.25 * posed.segment_min_radius(s);
        let (lo, hi) = ((best_t - delta).max(t0), (best_t + delta).min(t1));
        let (g_lo, g_hi) = (slope(lo), slope(hi));
        let bracket = if g_lo >= 0.0 && g_hi <= 0.0 {
            Some((lo, hi, g_lo, g_hi))
        } else {
            self.scan_bracket(posed, s, t0, t1, &slope)
        };
        let Some((mut lo, mut hi, mut g_lo, mut g_hi)) = bracket else {
            // The peak sits at an end of the interval (the field still rises there).
            return Some((best_t, best_f));
        };
        let mut t = 0.5 * (lo + hi);
        for _ in 0..60 {
            // Secant on the slope, falling back to bisection when it leaves the bracket.
            let secant = if g_lo != g_hi {
                lo - g_lo * (hi - lo) / (g_hi - g_lo)
            } else {
                0.5 * (lo + hi)
            };
            t = if secant > lo && secant < hi {
                secant
            } else {
                0.5 * (lo + hi)
            };
            let g = slope(t);
            if g.abs() < 1e-12 || hi - lo < 1e-8 {
                break;
            }
            if g > 0.0 {
                lo = t;
                g_lo = g;
            } else {
                hi = t;
                g_hi = g;
            }
        }
        Some((t, posed.segment_field(s, &self.point(t))))
    }

    /// Dense scan of `F_s` over `[t0, t1]` at half the segment's smallest metaball radius;
    /// the slope bracket `(lo, hi, slope(lo), slope(hi))` around the best sample, or `None`
    /// when the best sample is at an end of the interval.
    fn scan_bracket(
        &self,
        posed: &PosedModel,
        s: usize,
        t0: f64,
        t1: f64,
        slope: &impl Fn(f64) -> f64,
    ) -> Option<(f64, f64, f64, f64)> {
        let step = 0.5 * posed.segment_min_radius(s);
        let n = ((t1 - t0) / step).ceil().max(1.0) as usize;
        let at = |k: usize| t0 + (t1 - t0) * k as f64 / n as f64;
        let best = (0..=n)
            .map(|k| (k, posed.segment_field(s, &self.point(at(k)))))
            .fold((0, -1.0), |b, c| if c.1 > b.1 { c } else { b })
            .0;
        let (lo, hi) = (at(best.saturating_sub(1)), at((best + 1).min(n)));
        let (g_lo, g_hi) = (slope(lo), slope(hi));
        (g_lo >= 0.0 && g_hi <= 0.0).then_some((lo, hi, g_lo, g_hi))
    }
}

/// Silhouette rays of one type: contour rays that must graze the skin (`F(x*) = L`), or
/// background rays that must stay outside it (`F(x*) ≤ L`).
#[derive(Debug, Clone)]
pub struct RaySet {
    rays: Vec<Ray>,
    kind: &'static str,
    target: Target,
    lambda: f64,
}

impl RaySet {
    /// Contour rays (kind `silhouette`).
    pub fn contour(rays: Vec<Ray>, source_name: &str) -> Result<RaySet, ObservationError> {
        RaySet::new(rays, "silhouette", Target::Level, source_name)
    }

    /// Background rays that must miss the body (kind `background`).
    pub fn background(rays: Vec<Ray>, source_name: &str) -> Result<RaySet, ObservationError> {
        RaySet::new(rays, "background", Target::AtMostLevel, source_name)
    }

    fn new(
        rays: Vec<Ray>,
        kind: &'static str,
        target: Target,
        source_name: &str,
    ) -> Result<RaySet, ObservationError> {
        if rays.is_empty() {
            return Err(ObservationError::NoRays {
                source_name: source_name.into(),
            });
        }
        Ok(RaySet {
            rays,
            kind,
            target,
            lambda: 1.0,
        })
    }

    /// Sets `λ` of Eq. 6.
    pub fn with_lambda(mut self, lambda: f64) -> Result<RaySet, ObservationError> {
        self.lambda = super::checked_lambda(lambda, self.kind)?;
        Ok(self)
    }

    pub fn rays(&self) -> &[Ray] {
        &self.rays
    }
}

impl ObservationSet for RaySet {
    fn kind(&self) -> &str {
        self.kind
    }
    fn len(&self) -> usize {
        self.rays.len()
    }
    fn lambda(&self) -> f64 {
        self.lambda
    }
    fn target(&self) -> Target {
        self.target
    }
    fn value(&self, posed: &PosedModel, i: usize) -> f64 {
        self.rays[i].peak(posed).value
    }
    fn linearize<'s>(
        &self,
        posed: &PosedModel,
        i: usize,
        scratch: &'s mut Scratch,
    ) -> Linearized<'s> {
        let ray = &self.rays[i];
        let peak = ray.peak(posed);
        scratch.columns.clear();
        scratch.derivatives.clear();
        if let Some(s) = peak.segment {
            posed.segment_sparse_row(s, &ray.point(peak.t), &mut scratch.derivatives);
            scratch.columns.extend_from_slice(posed.segment_columns(s));
        }
        Linearized {
            value: peak.value,
            columns: &scratch.columns,
            derivatives: &scratch.derivatives,
        }
    }
    /// `|F(x*) − L| / ‖∇ₓF‖` at the peak (the gradient is across the ray there).
    fn skin_distance(&self, posed: &PosedModel, i: usize) -> f64 {
        let ray = &self.rays[i];
        let peak = ray.peak(posed);
        let Some(s) = peak.segment else {
            return f64::INFINITY;
        };
        let (f, g) = posed.segment_field_with_gradient(s, &ray.point(peak.t));
        let n = g.norm();
        if n > 1e-12 {
            (f - crate::primitive::LEVEL).abs() / n
        } else {
            f64::INFINITY
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::{central_difference, compare_jacobians};
    use crate::model::Model;
    use crate::synthetic::{random_direction, random_pose, sample_surface};
    use rand::{Rng, SeedableRng, rngs::StdRng};

    /// Rays that pass near the skin: through a skin point, in a direction tangent to the
    /// skin there, moved off it by up to 1 cm either way.
    fn grazing_rays(posed: &PosedModel, n: usize, rng: &mut StdRng) -> Vec<Ray> {
        sample_surface(posed, n, rng)
            .into_iter()
            .map(|(p, _)| {
                let (_, g) = posed.field_with_gradient(&p);
                let normal = g.normalize();
                let tangent = normal.cross(&random_direction(rng)).normalize();
                let through = p - normal * rng.random_range(-0.01..0.01);
                Ray {
                    origin: through - tangent * 2.0,
                    direction: Unit::new_normalize(tangent),
                }
            })
            .collect()
    }

    #[test]
    fn peak_is_a_maximum_along_the_ray() {
        let model = Model::human();
        let mut rng = StdRng::seed_from_u64(4);
        let posed = PosedModel::new(
            &model,
            &random_pose(&model, &mut rng, 0.6, 0.0),
            &model.neutral_shape(),
        );
        for ray in grazing_rays(&posed, 40, &mut rng) {
            let peak = ray.peak(&posed);
            let s = peak.segment.expect("a grazing ray meets the body");
            assert!(peak.value > 0.1, "{peak:?}");
            for dt in [-0.01, -0.001, 0.001, 0.01] {
                assert!(posed.segment_field(s, &ray.point(peak.t + dt)) <= peak.value + 1e-12);
            }
            // The dense scan agrees: no sample along the ray beats the peak.
            for k in 0..2000 {
                assert!(posed.field(&ray.point(k as f64 * 0.002)).value <= peak.value + 1e-9);
            }
        }
    }

    #[test]
    fn ray_jacobian_matches_finite_differences_with_the_search_rerun() {
        let mut rng = StdRng::seed_from_u64(6);
        for model in [Model::human(), Model::quadruped()] {
            let pose = random_pose(&model, &mut rng, 0.8, 0.1);
            let mut params = pose.to_params(&model.neutral_shape());
            let n_pose = model.layout().pose_len();
            for c in params[n_pose..].iter_mut() {
                *c = rng.random_range(0.85..1.2);
            }
            let posed = PosedModel::from_params(&model, &params);
            let rays = grazing_rays(&posed, 25, &mut rng);
            let set = RaySet::contour(rays, "test").unwrap();
            let n = model.layout().len();
            let mut analytic = Vec::new();
            let mut numeric = Vec::new();
            let mut scratch = Scratch::default();
            for i in 0..set.len() {
                let lin = set.linearize(&posed, i, &mut scratch);
                let mut row = vec![0.0; n];
                for (c, d) in lin.columns.iter().zip(lin.derivatives) {
                    row[*c] += d;
                }
                analytic.extend(row);
                numeric.extend(central_difference(
                    |q| {
                        set.rays()[i]
                            .peak(&PosedModel::from_params(&model, q))
                            .value
                    },
                    &params,
                    1e-6,
                ));
            }
            let check = compare_jacobians(&analytic, &numeric, n);
            assert!(check.max_relative_error < 1e-6, "{}: {check:?}", model.name);
        }
    }

    #[test]
    fn rays_missing_the_body_have_no_segment() {
        let model = Model::human();
        let posed = PosedModel::new(&model, &model.rest_pose(), &model.neutral_shape());
        let ray = Ray {
            origin: Point3::new(5.0, 5.0, 5.0),
            direction: Unit::new_normalize(Vector3::new(1.0, 0.0, 0.0)),
        };
        assert_eq!(ray.peak(&posed).segment, None);
        assert!(RaySet::contour(vec![], "empty contour").is_err());
    }
}
