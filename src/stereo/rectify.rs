//! Rectification of a calibrated camera pair (Fusiello, Trucco & Verri, "A compact
//! algorithm for rectification of stereo pairs", MVA 2000), with lens distortion removed
//! in the same resampling.
//!
//! Both cameras keep their optical centres c₁, c₂ and are turned to one orientation
//! `R = [v₁ v₂ v₃]ᵀ` with v₁ = (c₂ − c₁)/|c₂ − c₁| (the baseline becomes the image x
//! axis), v₂ = k × v₁ for k the mean of the two old optical axes, v₃ = v₁ × v₂. They share
//! one distortion-free K with focal f = the mean focal of the two cameras and a principal
//! point chosen so the rectified image holds both original images (their borders mapped
//! through the new orientation). Epipolar lines are then image rows and a world point
//! at depth z (along v₃) has disparity `d = u_left − u_right = f b / z` > 0, b = |c₂ − c₁|.
//! A vertical baseline (camera 2 below camera 1) gives an image turned by 90°; nothing
//! else changes.
//!
//! Resampling maps each rectified pixel back to a source pixel through the original
//! camera (distortion included) and samples bilinearly; the maps are computed once per
//! pair and reused for every frame.

use image::GrayImage;
use nalgebra::{Matrix3, Point2, Point3, Rotation3, Vector3};
use rayon::prelude::*;

use super::ncc::DisparityBounds;
use super::{GreyImage, StereoError};
use crate::camera::Camera;

/// Largest rectified side as a multiple of the larger original side (guards against
/// nearly degenerate geometry producing huge images).
const MAX_SIZE_FACTOR: f64 = 2.0;
/// Samples per image border when bounding the rectified image.
const BORDER_SAMPLES: usize = 64;
/// Tolerances of [`RectifiedPair::from_rectified`].
const SAME_K: f64 = 1e-9;
const SAME_ROTATION: f64 = 1e-9;
const ON_X_AXIS: f64 = 1e-6;

/// How far a disparity search may stray from a predicted surface
/// ([`RectifiedPair::bounds_from_points`]), metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthMargin {
    /// Towards the camera: what stands in front of the predicted surface (a limb that
    /// moved towards the camera) is still found.
    pub near: f64,
    /// Away from the camera.
    pub far: f64,
    /// The depth range (near, far) of pixels no predicted point reaches; `None`
    /// excludes them.
    pub unreached: Option<(f64, f64)>,
}

impl DepthMargin {
    /// The same margin both ways; unreached pixels excluded.
    pub fn symmetric(margin: f64) -> DepthMargin {
        DepthMargin {
            near: margin,
            far: margin,
            unreached: None,
        }
    }
}

/// A rectified pair: the common geometry and the resampling maps of both images.
#[derive(Debug, Clone)]
pub struct RectifiedPair {
    /// Rectified image width and height, pixels.
    pub width: usize,
    pub height: usize,
    /// Shared focal length (pixels) and principal point of the rectified images.
    pub focal: f64,
    pub cx: f64,
    pub cy: f64,
    /// Baseline |c₂ − c₁|, metres.
    pub baseline: f64,
    /// World → rectified-camera rotation (shared by both cameras).
    pub rotation: Rotation3<f64>,
    /// Optical centre of the left camera, world frame.
    pub left_centre: Point3<f64>,
    /// Per rectified pixel: source pixel in the original left / right image (NaN outside).
    map_left: Vec<[f32; 2]>,
    map_right: Vec<[f32; 2]>,
}

fn border_pixels(w: usize, h: usize) -> Vec<Point2<f64>> {
    let (wf, hf) = ((w - 1) as f64, (h - 1) as f64);
    let mut out = Vec::with_capacity(4 * BORDER_SAMPLES);
    for i in 0..BORDER_SAMPLES {
        let t = i as f64 / (BORDER_SAMPLES - 1) as f64;
        out.push(Point2::new(t * wf, 0.0));
        out.push(Point2::new(t * wf, hf));
        out.push(Point2::new(0.0, t * hf));
        out.push(Point2::new(wf, t * hf));
    }
    out
}

