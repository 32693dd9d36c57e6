//! Model files (TOML): parsing and validation.
//!
//! ```toml
//! name = "human"
//! description = "…"
//!
//! [[joint]]
//! name = "pelvis"                 # unique; the root has no parent
//! offset = [0.0, 0.97, 0.0]       # m, in the parent's frame (root: rest world position)
//! rotation = [0.0, 0.0, 0.0]      # rest orientation, degrees about parent x, then y, then z
//! dofs = "yxz"                    # 0–3 distinct axes, applied in order (BVH channel order)
//! limits = [[-180, 180], …]       # degrees, one [lower, upper] per DOF; omit for unbounded
//! shape = "pelvis"                # shape group; equal groups share its coefficients (left/right ties)
//! primitives = [                  # metaballs in this joint's segment frame (bone along y)
//!   { centre = [0.0, 0.05, 0.0], radii = [0.12, 0.08, 0.09], rotation = [0.0, 0.0, 0.0] },
//! ]
//!
//! [shape.thigh]                   # optional: the group's coefficients (default: length and
//! length = { bounds = [0.7, 1.4], prior = 0.06 }   # width, bounds [0.2, 5]); each needs
//! width = { bounds = [0.6, 1.7], prior = 0.12 }    # bounds holding 1, and may give its
//! depth = { bounds = [0.6, 1.7] }                  # prior standard deviation
//! proximal = { bounds = [0.7, 1.4] }               # (docs/method.md §1, the shape map)
//! distal = { bounds = [0.7, 1.4] }
//!
//! [presets]
//! upper_body = ["pelvis.tx", "pelvis.ty", …]   # parameter names a preset frees
//!
//! [poses.stride_left]             # named poses: joint angles in degrees, the others at
//! "l_thigh.x" = -25               # rest; automatic initialization starts from each
//! "r_thigh.x" = 20
//!
//! [[measure]]                     # body measurement levels (`crate::measure`): a plane
//! name = "waist"                  # across `segment`'s bone at fraction `at` (0 = its
//! segment = "abdomen"             # joint, 1 = its main child joint or its end), cutting
//! at = 0.4                        # the skin of the segments `with` lists (default: the
//! with = ["abdomen"]              # reference segment alone); names unique
//! ```
//!
//! Every problem is reported with the file, the line where it can be located, and the
//! name of the joint or parameter concerned.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use serde::Deserialize;
use toml::Spanned;

use super::{Model, Segment};
use crate::pose::{
    DEFAULT_PRIOR_SD, ParamLayout, SHAPE_MAX, SHAPE_MIN, ShapeCoefficient, ShapeKind,
};
use crate::primitive::Metaball;
use crate::skeleton::{Axis, Dof, Joint, Skeleton, rest_rotation_from_degrees};

/// A model file that could not be loaded: the file, the line (when known) and what is
/// wrong.
#[derive(Debug, thiserror::Error)]
#[error("{}{}: {kind}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
pub struct ModelError {
    pub path: PathBuf,
    pub line: Option<usize>,
    /// Boxed so that a `Result` carrying the error stays small.
    pub kind: Box<ModelErrorKind>,
}

