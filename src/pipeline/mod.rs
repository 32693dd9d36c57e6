//! The capture pipeline (docs/method.md §5, paper §5): shape and motion of a body from a
//! sequence of frames.
//!
//! [`reconstruct`] runs it on a capture folder; [`reconstruct_sequence`] on any
//! [`Sequence`] of frames (a capture, scans, synthetic frames), so that what the tests
//! and evaluations measure is what users run. The stages:
//!
//! 1. **Initialization** of one frame ([`init`]): from the capture's `init.json` clicks
//!    when it has them, else automatically (facings and start poses ranked by their
//!    agreement with the silhouettes and points).
//! 2. **Tracking**: every other frame, forwards then backwards from the initialized one,
//!    is fitted (pose only, the shape of the initialization) from a constant-velocity
//!    prediction, which also bounds the frame's stereo search and places its image
//!    contours ([`evidence`]). A frame whose fit disagrees with its evidence
//!    ([`quality`]) is initialized again, and flagged.
//! 3. **Global fit** ([`crate::fit::global`]): the shape and every frame's pose together,
//!    with the constant-angular-speed prior.
//! 4. **Refinement rounds** (contours from images only): each frame's contours are found
//!    again around the globally fitted model and the global fit is run again.
//! 5. **Scoring**: each frame's agreement with its evidence, its residuals, and whether
//!    it is trusted ([`quality::flags`]).

pub mod detections;
pub mod evaluate;
pub mod evidence;
pub mod init;
pub mod masks;
pub mod quality;
pub mod reference;
pub mod resume;
mod sequence;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

pub use evidence::{
    CaptureEvidence, EvidenceOptions, FrameEvidence, ImageContourOptions, Lambdas, PointSource,
    SilhouetteSource, ViewContour, image_contours,
};
pub use init::{Candidate, Clicks, InitError, InitOptions, InitShape, Initialization, read_clicks};
pub use quality::{Agreement, Flag, Judge, TrustOptions};
pub use resume::{Checkpoint, FrameState};
pub use sequence::{CaptureSequence, ObservedSequence, Sequence, Views};

use crate::capture::Capture;
use crate::field::PosedModel;
use crate::fit::global::{GlobalOptions, fit_global};
use crate::fit::track::{TrackOptions, predict};
use crate::fit::{FitFailure, fit_pose};
use crate::model::Model;
use crate::observation::{FrameObservations, ObservationSet, Target};
use crate::pose::{Pose, Shape};
use crate::primitive::LEVEL;

