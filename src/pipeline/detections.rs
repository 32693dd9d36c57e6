//! A 2-D pose detector's keypoints (OpenPose's files, [`crate::io::openpose`]) as
//! evidence of the subject: which person of each view is the subject, which of its
//! keypoints are which model joints, and the detector's left/right swaps undone.
//!
//! * **Keypoint maps** ([`KeypointMap`], `models/keypoint_maps.toml`): a detector layout
//!   (BODY_25, BODY_25B, or the user's) names its keypoints in file order and maps those
//!   that sit on a joint to the model's joints.
//! * **The subject** ([`Detections::load`]): a view may hold several people (a
//!   bystander, a passer-by). In the first frame where two views see someone, every
//!   pair of people in two views is triangulated and kept when its keypoints meet in 3-D;
//!   the hypothesis the most *other* views agree with (a person of theirs within a few
//!   percent of the image height of its projection) is the subject — the person the
//!   views agree on. In every later frame each view's subject is the person nearest to
//!   the projection of the previous frame's triangulated subject, so it is kept across
//!   frames; a view with nobody near it has no subject in that frame, and a frame where
//!   fewer than two views keep it is chosen afresh, as the first was.
//! * **Left/right swaps**: detectors confuse a person's left and right (seen from behind,
//!   or where the legs cross). Each mirror pair of keypoints (`LKnee`/`RKnee`) of a view
//!   is assigned the way that lies nearer to a reference — the triangulated subject's
//!   projection while choosing the subject, the predicted model's joints while fitting
//!   ([`Detections::keypoints`]).
//!
//! The observations are [`Keypoints`]: each kept keypoint's reprojection residual,
//! weighted by the detector's confidence, in the same solver and Eq. 6 normalisation as
//! the other types.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Point2, Point3};

use super::init::Clicks;
use crate::camera::{Camera, closest_point_to_rays};
use crate::capture::{Capture, KeypointFiles};
use crate::field::PosedModel;
use crate::io::IoError;
use crate::io::openpose::{Detected, Person, read_openpose};
use crate::model::Model;
use crate::observation::{JointTarget, Keypoint, Keypoints, ObservationError};

/// The keypoint maps shipped with softcap (`models/keypoint_maps.toml`).
pub const KEYPOINT_MAPS_TOML: &str = include_str!("../../models/keypoint_maps.toml");

/// Keypoints could not be read or do not fit the capture; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum DetectionError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error(transparent)]
    Observation(#[from] ObservationError),
    #[error(transparent)]
    Capture(#[from] crate::capture::CaptureError),
    /// A keypoint-map file is not what it should be.
    #[error("{path}: {message}")]
    Map { path: PathBuf, message: String },
    /// No map for this layout and model.
    #[error("{path}: no keypoint map `{layout}` for model `{model}` (maps here: {known})")]
    NoMap {
        path: PathBuf,
        layout: String,
        model: String,
        known: String,
    },
    /// The layout was not stated and the keypoints do not tell it.
    #[error(
        "{path}: the keypoint layout is not stated and the keypoints do not tell it; state it in capture.json, e.g. {{\"keypoints\": {{\"layout\": \"body_25b\"}}}} (layouts known: {known})"
    )]
    UnknownLayout { path: PathBuf, known: String },
}

/// A detector layout mapped onto a model's joints.
#[derive(Debug, Clone, PartialEq)]
pub struct KeypointMap {
    /// The layout's name (`body_25b`).
    pub layout: String,
    /// The detector's keypoint names, in file order.
    pub keypoints: Vec<String>,
    /// (keypoint index, model joint index) of every mapped keypoint.
    pub joints: Vec<(usize, usize)>,
    /// Keypoint index pairs that mirror each other.
    pub mirror: Vec<(usize, usize)>,
}

#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct MapTable {
    model: String,
    keypoints: Vec<String>,
    joints: BTreeMap<String, String>,
    mirror: Option<Vec<[String; 2]>>,
}

/// The mirror image of a keypoint name (`LHip` ↔ `RHip`, `l_knee` ↔ `r_knee`,
/// `left_eye` ↔ `right_eye`), if it has one.
fn mirrored(name: &str) -> Option<String> {
    for (a, b) in [
        ("left_", "right_"),
        ("Left", "Right"),
        ("l_", "r_"),
        ("L", "R"),
    ] {
        if let Some(rest) = name.strip_prefix(a) {
            return Some(format!("{b}{rest}"));
        }
        if let Some(rest) = name.strip_prefix(b) {
            return Some(format!("{a}{rest}"));
        }
    }
    None
}

