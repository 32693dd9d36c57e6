//! From disparities to a world point cloud, and the merging of a rig's pairs.
//!
//! A rectified left pixel (u, v) with disparity d lies at depth z = f b / d along the
//! pair's common axis, at `X_rect = z ((u − cx)/f, (v − cy)/f, 1)`, i.e. at world point
//! `c₁ + Rᵀ X_rect` (see [`super::rectify`]). A rig is processed as pairs of a reference
//! camera (by default the first camera of the calibration) with each other camera —
//! the paper's trinocular rig gives a horizontal and a vertical baseline, whose errors are
//! complementary (each pair is blind to texture along its own epipolar direction). The
//! merged cloud is the union of the pairs' points that survive the body-volume tests:
//! a depth range (metres along each pair's axis) and, when the capture has foreground
//! masks, the visual hull (every camera that sees the point must see it inside its mask);
//! pairs that share a left camera also cross-check each other: a point is dropped when
//! the other pair found the same left pixel at a different depth (typically at depth
//! edges, where each baseline fails differently).
//!
//! Correlation over a window assumes nearly parallel views: pairs of a widely
//! convergent rig (e.g. five cameras 72° apart on a ring) give disparity ranges wider
//! than the image, which the matcher rejects with an error rather than searching.

use image::GrayImage;
use nalgebra::Point3;

use super::ncc::{DisparityBounds, MatchOptions, match_rectified};
use super::rectify::RectifiedPair;
use super::{GreyImage, StereoError};
use crate::calib::Calibration;
use crate::capture::Frame;

/// Disparity margin (pixels) added on both ends of a range derived from depths, so that
/// winners at the true extremes are not rejected as range-end maxima.
const RANGE_MARGIN: f64 = 2.0;

/// Tunables of [`frame_cloud`] / [`StereoRig::cloud`].
#[derive(Debug, Clone, PartialEq)]
pub struct CloudOptions {
    /// Matching options; with `depth_range` set, its disparity range is replaced by the
    /// one the depth range implies for each pair. Default
    /// [`MatchOptions::textured_surface`].
    pub matching: MatchOptions,
    /// Depth range (near, far) in metres along each pair's viewing axis. Default none.
    pub depth_range: Option<(f64, f64)>,
    /// Match only pixels inside the (eroded) left mask and keep only points inside the
    /// visual hull of all masks, when the frame has masks. Default true.
    pub use_masks: bool,
    /// Erosion of the left mask before matching, pixels; keeps windows off the
    /// silhouette, where foreground and background mix. Default 4 (window radius + 1).
    pub mask_erosion: usize,
    /// Slack of the visual-hull test, pixels (a point passes if its projection is
    /// within this distance of a mask pixel). Default 1.
    pub hull_slack: usize,
    /// Cross-check of pairs that share a left camera, metres: a point is dropped when
    /// another pair has points at the same left-camera pixel (±1 px) but none within
    /// this depth difference. Points that no other pair saw are kept. Default 0.01;
    /// `None` disables.
    pub pair_agreement: Option<f64>,
}

impl Default for CloudOptions {
    fn default() -> Self {
        CloudOptions {
            matching: MatchOptions::textured_surface(),
            depth_range: None,
            use_masks: true,
            mask_erosion: 4,
            hull_slack: 1,
            pair_agreement: Some(0.01),
        }
    }
}

/// The cameras of a rig arranged into rectified pairs (computed once, reused per frame).
#[derive(Debug, Clone)]
pub struct StereoRig {
    calibration: Calibration,
    /// Image size (width, height) per camera, as the rectification maps expect.
    sizes: Vec<(usize, usize)>,
    /// (left index, right index, rectification).
    pairs: Vec<(usize, usize, RectifiedPair)>,
}

/// What one pair contributed to a cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct PairReport {
    pub left: String,
    pub right: String,
    /// Pixels with a disparity.
    pub matched: usize,
    /// Points kept after the body-volume tests.
    pub kept: usize,
}