/// Why a sequence could not be reconstructed at all (a frame that fits badly is a
/// flagged result, not an error).
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Capture(#[from] crate::capture::CaptureError),
    #[error(transparent)]
    Preflight(#[from] crate::preflight::CaptureProblems),
    #[error(transparent)]
    Stereo(#[from] crate::stereo::StereoError),
    #[error(transparent)]
    Observation(#[from] crate::observation::ObservationError),
    #[error(transparent)]
    Init(#[from] InitError),
    #[error(transparent)]
    Detections(#[from] detections::DetectionError),
    #[error("{path}: no frames")]
    NoFrames { path: PathBuf },
    #[error(
        "{path}: silhouettes from masks were asked for, but the capture has no masks/ folder (or masks are ignored); use contours from the images instead"
    )]
    NoMasks { path: PathBuf },
    #[error("option `{option}`: {message}")]
    BadOption {
        option: &'static str,
        message: String,
    },
    #[error("frame {frame}: {source}")]
    Frame {
        frame: String,
        #[source]
        source: Box<PipelineError>,
    },
}

impl PipelineError {
    fn in_frame(frame: &str) -> impl FnOnce(PipelineError) -> PipelineError + '_ {
        move |e| PipelineError::Frame {
            frame: frame.to_string(),
            source: Box::new(e),
        }
    }
}

/// Where the first frame's pose comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum InitSource {
    /// The capture's `init.json` when it has one, else automatic.
    Auto,
    /// Clicks from this file.
    File(PathBuf),
    /// Automatic, even when the capture has `init.json`.
    Automatic,
    /// This pose and shape (e.g. a pose file's): the first frame is fitted from it,
    /// without a search (the shape too, unless [`ShapePolicy::Fixed`]).
    Given { pose: Pose, shape: Shape },
}

/// Whether the shape is estimated or given.
#[derive(Debug, Clone, PartialEq)]
pub enum ShapePolicy {
    /// Estimated: at initialization, then with every frame in the global fit.
    Fit,
    /// Held as given (motion only), e.g. read from an earlier result.
    Fixed(Shape),
}

/// Every policy of [`reconstruct`]; each field has a default.
#[derive(Debug, Clone)]
pub struct CaptureOptions {
    /// Use at most this many frames (from the first). Default all.
    pub max_frames: Option<usize>,
    /// Stereo, masks, silhouettes, λ per observation type.
    pub evidence: EvidenceOptions,
    /// Default [`InitSource::Auto`].
    pub init_source: InitSource,
    pub init: InitOptions,
    /// Default [`ShapePolicy::Fit`].
    pub shape: ShapePolicy,
    /// The pose parameters to fit (indices of the model's one-frame layout, e.g. a
    /// preset's); the others stay at the initialization's values. Default all.
    pub free_pose: Option<Vec<usize>>,
    /// Per-frame tracking; its constant-velocity prediction is on by default here.
    pub track: TrackOptions,
    /// The global fit after tracking; `None` keeps tracking's result.
    pub global: Option<GlobalOptions>,
    /// With contours from the images: rounds of (contours around the globally fitted
    /// model, global fit). Default 1.
    pub rounds: usize,
    /// When a frame is trusted.
    pub trust: TrustOptions,
    /// Worker threads; `None`: every core. Results do not depend on it.
    pub threads: Option<usize>,
    /// Continue an interrupted run from its checkpoint (the initialization and the
    /// frames it tracked are not done again); the result is the uninterrupted run's.
    pub resume: Option<Checkpoint>,
    /// The capture's 2-D keypoints (a detector's, [`detections`]): used, with these
    /// tunables, for initialization (when there is no `init.json`) and as observations
    /// of every frame; `None` ignores them. Default used.
    pub keypoints: Option<detections::DetectionOptions>,
    /// Per-limb recovery in tracking: a limb the views contradict is searched again.
    /// Default [`LimbRecovery::default`]; `None` turns it off.
    pub limb_recovery: Option<LimbRecovery>,
}

/// When tracking searches a limb again ([`init::recover_limbs`]): a limb whose skin
/// stands outside a view's mask, or every limb when a view's mask is suddenly left more
/// uncovered than in the frame tracking came from (a limb the fit kept behind the trunk
/// while the view shows it coming out beside it; a steady shortfall, a body wider than
/// the model, is no reason).
#[derive(Debug, Clone, PartialEq)]
pub struct LimbRecovery {
    /// Pixels outside a mask. Default 5.
    pub protrusion_px: f64,
    /// Rise, from the previous frame, of the share of a view's mask pixels the model
    /// leaves uncovered. Default 0.02.
    pub uncovered_rise: f64,
}

impl Default for LimbRecovery {
    fn default() -> Self {
        LimbRecovery {
            protrusion_px: 5.0,
            uncovered_rise: 0.02,
        }
    }
}

impl LimbRecovery {
    /// The limbs ([`init::limb_chains`] indices) to search again at `posed`, whose
    /// agreement with the frame is `agreement` (and `previous` that of the frame tracking
    /// came from).
    pub fn limbs_to_search(
        &self,
        model: &Model,
        posed: &PosedModel,
        observations: &FrameObservations,
        agreement: &Agreement,
        previous: Option<&Agreement>,
    ) -> Vec<usize> {
        let limbs = init::limb_chains(model);
        let rose = previous.is_some_and(|p| {
            agreement
                .uncovered
                .iter()
                .zip(&p.uncovered)
                .any(|(now, before)| match (now, before) {
                    (Some(now), Some(before)) => now - before > self.uncovered_rise,
                    _ => false,
                })
        });
        if rose {
            return (0..limbs.len()).collect();
        }
        let Some(inside) = &observations.inside else {
            return Vec::new();
        };
        let protrusion = inside.protrusion(posed);
        (0..limbs.len())
            .filter(|&l| {
                limbs[l].iter().any(|&s| {
                    protrusion
                        .iter()
                        .any(|per_segment| per_segment[s] > self.protrusion_px)
                })
            })
            .collect()
    }
}

impl Default for CaptureOptions {
    fn default() -> Self {
        CaptureOptions {
            max_frames: None,
            evidence: EvidenceOptions::default(),
            init_source: InitSource::Auto,
            init: InitOptions::default(),
            shape: ShapePolicy::Fit,
            free_pose: None,
            track: TrackOptions {
                constant_velocity: true,
                ..TrackOptions::default()
            },
            global: Some(GlobalOptions::default()),
            rounds: 1,
            trust: TrustOptions::default(),
            threads: None,
            resume: None,
            keypoints: Some(detections::DetectionOptions::default()),
            limb_recovery: Some(LimbRecovery::default()),
        }
    }
}

/// A stage of the pipeline, for progress and timings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StageKind {
    Initialization,
    Tracking,
    GlobalFit,
    Refinement,
    Scoring,
}

impl std::fmt::Display for StageKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            StageKind::Initialization => "initialization",
            StageKind::Tracking => "tracking",
            StageKind::GlobalFit => "global fit",
            StageKind::Refinement => "refinement",
            StageKind::Scoring => "scoring",
        })
    }
}

/// What [`reconstruct`] reports while it works.
#[derive(Debug, Clone)]
pub enum Progress<'a> {
    /// A stage starts; `steps` is how many [`Progress::Step`]s it will report.
    Stage { stage: StageKind, steps: usize },
    /// One step of the current stage is done (a frame, a round).
    Step {
        stage: StageKind,
        done: usize,
        frame: &'a str,
    },
    /// The initialization is done: the run's checkpoint so far (the initialized frame
    /// and the frames tracked to choose between its finalists), for resuming.
    Checkpoint(&'a Checkpoint),
    /// Frame `index` is tracked: its pose before the global fit (for a partial result
    /// that survives an interrupted run) and its state (for the checkpoint).
    Tracked {
        index: usize,
        frame: &'a str,
        pose: &'a Pose,
        shape: &'a Shape,
        state: &'a FrameState,
    },
    /// Something the user should know (a camera pair left out of stereo, a frame
    /// re-initialized).
    Note(String),
}

/// Seconds spent per stage.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Timings {
    /// Stereo matching, the visual hull and loading images.
    pub stereo_s: f64,
    /// Silhouette contours (masks or active contours).
    pub silhouettes_s: f64,
    pub initialization_s: f64,
    /// Tracking fits, re-initializations and the agreement checks that trigger them.
    pub tracking_s: f64,
    pub global_fit_s: f64,
    pub refinement_s: f64,
    pub scoring_s: f64,
    pub total_s: f64,
}

