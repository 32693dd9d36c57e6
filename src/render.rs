//! Pictures of meshes: a small z-buffer rasteriser with Lambert shading, so a person
//! can see a body (`softcap model picture`) and, later, fits drawn over images.
//!
//! Hand-written because what is needed is forty lines of triangle scan conversion with a
//! depth test; the 2-D drawing crates have no depth buffer and the 3-D ones bring a GPU
//! stack.

use image::{Rgb, RgbImage};
use nalgebra::{Matrix3, Point3, Vector3};

use crate::camera::Camera;
use crate::field::PosedModel;
use crate::mesh::TriMesh;

/// An orthographic view: image axes `right`, `up` and the direction `towards` the viewer.
#[derive(Debug, Clone, Copy)]
pub struct View {
    pub right: Vector3<f64>,
    pub up: Vector3<f64>,
    pub towards: Vector3<f64>,
}

impl View {
    /// Seen from the front of a y-up, z-forward body (its left on the image's right).
    pub fn front() -> View {
        View {
            right: Vector3::x(),
            up: Vector3::y(),
            towards: Vector3::z(),
        }
    }

    /// Seen from the body's left side (it faces the image's left... its front is −right).
    pub fn left_side() -> View {
        View {
            right: -Vector3::z(),
            up: Vector3::y(),
            towards: Vector3::x(),
        }
    }

    fn matrix(&self) -> Matrix3<f64> {
        Matrix3::from_rows(&[
            self.right.transpose(),
            self.up.transpose(),
            self.towards.transpose(),
        ])
    }
}

/// A colour per label, distinct for neighbours.
pub fn label_colour(label: u32) -> [f64; 3] {
    const PALETTE: [[f64; 3]; 8] = [
        [0.85, 0.55, 0.45],
        [0.45, 0.65, 0.85],
        [0.55, 0.80, 0.50],
        [0.90, 0.75, 0.40],
        [0.70, 0.55, 0.85],
        [0.45, 0.80, 0.80],
        [0.90, 0.60, 0.70],
        [0.65, 0.65, 0.65],
    ];
    PALETTE[(label as usize * 3) % PALETTE.len()]
}

/// Renders `mesh` in each view, side by side, each panel `height` pixels tall, on a
/// light background. All panels share one scale so sizes compare.
pub fn picture(mesh: &TriMesh, views: &[View], height: u32) -> RgbImage {
    let margin = 0.05;
    let projected: Vec<Vec<Vector3<f64>>> = views
        .iter()
        .map(|v| {
            let m = v.matrix();
            mesh.vertices.iter().map(|p| m * p.coords).collect()
        })
        .collect();
    let extent = |pts: &[Vector3<f64>], k: usize| {
        pts.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p[k]), hi.max(p[k]))
            })
    };
    let tallest = projected
        .iter()
        .map(|p| {
            let (lo, hi) = extent(p, 1);
            hi - lo
        })
        .fold(1e-6f64, f64::max);
    let scale = height as f64 * (1.0 - 2.0 * margin) / tallest;
    let widths: Vec<u32> = projected
        .iter()
        .map(|p| {
            let (lo, hi) = extent(p, 0);
            ((hi - lo) * scale + 2.0 * margin * height as f64).ceil() as u32
        })
        .collect();
    let mut img = RgbImage::from_pixel(
        widths.iter().sum::<u32>().max(1),
        height,
        Rgb([245, 245, 240]),
    );
    let mut x0 = 0u32;
    for (pts, &w) in projected.iter().zip(&widths) {
        let (xlo, _) = extent(pts, 0);
        let (_, yhi) = extent(pts, 1);
        let screen: Vec<Vector3<f64>> = pts
            .iter()
            .map(|p| {
                Vector3::new(
                    x0 as f64 + margin * height as f64 + (p.x - xlo) * scale,
                    margin * height as f64 + (yhi - p.y) * scale,
                    p.z,
                )
            })
            .collect();
        rasterise(&mut img, mesh, pts, &screen, x0, x0 + w);
        x0 += w;
    }
    img
}

