//! The body inside every silhouette: points of the skin, carried by their segments, must
//! project inside each view's mask (docs/method.md §3, "Inside the silhouettes").
//!
//! A mask is the image of the whole body, so every point of every segment's skin lies
//! inside every view's silhouette, seen or hidden behind another part — no visibility
//! is needed. With `D_c` the signed distance (pixels) from a pixel to the outline of
//! view `c`'s mask (positive outside, negative inside, zero on the boundary between
//! mask and background pixels; bilinear between pixel centres) and `π_c` the camera's
//! projection, a skin sample `x_i(Θ)` gives
//!
//! ```text
//! r_ic = D_c(π_c(x_i(Θ))) − m      counted where positive (Target::AtMostZero)
//! ∂r/∂Θ = ∇D_c · ∂π_c/∂X · ∂x_i/∂Θ
//! ```
//!
//! with a margin `m` for the masks' pixel quantization. The samples are fixed points of
//! each segment's own surface `F_s = L` in the segment's model-file frame (`z`), where
//! that surface does not depend on pose or shape; they move with the segment's pose and
//! shape ([`PosedModel::point_with_jacobian`]), so the term is evaluated anew at every
//! iteration of a solve, unlike rays chosen once around a predicted pose. It pushes a
//! limb that stands outside a silhouette back in, however far out it is (the field's
//! residuals have a reach of centimetres); the contour rays keep pulling the outline
//! onto the silhouette's edge.
//!
//! Written here: it is a projection and a bilinear lookup per sample, on the model's own
//! kinematics.

use std::sync::Arc;

use image::GrayImage;
use nalgebra::{Point2, Point3, Vector2, Vector3};

use super::{Linearized, ObservationError, ObservationSet, Scratch, Target};
use crate::camera::Camera;
use crate::field::PosedModel;
use crate::mesh::{MeshOptions, extract};
use crate::model::Model;
use crate::primitive::LEVEL;

/// Signed distance (pixels) to a mask's outline at every pixel centre: positive outside
/// the mask, negative inside.
#[derive(Debug, Clone)]
pub struct SignedDistance {
    width: u32,
    height: u32,
    values: Vec<f32>,
}

/// The distance assigned beyond any mask pixel (a view whose mask is empty): far, but
/// finite.
const FAR_PX: f64 = 1e4;

impl SignedDistance {
    /// From a mask (foreground where the value is at least 128), by two Euclidean
    /// distance transforms (imageproc's, Felzenszwalb–Huttenlocher): the boundary lies
    /// halfway between a mask pixel and a background pixel, so a pixel next to it is at
    /// ±½.
    pub fn of_mask(mask: &GrayImage) -> SignedDistance {
        let (width, height) = mask.dimensions();
        let fg = GrayImage::from_fn(width, height, |x, y| {
            image::Luma([u8::from(mask.get_pixel(x, y)[0] >= 128) * 255])
        });
        let bg = GrayImage::from_fn(width, height, |x, y| {
            image::Luma([u8::from(fg.get_pixel(x, y)[0] == 0) * 255])
        });
        let to_fg = imageproc::distance_transform::euclidean_squared_distance_transform(&fg);
        let to_bg = imageproc::distance_transform::euclidean_squared_distance_transform(&bg);
        let values = (0..height)
            .flat_map(|y| (0..width).map(move |x| (x, y)))
            .map(|(x, y)| {
                let d = if fg.get_pixel(x, y)[0] == 0 {
                    to_fg.get_pixel(x, y)[0].sqrt() - 0.5
                } else {
                    0.5 - to_bg.get_pixel(x, y)[0].sqrt()
                };
                d.clamp(-FAR_PX, FAR_PX) as f32
            })
            .collect();
        SignedDistance {
            width,
            height,
            values,
        }
    }

    /// The distance at a pixel centre.
    pub fn at_pixel(&self, x: u32, y: u32) -> f64 {
        f64::from(self.values[(y * self.width + x) as usize])
    }

