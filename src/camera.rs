//! Calibrated pinhole cameras with OpenCV's 5-coefficient lens distortion.
//!
//! A world point `X` (metres) maps to camera coordinates `Xc = R X + t` (extrinsics are
//! world → camera), to normalized coordinates `(x, y) = (Xc.x / Xc.z, Xc.y / Xc.z)`, is
//! distorted by
//!
//! ```text
//! r² = x² + y²,   ρ = 1 + k1 r² + k2 r⁴ + k3 r⁶
//! x_d = x ρ + 2 p1 x y + p2 (r² + 2 x²)
//! y_d = y ρ + p1 (r² + 2 y²) + 2 p2 x y
//! ```
//!
//! and lands on pixel `(u, v) = (fx x_d + s y_d + cx, fy y_d + cy)`. This is exactly
//! `cv::projectPoints` with `dist = (k1, k2, p1, p2, k3)`, so calibrations made with
//! OpenCV, EasyMocap or ZJU-MoCap apply unchanged. The paper (Plänkers & Fua 2003, §4)
//! assumes calibrated cameras; this module is that assumption made concrete.
//!
//! Undistortion has no closed form; it is solved by Gauss–Newton on the 2×2 distortion
//! Jacobian, started at the distorted point (converges in a few iterations for any lens
//! OpenCV can calibrate).

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Point2, Point3, Rotation3, Unit, Vector2, Vector3};

/// Largest undistortion iteration count; a well-posed lens converges in < 10.
const UNDISTORT_ITERATIONS: usize = 30;
/// Undistortion stops when the distorted residual is below this (normalized units).
const UNDISTORT_TOLERANCE: f64 = 1e-14;
/// Smallest |det K| / (fx fy) considered invertible.
const SINGULAR_K: f64 = 1e-12;

/// Why a camera could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// K is not an upper-triangular intrinsic matrix with positive focal lengths.
    #[error("intrinsic matrix K is singular or not of the form [fx s cx; 0 fy cy; 0 0 1]: {k:?}")]
    SingularK { k: [f64; 9] },
    /// A coefficient is NaN or infinite.
    #[error("{what} contains a non-finite value: {values:?}")]
    NotFinite {
        what: &'static str,
        values: Vec<f64>,
    },
}

/// A calibrated pinhole camera with radial/tangential distortion.
///
/// Conventions (OpenCV's): camera axes x right, y down, z forward (the viewing
/// direction); extrinsics map **world → camera**: `Xc = camera_from_world · X`; lengths
/// in metres; pixel `(u, v) = (column, row)` with integer coordinates at pixel centres,
/// so the centre of a `W × H` image is `((W−1)/2, (H−1)/2)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    k: Matrix3<f64>,
    k_inv: Matrix3<f64>,
    /// OpenCV order: k1, k2, p1, p2, k3.
    dist: [f64; 5],
    rotation: Rotation3<f64>,
    translation: Vector3<f64>,
}

/// A projected pixel with its derivative with respect to the world point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Pixel (u, v).
    pub pixel: Point2<f64>,
    /// ∂(u, v)/∂X, pixels per metre.
    pub jacobian: Matrix2x3<f64>,
}

impl Camera {
    /// Builds a camera from K, distortion (k1 k2 p1 p2 k3) and the world → camera
    /// rotation and translation (metres).
    pub fn new(
        k: Matrix3<f64>,
        dist: [f64; 5],
        camera_from_world_rotation: Rotation3<f64>,
        camera_from_world_translation: Vector3<f64>,
    ) -> Result<Self, CameraError> {
        if k.iter().any(|v| !v.is_finite()) {
            return Err(CameraError::NotFinite {
                what: "K",
                values: k.transpose().iter().copied().collect(),
            });
        }
        if dist.iter().any(|v| !v.is_finite()) {
            return Err(CameraError::NotFinite {
                what: "distortion",
                values: dist.to_vec(),
            });
        }
        let r = camera_from_world_rotation.matrix();
        if r.iter()
            .chain(camera_from_world_translation.iter())
            .any(|v| !v.is_finite())
        {
            return Err(CameraError::NotFinite {
                what: "extrinsics",
                values: r
                    .iter()
                    .chain(camera_from_world_translation.iter())
                    .copied()
                    .collect(),
            });
        }
        let (fx, fy) = (k[(0, 0)], k[(1, 1)]);
        let shape_ok = k[(1, 0)] == 0.0
            && k[(2, 0)] == 0.0
            && k[(2, 1)] == 0.0
            && (k[(2, 2)] - 1.0).abs() < 1e-12
            && fx > 0.0
            && fy > 0.0;
        let k_inv = k.try_inverse();
        match k_inv {
            Some(k_inv) if shape_ok && (k.determinant() / (fx * fy)).abs() > SINGULAR_K => {
                Ok(Camera {
                    k,
                    k_inv,
                    dist,
                    rotation: camera_from_world_rotation,
                    translation: camera_from_world_translation,
                })
            }
            _ => {
                let mut values = [0.0; 9];
                for (i, v) in k.transpose().iter().enumerate() {
                    values[i] = *v;
                }
                Err(CameraError::SingularK { k: values })
            }
        }
    }