/// Draws triangles with screen coordinates `screen` (x, y pixels; z depth, larger is
/// nearer) into columns `[x_from, x_to)` of `img`, flat-shaded per triangle by the
/// normal of its view-space (metric) vertices `view`.
fn rasterise(
    img: &mut RgbImage,
    mesh: &TriMesh,
    view: &[Vector3<f64>],
    screen: &[Vector3<f64>],
    x_from: u32,
    x_to: u32,
) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mut depth = vec![f64::NEG_INFINITY; w * h];
    // Light from the viewer's upper left, in view coordinates (x right, y up, z out).
    let light = Vector3::new(-0.4, 0.5, 1.0).normalize();
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| screen[i as usize]);
        let area = edge(&a, &b, &c);
        if area.abs() < 1e-12 {
            continue;
        }
        let [va, vb, vc] = t.map(|i| view[i as usize]);
        let normal = (vb - va).cross(&(vc - va));
        if normal.z <= 0.0 {
            continue; // faces away from the viewer
        }
        let shade = 0.3 + 0.7 * normal.normalize().dot(&light).max(0.0);
        let label = mesh.labels.as_ref().map_or(0, |l| l[t[0] as usize]);
        let colour = label_colour(label).map(|c| (c * shade * 255.0).clamp(0.0, 255.0) as u8);
        let xmin = a.x.min(b.x).min(c.x).floor().max(x_from as f64) as usize;
        let xmax = a.x.max(b.x).max(c.x).ceil().min(x_to as f64 - 1.0) as usize;
        let ymin = a.y.min(b.y).min(c.y).floor().max(0.0) as usize;
        let ymax = a.y.max(b.y).max(c.y).ceil().min(h as f64 - 1.0) as usize;
        for py in ymin..=ymax {
            for px in xmin..=xmax {
                let p = Vector3::new(px as f64 + 0.5, py as f64 + 0.5, 0.0);
                let w0 = edge(&b, &c, &p) / area;
                let w1 = edge(&c, &a, &p) / area;
                let w2 = 1.0 - w0 - w1;
                if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                    continue;
                }
                let z = w0 * a.z + w1 * b.z + w2 * c.z;
                let k = py * w + px;
                if z > depth[k] {
                    depth[k] = z;
                    img.put_pixel(px as u32, py as u32, Rgb(colour));
                }
            }
        }
    }
}

/// The silhouette of a mesh seen through a projection (`project` maps a world point to
/// pixel coordinates, column and row with integer values at pixel centres, or `None`
/// behind the camera): 255 where any triangle covers the pixel centre, 0 elsewhere.
pub fn silhouette(
    mesh: &TriMesh,
    width: u32,
    height: u32,
    project: impl Fn(&Point3<f64>) -> Option<nalgebra::Point2<f64>>,
) -> image::GrayImage {
    let mut img = image::GrayImage::new(width, height);
    let pixels: Vec<Option<nalgebra::Point2<f64>>> = mesh.vertices.iter().map(&project).collect();
    for t in &mesh.triangles {
        let [Some(a), Some(b), Some(c)] = t.map(|i| pixels[i as usize]) else {
            continue;
        };
        let [a, b, c] = [a, b, c].map(|p| Vector3::new(p.x, p.y, 0.0));
        let area = edge(&a, &b, &c);
        if area.abs() < 1e-12 {
            continue;
        }
        let xmin = a.x.min(b.x).min(c.x).floor().max(0.0) as i64;
        let xmax = a.x.max(b.x).max(c.x).ceil().min(width as f64 - 1.0) as i64;
        let ymin = a.y.min(b.y).min(c.y).floor().max(0.0) as i64;
        let ymax = a.y.max(b.y).max(c.y).ceil().min(height as f64 - 1.0) as i64;
        for py in ymin..=ymax {
            for px in xmin..=xmax {
                let p = Vector3::new(px as f64, py as f64, 0.0);
                let (w0, w1, w2) = (
                    edge(&b, &c, &p) / area,
                    edge(&c, &a, &p) / area,
                    edge(&a, &b, &p) / area,
                );
                if w0 >= 0.0 && w1 >= 0.0 && w2 >= 0.0 {
                    img.put_pixel(px as u32, py as u32, image::Luma([255]));
                }
            }
        }
    }
    img
}

