//! Initialization (paper §5): the body's scale, position, facing and first pose in one
//! frame.
//!
//! * **From clicks** (`init.json`): the pixel positions of some of the model's joints in
//!   two or more views of one frame are triangulated (the point nearest the viewing
//!   rays); the model is scaled by the median ratio of the clicked joints' distances to
//!   the model's, placed on their centroid and turned to every facing, each fitted to
//!   the joints, and the best start is fitted to the frame's points, silhouettes and
//!   joints together.
//! * **Automatically** (no file): the body's height is the extent of the frame's points
//!   (the visual hull or the subject's stereo points) along the up axis, which gives
//!   the scale; each *hypothesis* — a facing among [`InitOptions::yaws`] around the up
//!   axis and a start pose among the rest pose and the model file's `[poses]` — is
//!   placed on the points, briefly fitted (pose only), and ranked by how well it agrees
//!   with the silhouettes of every view and with the points ([`Agreement::score`]), not by
//!   the point residual alone. The best [`InitOptions::finalists`] are fitted fully
//!   (pose and shape) and ranked again. When even the best agrees poorly
//!   ([`InitOptions::min_score`]), initialization fails rather than returning a
//!   confident wrong body.
//!
//! The file format, with joints named as the model names them (a joint is where its
//! segment starts: `l_shin` is the left knee, `l_hand` the left wrist):
//!
//! ```json
//! {"frame": "000000", "views": {"01": {"l_shin": [412.5, 611.0], "pelvis": [400, 380]},
//!                                 "03": {"l_shin": [390.0, 640.2], "pelvis": [371, 402]}}}
//! ```
//!
//! Pixels are OpenCV's (column, row; integer at pixel centres) in the distorted image.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Point2, Point3, Vector3};

use super::quality::{Agreement, Judge};
use crate::camera::closest_point_to_rays;
use crate::capture::Capture;
use crate::field::PosedModel;
use crate::fit::{FitOptions, Stage, fit_frame, fit_pose};
use crate::model::Model;
use crate::observation::{FrameObservations, JointTarget, Keypoint, Keypoints};
use crate::pose::{Pose, Shape};

