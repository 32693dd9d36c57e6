//! How well a fitted frame agrees with its evidence, and whether to trust it.
//!
//! Agreement is measured where the evidence is independent of the fit's own residuals:
//! the silhouette IoU of the model with every view's mask (or, without masks, with the
//! view's *point mask*: the frame's 3-D points projected into the view and dilated), and
//! the share of the frame's points that lie near the fitted skin. A frame is *trusted*
//! when no [`Flag`] applies; every output and the exit status use this one definition.

use image::GrayImage;
use nalgebra::{Point2, Point3, Vector3};
use rayon::prelude::*;

use crate::camera::Camera;
use crate::contour::iou;
use crate::field::PosedModel;
use crate::observation::{Keypoints, MaskInclusion, ObservationSet, PointCloud};
use crate::render::model_silhouettes;

/// Thresholds of [`flags`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrustOptions {
    /// A frame is flagged when fewer of its points than this lie within
    /// `inlier_distance` of the skin. Default 0.5.
    pub min_inliers: f64,
    /// Metres. Default 0.02.
    pub inlier_distance: f64,
    /// A frame is flagged when a view's silhouette IoU is below this (views with masks
    /// only). Default 0.6.
    pub min_iou: f64,
    /// A frame is flagged when the detector's keypoints lie farther than this from the
    /// projected model joints, on average (confidence-weighted), as a fraction of the
    /// image height. Default 0.03 (58 px at 1920 rows).
    #[serde(default = "default_max_keypoint_error")]
    pub max_keypoint_error: f64,
    /// A frame is flagged when a segment's skin stands more than this many pixels
    /// outside a view's mask (views with masks only): a limb the views contradict.
    /// Default 8.
    #[serde(default = "default_max_protrusion_px")]
    pub max_protrusion_px: f64,
}

fn default_max_keypoint_error() -> f64 {
    0.03
}

fn default_max_protrusion_px() -> f64 {
    8.0
}

/// The keypoint error (fraction of the image height) at which [`Agreement::score`]'s
/// keypoint factor is one half.
const KEYPOINT_SCORE_SCALE: f64 = 0.02;

impl Default for TrustOptions {
    fn default() -> Self {
        TrustOptions {
            min_inliers: 0.5,
            inlier_distance: 0.02,
            min_iou: 0.6,
            max_keypoint_error: default_max_keypoint_error(),
            max_protrusion_px: default_max_protrusion_px(),
        }
    }
}

/// Why a frame is not trusted.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Flag {
    /// Too few of the frame's points lie near the fitted skin.
    FewInliers { fraction: f64, needed: f64 },
    /// The model's silhouette disagrees with a view's mask.
    SilhouetteMismatch {
        camera: String,
        iou: f64,
        needed: f64,
    },
    /// A shape coefficient sits on its bound: the body's proportions are not what the
    /// data say, only the nearest the model allows.
    ShapeOnBound { coefficient: String, value: f64 },
    /// Tracking lost the body here and it was found again by initialization.
    Reinitialized,
    /// The detector's keypoints lie far from the fitted joints.
    KeypointMismatch { error: f64, needed: f64 },
    /// A segment's skin stands outside a view's mask: the fit contradicts that view
    /// there.
    LimbOutside {
        segment: String,
        camera: String,
        /// How far outside, pixels.
        px: f64,
        allowed: f64,
    },
    /// The frame had no usable evidence (no points, no silhouettes).
    NoEvidence,
    /// The solver could not run (a non-finite cost).
    FitFailed { reason: String },
    /// The run has not finished this frame: the pose is tracking's, before the global
    /// fit, and was not scored (a result written while the run goes on, or left by an
    /// interrupted run).
    Unfinished,
}

