//! Sequences of frames for [`super::reconstruct_sequence`]: a capture folder
//! ([`CaptureSequence`]), or observations already made ([`ObservedSequence`]: scans,
//! synthetic frames), behind one interface ([`Sequence`]) so that one driver serves
//! them all.

use std::path::PathBuf;

use image::GrayImage;
use nalgebra::Point3;

use super::detections::Detections;
use super::evidence::{CaptureEvidence, FrameEvidence, PointSource, SilhouetteSource};
use super::init::{Clicks, read_clicks};
use super::{CaptureOptions, InitSource, PipelineError, body_size};
use crate::camera::Camera;
use crate::capture::Capture;
use crate::field::PosedModel;
use crate::model::Model;
use crate::observation::{FrameObservations, RaySet};

/// A sequence of frames the pipeline can reconstruct.
pub trait Sequence {
    /// Frame names, in order.
    fn frame_names(&self) -> &[String];
    /// Camera names (empty for data without cameras, e.g. scans).
    fn camera_names(&self) -> Vec<String>;
    /// The observations of frame `i`; `predicted` is where the body is expected.
    fn frame(
        &self,
        i: usize,
        predicted: Option<&PosedModel>,
    ) -> Result<FrameEvidence, PipelineError>;
    /// The views `(camera, width, height)` and, when the frame has them, masks, that
    /// judge fits of frame `i`.
    fn views(&self, i: usize) -> Result<Views<'_>, PipelineError>;
    /// The camera the points are seen from when they cover one side of the body.
    fn seen_from(&self, source: PointSource) -> Option<Point3<f64>>;
    /// Whether silhouettes follow the model (contours found in the images around it),
    /// so that refinement rounds can find better ones.
    fn silhouettes_follow_model(&self) -> bool {
        false
    }
    /// New silhouettes of frame `i` around `posed` when they come from the images;
    /// `None` when silhouettes do not depend on the model (masks) or are not used.
    fn refined_silhouettes(
        &self,
        i: usize,
        posed: &PosedModel,
        points: &[Point3<f64>],
    ) -> Result<Option<Vec<RaySet>>, PipelineError>;
    /// Clicks for initialization, if any.
    fn clicks(&self, model: &Model) -> Result<Option<(Clicks, PathBuf)>, PipelineError>;
}

/// The views `(camera, width, height)` of a frame and their masks, when it has them.
pub type Views<'a> = (Vec<(&'a Camera, u32, u32)>, Option<Vec<GrayImage>>);

/// A capture folder as a [`Sequence`].
pub struct CaptureSequence<'c> {
    evidence: CaptureEvidence<'c>,
    frames: Vec<String>,
    views_cache: Vec<(usize, usize)>,
    init_source: InitSource,
    model: &'c Model,
    /// The detector's keypoints of the subject, when the capture has them (and they
    /// are used).
    detections: Option<Detections>,
    keypoint_lambda: f64,
    notes: Vec<String>,
}

impl<'c> CaptureSequence<'c> {
    /// The first `max_frames` frames of `capture` for `model` (whose up axis is the
    /// capture world's).
    pub fn new(
        capture: &'c Capture,
        model: &'c Model,
        options: &CaptureOptions,
    ) -> Result<CaptureSequence<'c>, PipelineError> {
        if options.evidence.silhouettes == SilhouetteSource::Masks
            && !(capture.has_masks() && options.evidence.use_masks)
        {
            return Err(PipelineError::NoMasks {
                path: capture.root().to_path_buf(),
            });
        }
        if options.max_frames == Some(0) {
            return Err(PipelineError::BadOption {
                option: "max_frames",
                message: "0 frames: use at least 1".into(),
            });
        }
        let frames: Vec<String> = capture
            .frames()
            .iter()
            .take(options.max_frames.unwrap_or(usize::MAX))
            .cloned()
            .collect();
        let first = frames.first().ok_or_else(|| PipelineError::NoFrames {
            path: capture.root().to_path_buf(),
        })?;
        let views_cache = capture.image_sizes(first)?;
        let body = body_size(model);
        let mut notes = Vec::new();
        let detections = match &options.keypoints {
            Some(o) => Detections::from_capture(capture, model, o.clone(), &mut |n| notes.push(n))?,
            None => None,
        };
        if let Some(d) = &detections {
            let seen = (0..frames.len())
                .filter(|&f| (0..views_cache.len()).any(|v| d.subject(f, v).is_some()))
                .count();
            notes.push(format!(
                "keypoints: {} ({}), the subject seen in {seen} of {} frames",
                d.source().display(),
                d.map().layout,
                frames.len()
            ));
        }
        Ok(CaptureSequence {
            evidence: CaptureEvidence::new(capture, body, model.up(), options.evidence.clone())?
                .with_skin_of(model),
            frames,
            views_cache,
            init_source: options.init_source.clone(),
            model,
            detections,
            keypoint_lambda: options.evidence.lambdas.keypoints,
            notes,
        })
    }

    /// What the user should know about the capture's inputs (the keypoints found).
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// The detector's keypoints of the subject, when used.
    pub fn detections(&self) -> Option<&Detections> {
        self.detections.as_ref()
    }

    pub fn evidence(&self) -> &CaptureEvidence<'c> {
        &self.evidence
    }
}