/// Why a frame could not be initialized; every variant names the file or frame.
#[derive(Debug, thiserror::Error)]
pub enum InitError {
    #[error("{path}: cannot read the file: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{path}:{line}:{column}: not an initialization file ({message}); expected {{\"frame\": \"000000\", \"views\": {{\"<camera>\": {{\"<joint>\": [u, v], …}}, …}}}}"
    )]
    Parse {
        path: PathBuf,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{path}: frame `{frame}` is not in the capture")]
    UnknownFrame { path: PathBuf, frame: String },
    #[error("{path}: camera `{camera}` is not in the calibration (cameras: {known})")]
    UnknownCamera {
        path: PathBuf,
        camera: String,
        known: String,
    },
    #[error(
        "{path}: camera `{camera}`: joint `{joint}` is not a joint of model `{model}` (joints: {known})"
    )]
    UnknownJoint {
        path: PathBuf,
        camera: String,
        joint: String,
        model: String,
        known: String,
    },
    #[error(
        "{path}: camera `{camera}`: joint `{joint}` at ({u}, {v}) is outside the {width}×{height} image"
    )]
    OutsideImage {
        path: PathBuf,
        camera: String,
        joint: String,
        u: f64,
        v: f64,
        width: usize,
        height: usize,
    },
    #[error(
        "{path}: joint `{joint}` is clicked in camera `{camera}` only; click it in at least one more camera or remove it"
    )]
    OneView {
        path: PathBuf,
        joint: String,
        camera: String,
    },
    #[error(
        "{path}: {found} joint(s) seen in two or more cameras; at least {needed} are needed (spread over the body, e.g. pelvis, both knees and both wrists)"
    )]
    TooFewJoints {
        path: PathBuf,
        found: usize,
        needed: usize,
    },
    #[error(
        "{path}: joint `{joint}`: its clicks disagree by {error_px:.0} px between the cameras (their lines of sight pass far apart); check them"
    )]
    Inconsistent {
        path: PathBuf,
        joint: String,
        error_px: f64,
    },
    #[error(
        "{path}: the clicked joints span only {span_m:.2} m; click joints spread over the whole body"
    )]
    Degenerate { path: PathBuf, span_m: f64 },
    #[error(
        "frame {frame}: no 3-D points to initialize from: stereo matched nothing and the masks' visual hull (when the capture has masks) is empty. Check that extri.yml's poses are world-to-camera (Xc = R·X + T) with the right signs, and that the subject is in view of the cameras"
    )]
    NoEvidence { frame: String },
    #[error(
        "frame {frame}: no start pose fits: the best agreement is {score:.2} (need {needed:.2}; silhouette IoU times the share of points near the skin). The model may not suit this subject, or the capture's calibration or masks are wrong."
    )]
    NoFit {
        frame: String,
        score: f64,
        needed: f64,
    },
    #[error(transparent)]
    Capture(#[from] crate::capture::CaptureError),
    #[error(transparent)]
    Observation(#[from] crate::observation::ObservationError),
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct InitFile {
    frame: String,
    views: BTreeMap<String, BTreeMap<String, [f64; 2]>>,
}

/// Joints clicked in one frame.
#[derive(Debug, Clone)]
pub struct Clicks {
    /// The frame the clicks belong to.
    pub frame: String,
    /// The clicks as 2-D keypoint observations (every camera of the capture, in
    /// calibration order).
    pub keypoints: Keypoints,
    /// Each clicked joint triangulated (the point nearest its lines of sight): where to
    /// place the body. Their depth is only as good as the rig's baselines allow.
    pub targets: Vec<JointTarget>,
    /// Root-mean-square reprojection error of the triangulated joints, pixels.
    pub rms_px: f64,
}

/// Fewest triangulated joints an initialization accepts.
pub const MIN_CLICKED_JOINTS: usize = 4;
/// Largest reprojection error (pixels) of a triangulated click before it is refused.
const MAX_CLICK_ERROR_PX: f64 = 40.0;
/// Smallest extent (metres) the clicked joints must span.
const MIN_CLICK_SPAN: f64 = 0.3;

/// Reads and triangulates `path` (see the module documentation) for `capture` and
/// `model` (whose up axis must be the capture world's).
pub fn read_clicks(path: &Path, capture: &Capture, model: &Model) -> Result<Clicks, InitError> {
    let text = std::fs::read_to_string(path).map_err(|source| InitError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse_clicks(&text, path, capture, model)
}

/// Parses and triangulates the text of an `init.json` (see [`read_clicks`]); `path`
/// names it in errors.
pub fn parse_clicks(
    text: &str,
    path: &Path,
    capture: &Capture,
    model: &Model,
) -> Result<Clicks, InitError> {
    let file: InitFile = serde_json::from_str(text).map_err(|e| InitError::Parse {
        path: path.to_path_buf(),
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    })?;
    let p = || path.to_path_buf();
    if !capture.frames().contains(&file.frame) {
        return Err(InitError::UnknownFrame {
            path: p(),
            frame: file.frame.clone(),
        });
    }
    let calib = capture.calibration();
    let sizes = capture.image_sizes(&file.frame)?;
    let skeleton = model.skeleton();
    let mut seen: BTreeMap<usize, Vec<(usize, Point2<f64>)>> = BTreeMap::new();
    for (camera, joints) in &file.views {
        let Some(c) = calib.index_of(camera) else {
            return Err(InitError::UnknownCamera {
                path: p(),
                camera: camera.clone(),
                known: calib.names().join(", "),
            });
        };
        for (joint, &[u, v]) in joints {
            let Some(j) = skeleton.joint_index(joint) else {
                return Err(InitError::UnknownJoint {
                    path: p(),
                    camera: camera.clone(),
                    joint: joint.clone(),
                    model: model.name.clone(),
                    known: skeleton
                        .joints()
                        .iter()
                        .map(|j| j.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", "),
                });
            };
            let (width, height) = sizes[c];
            if !(u >= -0.5 && v >= -0.5 && u < width as f64 - 0.5 && v < height as f64 - 0.5) {
                return Err(InitError::OutsideImage {
                    path: p(),
                    camera: camera.clone(),
                    joint: joint.clone(),
                    u,
                    v,
                    width,
                    height,
                });
            }
            seen.entry(j).or_default().push((c, Point2::new(u, v)));
        }
    }
    let mut targets = Vec::new();
    let mut keypoints = Vec::new();
    let mut squared = 0.0;
    let mut count = 0usize;
    for (&j, views) in &seen {
        let name = &skeleton.joints()[j].name;
        if views.len() < 2 {
            return Err(InitError::OneView {
                path: p(),
                joint: name.clone(),
                camera: calib.name(views[0].0).to_string(),
            });
        }
        let rays: Vec<_> = views
            .iter()
            .map(|(c, px)| calib.camera_at(*c).ray(px))
            .collect();
        let position = closest_point_to_rays(&rays).ok_or_else(|| InitError::Inconsistent {
            path: p(),
            joint: name.clone(),
            error_px: f64::INFINITY,
        })?;
        let mut worst = 0.0f64;
        for (c, px) in views {
            let e = calib
                .camera_at(*c)
                .project(&position)
                .map_or(f64::INFINITY, |q| (q - px).norm());
            worst = worst.max(e);
            squared += e * e;
            count += 1;
        }
        if worst > MAX_CLICK_ERROR_PX {
            return Err(InitError::Inconsistent {
                path: p(),
                joint: name.clone(),
                error_px: worst,
            });
        }
        targets.push(JointTarget {
            joint: j,
            position,
            weight: 1.0,
        });
        keypoints.extend(views.iter().map(|(c, px)| Keypoint {
            camera: *c,
            joint: j,
            pixel: *px,
            weight: 1.0,
        }));
    }
    if targets.len() < MIN_CLICKED_JOINTS {
        return Err(InitError::TooFewJoints {
            path: p(),
            found: targets.len(),
            needed: MIN_CLICKED_JOINTS,
        });
    }
    let span = targets
        .iter()
        .flat_map(|a| {
            targets
                .iter()
                .map(move |b| (a.position - b.position).norm())
        })
        .fold(0.0, f64::max);
    if span < MIN_CLICK_SPAN {
        return Err(InitError::Degenerate {
            path: p(),
            span_m: span,
        });
    }
    Ok(Clicks {
        frame: file.frame,
        keypoints: Keypoints::new(
            calib.cameras().cloned().collect(),
            keypoints,
            model,
            &path.display().to_string(),
        )?,
        targets,
        rms_px: (squared / count.max(1) as f64).sqrt(),
    })
}

/// Tunables of [`initialize`].
#[derive(Debug, Clone)]
pub struct InitOptions {
    /// Facings tried, evenly around the up axis. Default 8.
    pub yaws: usize,
    /// Hypotheses fitted fully after the brief round. Default 3.
    pub finalists: usize,
    /// The brief pose-only fit of every hypothesis. Default: wide stages freeing the
    /// skeleton root-outwards on every 8th observation.
    pub brief: FitOptions,
    /// The finalists' fit (pose and, unless the shape is given, shape). Default: the
    /// staged fit of [`FitOptions::default`] with a weak shape prior (1e-2) holding the
    /// proportions the frame cannot see, no restarts.
    pub full: FitOptions,
    /// Initialization fails when the best agreement ([`Agreement::score`]) is below this.
    /// Default 0.15.
    pub min_score: f64,
    /// When finalists facing other ways agree about as well with the first frame
    /// (within `contender_margin` of the best score, relative), each is tracked over
    /// this many more frames and the one that agrees best over them is kept: a wrong
    /// facing that fits one frame cannot follow the body as it moves. Default 8.
    pub probe_frames: usize,
    /// Default 0.15.
    pub contender_margin: f64,
    /// Tracking has lost the body, and the frame is initialized again, when its
    /// agreement score falls below this fraction of the previous frame's. Default 0.8.
    pub lost_ratio: f64,
    /// The starts' size, as a fraction of the measured one (every shape coefficient at
    /// the body's measured height over the model's, times this). From slightly inside the
    /// body the wide stages' `½ ln(F/L)` pulls the skin out onto the data; from outside,
    /// the field saturates inside the body and gives little to pull it in, and shape
    /// fits were seen to end in wrong proportions (a collapsed chest, swollen shoulders).
    /// Measured over six captures (BENCHMARKS.md): 0.9 better than 1.0 on five. Default
    /// 0.9.
    pub start_scale: f64,
    /// Search each limb's posture among those of the model's named poses before a
    /// finalist's full fit ([`limb_chains`]). Default true.
    pub limb_search: bool,
    /// The limb search's fit of one limb. Default: wide stages on every 4th observation
    /// (at most 15 iterations), then `F − L` (at most 10).
    pub limb: FitOptions,
    /// The shape coefficients a finalist's fit estimates (unless the shape is given).
    /// Default [`InitShape::Sizes`].
    pub shape: InitShape,
}

/// Which shape coefficients initialization estimates from its one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InitShape {
    /// The lengths, widths and depths; the profiles stay at 1 until the global fit sees
    /// every frame. One frame shows a body's size and build, but a profile (a thigh's
    /// taper) only where a view sees that segment's outline well: estimated from one
    /// frame, it swings with small changes of the frame (BENCHMARKS.md, "Initialization's
    /// shape").
    Sizes,
    /// Every coefficient.
    All,
    /// None: the measured size only.
    None,
}

impl InitOptions {
    /// Indices of the shape coefficients a finalist's fit frees.
    fn free_shape(&self, model: &Model, frame: &InitFrame) -> Vec<usize> {
        if frame.shape.is_some() {
            return Vec::new();
        }
        model
            .layout()
            .shape_coefficients()
            .iter()
            .enumerate()
            .filter(|(_, c)| match self.shape {
                InitShape::Sizes => c.kind.is_size(),
                InitShape::All => true,
                InitShape::None => false,
            })
            .map(|(k, _)| k)
            .collect()
    }
}

impl Default for InitOptions {
    fn default() -> Self {
        let wide = |depth: Option<usize>, iterations: usize, subsample: usize| Stage {
            subsample,
            ..Stage::wide(depth, iterations)
        };
        InitOptions {
            yaws: 8,
            finalists: 3,
            brief: FitOptions {
                stages: vec![
                    wide(Some(1), 10, 8),
                    wide(Some(3), 10, 8),
                    wide(None, 15, 4),
                ],
                restarts: 0,
                ..FitOptions::default()
            },
            full: FitOptions {
                shape_prior_stiffness: 1e-2,
                restarts: 0,
                ..FitOptions::default()
            },
            min_score: 0.15,
            probe_frames: 8,
            contender_margin: 0.15,
            lost_ratio: 0.8,
            start_scale: 0.9,
            limb_search: true,
            limb: FitOptions {
                stages: vec![wide(None, 15, 4), Stage::field(10)],
                restarts: 0,
                ..FitOptions::default()
            },
            shape: InitShape::Sizes,
        }
    }
}

/// One start tried by [`initialize`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Hypothesis {
    /// The start pose: `rest` or a name from the model file's `[poses]`.
    pub start: String,
    /// Facing, degrees about the up axis from the model's own.
    pub yaw_deg: f64,
    /// Its agreement after the brief fit ([`Agreement::score`]); with clicks, the negated
    /// RMS reprojection error (pixels) of the clicked joints.
    pub score: f64,
}

/// A fully fitted start.
#[derive(Debug, Clone)]
pub struct Candidate {
    pub pose: Pose,
    pub shape: Shape,
    pub agreement: Agreement,
    /// [`Agreement::score`] of the fit.
    pub score: f64,
    /// Solver iterations of its fit.
    pub iterations: usize,
}

/// The outcome of [`initialize`].
#[derive(Debug, Clone)]
pub struct Initialization {
    /// The best candidate (by clicks when there are clicks, else by agreement).
    pub best: Candidate,
    /// Every finalist, best first (the best included).
    pub candidates: Vec<Candidate>,
    /// Every hypothesis, in the order tried.
    pub hypotheses: Vec<Hypothesis>,
}

/// What [`initialize`] works on: one frame's observations and the judge of its fits.
pub struct InitFrame<'a> {
    pub name: &'a str,
    pub observations: &'a FrameObservations,
    pub judge: &'a Judge<'a>,
    /// The camera the points were seen from, when they cover one side of the body only
    /// (stereo); `None` for points all round it (a visual hull, a scan).
    pub seen_from: Option<Point3<f64>>,
    /// Clicks, when the frame has them (their keypoints also among `observations`).
    pub clicks: Option<&'a Clicks>,
    /// A shape to keep (motion only); `None` estimates it.
    pub shape: Option<&'a Shape>,
    /// Extra start poses to try (e.g. the prediction of a frame being re-initialized).
    pub extra_starts: Vec<Pose>,
}

