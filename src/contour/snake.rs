//! Silhouette contours from images (paper §5.2): the model's outline, projected from a
//! predicted pose, is moved onto the image's edges by an active contour.
//!
//! The outline of the predicted silhouette is traced as ordered chains of *snaxels*
//! (a pixel and the outward normal there), one every `spacing` pixels along it. Each
//! snaxel may move along its normal by up to `search` pixels; the snake takes the offsets
//! `k_i` that minimise
//!
//! ```text
//! E = Σ_i −e_i(k_i) + α Σ_i (k_i − k_{i−1})²
//! ```
//!
//! where `e_i(k)` is the image gradient across the outline, `|∇I · n_i|`, at the moved
//! position, divided by the largest such value on the snaxel's search line (so that `e`
//! lies in [0, 1] whatever the contrast), and `α` is the `smoothness`. Positions that the
//! caller's depth test rejects (a stereo point of the wrong depth says the edge there is
//! not the body's) get `e = 0`. The minimum is found exactly by dynamic programming along
//! each chain (the discrete snake of Amini et al., 1990). Snaxels whose chosen edge is
//! weaker than `min_edge` (of the strongest on their line) are dropped: there the image
//! says nothing and the contour is left to the other views.
//!
//! Hand-written: no crate offers an active contour; imageproc gives the blur, the Sobel
//! gradients and the ordered border tracing (Suzuki–Abe).

use image::{GrayImage, RgbImage};
use imageproc::contours::{BorderType, find_contours};
use nalgebra::{Point2, Vector2};

/// Tunables of [`refine`].
#[derive(Debug, Clone)]
pub struct SnakeOptions {
    /// Outline pixels between snaxels. Default 4.
    pub spacing: usize,
    /// How far a snaxel may move along its normal, pixels. Default 8.
    pub search: u32,
    /// `α`: cost of a one-pixel step between neighbouring offsets, in units of the
    /// normalised edge strength. Default 0.05.
    pub smoothness: f64,
    /// Snaxels whose chosen edge is weaker than this (normalised) are dropped. Default 0.5.
    pub min_edge: f64,
    /// Gaussian blur before the gradients, pixels. Default 1.0.
    pub blur: f32,
}

impl Default for SnakeOptions {
    fn default() -> Self {
        SnakeOptions {
            spacing: 4,
            search: 8,
            smoothness: 0.05,
            min_edge: 0.5,
            blur: 1.0,
        }
    }
}

/// A point of an outline and its unit outward normal (pixels, OpenCV convention:
/// column, row; integer at pixel centres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Snaxel {
    pub position: Point2<f64>,
    pub normal: Vector2<f64>,
}

/// The outer borders of a silhouette (255 = body) as ordered chains of snaxels, one
/// every `spacing` border pixels; borders shorter than 3 snaxels are skipped.
pub fn outline_snaxels(silhouette: &GrayImage, spacing: usize) -> Vec<Vec<Snaxel>> {
    let spacing = spacing.max(1);
    let (w, h) = silhouette.dimensions();
    let inside = |p: &Point2<f64>| {
        let (x, y) = (p.x.round(), p.y.round());
        x >= 0.0
            && y >= 0.0
            && x < w as f64
            && y < h as f64
            && silhouette.get_pixel(x as u32, y as u32)[0] >= 128
    };
    find_contours::<i32>(silhouette)
        .into_iter()
        .filter(|c| c.border_type == BorderType::Outer && c.points.len() >= 3 * spacing)
        .map(|c| {
            let n = c.points.len();
            let at = |k: isize| {
                let p = c.points[k.rem_euclid(n as isize) as usize];
                Point2::new(p.x as f64, p.y as f64)
            };
            (0..n)
                .step_by(spacing)
                .filter_map(|k| {
                    let k = k as isize;
                    let tangent = at(k + 2) - at(k - 2);
                    let length = tangent.norm();
                    if length < 1e-9 {
                        return None;
                    }
                    let mut normal = Vector2::new(tangent.y, -tangent.x) / length;
                    let position = at(k);
                    if inside(&(position + normal * 3.0)) {
                        normal = -normal;
                    }
                    Some(Snaxel { position, normal })
                })
                .collect::<Vec<_>>()
        })
        .filter(|chain| chain.len() >= 3)
        .collect()
}

/// The blurred image gradient (Sobel on the grey levels), sampled bilinearly.
#[derive(Debug, Clone)]
pub struct EdgeMap {
    width: u32,
    height: u32,
    gx: Vec<f32>,
    gy: Vec<f32>,
}