impl StereoRig {
    /// Pairs camera `reference` with every other camera; `sizes` are the image sizes
    /// (width, height) in calibration order.
    pub fn reference_pairs(
        calibration: &Calibration,
        sizes: &[(usize, usize)],
        reference: &str,
    ) -> Result<Self, StereoError> {
        let r = calibration
            .index_of(reference)
            .ok_or_else(|| StereoError::UnknownCamera {
                camera: reference.to_string(),
            })?;
        let pairs: Vec<(usize, usize)> = (0..calibration.len())
            .filter(|&i| i != r)
            .map(|i| (r, i))
            .collect();
        Self::new(calibration, sizes, &pairs)
    }

    /// Builds the given (left, right) camera-index pairs.
    pub fn new(
        calibration: &Calibration,
        sizes: &[(usize, usize)],
        pairs: &[(usize, usize)],
    ) -> Result<Self, StereoError> {
        let n = calibration.len();
        let mut out = Vec::with_capacity(pairs.len());
        for &(l, r) in pairs {
            let name = |i: usize| {
                (i < n)
                    .then(|| calibration.name(i).to_string())
                    .ok_or_else(|| StereoError::UnknownCamera {
                        camera: format!("#{i} (the calibration has {n})"),
                    })
            };
            let (ln, rn) = (name(l)?, name(r)?);
            let size = |i: usize| {
                sizes.get(i).copied().ok_or_else(|| StereoError::BadOption {
                    option: "sizes",
                    message: format!("{} sizes for {n} cameras", sizes.len()),
                })
            };
            let rect = RectifiedPair::new(
                (&ln, &rn),
                calibration.camera_at(l),
                size(l)?,
                calibration.camera_at(r),
                size(r)?,
            )?;
            out.push((l, r, rect));
        }
        Ok(StereoRig {
            calibration: calibration.clone(),
            sizes: sizes.to_vec(),
            pairs: out,
        })
    }

    /// The rectified pairs, as (left index, right index, rectification).
    pub fn pairs(&self) -> &[(usize, usize, RectifiedPair)] {
        &self.pairs
    }

    /// The merged world point cloud of one frame, with a report per pair.
    pub fn cloud(
        &self,
        frame: &Frame,
        options: &CloudOptions,
    ) -> Result<(Vec<Point3<f64>>, Vec<PairReport>), StereoError> {
        self.cloud_within(frame, options, None)
    }