impl KeypointMap {
    /// The map `layout` for `model` from the text of a keypoint-map file (see
    /// `models/keypoint_maps.toml`); `path` names it in errors.
    pub fn parse(
        text: &str,
        path: &Path,
        layout: &str,
        model: &Model,
    ) -> Result<KeypointMap, DetectionError> {
        let all = parse_tables(text, path)?;
        let Some(table) = all
            .get(layout)
            .filter(|t| t.model == model.name)
            .or_else(|| (all.len() == 1).then(|| all.values().next()).flatten())
            .filter(|t| t.model == model.name)
        else {
            return Err(DetectionError::NoMap {
                path: path.to_path_buf(),
                layout: layout.into(),
                model: model.name.clone(),
                known: known_maps(&all),
            });
        };
        let name = if all.contains_key(layout) {
            layout.to_string()
        } else {
            all.keys().next().cloned().unwrap_or_default()
        };
        build_map(&name, table, path, model)
    }

    /// The layouts of a map file that are for `model`.
    pub fn layouts(text: &str, path: &Path, model: &Model) -> Result<Vec<String>, DetectionError> {
        Ok(parse_tables(text, path)?
            .into_iter()
            .filter(|(_, t)| t.model == model.name)
            .map(|(k, _)| k)
            .collect())
    }

    /// The built-in map `layout` for `model`.
    pub fn builtin(layout: &str, model: &Model) -> Result<KeypointMap, DetectionError> {
        KeypointMap::parse(
            KEYPOINT_MAPS_TOML,
            Path::new("models/keypoint_maps.toml"),
            layout,
            model,
        )
    }

    /// The model joint of keypoint `k`, if mapped.
    fn joint_of(&self, k: usize) -> Option<usize> {
        self.joints.iter().find(|(i, _)| *i == k).map(|(_, j)| *j)
    }
}

fn parse_tables(text: &str, path: &Path) -> Result<BTreeMap<String, MapTable>, DetectionError> {
    toml::from_str(text).map_err(|e| DetectionError::Map {
        path: path.to_path_buf(),
        message: format!(
            "not a keypoint-map file: {e} (expected tables [layout] with model, keypoints and joints)"
        ),
    })
}

fn known_maps(all: &BTreeMap<String, MapTable>) -> String {
    let v: Vec<String> = all
        .iter()
        .map(|(k, t)| format!("{k} for {}", t.model))
        .collect();
    if v.is_empty() {
        "none".into()
    } else {
        v.join(", ")
    }
}