    /// A distortion-free camera with focal `f` pixels, principal point `(cx, cy)` and
    /// the given pose (world → camera).
    pub fn pinhole(
        f: f64,
        cx: f64,
        cy: f64,
        camera_from_world_rotation: Rotation3<f64>,
        camera_from_world_translation: Vector3<f64>,
    ) -> Result<Self, CameraError> {
        let k = Matrix3::new(f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0);
        Self::new(
            k,
            [0.0; 5],
            camera_from_world_rotation,
            camera_from_world_translation,
        )
    }

    /// The intrinsic matrix K (pixels).
    pub fn k(&self) -> &Matrix3<f64> {
        &self.k
    }
    /// Distortion coefficients in OpenCV order k1, k2, p1, p2, k3.
    pub fn distortion(&self) -> [f64; 5] {
        self.dist
    }
    /// True when all distortion coefficients are zero.
    pub fn is_distortion_free(&self) -> bool {
        self.dist.iter().all(|&v| v == 0.0)
    }
    /// World → camera rotation.
    pub fn rotation(&self) -> &Rotation3<f64> {
        &self.rotation
    }
    /// World → camera translation (metres).
    pub fn translation(&self) -> &Vector3<f64> {
        &self.translation
    }
    /// The optical centre in world coordinates, `−Rᵀ t`.
    pub fn centre(&self) -> Point3<f64> {
        Point3::from(-(self.rotation.inverse() * self.translation))
    }