impl Timings {
    /// Seconds per frame of each stage over `frames` frames, as one line of text.
    pub fn per_frame(&self, frames: usize) -> String {
        let n = frames.max(1) as f64;
        format!(
            "stereo {:.2} s, silhouettes {:.2} s, initialization {:.2} s, tracking {:.2} s, global fit {:.2} s, refinement {:.2} s, scoring {:.2} s",
            self.stereo_s / n,
            self.silhouettes_s / n,
            self.initialization_s / n,
            self.tracking_s / n,
            self.global_fit_s / n,
            self.refinement_s / n,
            self.scoring_s / n
        )
    }
}

/// One frame of a [`Reconstruction`].
#[derive(Debug, Clone)]
pub struct FrameResult {
    pub name: String,
    pub pose: Pose,
    pub source: PointSource,
    /// Observations used: 3-D points, and silhouette rays per view.
    pub points: usize,
    pub rays: Vec<usize>,
    /// Solver iterations of the frame's tracking fit (and re-initialization).
    pub tracking_iterations: usize,
    /// Agreement after tracking (before the global fit).
    pub tracking_agreement: Option<Agreement>,
    /// Final agreement.
    pub agreement: Agreement,
    /// Root-mean-square residual per observation type at the final pose (`F − L` for
    /// points and rays, metres for joints).
    pub residual_rms: BTreeMap<String, f64>,
    pub reinitialized: bool,
    /// Why the frame is not trusted; empty when it is.
    pub flags: Vec<Flag>,
    /// Per joint, how many views see it ([`quality::joint_views`]): a joint seen by fewer
    /// than [`OBSERVED_VIEWS`] is *inferred* — placed by the priors and the neighbouring
    /// frames, not by this frame's evidence.
    pub joint_views: Vec<usize>,
}

/// Views that must see a joint for it to count as observed.
pub const OBSERVED_VIEWS: usize = 2;

impl FrameResult {
    /// Whether no flag applies.
    pub fn trusted(&self) -> bool {
        self.flags.is_empty()
    }

    /// The joints (indices) no two views saw in this frame.
    pub fn inferred_joints(&self) -> impl Iterator<Item = usize> + '_ {
        self.joint_views
            .iter()
            .enumerate()
            .filter(|(_, v)| **v < OBSERVED_VIEWS)
            .map(|(j, _)| j)
    }
}

/// How the sequence was initialized.
#[derive(Debug, Clone, PartialEq)]
pub struct InitReport {
    /// The frame initialized.
    pub frame: String,
    /// Whether clicks (`init.json`) were used.
    pub clicks: Option<PathBuf>,
    pub hypotheses: Vec<init::Hypothesis>,
    /// Agreement score of the chosen start after its fit.
    pub score: f64,
}

/// Shape and motion of a sequence, with how well each frame fits.
#[derive(Debug, Clone)]
pub struct Reconstruction {
    /// The model's name.
    pub model: String,
    pub shape: Shape,
    pub frames: Vec<FrameResult>,
    /// Camera names, in the order of each frame's per-view figures.
    pub cameras: Vec<String>,
    pub initialization: InitReport,
    /// Flags of the whole sequence (a shape coefficient on a bound); also in every
    /// frame's flags.
    pub sequence_flags: Vec<Flag>,
    pub notes: Vec<String>,
    pub timings: Timings,
    /// Solver iterations of the global fit (all rounds).
    pub global_iterations: usize,
}

impl Reconstruction {
    /// The frames that are not trusted.
    pub fn flagged(&self) -> impl Iterator<Item = &FrameResult> {
        self.frames.iter().filter(|f| !f.trusted())
    }
}

/// The body's size for geometric bounds: the largest extent of the model's rest skin
/// (metres).
pub fn body_size(model: &Model) -> f64 {
    let posed = PosedModel::new(model, &model.rest_pose(), &model.neutral_shape());
    let skin = crate::mesh::extract(&posed, &crate::mesh::MeshOptions { voxel: 0.02 });
    let (lo, hi) = crate::render::bounds(&skin);
    (hi - lo).max()
}

/// Shape and motion of `model` (whose up axis must be the capture world's) from the
/// frames of `capture`; `progress` hears about every stage and frame.
pub fn reconstruct(
    capture: &Capture,
    model: &Model,
    options: &CaptureOptions,
    progress: &mut (dyn FnMut(Progress) + Send),
) -> Result<Reconstruction, PipelineError> {
    let run = |progress: &mut (dyn FnMut(Progress) + Send)| {
        // Everything the files can tell is checked before the first frame's work.
        let scope = crate::preflight::CheckScope {
            frames: options.max_frames,
            masks: capture.has_masks(),
        };
        for warning in crate::preflight::check_capture(capture, scope)? {
            progress(Progress::Note(warning));
        }
        let sequence = CaptureSequence::new(capture, model, options)?;
        for note in sequence.notes() {
            progress(Progress::Note(note.clone()));
        }
        for note in sequence.evidence().skipped_pairs() {
            progress(Progress::Note(format!("stereo: {note}")));
        }
        if sequence.evidence().rig().is_none() {
            progress(Progress::Note(if sequence.evidence().uses_masks() {
                "stereo: no camera pair is close enough to parallel; 3-D points come from the masks' visual hull".into()
            } else {
                "stereo: no camera pair is close enough to parallel, and no masks for a visual hull: no 3-D points".into()
            }));
        }
        let mut result = reconstruct_sequence(&sequence, model, options, progress)?;
        result
            .notes
            .extend(sequence.evidence().skipped_pairs().iter().cloned());
        Ok(result)
    };
    match options.threads {
        Some(n) => {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .map_err(|e| PipelineError::BadOption {
                    option: "threads",
                    message: e.to_string(),
                })?;
            pool.install(|| run(progress))
        }
        None => run(progress),
    }
}