impl EdgeMap {
    pub fn new(image: &RgbImage, blur: f32) -> EdgeMap {
        let grey: GrayImage = image::DynamicImage::ImageRgb8(image.clone()).to_luma8();
        let grey = if blur > 0.0 {
            imageproc::filter::gaussian_blur_f32(&grey, blur)
        } else {
            grey
        };
        let gx = imageproc::gradients::horizontal_sobel(&grey);
        let gy = imageproc::gradients::vertical_sobel(&grey);
        EdgeMap {
            width: grey.width(),
            height: grey.height(),
            gx: gx.pixels().map(|p| p[0] as f32).collect(),
            gy: gy.pixels().map(|p| p[0] as f32).collect(),
        }
    }

    /// `|∇I · n|` at `p` (bilinear), 0 outside the image.
    pub fn across(&self, p: &Point2<f64>, n: &Vector2<f64>) -> f64 {
        let (w, h) = (self.width as f64, self.height as f64);
        if !(p.x >= 0.0 && p.y >= 0.0 && p.x <= w - 1.0 && p.y <= h - 1.0) {
            return 0.0;
        }
        let (x0, y0) = (p.x.floor(), p.y.floor());
        let (fx, fy) = (p.x - x0, p.y - y0);
        let (x0, y0) = (x0 as usize, y0 as usize);
        let x1 = (x0 + 1).min(self.width as usize - 1);
        let y1 = (y0 + 1).min(self.height as usize - 1);
        let stride = self.width as usize;
        let sample = |g: &[f32]| {
            let v = |x: usize, y: usize| g[y * stride + x] as f64;
            (v(x0, y0) * (1.0 - fx) + v(x1, y0) * fx) * (1.0 - fy)
                + (v(x0, y1) * (1.0 - fx) + v(x1, y1) * fx) * fy
        };
        (sample(&self.gx) * n.x + sample(&self.gy) * n.y).abs()
    }
}

/// What [`refine`] made of one chain.
#[derive(Debug, Clone, Default)]
pub struct Refined {
    /// The refined contour pixels, in chain order (snaxels without an edge left out).
    pub pixels: Vec<Point2<f64>>,
    /// Snaxels whose whole search line the depth test rejected.
    pub rejected_by_depth: usize,
    /// Snaxels whose chosen edge was weaker than `min_edge`.
    pub without_edge: usize,
}

