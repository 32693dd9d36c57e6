//! The visual hull of a frame's masks: the points every camera sees inside its mask. Its
//! surface stands in for stereo points where a rig has no usable stereo pair (cameras
//! on a wide ring): it gives the fit a start and a coarse surface, which the silhouette
//! rays then sharpen. The hull contains the body and is larger than it where no camera
//! sees a concavity, so it is a weak observation.
//!
//! Hand-written: voxel carving is a projection test per voxel, which needs no crate.

use image::GrayImage;
use nalgebra::{Point3, Vector3};

use crate::camera::{Camera, closest_point_to_rays};

/// Tunables of [`visual_hull_surface`].
#[derive(Debug, Clone)]
pub struct HullOptions {
    /// Voxel edge, metres. Default 0.02.
    pub voxel: f64,
    /// Half the edge of the cube carved around the masks' common centre, metres.
    /// Default 1.5.
    pub half_extent: f64,
    /// At most this many surface points are returned (evenly thinned). Default 6,000.
    pub max_points: usize,
}

impl Default for HullOptions {
    fn default() -> Self {
        HullOptions {
            voxel: 0.02,
            half_extent: 1.5,
            max_points: 6000,
        }
    }
}

fn inside(mask: &GrayImage, camera: &Camera, p: &Point3<f64>) -> bool {
    camera.project(p).is_some_and(|px| {
        let (x, y) = (px.x.round(), px.y.round());
        x >= 0.0
            && y >= 0.0
            && x < mask.width() as f64
            && y < mask.height() as f64
            && mask.get_pixel(x as u32, y as u32)[0] >= 128
    })
}

/// The point closest (least squares) to the lines of sight through each mask's
/// centroid: the centre of the body all views see. `None` with fewer than two
/// non-empty masks or parallel lines of sight.
pub fn masks_centre(views: &[(&Camera, &GrayImage)]) -> Option<Point3<f64>> {
    let mut rays = Vec::with_capacity(views.len());
    for (camera, mask) in views {
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
        for (x, y, p) in mask.enumerate_pixels() {
            if p[0] >= 128 {
                sx += x as f64;
                sy += y as f64;
                n += 1;
            }
        }
        if n == 0 {
            continue;
        }
        rays.push(camera.ray(&nalgebra::Point2::new(sx / n as f64, sy / n as f64)));
    }
    closest_point_to_rays(&rays)
}

/// Surface voxels (centres, world frame, metres) of the visual hull of `views`: the
/// voxels of a cube around [`masks_centre`] that project inside every mask, and touch
/// one that does not. Empty when the masks have no common centre.
pub fn visual_hull_surface(
    views: &[(&Camera, &GrayImage)],
    options: &HullOptions,
) -> Vec<Point3<f64>> {
    let Some(centre) = masks_centre(views) else {
        return Vec::new();
    };
    let n = (2.0 * options.half_extent / options.voxel).ceil().max(1.0) as usize;
    let corner = centre - Vector3::repeat(options.half_extent);
    let at = |i: usize, j: usize, k: usize| {
        corner + Vector3::new(i as f64, j as f64, k as f64) * options.voxel
    };
    let index = |i: usize, j: usize, k: usize| (k * n + j) * n + i;
    let mut full = vec![false; n * n * n];
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let p = at(i, j, k);
                full[index(i, j, k)] = views.iter().all(|(c, m)| inside(m, c, &p));
            }
        }
    }
    let mut surface = Vec::new();
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                if !full[index(i, j, k)] {
                    continue;
                }
                let edge = i == 0 || j == 0 || k == 0 || i + 1 == n || j + 1 == n || k + 1 == n;
                let open = edge
                    || !full[index(i - 1, j, k)]
                    || !full[index(i + 1, j, k)]
                    || !full[index(i, j - 1, k)]
                    || !full[index(i, j + 1, k)]
                    || !full[index(i, j, k - 1)]
                    || !full[index(i, j, k + 1)];
                if open {
                    surface.push(at(i, j, k));
                }
            }
        }
    }
    let step = surface.len().div_ceil(options.max_points.max(1)).max(1);
    surface.into_iter().step_by(step).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::ring_cameras;

    /// The masks of a ball of radius `r` at `c` in each camera.
    fn ball_masks(cameras: &[Camera], c: Point3<f64>, r: f64) -> Vec<GrayImage> {
        cameras
            .iter()
            .map(|cam| {
                GrayImage::from_fn(480, 640, |x, y| {
                    let (o, d) = cam.ray(&nalgebra::Point2::new(x as f64, y as f64));
                    let oc = c - o;
                    let miss = (oc - d.as_ref() * oc.dot(&d)).norm();
                    image::Luma([if miss <= r { 255 } else { 0 }])
                })
            })
            .collect()
    }

    #[test]
    fn hull_of_a_ball_surrounds_it() {
        let centre = Point3::new(0.1, 0.9, -0.05);
        let cameras = ring_cameras(4, 3.0, 0.3, Point3::new(0.0, 0.95, 0.0)).unwrap();
        let masks = ball_masks(&cameras, centre, 0.3);
        let views: Vec<(&Camera, &GrayImage)> = cameras.iter().zip(&masks).collect();
        let found = masks_centre(&views).unwrap();
        assert!((found - centre).norm() < 0.01, "{found}");
        let surface = visual_hull_surface(&views, &HullOptions::default());
        assert!(surface.len() > 500);
        for p in &surface {
            let r = (p - centre).norm();
            // The hull of a ball seen from four sides contains it and bulges between
            // the views, by at most 1/cos(45°) here.
            assert!(r > 0.3 - 0.03 && r < 0.3 * 1.45, "{r}");
        }
    }
}
