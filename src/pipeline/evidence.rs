//! The evidence of a capture frame: what its images say about where the skin is
//! (paper §4.2, docs/method.md §4).
//!
//! * **3-D points** from correlation stereo of the rig's nearly parallel camera pairs.
//!   The pairs are chosen from the calibration (optical axes at most
//!   [`EvidenceOptions::max_pair_angle`] apart) and rectified once per capture. The
//!   disparity search is bounded by geometry, never by a constant: with a predicted body
//!   (the previous frame's fit) each pixel searches only the disparities of the
//!   predicted skin there (paper §4.2.1: fewer false matches, and windows at the body's
//!   depth), widened by [`EvidenceOptions::prediction_margin`] behind it and
//!   [`EvidenceOptions::prediction_reach`] in front of it; without one, the
//!   depths come from where the masks' lines of sight meet (or where the rig is aimed)
//!   plus and minus the body's size, or, for a parallel rig without masks, from the
//!   image size: a body of the model's size fills between twice and an eighth of the
//!   image height.
//! * **The visual hull** of the masks stands in for stereo where stereo finds fewer than
//!   [`EvidenceOptions::min_points`] points (a wide ring of cameras, a body with little
//!   texture).
//! * **Silhouette rays** through the outer contour of every view's mask, or, without
//!   masks, through the contour an active contour finds in the image around the
//!   predicted model ([`image_contours`]), edges whose stereo depth disagrees with the
//!   body's rejected.
//! * **Background rays** where the predicted model stands outside a mask
//!   ([`EvidenceOptions::outside_margin`]): they must miss the body.
//! * **Lines of sight** to the stereo points ([`EvidenceOptions::free_space_lines`]):
//!   nothing of the body lies between a camera and what it sees.
//!
//! Without masks, stereo sees the whole scene and the subject is cut out of it
//! ([`isolate_subject`]).

use std::sync::Arc;
use std::time::Instant;

use image::{GrayImage, RgbImage};
use nalgebra::{Point2, Point3, Vector3};

use super::PipelineError;
use crate::calib::{Calibration, NamedCamera};
use crate::camera::Camera;
use crate::capture::{Capture, Frame};
use crate::contour::hull::{HullOptions, masks_centre, visual_hull_surface};
use crate::contour::snake::{self, EdgeMap, SnakeOptions, outline_snaxels};
use crate::contour::{
    ContourOptions, background_band, mask_contour_rays, model_outside_mask, rays_through,
};
use crate::field::PosedModel;
use crate::observation::{
    FrameObservations, MaskInclusion, PointCloud, Ray, RaySet, SightLines, SignedDistance,
    SkinSamples,
};
use crate::pipeline::quality::SCORING_VOXEL;
use crate::render::model_silhouettes;
use crate::skeleton::Axis;
use crate::stereo::subject::{Aim, SubjectOptions, isolate_subject, rig_aim};
use crate::stereo::{CloudOptions, DepthMargin, DisparityBounds, StereoRig};

/// Where a frame's silhouette contours come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SilhouetteSource {
    /// The outer contours of the capture's foreground masks.
    Masks,
    /// An active contour in each image around the predicted model.
    Images,
    /// No silhouettes: 3-D points only.
    None,
}

/// The Eq. 6 user weights `λ ∈ (0, 1]` of each observation type.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Lambdas {
    /// Stereo (or visual-hull) points. Default 1.
    pub points: f64,
    /// Silhouette rays. Default 1.
    pub silhouettes: f64,
    /// 2-D keypoints (an initialization's clicks). Default 1.
    pub keypoints: f64,
    /// Free space: lines of sight to the stereo points. Default 1.
    pub free_space: f64,
    /// Background rays near the masks' silhouettes. Default 1.
    pub background: f64,
    /// The skin inside the masks ([`crate::observation::MaskInclusion`]). Default
    /// [`INSIDE_LAMBDA`].
    #[serde(default = "inside_lambda")]
    pub inside: f64,
}