    /// The bilinear distance and its gradient at a point of the image (column, row;
    /// integer at pixel centres); `None` outside the pixel centres' hull, where the mask
    /// says nothing.
    pub fn sample(&self, p: &Point2<f64>) -> Option<(f64, Vector2<f64>)> {
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        if !(p.x >= 0.0 && p.y >= 0.0 && p.x <= w - 1.0 && p.y <= h - 1.0) {
            return None;
        }
        let (x0, y0) = (
            (p.x.floor() as u32).min(self.width.saturating_sub(2)),
            (p.y.floor() as u32).min(self.height.saturating_sub(2)),
        );
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (p.x - f64::from(x0), p.y - f64::from(y0));
        let (a, b, c, d) = (
            self.at_pixel(x0, y0),
            self.at_pixel(x1, y0),
            self.at_pixel(x0, y1),
            self.at_pixel(x1, y1),
        );
        let value =
            a * (1.0 - fx) * (1.0 - fy) + b * fx * (1.0 - fy) + c * (1.0 - fx) * fy + d * fx * fy;
        let gradient = Vector2::new(
            (b - a) * (1.0 - fy) + (d - c) * fy,
            (c - a) * (1.0 - fx) + (d - b) * fx,
        );
        Some((value, gradient))
    }
}

/// Points of every segment's own surface `F_s = L`, in the segment's model-file frame
/// `z`, about `spacing` apart: the parts of the skin the body shows at rest (a
/// segment's surface buried in its neighbour's flesh is left out).
#[derive(Debug, Clone)]
pub struct SkinSamples {
    /// `(segment, z)`.
    pub points: Vec<(usize, Vector3<f64>)>,
}

impl SkinSamples {
    /// Samples of `model`'s skin about `spacing` metres apart (a mesh of each segment's
    /// surface at rest, thinned to one vertex per `spacing`-cube of its frame).
    pub fn of(model: &Model, spacing: f64) -> SkinSamples {
        let posed = PosedModel::new(model, &model.rest_pose(), &model.neutral_shape());
        let mesh = extract(
            &posed,
            &MeshOptions {
                voxel: (spacing / 2.0).max(1e-3),
            },
        );
        let labels = mesh.labels.clone().unwrap_or_default();
        let mut taken = std::collections::BTreeSet::new();
        let mut points = Vec::new();
        let n_seg = model.segments().len();
        for (v, &s) in mesh.vertices.iter().zip(&labels) {
            let s = s as usize;
            // Onto the segment's own surface F_s = L, by Newton steps along its gradient.
            let mut x = *v;
            for _ in 0..4 {
                let (f, g) = posed.segment_field_with_gradient(s, &x);
                let n2 = g.norm_squared();
                if n2 < 1e-18 {
                    break;
                }
                x -= g * ((f - LEVEL) / n2);
            }
            // Buried: inside another segment's flesh at rest.
            if (0..n_seg).any(|t| t != s && posed.segment_field(t, &x) > LEVEL) {
                continue;
            }
            let v = &x;
            let (rotation, origin) = posed.segment_frame(s);
            // At the neutral shape the scaled frame is the model file's.
            let z = rotation.tr_mul(&(v.coords - origin));
            let cell = (s, (z / spacing).map(|c| c.floor() as i64));
            if taken.insert((cell.0, cell.1.x, cell.1.y, cell.1.z)) {
                points.push((s, z));
            }
        }
        SkinSamples { points }
    }
}

/// How far (pixels) a skin sample may project outside a mask before it counts: the
/// masks' pixel quantization.
pub const INSIDE_MARGIN_PX: f64 = 1.0;

/// Pixels outside the silhouette that count as a field residual of 1 (as keypoints').
const INSIDE_SCALE_PX: f64 = 40.0;

/// The skin inside every view's silhouette (kind `inside`): one observation per skin
/// sample and view.
#[derive(Debug, Clone)]
pub struct MaskInclusion {
    samples: Arc<SkinSamples>,
    views: Vec<(Camera, Arc<SignedDistance>)>,
    lambda: f64,
}

