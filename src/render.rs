//! Pictures of meshes: a small z-buffer rasteriser with Lambert shading, so a person
//! can see a body (`softcap model picture`) and how a fit sits on the images: its
//! outline ([`overlay_outlines`]) or the posed skin itself, shaded and semi-transparent
//! ([`overlay_shaded`], as in the figures of Plänkers & Fua 2003). One triangle loop
//! serves the pictures, the silhouettes and the shaded overlays.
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
    let (w, h) = (img.width(), img.height());
    let mut depth = vec![f64::NEG_INFINITY; w as usize * h as usize];
    // Light from the viewer's upper left, in view coordinates (x right, y up, z out).
    let light = Vector3::new(-0.4, 0.5, 1.0).normalize();
    for t in &mesh.triangles {
        let [va, vb, vc] = t.map(|i| view[i as usize]);
        let normal = (vb - va).cross(&(vc - va));
        if normal.z <= 0.0 {
            continue; // faces away from the viewer
        }
        let shade = 0.3 + 0.7 * normal.normalize().dot(&light).max(0.0);
        let colour = shaded_colour(mesh, t, shade);
        let corners = t.map(|i| screen[i as usize]);
        scan_triangle(corners, x_from..x_to, h, 0.5, |px, py, z, _| {
            let k = py as usize * w as usize + px as usize;
            if z > depth[k] {
                depth[k] = z;
                img.put_pixel(px, py, Rgb(colour));
            }
        });
    }
}

/// The colour of triangle `t` of `mesh`: its first vertex's label colour
/// ([`label_colour`]) times `shade` (0–1), as 8-bit RGB.
fn shaded_colour(mesh: &TriMesh, t: &[u32; 3], shade: f64) -> [u8; 3] {
    let label = mesh.labels.as_ref().map_or(0, |l| l[t[0] as usize]);
    label_colour(label).map(|c| (c * shade * 255.0).clamp(0.0, 255.0) as u8)
}