/// The first frame fitted from a given start (pose and, unless `frame.shape` holds one,
/// shape), without a search: [`InitOptions::full`]'s fit, judged like a finalist.
pub fn from_start(
    model: &Model,
    frame: &InitFrame,
    pose: &Pose,
    shape: &Shape,
    options: &InitOptions,
) -> Initialization {
    let sets = frame.observations.sets();
    let (pose, fitted_shape, fit) = fit_frame(
        model,
        &sets,
        pose,
        shape,
        None,
        &options.free_shape(model, frame),
        &options.full,
    );
    let agreement = frame
        .judge
        .agreement(&PosedModel::new(model, &pose, &fitted_shape));
    let score = agreement.score();
    let best = Candidate {
        pose,
        shape: fitted_shape,
        agreement,
        score,
        iterations: fit.iterations(),
    };
    Initialization {
        candidates: vec![best.clone()],
        best,
        hypotheses: vec![Hypothesis {
            start: "given".into(),
            yaw_deg: 0.0,
            score,
        }],
    }
}

/// Finds the body in one frame (see the module documentation).
pub fn initialize(
    model: &Model,
    frame: &InitFrame,
    options: &InitOptions,
) -> Result<Initialization, InitError> {
    let up = model.up().unit();
    let points = frame
        .observations
        .points
        .as_ref()
        .filter(|p| !p.points().is_empty());
    let shape = match (frame.shape, points, frame.clicks) {
        (Some(s), _, _) => s.clone(),
        (None, Some(cloud), _) => {
            let measured = height_scale(model, &body_extent(frame, cloud.points(), &up), &up);
            measured
                .scaled(model.layout(), options.start_scale)
                .clamped(model.layout())
        }
        (None, None, Some(clicks)) => clicked_scale(model, &clicks.targets)
            .scaled(model.layout(), options.start_scale)
            .clamped(model.layout()),
        (None, None, None) => {
            return Err(InitError::NoEvidence {
                frame: frame.name.to_string(),
            });
        }
    };
    if points.is_none() && frame.clicks.is_none() {
        return Err(InitError::NoEvidence {
            frame: frame.name.to_string(),
        });
    }
    // Start poses: the rest pose and the model's named poses (the clicks fix the limbs,
    // so they need facings only), then any extra ones.
    let mut starts: Vec<(String, Pose)> = vec![("rest".into(), model.rest_pose())];
    if frame.clicks.is_none() {
        for name in model.pose_names() {
            if let Some(p) = model.named_pose(name) {
                starts.push((name.to_string(), p));
            }
        }
    }
    let sets = frame.observations.sets();
    let mut tried: Vec<(Hypothesis, Pose)> = Vec::new();
    for (name, start) in &starts {
        for k in 0..options.yaws.max(1) {
            let yaw = std::f64::consts::TAU * k as f64 / options.yaws.max(1) as f64;
            let Some(placed) = place(model, start, &shape, yaw, frame, &up) else {
                continue;
            };
            let (pose, _) = fit_pose(model, &sets, &placed, &shape, None, &options.brief);
            let score = hypothesis_score(model, &pose, &shape, frame);
            tried.push((
                Hypothesis {
                    start: name.clone(),
                    yaw_deg: yaw.to_degrees(),
                    score,
                },
                pose,
            ));
        }
    }
    for (k, start) in frame.extra_starts.iter().enumerate() {
        let (pose, _) = fit_pose(model, &sets, start, &shape, None, &options.brief);
        let score = hypothesis_score(model, &pose, &shape, frame);
        tried.push((
            Hypothesis {
                start: format!("given start {k}"),
                yaw_deg: 0.0,
                score,
            },
            pose,
        ));
    }
    let mut order: Vec<usize> = (0..tried.len()).collect();
    order.sort_by(|&a, &b| {
        tried[b]
            .0
            .score
            .total_cmp(&tried[a].0.score)
            .then(a.cmp(&b))
    });
    // The finalists: the best briefs, and the best one facing the other way from the
    // best (frontal views hardly tell front from back, so that facing must be tried).
    let mut finalists: Vec<usize> = order
        .iter()
        .copied()
        .take(options.finalists.max(1))
        .collect();
    let heading_of = |pose: &Pose| heading(model, &PosedModel::new(model, pose, &shape));
    if let Some(front) = order.first().and_then(|&i| heading_of(&tried[i].1)) {
        let opposite = |i: usize| heading_of(&tried[i].1).is_some_and(|h| h.dot(&front) < -0.5);
        if !finalists.iter().any(|&i| opposite(i))
            && let Some(&i) = order.iter().find(|&&i| opposite(i))
        {
            finalists.push(i);
        }
    }
    let mut candidates: Vec<(Candidate, f64)> = Vec::new();
    let limbs = limb_chains(model);
    let configurations = limb_configurations(model, &limbs);
    for &i in &finalists {
        // Each limb on its own: the limb postures of the model's named poses, kept where
        // they agree better (limbs barely interact, so four searches stand in for every
        // combination of them).
        let start = if frame.clicks.is_none() && options.limb_search {
            refine_limbs(
                model,
                frame.judge,
                &sets,
                &tried[i].1,
                &shape,
                &limbs,
                &configurations,
                options,
            )
            .0
        } else {
            tried[i].1.clone()
        };
        let (pose, fitted_shape, fit) = fit_frame(
            model,
            &sets,
            &start,
            &shape,
            None,
            &options.free_shape(model, frame),
            &options.full,
        );
        let posed = PosedModel::new(model, &pose, &fitted_shape);
        let agreement = frame.judge.agreement(&posed);
        let score = agreement.score();
        // With clicks, the person's clicks rank the finalists; without, the agreement.
        let rank = match frame.clicks {
            Some(c) => -c.keypoints.rms_px(&posed),
            None => score,
        };
        candidates.push((
            Candidate {
                pose,
                shape: fitted_shape,
                agreement,
                score,
                iterations: fit.iterations(),
            },
            rank,
        ));
    }
    candidates.sort_by(|a, b| b.1.total_cmp(&a.1));
    let candidates: Vec<Candidate> = candidates.into_iter().map(|c| c.0).collect();
    let best = candidates
        .first()
        .cloned()
        .ok_or_else(|| InitError::NoEvidence {
            frame: frame.name.to_string(),
        })?;
    if best.score < options.min_score {
        return Err(InitError::NoFit {
            frame: frame.name.to_string(),
            score: best.score,
            needed: options.min_score,
        });
    }
    Ok(Initialization {
        best,
        candidates,
        hypotheses: tried.into_iter().map(|(h, _)| h).collect(),
    })
}

