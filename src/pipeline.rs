//! The capture pipeline on point clouds (DESIGN.md §5): initialization, a joint fit of
//! shape and pose on key frames, then tracking of every frame with that shape.
//!
//! Each stage is a function of explicit inputs; the CLI and the evaluation examples call
//! these, so that what is measured is what users run.

use nalgebra::{Point3, Vector3};

use crate::camera::Camera;
use crate::capture::Capture;
use crate::contour::{ContourOptions, outer_contour, rays_through};
use crate::field::PosedModel;
use crate::fit::{FitOptions, Frame, SequenceLayout, fit};
use crate::model::Model;
use crate::observation::{ObservationSet, PointCloud, RaySet};
use crate::pose::{Pose, Shape};
use crate::stereo::{CloudOptions, StereoRig};
use crate::track::{TrackOptions, TrackedFrame, track};

/// The rest pose moved so that the model's rest centroid (of its segment origins) sits on
/// the cloud's per-axis median: a start for a fit without any other hint.
pub fn standing_at_median(model: &Model, cloud: &PointCloud) -> Pose {
    let median = |k: usize| {
        let mut v: Vec<f64> = cloud.points().iter().map(|p| p[k]).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mut pose = model.rest_pose();
    let posed = PosedModel::new(model, &pose, &model.neutral_shape());
    let n = model.segments().len() as f64;
    let centre: Vector3<f64> = (0..model.segments().len())
        .map(|s| posed.segment_frame(s).1)
        .sum::<Vector3<f64>>()
        / n;
    pose.translation += Vector3::new(median(0), median(1), median(2)) - centre;
    pose
}

/// [`standing_at_median`] for a cloud seen from `eye` (a camera centre): stereo sees
/// only the near side of the body, so the start is moved `depth` metres further along
/// the line of sight, where the body's middle is.
pub fn standing_behind_surface(
    model: &Model,
    cloud: &PointCloud,
    eye: &Point3<f64>,
    depth: f64,
) -> Pose {
    let mut pose = standing_at_median(model, cloud);
    let mut along = pose.translation - eye.coords;
    // Horizontal component only: the body stands upright in the model's up direction.
    let up = model.up().unit();
    along -= up * along.dot(&up);
    if along.norm() > 1e-9 {
        pose.translation += along.normalize() * depth;
    }
    pose
}

/// The result of [`fit_sequence`].
pub struct SequenceFit {
    pub shape: Shape,
    /// Indices of the key frames the shape was fitted on.
    pub keys: Vec<usize>,
    pub frames: Vec<TrackedFrame>,
}

/// Shape and motion from a sequence of point clouds: `key_count` key frames spread over
/// the sequence are each posed from [`standing_at_median`], then fitted together with
/// the shape, then every frame is tracked from the first key pose.
pub fn fit_sequence(model: &Model, clouds: &[PointCloud], key_count: usize) -> SequenceFit {
    let observations: Vec<Vec<&dyn ObservationSet>> = clouds
        .iter()
        .map(|c| vec![c as &dyn ObservationSet])
        .collect();
    fit_observed_sequence(model, &observations, key_count, |k| {
        standing_at_median(model, &clouds[k])
    })
}

/// [`fit_sequence`] for frames observed by any observation sets (points, silhouette
/// rays, …); `start(k)` gives the starting pose of key frame `k`.
pub fn fit_observed_sequence(
    model: &Model,
    observations: &[Vec<&dyn ObservationSet>],
    key_count: usize,
    start: impl Fn(usize) -> Pose,
) -> SequenceFit {
    let layout = model.layout();
    let pose_free: Vec<usize> = (0..layout.pose_len()).collect();
    let n = observations.len();
    let key_count = key_count.clamp(1, n.max(1));
    let keys: Vec<usize> = (0..key_count)
        .map(|k| {
            if key_count == 1 {
                0
            } else {
                k * (n - 1) / (key_count - 1)
            }
        })
        .collect();
    let one = SequenceLayout::new(model, 1);
    let key_params: Vec<Vec<f64>> = keys
        .iter()
        .map(|&k| {
            let frames = [Frame {
                observations: observations[k].clone(),
            }];
            let r = fit(
                model,
                &frames,
                &one.assemble(&[start(k).to_params(&model.neutral_shape())]),
                &one.in_every_frame(&pose_free),
                &FitOptions::default(),
            );
            one.frame_params(&r.params, 0)
        })
        .collect();
    let seq = SequenceLayout::new(model, keys.len());
    let frames: Vec<Frame> = keys
        .iter()
        .map(|&k| Frame {
            observations: observations[k].clone(),
        })
        .collect();
    let all: Vec<usize> = (0..seq.len()).collect();
    let joint = fit(
        model,
        &frames,
        &seq.assemble(&key_params),
        &all,
        &FitOptions::default(),
    );
    let (first, shape) = Pose::from_params(layout, &seq.frame_params(&joint.params, 0));
    let tracked = track(
        model,
        &shape,
        observations,
        &first,
        &TrackOptions::default(),
        |_, _| {},
    );
    SequenceFit {
        shape,
        keys,
        frames: tracked,
    }
}

/// The observations of one capture frame: the stereo cloud of the rig (pairs sharing
/// the first camera) and, when the capture has masks, one silhouette-ray set per
/// camera from the masks' outer contours.
pub fn frame_observations(
    capture: &Capture,
    frame: &str,
    stereo: &CloudOptions,
    contour: &ContourOptions,
) -> Result<(PointCloud, Vec<RaySet>), PipelineError> {
    let images = capture.load_frame(frame)?;
    let calib = capture.calibration();
    let sizes: Vec<(usize, usize)> = images
        .images
        .iter()
        .map(|i| (i.width() as usize, i.height() as usize))
        .collect();
    let reference = calib.names.first().cloned().unwrap_or_default();
    let rig = StereoRig::reference_pairs(calib, &sizes, &reference)?;
    let (points, _) = rig.cloud(&images, stereo)?;
    let cloud = PointCloud::new(
        points,
        &format!("{} frame {frame}", capture.root().display()),
    )?;
    let mut rays = Vec::new();
    if let Some(masks) = &images.masks {
        for (name, mask) in calib.names.iter().zip(masks) {
            let camera = calib
                .camera(name)
                .ok_or_else(|| PipelineError::NoCamera(name.clone()))?;
            let pixels = outer_contour(mask, contour);
            if !pixels.is_empty() {
                rays.push(RaySet::contour(rays_through(camera, &pixels), name)?);
            }
        }
    }
    Ok((cloud, rays))
}

/// Why a capture frame could not be turned into observations.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Capture(#[from] crate::capture::CaptureError),
    #[error(transparent)]
    Stereo(#[from] crate::stereo::StereoError),
    #[error(transparent)]
    Observation(#[from] crate::observation::ObservationError),
    #[error("camera `{0}` of the masks is not in the calibration")]
    NoCamera(String),
    #[error("frame {frame}: {source}")]
    Frame {
        frame: String,
        #[source]
        source: Box<PipelineError>,
    },
}

/// The silhouettes of a posed model in several views (255 = body): its skin is meshed
/// once and rasterised through each `(camera, width, height)`.
pub fn model_silhouettes(
    posed: &PosedModel,
    views: &[(&Camera, u32, u32)],
) -> Vec<image::GrayImage> {
    let skin = crate::mesh::extract(posed, &crate::mesh::MeshOptions { voxel: 0.008 });
    views
        .iter()
        .map(|(camera, w, h)| crate::render::silhouette(&skin, *w, *h, |p| camera.project(p)))
        .collect()
}

/// The observations of a run of capture frames (see [`frame_observations`]).
pub struct CaptureObservations {
    pub frames: Vec<String>,
    pub clouds: Vec<PointCloud>,
    /// Per frame, one contour-ray set per camera with a mask.
    pub rays: Vec<Vec<RaySet>>,
}

impl CaptureObservations {
    /// Loads `frames` of `capture`; `on_frame` sees each frame's observations as they come.
    pub fn load(
        capture: &Capture,
        frames: &[String],
        stereo: &CloudOptions,
        contour: &ContourOptions,
        mut on_frame: impl FnMut(&str, &PointCloud, &[RaySet]),
    ) -> Result<CaptureObservations, PipelineError> {
        let (mut clouds, mut rays) = (Vec::new(), Vec::new());
        for f in frames {
            let (c, r) = frame_observations(capture, f, stereo, contour).map_err(|e| {
                PipelineError::Frame {
                    frame: f.clone(),
                    source: Box::new(e),
                }
            })?;
            on_frame(f, &c, &r);
            clouds.push(c);
            rays.push(r);
        }
        Ok(CaptureObservations {
            frames: frames.to_vec(),
            clouds,
            rays,
        })
    }

    /// Per frame: the stereo cloud and, when asked, the silhouette rays.
    pub fn sets(&self, with_silhouettes: bool) -> Vec<Vec<&dyn ObservationSet>> {
        self.clouds
            .iter()
            .zip(&self.rays)
            .map(|(c, r)| {
                let mut v: Vec<&dyn ObservationSet> = vec![c];
                if with_silhouettes {
                    v.extend(r.iter().map(|s| s as &dyn ObservationSet));
                }
                v
            })
            .collect()
    }
}

/// Distances (m) of `points` to the skin of a posed model (see
/// [`PosedModel::distance_to_skin`]), and how many were too far to measure.
pub fn skin_distances(posed: &PosedModel, points: &[Point3<f64>]) -> (Vec<f64>, usize) {
    let d: Vec<f64> = points
        .iter()
        .filter_map(|p| posed.distance_to_skin(p))
        .collect();
    let lost = points.len() - d.len();
    (d, lost)
}