/// The default weight of the skin inside the masks (`capture --lambda-inside`). Lower, the
/// skin of a body the model cannot follow exactly (a box-like mannequin) shrinks less
/// inside the silhouettes, but a limb outside them is pushed back less firmly: at 0.3
/// RiggedFigure's held-out IoU rose by 0.03 and CesiumMan-turned-30° lost an arm
/// (BENCHMARKS.md, "The captures, before and after").
pub const INSIDE_LAMBDA: f64 = 1.0;

fn inside_lambda() -> f64 {
    INSIDE_LAMBDA
}

impl Default for Lambdas {
    fn default() -> Self {
        Lambdas {
            points: 1.0,
            silhouettes: 1.0,
            keypoints: 1.0,
            free_space: 1.0,
            background: 1.0,
            inside: INSIDE_LAMBDA,
        }
    }
}

/// Tunables of [`CaptureEvidence`].
#[derive(Debug, Clone)]
pub struct EvidenceOptions {
    /// Correlation stereo; its `depth_range`, when set, replaces the geometric one for
    /// frames without a prediction. Default [`CloudOptions::default`].
    pub stereo: CloudOptions,
    /// Use the capture's masks (restrict stereo to them, take silhouettes from them).
    /// False fits the capture as if it had none. Default true.
    pub use_masks: bool,
    /// Default [`SilhouetteSource::Masks`].
    pub silhouettes: SilhouetteSource,
    /// Mask contour sampling. Default [`ContourOptions::default`].
    pub contour: ContourOptions,
    /// Active contours in images. Default [`ImageContourOptions::default`].
    pub image_contours: ImageContourOptions,
    /// Depth margin around the predicted skin for the disparity search, metres.
    /// Default 0.15.
    pub prediction_margin: f64,
    /// How far in front of the predicted skin (towards the camera) the search still
    /// looks, as a fraction of the body's size: a limb that moved towards the cameras,
    /// or that tracking placed against the trunk while it is in front of it, is found
    /// again — searched only around the prediction, a lost limb would never be. With
    /// masks, pixels of the mask that the prediction misses search the predicted body's
    /// whole depth range widened the same way. Default 0.3.
    pub prediction_reach: f64,
    /// Cameras whose optical axes differ by more than this (radians) are not paired
    /// for correlation stereo (windows assume nearly parallel views). Default 25°.
    pub max_pair_angle: f64,
    /// Fewer stereo points than this (and masks): the visual hull's surface is used.
    /// Default 500.
    pub min_points: usize,
    /// With masks: background pixels up to this many pixels outside each silhouette
    /// (one every `background_spacing` pixels) give rays that must miss the body, so
    /// that a limb standing outside the silhouette is pushed back in — contour rays
    /// alone only pull the skin onto the outline where it is near. 0 turns them off.
    /// Measured with a 20 px band over six captures (BENCHMARKS.md), they did not
    /// improve the held-out views on average. Default 0.
    pub background_band: u32,
    /// Default 8.
    pub background_spacing: u32,
    /// With masks and a prediction: where the predicted model covers background more
    /// than this many pixels from the silhouette (one pixel every `outside_spacing`, at
    /// most `outside_max` per view), rays that must miss the body. A limb that tracking
    /// let wander out of the silhouette — where no contour ray is near and, in frontal
    /// views, no stereo point either — is pushed back in; a model inside its silhouettes
    /// gets none. `None` turns them off. Default `Some(3)`.
    pub outside_margin: Option<u32>,
    /// Default 4.
    pub outside_spacing: u32,
    /// Default 400.
    pub outside_max: usize,
    /// Lines of sight from the reference camera to this many of the stereo points (evenly
    /// chosen) must not pass through the body ([`SightLines`]): stereo sees one side of
    /// the body, and without them a body standing in front of the points, their surface
    /// on its back, fits them as well. 0 turns them off. Default 300.
    pub free_space_lines: usize,
    /// They stop this far short of their point, metres (stereo noise). Default 0.03.
    pub free_space_margin: f64,
    /// With masks: the skin must project inside every view's mask
    /// ([`crate::observation::MaskInclusion`]), at skin samples this far apart (metres),
    /// evaluated at every iteration of a fit. `None` turns it off. Default 3 cm.
    pub inside_spacing: Option<f64>,
    /// Default [`HullOptions::default`].
    pub hull: HullOptions,
    /// Default [`Lambdas::default`].
    pub lambdas: Lambdas,
}

