//! Lines of sight: a camera saw a point of the skin, so nothing of the body lies between
//! the camera and that point (free space).
//!
//! Stereo points constrain only where the skin is, `F(x) = L`, not which side of the body
//! faces the camera: a body standing in front of the points, with its back skin on them,
//! fits them as well (and frontal silhouettes, which see no depth, do not object). For a
//! line of sight `o + t v` from the camera to a point at distance `d`, let `t_h` be where
//! the ray first enters the skin ([`Ray::entry_within`]); the residual (metres) is
//!
//! ```text
//! r = min(0, t_h − (d − m))        m: a margin for stereo noise
//! ```
//!
//! zero when the skin is not crossed before the point. Its derivative follows from
//! `F(o + t_h v; Θ) = L`: `∂t_h/∂Θ = −(∂F/∂Θ) / (∇ₓF · v)` at the entry point, so the fit
//! moves the body back along the line of sight, which a field residual at the entry
//! point (whose derivative is blind along the ray) cannot do.

use nalgebra::{Point3, Unit, Vector3};

use super::{Linearized, ObservationError, ObservationSet, Ray, Scratch, Target};
use crate::field::PosedModel;

/// The entry's slope `∇ₓF · v` is not taken below this fraction of `‖∇ₓF‖` (a ray that
/// grazes the skin would otherwise get an unbounded derivative).
const MIN_SLOPE: f64 = 0.1;

/// Lines of sight to seen points (kind `free_space`).
#[derive(Debug, Clone)]
pub struct SightLines {
    rays: Vec<Ray>,
    /// How far each ray must stay outside the skin: the point's distance less the margin.
    reach: Vec<f64>,
    lambda: f64,
}

impl SightLines {
    /// Lines from `eye` to each of `points`, stopping `margin` metres short of them.
    pub fn new(
        eye: Point3<f64>,
        points: &[Point3<f64>],
        margin: f64,
        source_name: &str,
    ) -> Result<SightLines, ObservationError> {
        let (mut rays, mut reach) = (Vec::new(), Vec::new());
        for p in points {
            let d: Vector3<f64> = p - eye;
            let length = d.norm();
            if length > margin && length.is_finite() {
                rays.push(Ray {
                    origin: eye,
                    direction: Unit::new_normalize(d),
                });
                reach.push(length - margin);
            }
        }
        if rays.is_empty() {
            return Err(ObservationError::NoRays {
                source_name: source_name.into(),
            });
        }
        Ok(SightLines {
            rays,
            reach,
            lambda: 1.0,
        })
    }

    /// Sets `λ_free_space` of Eq. 6.
    pub fn with_lambda(mut self, lambda: f64) -> Result<SightLines, ObservationError> {
        self.lambda = super::checked_lambda(lambda, "free_space")?;
        Ok(self)
    }

    pub fn rays(&self) -> &[Ray] {
        &self.rays
    }
}

