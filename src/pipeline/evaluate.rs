//! Scoring a reconstruction against a capture's ground truth (`gt/`), which fitting
//! never reads:
//!
//! * silhouette IoU of the fitted model with the masks of every capture camera and of
//!   every held-out camera (`gt/holdout/`, a capture folder of its own);
//! * surface distance both ways: from each vertex of the true mesh (`gt/meshes/<frame>.ply`)
//!   to the fitted skin, and from each point of the fitted skin (vertices of its mesh
//!   on the outside of the body) to the true surface — a skin that is too big or has
//!   stretched limbs scores well on the first only;
//! * joint-centre error against `gt/joints.json`, through a joint map from the
//!   character's joints to the model's (`models/joint_maps.toml`, or a map of the
//!   user's).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::Point3;
use rand::SeedableRng;
use rayon::prelude::*;

use crate::capture::Capture;
use crate::contour::iou;
use crate::field::PosedModel;
use crate::mesh::{MeshOptions, TriMesh, distances_to_mesh, extract};
use crate::model::Model;
use crate::pipeline::quality::SCORING_VOXEL;
use crate::pose::{Pose, Shape};
use crate::primitive::LEVEL;
use crate::render::model_silhouettes;

/// The joint maps shipped with softcap (`models/joint_maps.toml`).
pub const JOINT_MAPS_TOML: &str = include_str!("../../models/joint_maps.toml");

/// Ground truth could not be read.
#[derive(Debug, thiserror::Error)]
pub enum EvaluateError {
    #[error("{path}: no ground truth here (expected gt/meshes/, gt/joints.json or gt/holdout/)")]
    NoGroundTruth { path: PathBuf },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    #[error(transparent)]
    Capture(#[from] crate::capture::CaptureError),
    #[error(transparent)]
    Io(#[from] crate::io::IoError),
}

/// A map from a character's joint names to a model's joints.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
pub struct JointMap {
    /// The model the map is for.
    pub model: String,
    /// Character joint name → model joint name.
    pub joints: BTreeMap<String, String>,
}

/// Reads joint maps: a TOML file of tables `[name] model = "…" joints = { … }`.
pub fn parse_joint_maps(
    text: &str,
    path: &Path,
) -> Result<BTreeMap<String, JointMap>, EvaluateError> {
    toml::from_str(text).map_err(|e| EvaluateError::Format {
        path: path.to_path_buf(),
        message: format!("not a joint-map file: {e}"),
    })
}

/// `gt/joints.json`.
#[derive(Debug, Clone, serde::Deserialize)]
struct JointsFile {
    joint_names: Vec<String>,
    frames: Vec<JointsFrame>,
}

#[derive(Debug, Clone, serde::Deserialize)]
struct JointsFrame {
    name: String,
    joints: BTreeMap<String, [f64; 3]>,
}

/// Mean and 90th percentile of a set of distances, millimetres.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct DistanceSummary {
    pub mean_mm: f64,
    pub p90_mm: f64,
    pub count: usize,
}

impl DistanceSummary {
    fn of(mut d: Vec<f64>) -> DistanceSummary {
        if d.is_empty() {
            return DistanceSummary::default();
        }
        d.sort_by(f64::total_cmp);
        DistanceSummary {
            mean_mm: d.iter().sum::<f64>() / d.len() as f64 * 1e3,
            p90_mm: d[((d.len() - 1) as f64 * 0.9).round() as usize] * 1e3,
            count: d.len(),
        }
    }
}

impl Evaluation {
    /// The surface distances both ways, as one line of text.
    pub fn surface_summary(&self) -> String {
        format!(
            "true surface -> fitted skin: mean {:.1} mm, p90 {:.1} mm; fitted skin -> true surface: mean {:.1} mm, p90 {:.1} mm",
            self.truth_to_skin.mean_mm,
            self.truth_to_skin.p90_mm,
            self.skin_to_truth.mean_mm,
            self.skin_to_truth.p90_mm
        )
    }
}

/// One frame's scores.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FrameScore {
    pub name: String,
    /// IoU per capture camera, then per held-out camera (names in [`Evaluation`]).
    pub iou: Vec<f64>,
    pub holdout_iou: Vec<f64>,
    pub truth_to_skin: DistanceSummary,
    pub skin_to_truth: DistanceSummary,
    /// Mean and largest joint-centre error, millimetres.
    pub joint_mean_mm: Option<f64>,
    pub joint_max_mm: Option<f64>,
}