impl Default for EvidenceOptions {
    fn default() -> Self {
        EvidenceOptions {
            stereo: CloudOptions::default(),
            use_masks: true,
            silhouettes: SilhouetteSource::Masks,
            contour: ContourOptions::default(),
            image_contours: ImageContourOptions::default(),
            prediction_margin: 0.15,
            prediction_reach: 0.3,
            max_pair_angle: 25f64.to_radians(),
            min_points: 500,
            free_space_lines: 300,
            background_band: 0,
            background_spacing: 8,
            outside_margin: Some(3),
            outside_spacing: 4,
            outside_max: 400,
            free_space_margin: 0.03,
            inside_spacing: Some(0.03),
            hull: HullOptions::default(),
            lambdas: Lambdas::default(),
        }
    }
}

/// Where a frame's 3-D points came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PointSource {
    Stereo,
    /// Stereo over the whole scene (no masks), cut down to the subject.
    StereoSubject,
    /// The surface of the masks' visual hull: near the body, not on its skin.
    VisualHull,
    /// Points all round the body that lie on its skin: a scanner's, or a mesh sampled
    /// (`softcap fit`, [`crate::pipeline::ObservedSequence::scans`]).
    Scan,
    /// No points at all.
    None,
}

/// One frame's observations, with where they came from.
#[derive(Debug, Clone)]
pub struct FrameEvidence {
    pub observations: FrameObservations,
    pub source: PointSource,
    /// Per view, the contour found in the image (with [`SilhouetteSource::Images`]).
    pub contours: Vec<ViewContour>,
    /// Seconds spent on stereo (or the hull) and on silhouettes.
    pub stereo_seconds: f64,
    pub silhouette_seconds: f64,
}

/// The evidence of a capture's frames: the stereo rig is chosen and rectified once.
pub struct CaptureEvidence<'c> {
    capture: &'c Capture,
    options: EvidenceOptions,
    rig: Option<StereoRig>,
    /// Why camera pairs were not used for stereo, for the report.
    skipped_pairs: Vec<String>,
    body_size: f64,
    up: Vector3<f64>,
    aim: Option<Aim>,
    /// Focal length (px) and image height of the stereo reference camera.
    reference_view: Option<(f64, f64)>,
    /// The model's skin samples, for the skin inside the masks.
    skin: Option<Arc<SkinSamples>>,
}