/// One frame while the sequence is being reconstructed.
struct Working {
    evidence: FrameEvidence,
    /// The pose the evidence was gathered around (`None` for the initialized frame).
    around: Option<Pose>,
    pose: Pose,
    iterations: usize,
    tracking_agreement: Option<Agreement>,
    reinitialized: bool,
    /// The limbs (by their first joint) per-limb recovery searched again and kept.
    recovered: Vec<String>,
    failure: Option<FitFailure>,
}

impl Working {
    fn state(&self) -> FrameState {
        FrameState {
            pose: resume::pose_params(&self.pose),
            around: self.around.as_ref().map(resume::pose_params),
            iterations: self.iterations,
            agreement: self.tracking_agreement.clone(),
            reinitialized: self.reinitialized,
            failure: self.failure.as_ref().map(resume::FailureState::from),
        }
    }

    /// A frame tracked before an interruption, its evidence gathered again.
    fn restore(
        sequence: &dyn Sequence,
        model: &Model,
        shape: &Shape,
        i: usize,
        state: &FrameState,
    ) -> Result<Working, PipelineError> {
        let around = state.around.as_deref().map(resume::pose_of);
        let predicted = around.as_ref().map(|p| PosedModel::new(model, p, shape));
        let evidence = sequence.frame(i, predicted.as_ref())?;
        Ok(Working {
            evidence,
            around,
            pose: resume::pose_of(&state.pose),
            iterations: state.iterations,
            tracking_agreement: state.agreement.clone(),
            reinitialized: state.reinitialized,
            recovered: Vec::new(),
            failure: state.failure.as_ref().map(resume::FailureState::failure),
        })
    }
}