impl std::fmt::Display for Flag {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Flag::FewInliers { fraction, needed } => write!(
                f,
                "only {:.0} % of the points lie near the fitted skin (need {:.0} %)",
                fraction * 100.0,
                needed * 100.0
            ),
            Flag::SilhouetteMismatch {
                camera,
                iou,
                needed,
            } => write!(
                f,
                "camera {camera}: silhouette IoU {iou:.2} (need {needed:.2})"
            ),
            Flag::ShapeOnBound { coefficient, value } => {
                write!(
                    f,
                    "shape coefficient {coefficient} = {value:.2} is on its bound"
                )
            }
            Flag::KeypointMismatch { error, needed } => write!(
                f,
                "the keypoints lie {:.1} % of the image height from the fitted joints (at most {:.1} %)",
                error * 100.0,
                needed * 100.0
            ),
            Flag::LimbOutside {
                segment,
                camera,
                px,
                allowed,
            } => write!(
                f,
                "camera {camera}: {segment} stands {px:.0} px outside the mask (at most {allowed:.0})"
            ),
            Flag::Reinitialized => write!(f, "tracking was lost and the body re-initialized"),
            Flag::NoEvidence => write!(f, "no points and no silhouettes"),
            Flag::FitFailed { reason } => write!(f, "the fit failed: {reason}"),
            Flag::Unfinished => write!(
                f,
                "the run did not finish this frame (tracking only, not scored)"
            ),
        }
    }
}

/// How well a posed model agrees with one frame's evidence.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Agreement {
    /// Per view (calibration order): silhouette IoU with the view's mask (or point
    /// mask, see `point_masks`); `None` for a view with neither.
    pub iou: Vec<Option<f64>>,
    /// Whether `iou` was measured against point masks, for a capture without masks:
    /// a ranking aid, not evidence of a wrong silhouette.
    pub point_masks: bool,
    /// Share of the frame's points within the inlier distance of the skin; `None`
    /// without points.
    pub inliers: Option<f64>,
    /// Mean distance of the detector's keypoints to the projected model joints
    /// (confidence-weighted), as a fraction of the image height; `None` without
    /// keypoints.
    #[serde(default)]
    pub keypoints: Option<f64>,
    /// Per view with a real mask: the share of the mask's pixels the model's silhouette
    /// does not cover (a limb the fit left out); `None` otherwise.
    #[serde(default)]
    pub uncovered: Vec<Option<f64>>,
    /// Per view with a real mask and the skin samples of the inside term: the segment
    /// that stands furthest outside the mask and by how many pixels (≤ 0 when the whole
    /// body is inside); `None` otherwise.
    #[serde(default)]
    pub protrusion: Vec<Option<(String, f64)>>,
}

impl Agreement {
    /// Mean IoU over the views that have a mask.
    pub fn mean_iou(&self) -> Option<f64> {
        let v: Vec<f64> = self.iou.iter().flatten().copied().collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    }

    /// One number to rank candidate fits by, higher is better: the mean silhouette IoU
    /// (point masks without real ones) times the share of inlying points times
    /// `1 / (1 + (e / 0.02)²)` for a keypoint error `e` (each factor 1 when absent).
    pub fn score(&self) -> f64 {
        let keypoints = self
            .keypoints
            .map_or(1.0, |e| 1.0 / (1.0 + (e / KEYPOINT_SCORE_SCALE).powi(2)));
        self.mean_iou().unwrap_or(1.0) * self.inliers.unwrap_or(1.0) * keypoints
    }
}

/// Scores posed models against one frame: its masks (or point masks) and points.
pub struct Judge<'a> {
    views: Vec<(&'a Camera, u32, u32)>,
    masks: Vec<Option<GrayImage>>,
    /// Whether the masks are the capture's (true) or made from the points.
    real_masks: bool,
    points: Option<&'a PointCloud>,
    keypoints: Option<&'a Keypoints>,
    inside: Option<&'a MaskInclusion>,
    inlier_distance: f64,
    /// Judge the inliers on every this-many-th point.
    stride: usize,
    /// Grid of the model's skin for its silhouettes, metres.
    voxel: f64,
}

/// The skin grid of a [`Judge`] that ranks candidates: 1.2 cm silhouettes agree with
/// 4 mm ones to IoU 0.99 in a third of the time of the 8 mm grid used to score results.
pub const RANKING_VOXEL: f64 = 0.012;
/// The skin grid of a [`Judge`] that scores a result (IoU 0.996 against a 4 mm grid).
pub const SCORING_VOXEL: f64 = 0.008;