/// The limbs of a skeleton: the chains of joints that start at a child of a joint with
/// several children and branch no further (arms from the clavicle, legs, the neck and
/// head, a tail), each as joint indices from its first joint down.
pub fn limb_chains(model: &Model) -> Vec<Vec<usize>> {
    let joints = model.skeleton().joints();
    let children = |j: usize| -> Vec<usize> {
        (0..joints.len())
            .filter(|&c| joints[c].parent == Some(j))
            .collect()
    };
    let mut limbs = Vec::new();
    for (j, _) in joints.iter().enumerate() {
        let kids = children(j);
        if kids.len() < 2 {
            continue;
        }
        for &first in &kids {
            let mut chain = vec![first];
            loop {
                let next = children(*chain.last().expect("non-empty"));
                match next.as_slice() {
                    [only] => chain.push(*only),
                    [] => break,
                    _ => {
                        chain.clear();
                        break;
                    }
                }
            }
            if !chain.is_empty() {
                limbs.push(chain);
            }
        }
    }
    limbs
}

/// Per limb, the distinct postures (angle index, radians) its joints take in the
/// model's named poses, the rest pose first.
fn limb_configurations(model: &Model, limbs: &[Vec<usize>]) -> Vec<Vec<Vec<(usize, f64)>>> {
    let joints = model.skeleton().joints();
    let poses: Vec<Pose> = std::iter::once(model.rest_pose())
        .chain(model.pose_names().filter_map(|n| model.named_pose(n)))
        .collect();
    limbs
        .iter()
        .map(|chain| {
            let angles: Vec<usize> = chain
                .iter()
                .flat_map(|&j| (0..joints[j].dofs.len()).map(move |k| joints[j].first_angle + k))
                .collect();
            let mut configs: Vec<Vec<(usize, f64)>> = Vec::new();
            for pose in &poses {
                let c: Vec<(usize, f64)> = angles.iter().map(|&a| (a, pose.angles[a])).collect();
                if !configs
                    .iter()
                    .any(|o| o.iter().zip(&c).all(|(x, y)| (x.1 - y.1).abs() < 1e-9))
                {
                    configs.push(c);
                }
            }
            configs
        })
        .collect()
}