/// The pipeline of the module documentation on any [`Sequence`].
pub fn reconstruct_sequence(
    sequence: &dyn Sequence,
    model: &Model,
    options: &CaptureOptions,
    progress: &mut (dyn FnMut(Progress) + Send),
) -> Result<Reconstruction, PipelineError> {
    let start_time = Instant::now();
    let names = sequence.frame_names().to_vec();
    let n = names.len();
    if n == 0 {
        return Err(PipelineError::BadOption {
            option: "frames",
            message: "the sequence has no frames".into(),
        });
    }
    let cameras = sequence.camera_names();
    let mut timings = Timings::default();
    let free_pose = options.free_pose.clone();
    let fixed_shape = match &options.shape {
        ShapePolicy::Fixed(s) => {
            if s.coefficients.len() != model.layout().shape_len() {
                return Err(PipelineError::BadOption {
                    option: "shape",
                    message: format!(
                        "{} shape coefficients for a model with {}",
                        s.coefficients.len(),
                        model.layout().shape_len()
                    ),
                });
            }
            Some(s.clone())
        }
        ShapePolicy::Fit => None,
    };

    // 1. Initialization (or the checkpoint of an interrupted run).
    progress(Progress::Stage {
        stage: StageKind::Initialization,
        steps: 1,
    });
    let t = Instant::now();
    let started = match &options.resume {
        Some(checkpoint) => restore(sequence, model, checkpoint, &names, &mut timings)?,
        None => initialize(
            sequence,
            model,
            options,
            fixed_shape.as_ref(),
            free_pose.as_deref(),
            &mut timings,
        )?,
    };
    let Started {
        first,
        mut work,
        shape,
        init_report,
        refined_around,
        seconds: stereo_seconds,
    } = started;
    timings.initialization_s += t.elapsed().as_secs_f64() - stereo_seconds;
    let checkpoint = Checkpoint {
        format: resume::FORMAT.into(),
        version: resume::VERSION,
        model: model.name.clone(),
        model_sha256: model.source_sha256().to_string(),
        frames: names.clone(),
        first,
        shape: shape.coefficients.clone(),
        initialization: resume::InitState {
            frame: init_report.frame.clone(),
            clicks: init_report.clicks.clone(),
            hypotheses: init_report.hypotheses.clone(),
            score: init_report.score,
            refined_around: refined_around.as_ref().map(resume::pose_params),
        },
        tracked: work
            .iter()
            .map(|w| w.as_ref().map(Working::state))
            .collect(),
    };
    progress(Progress::Checkpoint(&checkpoint));
    for (index, state) in checkpoint.tracked.iter().enumerate() {
        if let (Some(w), Some(state)) = (&work[index], state) {
            progress(Progress::Tracked {
                index,
                frame: &names[index],
                pose: &w.pose,
                shape: &shape,
                state,
            });
        }
    }
    progress(Progress::Step {
        stage: StageKind::Initialization,
        done: 1,
        frame: &names[first],
    });

    // 2. Tracking, forwards then backwards from the initialized frame, of the frames
    // not tracked yet.
    let order: Vec<(usize, usize)> = (first + 1..n)
        .map(|i| (i, i - 1))
        .chain((0..first).rev().map(|i| (i, i + 1)))
        .filter(|&(i, _)| work[i].is_none())
        .collect();
    let mut done = n - 1 - order.len();
    progress(Progress::Stage {
        stage: StageKind::Tracking,
        steps: n - 1,
    });
    let track = Tracking {
        sequence,
        model,
        shape: &shape,
        options,
        free_pose: free_pose.as_deref(),
        reinitialize: true,
    };
    track.frames(&order, &mut work, &mut timings, &mut |i, frame| {
        if frame.reinitialized {
            progress(Progress::Note(format!(
                "frame {}: tracking lost the body; re-initialized",
                names[i]
            )));
        }
        if !frame.recovered.is_empty() {
            progress(Progress::Note(format!(
                "frame {}: {} searched again (the views contradicted the tracked limb) and kept",
                names[i],
                frame.recovered.join(", ")
            )));
        }
        done += 1;
        let state = frame.state();
        progress(Progress::Tracked {
            index: i,
            frame: &names[i],
            pose: &frame.pose,
            shape: &shape,
            state: &state,
        });
        progress(Progress::Step {
            stage: StageKind::Tracking,
            done,
            frame: &names[i],
        });
    })?;
    let mut work: Vec<Working> = work
        .into_iter()
        .map(|w| w.expect("every frame tracked"))
        .collect();
    let mut shape = shape;

    // 3. Global fit, 4. refinement rounds.
    let mut global_iterations = 0;
    if let Some(global) = &options.global {
        let global = GlobalOptions {
            free_pose: free_pose.clone(),
            fit_shape: global.fit_shape && fixed_shape.is_none(),
            ..global.clone()
        };
        let rounds = 1 + if sequence.silhouettes_follow_model() {
            options.rounds
        } else {
            0
        };
        for round in 0..rounds {
            if round > 0 {
                progress(Progress::Stage {
                    stage: StageKind::Refinement,
                    steps: n,
                });
                let t = Instant::now();
                let mut any = false;
                for (i, w) in work.iter_mut().enumerate() {
                    let posed = PosedModel::new(model, &w.pose, &shape);
                    let refined = sequence.refined_silhouettes(
                        i,
                        &posed,
                        w.evidence.observations.point_positions(),
                    )?;
                    if let Some(rays) = refined {
                        w.evidence.observations.silhouettes = rays;
                        any = true;
                    }
                    progress(Progress::Step {
                        stage: StageKind::Refinement,
                        done: i + 1,
                        frame: &names[i],
                    });
                }
                timings.refinement_s += t.elapsed().as_secs_f64();
                if !any {
                    break;
                }
            }
            progress(Progress::Stage {
                stage: StageKind::GlobalFit,
                steps: 1,
            });
            let t = Instant::now();
            let sets: Vec<Vec<&dyn ObservationSet>> = work
                .iter()
                .map(|w| w.evidence.observations.sets())
                .collect();
            let poses: Vec<Pose> = work.iter().map(|w| w.pose.clone()).collect();
            let result = fit_global(model, &sets, &poses, &shape, &global);
            global_iterations += result.fit.iterations();
            for (w, p) in work.iter_mut().zip(result.poses) {
                w.pose = p;
            }
            shape = result.shape;
            timings.global_fit_s += t.elapsed().as_secs_f64();
            progress(Progress::Step {
                stage: StageKind::GlobalFit,
                done: 1,
                frame: names.last().map_or("", String::as_str),
            });
        }
    }

    // 5. Scoring.
    progress(Progress::Stage {
        stage: StageKind::Scoring,
        steps: n,
    });
    let t = Instant::now();
    let sequence_flags = shape_flags(model, &shape);
    let mut frames = Vec::with_capacity(n);
    for (i, w) in work.into_iter().enumerate() {
        let posed = PosedModel::new(model, &w.pose, &shape);
        let (views, masks) = sequence.views(i)?;
        let judge = Judge::new(
            views,
            masks,
            w.evidence.observations.points.as_ref(),
            options.trust.inlier_distance,
        )
        .with_keypoints(w.evidence.observations.keypoints.as_ref())
        .with_inside(w.evidence.observations.inside.as_ref())
        .with_voxel(quality::SCORING_VOXEL);
        let agreement = judge.agreement(&posed);
        let mut flags = quality::flags(&agreement, &cameras, &options.trust);
        if w.evidence.source == PointSource::VisualHull {
            // The hull bulges between the views: its points are not the skin, and a fit
            // that agrees with every silhouette leaves half of them more than 2 cm away.
            // The silhouettes judge the frame (IoU per view, limbs outside a mask).
            flags.retain(|f| !matches!(f, Flag::FewInliers { .. }));
        }
        if w.evidence.observations.sets().is_empty() {
            flags.push(Flag::NoEvidence);
        }
        if let Some(FitFailure::NonFinite { initial_cost }) = &w.failure {
            flags.push(Flag::FitFailed {
                reason: format!("the cost was not finite (initial cost {initial_cost})"),
            });
        }
        if w.reinitialized {
            flags.push(Flag::Reinitialized);
        }
        flags.extend(sequence_flags.iter().cloned());
        let rays = w
            .evidence
            .observations
            .silhouettes
            .iter()
            .map(|s| s.rays().len())
            .collect();
        // Points on the skin show the segments they lie on.
        let stereo = matches!(
            w.evidence.source,
            PointSource::Stereo | PointSource::StereoSubject | PointSource::Scan
        );
        frames.push(FrameResult {
            name: names[i].clone(),
            joint_views: quality::joint_views(&posed, &w.evidence.observations, stereo),
            residual_rms: residual_rms(&posed, &w.evidence.observations),
            pose: w.pose,
            source: w.evidence.source,
            points: w.evidence.observations.point_count(),
            rays,
            tracking_iterations: w.iterations,
            tracking_agreement: w.tracking_agreement,
            agreement,
            reinitialized: w.reinitialized,
            flags,
        });
        progress(Progress::Step {
            stage: StageKind::Scoring,
            done: i + 1,
            frame: &names[i],
        });
    }
    timings.scoring_s += t.elapsed().as_secs_f64();
    timings.total_s = start_time.elapsed().as_secs_f64();
    let never: Vec<&str> = (0..model.segments().len())
        .filter(|&j| frames.iter().all(|f| f.joint_views[j] < OBSERVED_VIEWS))
        .map(|j| model.skeleton().joints()[j].name.as_str())
        .collect();
    let mut notes = Vec::new();
    if !never.is_empty() {
        notes.push(format!(
            "no two views saw {} in any frame: their positions are inferred (priors and neighbouring frames), not measured",
            never.join(", ")
        ));
    }
    Ok(Reconstruction {
        model: model.name.clone(),
        shape,
        frames,
        cameras,
        initialization: init_report,
        sequence_flags,
        notes,
        timings,
        global_iterations,
    })
}