impl Sequence for CaptureSequence<'_> {
    fn frame_names(&self) -> &[String] {
        &self.frames
    }

    fn camera_names(&self) -> Vec<String> {
        self.evidence.capture().calibration().names()
    }

    fn frame(
        &self,
        i: usize,
        predicted: Option<&PosedModel>,
    ) -> Result<FrameEvidence, PipelineError> {
        let mut evidence = self.evidence.frame(&self.frames[i], predicted)?;
        if let Some(d) = &self.detections {
            evidence.observations.keypoints = d
                .keypoints(i, predicted, self.model)?
                .map(|k| k.with_lambda(self.keypoint_lambda))
                .transpose()?;
        }
        Ok(evidence)
    }

    fn views(&self, i: usize) -> Result<Views<'_>, PipelineError> {
        let calib = self.evidence.capture().calibration();
        let views = calib
            .cameras()
            .zip(&self.views_cache)
            .map(|(c, &(w, h))| (c, w as u32, h as u32))
            .collect();
        Ok((views, self.evidence.masks(&self.frames[i])?))
    }

    fn seen_from(&self, source: PointSource) -> Option<Point3<f64>> {
        match source {
            PointSource::Stereo | PointSource::StereoSubject => {
                let rig = self.evidence.rig()?;
                let (l, _, _) = rig.pairs().first()?;
                Some(self.evidence.capture().calibration().camera_at(*l).centre())
            }
            _ => None,
        }
    }

    fn silhouettes_follow_model(&self) -> bool {
        self.evidence.options().silhouettes == SilhouetteSource::Images
    }

    fn refined_silhouettes(
        &self,
        i: usize,
        posed: &PosedModel,
        points: &[Point3<f64>],
    ) -> Result<Option<Vec<RaySet>>, PipelineError> {
        if !self.silhouettes_follow_model() {
            return Ok(None);
        }
        let (rays, _) = self
            .evidence
            .image_silhouettes(&self.frames[i], posed, points)?;
        Ok(Some(rays))
    }

    fn clicks(&self, model: &Model) -> Result<Option<(Clicks, PathBuf)>, PipelineError> {
        let capture = self.evidence.capture();
        let path = match &self.init_source {
            InitSource::File(p) => p.clone(),
            InitSource::Automatic | InitSource::Given { .. } => return Ok(None),
            InitSource::Auto => {
                let p = capture.root().join("init.json");
                if !p.is_file() {
                    // No clicks: the detector's keypoints of the frame that shows the
                    // most joints in three views or more.
                    let Some(d) = &self.detections else {
                        return Ok(None);
                    };
                    let Some(frame) = d.best_frame(self.frames.len()) else {
                        return Ok(None);
                    };
                    return Ok(d
                        .clicks(frame, &self.frames[frame], model)?
                        .map(|c| (c, d.source().to_path_buf())));
                }
                p
            }
        };
        let clicks = read_clicks(&path, capture, model)?;
        if !self.frames.contains(&clicks.frame) {
            return Err(PipelineError::BadOption {
                option: "frames",
                message: format!(
                    "{} initializes frame {}, which is not among the {} frames used",
                    path.display(),
                    clicks.frame,
                    self.frames.len()
                ),
            });
        }
        Ok(Some((clicks, path)))
    }
}

/// Frames whose observations are already made (scans, synthetic frames): the same for
/// every prediction. Views and masks, when given, judge the fits.
#[derive(Clone)]
pub struct ObservedSequence {
    pub names: Vec<String>,
    pub frames: Vec<FrameObservations>,
    /// Where the points come from (one-sided stereo or all round).
    pub source: PointSource,
    /// Cameras `(name, camera, width, height)` that judge the fits, and per frame their
    /// masks (same order); empty without.
    pub cameras: Vec<(String, Camera, u32, u32)>,
    pub masks: Vec<Vec<GrayImage>>,
    /// The camera the points were seen from, for one-sided points.
    pub seen_from: Option<Point3<f64>>,
}

impl ObservedSequence {
    /// Frames `000000`, `000001`, … of points all round the body (scans), no cameras.
    pub fn scans(frames: Vec<FrameObservations>) -> ObservedSequence {
        ObservedSequence {
            names: (0..frames.len()).map(|k| format!("{k:06}")).collect(),
            frames,
            source: PointSource::Scan,
            cameras: Vec::new(),
            masks: Vec::new(),
            seen_from: None,
        }
    }
}

impl Sequence for ObservedSequence {
    fn frame_names(&self) -> &[String] {
        &self.names
    }

    fn camera_names(&self) -> Vec<String> {
        self.cameras.iter().map(|c| c.0.clone()).collect()
    }

    fn frame(
        &self,
        i: usize,
        _predicted: Option<&PosedModel>,
    ) -> Result<FrameEvidence, PipelineError> {
        Ok(FrameEvidence {
            observations: self.frames[i].clone(),
            source: self.source,
            contours: Vec::new(),
            stereo_seconds: 0.0,
            silhouette_seconds: 0.0,
        })
    }

    fn views(&self, i: usize) -> Result<Views<'_>, PipelineError> {
        let views = self.cameras.iter().map(|c| (&c.1, c.2, c.3)).collect();
        Ok((views, self.masks.get(i).cloned()))
    }

    fn seen_from(&self, _source: PointSource) -> Option<Point3<f64>> {
        self.seen_from
    }

    fn refined_silhouettes(
        &self,
        _i: usize,
        _posed: &PosedModel,
        _points: &[Point3<f64>],
    ) -> Result<Option<Vec<RaySet>>, PipelineError> {
        Ok(None)
    }

    fn clicks(&self, _model: &Model) -> Result<Option<(Clicks, PathBuf)>, PipelineError> {
        Ok(None)
    }
}
