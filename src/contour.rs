//! Silhouette contours from foreground masks (paper §5.2, docs/method.md §4); contours from
//! images, by an active contour, are in [`snake`].
//!
//! A mask pixel is foreground when its value is at least half the maximum (masks are
//! 0/255). The *outer* contour is the set of foreground pixels 4-adjacent to background
//! that is connected to the image border, so holes inside the silhouette (between an arm
//! and the body) are contours too only when they open to the outside; closed holes are
//! not. Contours are thinned to at most one pixel per `spacing × spacing` cell, in raster
//! order, so that the result is deterministic. Pixel coordinates are OpenCV's: (column,
//! row), integer at pixel centres.
//!
//! The silhouette's edge lies on the pixel edges between foreground and background, half a
//! pixel beyond the outermost foreground pixel centres. With [`ContourOptions::subpixel`]
//! (the default) each contour point is moved onto that edge: by half a pixel towards each
//! of its background 4-neighbours (a pixel on a corner of the outline goes to its corner).
//! Without it the outline sits half a pixel inside the silhouette and every width fitted to
//! it comes out short by a pixel's worth (4 % of a forearm 25 px wide).
//!
//! Hand-written: it is a breadth-first fill and a neighbour test, which no image crate
//! offers in this form (imageproc's contour tracing returns every border, holes
//! included, and would still need the fill to tell them apart).

use image::GrayImage;
use nalgebra::Point2;

pub mod background;
pub mod hull;
pub mod snake;

use crate::camera::Camera;
use crate::observation::{ObservationError, Ray, RaySet};

/// Options of contour extraction.
#[derive(Debug, Clone)]
pub struct ContourOptions {
    /// Keep at most one contour pixel per cell of this many pixels. Default 4.
    pub spacing: u32,
    /// Background samples: pixels at most this far (pixels) outside the silhouette,
    /// thinned like the contour. Default 6.
    pub background_band: u32,
    /// Put contour points on the silhouette's edge (half a pixel beyond the outermost
    /// foreground pixel centres) rather than at those centres. Default true.
    pub subpixel: bool,
}

impl Default for ContourOptions {
    fn default() -> Self {
        ContourOptions {
            spacing: 4,
            background_band: 6,
            subpixel: true,
        }
    }
}

/// Foreground test of a mask pixel.
fn is_fg(mask: &GrayImage, x: u32, y: u32) -> bool {
    mask.get_pixel(x, y)[0] >= 128
}

/// Background pixels connected to the border (4-connectivity), as a flat bitmap.
fn outside(mask: &GrayImage) -> Vec<bool> {
    let (w, h) = mask.dimensions();
    let mut out = vec![false; (w * h) as usize];
    let mut queue = std::collections::VecDeque::new();
    let push = |x: u32,
                y: u32,
                out: &mut Vec<bool>,
                queue: &mut std::collections::VecDeque<(u32, u32)>| {
        let i = (y * w + x) as usize;
        if !out[i] && !is_fg(mask, x, y) {
            out[i] = true;
            queue.push_back((x, y));
        }
    };
    for x in 0..w {
        push(x, 0, &mut out, &mut queue);
        push(x, h - 1, &mut out, &mut queue);
    }
    for y in 0..h {
        push(0, y, &mut out, &mut queue);
        push(w - 1, y, &mut out, &mut queue);
    }
    while let Some((x, y)) = queue.pop_front() {
        if x > 0 {
            push(x - 1, y, &mut out, &mut queue);
        }
        if x + 1 < w {
            push(x + 1, y, &mut out, &mut queue);
        }
        if y > 0 {
            push(x, y - 1, &mut out, &mut queue);
        }
        if y + 1 < h {
            push(x, y + 1, &mut out, &mut queue);
        }
    }
    out
}

/// Keeps the first pixel of each `spacing`-cell, in raster order.
fn thin(pixels: Vec<(u32, u32)>, spacing: u32, w: u32) -> Vec<Point2<f64>> {
    thin_shifted(
        pixels
            .into_iter()
            .map(|p| (p, Point2::new(0.0, 0.0)))
            .collect(),
        spacing,
        w,
    )
}

/// [`thin`] of pixels carrying a sub-pixel shift each: the kept pixels, shifted.
fn thin_shifted(pixels: Vec<((u32, u32), Point2<f64>)>, spacing: u32, w: u32) -> Vec<Point2<f64>> {
    let spacing = spacing.max(1);
    let cells_w = w.div_ceil(spacing);
    let mut taken = std::collections::HashSet::new();
    pixels
        .into_iter()
        .filter(|&((x, y), _)| taken.insert((y / spacing) * cells_w + x / spacing))
        .map(|((x, y), d)| Point2::new(x as f64 + d.x, y as f64 + d.y))
        .collect()
}