/// A run after its initialization: the initialized frame `first` and the frames tracked
/// so far, the shape tracking uses, and the seconds of stereo inside the stage.
struct Started {
    first: usize,
    work: Vec<Option<Working>>,
    shape: Shape,
    init_report: InitReport,
    /// The pose the initialized frame's silhouettes were refined around, if they were.
    refined_around: Option<Pose>,
    seconds: f64,
}

/// Initialization: the first frame's pose and the shape, from clicks or automatically;
/// with several finalists facing different ways, each is tracked over a few frames and
/// the best kept (those frames come back tracked).
fn initialize(
    sequence: &dyn Sequence,
    model: &Model,
    options: &CaptureOptions,
    fixed_shape: Option<&Shape>,
    free_pose: Option<&[usize]>,
    timings: &mut Timings,
) -> Result<Started, PipelineError> {
    let names = sequence.frame_names();
    let n = names.len();
    let clicks = sequence.clicks(model)?;
    let first = match &clicks {
        Some((c, _)) => names.iter().position(|f| *f == c.frame).unwrap_or(0),
        None => 0,
    };
    let mut evidence = sequence
        .frame(first, None)
        .map_err(PipelineError::in_frame(&names[first]))?;
    timings.stereo_s += evidence.stereo_seconds;
    timings.silhouettes_s += evidence.silhouette_seconds;
    // The frame's own keypoints (a detector's) stay its observations; clicks from a
    // file are the initialization's only.
    let own_keypoints = evidence.observations.keypoints.is_some();
    if let Some((c, _)) = &clicks
        && !own_keypoints
    {
        evidence.observations.keypoints = Some(
            c.keypoints
                .clone()
                .with_lambda(options.evidence.lambdas.keypoints)?,
        );
    }
    let initialization = {
        let (views, masks) = sequence.views(first)?;
        let judge = Judge::new(
            views,
            masks,
            evidence.observations.points.as_ref(),
            options.trust.inlier_distance,
        )
        .with_keypoints(
            own_keypoints
                .then_some(evidence.observations.keypoints.as_ref())
                .flatten(),
        )
        .with_inside(evidence.observations.inside.as_ref());
        let frame = init::InitFrame {
            name: &names[first],
            observations: &evidence.observations,
            judge: &judge,
            seen_from: sequence.seen_from(evidence.source),
            clicks: clicks.as_ref().map(|(c, _)| c),
            shape: fixed_shape,
            extra_starts: Vec::new(),
        };
        // Initialization errors name their frame.
        match &options.init_source {
            InitSource::Given { pose, shape } => init::from_start(
                model,
                &frame,
                pose,
                fixed_shape.unwrap_or(shape),
                &options.init,
            ),
            _ => init::initialize(model, &frame, &options.init)?,
        }
    };
    // Clicks belong to their frame's initialization only: later fits use what the
    // images show.
    if !own_keypoints {
        evidence.observations.keypoints = None;
    }
    let init_report = InitReport {
        frame: names[first].clone(),
        clicks: clicks.as_ref().map(|(_, p)| p.clone()),
        hypotheses: initialization.hypotheses.clone(),
        score: initialization.best.score,
    };
    let order: Vec<(usize, usize)> = (first + 1..n)
        .map(|i| (i, i - 1))
        .chain((0..first).rev().map(|i| (i, i + 1)))
        .collect();
    // Contenders: finalists facing other ways that agree about as well with the first
    // frame; each is tracked over a few frames and the best over them kept.
    let contenders = if clicks.is_some() {
        vec![initialization.best.clone()]
    } else {
        contenders(model, &initialization, &options.init)
    };
    let probe = if contenders.len() > 1 {
        options.init.probe_frames.min(order.len())
    } else {
        0
    };
    // The best contender: its mean score over the probe, its frames, shape and the pose
    // its first frame's silhouettes were refined around.
    type Trial = (f64, Vec<Option<Working>>, Shape, Option<Pose>);
    let mut chosen: Option<Trial> = None;
    for candidate in contenders {
        let mut trial: Vec<Option<Working>> = (0..n).map(|_| None).collect();
        let mut start = Working {
            evidence: evidence.clone(),
            around: None,
            pose: candidate.pose.clone(),
            iterations: candidate.iterations,
            tracking_agreement: Some(candidate.agreement.clone()),
            reinitialized: false,
            recovered: Vec::new(),
            failure: None,
        };
        // Silhouettes that follow the model (image contours) need a model to follow:
        // the initialized frame gets them now, and a second fit.
        let posed = PosedModel::new(model, &start.pose, &candidate.shape);
        let refined = sequence.refined_silhouettes(
            first,
            &posed,
            start.evidence.observations.point_positions(),
        )?;
        let refined_around = refined.is_some().then(|| candidate.pose.clone());
        if let Some(rays) = refined {
            start.evidence.observations.silhouettes = rays;
            let (pose, fit) = fit_pose(
                model,
                &start.evidence.observations.sets(),
                &start.pose,
                &candidate.shape,
                free_pose,
                &options.track.fit,
            );
            start.pose = pose;
            start.iterations += fit.iterations();
        }
        trial[first] = Some(start);
        let track = Tracking {
            sequence,
            model,
            shape: &candidate.shape,
            options,
            free_pose,
            reinitialize: false,
        };
        track.frames(&order[..probe], &mut trial, timings, &mut |_, _| {})?;
        let scores: Vec<f64> = trial
            .iter()
            .flatten()
            .filter_map(|w| w.tracking_agreement.as_ref().map(Agreement::score))
            .collect();
        let mean = scores.iter().sum::<f64>() / scores.len().max(1) as f64;
        if chosen.as_ref().is_none_or(|c| mean > c.0) {
            chosen = Some((mean, trial, candidate.shape.clone(), refined_around));
        }
    }
    let (_, work, shape, refined_around) = chosen.expect("initialization has a best candidate");
    Ok(Started {
        first,
        work,
        shape,
        init_report,
        refined_around,
        seconds: evidence.stereo_seconds,
    })
}