impl MaskInclusion {
    /// The samples in every view of `views` (camera and its mask's signed distance).
    pub fn new(
        samples: Arc<SkinSamples>,
        views: Vec<(Camera, Arc<SignedDistance>)>,
        source_name: &str,
    ) -> Result<MaskInclusion, ObservationError> {
        if samples.points.is_empty() || views.is_empty() {
            return Err(ObservationError::Empty {
                source_name: source_name.into(),
            });
        }
        Ok(MaskInclusion {
            samples,
            views,
            lambda: 1.0,
        })
    }

    /// Sets `λ` of Eq. 6.
    pub fn with_lambda(mut self, lambda: f64) -> Result<MaskInclusion, ObservationError> {
        self.lambda = super::checked_lambda(lambda, "inside")?;
        Ok(self)
    }

    fn split(&self, i: usize) -> (usize, usize) {
        (i % self.samples.points.len(), i / self.samples.points.len())
    }

    /// How far (pixels) each view's silhouette is exceeded at `posed`: for each view, the
    /// largest signed distance of any skin sample (≤ 0 when the body is inside), and of
    /// each segment (`[view][segment]`).
    pub fn protrusion(&self, posed: &PosedModel) -> Vec<Vec<f64>> {
        let n_seg = posed.model().segments().len();
        let points: Vec<(usize, Point3<f64>)> = self
            .samples
            .points
            .iter()
            .map(|(s, z)| (*s, posed.point(*s, z)))
            .collect();
        self.views
            .iter()
            .map(|(camera, distance)| {
                let mut worst = vec![f64::NEG_INFINITY; n_seg];
                for (s, x) in &points {
                    if let Some((d, _)) = camera.project(x).and_then(|p| distance.sample(&p)) {
                        worst[*s] = worst[*s].max(d);
                    }
                }
                worst
            })
            .collect()
    }
}