/// `pose` with each limb, in turn, set to every posture of `configurations` and fitted
/// briefly (that limb only); a posture is kept when the frame then agrees better
/// (`judge`). Returns the pose and the limbs (indices of `limbs`) changed.
#[allow(clippy::too_many_arguments)]
fn refine_limbs(
    model: &Model,
    judge: &Judge,
    sets: &[&dyn crate::observation::ObservationSet],
    pose: &Pose,
    shape: &Shape,
    limbs: &[Vec<usize>],
    configurations: &[Vec<Vec<(usize, f64)>>],
    options: &InitOptions,
) -> (Pose, Vec<usize>) {
    let layout = model.layout();
    let mut best = pose.clone();
    let mut best_score = judge
        .agreement(&PosedModel::new(model, &best, shape))
        .score();
    let mut changed = Vec::new();
    for (limb, configs) in configurations.iter().enumerate().take(limbs.len()) {
        if configs.len() < 2 {
            continue;
        }
        let free: Vec<usize> = configs[0].iter().map(|&(a, _)| layout.angle(a)).collect();
        let current = best.clone();
        for config in configs {
            let mut trial = current.clone();
            for &(a, v) in config {
                trial.angles[a] = v;
            }
            trial.clamp_to_limits(layout);
            let (fitted, _) = fit_pose(model, sets, &trial, shape, Some(&free), &options.limb);
            let score = judge
                .agreement(&PosedModel::new(model, &fitted, shape))
                .score();
            if score > best_score + 1e-6 {
                best = fitted;
                best_score = score;
                if !changed.contains(&limb) {
                    changed.push(limb);
                }
            }
        }
    }
    (best, changed)
}

