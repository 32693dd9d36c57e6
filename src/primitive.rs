//! Ellipsoidal Gaussian metaballs (docs/method.md §1, paper Eqs. 3–4), in the frame of their
//! segment after the segment's shape scaling has been undone.
//!
//! For a point `z = D_s⁻¹ y` (`y` in the segment frame, `D_s = diag(width, length, width)`):
//!
//! ```text
//! u = diag(1/r) Uᵀ (z − c)      (Q_Θ)
//! d = uᵀ u                      (Eq. 4)
//! f = exp(−2 d)                 (Eq. 3)
//! ```
//!
//! An isolated primitive's surface `f = L = 0.5` lies at `d = ln 2 / 2`, i.e. at
//! `0.589 · r` along each semi-axis; `f < 1e-6` beyond `d = CUTOFF_D`, which bounds the
//! primitive. Primitives know nothing about the skeleton: the field module maps world
//! points into their frame.

use nalgebra::{Matrix3, Rotation3, Vector3};

/// The iso-level of the skin, `L` in Eq. 1.
pub const LEVEL: f64 = 0.5;

/// Beyond this normalised squared distance a primitive's field is below 1e-6 and is
/// treated as zero (`exp(−2 · 6.9) ≈ 1.0e-6`).
pub const CUTOFF_D: f64 = 6.9;

/// One ellipsoidal metaball: centre `c` (m), semi-axes `r` (m) and orientation `U`, all
/// in its segment's frame at unit shape coefficients.
/// Immutable: the fields the field evaluation caches (`A`, `b`) are derived from it.
#[derive(Debug, Clone, PartialEq)]
pub struct Metaball {
    centre: Vector3<f64>,
    radii: Vector3<f64>,
    orientation: Rotation3<f64>,
    /// `A = diag(1/r) Uᵀ`, so that `u = A z − b`.
    a: Matrix3<f64>,
    /// `b = A c`.
    b: Vector3<f64>,
}

impl Metaball {
    /// A metaball; `radii` must be positive (the model loader checks).
    pub fn new(centre: Vector3<f64>, radii: Vector3<f64>, orientation: Rotation3<f64>) -> Metaball {
        let inv_r = Matrix3::from_diagonal(&radii.map(|r| 1.0 / r));
        let a = inv_r * orientation.matrix().transpose();
        let b = a * centre;
        Metaball {
            centre,
            radii,
            orientation,
            a,
            b,
        }
    }

    /// Centre `c`, metres in the segment frame.
    pub fn centre(&self) -> &Vector3<f64> {
        &self.centre
    }

    /// Semi-axes `r`, metres.
    pub fn radii(&self) -> &Vector3<f64> {
        &self.radii
    }

    /// Orientation `U` in the segment frame.
    pub fn orientation(&self) -> &Rotation3<f64> {
        &self.orientation
    }

    /// `u = diag(1/r) Uᵀ (z − c)`.
    #[inline(always)]
    pub fn normalised(&self, z: &Vector3<f64>) -> Vector3<f64> {
        self.a * z - self.b
    }

    /// The field `f = exp(−2 uᵀu)`, zero beyond the cutoff.
    #[inline]
    pub fn field(&self, z: &Vector3<f64>) -> f64 {
        let u = self.normalised(z);
        let d = u.norm_squared();
        if d > CUTOFF_D { 0.0 } else { (-2.0 * d).exp() }
    }

    /// Field and its gradient with respect to `z`: `∇_z f = −4 f Aᵀ u`.
    #[inline(always)]
    pub fn field_with_gradient(&self, z: &Vector3<f64>) -> (f64, Vector3<f64>) {
        let u = self.normalised(z);
        let d = u.norm_squared();
        if d > CUTOFF_D {
            return (0.0, Vector3::zeros());
        }
        let f = (-2.0 * d).exp();
        (f, self.a.tr_mul(&u) * (-4.0 * f))
    }

    /// Half-extents of the axis-aligned box (in `z` space, around `centre`) that holds the
    /// cutoff ellipsoid `d ≤ CUTOFF_D`.
    pub fn cutoff_half_extents(&self) -> Vector3<f64> {
        let m = self.orientation.matrix();
        let s = CUTOFF_D.sqrt();
        Vector3::from_fn(|k, _| {
            s * (0..3)
                .map(|j| (m[(k, j)] * self.radii[j]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::rest_rotation_from_degrees;

    #[test]
    fn isolated_surface_at_0589_r() {
        let m = Metaball::new(
            Vector3::new(0.1, -0.2, 0.05),
            Vector3::new(0.05, 0.12, 0.08),
            rest_rotation_from_degrees([20.0, -35.0, 50.0]),
        );
        let k = (std::f64::consts::LN_2 / 2.0).sqrt();
        assert!((k - 0.5887).abs() < 1e-4);
        for j in 0..3 {
            let axis = m.orientation * Vector3::ith(j, 1.0);
            for sign in [-1.0, 1.0] {
                let z = m.centre + axis * (sign * k * m.radii[j]);
                assert!((m.field(&z) - LEVEL).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn gradient_matches_central_differences() {
        let m = Metaball::new(
            Vector3::new(0.0, 0.1, 0.0),
            Vector3::new(0.04, 0.1, 0.06),
            rest_rotation_from_degrees([10.0, 70.0, -30.0]),
        );
        let z = Vector3::new(0.02, 0.13, -0.01);
        let (_, g) = m.field_with_gradient(&z);
        let h = 1e-6;
        for k in 0..3 {
            let e = Vector3::ith(k, h);
            let fd = (m.field(&(z + e)) - m.field(&(z - e))) / (2.0 * h);
            assert!(
                (fd - g[k]).abs() <= 1e-7 * g.norm(),
                "{k}: {fd} vs {}",
                g[k]
            );
        }
    }

    #[test]
    fn cutoff_box_contains_the_cutoff_ellipsoid() {
        let m = Metaball::new(
            Vector3::zeros(),
            Vector3::new(0.03, 0.1, 0.05),
            rest_rotation_from_degrees([30.0, 40.0, 50.0]),
        );
        let half = m.cutoff_half_extents();
        let s = CUTOFF_D.sqrt();
        for i in 0..200 {
            let t = i as f64 * 0.37;
            let dir = Vector3::new(t.cos() * (0.7 * t).sin(), (t * 1.3).sin(), (0.7 * t).cos());
            let u = dir.normalize() * s;
            let z = m.orientation * u.component_mul(&m.radii);
            for k in 0..3 {
                assert!(z[k].abs() <= half[k] * (1.0 + 1e-12));
            }
        }
    }
}