fn build_map(
    layout: &str,
    table: &MapTable,
    path: &Path,
    model: &Model,
) -> Result<KeypointMap, DetectionError> {
    let err = |message: String| DetectionError::Map {
        path: path.to_path_buf(),
        message: format!("[{layout}] {message}"),
    };
    let index = |name: &str| table.keypoints.iter().position(|k| k == name);
    if table.keypoints.is_empty() || table.keypoints.len() > 1000 {
        return Err(err(format!(
            "{} keypoints: a layout lists 1 to 1000",
            table.keypoints.len()
        )));
    }
    for (i, k) in table.keypoints.iter().enumerate() {
        if table.keypoints[..i].contains(k) {
            return Err(err(format!("keypoint `{k}` is listed twice")));
        }
    }
    let skeleton = model.skeleton();
    let mut joints = Vec::new();
    for (keypoint, joint) in &table.joints {
        let Some(k) = index(keypoint) else {
            return Err(err(format!(
                "joints: `{keypoint}` is not a keypoint of the layout (keypoints: {})",
                table.keypoints.join(", ")
            )));
        };
        let Some(j) = skeleton.joint_index(joint) else {
            return Err(err(format!(
                "joints: `{keypoint}` = `{joint}`: model `{}` has no joint `{joint}` (joints: {})",
                model.name,
                skeleton
                    .joints()
                    .iter()
                    .map(|j| j.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        };
        if let Some((other, _)) = joints.iter().find(|(_, jj)| *jj == j) {
            return Err(err(format!(
                "joints: `{keypoint}` and `{}` both map to `{joint}`",
                table.keypoints[*other]
            )));
        }
        joints.push((k, j));
    }
    if joints.is_empty() {
        return Err(err("joints: maps no keypoint to a joint".into()));
    }
    let mirror = match &table.mirror {
        Some(pairs) => pairs
            .iter()
            .map(|[a, b]| match (index(a), index(b)) {
                (Some(i), Some(j)) if i != j => Ok((i, j)),
                _ => Err(err(format!(
                    "mirror: [`{a}`, `{b}`] are not two keypoints of the layout"
                ))),
            })
            .collect::<Result<Vec<_>, _>>()?,
        None => table
            .keypoints
            .iter()
            .enumerate()
            .filter_map(|(i, k)| {
                let j = index(&mirrored(k)?)?;
                (i < j).then_some((i, j))
            })
            .collect(),
    };
    Ok(KeypointMap {
        layout: layout.to_string(),
        keypoints: table.keypoints.clone(),
        joints,
        mirror,
    })
}

/// Tunables of [`Detections`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DetectionOptions {
    /// Keypoints below this confidence are not used. Default 0.3 (Pose2Sim's
    /// triangulation uses the same).
    pub min_confidence: f64,
    /// A view's person is the subject when the median distance of its keypoints to the
    /// subject's projection is below this fraction of the image height. Default 0.05
    /// (96 px at 1920).
    pub agree: f64,
    /// The same for frame-to-frame tracking of the subject (the body moves between
    /// frames). Default 0.1.
    pub follow: f64,
}

impl Default for DetectionOptions {
    fn default() -> Self {
        DetectionOptions {
            min_confidence: 0.3,
            agree: 0.05,
            follow: 0.1,
        }
    }
}

/// (views agreeing, −mean error) of a subject hypothesis.
type Rank = (usize, f64);

/// The subject's keypoints in every frame and view of a capture.
#[derive(Debug, Clone)]
pub struct Detections {
    map: KeypointMap,
    cameras: Vec<Camera>,
    heights: Vec<f64>,
    /// [frame][view]: the subject as the detector saw it (swaps undone against the
    /// triangulated subject), `None` where it was not seen.
    subject: Vec<Vec<Option<Person>>>,
    /// [frame]: the subject triangulated, per keypoint.
    skeleton: Vec<Vec<Option<Point3<f64>>>>,
    /// People per frame and view, for the report.
    people: Vec<Vec<usize>>,
    options: DetectionOptions,
    source: PathBuf,
}

impl Detections {
    /// Reads every view's files (`views`, in calibration order with `cameras` and their
    /// image `heights`) and finds the subject; `source` names the keypoint folder.
    pub fn load(
        source: &Path,
        map: KeypointMap,
        cameras: Vec<Camera>,
        heights: Vec<f64>,
        views: &[Option<KeypointFiles>],
        options: DetectionOptions,
    ) -> Result<Detections, DetectionError> {
        let frames = views
            .iter()
            .flatten()
            .map(|v| v.files.len())
            .max()
            .unwrap_or(0);
        let count = map.keypoints.len();
        let mut raw: Vec<Vec<Vec<Person>>> = vec![vec![Vec::new(); cameras.len()]; frames];
        for (v, view) in views.iter().enumerate() {
            let Some(view) = view else { continue };
            for (f, file) in view.files.iter().enumerate() {
                if let Some(file) = file {
                    raw[f][v] = read_openpose(file, Some(count))?;
                }
            }
        }
        Ok(Detections::from_people(
            source, map, cameras, heights, raw, options,
        ))
    }

    /// The same from people already read: `raw[frame][view]` are the people of each
    /// view's file (empty where there is none).
    pub fn from_people(
        source: &Path,
        map: KeypointMap,
        cameras: Vec<Camera>,
        heights: Vec<f64>,
        raw: Vec<Vec<Vec<Person>>>,
        options: DetectionOptions,
    ) -> Detections {
        let frames = raw.len();
        let mut out = Detections {
            map,
            cameras,
            heights,
            subject: Vec::with_capacity(frames),
            skeleton: Vec::with_capacity(frames),
            people: raw
                .iter()
                .map(|f| f.iter().map(Vec::len).collect())
                .collect(),
            options,
            source: source.to_path_buf(),
        };
        let mut previous: Option<Vec<Option<Point3<f64>>>> = None;
        for people in &raw {
            // Followed from the previous frame; found afresh when that finds it in fewer
            // than two views (the first frame, or after the subject was lost).
            let chosen = previous
                .as_ref()
                .map(|skeleton| out.follow(people, skeleton))
                .filter(|c| c.iter().flatten().count() >= 2)
                .or_else(|| out.first_subject(people));
            let mut chosen = chosen.unwrap_or_else(|| vec![None; out.cameras.len()]);
            // A view that lost it looks again, near this frame's triangulation.
            if chosen.iter().any(Option::is_none) {
                let skeleton = out.triangulate(&chosen);
                if skeleton.iter().flatten().count() >= 4 {
                    for (v, slot) in chosen.iter_mut().enumerate() {
                        if slot.is_none() {
                            *slot = out.nearest(v, &people[v], &skeleton, out.options.agree);
                        }
                    }
                }
            }
            let skeleton = out.triangulate(&chosen);
            let seen = skeleton.iter().flatten().count();
            if seen >= 4 {
                previous = Some(skeleton.clone());
            }
            out.subject.push(chosen);
            out.skeleton.push(skeleton);
        }
        out
    }

    /// The keypoints of `capture` (`None` when it has none), for `model`: the map is the
    /// capture's own (`capture.json`'s `keypoints.map`) or the built-in one of the stated
    /// layout; a layout not stated is told from the keypoints (BODY_25 or BODY_25B).
    pub fn from_capture(
        capture: &Capture,
        model: &Model,
        options: DetectionOptions,
        note: &mut dyn FnMut(String),
    ) -> Result<Option<Detections>, DetectionError> {
        let Some(source) = capture.keypoints() else {
            return Ok(None);
        };
        let (text, path) = match &source.map {
            Some(p) => (
                std::fs::read_to_string(p).map_err(|e| IoError::os(p, e))?,
                p.clone(),
            ),
            None => (
                KEYPOINT_MAPS_TOML.to_string(),
                PathBuf::from("models/keypoint_maps.toml"),
            ),
        };
        let layouts = KeypointMap::layouts(&text, &path, model)?;
        let layout = match (&source.layout, layouts.len()) {
            (Some(l), _) => l.clone(),
            (None, 1) if source.map.is_some() => layouts[0].clone(),
            (None, _) => {
                // Told from the first files that hold people.
                let mut people = Vec::new();
                for view in source.views.iter().flatten() {
                    for file in view.files.iter().flatten().take(5) {
                        people.extend(read_openpose(file, None)?);
                    }
                }
                let guessed = guess_layout(&people)
                    .filter(|g| layouts.iter().any(|l| l == g))
                    .ok_or_else(|| DetectionError::UnknownLayout {
                        path: source.folder.clone(),
                        known: layouts.join(", "),
                    })?;
                note(format!(
                    "keypoints: layout {guessed} told from the keypoints of {} (state it in capture.json to be sure)",
                    source.folder.display()
                ));
                guessed.to_string()
            }
        };
        let map = KeypointMap::parse(&text, &path, &layout, model)?;
        let first = capture
            .frames()
            .first()
            .map(String::as_str)
            .unwrap_or_default();
        let heights = capture
            .image_sizes(first)?
            .iter()
            .map(|s| s.1 as f64)
            .collect();
        let cameras = capture.calibration().cameras().cloned().collect();
        let detections = Detections::load(
            &source.folder,
            map,
            cameras,
            heights,
            &source.views,
            options,
        )?;
        Ok(Some(detections))
    }

    /// The keypoint folder.
    pub fn source(&self) -> &Path {
        &self.source
    }

    /// The map in use.
    pub fn map(&self) -> &KeypointMap {
        &self.map
    }

    /// Frames read.
    pub fn len(&self) -> usize {
        self.subject.len()
    }

    pub fn is_empty(&self) -> bool {
        self.subject.is_empty()
    }

    /// How many people the detector found in each view of `frame`.
    pub fn people(&self, frame: usize) -> &[usize] {
        self.people.get(frame).map_or(&[], Vec::as_slice)
    }

    /// The subject as seen in `view` of `frame` (swaps undone against the triangulated
    /// subject), `None` where it was not seen.
    pub fn subject(&self, frame: usize, view: usize) -> Option<&Person> {
        self.subject.get(frame)?.get(view)?.as_ref()
    }

    /// The subject's keypoints triangulated in `frame` (detector order).
    pub fn triangulated(&self, frame: usize) -> &[Option<Point3<f64>>] {
        self.skeleton.get(frame).map_or(&[], Vec::as_slice)
    }

    fn confident(&self, d: &Option<Detected>) -> Option<Point2<f64>> {
        d.filter(|d| d.confidence >= self.options.min_confidence)
            .map(|d| d.pixel)
    }

    /// Per keypoint, the point nearest the lines of sight of the views that see it
    /// confidently; `None` with fewer than two views or behind a camera.
    fn triangulate(&self, chosen: &[Option<Person>]) -> Vec<Option<Point3<f64>>> {
        (0..self.map.keypoints.len())
            .map(|k| {
                let seen: Vec<(usize, Point2<f64>)> = chosen
                    .iter()
                    .enumerate()
                    .filter_map(|(v, p)| Some((v, self.confident(p.as_ref()?.get(k)?)?)))
                    .collect();
                triangulate_point(&self.cameras, &seen)
            })
            .collect()
    }

    /// Median pixel distance of `person`'s confident keypoints to `skeleton` projected
    /// into `view`, over at least 3 keypoints.
    fn distance(
        &self,
        view: usize,
        person: &Person,
        skeleton: &[Option<Point3<f64>>],
    ) -> Option<f64> {
        let camera = &self.cameras[view];
        let mut d: Vec<f64> = person
            .iter()
            .zip(skeleton)
            .filter_map(|(det, x)| {
                let px = self.confident(det)?;
                let q = camera.project(x.as_ref()?)?;
                Some((q - px).norm())
            })
            .collect();
        if d.len() < 3 {
            return None;
        }
        d.sort_by(f64::total_cmp);
        Some(d[d.len() / 2])
    }

    /// `person` with its mirror pairs assigned the way nearer to `reference` (pixels per
    /// keypoint).
    fn unswapped(&self, person: &Person, reference: &[Option<Point2<f64>>]) -> Person {
        unswap(person, reference, &self.map.mirror)
    }

    fn projected(&self, view: usize, skeleton: &[Option<Point3<f64>>]) -> Vec<Option<Point2<f64>>> {
        skeleton
            .iter()
            .map(|x| self.cameras[view].project(x.as_ref()?))
            .collect()
    }

    /// Each view's person nearest to `skeleton` (within the follow tolerance).
    fn follow(
        &self,
        people: &[Vec<Person>],
        skeleton: &[Option<Point3<f64>>],
    ) -> Vec<Option<Person>> {
        (0..self.cameras.len())
            .map(|v| self.nearest(v, &people[v], skeleton, self.options.follow))
            .collect()
    }

    /// The person of view `v` nearest to `skeleton`'s projection, within `tolerance`
    /// of the image height, its mirror pairs assigned the nearer way.
    fn nearest(
        &self,
        v: usize,
        people: &[Person],
        skeleton: &[Option<Point3<f64>>],
        tolerance: f64,
    ) -> Option<Person> {
        let reference = self.projected(v, skeleton);
        let limit = tolerance * self.heights[v];
        people
            .iter()
            .map(|p| self.unswapped(p, &reference))
            .filter_map(|p| Some((self.distance(v, &p, skeleton)?, p)))
            .filter(|(d, _)| *d < limit)
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, p)| p)
    }

    /// The subject of a frame without a previous one: the pair of people in two views
    /// (either as detected or mirrored) whose triangulation the most other views agree
    /// with.
    fn first_subject(&self, people: &[Vec<Person>]) -> Option<Vec<Option<Person>>> {
        let n = self.cameras.len();
        // (views agreeing, −median error) of the best hypothesis.
        let mut best: Option<(Rank, Vec<Option<Person>>)> = None;
        for a in 0..n {
            for b in a + 1..n {
                for p in &people[a] {
                    for q in &people[b] {
                        let mirror_q = unswap_all(q, &self.map.mirror);
                        for q in [q.clone(), mirror_q] {
                            let mut chosen = vec![None; n];
                            chosen[a] = Some(p.clone());
                            chosen[b] = Some(q.clone());
                            let skeleton = self.triangulate(&chosen);
                            if skeleton.iter().flatten().count() < 5 {
                                continue;
                            }
                            let (Some(ea), Some(eb)) = (
                                self.distance(a, p, &skeleton),
                                self.distance(b, &q, &skeleton),
                            ) else {
                                continue;
                            };
                            if ea > self.options.agree * self.heights[a]
                                || eb > self.options.agree * self.heights[b]
                            {
                                continue;
                            }
                            let mut agreeing = 2;
                            let mut error = ea + eb;
                            for (c, others) in people.iter().enumerate() {
                                if c == a || c == b {
                                    continue;
                                }
                                let reference = self.projected(c, &skeleton);
                                let found = others
                                    .iter()
                                    .map(|o| self.unswapped(o, &reference))
                                    .filter_map(|o| Some((self.distance(c, &o, &skeleton)?, o)))
                                    .filter(|(d, _)| *d < self.options.agree * self.heights[c])
                                    .min_by(|x, y| x.0.total_cmp(&y.0));
                                if let Some((d, o)) = found {
                                    agreeing += 1;
                                    error += d;
                                    chosen[c] = Some(o);
                                }
                            }
                            let rank = (agreeing, -error / agreeing as f64);
                            if best.as_ref().is_none_or(|(r, _)| {
                                rank.0 > r.0 || (rank.0 == r.0 && rank.1 > r.1)
                            }) {
                                best = Some((rank, chosen));
                            }
                        }
                    }
                }
            }
        }
        let (_, chosen) = best?;
        // Each view's labels made consistent with the triangulation of the others (a
        // seed view's swap is outvoted by them).
        Some(
            (0..n)
                .map(|v| {
                    let p = chosen[v].as_ref()?;
                    let mut others = chosen.clone();
                    others[v] = None;
                    let skeleton = self.triangulate(&others);
                    if skeleton.iter().flatten().count() < 5 {
                        return Some(p.clone());
                    }
                    Some(self.unswapped(p, &self.projected(v, &skeleton)))
                })
                .collect(),
        )
    }

    /// The keypoint observations of `frame`: each mapped, confident keypoint of the
    /// subject in every view, weighted by its confidence, with mirror pairs assigned
    /// the way nearer to `predicted` (the model where the body is expected) when given.
    /// `None` when no view sees the subject.
    pub fn keypoints(
        &self,
        frame: usize,
        predicted: Option<&PosedModel>,
        model: &Model,
    ) -> Result<Option<Keypoints>, DetectionError> {
        let Some(views) = self.subject.get(frame) else {
            return Ok(None);
        };
        let mut keypoints = Vec::new();
        for (v, person) in views.iter().enumerate() {
            let Some(person) = person else { continue };
            let person = match predicted {
                Some(posed) => {
                    let reference: Vec<Option<Point2<f64>>> = (0..self.map.keypoints.len())
                        .map(|k| {
                            let j = self.map.joint_of(k)?;
                            self.cameras[v].project(&posed.joint_position(j))
                        })
                        .collect();
                    self.unswapped(person, &reference)
                }
                None => person.clone(),
            };
            for &(k, joint) in &self.map.joints {
                let Some(d) = person[k].filter(|d| d.confidence >= self.options.min_confidence)
                else {
                    continue;
                };
                keypoints.push(Keypoint {
                    camera: v,
                    joint,
                    pixel: d.pixel,
                    weight: d.confidence,
                });
            }
        }
        if keypoints.is_empty() {
            return Ok(None);
        }
        Ok(Some(Keypoints::new(
            self.cameras.clone(),
            keypoints,
            model,
            &self.source.display().to_string(),
        )?))
    }

    /// The frame among the first `frames` best suited to start from: the most mapped
    /// joints triangulated from three or more views, then the smallest reprojection
    /// error; ties go to the earlier frame.
    pub fn best_frame(&self, frames: usize) -> Option<usize> {
        let mut best: Option<(usize, f64, usize)> = None;
        for f in 0..self.len().min(frames) {
            let (joints, rms) = self.joint_support(f);
            if joints == 0 {
                continue;
            }
            if best.is_none_or(|(j, r, _)| joints > j || (joints == j && rms < r)) {
                best = Some((joints, rms, f));
            }
        }
        best.map(|b| b.2)
    }

    /// (mapped joints seen by ≥ 3 views within the agreement tolerance, RMS pixels).
    fn joint_support(&self, frame: usize) -> (usize, f64) {
        let skeleton = &self.skeleton[frame];
        let (mut joints, mut sq, mut n) = (0, 0.0, 0usize);
        for &(k, _) in &self.map.joints {
            let Some(x) = skeleton[k] else { continue };
            let mut views = 0;
            for (v, person) in self.subject[frame].iter().enumerate() {
                let Some(px) = person.as_ref().and_then(|p| self.confident(&p[k])) else {
                    continue;
                };
                let Some(q) = self.cameras[v].project(&x) else {
                    continue;
                };
                let e = (q - px).norm();
                if e < self.options.agree * self.heights[v] {
                    views += 1;
                    sq += e * e;
                    n += 1;
                }
            }
            if views >= 3 {
                joints += 1;
            }
        }
        (joints, (sq / n.max(1) as f64).sqrt())
    }

    /// The subject's mapped joints in `frame` as initialization clicks: each triangulated
    /// from the views that see it within the agreement tolerance, with its keypoints as
    /// observations. `None` when fewer than four joints are seen by two views.
    pub fn clicks(
        &self,
        frame: usize,
        frame_name: &str,
        model: &Model,
    ) -> Result<Option<Clicks>, DetectionError> {
        let Some(views) = self.subject.get(frame) else {
            return Ok(None);
        };
        let mut targets = Vec::new();
        let mut keypoints = Vec::new();
        let (mut sq, mut n) = (0.0, 0usize);
        for &(k, joint) in &self.map.joints {
            let seen: Vec<(usize, Point2<f64>, f64)> = views
                .iter()
                .enumerate()
                .filter_map(|(v, p)| {
                    let d = p.as_ref()?[k]?;
                    (d.confidence >= self.options.min_confidence).then_some((
                        v,
                        d.pixel,
                        d.confidence,
                    ))
                })
                .collect();
            // Leave out the view that disagrees most until the rest agree.
            let mut kept = seen.clone();
            let position = loop {
                let Some(x) = triangulate_point(
                    &self.cameras,
                    &kept.iter().map(|(v, px, _)| (*v, *px)).collect::<Vec<_>>(),
                ) else {
                    break None;
                };
                let errors: Vec<f64> = kept
                    .iter()
                    .map(|(v, px, _)| {
                        self.cameras[*v]
                            .project(&x)
                            .map_or(f64::INFINITY, |q| (q - px).norm() / self.heights[*v])
                    })
                    .collect();
                let (worst, e) = errors
                    .iter()
                    .enumerate()
                    .fold((0, 0.0), |a, (i, &e)| if e > a.1 { (i, e) } else { a });
                if e <= self.options.agree {
                    break Some(x);
                }
                kept.remove(worst);
                if kept.len() < 2 {
                    break None;
                }
            };
            let Some(position) = position else { continue };
            for (v, px, c) in &kept {
                if let Some(q) = self.cameras[*v].project(&position) {
                    sq += (q - px).norm_squared();
                    n += 1;
                }
                keypoints.push(Keypoint {
                    camera: *v,
                    joint,
                    pixel: *px,
                    weight: *c,
                });
            }
            targets.push(JointTarget {
                joint,
                position,
                weight: 1.0,
            });
        }
        if targets.len() < super::init::MIN_CLICKED_JOINTS {
            return Ok(None);
        }
        Ok(Some(Clicks {
            frame: frame_name.to_string(),
            keypoints: Keypoints::new(
                self.cameras.clone(),
                keypoints,
                model,
                &self.source.display().to_string(),
            )?,
            targets,
            rms_px: (sq / n.max(1) as f64).sqrt(),
        }))
    }

    /// Mean distance (pixels) from the model joints of `posed`, projected, to the
    /// subject's mapped confident keypoints of `frame`, over every view; with the count.
    pub fn reprojection_px(&self, frame: usize, posed: &PosedModel) -> Option<(f64, usize)> {
        let d = self.reprojection_of(frame, &|j| Some(posed.joint_position(j)));
        let n = d.len();
        (n > 0).then(|| (d.iter().map(|x| x.1).sum::<f64>() / n as f64, n))
    }

    /// The distance (pixels) from each mapped confident keypoint of the subject in
    /// `frame` to the projection of any 3-D position of its model joint (`None` where
    /// there is none), as (model joint, distance); mirror pairs are assigned the way
    /// nearer to the positions.
    pub fn reprojection_of(
        &self,
        frame: usize,
        joint: &dyn Fn(usize) -> Option<Point3<f64>>,
    ) -> Vec<(usize, f64)> {
        let mut out = Vec::new();
        let Some(views) = self.subject.get(frame) else {
            return out;
        };
        for (v, person) in views.iter().enumerate() {
            let Some(person) = person else { continue };
            let reference: Vec<Option<Point2<f64>>> = (0..self.map.keypoints.len())
                .map(|k| self.cameras[v].project(&joint(self.map.joint_of(k)?)?))
                .collect();
            let person = self.unswapped(person, &reference);
            for &(k, j) in &self.map.joints {
                if let (Some(px), Some(q)) = (self.confident(&person[k]), reference[k]) {
                    out.push((j, (q - px).norm()));
                }
            }
        }
        out
    }
}

/// The point nearest the lines of sight of `seen` `(view, pixel)`, if in front of every
/// camera that sees it.
fn triangulate_point(cameras: &[Camera], seen: &[(usize, Point2<f64>)]) -> Option<Point3<f64>> {
    if seen.len() < 2 {
        return None;
    }
    let rays: Vec<_> = seen.iter().map(|(v, px)| cameras[*v].ray(px)).collect();
    let x = closest_point_to_rays(&rays)?;
    seen.iter()
        .all(|(v, _)| cameras[*v].camera_from_world(&x).z > 0.0)
        .then_some(x)
}

/// `person` with each mirror pair assigned the way whose distances to `reference` sum
/// lower (a lone keypoint goes to the side it lies nearer to).
pub fn unswap(
    person: &Person,
    reference: &[Option<Point2<f64>>],
    mirror: &[(usize, usize)],
) -> Person {
    let mut out = person.clone();
    let d = |a: &Option<Detected>, r: Option<Point2<f64>>| -> Option<f64> {
        Some((a.as_ref()?.pixel - r?).norm())
    };
    for &(l, r) in mirror {
        let (rl, rr) = (
            reference.get(l).copied().flatten(),
            reference.get(r).copied().flatten(),
        );
        let (pl, pr) = (&person[l], &person[r]);
        let swap = match (pl.is_some(), pr.is_some()) {
            (true, true) => match (d(pl, rl), d(pr, rr), d(pl, rr), d(pr, rl)) {
                (Some(a), Some(b), Some(c), Some(e)) => c + e < a + b,
                _ => false,
            },
            (true, false) => matches!((d(pl, rl), d(pl, rr)), (Some(a), Some(b)) if b < a),
            (false, true) => matches!((d(pr, rr), d(pr, rl)), (Some(a), Some(b)) if b < a),
            (false, false) => false,
        };
        if swap {
            out.swap(l, r);
        }
    }
    out
}

/// `person` with every mirror pair swapped.
fn unswap_all(person: &Person, mirror: &[(usize, usize)]) -> Person {
    let mut out = person.clone();
    for &(l, r) in mirror {
        out.swap(l, r);
    }
    out
}

/// The layout of people's keypoints when the files do not state it: BODY_25's second
/// keypoint is the neck, BODY_25B's an eye, so its distance to the first (the nose) is
/// about a tenth of the person's height in BODY_25 and a fiftieth in BODY_25B (the
/// median over `people`). `None` when it is neither clearly.
pub fn guess_layout(people: &[Person]) -> Option<&'static str> {
    let ratio = |p: &Person| -> Option<f64> {
        if p.len() != 25 {
            return None;
        }
        let (nose, second) = (p[0].as_ref()?, p[1].as_ref()?);
        let ys: Vec<f64> = p.iter().flatten().map(|d| d.pixel.y).collect();
        let (lo, hi) = ys.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |a, &y| {
            (a.0.min(y), a.1.max(y))
        });
        let height = hi - lo;
        (ys.len() >= 10 && height > 1.0).then(|| (nose.pixel - second.pixel).norm() / height)
    };
    let mut r: Vec<f64> = people.iter().filter_map(ratio).collect();
    r.sort_by(f64::total_cmp);
    let median = *r.get(r.len() / 2)?;
    if median < 0.05 {
        Some("body_25b")
    } else if median > 0.08 {
        Some("body_25")
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_maps_name_model_joints() {
        let model = Model::human();
        for layout in ["body_25", "body_25b"] {
            let map = KeypointMap::builtin(layout, &model).unwrap();
            assert_eq!(map.keypoints.len(), 25);
            assert!(map.joints.len() >= 13, "{layout}");
            // Every L/R pair of BODY_25(B) mirrors: shoulders … heels, eyes, ears.
            assert_eq!(map.mirror.len(), 11, "{layout}: {:?}", map.mirror);
        }
        assert!(KeypointMap::builtin("coco", &model).is_err());
        assert!(KeypointMap::builtin("body_25", &Model::quadruped()).is_err());
    }

    #[test]
    fn a_map_naming_an_unknown_joint_is_refused() {
        let text = r#"[mine]
model = "human"
keypoints = ["a", "b"]
joints = { a = "pelvis", b = "l_elbow" }
"#;
        let e = KeypointMap::parse(text, Path::new("map.toml"), "mine", &Model::human())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("map.toml") && e.contains("l_elbow") && e.contains("l_forearm"),
            "{e}"
        );
    }

    fn det(x: f64, y: f64) -> Option<Detected> {
        Some(Detected {
            pixel: Point2::new(x, y),
            confidence: 0.9,
        })
    }

    #[test]
    fn swapped_pairs_are_undone_against_a_reference() {
        let person: Person = vec![det(10.0, 0.0), det(0.0, 0.0), det(5.0, 5.0)];
        let reference = vec![
            Some(Point2::new(0.0, 1.0)),
            Some(Point2::new(10.0, 1.0)),
            Some(Point2::new(5.0, 5.0)),
        ];
        let out = unswap(&person, &reference, &[(0, 1)]);
        assert_eq!(out[0].unwrap().pixel.x, 0.0);
        assert_eq!(out[1].unwrap().pixel.x, 10.0);
        // A lone keypoint on the wrong side moves over.
        let lone: Person = vec![None, det(1.0, 1.0), None];
        let out = unswap(&lone, &reference, &[(0, 1)]);
        assert!(out[0].is_some() && out[1].is_none());
    }

    /// Three cameras around a subject; a bystander 1.5 m away seen by the first two
    /// views (listed first there), and the subject's knees swapped in the third view.
    #[test]
    fn the_subject_is_the_person_the_views_agree_on() {
        use crate::synthetic::ring_cameras;
        let model = Model::human();
        let map = KeypointMap::builtin("body_25b", &model).unwrap();
        let centre = Point3::new(0.0, 0.9, 0.0);
        let cameras = ring_cameras(3, 3.5, 0.2, centre).unwrap();
        let posed = PosedModel::new(&model, &model.rest_pose(), &model.neutral_shape());
        // 3-D keypoints: mapped ones at their joints, the others near the head.
        let body = |shift: f64| -> Vec<Point3<f64>> {
            (0..map.keypoints.len())
                .map(|k| {
                    let p = match map.joint_of(k) {
                        Some(j) => posed.joint_position(j),
                        None => Point3::new(0.02 * k as f64 - 0.2, 1.6, 0.05),
                    };
                    p + nalgebra::Vector3::new(shift, 0.0, 0.0)
                })
                .collect()
        };
        let see = |camera: &Camera, points: &[Point3<f64>]| -> Person {
            points
                .iter()
                .map(|p| {
                    camera.project(p).map(|px| Detected {
                        pixel: px,
                        confidence: 0.9,
                    })
                })
                .collect()
        };
        let (subject, bystander) = (body(0.0), body(1.5));
        let knees = (
            map.keypoints.iter().position(|k| k == "LKnee").unwrap(),
            map.keypoints.iter().position(|k| k == "RKnee").unwrap(),
        );
        let frames: Vec<Vec<Vec<Person>>> = (0..3)
            .map(|_| {
                (0..3)
                    .map(|v| {
                        let mut people = Vec::new();
                        if v < 2 {
                            people.push(see(&cameras[v], &bystander));
                        }
                        let mut s = see(&cameras[v], &subject);
                        if v == 2 {
                            s.swap(knees.0, knees.1);
                        }
                        people.push(s);
                        people
                    })
                    .collect()
            })
            .collect();
        let d = Detections::from_people(
            Path::new("pose"),
            map.clone(),
            cameras.clone(),
            vec![1000.0; 3],
            frames,
            DetectionOptions::default(),
        );
        for f in 0..3 {
            for (v, camera) in cameras.iter().enumerate() {
                let seen = d.subject(f, v).expect("the subject is seen");
                let truth = see(camera, &subject);
                for k in 0..map.keypoints.len() {
                    let (a, b) = (seen[k].unwrap().pixel, truth[k].unwrap().pixel);
                    assert!(
                        (a - b).norm() < 1e-6,
                        "frame {f} view {v} keypoint {k}: {a} vs {b}, other {:?}",
                        truth[if k == knees.0 { knees.1 } else { knees.0 }]
                    );
                }
            }
        }
        // The keypoints observe the model at its joints: zero residual at the truth.
        let k = d.keypoints(1, None, &model).unwrap().unwrap();
        assert!(k.rms_px(&posed) < 1e-6);
        let clicks = d.clicks(0, "000000", &model).unwrap().unwrap();
        assert_eq!(clicks.targets.len(), map.joints.len());
        assert!(clicks.rms_px < 1e-6);
    }

    #[test]
    fn mirror_names() {
        assert_eq!(mirrored("LHip").as_deref(), Some("RHip"));
        assert_eq!(mirrored("r_knee").as_deref(), Some("l_knee"));
        assert_eq!(mirrored("left_eye").as_deref(), Some("right_eye"));
        assert_eq!(mirrored("Neck"), None);
    }
}