/// The state of an interrupted run from its checkpoint: the tracked frames' evidence
/// is gathered again around the poses it was gathered around then.
fn restore(
    sequence: &dyn Sequence,
    model: &Model,
    checkpoint: &Checkpoint,
    names: &[String],
    timings: &mut Timings,
) -> Result<Started, PipelineError> {
    if let Some(why) = checkpoint.mismatch(model, names) {
        return Err(PipelineError::BadOption {
            option: "resume",
            message: format!("the checkpoint cannot continue this run: {why}"),
        });
    }
    let shape = checkpoint.shape();
    let first = checkpoint.first;
    let refined_around = checkpoint
        .initialization
        .refined_around
        .as_deref()
        .map(resume::pose_of);
    let mut seconds = 0.0;
    let mut work = Vec::with_capacity(names.len());
    for (i, state) in checkpoint.tracked.iter().enumerate() {
        let Some(state) = state else {
            work.push(None);
            continue;
        };
        let mut w = Working::restore(sequence, model, &shape, i, state)
            .map_err(PipelineError::in_frame(&names[i]))?;
        timings.stereo_s += w.evidence.stereo_seconds;
        timings.silhouettes_s += w.evidence.silhouette_seconds;
        seconds += w.evidence.stereo_seconds;
        if i == first
            && let Some(around) = &refined_around
        {
            let posed = PosedModel::new(model, around, &shape);
            if let Some(rays) = sequence.refined_silhouettes(
                i,
                &posed,
                w.evidence.observations.point_positions(),
            )? {
                w.evidence.observations.silhouettes = rays;
            }
        }
        work.push(Some(w));
    }
    Ok(Started {
        first,
        work,
        shape,
        init_report: checkpoint.init_report(),
        refined_around,
        seconds,
    })
}

/// The finalists worth tracking a few frames to choose between: the best, and those
/// within the contender margin of its score that face another way (45° or more from
/// every one already taken), at most three.
fn contenders(
    model: &Model,
    initialization: &Initialization,
    options: &InitOptions,
) -> Vec<init::Candidate> {
    let best = &initialization.best;
    let mut out = vec![best.clone()];
    let mut headings: Vec<nalgebra::Vector3<f64>> =
        init::heading(model, &PosedModel::new(model, &best.pose, &best.shape))
            .into_iter()
            .collect();
    for c in &initialization.candidates {
        if out.len() >= 3 || c.score < best.score * (1.0 - options.contender_margin) {
            continue;
        }
        let Some(h) = init::heading(model, &PosedModel::new(model, &c.pose, &c.shape)) else {
            continue;
        };
        if headings
            .iter()
            .all(|k| k.dot(&h) < std::f64::consts::FRAC_1_SQRT_2)
        {
            headings.push(h);
            out.push(c.clone());
        }
    }
    out
}

/// Frame-to-frame tracking of a sequence with one shape.
struct Tracking<'a> {
    sequence: &'a dyn Sequence,
    model: &'a Model,
    shape: &'a Shape,
    options: &'a CaptureOptions,
    free_pose: Option<&'a [usize]>,
    /// Initialize a frame again when its fit disagrees with its evidence.
    reinitialize: bool,
}