    /// [`StereoRig::cloud`] with extra per-pair disparity bounds (one per pair, in the
    /// pair's rectified left image, e.g. from [`RectifiedPair::bounds_from_points`] on the
    /// predicted body): they are intersected with the depth range and the masks.
    pub fn cloud_within(
        &self,
        frame: &Frame,
        options: &CloudOptions,
        predicted: Option<&[DisparityBounds]>,
    ) -> Result<(Vec<Point3<f64>>, Vec<PairReport>), StereoError> {
        if let Some(p) = predicted
            && p.len() != self.pairs.len()
        {
            return Err(StereoError::BadOption {
                option: "predicted",
                message: format!("{} bounds for {} pairs", p.len(), self.pairs.len()),
            });
        }
        for ((name, img), &expected) in self
            .calibration
            .names()
            .into_iter()
            .zip(&frame.images)
            .zip(&self.sizes)
        {
            let got = (img.width() as usize, img.height() as usize);
            if got != expected {
                return Err(StereoError::ImageSize {
                    camera: name.clone(),
                    expected,
                    got,
                });
            }
        }
        let greys: Vec<GreyImage> = frame.images.iter().map(GreyImage::from_rgb).collect();
        let masks = frame.masks.as_ref().filter(|_| options.use_masks);
        let mut points = Vec::new();
        let mut reports = Vec::new();
        let mut per_pair = Vec::with_capacity(self.pairs.len());
        for (pair_index, (l, r, rect)) in self.pairs.iter().enumerate() {
            let (Some(gl), Some(gr)) = (greys.get(*l), greys.get(*r)) else {
                return Err(StereoError::BadOption {
                    option: "frame",
                    message: format!(
                        "{} images for a rig of {} cameras",
                        greys.len(),
                        self.calibration.len()
                    ),
                });
            };
            let left = rect.warp_left(gl);
            let right = rect.warp_right(gr);
            let mut matching = options.matching.clone();
            if let Some((near, far)) = options.depth_range {
                if !(near > 0.0 && far > near) {
                    return Err(StereoError::BadOption {
                        option: "depth_range",
                        message: format!("({near}, {far}) m is not 0 < near < far"),
                    });
                }
                matching.min_disparity = (rect.disparity_at_depth(far) - RANGE_MARGIN)
                    .floor()
                    .max(0.0) as i32;
                matching.max_disparity =
                    (rect.disparity_at_depth(near) + RANGE_MARGIN).ceil() as i32;
            }
            let mut bounds = DisparityBounds::uniform(
                rect.width,
                rect.height,
                matching.min_disparity as f32,
                matching.max_disparity as f32,
            );
            // Pixels outside the left source image are never matched.
            for v in 0..rect.height {
                for u in 0..rect.width {
                    if rect.left_source(u, v).is_none() {
                        bounds.exclude(u, v);
                    }
                }
            }
            if let Some(masks) = masks
                && let Some(mask) = masks.get(*l)
            {
                let inside = erode(
                    &rect.warp_left_mask(mask),
                    rect.width,
                    rect.height,
                    options.mask_erosion,
                );
                for (i, &inside) in inside.iter().enumerate() {
                    if !inside {
                        bounds.exclude(i % rect.width, i / rect.width);
                    }
                }
            }
            if let Some(p) = predicted {
                let extra = &p[pair_index];
                if (extra.width, extra.height) != (rect.width, rect.height) {
                    return Err(StereoError::BoundsSize {
                        expected: (rect.width, rect.height),
                        got: (extra.width, extra.height),
                    });
                }
                for i in 0..bounds.min.len() {
                    bounds.min[i] = bounds.min[i].max(extra.min[i]);
                    bounds.max[i] = bounds.max[i].min(extra.max[i]);
                }
            }
            let disparity = match_rectified(&left, &right, &matching, Some(&bounds))?;
            let mut matched = 0;
            let mut candidates = Vec::new();
            for v in 0..rect.height {
                for u in 0..rect.width {
                    let d = disparity.data[v * rect.width + u];
                    if !d.is_finite() || d <= 0.0 {
                        continue;
                    }
                    matched += 1;
                    let p = rect.triangulate(u as f64, v as f64, f64::from(d));
                    if let Some((near, far)) = options.depth_range {
                        let z = rect.depth_of(&p);
                        if z < near || z > far {
                            continue;
                        }
                    }
                    if let Some(masks) = masks
                        && !self.in_hull(&p, masks, options.hull_slack)
                    {
                        continue;
                    }
                    let Some(src) = rect.left_source(u, v) else {
                        continue;
                    };
                    candidates.push((src, p));
                }
            }
            reports.push(PairReport {
                left: self.calibration.name(*l).to_string(),
                right: self.calibration.name(*r).to_string(),
                matched,
                kept: 0,
            });
            per_pair.push(candidates);
        }
        // Depth maps in each left camera's own pixels, for the cross-check.
        let depth_maps: Vec<Option<(usize, Vec<f32>)>> = self
            .pairs
            .iter()
            .zip(&per_pair)
            .map(|((l, _, _), cands)| {
                let img = frame.images.get(*l)?;
                let (w, h) = (img.width() as usize, img.height() as usize);
                let cam = self.calibration.camera_at(*l);
                let mut map = vec![f32::NAN; w * h];
                for (src, p) in cands {
                    let (x, y) = (src.x.round(), src.y.round());
                    if x >= 0.0 && y >= 0.0 && (x as usize) < w && (y as usize) < h {
                        map[y as usize * w + x as usize] = cam.camera_from_world(p).z as f32;
                    }
                }
                Some((w, map))
            })
            .collect();
        for (a, cands) in per_pair.iter().enumerate() {
            let la = self.pairs[a].0;
            let cam = self.calibration.camera_at(la);
            for (src, p) in cands {
                if let Some(tol) = options.pair_agreement {
                    let z = cam.camera_from_world(p).z;
                    let disagrees = self.pairs.iter().enumerate().any(|(b, (lb, _, _))| {
                        if b == a || *lb != la {
                            return false;
                        }
                        let Some((w, map)) = &depth_maps[b] else {
                            return false;
                        };
                        let h = map.len() / w;
                        let (x, y) = (src.x.round() as i64, src.y.round() as i64);
                        let mut seen = false;
                        for yy in (y - 1).max(0)..=(y + 1).min(h as i64 - 1) {
                            for xx in (x - 1).max(0)..=(x + 1).min(*w as i64 - 1) {
                                let zb = map[yy as usize * w + xx as usize];
                                if zb.is_nan() {
                                    continue;
                                }
                                if (f64::from(zb) - z).abs() <= tol {
                                    return false;
                                }
                                seen = true;
                            }
                        }
                        seen
                    });
                    if disagrees {
                        continue;
                    }
                }
                reports[a].kept += 1;
                points.push(*p);
            }
        }
        Ok((points, reports))
    }