impl<'c> CaptureEvidence<'c> {
    /// Prepares `capture` for a body about `body_size` metres tall (its largest extent)
    /// in a world whose up axis is `up`.
    pub fn new(
        capture: &'c Capture,
        body_size: f64,
        up: Axis,
        options: EvidenceOptions,
    ) -> Result<CaptureEvidence<'c>, PipelineError> {
        let calib = capture.calibration();
        let first = capture
            .frames()
            .first()
            .ok_or_else(|| PipelineError::NoFrames {
                path: capture.root().to_path_buf(),
            })?;
        let sizes = capture.image_sizes(first)?;
        let (pairs, skipped_pairs) = stereo_pairs(calib, options.max_pair_angle);
        let rig = if pairs.is_empty() {
            None
        } else {
            Some(StereoRig::new(calib, &sizes, &pairs)?)
        };
        let reference_view = pairs.first().map(|&(l, _)| {
            let k = calib.camera_at(l).k();
            (0.5 * (k[(0, 0)] + k[(1, 1)]), sizes[l].1 as f64)
        });
        let cameras: Vec<&Camera> = calib.cameras().collect();
        Ok(CaptureEvidence {
            capture,
            aim: rig_aim(&cameras),
            options,
            rig,
            skipped_pairs,
            body_size,
            up: up.unit(),
            reference_view,
            skin: None,
        })
    }

    /// Keeps `model`'s skin inside the masks (when [`EvidenceOptions::inside_spacing`]
    /// asks for it and the capture's masks are used).
    pub fn with_skin_of(mut self, model: &crate::model::Model) -> CaptureEvidence<'c> {
        if let Some(spacing) = self.options.inside_spacing
            && self.uses_masks()
        {
            self.skin = Some(Arc::new(SkinSamples::of(model, spacing)));
        }
        self
    }

    /// The capture.
    pub fn capture(&self) -> &Capture {
        self.capture
    }

    /// The options.
    pub fn options(&self) -> &EvidenceOptions {
        &self.options
    }

    /// The stereo rig, when the calibration has nearly parallel pairs.
    pub fn rig(&self) -> Option<&StereoRig> {
        self.rig.as_ref()
    }

    /// Camera pairs not used for stereo, with the reason.
    pub fn skipped_pairs(&self) -> &[String] {
        &self.skipped_pairs
    }

    /// Whether the frames' masks are used.
    pub fn uses_masks(&self) -> bool {
        self.options.use_masks && self.capture.has_masks()
    }

    /// The masks of frame `name` (when used), in calibration order.
    pub fn masks(&self, name: &str) -> Result<Option<Vec<GrayImage>>, PipelineError> {
        if !self.uses_masks() {
            return Ok(None);
        }
        Ok(self.capture.load_masks(name)?)
    }

    /// The evidence of frame `name`; `predicted`, the model where the body is expected
    /// (the previous frame's fit, moved on), bounds the stereo search and places the
    /// active contours.
    pub fn frame(
        &self,
        name: &str,
        predicted: Option<&PosedModel>,
    ) -> Result<FrameEvidence, PipelineError> {
        let t = Instant::now();
        let mut frame = self.capture.load_frame(name)?;
        if !self.uses_masks() {
            frame.masks = None;
        }
        let (points, source) = self.points(&frame, predicted)?;
        let free_space = match (&points, source) {
            (Some(cloud), PointSource::Stereo | PointSource::StereoSubject) => {
                self.free_space(cloud.points())?
            }
            _ => None,
        };
        let stereo_seconds = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let (silhouettes, contours) = match (self.options.silhouettes, predicted) {
            (SilhouetteSource::Masks, _) => (self.mask_rays(&frame)?, Vec::new()),
            (SilhouetteSource::Images, Some(posed)) => {
                let stereo: &[Point3<f64>] = points.as_ref().map_or(&[], |p| p.points());
                self.image_rays(&frame.images, posed, stereo)?
            }
            _ => (Vec::new(), Vec::new()),
        };
        Ok(FrameEvidence {
            observations: FrameObservations {
                points,
                background: if self.options.silhouettes == SilhouetteSource::Masks {
                    let mut rays = self.background_rays(&frame)?;
                    rays.extend(self.outside_rays(&frame, predicted)?);
                    rays
                } else {
                    Vec::new()
                },
                inside: match (&self.skin, &frame.masks) {
                    (Some(skin), Some(masks))
                        if self.options.silhouettes == SilhouetteSource::Masks =>
                    {
                        self.inside(skin, masks)?
                    }
                    _ => None,
                },
                silhouettes,
                free_space,
                joints: None,
                keypoints: None,
            },
            source,
            contours,
            stereo_seconds,
            silhouette_seconds: t.elapsed().as_secs_f64(),
        })
    }

    /// Silhouette rays from the images of frame `name` around `posed` (a fitted model),
    /// for refinement rounds; `stereo` are the frame's points (the depth test).
    pub fn image_silhouettes(
        &self,
        name: &str,
        posed: &PosedModel,
        stereo: &[Point3<f64>],
    ) -> Result<(Vec<RaySet>, Vec<ViewContour>), PipelineError> {
        let images = self.capture.load_images(name)?;
        self.image_rays(&images, posed, stereo)
    }

    fn points(
        &self,
        frame: &Frame,
        predicted: Option<&PosedModel>,
    ) -> Result<(Option<PointCloud>, PointSource), PipelineError> {
        let mut points = Vec::new();
        let mut source = PointSource::Stereo;
        if let Some(rig) = &self.rig {
            let mut options = self.options.stereo.clone();
            options.use_masks = frame.masks.is_some();
            let bounds = match predicted {
                Some(posed) => {
                    let (range, bounds) = self.predicted_bounds(rig, posed, frame.masks.is_some());
                    options.depth_range = Some(range);
                    Some(bounds)
                }
                None => {
                    if options.depth_range.is_none() {
                        options.depth_range = self.geometric_depth_range(rig, frame);
                    }
                    None
                }
            };
            let (found, _) = rig.cloud_within(frame, &options, bounds.as_deref())?;
            points = found;
            if frame.masks.is_none()
                && let Some(aim) = &self.aim
            {
                points = isolate_subject(&points, &self.up, aim, &SubjectOptions::default());
                source = PointSource::StereoSubject;
            }
        }
        if points.len() < self.options.min_points
            && let Some(masks) = &frame.masks
        {
            let calib = self.capture.calibration();
            let views: Vec<(&Camera, &GrayImage)> = calib.cameras().zip(masks).collect();
            let hull = visual_hull_surface(&views, &self.options.hull);
            if hull.len() > points.len() {
                points = hull;
                source = PointSource::VisualHull;
            }
        }
        if points.is_empty() {
            return Ok((None, PointSource::None));
        }
        let name = format!("{} frame {}", self.capture.root().display(), frame.name);
        let cloud = PointCloud::new(points, &name)?.with_lambda(self.options.lambdas.points)?;
        Ok((Some(cloud), source))
    }

    /// Lines of sight from the stereo reference camera to evenly chosen `points`.
    fn free_space(&self, points: &[Point3<f64>]) -> Result<Option<SightLines>, PipelineError> {
        let n = self.options.free_space_lines;
        let (Some(rig), true) = (&self.rig, n > 0 && !points.is_empty()) else {
            return Ok(None);
        };
        let Some((left, _, _)) = rig.pairs().first() else {
            return Ok(None);
        };
        let eye = self.capture.calibration().camera_at(*left).centre();
        let step = points.len().div_ceil(n).max(1);
        let chosen: Vec<Point3<f64>> = points.iter().step_by(step).copied().collect();
        Ok(Some(
            SightLines::new(
                eye,
                &chosen,
                self.options.free_space_margin,
                "stereo lines of sight",
            )?
            .with_lambda(self.options.lambdas.free_space)?,
        ))
    }

    /// Depths (near, far) along the reference camera's axis of a frame without a
    /// prediction (see the module documentation).
    fn geometric_depth_range(&self, rig: &StereoRig, frame: &Frame) -> Option<(f64, f64)> {
        let calib = self.capture.calibration();
        let (left, _, _) = rig.pairs().first()?;
        let reference = calib.camera_at(*left);
        let centre = match (&frame.masks, &self.aim) {
            (Some(masks), _) => {
                let views: Vec<(&Camera, &GrayImage)> = calib.cameras().zip(masks).collect();
                masks_centre(&views)
            }
            (None, Some(Aim::Point(p))) => Some(*p),
            _ => None,
        };
        let depth = centre
            .map(|c| reference.camera_from_world(&c).z)
            .filter(|z| *z > 0.0);
        Some(match depth {
            Some(z) => ((z - self.body_size).max(0.1 * z), z + self.body_size),
            None => {
                let (focal, height) = self.reference_view?;
                let near = focal * self.body_size / (2.0 * height);
                (near, 16.0 * near)
            }
        })
    }

    /// Per-pair disparity bounds from the predicted skin, and its depth range.
    fn predicted_bounds(
        &self,
        rig: &StereoRig,
        posed: &PosedModel,
        masks_used: bool,
    ) -> ((f64, f64), Vec<DisparityBounds>) {
        let skin = crate::mesh::extract(posed, &crate::mesh::MeshOptions { voxel: 0.02 });
        let margin = self.options.prediction_margin;
        let front = margin.max(self.options.prediction_reach * self.body_size);
        let calib = self.capture.calibration();
        let (mut near, mut far) = (f64::INFINITY, 0.0f64);
        let bounds = rig
            .pairs()
            .iter()
            .map(|(l, _, rect)| {
                let (mut pair_near, mut pair_far) = (f64::INFINITY, 0.0f64);
                for p in &skin.vertices {
                    let z = calib.camera_at(*l).camera_from_world(p).z;
                    near = near.min(z);
                    far = far.max(z);
                    let z = rect.depth_of(p);
                    pair_near = pair_near.min(z);
                    pair_far = pair_far.max(z);
                }
                // Skin vertices are about 2 cm apart: splat each over the pixels that
                // spacing covers at the body's nearest depth.
                let reach = (rect.focal * 0.02 / pair_near.max(0.1)).ceil() as usize + 1;
                let depth_margin = DepthMargin {
                    near: front,
                    far: margin,
                    unreached: masks_used.then_some((pair_near - front, pair_far + margin)),
                };
                rect.bounds_from_points(&skin.vertices, &depth_margin, reach)
            })
            .collect();
        (((near - front).max(0.05), far + margin), bounds)
    }

    fn mask_rays(&self, frame: &Frame) -> Result<Vec<RaySet>, PipelineError> {
        let Some(masks) = &frame.masks else {
            return Ok(Vec::new());
        };
        let calib = self.capture.calibration();
        let mut out = Vec::new();
        for (named, mask) in calib.iter().zip(masks) {
            let (name, camera) = (&named.name, &named.camera);
            if let Some(rays) = mask_contour_rays(camera, mask, &self.options.contour, name)? {
                out.push(rays.with_lambda(self.options.lambdas.silhouettes)?);
            }
        }
        Ok(out)
    }

    fn background_rays(&self, frame: &Frame) -> Result<Vec<RaySet>, PipelineError> {
        let (Some(masks), true) = (&frame.masks, self.options.background_band > 0) else {
            return Ok(Vec::new());
        };
        let options = ContourOptions {
            spacing: self.options.background_spacing.max(1),
            background_band: self.options.background_band,
            ..ContourOptions::default()
        };
        let calib = self.capture.calibration();
        calib
            .iter()
            .zip(masks)
            .filter_map(|(named, mask)| {
                self.background_set(named, &background_band(mask, &options))
            })
            .collect()
    }

    /// Background rays of camera `named` through `pixels`; `None` when there are none.
    fn background_set(
        &self,
        named: &NamedCamera,
        pixels: &[Point2<f64>],
    ) -> Option<Result<RaySet, PipelineError>> {
        (!pixels.is_empty()).then(|| {
            Ok(
                RaySet::background(rays_through(&named.camera, pixels), &named.name)?
                    .with_lambda(self.options.lambdas.background)?,
            )
        })
    }

    /// Rays through the pixels where `predicted` stands outside the masks
    /// ([`EvidenceOptions::outside_margin`]).
    fn outside_rays(
        &self,
        frame: &Frame,
        predicted: Option<&PosedModel>,
    ) -> Result<Vec<RaySet>, PipelineError> {
        let (Some(masks), Some(posed), Some(margin)) =
            (&frame.masks, predicted, self.options.outside_margin)
        else {
            return Ok(Vec::new());
        };
        let calib = self.capture.calibration();
        let views: Vec<(&Camera, u32, u32)> = calib
            .cameras()
            .zip(masks)
            .map(|(c, m)| (c, m.width(), m.height()))
            .collect();
        let silhouettes = model_silhouettes(posed, &views, SCORING_VOXEL);
        calib
            .iter()
            .zip(masks)
            .zip(&silhouettes)
            .filter_map(|((named, mask), model)| {
                let mut pixels =
                    model_outside_mask(mask, model, margin, self.options.outside_spacing.max(1));
                if pixels.len() > self.options.outside_max {
                    let step = pixels.len().div_ceil(self.options.outside_max.max(1));
                    pixels = pixels.into_iter().step_by(step).collect();
                }
                self.background_set(named, &pixels)
            })
            .collect()
    }

    /// The skin inside every view's mask: the samples and each mask's signed distance.
    fn inside(
        &self,
        skin: &Arc<SkinSamples>,
        masks: &[GrayImage],
    ) -> Result<Option<MaskInclusion>, PipelineError> {
        let views: Vec<(Camera, Arc<SignedDistance>)> = self
            .capture
            .calibration()
            .cameras()
            .zip(masks)
            .map(|(c, m)| (c.clone(), Arc::new(SignedDistance::of_mask(m))))
            .collect();
        if views.is_empty() || skin.points.is_empty() {
            return Ok(None);
        }
        Ok(Some(
            MaskInclusion::new(skin.clone(), views, "the masks")?
                .with_lambda(self.options.lambdas.inside)?,
        ))
    }

    fn image_rays(
        &self,
        images: &[RgbImage],
        posed: &PosedModel,
        stereo: &[Point3<f64>],
    ) -> Result<(Vec<RaySet>, Vec<ViewContour>), PipelineError> {
        let calib = self.capture.calibration();
        let views: Vec<(&Camera, &RgbImage)> = calib.cameras().zip(images).collect();
        let contours = image_contours(posed, &views, stereo, &self.options.image_contours);
        let mut rays = Vec::new();
        for (named, c) in calib.iter().zip(&contours) {
            let (name, camera) = (&named.name, &named.camera);
            if !c.pixels.is_empty() {
                rays.push(
                    RaySet::contour(rays_through(camera, &c.pixels), name)?
                        .with_lambda(self.options.lambdas.silhouettes)?,
                );
            }
        }
        Ok((rays, contours))
    }
}