/// Outer-contour pixels of a mask, thinned.
pub fn outer_contour(mask: &GrayImage, options: &ContourOptions) -> Vec<Point2<f64>> {
    let (w, h) = mask.dimensions();
    if w == 0 || h == 0 {
        return Vec::new();
    }
    let out = outside(mask);
    let mut pixels = Vec::new();
    for y in 0..h {
        for x in 0..w {
            if !is_fg(mask, x, y) {
                continue;
            }
            let touches = |dx: i64, dy: i64| {
                let (nx, ny) = (x as i64 + dx, y as i64 + dy);
                nx < 0
                    || ny < 0
                    || nx >= w as i64
                    || ny >= h as i64
                    || out[(ny as u32 * w + nx as u32) as usize]
            };
            let (left, right, up, down) =
                (touches(-1, 0), touches(1, 0), touches(0, -1), touches(0, 1));
            if left || right || up || down {
                let shift = if options.subpixel {
                    let half = |neg: bool, pos: bool| 0.5 * (f64::from(pos) - f64::from(neg));
                    Point2::new(half(left, right), half(up, down))
                } else {
                    Point2::new(0.0, 0.0)
                };
                pixels.push(((x, y), shift));
            }
        }
    }
    thin_shifted(pixels, options.spacing, w)
}

/// Background pixels within `background_band` pixels (Chebyshev distance) of the
/// silhouette, thinned: lines of sight that must miss the body.
pub fn background_band(mask: &GrayImage, options: &ContourOptions) -> Vec<Point2<f64>> {
    let (w, h) = mask.dimensions();
    let fg = foreground(mask);
    let near = dilate(&fg, w, h, options.background_band);
    let pixels = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .filter(|&(x, y)| {
            let i = (y * w + x) as usize;
            near[i] && !fg[i]
        })
        .collect();
    thin(pixels, options.spacing, w)
}

/// Pixels (one every `spacing`) where `model` (a posed model's silhouette, 255 = body)
/// covers background of `mask` farther than `margin` pixels from any of the mask's
/// foreground: where the model stands outside the observed silhouette. Empty when the
/// two differ in size.
pub fn model_outside_mask(
    mask: &GrayImage,
    model: &GrayImage,
    margin: u32,
    spacing: u32,
) -> Vec<Point2<f64>> {
    let (w, h) = mask.dimensions();
    if model.dimensions() != (w, h) {
        return Vec::new();
    }
    let near = dilate(&foreground(mask), w, h, margin);
    let pixels = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .filter(|&(x, y)| is_fg(model, x, y) && !near[(y * w + x) as usize])
        .collect();
    thin(pixels, spacing, w)
}

/// The foreground of `mask`, row-major.
fn foreground(mask: &GrayImage) -> Vec<bool> {
    let (w, h) = mask.dimensions();
    (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| is_fg(mask, x, y))
        .collect()
}

/// `fg` (row-major, `w` × `h`) grown by `band` pixels in the chessboard metric, by two
/// 1-D passes of a max filter.
fn dilate(fg: &[bool], w: u32, h: u32, band: u32) -> Vec<bool> {
    let (w, h, band) = (w as i64, h as i64, band as i64);
    let mut rows = vec![false; fg.len()];
    for y in 0..h {
        for x in 0..w {
            let lo = (x - band).max(0);
            let hi = (x + band).min(w - 1);
            rows[(y * w + x) as usize] = (lo..=hi).any(|k| fg[(y * w + k) as usize]);
        }
    }
    let mut out = vec![false; fg.len()];
    for y in 0..h {
        for x in 0..w {
            let lo = (y - band).max(0);
            let hi = (y + band).min(h - 1);
            out[(y * w + x) as usize] = (lo..=hi).any(|k| rows[(k * w + x) as usize]);
        }
    }
    out
}

/// The silhouette rays of one view: the lines of sight through the outer contour of
/// `mask` seen by `camera`, named `name` in errors; `None` when the mask is empty.
pub fn mask_contour_rays(
    camera: &Camera,
    mask: &GrayImage,
    options: &ContourOptions,
    name: &str,
) -> Result<Option<RaySet>, ObservationError> {
    let pixels = outer_contour(mask, options);
    if pixels.is_empty() {
        return Ok(None);
    }
    Ok(Some(RaySet::contour(rays_through(camera, &pixels), name)?))
}

/// The lines of sight of `pixels` through `camera` (world frame).
pub fn rays_through(camera: &Camera, pixels: &[Point2<f64>]) -> Vec<Ray> {
    pixels
        .iter()
        .map(|px| {
            let (origin, direction) = camera.ray(px);
            Ray { origin, direction }
        })
        .collect()
}