impl ObservationSet for MaskInclusion {
    fn kind(&self) -> &str {
        "inside"
    }
    fn len(&self) -> usize {
        self.samples.points.len() * self.views.len()
    }
    fn lambda(&self) -> f64 {
        self.lambda
    }
    fn target(&self) -> Target {
        Target::AtMostZero
    }
    fn residual_scale(&self) -> f64 {
        INSIDE_SCALE_PX
    }
    fn value(&self, posed: &PosedModel, i: usize) -> f64 {
        let (k, v) = self.split(i);
        let (s, z) = &self.samples.points[k];
        let (camera, distance) = &self.views[v];
        let x = posed.point(*s, z);
        camera
            .project(&x)
            .and_then(|p| distance.sample(&p))
            .map_or(0.0, |(d, _)| d - INSIDE_MARGIN_PX)
    }
    fn linearize<'s>(
        &self,
        posed: &PosedModel,
        i: usize,
        scratch: &'s mut Scratch,
    ) -> Linearized<'s> {
        let (k, v) = self.split(i);
        let (s, z) = &self.samples.points[k];
        let (camera, distance) = &self.views[v];
        let mut jacobian = Vec::new();
        let x = posed.point_with_jacobian(*s, z, &mut jacobian);
        scratch.columns.clear();
        scratch.derivatives.clear();
        let found = camera.project_with_jacobian(&x).and_then(|projection| {
            distance
                .sample(&projection.pixel)
                .map(|(d, g)| (d, g, projection.jacobian))
        });
        let Some((d, g, dpi)) = found else {
            return Linearized {
                value: 0.0,
                columns: &scratch.columns,
                derivatives: &scratch.derivatives,
            };
        };
        let row = g.transpose() * dpi;
        scratch.columns.extend_from_slice(posed.segment_columns(*s));
        scratch
            .derivatives
            .extend(jacobian.iter().map(|j| (row * j)[0]));
        Linearized {
            value: d - INSIDE_MARGIN_PX,
            columns: &scratch.columns,
            derivatives: &scratch.derivatives,
        }
    }
    fn skin_distance(&self, posed: &PosedModel, i: usize) -> f64 {
        self.value(posed, i).max(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::check_observation_set;
    use crate::synthetic::{random_pose, ring_cameras};
    use rand::{Rng, SeedableRng, rngs::StdRng};

    /// A disc mask: the signed distance is the distance to the circle, to a pixel.
    #[test]
    fn signed_distance_of_a_disc() {
        let (cx, cy, r) = (60.0, 50.0, 20.0);
        let mask = GrayImage::from_fn(120, 100, |x, y| {
            let d = ((f64::from(x) - cx).powi(2) + (f64::from(y) - cy).powi(2)).sqrt();
            image::Luma([if d <= r { 255 } else { 0 }])
        });
        let sd = SignedDistance::of_mask(&mask);
        for (x, y) in [
            (63.2, 47.9),
            (60.0, 20.0),
            (95.5, 50.2),
            (70.3, 61.7),
            (10.0, 90.0),
        ] {
            let truth = ((x - cx) * (x - cx) + (y - cy) * (y - cy)).sqrt() - r;
            let (d, g) = sd.sample(&Point2::new(x, y)).unwrap();
            assert!((d - truth).abs() < 1.0, "({x}, {y}): {d} vs {truth}");
            if truth.abs() > 3.0 {
                let radial = Vector2::new(x - cx, y - cy).normalize();
                assert!(g.normalize().dot(&radial) > 0.9, "({x}, {y}): {g}");
            }
        }
        assert!(sd.sample(&Point2::new(-1.0, 5.0)).is_none());
        assert!(sd.sample(&Point2::new(119.5, 5.0)).is_none());
    }

    #[test]
    fn samples_lie_on_the_skin_and_follow_pose_and_shape() {
        let model = Model::human();
        let samples = SkinSamples::of(&model, 0.03);
        assert!(samples.points.len() > 500, "{}", samples.points.len());
        let mut rng = StdRng::seed_from_u64(4);
        let pose = random_pose(&model, &mut rng, 0.5, 0.1);
        let shape = crate::pose::Shape {
            coefficients: (0..model.layout().shape_len())
                .map(|_| rng.random_range(0.85..1.2))
                .collect(),
        };
        let posed = PosedModel::new(&model, &pose, &shape);
        // Each sample stays on its own segment's surface whatever the pose and shape.
        for (s, z) in samples.points.iter().step_by(7) {
            let x = posed.point(*s, z);
            let f = posed.segment_field(*s, &x);
            assert!((f - LEVEL).abs() < 0.02, "segment {s}: F_s = {f}");
        }
    }

    #[test]
    fn inclusion_jacobian_matches_finite_differences() {
        let model = Model::human();
        let mut rng = StdRng::seed_from_u64(12);
        let cameras = ring_cameras(2, 3.0, 0.3, nalgebra::Point3::new(0.0, 0.95, 0.0)).unwrap();
        // A smooth "mask": the signed distance of a wide disc in each view.
        let disc = |cx: f64, cy: f64, r: f64| {
            let mask = GrayImage::from_fn(640, 480, |x, y| {
                let d = ((f64::from(x) - cx).powi(2) + (f64::from(y) - cy).powi(2)).sqrt();
                image::Luma([if d <= r { 255 } else { 0 }])
            });
            Arc::new(SignedDistance::of_mask(&mask))
        };
        let views = cameras
            .iter()
            .map(|c| (c.clone(), disc(300.0, 250.0, 90.0)))
            .collect();
        let samples = Arc::new(SkinSamples::of(&model, 0.06));
        let set = MaskInclusion::new(samples, views, "test").unwrap();
        let truth = random_pose(&model, &mut rng, 0.5, 0.05);
        let mut params = truth.to_params(&model.neutral_shape());
        let n = model.layout().pose_len();
        for c in &mut params[n..] {
            *c = rng.random_range(0.9..1.15);
        }
        let picked: Vec<usize> = (0..set.len()).step_by(23).collect();
        // The bilinear distance is smooth within a pixel cell, so central differences of
        // 1e-7 rarely straddle a cell edge; compared element by element.
        let (check, value_error) = check_observation_set(&set, &model, &params, &picked, 1e-7);
        assert!(value_error < 1e-9, "{value_error}");
        assert!(check.max_relative_error < 1e-5, "{check:?}");
    }
}