impl RectifiedPair {
    /// Rectifies cameras `left` and `right` whose images are `left_size` and
    /// `right_size` (width, height) pixels. `names` only label errors.
    pub fn new(
        names: (&str, &str),
        left: &Camera,
        left_size: (usize, usize),
        right: &Camera,
        right_size: (usize, usize),
    ) -> Result<Self, StereoError> {
        let (c1, c2) = (left.centre(), right.centre());
        let b = c2 - c1;
        let baseline = b.norm();
        if baseline <= 1e-9 {
            return Err(StereoError::NoBaseline {
                left: names.0.into(),
                right: names.1.into(),
                baseline_m: baseline,
            });
        }
        let v1 = b / baseline;
        let axis_of = |c: &Camera| c.rotation().matrix().row(2).transpose();
        let k = axis_of(left) + axis_of(right);
        let v2 = k.cross(&v1);
        if v2.norm() < 1e-9 {
            return Err(StereoError::NotRectified {
                left: names.0.into(),
                right: names.1.into(),
                reason:
                    "the baseline is along the viewing direction; rows cannot be epipolar lines"
                        .into(),
            });
        }
        let v2 = v2.normalize();
        let v3 = v1.cross(&v2);
        let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[
            v1.transpose(),
            v2.transpose(),
            v3.transpose(),
        ]));
        let focal =
            0.25 * (left.k()[(0, 0)] + left.k()[(1, 1)] + right.k()[(0, 0)] + right.k()[(1, 1)]);
        // Bound both original images in the rectified image plane.
        let (mut umin, mut umax, mut vmin, mut vmax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for (cam, (w, h)) in [(left, left_size), (right, right_size)] {
            if w < 2 || h < 2 {
                return Err(StereoError::BadOption {
                    option: "image size",
                    message: format!("{w}x{h} is too small to rectify"),
                });
            }
            for px in border_pixels(w, h) {
                let n = cam.normalized_from_pixel(&px);
                let dir = rotation * (cam.rotation().inverse() * Vector3::new(n.x, n.y, 1.0));
                if dir.z <= 1e-6 {
                    continue;
                }
                let (u, v) = (focal * dir.x / dir.z, focal * dir.y / dir.z);
                umin = umin.min(u);
                umax = umax.max(u);
                vmin = vmin.min(v);
                vmax = vmax.max(v);
            }
        }
        let largest = left_size
            .0
            .max(left_size.1)
            .max(right_size.0)
            .max(right_size.1) as f64;
        let limit = MAX_SIZE_FACTOR * largest;
        if umax <= umin || vmax <= vmin {
            return Err(StereoError::NotRectified {
                left: names.0.into(),
                right: names.1.into(),
                reason: "the images do not face the common viewing direction".into(),
            });
        }
        // Clamp around the centre of the bounding box when the geometry is extreme.
        let clamp = |lo: f64, hi: f64| {
            if hi - lo > limit {
                let mid = 0.5 * (lo + hi);
                (mid - 0.5 * limit, mid + 0.5 * limit)
            } else {
                (lo, hi)
            }
        };
        let (umin, umax) = clamp(umin, umax);
        let (vmin, vmax) = clamp(vmin, vmax);
        // Pixel 0 sits on the bound; the tolerance absorbs rounding of the border rays.
        let (cx, cy) = (-umin, -vmin);
        let width = ((umax - umin) - 1e-6).ceil() as usize + 1;
        let height = ((vmax - vmin) - 1e-6).ceil() as usize + 1;
        let make_map = |cam: &Camera, (w, h): (usize, usize)| -> Vec<[f32; 2]> {
            let cam_from_rect = cam.rotation() * rotation.inverse();
            let mut map = vec![[f32::NAN; 2]; width * height];
            map.par_chunks_mut(width).enumerate().for_each(|(v, row)| {
                for (u, slot) in row.iter_mut().enumerate() {
                    let dir = Vector3::new((u as f64 - cx) / focal, (v as f64 - cy) / focal, 1.0);
                    let pc = Point3::from(cam_from_rect * dir);
                    if let Some(px) = cam.project_camera(&pc)
                        && px.x > -0.5
                        && px.y > -0.5
                        && px.x < w as f64 - 0.5
                        && px.y < h as f64 - 0.5
                    {
                        *slot = [px.x as f32, px.y as f32];
                    }
                }
            });
            map
        };
        let map_left = make_map(left, left_size);
        let map_right = make_map(right, right_size);
        Ok(RectifiedPair {
            width,
            height,
            focal,
            cx,
            cy,
            baseline,
            rotation,
            left_centre: c1,
            map_left,
            map_right,
        })
    }

    /// Checks that two cameras already form a rectified pair (same K, no distortion,
    /// same orientation, right camera on the left camera's +x axis) and describes them,
    /// with identity resampling maps.
    pub fn from_rectified(
        names: (&str, &str),
        left: &Camera,
        right: &Camera,
        size: (usize, usize),
    ) -> Result<Self, StereoError> {
        let fail = |reason: String| StereoError::NotRectified {
            left: names.0.into(),
            right: names.1.into(),
            reason,
        };
        if !left.is_distortion_free() || !right.is_distortion_free() {
            return Err(fail("lens distortion is not zero".into()));
        }
        let dk = (left.k() - right.k()).amax();
        if dk > SAME_K * left.k().amax() {
            return Err(fail(format!(
                "the intrinsic matrices differ by up to {dk} px"
            )));
        }
        let (k, fx, fy) = (left.k(), left.k()[(0, 0)], left.k()[(1, 1)]);
        if (fx - fy).abs() > SAME_K * fx || k[(0, 1)] != 0.0 {
            return Err(fail("K must have fx = fy and no skew".into()));
        }
        let angle = left.rotation().angle_to(right.rotation());
        if angle > SAME_ROTATION {
            return Err(fail(format!("orientations differ by {angle:e} rad")));
        }
        let b = left.rotation() * (right.centre() - left.centre());
        let baseline = b.norm();
        if baseline <= 0.0 || b.x <= 0.0 || b.y.abs().max(b.z.abs()) > ON_X_AXIS * baseline {
            return Err(fail(format!(
                "the baseline in the left camera frame is {:?} m, not along +x",
                [b.x, b.y, b.z]
            )));
        }
        let (w, h) = size;
        let identity: Vec<[f32; 2]> = (0..w * h)
            .map(|i| [(i % w) as f32, (i / w) as f32])
            .collect();
        Ok(RectifiedPair {
            width: w,
            height: h,
            focal: fx,
            cx: k[(0, 2)],
            cy: k[(1, 2)],
            baseline,
            rotation: *left.rotation(),
            left_centre: left.centre(),
            map_left: identity.clone(),
            map_right: identity,
        })
    }

    fn warp(&self, image: &GreyImage, map: &[[f32; 2]]) -> GreyImage {
        let data = map
            .iter()
            .map(|&[x, y]| {
                if x.is_nan() {
                    0.0
                } else {
                    image.bilinear(f64::from(x), f64::from(y)).unwrap_or(0.0)
                }
            })
            .collect();
        GreyImage {
            width: self.width,
            height: self.height,
            data,
        }
    }

    /// Resamples the left image into the rectified frame (0 outside the source).
    pub fn warp_left(&self, image: &GreyImage) -> GreyImage {
        self.warp(image, &self.map_left)
    }
    /// Resamples the right image into the rectified frame (0 outside the source).
    pub fn warp_right(&self, image: &GreyImage) -> GreyImage {
        self.warp(image, &self.map_right)
    }
    /// Resamples a left foreground mask (non-zero = inside), nearest neighbour.
    pub fn warp_left_mask(&self, mask: &GrayImage) -> Vec<bool> {
        self.map_left
            .iter()
            .map(|&[x, y]| {
                if x.is_nan() {
                    return false;
                }
                let (xi, yi) = (x.round() as i64, y.round() as i64);
                xi >= 0
                    && yi >= 0
                    && (xi as u32) < mask.width()
                    && (yi as u32) < mask.height()
                    && mask.get_pixel(xi as u32, yi as u32).0[0] > 0
            })
            .collect()
    }
    /// The source pixel in the original left image of a rectified pixel.
    pub fn left_source(&self, u: usize, v: usize) -> Option<Point2<f64>> {
        let [x, y] = *self.map_left.get(v * self.width + u)?;
        (!x.is_nan()).then(|| Point2::new(f64::from(x), f64::from(y)))
    }

    /// Disparity (pixels) of a point at depth `z` metres along the common axis.
    pub fn disparity_at_depth(&self, z: f64) -> f64 {
        self.focal * self.baseline / z
    }

    /// World point of rectified left pixel `(u, v)` with disparity `d` > 0.
    pub fn triangulate(&self, u: f64, v: f64, d: f64) -> Point3<f64> {
        let z = self.focal * self.baseline / d;
        let x = Vector3::new(
            (u - self.cx) * z / self.focal,
            (v - self.cy) * z / self.focal,
            z,
        );
        self.left_centre + self.rotation.inverse() * x
    }

    /// Per-pixel disparity bounds from a predicted surface (e.g. the body model of the
    /// previous frame, sampled as world points): each point is splatted into the
    /// rectified left image over a (2 `radius_px` + 1)² square, and every pixel gets the
    /// disparities of the depths it received, widened by `margin.near` metres towards the
    /// camera and `margin.far` away from it. Pixels no point reaches get the depths
    /// `margin.unreached` when given, else are excluded from matching.
    pub fn bounds_from_points(
        &self,
        points: &[Point3<f64>],
        margin: &DepthMargin,
        radius_px: usize,
    ) -> DisparityBounds {
        let (w, h) = (self.width, self.height);
        let mut near = vec![f64::INFINITY; w * h];
        let mut far = vec![f64::NEG_INFINITY; w * h];
        for p in points {
            let x = self.rotation * (p - self.left_centre);
            if x.z <= 0.0 {
                continue;
            }
            let u = self.focal * x.x / x.z + self.cx;
            let v = self.focal * x.y / x.z + self.cy;
            if !(u.is_finite() && v.is_finite()) {
                continue;
            }
            let (u, v, r) = (u.round() as i64, v.round() as i64, radius_px as i64);
            for yy in (v - r).max(0)..=(v + r).min(h as i64 - 1) {
                for xx in (u - r).max(0)..=(u + r).min(w as i64 - 1) {
                    let i = yy as usize * w + xx as usize;
                    near[i] = near[i].min(x.z);
                    far[i] = far[i].max(x.z);
                }
            }
        }
        let mut bounds = DisparityBounds::uniform(w, h, 0.0, 0.0);
        for i in 0..w * h {
            let (z_near, z_far) = if near[i] <= far[i] {
                (near[i] - margin.near, far[i] + margin.far)
            } else if let Some(range) = margin.unreached {
                range
            } else {
                bounds.min[i] = f32::INFINITY;
                bounds.max[i] = f32::NEG_INFINITY;
                continue;
            };
            let z_near = z_near.max(1e-6);
            bounds.min[i] = self.disparity_at_depth(z_far).floor() as f32;
            bounds.max[i] = self.disparity_at_depth(z_near).ceil() as f32;
        }
        bounds
    }

    /// Depth (metres, along the common viewing axis) of a world point.
    pub fn depth_of(&self, p: &Point3<f64>) -> f64 {
        (self.rotation * (p - self.left_centre)).z
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera(centre: Vector3<f64>, angles: Vector3<f64>, dist: [f64; 5]) -> Camera {
        let r = Rotation3::from_scaled_axis(angles);
        let k = Matrix3::new(500.0, 0.0, 319.5, 0.0, 505.0, 239.5, 0.0, 0.0, 1.0);
        Camera::new(k, dist, r, -(r * centre)).unwrap()
    }

    #[test]
    fn rectified_rows_are_epipolar_and_triangulation_is_exact() {
        let left = camera(
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(0.02, -0.05, 0.01),
            [-0.1, 0.02, 0.001, 0.0, 0.0],
        );
        let right = camera(
            Vector3::new(0.3, 0.01, -0.02),
            Vector3::new(-0.01, 0.04, -0.02),
            [0.05, 0.0, 0.0, 0.001, 0.0],
        );
        let pair = RectifiedPair::new(("a", "b"), &left, (640, 480), &right, (640, 480)).unwrap();
        let p = Point3::new(0.2, -0.1, 2.5);
        // Project in both rectified cameras by hand.
        let project = |c: Point3<f64>| {
            let x = pair.rotation * (p - c);
            (
                pair.focal * x.x / x.z + pair.cx,
                pair.focal * x.y / x.z + pair.cy,
            )
        };
        let (ul, vl) = project(pair.left_centre);
        let (ur, vr) = project(right.centre());
        assert!((vl - vr).abs() < 1e-9);
        let d = ul - ur;
        assert!(d > 0.0);
        let back = pair.triangulate(ul, vl, d);
        assert!((back - p).norm() < 1e-9, "{back:?}");
        // The map sends the rectified pixel to where the original camera sees p.
        let src = pair
            .left_source(ul.round() as usize, vl.round() as usize)
            .unwrap();
        let orig = left.project(&p).unwrap();
        assert!((src - orig).norm() < 2.0, "{src:?} vs {orig:?}");
    }

    #[test]
    fn prediction_bounds_reach_further_towards_the_camera_and_fill_unreached_pixels() {
        let left = camera(Vector3::zeros(), Vector3::zeros(), [0.0; 5]);
        let right = camera(Vector3::new(0.3, 0.0, 0.0), Vector3::zeros(), [0.0; 5]);
        let pair = RectifiedPair::new(("a", "b"), &left, (640, 480), &right, (640, 480)).unwrap();
        let p = Point3::new(0.0, 0.0, 2.0);
        let x = pair.rotation * (p - pair.left_centre);
        let (u, v) = (
            (pair.focal * x.x / x.z + pair.cx).round() as usize,
            (pair.focal * x.y / x.z + pair.cy).round() as usize,
        );
        let i = v * pair.width + u;
        let z = pair.depth_of(&p);
        let margin = DepthMargin {
            near: 0.5,
            far: 0.1,
            unreached: None,
        };
        let b = pair.bounds_from_points(&[p], &margin, 0);
        assert_eq!(b.max[i], pair.disparity_at_depth(z - 0.5).ceil() as f32);
        assert_eq!(b.min[i], pair.disparity_at_depth(z + 0.1).floor() as f32);
        let elsewhere = i + 10;
        assert!(
            b.min[elsewhere] > b.max[elsewhere],
            "unreached pixels are excluded"
        );
        let filled = pair.bounds_from_points(
            &[p],
            &DepthMargin {
                unreached: Some((1.0, 4.0)),
                ..margin
            },
            0,
        );
        assert_eq!(
            filled.min[elsewhere],
            pair.disparity_at_depth(4.0).floor() as f32
        );
        assert_eq!(
            filled.max[elsewhere],
            pair.disparity_at_depth(1.0).ceil() as f32
        );
    }

    #[test]
    fn non_rectified_cameras_are_rejected() {
        let left = camera(Vector3::zeros(), Vector3::zeros(), [0.0; 5]);
        let turned = camera(
            Vector3::new(0.3, 0.0, 0.0),
            Vector3::new(0.0, 0.1, 0.0),
            [0.0; 5],
        );
        let err =
            RectifiedPair::from_rectified(("a", "b"), &left, &turned, (640, 480)).unwrap_err();
        assert!(matches!(err, StereoError::NotRectified { .. }), "{err}");
        let same_place = camera(Vector3::zeros(), Vector3::zeros(), [0.0; 5]);
        assert!(
            RectifiedPair::new(("a", "b"), &left, (640, 480), &same_place, (640, 480)).is_err()
        );
    }
}