/// The camera pairs usable for correlation stereo: the first camera (in calibration
/// order) that has partners within `max_angle` of its optical axis is the reference,
/// paired with each of them. Also returns why other pairs were left out.
fn stereo_pairs(calib: &Calibration, max_angle: f64) -> (Vec<(usize, usize)>, Vec<String>) {
    let axis = |c: &Camera| c.rotation().matrix().row(2).transpose();
    let mut skipped = Vec::new();
    for (r, reference) in calib.cameras().enumerate() {
        let partners: Vec<usize> = (0..calib.len())
            .filter(|&i| i != r)
            .filter(|&i| {
                let cos = axis(reference).dot(&axis(calib.camera_at(i))).clamp(-1.0, 1.0);
                let angle = cos.acos();
                let ok = angle <= max_angle;
                if !ok && r == 0 {
                    skipped.push(format!(
                        "cameras {} and {}: optical axes {:.0}° apart (at most {:.0}° for correlation stereo)",
                        calib.name(r),
                        calib.name(i),
                        angle.to_degrees(),
                        max_angle.to_degrees()
                    ));
                }
                ok
            })
            .collect();
        if !partners.is_empty() {
            return (partners.into_iter().map(|i| (r, i)).collect(), skipped);
        }
    }
    (Vec::new(), skipped)
}