/// The triangle loop shared by every drawing here (and the demo scene's textured
/// renderer): calls `fill(column, row, z, weights)` for each
/// pixel of `columns` and rows `[0, rows)` whose sample point (its column and row plus
/// `centre`: 0.5 for pixel corners at integers, 0 for OpenCV's pixel centres at
/// integers) lies inside the triangle `corners` (x, y pixels; either winding), with `z`
/// the corners' z interpolated linearly across the screen and `weights` the screen-space
/// barycentric weights of the corners.
pub(crate) fn scan_triangle(
    corners: [Vector3<f64>; 3],
    columns: std::ops::Range<u32>,
    rows: u32,
    centre: f64,
    mut fill: impl FnMut(u32, u32, f64, [f64; 3]),
) {
    let [a, b, c] = corners;
    let area = edge(&a, &b, &c);
    if area.abs() < 1e-12 || !area.is_finite() {
        return; // degenerate, or not finite
    }
    let lo = |v: f64, from: u32| (v - centre).floor().max(from as f64);
    let hi = |v: f64, to: u32| (v - centre).ceil().min(to as f64 - 1.0);
    let xmin = lo(a.x.min(b.x).min(c.x), columns.start);
    let xmax = hi(a.x.max(b.x).max(c.x), columns.end);
    let ymin = lo(a.y.min(b.y).min(c.y), 0);
    let ymax = hi(a.y.max(b.y).max(c.y), rows);
    if !(xmin <= xmax && ymin <= ymax) {
        return; // off the image (or an empty column range)
    }
    for py in ymin as u32..=ymax as u32 {
        for px in xmin as u32..=xmax as u32 {
            let p = Vector3::new(px as f64 + centre, py as f64 + centre, 0.0);
            let (w0, w1, w2) = (
                edge(&b, &c, &p) / area,
                edge(&c, &a, &p) / area,
                edge(&a, &b, &p) / area,
            );
            if w0 >= 0.0 && w1 >= 0.0 && w2 >= 0.0 {
                fill(px, py, w0 * a.z + w1 * b.z + w2 * c.z, [w0, w1, w2]);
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
        let corners = [a, b, c].map(|p| Vector3::new(p.x, p.y, 0.0));
        scan_triangle(corners, 0..width, height, 0.0, |px, py, _, _| {
            img.put_pixel(px, py, image::Luma([255]))
        });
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
    if let Some(obs) = observed {
        draw_outline(&mut out, obs, [230, 40, 40]);
    }
    draw_outline(&mut out, model, [40, 230, 40]);
    out
}

/// Sets the pixels of `out` on the boundary of `mask` (≥ 128 inside; a pixel inside with
/// a 4-neighbour outside, or on the image's edge) to `colour`.
fn draw_outline(out: &mut RgbImage, mask: &image::GrayImage, colour: [u8; 3]) {
    let (w, h) = mask.dimensions();
    let inside = |x: i64, y: i64| {
        x >= 0
            && y >= 0
            && (x as u32) < w
            && (y as u32) < h
            && mask.get_pixel(x as u32, y as u32)[0] >= 128
    };
    for y in 0..h.min(out.height()) {
        for x in 0..w.min(out.width()) {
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
}

/// `image` with `mesh` (a posed skin, world metres) drawn over it through `camera`, as in
/// the figures of Plänkers & Fua (2003): each triangle flat-shaded (Lambert, a light at
/// the camera), coloured by its segment label ([`label_colour`]), blended with opacity
/// `alpha` (0–1) over the image, and the outline of the covered region drawn solid green
/// as in [`overlay_outlines`]. Where triangles overlap the nearest wins: depth is the
/// distance along the camera's viewing direction (camera z, metres), tested as 1/z,
/// which is linear across the screen for a pinhole. A triangle with a corner on or
/// behind the camera's plane is not drawn. `alpha` 0 (or not a number) draws nothing,
/// outline included, so the image comes back unchanged.
pub fn overlay_shaded(image: &RgbImage, mesh: &TriMesh, camera: &Camera, alpha: f64) -> RgbImage {
    let alpha = if alpha.is_finite() {
        alpha.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let mut out = image.clone();
    if alpha == 0.0 {
        return out;
    }
    let (w, h) = image.dimensions();
    let centre = camera.centre();
    // Per vertex: pixel (x, y) and inverse depth 1/z (larger is nearer); None behind.
    let screen: Vec<Option<Vector3<f64>>> = mesh
        .vertices
        .iter()
        .map(|p| {
            let z = camera.camera_from_world(p).z;
            let px = camera.project(p)?;
            (z > 0.0).then(|| Vector3::new(px.x, px.y, 1.0 / z))
        })
        .collect();
    let mut nearest = vec![f64::NEG_INFINITY; w as usize * h as usize];
    let mut colour: Vec<Option<[u8; 3]>> = vec![None; w as usize * h as usize];
    for t in &mesh.triangles {
        let [Some(a), Some(b), Some(c)] = t.map(|i| screen[i as usize]) else {
            continue;
        };
        let [pa, pb, pc] = t.map(|i| mesh.vertices[i as usize]);
        let normal = (pb - pa).cross(&(pc - pa));
        let towards_camera = centre - Point3::from((pa.coords + pb.coords + pc.coords) / 3.0);
        let cosine = normal.dot(&towards_camera) / (normal.norm() * towards_camera.norm());
        let shade = 0.3
            + 0.7
                * if cosine.is_finite() {
                    cosine.abs()
                } else {
                    0.0
                };
        let rgb = shaded_colour(mesh, t, shade);
        // Pixel centres at integers: the camera's (OpenCV's) convention.
        scan_triangle([a, b, c], 0..w, h, 0.0, |px, py, inverse_depth, _| {
            let k = py as usize * w as usize + px as usize;
            if inverse_depth > nearest[k] {
                nearest[k] = inverse_depth;
                colour[k] = Some(rgb);
            }
        });
    }
    let mut covered = image::GrayImage::new(w, h);
    for (k, c) in colour.iter().enumerate() {
        let Some(c) = c else { continue };
        let (x, y) = (k as u32 % w, k as u32 / w);
        let p = out.get_pixel_mut(x, y);
        for (channel, model) in p.0.iter_mut().zip(c) {
            *channel = ((1.0 - alpha) * *channel as f64 + alpha * *model as f64)
                .round()
                .clamp(0.0, 255.0) as u8;
        }
        covered.put_pixel(x, y, image::Luma([255]));
    }
    draw_outline(&mut out, &covered, [40, 230, 40]);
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

    /// A UV sphere of `radius` metres about `centre`, every triangle labelled `label`.
    fn sphere(centre: Point3<f64>, radius: f64, label: u32) -> TriMesh {
        let (rings, sectors) = (48u32, 96u32);
        let mut vertices = Vec::new();
        for i in 0..=rings {
            let theta = std::f64::consts::PI * i as f64 / rings as f64;
            for j in 0..sectors {
                let phi = 2.0 * std::f64::consts::PI * j as f64 / sectors as f64;
                vertices.push(
                    centre
                        + radius
                            * Vector3::new(
                                theta.sin() * phi.cos(),
                                theta.sin() * phi.sin(),
                                theta.cos(),
                            ),
                );
            }
        }
        let at = |i: u32, j: u32| i * sectors + j % sectors;
        let mut triangles = Vec::new();
        for i in 0..rings {
            for j in 0..sectors {
                triangles.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                triangles.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
        let labels = Some(vec![label; vertices.len()]);
        TriMesh {
            vertices,
            triangles,
            labels,
        }
    }

    /// A pinhole camera at the origin looking along +z, focal length 200 px, centred
    /// on a 201 × 201 image.
    fn camera() -> Camera {
        Camera::pinhole(
            200.0,
            100.0,
            100.0,
            nalgebra::Rotation3::identity(),
            Vector3::zeros(),
        )
        .unwrap()
    }

    fn background() -> RgbImage {
        RgbImage::from_pixel(201, 201, Rgb([0, 0, 0]))
    }

    fn changed(a: &RgbImage, b: &RgbImage) -> usize {
        a.pixels().zip(b.pixels()).filter(|(p, q)| p != q).count()
    }

    #[test]
    fn a_sphere_in_front_of_the_camera_covers_its_disc() {
        // Seen from distance d, a sphere of radius r fills a disc of radius
        // f r / sqrt(d² − r²) pixels about the principal point.
        let (d, r) = (2.0, 0.5);
        let mesh = sphere(Point3::new(0.0, 0.0, d), r, 0);
        let image = background();
        let out = overlay_shaded(&image, &mesh, &camera(), 1.0);
        let rho = 200.0 * r / (d * d - r * r).sqrt();
        let expected = std::f64::consts::PI * rho * rho;
        let covered = changed(&image, &out) as f64;
        assert!(
            (covered - expected).abs() / expected < 0.03,
            "{covered} vs {expected}"
        );
        // Centred: the principal point is covered, the corners are not.
        assert_ne!(out.get_pixel(100, 100), image.get_pixel(100, 100));
        assert_eq!(out.get_pixel(0, 0), image.get_pixel(0, 0));
        // Shaded by the light at the camera: the middle, facing it, is brighter than
        // the rim; the rim (just inside the outline) is not the outline colour.
        let luma = |p: &Rgb<u8>| p.0.iter().map(|&c| c as u32).sum::<u32>();
        let rim = out.get_pixel(100 + rho as u32 - 3, 100);
        assert!(luma(out.get_pixel(100, 100)) > luma(rim));
        // The outline of the covered region is drawn in solid green.
        let edge_x = (0..201u32)
            .rev()
            .find(|&x| out.get_pixel(x, 100) != image.get_pixel(x, 100))
            .unwrap();
        assert_eq!(out.get_pixel(edge_x, 100), &Rgb([40, 230, 40]));
    }

    #[test]
    fn alpha_blends_and_alpha_zero_changes_nothing() {
        let mesh = sphere(Point3::new(0.0, 0.0, 2.0), 0.5, 0);
        let image = RgbImage::from_pixel(201, 201, Rgb([200, 10, 100]));
        for alpha in [0.0, -1.0, f64::NAN] {
            assert_eq!(overlay_shaded(&image, &mesh, &camera(), alpha), image);
        }
        let full = overlay_shaded(&image, &mesh, &camera(), 1.0);
        let half = overlay_shaded(&image, &mesh, &camera(), 0.5);
        let (p, q, r) = (
            image.get_pixel(100, 100),
            full.get_pixel(100, 100),
            half.get_pixel(100, 100),
        );
        for k in 0..3 {
            let mean = (p[k] as f64 + q[k] as f64) / 2.0;
            assert!((r[k] as f64 - mean).abs() <= 1.0, "{p:?} {q:?} {r:?}");
        }
    }

    #[test]
    fn nothing_behind_the_camera_is_drawn() {
        let image = background();
        let behind = sphere(Point3::new(0.0, 0.0, -2.0), 0.5, 0);
        assert_eq!(overlay_shaded(&image, &behind, &camera(), 1.0), image);
        // A body astride the camera's plane: only what lies in front may show, and
        // the part behind must not be folded through the centre onto the image.
        let front = sphere(Point3::new(-0.6, 0.0, 2.0), 0.3, 0);
        let mut both = front.clone();
        let back = sphere(Point3::new(0.6, 0.0, -2.0), 0.3, 0);
        let n = both.vertices.len() as u32;
        both.vertices.extend(back.vertices);
        both.triangles
            .extend(back.triangles.iter().map(|t| t.map(|i| i + n)));
        both.labels = Some(vec![0; both.vertices.len()]);
        assert_eq!(
            overlay_shaded(&image, &both, &camera(), 1.0),
            overlay_shaded(&image, &front, &camera(), 1.0)
        );
    }

    #[test]
    fn the_nearer_surface_wins() {
        // Two squares facing the camera, one at 1 m (label 1), one at 2 m (label 2),
        // both covering the image's centre; in either drawing order the near one shows.
        let square = |z: f64| {
            [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
                .map(|(x, y)| Point3::new(x * z, y * z, z))
        };
        let mesh = |first: f64, second: f64, labels: [u32; 2]| {
            let mut vertices = square(first).to_vec();
            vertices.extend(square(second));
            TriMesh {
                vertices,
                triangles: vec![[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]],
                labels: Some([[labels[0]; 4], [labels[1]; 4]].concat()),
            }
        };
        let image = background();
        let near_only = TriMesh {
            vertices: square(1.0).to_vec(),
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            labels: Some(vec![1; 4]),
        };
        let expected = *overlay_shaded(&image, &near_only, &camera(), 1.0).get_pixel(100, 100);
        assert_ne!(expected, Rgb([0, 0, 0]));
        for m in [mesh(1.0, 2.0, [1, 2]), mesh(2.0, 1.0, [2, 1])] {
            let out = overlay_shaded(&image, &m, &camera(), 1.0);
            assert_eq!(*out.get_pixel(100, 100), expected);
        }
    }
}