/// Per-limb recovery of a tracked frame (docs/method.md §5): the limbs `which` (indices
/// of [`limb_chains`]) searched again, each in turn, from the postures of the model's
/// named poses and from its current one turned by ±[`RECOVERY_SWING`] about each axis of
/// its main joint (its first with three DOFs, else its first), each fitted briefly and
/// kept where every view then agrees better. Returns the pose and the names of the limbs changed (by their first joint).
pub fn recover_limbs(
    model: &Model,
    judge: &Judge,
    sets: &[&dyn crate::observation::ObservationSet],
    pose: &Pose,
    shape: &Shape,
    which: &[usize],
    options: &InitOptions,
) -> (Pose, Vec<String>) {
    let limbs = limb_chains(model);
    let named = limb_configurations(model, &limbs);
    let joints = model.skeleton().joints();
    let layout = model.layout();
    let mut picked = Vec::new();
    let mut configs = Vec::new();
    for &l in which {
        let (Some(chain), Some(named)) = (limbs.get(l), named.get(l)) else {
            continue;
        };
        let mut own = named.clone();
        // The limb as it is, then swung about each axis of its first joint.
        let current: Vec<(usize, f64)> = own[0].iter().map(|&(a, _)| (a, pose.angles[a])).collect();
        own.insert(0, current.clone());
        // The limb's main joint: its first with three DOFs (a shoulder rather than its
        // clavicle, a hip), else its first.
        let main = chain
            .iter()
            .take(2)
            .find(|&&j| joints[j].dofs.len() == 3)
            .unwrap_or(&chain[0]);
        let first = &joints[*main];
        for k in 0..first.dofs.len() {
            for sign in [-1.0, 1.0] {
                let mut c = current.clone();
                if let Some(entry) = c.iter_mut().find(|(a, _)| *a == first.first_angle + k) {
                    let i = layout.angle(entry.0);
                    entry.1 = (entry.1 + sign * RECOVERY_SWING)
                        .clamp(layout.lower()[i], layout.upper()[i]);
                }
                own.push(c);
            }
        }
        picked.push(chain.clone());
        configs.push(own);
    }
    let (best, changed) = refine_limbs(model, judge, sets, pose, shape, &picked, &configs, options);
    let names = changed
        .iter()
        .map(|&i| joints[picked[i][0]].name.clone())
        .collect();
    (best, names)
}

/// How far per-limb recovery swings a limb's first joint from its tracked posture,
/// radians (45°).
pub const RECOVERY_SWING: f64 = std::f64::consts::FRAC_PI_4;