/// What is wrong with a model file.
#[derive(Debug, thiserror::Error)]
pub enum ModelErrorKind {
    #[error("cannot read the file: {0}")]
    Read(#[source] std::io::Error),
    #[error("not a valid model file: {0}")]
    Syntax(String),
    #[error("the model has no joints")]
    NoJoints,
    #[error("duplicate joint name `{name}`")]
    DuplicateName { name: String },
    #[error("joint `{joint}` names unknown parent `{parent}`")]
    UnknownParent { joint: String, parent: String },
    #[error("joint `{joint}` is its own parent")]
    SelfParent { joint: String },
    #[error("more than one root joint (joints without parent): {roots:?}")]
    MultipleRoots { roots: Vec<String> },
    #[error("no root joint: every joint has a parent")]
    NoRoot,
    #[error("the parent links of joints {joints:?} form a cycle")]
    Cycle { joints: Vec<String> },
    #[error(
        "joint `{joint}`: bad DOF axis sequence `{dofs}` (use up to three distinct letters of x, y, z)"
    )]
    BadAxis { joint: String, dofs: String },
    #[error("joint `{joint}`: {given} limit pairs for {expected} DOFs")]
    LimitCount {
        joint: String,
        expected: usize,
        given: usize,
    },
    #[error("DOF `{dof}`: lower limit {lower}° is above upper limit {upper}°")]
    InvertedLimits { dof: String, lower: f64, upper: f64 },
    #[error(
        "joint `{joint}`, primitive {index}: semi-axis {value} m is {}",
        if *value > 0.0 { format!("outside {MIN_RADIUS} to {MAX_RADIUS} m (write lengths in metres)") } else { "not positive".to_string() }
    )]
    BadRadius {
        joint: String,
        index: usize,
        value: f64,
    },
    #[error("the model's `name` is empty; name it (results and pose files refer to it)")]
    EmptyName,
    #[error(
        "the model has no metaballs: give at least one joint `primitives`, or there is no skin to fit"
    )]
    NoMetaballs,
    #[error("the model has {count} {what}; softcap handles at most {max}")]
    TooLarge {
        what: &'static str,
        count: usize,
        max: usize,
    },
    #[error("joint `{joint}`: offset {value} m is beyond {MAX_OFFSET} m (write lengths in metres)")]
    FarOffset { joint: String, value: f64 },
    #[error("{what} is not a finite number")]
    NotFinite { what: String },
    #[error("preset `{preset}` names unknown parameter `{param}`")]
    UnknownPresetParam { preset: String, param: String },
    #[error("pose `{pose}` names `{param}`, which is not a joint angle of the model")]
    UnknownPoseAngle { pose: String, param: String },
    #[error("[shape.{group}]: no joint has `shape = \"{group}\"` (shape groups: {known})")]
    UnknownShapeGroup { group: String, known: String },
    #[error(
        "[shape.{group}]: `{name}` is not a shape coefficient (use length, width, depth, proximal, distal)"
    )]
    UnknownShapeCoefficient { group: String, name: String },
    #[error(
        "[shape.{group}]: the group has no `{kind}`; every shape group has a length and a width"
    )]
    MissingShapeCoefficient { group: String, kind: &'static str },
    #[error(
        "[shape.{group}]: `{kind}` has no bounds; give `{kind} = {{ bounds = [lower, upper] }}` (unitless, holding 1)"
    )]
    NoShapeBounds { group: String, kind: &'static str },
    #[error(
        "[shape.{group}]: `{kind}` bounds [{lower}, {upper}] must be finite, positive and hold 1 (the model file's own size)"
    )]
    BadShapeBounds {
        group: String,
        kind: &'static str,
        lower: f64,
        upper: f64,
    },
    #[error(
        "[shape.{group}]: `{kind}` prior {value} must be a positive standard deviation (unitless, e.g. 0.1 for 10 %)"
    )]
    BadShapePrior {
        group: String,
        kind: &'static str,
        value: f64,
    },
    #[error(
        "[shape.{group}]: `{kind}` needs a profile along the bone, but the metaballs of joint `{joint}` all lie at one place along it"
    )]
    FlatProfile {
        group: String,
        kind: &'static str,
        joint: String,
    },
    #[error(
        "joint `{joint}` shares shape group `{group}` with joint `{first}`, but {why}: a tie joins segments that are alike (a left and a right limb); give `{joint}` a shape group of its own"
    )]
    UnlikeTie {
        group: String,
        first: String,
        joint: String,
        why: String,
    },
    #[error("measurement level `{level}`: `{field}` names unknown segment `{segment}`")]
    UnknownMeasureSegment {
        level: String,
        field: &'static str,
        segment: String,
    },
    #[error(
        "measurement level `{level}`: `at` = {at} is a measurement level outside its segment (give a fraction of the bone from 0, the segment's joint, to 1, its child joint or its end)"
    )]
    MeasureOutside { level: String, at: f64 },
    #[error("duplicate measurement level name `{level}`")]
    DuplicateMeasure { level: String },
    #[error(
        "measurement level `{level}`: `with` lists no segments (omit it to cut the reference segment alone)"
    )]
    EmptyMeasure { level: String },
}

