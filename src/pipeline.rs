//! The capture pipeline on point clouds (DESIGN.md §5): initialization, a joint fit of
//! shape and pose on key frames, then tracking of every frame with that shape.
//!
//! Each stage is a function of explicit inputs; the CLI and the evaluation examples call
//! these, so that what is measured is what users run.

use nalgebra::{Point2, Point3, Vector3};

use crate::camera::Camera;
use crate::capture::Capture;
use crate::contour::hull::{HullOptions, visual_hull_surface};
use crate::contour::snake::{self, EdgeMap, SnakeOptions, outline_snaxels};
use crate::contour::{ContourOptions, outer_contour, rays_through};
use crate::field::PosedModel;
use crate::fit::{FitOptions, Frame, SequenceLayout, fit};
use crate::model::Model;
use crate::observation::{ObservationSet, PointCloud, Ray, RaySet};
use crate::pose::{Pose, Shape};
use crate::skeleton::Axis;
use crate::stereo::subject::{SubjectOptions, isolate_subject, rig_aim};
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
    let keys = key_frames(observations.len(), key_count);
    let key_params = key_poses(model, observations, &keys, start);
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
        &FitOptions {
            restarts: 0,
            ..FitOptions::default()
        },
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

/// `count` key frames spread evenly over `n` frames (the first and last included).
fn key_frames(n: usize, count: usize) -> Vec<usize> {
    let count = count.clamp(1, n.max(1));
    (0..count)
        .map(|k| {
            if count == 1 {
                0
            } else {
                k * (n - 1) / (count - 1)
            }
        })
        .collect()
}

/// Pose-only fits (neutral shape) of the key frames from `start(k)`: the parameters of
/// each, in the model's layout.
fn key_poses(
    model: &Model,
    observations: &[Vec<&dyn ObservationSet>],
    keys: &[usize],
    start: impl Fn(usize) -> Pose,
) -> Vec<Vec<f64>> {
    let one = SequenceLayout::new(model, 1);
    let pose_free: Vec<usize> = (0..model.layout().pose_len()).collect();
    keys.iter()
        .map(|&k| {
            let frames = [Frame {
                observations: observations[k].clone(),
            }];
            let r = fit(
                model,
                &frames,
                &one.assemble(&[start(k).to_params(&model.neutral_shape())]),
                &one.in_every_frame(&pose_free),
                // Restarts did not raise the capture figures (BENCHMARKS.md) and cost
                // three times the time.
                &FitOptions {
                    restarts: 0,
                    ..FitOptions::default()
                },
            );
            one.frame_params(&r.params, 0)
        })
        .collect()
}

/// Stiffness of the prior (relative to the data's, see [`FitOptions::prior_stiffness`])
/// in the key-frame fits of [`fit_sequence_with_image_contours`].
const SHAPE_PRIOR: f64 = 1e-3;

/// One camera of a frame: name, calibration and image.
pub type View = (String, Camera, image::RgbImage);