/// The body's facing: the horizontal direction it faces, from its left and right joints
/// (`l_…` and `r_…` pairs): forward = left × up. `None` for a model without such pairs.
pub fn heading(model: &Model, posed: &PosedModel) -> Option<Vector3<f64>> {
    let up = model.up().unit();
    let skeleton = model.skeleton();
    let mut left = Vector3::zeros();
    for (j, joint) in skeleton.joints().iter().enumerate() {
        if let Some(rest) = joint.name.strip_prefix("l_")
            && let Some(r) = skeleton.joint_index(&format!("r_{rest}"))
        {
            left += posed.joint_position(j) - posed.joint_position(r);
        }
    }
    left -= up * left.dot(&up);
    left.cross(&up).try_normalize(1e-9)
}

/// The ranking score of a briefly fitted hypothesis.
fn hypothesis_score(model: &Model, pose: &Pose, shape: &Shape, frame: &InitFrame) -> f64 {
    let posed = PosedModel::new(model, pose, shape);
    match frame.clicks {
        Some(clicks) => -clicks.keypoints.rms_px(&posed),
        None => frame.judge.agreement(&posed).score(),
    }
}

/// `start` turned by `yaw` about the up axis and moved onto the frame's evidence: onto
/// the clicked joints' centroid, or with its lowest point on the points' lowest and its
/// middle on theirs (pushed back by most of half the body's depth when the points see
/// one side only).
fn place(
    model: &Model,
    start: &Pose,
    shape: &Shape,
    yaw: f64,
    frame: &InitFrame,
    up: &Vector3<f64>,
) -> Option<Pose> {
    let turned = model.turn_about_up(start, yaw, &start.translation)?;
    let posed = PosedModel::new(model, &turned, shape);
    let mut pose = turned.clone();
    if let Some(clicks) = frame.clicks {
        let n = clicks.targets.len() as f64;
        let (mut model_c, mut seen_c) = (Vector3::zeros(), Vector3::zeros());
        for t in &clicks.targets {
            model_c += posed.joint_position(t.joint).coords / n;
            seen_c += t.position.coords / n;
        }
        pose.translation += seen_c - model_c;
        return Some(pose);
    }
    let cloud = frame.observations.points.as_ref()?;
    let skin = crate::mesh::extract(&posed, &crate::mesh::MeshOptions { voxel: 0.03 });
    let (model_low, _, model_mid) = vertical_and_middle(&skin.vertices, up, 0.0)?;
    let (_, _, mut seen_mid) = vertical_and_middle(cloud.points(), up, STEREO_TRIM)?;
    let (seen_low, _) = body_extent(frame, cloud.points(), up);
    if let Some(eye) = frame.seen_from {
        let mut d = seen_mid - eye.coords;
        d -= up * d.dot(up);
        if let Some(d) = d.try_normalize(1e-9) {
            let depths: Vec<f64> = skin.vertices.iter().map(|v| v.coords.dot(&d)).collect();
            let half = 0.5
                * (depths.iter().copied().fold(f64::NEG_INFINITY, f64::max)
                    - depths.iter().copied().fold(f64::INFINITY, f64::min));
            // The visible surface of a round body lies on average about π/4 of its
            // half-depth in front of its middle.
            seen_mid += d * (std::f64::consts::FRAC_PI_4 * half);
        }
    }
    let horizontal = |v: Vector3<f64>| v - up * v.dot(up);
    pose.translation += horizontal(seen_mid - model_mid) + up * (seen_low - model_low);
    Some(pose)
}

/// Radius (metres) and neighbour count of [`surface_points`].
const SURFACE_RADIUS: f64 = 0.05;
const SURFACE_NEIGHBOURS: usize = 3;

/// The points that lie on a surface: those with at least [`SURFACE_NEIGHBOURS`] others
/// within [`SURFACE_RADIUS`]. A scan's or a stereo cloud's skin points have tens there;
/// outliers scattered through the volume around the body (a sensor's flying pixels, wrong
/// matches) have none, and would otherwise stretch the body's measured height. All the
/// points when fewer than half would be kept (a cloud too sparse for the test).
fn surface_points(points: &[Point3<f64>]) -> Vec<Point3<f64>> {
    use std::collections::HashMap;
    let cell = |p: &Point3<f64>| {
        let c = p.coords / SURFACE_RADIUS;
        (c.x.floor() as i64, c.y.floor() as i64, c.z.floor() as i64)
    };
    let mut cells: HashMap<(i64, i64, i64), Vec<usize>> = HashMap::new();
    for (i, p) in points.iter().enumerate() {
        cells.entry(cell(p)).or_default().push(i);
    }
    let kept: Vec<Point3<f64>> = points
        .iter()
        .enumerate()
        .filter(|&(i, p)| {
            let c = cell(p);
            let mut n = 0;
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        for &j in cells
                            .get(&(c.0 + dx, c.1 + dy, c.2 + dz))
                            .into_iter()
                            .flatten()
                        {
                            if j != i && (points[j] - p).norm() <= SURFACE_RADIUS {
                                n += 1;
                                if n >= SURFACE_NEIGHBOURS {
                                    return true;
                                }
                            }
                        }
                    }
                }
            }
            false
        })
        .map(|(_, p)| *p)
        .collect();
    if kept.len() * 2 < points.len() {
        points.to_vec()
    } else {
        kept
    }
}