/// The silhouettes (255 = body) of a posed model in several views `(camera, width,
/// height)`: its skin is meshed once on a `voxel` grid (metres; 8 mm agrees with 4 mm to
/// IoU 0.996) and rasterised through each camera.
pub fn model_silhouettes(
    posed: &PosedModel,
    views: &[(&Camera, u32, u32)],
    voxel: f64,
) -> Vec<image::GrayImage> {
    let skin = crate::mesh::extract(posed, &crate::mesh::MeshOptions { voxel });
    views
        .iter()
        .map(|(camera, w, h)| silhouette(&skin, *w, *h, |p| camera.project(p)))
        .collect()
}

/// `image` with the outline of `model` (a silhouette, 255 = body) drawn in green and,
/// when given, the outline of `observed` (a mask or a refined contour) in red: how well a
/// fit agrees with a view, at a glance.
pub fn overlay_outlines(
    image: &RgbImage,
    model: &image::GrayImage,
    observed: Option<&image::GrayImage>,
) -> RgbImage {
    let mut out = image.clone();
    let mut draw = |mask: &image::GrayImage, colour: [u8; 3]| {
        let (w, h) = mask.dimensions();
        for y in 0..h.min(out.height()) {
            for x in 0..w.min(out.width()) {
                let inside = |x: i64, y: i64| {
                    x >= 0
                        && y >= 0
                        && (x as u32) < w
                        && (y as u32) < h
                        && mask.get_pixel(x as u32, y as u32)[0] >= 128
                };
                let (xi, yi) = (x as i64, y as i64);
                if inside(xi, yi)
                    && !(inside(xi - 1, yi)
                        && inside(xi + 1, yi)
                        && inside(xi, yi - 1)
                        && inside(xi, yi + 1))
                {
                    out.put_pixel(x, y, Rgb(colour));
                }
            }
        }
    };
    if let Some(obs) = observed {
        draw(obs, [230, 40, 40]);
    }
    draw(model, [40, 230, 40]);
    out
}

/// `image` with `pixels` (e.g. a contour found in it) drawn as 3 × 3 dots of `colour`.
pub fn overlay_points(
    image: &RgbImage,
    pixels: &[nalgebra::Point2<f64>],
    colour: [u8; 3],
) -> RgbImage {
    let mut out = image.clone();
    let (w, h) = (out.width() as i64, out.height() as i64);
    for p in pixels {
        let (x, y) = (p.x.round() as i64, p.y.round() as i64);
        for (dx, dy) in (-1..=1).flat_map(|dx| (-1..=1).map(move |dy| (dx, dy))) {
            let (xx, yy) = (x + dx, y + dy);
            if xx >= 0 && yy >= 0 && xx < w && yy < h {
                out.put_pixel(xx as u32, yy as u32, Rgb(colour));
            }
        }
    }
    out
}

fn edge(a: &Vector3<f64>, b: &Vector3<f64>, p: &Vector3<f64>) -> f64 {
    (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x)
}

/// The world-space points of a mesh's bounding box (min, max corners).
pub fn bounds(mesh: &TriMesh) -> (Point3<f64>, Point3<f64>) {
    mesh.vertices.iter().fold(
        (
            Point3::from(Vector3::repeat(f64::INFINITY)),
            Point3::from(Vector3::repeat(f64::NEG_INFINITY)),
        ),
        |(lo, hi), v| (lo.inf(v), hi.sup(v)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_triangle_covers_its_area_and_nothing_else() {
        let mesh = TriMesh {
            vertices: vec![
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(1.0, 0.0, 0.0),
                Point3::new(0.0, 1.0, 0.0),
            ],
            triangles: vec![[0, 1, 2]],
            labels: None,
        };
        let img = picture(&mesh, &[View::front()], 200);
        let bg = Rgb([245, 245, 240]);
        let covered = img.pixels().filter(|p| **p != bg).count() as f64;
        // The triangle spans 180 px (90 % of the height): half of 180² pixels.
        let expected = 0.5 * 180.0 * 180.0;
        assert!(
            (covered - expected).abs() / expected < 0.03,
            "{covered} vs {expected}"
        );
    }
}