/// [`fit_observed_sequence`] for captures without masks, with contours from the images
/// (paper §5.2): the key frames are posed from the stereo clouds, then `rounds` times
/// their contours are found in the images around the current model
/// ([`image_contours`]) and shape and key poses are fitted together to the clouds and
/// those contours; every frame is tracked on its cloud with that shape and finally
/// refined on its own image contours ([`refine_with_image_contours`], `rounds` rounds).
/// `views(k)` loads frame `k`'s cameras.
pub fn fit_sequence_with_image_contours(
    model: &Model,
    clouds: &[PointCloud],
    views: impl Fn(usize) -> Result<Vec<View>, PipelineError>,
    key_count: usize,
    start: impl Fn(usize) -> Pose,
    options: &ImageContourOptions,
    rounds: usize,
) -> Result<(SequenceFit, Vec<Vec<ViewContour>>), PipelineError> {
    let layout = model.layout();
    let stereo: Vec<Vec<&dyn ObservationSet>> = clouds
        .iter()
        .map(|c| vec![c as &dyn ObservationSet])
        .collect();
    let keys = key_frames(clouds.len(), key_count);
    let mut key_params = key_poses(model, &stereo, &keys, start);
    let key_views: Vec<Vec<View>> = keys.iter().map(|&k| views(k)).collect::<Result<_, _>>()?;
    let seq = SequenceLayout::new(model, keys.len());
    let all: Vec<usize> = (0..seq.len()).collect();
    for _ in 0..rounds {
        let mut sets: Vec<Vec<RaySet>> = Vec::new();
        for ((&k, params), frame_views) in keys.iter().zip(&key_params).zip(&key_views) {
            let posed = PosedModel::from_params(model, params);
            let cameras: Vec<(&Camera, &image::RgbImage)> =
                frame_views.iter().map(|v| (&v.1, &v.2)).collect();
            let contours = image_contours(&posed, &cameras, clouds[k].points(), options);
            let names = frame_views.iter().map(|v| (v.0.as_str(), &v.1));
            sets.push(contour_ray_sets(names, &contours)?);
        }
        let frames: Vec<Frame> = keys
            .iter()
            .zip(&sets)
            .map(|(&k, frame_sets)| {
                let mut observations: Vec<&dyn ObservationSet> = vec![&clouds[k]];
                observations.extend(frame_sets.iter().map(|s| s as &dyn ObservationSet));
                Frame { observations }
            })
            .collect();
        // A weak prior holds what the one-sided stereo and the partial contours leave
        // free (the far side, limbs with no edge found) near the previous round.
        let joint = fit(
            model,
            &frames,
            &seq.assemble(&key_params),
            &all,
            &FitOptions {
                prior_stiffness: SHAPE_PRIOR,
                restarts: 0,
                ..FitOptions::default()
            },
        );
        key_params = (0..keys.len())
            .map(|f| seq.frame_params(&joint.params, f))
            .collect();
    }
    let (first, shape) = Pose::from_params(layout, &key_params[0]);
    let mut tracked = track(
        model,
        &shape,
        &stereo,
        &first,
        &TrackOptions::default(),
        |_, _| {},
    );
    let mut contours = Vec::new();
    for (k, frame) in tracked.iter_mut().enumerate() {
        let frame_views = views(k)?;
        let named: Vec<(&str, &Camera, &image::RgbImage)> = frame_views
            .iter()
            .map(|v| (v.0.as_str(), &v.1, &v.2))
            .collect();
        let (pose, fit, c) = refine_with_image_contours(
            model,
            &shape,
            &frame.pose,
            &clouds[k],
            &named,
            options,
            rounds,
        )?;
        frame.pose = pose;
        if let Some(fit) = fit {
            frame.fit = fit;
        }
        contours.push(c);
    }
    Ok((
        SequenceFit {
            shape,
            keys,
            frames: tracked,
        },
        contours,
    ))
}

/// Where a frame's 3-D points came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PointSource {
    Stereo,
    /// Stereo over the whole scene (no masks), cut down to the subject
    /// ([`isolate_subject`]).
    StereoSubject,
    /// The surface of the masks' visual hull ([`visual_hull_surface`]): the rig gave no
    /// stereo points (its cameras are too far apart to match).
    VisualHull,
}

/// The observations of one capture frame: the stereo cloud of the rig (pairs sharing
/// the first camera) and, when the capture has masks, one silhouette-ray set per
/// camera from the masks' outer contours. When stereo finds no point and the frame has
/// masks, the surface of the masks' visual hull takes the cloud's place; without masks
/// (or with `stereo.use_masks` false, which ignores them altogether), the whole-scene
/// cloud is cut down to the subject (`up`: the world's up axis).
pub fn frame_observations(
    capture: &Capture,
    frame: &str,
    stereo: &CloudOptions,
    contour: &ContourOptions,
    up: Axis,
) -> Result<(PointCloud, Vec<RaySet>, PointSource), PipelineError> {
    let images = capture.load_frame(frame)?;
    let calib = capture.calibration();
    let sizes: Vec<(usize, usize)> = images
        .images
        .iter()
        .map(|i| (i.width() as usize, i.height() as usize))
        .collect();
    let reference = calib.names.first().cloned().unwrap_or_default();
    let rig = StereoRig::reference_pairs(calib, &sizes, &reference)?;
    let (mut points, _) = rig.cloud(&images, stereo)?;
    let mut source = PointSource::Stereo;
    let mut rays = Vec::new();
    if let Some(masks) = images.masks.as_ref().filter(|_| stereo.use_masks) {
        let mut views = Vec::new();
        for (name, mask) in calib.names.iter().zip(masks) {
            let camera = calib
                .camera(name)
                .ok_or_else(|| PipelineError::NoCamera(name.clone()))?;
            views.push((camera, mask));
            let pixels = outer_contour(mask, contour);
            if !pixels.is_empty() {
                rays.push(RaySet::contour(rays_through(camera, &pixels), name)?);
            }
        }
        if points.is_empty() {
            points = visual_hull_surface(&views, &HullOptions::default());
            source = PointSource::VisualHull;
        }
    } else {
        let cameras: Vec<&Camera> = calib.cameras.iter().collect();
        if let Some(aim) = rig_aim(&cameras) {
            points = isolate_subject(&points, &up.unit(), &aim, &SubjectOptions::default());
            source = PointSource::StereoSubject;
        }
    }
    let cloud = PointCloud::new(
        points,
        &format!("{} frame {frame}", capture.root().display()),
    )?;
    Ok((cloud, rays, source))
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
    pub sources: Vec<PointSource>,
}