impl Tracking<'_> {
    /// Tracks each `(frame, from)` of `order` from the already tracked frame `from`
    /// (with a constant-velocity prediction from the frame before `from` when that one
    /// was tracked well); `done(frame, reinitialized)` after each.
    fn frames(
        &self,
        order: &[(usize, usize)],
        work: &mut [Option<Working>],
        timings: &mut Timings,
        done: &mut dyn FnMut(usize, &Working),
    ) -> Result<(), PipelineError> {
        let n = work.len();
        for &(i, from) in order {
            let previous = work[from]
                .as_ref()
                .map(|w| w.pose.clone())
                .expect("frames are tracked from a done neighbour");
            let before = if from > i {
                from + 1
            } else {
                from.wrapping_sub(1)
            };
            let before = work
                .get(before)
                .filter(|_| before < n)
                .and_then(|w| w.as_ref())
                .filter(|w| w.failure.is_none() && !w.reinitialized)
                .map(|w| w.pose.clone());
            let prediction = match (&before, self.options.track.constant_velocity) {
                (Some(b), true) => predict(self.model, b, &previous),
                _ => previous,
            };
            // The agreement tracking held at the frame it starts from: a frame that
            // agrees much worse has lost the body.
            let reference = work[from]
                .as_ref()
                .and_then(|w| w.tracking_agreement.clone());
            let frame = self
                .frame(i, &prediction, reference.as_ref(), timings)
                .map_err(PipelineError::in_frame(&self.sequence.frame_names()[i]))?;
            done(i, &frame);
            work[i] = Some(frame);
        }
        Ok(())
    }

    /// Tracks frame `i` from `prediction`; `reference` is the agreement score of the
    /// frame it comes from.
    fn frame(
        &self,
        i: usize,
        prediction: &Pose,
        reference: Option<&Agreement>,
        timings: &mut Timings,
    ) -> Result<Working, PipelineError> {
        let (sequence, model, shape, options, free_pose) = (
            self.sequence,
            self.model,
            self.shape,
            self.options,
            self.free_pose,
        );
        let predicted = PosedModel::new(model, prediction, shape);
        let evidence = sequence.frame(i, Some(&predicted))?;
        timings.stereo_s += evidence.stereo_seconds;
        timings.silhouettes_s += evidence.silhouette_seconds;
        let t = Instant::now();
        let sets = evidence.observations.sets();
        if sets.is_empty() {
            timings.tracking_s += t.elapsed().as_secs_f64();
            return Ok(Working {
                evidence,
                around: Some(prediction.clone()),
                pose: prediction.clone(),
                iterations: 0,
                tracking_agreement: None,
                reinitialized: false,
                recovered: Vec::new(),
                failure: None,
            });
        }
        let (mut pose, fit) = fit_pose(
            model,
            &sets,
            prediction,
            shape,
            free_pose,
            &options.track.fit,
        );
        let mut iterations = fit.iterations();
        let mut failure = fit.failure;
        let mut reinitialized = false;
        let (views, masks) = sequence.views(i)?;
        let judge = Judge::new(
            views,
            masks,
            evidence.observations.points.as_ref(),
            options.trust.inlier_distance,
        )
        .with_keypoints(evidence.observations.keypoints.as_ref())
        .with_inside(evidence.observations.inside.as_ref());
        let mut agreement = judge.agreement(&PosedModel::new(model, &pose, shape));
        let dropped =
            reference.is_some_and(|r| agreement.score() < options.init.lost_ratio * r.score());
        let lost = dropped || matches!(failure, Some(FitFailure::NonFinite { .. }));
        if lost && self.reinitialize {
            let frame = init::InitFrame {
                name: &sequence.frame_names()[i],
                observations: &evidence.observations,
                judge: &judge,
                seen_from: sequence.seen_from(evidence.source),
                clicks: None,
                shape: Some(shape),
                extra_starts: vec![pose.clone(), prediction.clone()],
            };
            // A frame no start fits keeps its tracked pose (and its flags).
            if let Ok(found) = init::initialize(model, &frame, &options.init)
                && found.best.score > agreement.score()
            {
                pose = found.best.pose;
                iterations += found.best.iterations;
                agreement = found.best.agreement;
                failure = None;
                reinitialized = true;
            }
        }
        let mut recovered = Vec::new();
        if !reinitialized && let Some(recovery) = &options.limb_recovery {
            let posed = PosedModel::new(model, &pose, shape);
            let which = recovery.limbs_to_search(
                model,
                &posed,
                &evidence.observations,
                &agreement,
                reference,
            );
            if !which.is_empty() {
                let (start, changed) =
                    init::recover_limbs(model, &judge, &sets, &pose, shape, &which, &options.init);
                if !changed.is_empty() {
                    let (refit, fit) =
                        fit_pose(model, &sets, &start, shape, free_pose, &options.track.fit);
                    iterations += fit.iterations();
                    let better = judge.agreement(&PosedModel::new(model, &refit, shape));
                    if better.score() > agreement.score() {
                        pose = refit;
                        agreement = better;
                        recovered = changed;
                    }
                }
            }
        }
        drop(judge);
        timings.tracking_s += t.elapsed().as_secs_f64();
        Ok(Working {
            evidence,
            around: Some(prediction.clone()),
            pose,
            iterations,
            tracking_agreement: Some(agreement),
            reinitialized,
            recovered,
            failure,
        })
    }
}

/// `ShapeOnBound` for every coefficient within 0.1 % of its bound.
fn shape_flags(model: &Model, shape: &Shape) -> Vec<Flag> {
    let layout = model.layout();
    shape
        .coefficients
        .iter()
        .zip(layout.shape_coefficients())
        .enumerate()
        .filter(|(_, (c, k))| **c <= k.lower * 1.001 || **c >= k.upper * 0.999)
        .map(|(k, (c, _))| Flag::ShapeOnBound {
            coefficient: layout.names()[layout.pose_len() + k].clone(),
            value: *c,
        })
        .collect()
}

/// Root-mean-square residual per observation type (see [`FrameResult::residual_rms`]).
fn residual_rms(posed: &PosedModel, observations: &FrameObservations) -> BTreeMap<String, f64> {
    let mut sums: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    for set in observations.sets() {
        let entry = sums.entry(set.kind().to_string()).or_insert((0.0, 0));
        for k in 0..set.len() {
            let v = set.value(posed, k);
            let r = match set.target() {
                Target::Residual => v,
                Target::AtMostZero => v.max(0.0),
                Target::Level => v - LEVEL,
                Target::AtMostLevel => (v - LEVEL).max(0.0),
            };
            entry.0 += r * r;
            entry.1 += 1;
        }
    }
    sums.into_iter()
        .map(|(k, (s, c))| (k, (s / c.max(1) as f64).sqrt()))
        .collect()
}