    /// World point → camera coordinates.
    pub fn camera_from_world(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rotation * p.coords + self.translation)
    }
    /// Camera coordinates → world point.
    pub fn world_from_camera(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rotation.inverse() * (p.coords - self.translation))
    }

    /// Applies lens distortion to normalized coordinates.
    pub fn distort(&self, n: &Vector2<f64>) -> Vector2<f64> {
        let [k1, k2, p1, p2, k3] = self.dist;
        let (x, y) = (n.x, n.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        Vector2::new(
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// ∂(x_d, y_d)/∂(x, y) of [`Camera::distort`].
    pub fn distort_jacobian(&self, n: &Vector2<f64>) -> Matrix2<f64> {
        let [k1, k2, p1, p2, k3] = self.dist;
        let (x, y) = (n.x, n.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let g = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2); // ∂ρ/∂r²
        let cross = 2.0 * x * y * g + 2.0 * p1 * x + 2.0 * p2 * y;
        Matrix2::new(
            radial + 2.0 * x * x * g + 2.0 * p1 * y + 6.0 * p2 * x,
            cross,
            cross,
            radial + 2.0 * y * y * g + 6.0 * p1 * y + 2.0 * p2 * x,
        )
    }

    /// Removes lens distortion: the normalized point whose distortion is `d`.
    pub fn undistort(&self, d: &Vector2<f64>) -> Vector2<f64> {
        if self.is_distortion_free() {
            return *d;
        }
        let mut n = *d;
        for _ in 0..UNDISTORT_ITERATIONS {
            let r = self.distort(&n) - d;
            if r.norm() < UNDISTORT_TOLERANCE {
                break;
            }
            match self.distort_jacobian(&n).try_inverse() {
                Some(j_inv) => n -= j_inv * r,
                None => break,
            }
        }
        n
    }

    /// Distorted normalized coordinates → pixel.
    pub fn pixel_from_distorted(&self, d: &Vector2<f64>) -> Point2<f64> {
        let p = self.k * Vector3::new(d.x, d.y, 1.0);
        Point2::new(p.x, p.y)
    }
    /// Pixel → distorted normalized coordinates.
    pub fn distorted_from_pixel(&self, px: &Point2<f64>) -> Vector2<f64> {
        let p = self.k_inv * Vector3::new(px.x, px.y, 1.0);
        Vector2::new(p.x, p.y)
    }
    /// Pixel → undistorted normalized coordinates (the ray `(x, y, 1)` in camera frame).
    pub fn normalized_from_pixel(&self, px: &Point2<f64>) -> Vector2<f64> {
        self.undistort(&self.distorted_from_pixel(px))
    }
    /// Undistorted normalized coordinates → pixel.
    pub fn pixel_from_normalized(&self, n: &Vector2<f64>) -> Point2<f64> {
        self.pixel_from_distorted(&self.distort(n))
    }

    /// Projects a camera-frame point; `None` when it is not in front of the camera.
    pub fn project_camera(&self, pc: &Point3<f64>) -> Option<Point2<f64>> {
        if pc.z <= 0.0 {
            return None;
        }
        Some(self.pixel_from_normalized(&Vector2::new(pc.x / pc.z, pc.y / pc.z)))
    }

    /// Projects a world point to a pixel; `None` when it is behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        self.project_camera(&self.camera_from_world(p))
    }

    /// Projects a world point and returns ∂(u, v)/∂X beside the pixel.
    pub fn project_with_jacobian(&self, p: &Point3<f64>) -> Option<Projection> {
        let pc = self.camera_from_world(p);
        if pc.z <= 0.0 {
            return None;
        }
        let iz = 1.0 / pc.z;
        let n = Vector2::new(pc.x * iz, pc.y * iz);
        let d = self.distort(&n);
        let pixel = self.pixel_from_distorted(&d);
        let k2 = self.k.fixed_view::<2, 2>(0, 0).into_owned();
        let dn_dpc = Matrix2x3::new(iz, 0.0, -n.x * iz, 0.0, iz, -n.y * iz);
        let jacobian = k2 * self.distort_jacobian(&n) * dn_dpc * self.rotation.matrix();
        Some(Projection { pixel, jacobian })
    }

    /// The viewing ray through a pixel: origin (the optical centre) and unit direction,
    /// both in world coordinates.
    pub fn ray(&self, px: &Point2<f64>) -> (Point3<f64>, Unit<Vector3<f64>>) {
        let n = self.normalized_from_pixel(px);
        let dir = self.rotation.inverse() * Vector3::new(n.x, n.y, 1.0);
        (self.centre(), Unit::new_normalize(dir))
    }
}

/// The point closest, in least squares, to lines `origin + t · direction` (viewing
/// rays, world frame): the solution of `Σ (I − d dᵀ) x = Σ (I − d dᵀ) o`. `None` with
/// fewer than two lines, or when they are parallel.
pub fn closest_point_to_rays(rays: &[(Point3<f64>, Unit<Vector3<f64>>)]) -> Option<Point3<f64>> {
    if rays.len() < 2 {
        return None;
    }
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for (origin, dir) in rays {
        let m = Matrix3::identity() - dir.as_ref() * dir.transpose();
        a += m;
        b += m * origin.coords;
    }
    // Near-parallel lines leave `a` close to rank 2.
    let eig = a.symmetric_eigen();
    if eig.eigenvalues.min() < 1e-9 * eig.eigenvalues.max().max(f64::MIN_POSITIVE) {
        return None;
    }
    a.try_inverse().map(|inv| Point3::from(inv * b))
}

/// Central-difference ∂(u, v)/∂X of [`Camera::project`] with step `h` metres: the
/// checker for [`Camera::project_with_jacobian`]. `None` when a probe leaves the
/// camera's front half-space.
pub fn numeric_projection_jacobian(
    camera: &Camera,
    p: &Point3<f64>,
    h: f64,
) -> Option<Matrix2x3<f64>> {
    let mut j = Matrix2x3::zeros();
    for c in 0..3 {
        let mut plus = *p;
        let mut minus = *p;
        plus[c] += h;
        minus[c] -= h;
        let diff = (camera.project(&plus)? - camera.project(&minus)?) / (2.0 * h);
        j[(0, c)] = diff.x;
        j[(1, c)] = diff.y;
    }
    Some(j)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn generic_camera() -> Camera {
        let k = Matrix3::new(812.5, 0.7, 331.2, 0.0, 798.1, 241.9, 0.0, 0.0, 1.0);
        let dist = [-0.21, 0.08, 0.0012, -0.0009, -0.015];
        let r = Rotation3::from_scaled_axis(Vector3::new(0.3, -0.5, 0.2));
        Camera::new(k, dist, r, Vector3::new(0.1, -0.2, 3.0)).unwrap()
    }

    #[test]
    fn jacobian_matches_central_differences_with_distortion() {
        let cam = generic_camera();
        for p in [
            Point3::new(0.3, -0.2, 0.4),
            Point3::new(-0.7, 0.5, -0.3),
            Point3::new(0.9, 0.8, 1.1),
        ] {
            let analytic = cam.project_with_jacobian(&p).unwrap();
            let numeric = numeric_projection_jacobian(&cam, &p, 1e-6).unwrap();
            assert!((analytic.pixel - cam.project(&p).unwrap()).norm() < 1e-9);
            for r in 0..2 {
                for c in 0..3 {
                    let (a, n) = (analytic.jacobian[(r, c)], numeric[(r, c)]);
                    assert!(
                        (a - n).abs() <= 1e-6 * (1.0 + a.abs()),
                        "entry ({r},{c}): analytic {a}, numeric {n}"
                    );
                }
            }
        }
    }

    #[test]
    fn distort_jacobian_matches_central_differences() {
        let cam = generic_camera();
        let n = Vector2::new(0.31, -0.22);
        let j = cam.distort_jacobian(&n);
        let h = 1e-7;
        for c in 0..2 {
            let mut e = Vector2::zeros();
            e[c] = h;
            let num = (cam.distort(&(n + e)) - cam.distort(&(n - e))) / (2.0 * h);
            for r in 0..2 {
                assert!((j[(r, c)] - num[r]).abs() < 1e-7, "({r},{c})");
            }
        }
    }

    #[test]
    fn undistort_inverts_distort() {
        let cam = generic_camera();
        for n in [
            Vector2::new(0.0, 0.0),
            Vector2::new(0.4, -0.3),
            Vector2::new(-0.5, 0.45),
        ] {
            let back = cam.undistort(&cam.distort(&n));
            assert!((back - n).norm() < 1e-12, "{n:?} -> {back:?}");
        }
    }

    #[test]
    fn ray_passes_through_the_projected_point() {
        let cam = generic_camera();
        let p = Point3::new(0.25, 0.4, -0.35);
        let px = cam.project(&p).unwrap();
        let (o, d) = cam.ray(&px);
        let v = p - o;
        let off_ray = v - d.into_inner() * v.dot(&d);
        assert!(off_ray.norm() < 1e-9, "{}", off_ray.norm());
        let back = cam.world_from_camera(&cam.camera_from_world(&p));
        assert!((back - p).norm() < 1e-12);
    }

    #[test]
    fn point_behind_is_not_projected() {
        let cam =
            Camera::pinhole(500.0, 320.0, 240.0, Rotation3::identity(), Vector3::zeros()).unwrap();
        assert!(cam.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
        let px = cam.project(&Point3::new(0.1, -0.2, 2.0)).unwrap();
        assert!((px - Point2::new(345.0, 190.0)).norm() < 1e-12);
    }

    #[test]
    fn singular_k_is_rejected() {
        let k = Matrix3::new(0.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0);
        let err = Camera::new(k, [0.0; 5], Rotation3::identity(), Vector3::zeros()).unwrap_err();
        assert!(matches!(err, CameraError::SingularK { .. }));
        let k = Matrix3::new(500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, f64::NAN);
        assert!(Camera::new(k, [0.0; 5], Rotation3::identity(), Vector3::zeros()).is_err());
    }
}