impl CaptureObservations {
    /// Loads `frames` of `capture`; `on_frame` sees each frame's observations as they come.
    pub fn load(
        capture: &Capture,
        frames: &[String],
        stereo: &CloudOptions,
        contour: &ContourOptions,
        up: Axis,
        mut on_frame: impl FnMut(&str, &PointCloud, &[RaySet], PointSource),
    ) -> Result<CaptureObservations, PipelineError> {
        let (mut clouds, mut rays, mut sources) = (Vec::new(), Vec::new(), Vec::new());
        for f in frames {
            let (c, r, source) =
                frame_observations(capture, f, stereo, contour, up).map_err(|e| {
                    PipelineError::Frame {
                        frame: f.clone(),
                        source: Box::new(e),
                    }
                })?;
            on_frame(f, &c, &r, source);
            clouds.push(c);
            rays.push(r);
            sources.push(source);
        }
        Ok(CaptureObservations {
            frames: frames.to_vec(),
            clouds,
            rays,
            sources,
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
    views: &[(&Camera, &image::RgbImage)],
    stereo: &[Point3<f64>],
    options: &ImageContourOptions,
) -> Vec<ViewContour> {
    let sizes: Vec<(&Camera, u32, u32)> = views
        .iter()
        .map(|(c, i)| (*c, i.width(), i.height()))
        .collect();
    let silhouettes = model_silhouettes(predicted, &sizes);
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

/// One contour-ray set per view `(name, camera)` with a non-empty contour.
fn contour_ray_sets<'a>(
    views: impl Iterator<Item = (&'a str, &'a Camera)>,
    contours: &[ViewContour],
) -> Result<Vec<RaySet>, PipelineError> {
    views
        .zip(contours)
        .filter(|(_, c)| !c.pixels.is_empty())
        .map(|((name, camera), c)| Ok(RaySet::contour(rays_through(camera, &c.pixels), name)?))
        .collect()
}

/// The paper's final refinement step for one frame without masks: `rounds` times, the
/// contours are taken from the images around the model at the current pose
/// ([`image_contours`]) and the pose is fitted again to the stereo cloud and those
/// contours' rays, starting from the current pose. Returns the pose, the last fit, and
/// the last contours (one per view).
pub fn refine_with_image_contours(
    model: &Model,
    shape: &Shape,
    start: &Pose,
    cloud: &PointCloud,
    views: &[(&str, &Camera, &image::RgbImage)],
    options: &ImageContourOptions,
    rounds: usize,
) -> Result<(Pose, Option<crate::fit::FitResult>, Vec<ViewContour>), PipelineError> {
    let layout = model.layout();
    let one = SequenceLayout::new(model, 1);
    let free = one.in_every_frame(&(0..layout.pose_len()).collect::<Vec<_>>());
    let fit_options = FitOptions {
        stages: vec![crate::fit::Stage::field(15)],
        prior_stiffness: 1e-3,
        restarts: 0,
        ..FitOptions::default()
    };
    let cameras: Vec<(&Camera, &image::RgbImage)> = views.iter().map(|v| (v.1, v.2)).collect();
    let mut pose = start.clone();
    let mut last = None;
    let mut contours = Vec::new();
    for _ in 0..rounds {
        let posed = PosedModel::new(model, &pose, shape);
        contours = image_contours(&posed, &cameras, cloud.points(), options);
        let sets = contour_ray_sets(views.iter().map(|v| (v.0, v.1)), &contours)?;
        let mut observations: Vec<&dyn ObservationSet> = vec![cloud];
        observations.extend(sets.iter().map(|s| s as &dyn ObservationSet));
        let frames = [Frame { observations }];
        let r = fit(
            model,
            &frames,
            &one.assemble(&[pose.to_params(shape)]),
            &free,
            &fit_options,
        );
        pose = Pose::from_params(layout, &one.frame_params(&r.params, 0)).0;
        last = Some(r);
    }
    Ok((pose, last, contours))
}