    /// Whether every camera that sees `p` inside its image sees it within `slack` pixels
    /// of its mask.
    fn in_hull(&self, p: &Point3<f64>, masks: &[GrayImage], slack: usize) -> bool {
        for (cam, mask) in self.calibration.cameras().zip(masks) {
            let Some(px) = cam.project(p) else {
                return false;
            };
            let (x, y) = (px.x.round(), px.y.round());
            let (w, h) = (f64::from(mask.width()), f64::from(mask.height()));
            if x < 0.0 || y < 0.0 || x >= w || y >= h {
                continue;
            }
            let (x, y, s) = (x as i64, y as i64, slack as i64);
            let mut hit = false;
            'search: for yy in (y - s).max(0)..=(y + s).min(h as i64 - 1) {
                for xx in (x - s).max(0)..=(x + s).min(w as i64 - 1) {
                    if mask.get_pixel(xx as u32, yy as u32).0[0] > 0 {
                        hit = true;
                        break 'search;
                    }
                }
            }
            if !hit {
                return false;
            }
        }
        true
    }
}

/// Erodes a binary mask by `radius` pixels (square structuring element, separable).
fn erode(mask: &[bool], w: usize, h: usize, radius: usize) -> Vec<bool> {
    if radius == 0 {
        return mask.to_vec();
    }
    let mut tmp = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (x.saturating_sub(radius), (x + radius).min(w - 1));
            tmp[y * w + x] = (a..=b).all(|xx| mask[y * w + xx]) && x >= radius && x + radius < w;
        }
    }
    let mut out = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (y.saturating_sub(radius), (y + radius).min(h - 1));
            out[y * w + x] = (a..=b).all(|yy| tmp[yy * w + x]) && y >= radius && y + radius < h;
        }
    }
    out
}

/// One-call form: the reference-camera pairs of `calibration` (first camera as the
/// reference) applied to `frame`.
pub fn frame_cloud(
    calibration: &Calibration,
    frame: &Frame,
    options: &CloudOptions,
) -> Result<(Vec<Point3<f64>>, Vec<PairReport>), StereoError> {
    let sizes: Vec<(usize, usize)> = frame
        .images
        .iter()
        .map(|i| (i.width() as usize, i.height() as usize))
        .collect();
    if calibration.is_empty() {
        return Err(StereoError::UnknownCamera {
            camera: "(the calibration has no cameras)".into(),
        });
    }
    StereoRig::reference_pairs(calibration, &sizes, calibration.name(0))?.cloud(frame, options)
}