/// Scores of a whole reconstruction.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Evaluation {
    pub cameras: Vec<String>,
    pub holdout_cameras: Vec<String>,
    pub frames: Vec<FrameScore>,
    /// Mean IoU per camera over the frames.
    pub iou: Vec<f64>,
    pub holdout_iou: Vec<f64>,
    /// Over every frame's distances pooled.
    pub truth_to_skin: DistanceSummary,
    pub skin_to_truth: DistanceSummary,
    pub joint_mean_mm: Option<f64>,
    pub joint_max_mm: Option<f64>,
    /// The joint map used, and how many joints it matched.
    pub joint_map: Option<String>,
    pub joints_matched: usize,
}

/// Scores `poses` (one per frame of `frames`, named as the capture's) and `shape` of
/// `model` against the ground truth under `capture`'s `gt/`. `maps` are the joint maps
/// to choose from (the first whose character joints all appear in `gt/joints.json`).
pub fn evaluate(
    capture: &Capture,
    model: &Model,
    frames: &[(String, Pose)],
    shape: &Shape,
    maps: &BTreeMap<String, JointMap>,
) -> Result<Evaluation, EvaluateError> {
    let gt = capture.root().join("gt");
    let holdout_dir = gt.join("holdout");
    let holdout = holdout_dir
        .join("intri.yml")
        .is_file()
        .then(|| Capture::open(&holdout_dir))
        .transpose()?;
    let joints_path = gt.join("joints.json");
    let joints: Option<JointsFile> = if joints_path.is_file() {
        let text = std::fs::read_to_string(&joints_path)
            .map_err(|e| crate::io::IoError::os(&joints_path, e))?;
        Some(
            serde_json::from_str(&text).map_err(|e| EvaluateError::Format {
                path: joints_path.clone(),
                message: format!("not a ground-truth joints file: {e}"),
            })?,
        )
    } else {
        None
    };
    if holdout.is_none() && joints.is_none() && !gt.join("meshes").is_dir() && !capture.has_masks()
    {
        return Err(EvaluateError::NoGroundTruth {
            path: capture.root().to_path_buf(),
        });
    }
    // The joint map: character joint index pairs (truth name, model joint).
    let (map_name, pairs): (Option<String>, Vec<(String, usize)>) = match &joints {
        Some(j) => choose_map(model, &j.joint_names, maps),
        None => (None, Vec::new()),
    };
    let by_frame: BTreeMap<&str, &JointsFrame> = joints
        .as_ref()
        .map(|j| j.frames.iter().map(|f| (f.name.as_str(), f)).collect())
        .unwrap_or_default();
    let mut scores = Vec::with_capacity(frames.len());
    let (mut all_t2s, mut all_s2t, mut all_joints) = (Vec::new(), Vec::new(), Vec::new());
    for (name, pose) in frames {
        let posed = PosedModel::new(model, pose, shape);
        let iou = view_ious(&posed, capture, name)?;
        let holdout_iou = match &holdout {
            Some(h) => view_ious(&posed, h, name)?,
            None => Vec::new(),
        };
        let mesh_path = gt.join("meshes").join(format!("{name}.ply"));
        let (t2s, s2t) = if mesh_path.is_file() {
            let truth = crate::io::ply::read_mesh(&mesh_path)?;
            surface_distances(&posed, &truth)
        } else {
            (Vec::new(), Vec::new())
        };
        let errors: Vec<f64> = by_frame
            .get(name.as_str())
            .map(|f| {
                pairs
                    .iter()
                    .filter_map(|(truth, j)| {
                        let p = f.joints.get(truth)?;
                        Some((posed.joint_position(*j) - Point3::from(*p)).norm() * 1e3)
                    })
                    .collect()
            })
            .unwrap_or_default();
        scores.push(FrameScore {
            name: name.clone(),
            iou,
            holdout_iou,
            truth_to_skin: DistanceSummary::of(t2s.clone()),
            skin_to_truth: DistanceSummary::of(s2t.clone()),
            joint_mean_mm: (!errors.is_empty())
                .then(|| errors.iter().sum::<f64>() / errors.len() as f64),
            joint_max_mm: errors.iter().copied().reduce(f64::max),
        });
        all_t2s.extend(t2s);
        all_s2t.extend(s2t);
        all_joints.extend(errors);
    }
    let mean_per_view = |get: &dyn Fn(&FrameScore) -> &Vec<f64>| -> Vec<f64> {
        let n = scores.first().map_or(0, |s| get(s).len());
        (0..n)
            .map(|k| scores.iter().map(|s| get(s)[k]).sum::<f64>() / scores.len() as f64)
            .collect()
    };
    Ok(Evaluation {
        cameras: capture.calibration().names(),
        holdout_cameras: holdout
            .as_ref()
            .map(|h| h.calibration().names())
            .unwrap_or_default(),
        iou: mean_per_view(&|s| &s.iou),
        holdout_iou: mean_per_view(&|s| &s.holdout_iou),
        truth_to_skin: DistanceSummary::of(all_t2s),
        skin_to_truth: DistanceSummary::of(all_s2t),
        joint_mean_mm: (!all_joints.is_empty())
            .then(|| all_joints.iter().sum::<f64>() / all_joints.len() as f64),
        joint_max_mm: all_joints.iter().copied().reduce(f64::max),
        joint_map: map_name,
        joints_matched: pairs.len(),
        frames: scores,
    })
}