/// Moves a chain of snaxels onto the image's edges (see the module doc); `accept(i, q)`
/// says whether an edge at pixel `q` on snaxel `i`'s line may be the body's outline.
pub fn refine(
    chain: &[Snaxel],
    edges: &EdgeMap,
    accept: impl Fn(usize, &Point2<f64>) -> bool,
    options: &SnakeOptions,
) -> Refined {
    let s = options.search as i64;
    let states = (2 * s + 1) as usize;
    let offset = |j: usize| (j as i64 - s) as f64;
    let mut refined = Refined::default();
    // Normalised edge strength per snaxel and offset (0 where rejected).
    let mut data = vec![0.0; chain.len() * states];
    for (i, sx) in chain.iter().enumerate() {
        let raw: Vec<f64> = (0..states)
            .map(|j| edges.across(&(sx.position + sx.normal * offset(j)), &sx.normal))
            .collect();
        let top = raw.iter().copied().fold(0.0, f64::max);
        if top <= 0.0 {
            continue;
        }
        let mut any = false;
        for j in 0..states {
            let q = sx.position + sx.normal * offset(j);
            if raw[j] > 0.0 && accept(i, &q) {
                data[i * states + j] = raw[j] / top;
                any = true;
            }
        }
        if !any {
            refined.rejected_by_depth += 1;
        }
    }
    // Dynamic programming along the chain: cost[j] of the best offsets up to snaxel i
    // ending at offset j, with back-pointers.
    let alpha = options.smoothness;
    let mut cost: Vec<f64> = (0..states).map(|j| -data[j]).collect();
    let mut back = vec![0usize; chain.len() * states];
    for i in 1..chain.len() {
        let mut next = vec![f64::INFINITY; states];
        for (j, slot) in next.iter_mut().enumerate() {
            let (mut best, mut arg) = (f64::INFINITY, 0);
            for (k, c) in cost.iter().enumerate() {
                let d = offset(j) - offset(k);
                let v = c + alpha * d * d;
                if v < best {
                    (best, arg) = (v, k);
                }
            }
            *slot = best - data[i * states + j];
            back[i * states + j] = arg;
        }
        cost = next;
    }
    let mut j = (0..states)
        .min_by(|&a, &b| cost[a].total_cmp(&cost[b]))
        .unwrap_or(0);
    let mut chosen = vec![0usize; chain.len()];
    for i in (0..chain.len()).rev() {
        chosen[i] = j;
        j = back[i * states + j];
    }
    for (i, sx) in chain.iter().enumerate() {
        let j = chosen[i];
        let e = data[i * states + j];
        if e < options.min_edge {
            if e > 0.0 || data[i * states..(i + 1) * states].iter().any(|&v| v > 0.0) {
                refined.without_edge += 1;
            }
            continue;
        }
        // Sub-pixel: the vertex of the parabola through the edge strengths around j.
        let mut k = offset(j);
        if j > 0 && j + 1 < states {
            let (a, b, c) = (data[i * states + j - 1], e, data[i * states + j + 1]);
            let denominator = a - 2.0 * b + c;
            if denominator < 0.0 {
                k += (0.5 * (a - c) / denominator).clamp(-0.5, 0.5);
            }
        }
        refined.pixels.push(sx.position + sx.normal * k);
    }
    refined
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    /// A disc of radius `r` at (`cx`, `cy`) as a mask.
    fn disc(w: u32, h: u32, cx: f64, cy: f64, r: f64) -> GrayImage {
        GrayImage::from_fn(w, h, |x, y| {
            let d = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)).sqrt();
            image::Luma([if d <= r { 255 } else { 0 }])
        })
    }

    /// A bright disc on a dark, noisy background.
    fn scene(rng: &mut StdRng) -> RgbImage {
        let mask = disc(160, 120, 80.0, 60.0, 40.0);
        RgbImage::from_fn(160, 120, |x, y| {
            let base = if mask.get_pixel(x, y)[0] > 0 {
                190.0
            } else {
                60.0
            };
            let v: f64 = base + rng.random_range(-15.0..15.0);
            image::Rgb([v as u8; 3])
        })
    }

    fn radius_error(pixels: &[Point2<f64>]) -> f64 {
        let d: Vec<f64> = pixels
            .iter()
            .map(|p| ((p.x - 80.0).powi(2) + (p.y - 60.0).powi(2)).sqrt() - 40.0)
            .collect();
        d.iter().map(|e| e.abs()).sum::<f64>() / d.len() as f64
    }

    #[test]
    fn outline_normals_point_outward() {
        let chains = outline_snaxels(&disc(100, 100, 50.0, 50.0, 30.0), 4);
        assert_eq!(chains.len(), 1);
        for sx in &chains[0] {
            let radial = (sx.position - Point2::new(50.0, 50.0)).normalize();
            assert!(sx.normal.dot(&radial) > 0.8, "{sx:?}");
        }
    }

    #[test]
    fn snake_moves_a_shrunken_outline_onto_the_edge() {
        let mut rng = StdRng::seed_from_u64(1);
        let image = scene(&mut rng);
        let edges = EdgeMap::new(&image, 1.0);
        // The prediction is 5 px too small.
        let chains = outline_snaxels(&disc(160, 120, 80.0, 60.0, 35.0), 4);
        let start: Vec<Point2<f64>> = chains[0].iter().map(|s| s.position).collect();
        assert!(radius_error(&start) > 4.0);
        let refined = refine(&chains[0], &edges, |_, _| true, &SnakeOptions::default());
        assert!(refined.pixels.len() > chains[0].len() * 9 / 10);
        let error = radius_error(&refined.pixels);
        assert!(error < 1.0, "mean edge distance {error:.2} px");
    }

    #[test]
    fn rejected_edges_are_not_taken() {
        let mut rng = StdRng::seed_from_u64(2);
        let image = scene(&mut rng);
        let edges = EdgeMap::new(&image, 1.0);
        let chains = outline_snaxels(&disc(160, 120, 80.0, 60.0, 37.0), 4);
        // A depth test that rejects everything beyond radius 38.5: the true edge (at 40)
        // is "at the wrong depth", so the snake must not land on it.
        let accept = |_: usize, q: &Point2<f64>| (q - Point2::new(80.0, 60.0)).norm() < 38.5;
        let refined = refine(&chains[0], &edges, accept, &SnakeOptions::default());
        for p in &refined.pixels {
            assert!((p - Point2::new(80.0, 60.0)).norm() < 39.0, "{p}");
        }
        // With everything rejected, nothing is returned and the count says why.
        let none = refine(&chains[0], &edges, |_, _| false, &SnakeOptions::default());
        assert!(none.pixels.is_empty());
        assert_eq!(none.rejected_by_depth, chains[0].len());
    }
}