/// Tunables of [`image_contours`].
#[derive(Debug, Clone)]
pub struct ImageContourOptions {
    pub snake: SnakeOptions,
    /// An edge is rejected when stereo depth beside it differs from the body's predicted
    /// depth by more than this, metres. Default 0.15.
    pub depth_tolerance: f64,
    /// How far inside an edge a stereo point at the body's depth must be found, pixels
    /// (outside, the body must not go on within 4). Default 8: stereo matches stop a few
    /// pixels inside the silhouette, where the correlation window still fits.
    pub depth_reach: u32,
}

impl Default for ImageContourOptions {
    fn default() -> Self {
        ImageContourOptions {
            snake: SnakeOptions::default(),
            depth_tolerance: 0.15,
            depth_reach: 8,
        }
    }
}

/// One view's contour from its image (see [`image_contours`]).
#[derive(Debug, Clone)]
pub struct ViewContour {
    /// Snaxels on the predicted outline.
    pub predicted: usize,
    /// The refined contour pixels.
    pub pixels: Vec<Point2<f64>>,
    /// Snaxels dropped because the depth test rejected every edge on their line, or
    /// because the edge they found was too weak.
    pub rejected_by_depth: usize,
    pub without_edge: usize,
}

/// The body's silhouette contours in images without masks (paper §5.2): the outline of
/// `predicted` (the model at a predicted pose) in each view `(camera, image)` is moved
/// onto the image's edges by [`snake::refine`]. An edge is kept only when the first
/// stereo point (of `stereo`, world frame) found within `depth_reach` pixels inside it
/// lies within `depth_tolerance` of the depth the model predicts there, and none just
/// outside it does (else the body goes on beyond the edge). Snaxels whose line of sight
/// misses the predicted skin skip the test.
pub fn image_contours(
    predicted: &PosedModel,
    views: &[(&Camera, &RgbImage)],
    stereo: &[Point3<f64>],
    options: &ImageContourOptions,
) -> Vec<ViewContour> {
    let sizes: Vec<(&Camera, u32, u32)> = views
        .iter()
        .map(|(c, i)| (*c, i.width(), i.height()))
        .collect();
    let silhouettes = model_silhouettes(predicted, &sizes, SCORING_VOXEL);
    views
        .iter()
        .zip(&silhouettes)
        .map(|((camera, image), silhouette)| {
            let (w, h) = (image.width() as i64, image.height() as i64);
            let depth = nearest_depths(camera, w, h, stereo);
            let depth_at = |q: &Point2<f64>| {
                let (x, y) = (q.x.round() as i64, q.y.round() as i64);
                (x >= 0 && y >= 0 && x < w && y < h)
                    .then(|| depth[(y * w + x) as usize])
                    .filter(|d| d.is_finite())
            };
            let edges = EdgeMap::new(image, options.snake.blur);
            let mut contour = ViewContour {
                predicted: 0,
                pixels: Vec::new(),
                rejected_by_depth: 0,
                without_edge: 0,
            };
            for chain in outline_snaxels(silhouette, options.snake.spacing) {
                // The model's depth at each snaxel: where its line of sight grazes the
                // predicted skin.
                let expected: Vec<Option<f64>> = chain
                    .iter()
                    .map(|sx| {
                        let (origin, direction) = camera.ray(&sx.position);
                        let peak = Ray { origin, direction }.peak(predicted);
                        peak.segment.map(|_| {
                            camera
                                .camera_from_world(&(origin + direction.as_ref() * peak.t))
                                .z
                        })
                    })
                    .collect();
                let reach = options.depth_reach as i64;
                let accept = |i: usize, q: &Point2<f64>| {
                    let Some(z) = expected[i] else {
                        return true;
                    };
                    let n = chain[i].normal;
                    let body = |d: f64| (d - z).abs() <= options.depth_tolerance;
                    if (2..=reach.min(4)).any(|k| depth_at(&(q + n * k as f64)).is_some_and(body)) {
                        return false;
                    }
                    (1..=reach)
                        .find_map(|k| depth_at(&(q - n * k as f64)))
                        .is_some_and(body)
                };
                let refined = snake::refine(&chain, &edges, accept, &options.snake);
                contour.predicted += chain.len();
                contour.rejected_by_depth += refined.rejected_by_depth;
                contour.without_edge += refined.without_edge;
                contour.pixels.extend(refined.pixels);
            }
            contour
        })
        .collect()
}

/// The nearest depth (camera z, metres) of `points` seen at each pixel of a `w × h`
/// view, each point splatted over 3 × 3 pixels; `+inf` where none lands.
fn nearest_depths(camera: &Camera, w: i64, h: i64, points: &[Point3<f64>]) -> Vec<f64> {
    let mut depth = vec![f64::INFINITY; (w * h) as usize];
    for p in points {
        let pc = camera.camera_from_world(p);
        let Some(px) = camera.project_camera(&pc) else {
            continue;
        };
        let (x, y) = (px.x.round() as i64, px.y.round() as i64);
        for (xx, yy) in (x - 1..=x + 1).flat_map(|xx| (y - 1..=y + 1).map(move |yy| (xx, yy))) {
            if xx >= 0 && yy >= 0 && xx < w && yy < h {
                let d = &mut depth[(yy * w + xx) as usize];
                *d = d.min(pc.z);
            }
        }
    }
    depth
}