/// The first map (in name order) for `model` whose character joints all appear in
/// `names`, as (truth name, model joint index) pairs.
fn choose_map(
    model: &Model,
    names: &[String],
    maps: &BTreeMap<String, JointMap>,
) -> (Option<String>, Vec<(String, usize)>) {
    for (map_name, map) in maps {
        if map.model != model.name || !map.joints.keys().all(|k| names.contains(k)) {
            continue;
        }
        let pairs: Vec<(String, usize)> = map
            .joints
            .iter()
            .filter_map(|(truth, joint)| {
                Some((truth.clone(), model.skeleton().joint_index(joint)?))
            })
            .collect();
        return (Some(map_name.clone()), pairs);
    }
    (None, Vec::new())
}

/// IoU of `posed` with each of `capture`'s masks of frame `name` (empty when the capture
/// has no masks).
fn view_ious(posed: &PosedModel, capture: &Capture, name: &str) -> Result<Vec<f64>, EvaluateError> {
    let Some(masks) = capture.load_masks(name)? else {
        return Ok(Vec::new());
    };
    let calib = capture.calibration();
    let views: Vec<_> = calib
        .cameras()
        .zip(&masks)
        .map(|(c, m)| (c, m.width(), m.height()))
        .collect();
    Ok(masks
        .iter()
        .zip(model_silhouettes(posed, &views, SCORING_VOXEL))
        .map(|(m, s)| iou(m, &s))
        .collect())
}

/// The fitted skin as a mesh (5 mm grid) without the parts of each segment's piece that
/// lie inside another segment (only triangles with a vertex on the outside of the
/// body), and the vertices on the outside.
pub fn outer_skin(posed: &PosedModel) -> (TriMesh, Vec<Point3<f64>>) {
    let mesh = extract(posed, &MeshOptions { voxel: 0.005 });
    let outside: Vec<bool> = mesh
        .vertices
        .par_iter()
        .map(|v| posed.field(v).value <= LEVEL + 1e-3)
        .collect();
    let vertices: Vec<Point3<f64>> = mesh
        .vertices
        .iter()
        .zip(&outside)
        .filter(|(_, o)| **o)
        .map(|(v, _)| *v)
        .collect();
    let triangles = mesh
        .triangles
        .iter()
        .filter(|t| t.iter().any(|&i| outside[i as usize]))
        .copied()
        .collect();
    (
        TriMesh {
            vertices: mesh.vertices,
            triangles,
            labels: None,
        },
        vertices,
    )
}

/// How many points of the true surface [`surface_distances`] measures from.
pub const TRUTH_SAMPLES: usize = 6000;

/// Distances (m) from the true surface to the fitted skin, and from the fitted skin's
/// outer vertices to the true surface. The true surface is measured at
/// [`TRUTH_SAMPLES`] points spread uniformly over its area (seeded, so repeatable), not
/// at its vertices: a character's mesh is tessellated unevenly (CesiumMan's head holds
/// 58 % of its vertices on a small part of its area), and a mean over vertices weighs
/// the densely meshed parts many times over. The skin's vertices come from a regular
/// 5 mm grid and are evenly spread already.
pub fn surface_distances(posed: &PosedModel, truth: &TriMesh) -> (Vec<f64>, Vec<f64>) {
    let (skin, outer) = outer_skin(posed);
    let truth_to_skin = distances_to_mesh(&truth_samples(truth), &skin);
    let skin_to_truth = distances_to_mesh(&outer, truth);
    (truth_to_skin, skin_to_truth)
}

/// The points of the true surface that [`surface_distances`] measures from, in the
/// order of its first result.
pub fn truth_samples(truth: &TriMesh) -> Vec<Point3<f64>> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(TRUTH_SEED);
    crate::mesh::sample_triangles(truth, TRUTH_SAMPLES, &mut rng)
}

/// Seed of the true surface's sample points.
const TRUTH_SEED: u64 = 0x7e57;