/// Intersection over union of two masks of the same size (foreground ≥ 128).
pub fn iou(a: &GrayImage, b: &GrayImage) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (pa, pb) in a.pixels().zip(b.pixels()) {
        let (fa, fb) = (pa[0] >= 128, pb[0] >= 128);
        inter += (fa && fb) as usize;
        union += (fa || fb) as usize;
    }
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Luma;

    /// A ring: a filled disc of radius 20 with a closed hole of radius 6, centred.
    fn ring() -> GrayImage {
        GrayImage::from_fn(64, 64, |x, y| {
            let r2 = (x as f64 - 32.0).powi(2) + (y as f64 - 32.0).powi(2);
            Luma([if r2 <= 400.0 && r2 > 36.0 { 255 } else { 0 }])
        })
    }

    #[test]
    fn outer_contour_follows_the_outside_and_skips_closed_holes() {
        let c = outer_contour(
            &ring(),
            &ContourOptions {
                spacing: 1,
                ..Default::default()
            },
        );
        assert!(!c.is_empty());
        for p in &c {
            let r = ((p.x - 32.0).powi(2) + (p.y - 32.0).powi(2)).sqrt();
            assert!((r - 20.0).abs() < 1.5, "contour pixel at radius {r}");
        }
        // About the circumference of the outer circle in 4-connected pixels.
        assert!(c.len() > 100 && c.len() < 180, "{}", c.len());
        let thinned = outer_contour(&ring(), &ContourOptions::default());
        assert!(thinned.len() < c.len() / 2);
    }

    #[test]
    fn subpixel_contour_lies_on_the_edge_not_inside_it() {
        // A disc rasterised at pixel centres: its edge is the circle of radius 15.5 about
        // (32, 32). Pixel-centre contour points lie about half a pixel inside it; shifted
        // ones on it, on average.
        let disc = GrayImage::from_fn(64, 64, |x, y| {
            let r2 = (x as f64 - 32.0).powi(2) + (y as f64 - 32.0).powi(2);
            Luma([if r2 <= 15.5f64.powi(2) { 255 } else { 0 }])
        });
        let mean_radius = |subpixel: bool| {
            let c = outer_contour(
                &disc,
                &ContourOptions {
                    spacing: 1,
                    subpixel,
                    ..Default::default()
                },
            );
            c.iter()
                .map(|p| ((p.x - 32.0).powi(2) + (p.y - 32.0).powi(2)).sqrt())
                .sum::<f64>()
                / c.len() as f64
        };
        let (centres, edge) = (mean_radius(false), mean_radius(true));
        assert!(
            centres < 15.5 - 0.3,
            "pixel centres at mean radius {centres}"
        );
        assert!(
            (edge - 15.5).abs() < 0.2,
            "shifted points at mean radius {edge}"
        );
    }

    #[test]
    fn model_outside_mask_finds_only_what_sticks_out_beyond_the_margin() {
        // The mask: a square 20..40; the model: the same square plus an arm 40..60 in x.
        let square = |x: u32, y: u32| (20..40).contains(&x) && (20..40).contains(&y);
        let mask = GrayImage::from_fn(64, 64, |x, y| Luma([if square(x, y) { 255 } else { 0 }]));
        let model = GrayImage::from_fn(64, 64, |x, y| {
            let arm = (40..60).contains(&x) && (28..32).contains(&y);
            Luma([if square(x, y) || arm { 255 } else { 0 }])
        });
        let out = model_outside_mask(&mask, &model, 3, 1);
        // The arm beyond 3 px of the square: x in 43..60, y in 28..32.
        assert_eq!(out.len(), 17 * 4);
        assert!(
            out.iter()
                .all(|p| p.x >= 43.0 && (28.0..32.0).contains(&p.y))
        );
        assert!(model_outside_mask(&mask, &mask, 0, 1).is_empty());
        let small = GrayImage::new(8, 8);
        assert!(model_outside_mask(&mask, &small, 3, 1).is_empty());
    }

    #[test]
    fn background_band_lies_just_outside() {
        let b = background_band(
            &ring(),
            &ContourOptions {
                spacing: 1,
                background_band: 3,
                ..Default::default()
            },
        );
        for p in &b {
            let r = ((p.x - 32.0).powi(2) + (p.y - 32.0).powi(2)).sqrt();
            assert!(
                r <= 6.0 || (r > 20.0 && r < 20.0 + 3.0 * 1.5),
                "background pixel at radius {r}"
            );
        }
        assert!(iou(&ring(), &ring()) == 1.0);
    }
}