/// A named level of the body at which `crate::measure` takes a circumference: the plane
/// across the bone of segment `segment` at fraction `at` of it (0 = the segment's joint,
/// 1 = its main child joint, or the far end of its skin for an end segment), cutting the
/// skin of the segments `with`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MeasureLevel {
    pub name: String,
    /// The reference segment (index of [`Model::segments`]) whose bone the plane crosses.
    pub segment: usize,
    /// Fraction of the bone, in [0, 1].
    pub at: f64,
    /// The segments whose skin the plane cuts (indices, file order, at least one).
    pub with: Vec<usize>,
}

impl Model {
    /// The measurement levels of the model file (`[[measure]]`), in file order; empty
    /// when the file has none.
    pub fn measure_levels(&self) -> &[MeasureLevel] {
        &self.measure_levels
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileModel {
    name: String,
    #[serde(default)]
    description: String,
    #[serde(default, rename = "joint")]
    joints: Vec<FileJoint>,
    #[serde(default)]
    presets: BTreeMap<String, Vec<Spanned<String>>>,
    #[serde(default)]
    poses: BTreeMap<String, BTreeMap<Spanned<String>, Spanned<f64>>>,
    #[serde(default)]
    shape: BTreeMap<Spanned<String>, BTreeMap<Spanned<String>, Spanned<FileCoefficient>>>,
    #[serde(default, rename = "measure")]
    measures: Vec<FileMeasure>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileCoefficient {
    bounds: Option<[f64; 2]>,
    prior: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileMeasure {
    name: Spanned<String>,
    segment: Spanned<String>,
    at: Spanned<f64>,
    with: Option<Spanned<Vec<Spanned<String>>>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileJoint {
    name: Spanned<String>,
    parent: Option<Spanned<String>>,
    offset: Spanned<[f64; 3]>,
    rotation: Option<Spanned<[f64; 3]>>,
    dofs: Option<Spanned<String>>,
    limits: Option<Spanned<Vec<[f64; 2]>>>,
    shape: Option<Spanned<String>>,
    #[serde(default)]
    primitives: Vec<Spanned<FilePrimitive>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FilePrimitive {
    centre: [f64; 3],
    radii: [f64; 3],
    #[serde(default)]
    rotation: [f64; 3],
}

struct Ctx<'a> {
    path: &'a Path,
    text: &'a str,
}

impl Ctx<'_> {
    fn line(&self, offset: usize) -> usize {
        self.text[..offset.min(self.text.len())]
            .matches('\n')
            .count()
            + 1
    }
    fn err<T>(
        &self,
        span: Option<std::ops::Range<usize>>,
        kind: ModelErrorKind,
    ) -> Result<T, ModelError> {
        Err(ModelError {
            path: self.path.to_path_buf(),
            line: span.map(|s| self.line(s.start)),
            kind: Box::new(kind),
        })
    }
    fn finite(
        &self,
        span: std::ops::Range<usize>,
        what: impl Fn() -> String,
        values: &[f64],
    ) -> Result<(), ModelError> {
        if values.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            self.err(Some(span), ModelErrorKind::NotFinite { what: what() })
        }
    }
}

impl Model {
    /// Loads and validates a model file.
    pub fn from_toml_file(path: &Path) -> Result<Model, ModelError> {
        let text = std::fs::read_to_string(path).map_err(|e| ModelError {
            path: path.to_path_buf(),
            line: None,
            kind: Box::new(ModelErrorKind::Read(e)),
        })?;
        Model::from_toml_str(&text, path)
    }

    /// Parses and validates model text; `path` names it in errors.
    pub fn from_toml_str(text: &str, path: impl AsRef<Path>) -> Result<Model, ModelError> {
        let ctx = Ctx {
            path: path.as_ref(),
            text,
        };
        let file: FileModel = match toml::from_str(text) {
            Ok(f) => f,
            Err(e) => {
                let message = e.message().to_string();
                return ctx.err(e.span(), ModelErrorKind::Syntax(message));
            }
        };
        let mut model = build(&ctx, file)?;
        model.source_sha256 = crate::io::result::model_sha256(text);
        Ok(model)
    }
}

/// The smallest and largest metaball semi-axis a model may have, metres: bodies from a
/// mouse's toe to an elephant's trunk, and nothing written in millimetres by mistake.
pub const MIN_RADIUS: f64 = 1e-4;
pub const MAX_RADIUS: f64 = 10.0;
/// The largest joint offset, metres.
pub const MAX_OFFSET: f64 = 100.0;
/// The most joints and metaballs a model may have: every fit's memory and time grow
/// with them (a 10 000-joint model needs gigabytes for one frame's normal equations).
pub const MAX_JOINTS: usize = 500;
pub const MAX_METABALLS: usize = 20_000;
/// The least extent of a segment's metaball centres along its bone for a profile, m.
const MIN_AXIAL_SPAN: f64 = 1e-3;
/// How closely (m) the metaballs of segments sharing a shape group must agree.
const TIE_TOLERANCE: f64 = 1e-3;

/// Every shape group's coefficients from its `[shape.<group>]` table, or length and
/// width with the default bounds when it has none.
fn shape_coefficients(
    ctx: &Ctx,
    file: &FileModel,
    segments: &[Segment],
    shape_groups: &[String],
) -> Result<Vec<(String, Vec<ShapeCoefficient>)>, ModelError> {
    for name in file.shape.keys() {
        if !shape_groups.contains(name.get_ref()) {
            return ctx.err(
                Some(name.span()),
                ModelErrorKind::UnknownShapeGroup {
                    group: name.get_ref().clone(),
                    known: shape_groups.join(", "),
                },
            );
        }
    }
    let mut out = Vec::with_capacity(shape_groups.len());
    for (g, group) in shape_groups.iter().enumerate() {
        let Some((table_name, table)) = file.shape.iter().find(|(k, _)| k.get_ref() == group)
        else {
            let default = |kind| ShapeCoefficient {
                group: g,
                kind,
                lower: SHAPE_MIN,
                upper: SHAPE_MAX,
                prior_sd: DEFAULT_PRIOR_SD,
            };
            out.push((
                group.clone(),
                vec![default(ShapeKind::Length), default(ShapeKind::Width)],
            ));
            continue;
        };
        let mut coefficients = Vec::with_capacity(table.len());
        for (name, value) in table {
            let Some(kind) = ShapeKind::from_name(name.get_ref()) else {
                return ctx.err(
                    Some(name.span()),
                    ModelErrorKind::UnknownShapeCoefficient {
                        group: group.clone(),
                        name: name.get_ref().clone(),
                    },
                );
            };
            let kind_name = kind.name();
            let span = Some(value.span());
            let Some([lower, upper]) = value.get_ref().bounds else {
                return ctx.err(
                    span,
                    ModelErrorKind::NoShapeBounds {
                        group: group.clone(),
                        kind: kind_name,
                    },
                );
            };
            if !(lower.is_finite()
                && upper.is_finite()
                && lower > 0.0
                && lower <= 1.0
                && upper >= 1.0)
            {
                return ctx.err(
                    span,
                    ModelErrorKind::BadShapeBounds {
                        group: group.clone(),
                        kind: kind_name,
                        lower,
                        upper,
                    },
                );
            }
            let prior_sd = value.get_ref().prior.unwrap_or(DEFAULT_PRIOR_SD);
            if !(prior_sd.is_finite() && prior_sd > 0.0) {
                return ctx.err(
                    span,
                    ModelErrorKind::BadShapePrior {
                        group: group.clone(),
                        kind: kind_name,
                        value: prior_sd,
                    },
                );
            }
            if !kind.is_size()
                && let Some(flat) = segments
                    .iter()
                    .find(|s| s.shape_group == g && s.axial_span.is_none())
            {
                return ctx.err(
                    span,
                    ModelErrorKind::FlatProfile {
                        group: group.clone(),
                        kind: kind_name,
                        joint: flat.name.clone(),
                    },
                );
            }
            coefficients.push(ShapeCoefficient {
                group: g,
                kind,
                lower,
                upper,
                prior_sd,
            });
        }
        for kind in [ShapeKind::Length, ShapeKind::Width] {
            if !coefficients.iter().any(|c| c.kind == kind) {
                return ctx.err(
                    Some(table_name.span()),
                    ModelErrorKind::MissingShapeCoefficient {
                        group: group.clone(),
                        kind: kind.name(),
                    },
                );
            }
        }
        out.push((group.clone(), coefficients));
    }
    Ok(out)
}

/// Segments sharing a shape group must be alike, so that one set of coefficients means
/// the same on each: the same number of metaballs with the same radii, and centres
/// equal up to a left–right mirror (x → −x), within [`TIE_TOLERANCE`].
fn check_ties(
    ctx: &Ctx,
    file: &FileModel,
    order: &[usize],
    segments: &[Segment],
    primitives: &[Metaball],
    shape_groups: &[String],
) -> Result<(), ModelError> {
    for (g, group) in shape_groups.iter().enumerate() {
        let members: Vec<usize> = (0..segments.len())
            .filter(|&s| segments[s].shape_group == g)
            .collect();
        let Some((&first, rest)) = members.split_first() else {
            continue;
        };
        let a = &primitives[segments[first].primitives.clone()];
        for &s in rest {
            let b = &primitives[segments[s].primitives.clone()];
            let why = if a.len() != b.len() {
                Some(format!(
                    "it has {} metaballs and `{}` {}",
                    b.len(),
                    segments[first].name,
                    a.len()
                ))
            } else {
                a.iter().zip(b).enumerate().find_map(|(i, (p, q))| {
                    let mirrored = Vector3::new(-q.centre().x, q.centre().y, q.centre().z);
                    let same_centre = (p.centre() - q.centre()).amax() <= TIE_TOLERANCE
                        || (p.centre() - mirrored).amax() <= TIE_TOLERANCE;
                    let same_radii = (p.radii() - q.radii()).amax() <= TIE_TOLERANCE;
                    (!(same_centre && same_radii)).then(|| {
                        format!("their metaball {i} differs (centre or radii more than {:.0} mm apart, even mirrored)", TIE_TOLERANCE * 1e3)
                    })
                })
            };
            if let Some(why) = why {
                let fj = &file.joints[order[s]];
                let span = fj.shape.as_ref().map(|g| g.span()).or(Some(fj.name.span()));
                return ctx.err(
                    span,
                    ModelErrorKind::UnlikeTie {
                        group: group.clone(),
                        first: segments[first].name.clone(),
                        joint: segments[s].name.clone(),
                        why,
                    },
                );
            }
        }
    }
    Ok(())
}

fn build(ctx: &Ctx, file: FileModel) -> Result<Model, ModelError> {
    if file.name.trim().is_empty() {
        return ctx.err(None, ModelErrorKind::EmptyName);
    }
    if file.joints.is_empty() {
        return ctx.err(None, ModelErrorKind::NoJoints);
    }
    if file.joints.len() > MAX_JOINTS {
        return ctx.err(
            None,
            ModelErrorKind::TooLarge {
                what: "joints",
                count: file.joints.len(),
                max: MAX_JOINTS,
            },
        );
    }
    let metaballs: usize = file.joints.iter().map(|j| j.primitives.len()).sum();
    if metaballs == 0 {
        return ctx.err(None, ModelErrorKind::NoMetaballs);
    }
    if metaballs > MAX_METABALLS {
        return ctx.err(
            None,
            ModelErrorKind::TooLarge {
                what: "metaballs",
                count: metaballs,
                max: MAX_METABALLS,
            },
        );
    }
    if let Some(j) = file
        .joints
        .iter()
        .find(|j| j.offset.get_ref().iter().any(|v| v.abs() > MAX_OFFSET))
    {
        let value = j
            .offset
            .get_ref()
            .iter()
            .copied()
            .fold(0.0f64, |m, v| if v.abs() > m.abs() { v } else { m });
        return ctx.err(
            Some(j.offset.span()),
            ModelErrorKind::FarOffset {
                joint: j.name.get_ref().clone(),
                value,
            },
        );
    }
    // Names and parent links.
    let mut by_name: HashMap<&str, usize> = HashMap::new();
    for (i, j) in file.joints.iter().enumerate() {
        if by_name.insert(j.name.get_ref().as_str(), i).is_some() {
            return ctx.err(
                Some(j.name.span()),
                ModelErrorKind::DuplicateName {
                    name: j.name.get_ref().clone(),
                },
            );
        }
    }
    let mut parent_of: Vec<Option<usize>> = Vec::with_capacity(file.joints.len());
    for j in &file.joints {
        parent_of.push(match &j.parent {
            None => None,
            Some(p) => {
                let Some(&pi) = by_name.get(p.get_ref().as_str()) else {
                    return ctx.err(
                        Some(p.span()),
                        ModelErrorKind::UnknownParent {
                            joint: j.name.get_ref().clone(),
                            parent: p.get_ref().clone(),
                        },
                    );
                };
                if p.get_ref() == j.name.get_ref() {
                    return ctx.err(
                        Some(p.span()),
                        ModelErrorKind::SelfParent {
                            joint: j.name.get_ref().clone(),
                        },
                    );
                }
                Some(pi)
            }
        });
    }
    let roots: Vec<usize> = (0..file.joints.len())
        .filter(|&i| parent_of[i].is_none())
        .collect();
    match roots.len() {
        0 => return ctx.err(None, ModelErrorKind::NoRoot),
        1 => {}
        _ => {
            let second = &file.joints[roots[1]].name;
            return ctx.err(
                Some(second.span()),
                ModelErrorKind::MultipleRoots {
                    roots: roots
                        .iter()
                        .map(|&r| file.joints[r].name.get_ref().clone())
                        .collect(),
                },
            );
        }
    }
    // Topological order: breadth-first from the root, children in file order.
    let mut order = vec![roots[0]];
    let mut head = 0;
    while head < order.len() {
        let p = order[head];
        head += 1;
        order.extend((0..file.joints.len()).filter(|&c| parent_of[c] == Some(p)));
    }
    if order.len() < file.joints.len() {
        let mut in_order = vec![false; file.joints.len()];
        for &i in &order {
            in_order[i] = true;
        }
        let stuck: Vec<usize> = (0..file.joints.len()).filter(|&i| !in_order[i]).collect();
        return ctx.err(
            Some(file.joints[stuck[0]].name.span()),
            ModelErrorKind::Cycle {
                joints: stuck
                    .iter()
                    .map(|&i| file.joints[i].name.get_ref().clone())
                    .collect(),
            },
        );
    }
    let mut new_index = vec![0; file.joints.len()];
    for (new, &old) in order.iter().enumerate() {
        new_index[old] = new;
    }

    // Joints, DOFs, shape groups, primitives.
    let mut joints = Vec::with_capacity(order.len());
    let mut segments = Vec::with_capacity(order.len());
    let mut primitives = Vec::new();
    let mut shape_groups: Vec<String> = Vec::new();
    let mut layout_dofs = Vec::new();
    for &old in &order {
        let fj = &file.joints[old];
        let name = fj.name.get_ref().clone();
        ctx.finite(
            fj.offset.span(),
            || format!("offset of joint `{name}`"),
            fj.offset.get_ref(),
        )?;
        let rotation = match &fj.rotation {
            Some(r) => {
                ctx.finite(
                    r.span(),
                    || format!("rotation of joint `{name}`"),
                    r.get_ref(),
                )?;
                rest_rotation_from_degrees(*r.get_ref())
            }
            None => rest_rotation_from_degrees([0.0; 3]),
        };
        let (dof_text, dof_span) = match &fj.dofs {
            Some(d) => (d.get_ref().as_str(), Some(d.span())),
            None => ("", None),
        };
        let axes: Option<Vec<Axis>> = dof_text.chars().map(Axis::from_char).collect();
        let axes = match axes {
            Some(a) if a.len() <= 3 && (0..a.len()).all(|i| !a[..i].contains(&a[i])) => a,
            _ => {
                return ctx.err(
                    dof_span,
                    ModelErrorKind::BadAxis {
                        joint: name,
                        dofs: dof_text.to_string(),
                    },
                );
            }
        };
        let limits: Vec<[f64; 2]> = match &fj.limits {
            Some(l) => {
                if l.get_ref().len() != axes.len() {
                    return ctx.err(
                        Some(l.span()),
                        ModelErrorKind::LimitCount {
                            joint: name,
                            expected: axes.len(),
                            given: l.get_ref().len(),
                        },
                    );
                }
                for (k, pair) in l.get_ref().iter().enumerate() {
                    let dof = format!("{name}.{}", axes[k].letter());
                    if pair.iter().any(|v| v.is_nan()) {
                        return ctx.err(
                            Some(l.span()),
                            ModelErrorKind::NotFinite {
                                what: format!("limit of DOF `{dof}`"),
                            },
                        );
                    }
                    if pair[0] > pair[1] {
                        return ctx.err(
                            Some(l.span()),
                            ModelErrorKind::InvertedLimits {
                                dof,
                                lower: pair[0],
                                upper: pair[1],
                            },
                        );
                    }
                }
                l.get_ref().clone()
            }
            None => vec![[f64::NEG_INFINITY, f64::INFINITY]; axes.len()],
        };
        let first_angle = layout_dofs.len();
        let dofs: Vec<Dof> = axes
            .iter()
            .zip(&limits)
            .map(|(&axis, &[lo, hi])| Dof {
                name: format!("{name}.{}", axis.letter()),
                axis,
                lower: lo.to_radians(),
                upper: hi.to_radians(),
            })
            .collect();
        layout_dofs.extend(dofs.iter().map(|d| (d.name.clone(), d.lower, d.upper)));

        let group = fj
            .shape
            .as_ref()
            .map_or_else(|| name.clone(), |g| g.get_ref().clone());
        let shape_group = match shape_groups.iter().position(|g| *g == group) {
            Some(g) => g,
            None => {
                shape_groups.push(group);
                shape_groups.len() - 1
            }
        };

        let start = primitives.len();
        let mut bound_min = Vector3::repeat(f64::INFINITY);
        let mut bound_max = Vector3::repeat(f64::NEG_INFINITY);
        for (index, p) in fj.primitives.iter().enumerate() {
            let fp = p.get_ref();
            let all: Vec<f64> = fp
                .centre
                .iter()
                .chain(&fp.radii)
                .chain(&fp.rotation)
                .copied()
                .collect();
            ctx.finite(
                p.span(),
                || format!("joint `{name}`, primitive {index}"),
                &all,
            )?;
            if let Some(&value) = fp
                .radii
                .iter()
                .find(|&&r| !(MIN_RADIUS..=MAX_RADIUS).contains(&r))
            {
                return ctx.err(
                    Some(p.span()),
                    ModelErrorKind::BadRadius {
                        joint: name,
                        index,
                        value,
                    },
                );
            }
            let m = Metaball::new(
                Vector3::from(fp.centre),
                Vector3::from(fp.radii),
                rest_rotation_from_degrees(fp.rotation),
            );
            let half = m.cutoff_half_extents();
            bound_min = bound_min.inf(&(m.centre() - half));
            bound_max = bound_max.sup(&(m.centre() + half));
            primitives.push(m);
        }
        let mine = &primitives[start..];
        let along = |m: &Metaball| m.centre()[crate::skeleton::BONE_AXIS];
        let near = mine
            .iter()
            .map(along)
            .min_by(|a, b| a.abs().total_cmp(&b.abs()));
        let far = mine
            .iter()
            .map(along)
            .max_by(|a, b| a.abs().total_cmp(&b.abs()));
        let axial_span = match (near, far) {
            (Some(a), Some(b)) if (b - a).abs() >= MIN_AXIAL_SPAN => Some((a, b)),
            _ => None,
        };
        segments.push(Segment {
            name: name.clone(),
            shape_group,
            primitives: start..primitives.len(),
            bound_min,
            bound_max,
            axial_span,
        });
        joints.push(Joint {
            name,
            parent: parent_of[old].map(|p| new_index[p]),
            offset: Vector3::from(*fj.offset.get_ref()),
            rest_rotation: rotation,
            dofs,
            first_angle,
        });
    }

    check_ties(ctx, &file, &order, &segments, &primitives, &shape_groups)?;
    let groups = shape_coefficients(ctx, &file, &segments, &shape_groups)?;
    let root_name = joints[0].name.clone();
    let layout = ParamLayout::new(&root_name, &layout_dofs, &groups);
    let mut presets = BTreeMap::new();
    for (preset, params) in &file.presets {
        let mut indices = Vec::with_capacity(params.len());
        for p in params {
            match layout.index_of(p.get_ref()) {
                Some(i) => indices.push(i),
                None => {
                    return ctx.err(
                        Some(p.span()),
                        ModelErrorKind::UnknownPresetParam {
                            preset: preset.clone(),
                            param: p.get_ref().clone(),
                        },
                    );
                }
            }
        }
        indices.sort_unstable();
        indices.dedup();
        presets.insert(preset.clone(), indices);
    }

    let mut poses = BTreeMap::new();
    for (pose, angles) in &file.poses {
        let mut set = Vec::with_capacity(angles.len());
        for (param, value) in angles {
            let index = layout
                .index_of(param.get_ref())
                .filter(|&i| layout.is_angle(i));
            let Some(i) = index else {
                return ctx.err(
                    Some(param.span()),
                    ModelErrorKind::UnknownPoseAngle {
                        pose: pose.clone(),
                        param: param.get_ref().clone(),
                    },
                );
            };
            ctx.finite(
                value.span(),
                || format!("pose `{pose}`, `{}`", param.get_ref()),
                &[*value.get_ref()],
            )?;
            set.push((
                i - crate::pose::TRANSLATION_LEN,
                value.get_ref().to_radians(),
            ));
        }
        poses.insert(pose.clone(), set);
    }

    let measure_levels = measure_levels(ctx, &file.measures, &segments)?;

    Ok(Model {
        name: file.name,
        description: file.description,
        skeleton: Skeleton::new(joints),
        segments,
        primitives,
        shape_groups,
        presets,
        poses,
        layout,
        up: Axis::Y,
        source_sha256: String::new(),
        measure_levels,
    })
}

/// The `[[measure]]` tables as levels with segment indices: every segment known, `at`
/// in [0, 1], names unique.
fn measure_levels(
    ctx: &Ctx,
    measures: &[FileMeasure],
    segments: &[Segment],
) -> Result<Vec<MeasureLevel>, ModelError> {
    let mut levels: Vec<MeasureLevel> = Vec::with_capacity(measures.len());
    for m in measures {
        let level = m.name.get_ref().clone();
        if levels.iter().any(|l| l.name == level) {
            return ctx.err(
                Some(m.name.span()),
                ModelErrorKind::DuplicateMeasure { level },
            );
        }
        let index = |name: &Spanned<String>, field: &'static str| match segments
            .iter()
            .position(|s| s.name == *name.get_ref())
        {
            Some(s) => Ok(s),
            None => ctx.err(
                Some(name.span()),
                ModelErrorKind::UnknownMeasureSegment {
                    level: level.clone(),
                    field,
                    segment: name.get_ref().clone(),
                },
            ),
        };
        let segment = index(&m.segment, "segment")?;
        let at = *m.at.get_ref();
        if !(0.0..=1.0).contains(&at) {
            return ctx.err(
                Some(m.at.span()),
                ModelErrorKind::MeasureOutside { level, at },
            );
        }
        let with = match &m.with {
            None => vec![segment],
            Some(list) => {
                if list.get_ref().is_empty() {
                    return ctx.err(Some(list.span()), ModelErrorKind::EmptyMeasure { level });
                }
                list.get_ref()
                    .iter()
                    .map(|name| index(name, "with"))
                    .collect::<Result<Vec<_>, _>>()?
            }
        };
        levels.push(MeasureLevel {
            name: level,
            segment,
            at,
            with,
        });
    }
    Ok(levels)
}