/// Fraction of stereo points ignored at each end of their heights (stray matches).
const STEREO_TRIM: f64 = 0.005;

/// Lowest and highest height of `points` along `up`, ignoring the fraction `trim` of
/// them at each end, and their horizontal middle (per-axis median).
fn vertical_and_middle(
    points: &[Point3<f64>],
    up: &Vector3<f64>,
    trim: f64,
) -> Option<(f64, f64, Vector3<f64>)> {
    if points.is_empty() {
        return None;
    }
    let quantile = |mut v: Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q).round() as usize]
    };
    let heights: Vec<f64> = points.iter().map(|p| p.coords.dot(up)).collect();
    let low = quantile(heights.clone(), trim);
    let high = quantile(heights, 1.0 - trim);
    let mid = Vector3::from_fn(|k, _| quantile(points.iter().map(|p| p[k]).collect(), 0.5));
    Some((low, high, mid))
}

/// The body's lowest and highest point along `up`: from the silhouettes
/// ([`Judge::vertical_extent`], about the points' middle), else from `points` (all but
/// the [`STEREO_TRIM`] extremes).
fn body_extent(frame: &InitFrame, points: &[Point3<f64>], up: &Vector3<f64>) -> (f64, f64) {
    let dense = surface_points(points);
    let stereo = vertical_and_middle(&dense, up, STEREO_TRIM);
    let centre = stereo.map(|(_, _, mid)| {
        let mut c = Point3::from(mid);
        if let Some(eye) = frame.seen_from {
            // Stereo sees the front: the middle lies a little further along the sight.
            let mut d = c - eye;
            d -= up * d.dot(up);
            if let Some(d) = d.try_normalize(1e-9) {
                c += d * 0.1;
            }
        }
        c
    });
    if let Some(extent) = centre.and_then(|c| frame.judge.vertical_extent(&c, up)) {
        return extent;
    }
    stereo.map_or((0.0, 0.0), |(l, h, _)| (l, h))
}

/// Every size coefficient at the ratio of the body's height (`extent`, lowest and
/// highest point) to the model's rest height, within [0.4, 2.5].
fn height_scale(model: &Model, extent: &(f64, f64), up: &Vector3<f64>) -> Shape {
    let rest = PosedModel::new(model, &model.rest_pose(), &model.neutral_shape());
    let skin = crate::mesh::extract(&rest, &crate::mesh::MeshOptions { voxel: 0.01 });
    let model_height = vertical_and_middle(&skin.vertices, up, 0.0).map(|(l, h, _)| h - l);
    let seen = extent.1 - extent.0;
    let s = match model_height {
        Some(m) if m > 0.0 && seen > 0.0 => (seen / m).clamp(0.4, 2.5),
        _ => 1.0,
    };
    Shape::uniform(model.layout(), s).clamped(model.layout())
}

/// Every size coefficient at the median ratio of the clicked joints' distances to the
/// same joints' distances in the model's rest pose, within [0.4, 2.5].
fn clicked_scale(model: &Model, targets: &[JointTarget]) -> Shape {
    let rest = PosedModel::new(model, &model.rest_pose(), &model.neutral_shape());
    let t = targets;
    let mut ratios = Vec::new();
    for (i, a) in t.iter().enumerate() {
        for b in &t[i + 1..] {
            let m = (rest.joint_position(a.joint) - rest.joint_position(b.joint)).norm();
            if m > 0.1 {
                ratios.push((a.position - b.position).norm() / m);
            }
        }
    }
    ratios.sort_by(f64::total_cmp);
    let s = ratios
        .get(ratios.len() / 2)
        .copied()
        .unwrap_or(1.0)
        .clamp(0.4, 2.5);
    Shape::uniform(model.layout(), s).clamped(model.layout())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    #[test]
    fn surface_points_drop_outliers_scattered_through_the_volume() {
        // A sphere of radius 0.5 m sampled densely, and a tenth as many points uniform in
        // a 3 m box around it.
        let mut rng = StdRng::seed_from_u64(1);
        let mut points: Vec<Point3<f64>> = (0..4000)
            .map(|_| {
                let v = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0));
                Point3::from(v.normalize() * 0.5)
            })
            .collect();
        let outliers: Vec<Point3<f64>> = (0..400)
            .map(|_| Point3::from(Vector3::from_fn(|_, _| rng.random_range(-1.5..1.5))))
            .collect();
        points.extend(&outliers);
        let kept = surface_points(&points);
        let on_sphere = kept
            .iter()
            .filter(|p| (p.coords.norm() - 0.5).abs() < 1e-9)
            .count();
        assert!(on_sphere >= 3900, "{on_sphere} of 4000 surface points kept");
        assert!(
            kept.len() - on_sphere <= 10,
            "{} outliers kept",
            kept.len() - on_sphere
        );
        // Too sparse for the test: everything is kept.
        assert_eq!(surface_points(&outliers).len(), outliers.len());
    }
}