/// Radius (pixels) of each point's disk in a point mask.
const POINT_MASK_RADIUS: i64 = 3;

impl<'a> Judge<'a> {
    /// A judge for a frame seen by `views` `(camera, width, height)` with `masks` (in the
    /// same order) when it has them; without masks, each view's mask is made from
    /// `points`.
    pub fn new(
        views: Vec<(&'a Camera, u32, u32)>,
        masks: Option<Vec<GrayImage>>,
        points: Option<&'a PointCloud>,
        inlier_distance: f64,
    ) -> Judge<'a> {
        let real_masks = masks.is_some();
        let masks = match masks {
            Some(m) => m.into_iter().map(Some).collect(),
            None => views
                .iter()
                .map(|(camera, w, h)| points.map(|p| point_mask(camera, *w, *h, p.points())))
                .collect(),
        };
        let stride = points.map_or(1, |p| (p.points().len() / 2000).max(1));
        Judge {
            views,
            masks,
            real_masks,
            points,
            keypoints: None,
            inside: None,
            inlier_distance,
            stride,
            voxel: RANKING_VOXEL,
        }
    }

    /// The same judge with silhouettes meshed on a `voxel` grid (metres).
    pub fn with_voxel(mut self, voxel: f64) -> Judge<'a> {
        self.voxel = voxel;
        self
    }

    /// The same judge also measuring how far the skin stands outside the masks, with the
    /// frame's inside term (its skin samples and the masks' signed distances).
    pub fn with_inside(mut self, inside: Option<&'a MaskInclusion>) -> Judge<'a> {
        self.inside = inside;
        self
    }

    /// The same judge also measuring the distance of a detector's `keypoints` to the
    /// model's joints.
    pub fn with_keypoints(mut self, keypoints: Option<&'a Keypoints>) -> Judge<'a> {
        self.keypoints = keypoints;
        self
    }

    /// Whether the IoUs are against real masks (not point masks).
    pub fn has_masks(&self) -> bool {
        self.real_masks
    }

    /// The body's lowest and highest point along `up` (metres), as its silhouettes show
    /// them: in each view with a real mask, the mask's extreme pixels along the image
    /// direction of `up` are cast onto the upright plane through `centre` that faces the
    /// camera; the median over the views. Silhouettes see the feet and the top of the head,
    /// which stereo points thin out at. `None` without masks.
    pub fn vertical_extent(&self, centre: &Point3<f64>, up: &Vector3<f64>) -> Option<(f64, f64)> {
        if !self.real_masks {
            return None;
        }
        let (mut lows, mut highs) = (Vec::new(), Vec::new());
        for ((camera, _, _), mask) in self.views.iter().zip(&self.masks) {
            let Some(mask) = mask else { continue };
            let (Some(c), Some(a)) = (camera.project(centre), camera.project(&(centre + up * 0.1)))
            else {
                continue;
            };
            let Some(dir) = (a - c).try_normalize(1e-9) else {
                continue;
            };
            // (position along the image's up, pixel) of the lowest and highest pixel.
            type Extreme = Option<(f64, Point2<f64>)>;
            let (mut lo, mut hi): (Extreme, Extreme) = (None, None);
            for (x, y, p) in mask.enumerate_pixels() {
                if p[0] < 128 {
                    continue;
                }
                let q = Point2::new(x as f64, y as f64);
                let s = (q - c).dot(&dir);
                if lo.is_none_or(|l| s < l.0) {
                    lo = Some((s, q));
                }
                if hi.is_none_or(|h| s > h.0) {
                    hi = Some((s, q));
                }
            }
            let (Some(lo), Some(hi)) = (lo, hi) else {
                continue;
            };
            let eye = camera.centre();
            let mut normal = centre - eye;
            normal -= up * normal.dot(up);
            let Some(normal) = normal.try_normalize(1e-9) else {
                continue;
            };
            let height_at = |px: &Point2<f64>| {
                let (o, d) = camera.ray(px);
                let denom = d.dot(&normal);
                (denom.abs() > 1e-9).then(|| {
                    let t = (centre - o).dot(&normal) / denom;
                    (o + d.as_ref() * t).coords.dot(up)
                })
            };
            if let (Some(l), Some(h)) = (height_at(&lo.1), height_at(&hi.1)) {
                lows.push(l);
                highs.push(h);
            }
        }
        let median = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        (!lows.is_empty()).then(|| (median(lows), median(highs)))
    }

    /// The agreement of `posed` with the frame.
    pub fn agreement(&self, posed: &PosedModel) -> Agreement {
        let silhouettes = model_silhouettes(posed, &self.views, self.voxel);
        let iou = silhouettes
            .iter()
            .zip(&self.masks)
            .map(|(s, m)| m.as_ref().map(|m| iou(m, s)))
            .collect();
        let uncovered = silhouettes
            .iter()
            .zip(&self.masks)
            .map(|(s, m)| {
                m.as_ref()
                    .filter(|_| self.real_masks)
                    .map(|m| uncovered_fraction(m, s))
            })
            .collect();
        let protrusion = match self.inside {
            Some(inside) if self.real_masks => inside
                .protrusion(posed)
                .into_iter()
                .map(|per_segment| {
                    per_segment
                        .iter()
                        .enumerate()
                        .filter(|(_, d)| d.is_finite())
                        .max_by(|a, b| a.1.total_cmp(b.1))
                        .map(|(s, d)| (posed.model().segments()[s].name.clone(), *d))
                })
                .collect(),
            _ => Vec::new(),
        };
        let inliers = self.points.map(|cloud| {
            let judged: Vec<usize> = (0..cloud.len()).step_by(self.stride).collect();
            let near = judged
                .par_iter()
                .filter(|&&i| cloud.skin_distance(posed, i) < self.inlier_distance)
                .count();
            near as f64 / judged.len().max(1) as f64
        });
        let keypoints = self.keypoints.and_then(|set| {
            let (mut sum, mut weights) = (0.0, 0.0);
            for (i, k) in set.keypoints().iter().enumerate() {
                let Some((_, _, height)) = self.views.get(k.camera) else {
                    continue;
                };
                let d = set.value(posed, 2 * i).hypot(set.value(posed, 2 * i + 1));
                sum += k.weight * d / *height as f64;
                weights += k.weight;
            }
            (weights > 0.0).then(|| sum / weights)
        });
        Agreement {
            iou,
            point_masks: !self.real_masks,
            inliers,
            keypoints,
            uncovered,
            protrusion,
        }
    }
}

/// The share of `mask`'s pixels that `model` (a silhouette of the same size) leaves
/// uncovered; 0 for an empty mask.
pub fn uncovered_fraction(mask: &GrayImage, model: &GrayImage) -> f64 {
    let (mut fg, mut missed) = (0usize, 0usize);
    for (m, s) in mask.pixels().zip(model.pixels()) {
        if m[0] >= 128 {
            fg += 1;
            missed += usize::from(s[0] < 128);
        }
    }
    if fg == 0 {
        0.0
    } else {
        missed as f64 / fg as f64
    }
}

/// A silhouette ray grazes a segment when its peak lies on that segment with
/// `|F(x*) − L|` below this.
const GRAZING: f64 = 0.15;
/// Rays of one view that must graze a segment for the view to see its outline.
const MIN_GRAZING_RAYS: usize = 3;
/// Stereo points within [`ON_SKIN`] of a segment's skin (field residual) that show the
/// segment to the stereo pair.
const MIN_SEGMENT_POINTS: usize = 10;
const ON_SKIN: f64 = 0.1;

/// How many views see each joint of `posed` in a frame's `observations` (docs/method.md
/// §5, "Observed and inferred joints"): a joint is seen by a view when the view's
/// silhouette rays graze its segment or its parent's (at least [`MIN_GRAZING_RAYS`]), or
/// the view has a keypoint of it; stereo points on either segment (at least
/// [`MIN_SEGMENT_POINTS`]) count as the two views of a stereo pair (`stereo`: the points
/// are on the skin, stereo's or a scan's). Points of a visual hull are not the skin and
/// show no segment. Indexed by joint.
pub fn joint_views(
    posed: &PosedModel,
    observations: &crate::observation::FrameObservations,
    stereo: bool,
) -> Vec<usize> {
    let model = posed.model();
    let n = model.segments().len();
    // Per view (set), which segments its rays graze.
    let seen: Vec<Vec<bool>> = observations
        .silhouettes
        .par_iter()
        .map(|set| {
            let mut count = vec![0usize; n];
            for ray in set.rays() {
                let peak = ray.peak(posed);
                if let Some(s) = peak.segment
                    && (peak.value - crate::primitive::LEVEL).abs() < GRAZING
                {
                    count[s] += 1;
                }
            }
            count.iter().map(|&c| c >= MIN_GRAZING_RAYS).collect()
        })
        .collect();
    let mut stereo_segments = vec![false; n];
    if stereo && let Some(cloud) = &observations.points {
        let mut count = vec![0usize; n];
        for p in cloud.points() {
            let f = posed.field(p);
            if let Some(s) = f.segment
                && f.residual().abs() < ON_SKIN
            {
                count[s] += 1;
            }
        }
        for (s, c) in count.iter().enumerate() {
            stereo_segments[s] = *c >= MIN_SEGMENT_POINTS;
        }
    }
    let keypoint_views = observations.keypoints.as_ref().map(|k| {
        let mut by_joint: Vec<std::collections::BTreeSet<usize>> = vec![Default::default(); n];
        for kp in k.keypoints().iter().filter(|kp| kp.weight > 0.0) {
            by_joint[kp.joint].insert(kp.camera);
        }
        by_joint
    });
    let joints = model.skeleton().joints();
    (0..n)
        .map(|j| {
            let own = |s: usize| std::iter::once(s).chain(joints[s].parent);
            let silhouettes = seen.iter().filter(|view| own(j).any(|s| view[s])).count();
            let by_keypoints = keypoint_views.as_ref().map_or(0, |k| k[j].len());
            let by_stereo = if own(j).any(|s| stereo_segments[s]) {
                2
            } else {
                0
            };
            silhouettes.max(by_keypoints).max(by_stereo)
        })
        .collect()
}

/// A view's mask made from 3-D points: each projected point marks a disk of
/// [`POINT_MASK_RADIUS`] pixels.
pub fn point_mask(camera: &Camera, width: u32, height: u32, points: &[Point3<f64>]) -> GrayImage {
    let mut mask = GrayImage::new(width, height);
    let r = POINT_MASK_RADIUS;
    for p in points {
        let Some(px) = camera.project(p) else {
            continue;
        };
        let (x, y) = (px.x.round() as i64, px.y.round() as i64);
        for yy in (y - r).max(0)..=(y + r).min(height as i64 - 1) {
            for xx in (x - r).max(0)..=(x + r).min(width as i64 - 1) {
                if (xx - x).pow(2) + (yy - y).pow(2) <= r * r {
                    mask.put_pixel(xx as u32, yy as u32, image::Luma([255]));
                }
            }
        }
    }
    mask
}

/// The flags of one frame (see [`Flag`]); `names` are the views' camera names.
pub fn flags(agreement: &Agreement, names: &[String], options: &TrustOptions) -> Vec<Flag> {
    let mut out = Vec::new();
    if let Some(fraction) = agreement.inliers
        && fraction < options.min_inliers
    {
        out.push(Flag::FewInliers {
            fraction,
            needed: options.min_inliers,
        });
    }
    for (camera, iou) in names.iter().zip(&agreement.iou) {
        if !agreement.point_masks
            && let Some(iou) = *iou
            && iou < options.min_iou
        {
            out.push(Flag::SilhouetteMismatch {
                camera: camera.clone(),
                iou,
                needed: options.min_iou,
            });
        }
    }
    for (camera, worst) in names.iter().zip(&agreement.protrusion) {
        if let Some((segment, px)) = worst
            && *px > options.max_protrusion_px
        {
            out.push(Flag::LimbOutside {
                segment: segment.clone(),
                camera: camera.clone(),
                px: *px,
                allowed: options.max_protrusion_px,
            });
        }
    }
    if let Some(error) = agreement.keypoints
        && error > options.max_keypoint_error
    {
        out.push(Flag::KeypointMismatch {
            error,
            needed: options.max_keypoint_error,
        });
    }
    out
}