impl ObservationSet for SightLines {
    fn kind(&self) -> &str {
        "free_space"
    }
    fn len(&self) -> usize {
        self.rays.len()
    }
    fn lambda(&self) -> f64 {
        self.lambda
    }
    fn target(&self) -> Target {
        Target::Residual
    }
    /// A body 10 cm in front of what was seen counts as a field residual of 1.
    fn residual_scale(&self) -> f64 {
        0.1
    }
    fn value(&self, posed: &PosedModel, i: usize) -> f64 {
        match self.rays[i].entry_within(posed, self.reach[i]) {
            Some((t, _)) => t - self.reach[i],
            None => 0.0,
        }
    }
    fn linearize<'s>(
        &self,
        posed: &PosedModel,
        i: usize,
        scratch: &'s mut Scratch,
    ) -> Linearized<'s> {
        scratch.columns.clear();
        scratch.derivatives.clear();
        let ray = &self.rays[i];
        let Some((t, s)) = ray.entry_within(posed, self.reach[i]) else {
            return Linearized {
                value: 0.0,
                columns: &scratch.columns,
                derivatives: &scratch.derivatives,
            };
        };
        let x = ray.point(t);
        let (_, g) = posed.segment_field_with_gradient(s, &x);
        let slope = g.dot(ray.direction.as_ref()).max(MIN_SLOPE * g.norm());
        if slope > 0.0 {
            posed.segment_sparse_row(s, &x, &mut scratch.derivatives);
            for d in scratch.derivatives.iter_mut() {
                *d /= -slope;
            }
            scratch.columns.extend_from_slice(posed.segment_columns(s));
        }
        Linearized {
            value: t - self.reach[i],
            columns: &scratch.columns,
            derivatives: &scratch.derivatives,
        }
    }
    fn skin_distance(&self, posed: &PosedModel, i: usize) -> f64 {
        self.value(posed, i).abs()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::{central_difference, compare_jacobians};
    use crate::model::Model;
    use crate::synthetic::{random_pose, sample_surface, visible_from};
    use rand::{SeedableRng, rngs::StdRng};

    #[test]
    fn lines_of_sight_see_a_body_in_front_and_their_jacobian_matches() {
        let mut rng = StdRng::seed_from_u64(8);
        let model = Model::human();
        let pose = random_pose(&model, &mut rng, 0.5, 0.0);
        let params = pose.to_params(&model.neutral_shape());
        let posed = PosedModel::from_params(&model, &params);
        let eye = Point3::new(0.3, 1.2, 3.0);
        let skin: Vec<Point3<f64>> = sample_surface(&posed, 200, &mut rng)
            .into_iter()
            .map(|p| p.0)
            .collect();
        // Points the camera sees: their lines are free. Points on the far side of the
        // body: their lines cross it, by about the body's depth.
        let (seen, hidden): (Vec<_>, Vec<_>) =
            skin.iter().partition(|p| visible_from(&posed, &eye, p));
        let free = SightLines::new(eye, &seen, 0.01, "seen").unwrap();
        // (A line that grazes the skin on its way may dip in by a few millimetres.)
        let clear = (0..free.len())
            .filter(|&i| free.value(&posed, i) == 0.0)
            .count();
        assert!(clear * 10 > free.len() * 9, "{clear} of {}", free.len());
        assert!((0..free.len()).all(|i| free.value(&posed, i) > -0.02));
        let blocked = SightLines::new(eye, &hidden, 0.01, "hidden").unwrap();
        let crossed = (0..blocked.len())
            .filter(|&i| blocked.value(&posed, i) < -0.02)
            .count();
        assert!(
            crossed * 10 > blocked.len() * 8,
            "{crossed} of {}",
            blocked.len()
        );
        let n = model.layout().len();
        let (mut analytic, mut numeric) = (Vec::new(), Vec::new());
        let mut scratch = Scratch::default();
        for i in (0..blocked.len()).filter(|&i| blocked.value(&posed, i) < -0.02) {
            let lin = blocked.linearize(&posed, i, &mut scratch);
            // Skip grazing entries, where the slope is clamped on purpose, and entries
            // where another segment's skin is about as near (there the first entry
            // switches segments: a kink, not a derivative).
            let (t, s) = blocked.rays[i]
                .entry_within(&posed, blocked.reach[i])
                .unwrap();
            let x = blocked.rays[i].point(t);
            let (_, g) = posed.segment_field_with_gradient(s, &x);
            let near_tie = (0..model.segments().len())
                .any(|o| o != s && posed.segment_field(o, &x) > 0.7 * crate::primitive::LEVEL);
            if near_tie || g.dot(blocked.rays[i].direction.as_ref()) < 2.0 * MIN_SLOPE * g.norm() {
                continue;
            }
            let mut row = vec![0.0; n];
            for (c, d) in lin.columns.iter().zip(lin.derivatives) {
                row[*c] += d;
            }
            analytic.extend(row);
            numeric.extend(central_difference(
                |q| blocked.value(&PosedModel::from_params(&model, q), i),
                &params,
                1e-7,
            ));
        }
        assert!(analytic.len() >= 10 * n, "{} rows", analytic.len() / n);
        let check = compare_jacobians(&analytic, &numeric, n);
        assert!(check.max_relative_error < 1e-6, "{check:?}");
    }
}
