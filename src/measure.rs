//! Body measurements read from the skin itself: segment lengths, circumferences at
//! named levels, and every segment's volume, mass, centre of mass and inertia tensor.
//!
//! Everything is measured on the level set `F = L` (docs/method.md §1) of a model posed
//! with a given shape — by [`measure`] in the model's rest pose (standing), by
//! [`measure_posed`] in any pose — never from formulas of the shape coefficients, which
//! stay an opaque vector here: the measurements mean the same whatever the shape space.
//! Anthropometry crates measure meshes or statistical body models; none takes a level
//! set, so it is written here.
//!
//! * **Bones.** A segment's bone runs from its joint along its local ±y axis (the
//!   model's bone axis, `skeleton::BONE_AXIS`): to its *main child* — of its child
//!   joints, the one that lies furthest along that axis (the pelvis → abdomen, the chest
//!   → neck; ties go to the first in the file) — or, for an end segment (head, hands,
//!   feet, a tail tip), to where its skin `F_s = L` ends along the axis, on the side
//!   where the skin reaches further from the joint.
//! * **Lengths** (cm): the distance from the joint to the main child's joint; for an
//!   end segment, how far its skin reaches along the bone from the joint.
//! * **Circumferences** (cm) at the model file's levels ([`crate::model::MeasureLevel`]):
//!   the plane perpendicular to the bone of the level's segment, through the point at
//!   fraction `at` from its joint to the bone's end, cuts the skin `max_{s ∈ with} F_s =
//!   L` of the listed segments. The section is traced by marching squares on a grid of
//!   [`MeasureOptions::section_step`] in the plane ([`section`]); the outline enclosing
//!   the bone's point is kept (the smallest one; for a level of several segments, the
//!   outermost), and the circumference is the perimeter of its convex hull — what a tape
//!   measure reads, bridging concavities rather than following them. The outline's own
//!   length and area are reported beside it.
//! * **Volumes** (l): segment `s` owns `{x : F(x) ≥ L, s*(x) = s}`, the solid partitioned
//!   by the dominant segment; the body's volume is their sum. Integrated on a voxel grid
//!   with sub-sampled boundary voxels (`volume`).
//! * **Mass properties**: mass = volume × density (kg), the centre of mass in the
//!   segment's frame (m) and the inertia tensor about the centre of mass in the
//!   segment's axes (kg·m²), from the same integration. Densities by segment kind are in
//!   [`SEGMENT_DENSITIES`]; with a total body mass ([`MeasureOptions::total_mass_kg`])
//!   they are scaled by one factor so that the segment masses add up to it.
//!
//! Frames: the world frame of the pose (for [`measure`], the model's own: y up, facing
//! +z); a segment's frame is `world_from_segment` of
//! [`crate::field::PosedModel::segment_frame`] (origin at its joint, bone along ±y).

pub mod section;
mod volume;

use nalgebra::{Matrix3, Point2, Point3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::field::PosedModel;
use crate::model::{MeasureLevel, Model};
use crate::pose::{Pose, Shape};
use crate::primitive::LEVEL;
use section::{Outline, SectionGrid, SectionPlane};

/// Options of [`measure`].
#[derive(Debug, Clone, PartialEq)]
pub struct MeasureOptions {
    /// Edge of the volume grid's voxels, metres. Default 6 mm.
    pub voxel: f64,
    /// Sub-cells per axis of a voxel the skin or a segment boundary crosses (1 to
    /// [`MAX_SUBSAMPLES`]). Default 3 (2 mm sub-cells with the default voxel): whole-body
    /// and ellipsoid volumes within 0.1 %.
    pub subsamples: usize,
    /// Spacing of the grid sections are traced on, metres. Default 1 mm.
    pub section_step: f64,
    /// Total body mass, kg: when given, the default densities are scaled so that the
    /// segment masses add up to it. Default none.
    pub total_mass_kg: Option<f64>,
}

impl Default for MeasureOptions {
    fn default() -> Self {
        MeasureOptions {
            voxel: 0.006,
            subsamples: 3,
            section_step: 0.001,
            total_mass_kg: None,
        }
    }
}

/// The most sub-cells per voxel axis.
pub const MAX_SUBSAMPLES: usize = 16;
/// The most voxel corners the volume grid may have (two bytes each).
pub const MAX_VOLUME_CORNERS: u64 = 400_000_000;
/// The most samples one section grid may have.
pub const MAX_SECTION_SAMPLES: u64 = 25_000_000;
/// The smallest length option, metres: below it the grids would not fit in memory.
pub const MIN_STEP: f64 = 1e-4;

/// Segment densities by kind, kg/l (= g/cm³): Dempster (1955), *Space requirements of
/// the seated operator*, WADC-TR-55-159, as tabulated by Winter, *Biomechanics and
/// Motor Control of Human Movement* (4th ed., 2009), Table 4.1. A segment takes the
/// first entry whose key its name contains (lower case, without a side prefix `l_`,
/// `r_`, `left_`, `right_`); other segments take [`DEFAULT_DENSITY`]. Dempster measured
/// eight cadavers of elderly men: these are population averages, good to a few percent
/// for an adult, not a person's own (a lean athlete's trunk is denser); give the body's
/// mass (`--mass`) so that at least the total is right.
pub const SEGMENT_DENSITIES: &[(&str, f64)] = &[
    ("hand", 1.16),
    ("forearm", 1.13),
    ("upper_arm", 1.07),
    ("arm", 1.07),
    ("foot", 1.10),
    ("shin", 1.09),
    ("shank", 1.09),
    ("calf", 1.09),
    ("thigh", 1.05),
    ("head", 1.11),
    ("neck", 1.11),
    ("clavicle", 1.04),
    ("shoulder", 1.04),
    ("chest", 0.92),
    ("thorax", 0.92),
    ("abdomen", 1.01),
    ("pelvis", 1.01),
];

/// The density of a segment the table does not name, kg/l: about an adult's whole-body
/// density.
pub const DEFAULT_DENSITY: f64 = 1.05;

/// The default density of a segment named `name`, kg/l ([`SEGMENT_DENSITIES`]).
pub fn default_density(name: &str) -> f64 {
    let lower = name.to_ascii_lowercase();
    let bare = ["left_", "right_", "l_", "r_"]
        .iter()
        .find_map(|p| lower.strip_prefix(p))
        .unwrap_or(&lower);
    SEGMENT_DENSITIES
        .iter()
        .find(|(key, _)| bare.contains(key))
        .map_or(DEFAULT_DENSITY, |&(_, d)| d)
}

/// Why a body could not be measured.
#[derive(Debug, thiserror::Error)]
pub enum MeasureError {
    #[error("total body mass {value} kg: give a positive, finite number of kilograms")]
    BadMass { value: f64 },
    #[error("{option} {value} m: give a positive length of at least {MIN_STEP} m")]
    BadLength { option: &'static str, value: f64 },
    #[error("{value} sub-samples per voxel axis: give 1 to {MAX_SUBSAMPLES}")]
    BadSubsamples { value: usize },
    #[error(
        "a {voxel} m voxel needs {corners} grid samples for `{model}`, above the {MAX_VOLUME_CORNERS} allowed; use a voxel of {fits:.4} m or more"
    )]
    GridTooLarge {
        model: String,
        voxel: f64,
        corners: u64,
        fits: f64,
    },
    #[error(
        "level `{level}`: a {step} m section grid needs {samples} samples, above the {MAX_SECTION_SAMPLES} allowed; use a coarser section step"
    )]
    SectionTooLarge {
        level: String,
        step: f64,
        samples: u64,
    },
    #[error("the shape has {got} coefficients, but model `{model}` has {expected}")]
    ShapeLength {
        model: String,
        expected: usize,
        got: usize,
    },
    #[error("the pose has {got} joint angles, but model `{model}` has {expected}")]
    PoseLength {
        model: String,
        expected: usize,
        got: usize,
    },
    #[error("{what} is not a finite number")]
    NotFinite { what: String },
    #[error("model `{model}` has no skin in this pose and shape: no point reaches the level")]
    NoSkin { model: String },
    #[error(
        "level `{level}`: the plane at {at} of segment `{segment}`'s bone does not cut the skin around the bone; move the level's `at` in the model file"
    )]
    NoSection {
        level: String,
        segment: String,
        at: f64,
    },
}

/// Everything [`measure`] reads from a body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Measurements {
    pub model: String,
    /// The options the figures were measured with.
    pub voxel_m: f64,
    pub subsamples: usize,
    pub section_step_m: f64,
    /// Every segment, in model order.
    pub segments: Vec<SegmentMeasurements>,
    /// The model file's levels, in file order.
    pub circumferences: Vec<Circumference>,
    pub body: BodyMeasurements,
}

/// One segment's length, volume and mass properties.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegmentMeasurements {
    pub name: String,
    /// Length of the segment, cm: to the joint of `length_to`, or (for an end segment,
    /// `length_to` absent) as far as its skin reaches along the bone.
    pub length_cm: f64,
    /// The main child whose joint the length runs to.
    pub length_to: Option<String>,
    /// Volume of the part of the body the segment dominates, litres.
    pub volume_l: f64,
    /// Density, kg/l (scaled when a total mass is given).
    pub density_kg_l: f64,
    pub mass_kg: f64,
    /// Centre of mass in the segment's frame, metres (zero for a segment without
    /// volume).
    pub com_m: [f64; 3],
    /// Inertia tensor about the centre of mass in the segment's axes, kg·m², row by row.
    pub inertia_kg_m2: [[f64; 3]; 3],
}

/// The circumference at one level.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Circumference {
    pub name: String,
    /// The reference segment and the fraction of its bone the plane crosses at.
    pub segment: String,
    pub at: f64,
    /// The segments whose skin is cut.
    pub with: Vec<String>,
    /// Tape measure: the perimeter of the section's convex hull, cm.
    pub circumference_cm: f64,
    /// The length of the section's outline itself, following its concavities, cm.
    pub contour_cm: f64,
    /// The area the outline encloses, cm².
    pub area_cm2: f64,
    /// The outline's extent along the segment's local x (side to side for the human),
    /// cm.
    pub breadth_cm: f64,
    /// The outline's extent along the segment's local z (front to back), cm.
    pub depth_cm: f64,
}

/// Whole-body figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BodyMeasurements {
    pub volume_l: f64,
    pub mass_kg: f64,
    /// The factor the default densities were multiplied by (1 without a total mass).
    pub density_scale: f64,
    /// Centre of mass in the world frame of the pose, metres.
    pub com_m: [f64; 3],
}

/// A segment's bone in the world: from its joint `start` along the unit `axis` (its
/// local ±y) to `end`, its main child's joint or, for an end segment, where its skin
/// ends along the axis. Metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bone {
    pub start: Point3<f64>,
    pub end: Point3<f64>,
    pub axis: Vector3<f64>,
    /// The main child, whose joint is `end`; `None` for an end segment.
    pub child: Option<usize>,
}

impl Bone {
    /// The point at fraction `at` from the joint to the bone's end.
    pub fn point(&self, at: f64) -> Point3<f64> {
        self.start + (self.end - self.start) * at
    }
}

/// Measures `model` with `shape` in its rest pose (standing). See the module
/// documentation for what is measured and how.
pub fn measure(
    model: &Model,
    shape: &Shape,
    options: &MeasureOptions,
) -> Result<Measurements, MeasureError> {
    measure_posed(model, &model.rest_pose(), shape, options)
}

/// Measures `model` with `shape` in `pose`. Lengths and single-segment circumferences do
/// not depend on the pose (a segment's skin is rigid in its frame); levels cutting
/// several segments, the partition of the volume between segments, the whole-body
/// volume (where segments overlap at bent joints) and the mass properties do, a little.
pub fn measure_posed(
    model: &Model,
    pose: &Pose,
    shape: &Shape,
    options: &MeasureOptions,
) -> Result<Measurements, MeasureError> {
    check_options(options)?;
    check_state(model, pose, shape)?;
    let posed = PosedModel::new(model, pose, shape);
    let n = model.segments().len();
    let skins: Vec<Option<SegmentSkin>> = (0..n).map(|s| segment_skin(&posed, s)).collect();
    if skins.iter().all(Option::is_none) {
        return Err(MeasureError::NoSkin {
            model: model.name.clone(),
        });
    }
    let bones: Vec<Bone> = (0..n).map(|s| bone(&posed, s, skins[s].as_ref())).collect();

    let circumferences = model
        .measure_levels()
        .iter()
        .map(|level| circumference(&posed, level, &bones, &skins, options.section_step))
        .collect::<Result<Vec<_>, _>>()?;

    // The volume grid covers every segment's skin.
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    for (s, skin) in skins.iter().enumerate() {
        if let Some(skin) = skin {
            for x in skin.world_corners(&posed, s) {
                lo = lo.inf(&x.coords);
                hi = hi.sup(&x.coords);
            }
        }
    }
    let margin = Vector3::repeat(options.voxel);
    let grid = volume::VoxelGrid::covering(&(lo - margin), &(hi + margin), options.voxel);
    if grid.corners() > MAX_VOLUME_CORNERS {
        let fits = options.voxel * (grid.corners() as f64 / MAX_VOLUME_CORNERS as f64).cbrt();
        return Err(MeasureError::GridTooLarge {
            model: model.name.clone(),
            voxel: options.voxel,
            corners: grid.corners(),
            fits: (fits * 1e4).ceil() / 1e4,
        });
    }
    let references: Vec<Vector3<f64>> = (0..n).map(|s| posed.segment_frame(s).1).collect();
    let moments = volume::integrate(&posed, &grid, options.subsamples, &references);

    let base: Vec<f64> = model
        .segments()
        .iter()
        .map(|s| default_density(&s.name))
        .collect();
    let density_scale = match options.total_mass_kg {
        Some(total) => {
            let unscaled: f64 = moments
                .iter()
                .zip(&base)
                .map(|(m, d)| m.volume * 1e3 * d)
                .sum();
            if unscaled > 0.0 {
                total / unscaled
            } else {
                1.0
            }
        }
        None => 1.0,
    };
    let mut body_mass = 0.0;
    let mut body_moment = Vector3::zeros();
    let mut segments = Vec::with_capacity(n);
    for (s, (m, d)) in moments.iter().zip(&base).enumerate() {
        let density = d * density_scale;
        // kg/l × m³ → kg: 1 m³ = 1000 l.
        let mass = m.volume * 1e3 * density;
        let (rotation, origin) = posed.segment_frame(s);
        let centroid = m.centroid();
        body_mass += mass;
        body_moment += (origin + centroid) * mass;
        let inertia = rotation.transpose() * m.inertia_per_density() * rotation * (density * 1e3);
        let com = rotation.transpose() * centroid;
        segments.push(SegmentMeasurements {
            name: model.segments()[s].name.clone(),
            length_cm: (bones[s].end - bones[s].start).norm() * 100.0,
            length_to: bones[s].child.map(|c| model.segments()[c].name.clone()),
            volume_l: m.volume * 1e3,
            density_kg_l: density,
            mass_kg: mass,
            com_m: com.into(),
            inertia_kg_m2: rows(&inertia),
        });
    }
    let com = if body_mass > 0.0 {
        body_moment / body_mass
    } else {
        Vector3::zeros()
    };
    Ok(Measurements {
        model: model.name.clone(),
        voxel_m: options.voxel,
        subsamples: options.subsamples,
        section_step_m: options.section_step,
        body: BodyMeasurements {
            volume_l: moments.iter().map(|m| m.volume).sum::<f64>() * 1e3,
            mass_kg: body_mass,
            density_scale,
            com_m: com.into(),
        },
        segments,
        circumferences,
    })
}

fn rows(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|r| [m[(r, 0)], m[(r, 1)], m[(r, 2)]])
}

fn check_options(options: &MeasureOptions) -> Result<(), MeasureError> {
    for (option, value) in [
        ("voxel", options.voxel),
        ("section step", options.section_step),
    ] {
        if !(value.is_finite() && value >= MIN_STEP) {
            return Err(MeasureError::BadLength { option, value });
        }
    }
    if !(1..=MAX_SUBSAMPLES).contains(&options.subsamples) {
        return Err(MeasureError::BadSubsamples {
            value: options.subsamples,
        });
    }
    if let Some(value) = options.total_mass_kg {
        check_mass(value)?;
    }
    Ok(())
}

/// A total body mass must be a positive, finite number of kilograms.
pub fn check_mass(value: f64) -> Result<f64, MeasureError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(MeasureError::BadMass { value })
    }
}

fn check_state(model: &Model, pose: &Pose, shape: &Shape) -> Result<(), MeasureError> {
    let layout = model.layout();
    if shape.coefficients.len() != layout.shape_len() {
        return Err(MeasureError::ShapeLength {
            model: model.name.clone(),
            expected: layout.shape_len(),
            got: shape.coefficients.len(),
        });
    }
    if pose.angles.len() != layout.n_angles() {
        return Err(MeasureError::PoseLength {
            model: model.name.clone(),
            expected: layout.n_angles(),
            got: pose.angles.len(),
        });
    }
    let params = pose.to_params(shape);
    if let Some(i) = params.iter().position(|v| !v.is_finite()) {
        return Err(MeasureError::NotFinite {
            what: format!("parameter `{}`", layout.names()[i]),
        });
    }
    Ok(())
}

/// Segments per axis of a segment's bound that the coarse skin search samples at least.
const COARSE_DIVISIONS: f64 = 12.0;
/// Bounds of the coarse search's spacing, metres.
const COARSE_MIN_STEP: f64 = 0.001;
const COARSE_MAX_STEP: f64 = 0.01;
/// The most samples of one segment's coarse search (the spacing grows beyond).
const COARSE_MAX_SAMPLES: f64 = 2.0e6;
/// Spacing of the columns and of the steps along them where an end segment's reach is
/// searched, metres.
const REACH_STEP: f64 = 0.002;

/// One segment's skin `F_s ≥ L` found on a coarse lattice in its frame.
struct SegmentSkin {
    /// The box of the lattice points inside, grown by 1.5 spacings (segment frame, m).
    min: Vector3<f64>,
    max: Vector3<f64>,
    /// Lattice spacing, m.
    step: f64,
    /// The lattice points inside (segment frame, m).
    inside: Vec<Vector3<f64>>,
}

impl SegmentSkin {
    fn world_corners(&self, posed: &PosedModel, s: usize) -> [Point3<f64>; 8] {
        let (rotation, origin) = posed.segment_frame(s);
        std::array::from_fn(|c| {
            let y = Vector3::new(
                if c & 1 == 0 { self.min.x } else { self.max.x },
                if c & 2 == 0 { self.min.y } else { self.max.y },
                if c & 4 == 0 { self.min.z } else { self.max.z },
            );
            Point3::from(origin + rotation * y)
        })
    }
}

/// The world point of segment-frame point `y` of segment `s`.
fn world(posed: &PosedModel, s: usize, y: &Vector3<f64>) -> Point3<f64> {
    let (rotation, origin) = posed.segment_frame(s);
    Point3::from(origin + rotation * y)
}

/// Samples `F_s` over the segment's bound on a lattice fine enough for its thinnest
/// part (a twelfth of the bound's smallest extent, 1 to 10 mm); `None` when no sample
/// is inside.
fn segment_skin(posed: &PosedModel, s: usize) -> Option<SegmentSkin> {
    let (lo, hi) = posed.segment_bound(s)?;
    let extent = hi - lo;
    if !extent.iter().all(|e| e.is_finite()) {
        return None;
    }
    let mut step = (extent.min() / COARSE_DIVISIONS).clamp(COARSE_MIN_STEP, COARSE_MAX_STEP);
    let counts = |step: f64| extent.map(|e| (e / step).ceil() as usize + 1);
    while counts(step).iter().map(|&c| c as f64).product::<f64>() > COARSE_MAX_SAMPLES {
        step *= 1.25;
    }
    let n = counts(step);
    let inside: Vec<Vector3<f64>> = (0..n.z)
        .into_par_iter()
        .flat_map_iter(|k| {
            let mut found = Vec::new();
            for j in 0..n.y {
                for i in 0..n.x {
                    let y = lo + Vector3::new(i as f64, j as f64, k as f64) * step;
                    if posed.segment_field(s, &world(posed, s, &y)) >= LEVEL {
                        found.push(y);
                    }
                }
            }
            found
        })
        .collect();
    let first = *inside.first()?;
    let (min, max) = inside
        .iter()
        .fold((first, first), |(a, b), y| (a.inf(y), b.sup(y)));
    let grow = Vector3::repeat(1.5 * step);
    Some(SegmentSkin {
        min: min - grow,
        max: max + grow,
        step,
        inside,
    })
}

/// The child of `s` lying furthest along its bone axis (the first of equals).
fn main_child(posed: &PosedModel, s: usize) -> Option<usize> {
    let (rotation, origin) = posed.segment_frame(s);
    let axis = rotation.column(crate::skeleton::BONE_AXIS).into_owned();
    let along = |c: usize| (posed.joint_position(c).coords - origin).dot(&axis).abs();
    let joints = posed.model().skeleton().joints();
    (0..joints.len())
        .filter(|&c| joints[c].parent == Some(s))
        .fold(None, |best: Option<usize>, c| match best {
            Some(b) if along(b) >= along(c) => Some(b),
            _ => Some(c),
        })
}

/// The bone of segment `s` (see [`Bone`]); `skin` is needed for an end segment.
fn bone(posed: &PosedModel, s: usize, skin: Option<&SegmentSkin>) -> Bone {
    let (rotation, origin) = posed.segment_frame(s);
    let y_axis = rotation.column(crate::skeleton::BONE_AXIS).into_owned();
    let start = Point3::from(origin);
    if let Some(c) = main_child(posed, s) {
        let end = posed.joint_position(c);
        let sign = if (end - start).dot(&y_axis) < 0.0 {
            -1.0
        } else {
            1.0
        };
        return Bone {
            start,
            end,
            axis: y_axis * sign,
            child: Some(c),
        };
    }
    let Some(skin) = skin else {
        return Bone {
            start,
            end: start,
            axis: y_axis,
            child: None,
        };
    };
    let up = skin
        .inside
        .iter()
        .map(|y| y.y)
        .fold(f64::NEG_INFINITY, f64::max);
    let down = skin
        .inside
        .iter()
        .map(|y| -y.y)
        .fold(f64::NEG_INFINITY, f64::max);
    let sign = if up >= down { 1.0 } else { -1.0 };
    let reach = skin_reach(posed, s, skin, sign);
    Bone {
        start,
        end: start + y_axis * (sign * reach),
        axis: y_axis * sign,
        child: None,
    }
}

/// How far segment `s`'s skin reaches from its joint along `sign · y` (m): the highest
/// crossing of `F_s = L` over columns along the axis, `REACH_STEP` apart, near the top
/// of the coarse lattice's inside points, each crossing placed by linear interpolation.
fn skin_reach(posed: &PosedModel, s: usize, skin: &SegmentSkin, sign: f64) -> f64 {
    let top = skin
        .inside
        .iter()
        .map(|y| sign * y.y)
        .fold(f64::NEG_INFINITY, f64::max);
    let near = skin
        .inside
        .iter()
        .filter(|y| sign * y.y >= top - 2.0 * skin.step);
    let (mut lo, mut hi) = (
        Vector3::repeat(f64::INFINITY),
        Vector3::repeat(f64::NEG_INFINITY),
    );
    for y in near {
        lo = lo.inf(y);
        hi = hi.sup(y);
    }
    lo -= Vector3::repeat(skin.step);
    hi += Vector3::repeat(skin.step);
    let columns = |a: f64, b: f64| ((b - a) / REACH_STEP).ceil() as usize + 1;
    let (nx, nz) = (columns(lo.x, hi.x), columns(lo.z, hi.z));
    let steps = ((4.0 * skin.step) / REACH_STEP).ceil() as usize + 1;
    let value = |x: f64, t: f64, z: f64| {
        posed.segment_field(s, &world(posed, s, &Vector3::new(x, sign * t, z))) - LEVEL
    };
    (0..nz)
        .into_par_iter()
        .map(|k| {
            let z = lo.z + k as f64 * REACH_STEP;
            let mut best = f64::NEG_INFINITY;
            for i in 0..nx {
                let x = lo.x + i as f64 * REACH_STEP;
                let mut t = top + 2.0 * skin.step;
                let mut above = value(x, t, z);
                for _ in 0..steps {
                    let below = value(x, t - REACH_STEP, z);
                    if below >= 0.0 {
                        let crossing = if above < 0.0 {
                            t - REACH_STEP + REACH_STEP * below / (below - above)
                        } else {
                            t
                        };
                        best = best.max(crossing);
                        break;
                    }
                    t -= REACH_STEP;
                    above = below;
                }
            }
            best
        })
        .reduce(|| f64::NEG_INFINITY, f64::max)
        .max(top)
}

/// The plane of a level: through the point at `at` of the segment's bone, perpendicular
/// to the bone axis, with in-plane axes the segment's local x and z.
fn plane_of(posed: &PosedModel, bone: &Bone, s: usize, at: f64) -> SectionPlane {
    let (rotation, _) = posed.segment_frame(s);
    SectionPlane {
        origin: bone.point(at),
        normal: bone.axis,
        u: rotation.column(0).into_owned(),
        v: rotation.column(2).into_owned(),
    }
}

/// The plane of `level` in `posed` (for cutting other skins, e.g. a scanned mesh,
/// where the model measures): perpendicular to the bone of the level's segment through
/// the point at fraction `at` of it; the plane's origin is that bone point.
pub fn level_plane(posed: &PosedModel, level: &MeasureLevel) -> SectionPlane {
    let s = level.segment;
    let skin = match main_child(posed, s) {
        Some(_) => None,
        None => segment_skin(posed, s),
    };
    let b = bone(posed, s, skin.as_ref());
    plane_of(posed, &b, s, level.at)
}

/// The outlines of `max_{s ∈ segments} F_s = L` in `plane`, traced on a grid of `step`
/// over the part of the plane the segments' skin boxes reach.
fn skin_outlines(
    posed: &PosedModel,
    plane: &SectionPlane,
    segments: &[usize],
    skins: &[Option<SegmentSkin>],
    step: f64,
    level: &str,
) -> Result<Vec<Outline>, MeasureError> {
    let mut lo = Point2::new(f64::INFINITY, f64::INFINITY);
    let mut hi = Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
    for &s in segments {
        let Some(skin) = &skins[s] else { continue };
        let corners = skin.world_corners(posed, s);
        let sides = corners.iter().map(|x| plane.distance(x));
        let (below, above) = sides.fold((false, false), |(b, a), d| (b || d <= 0.0, a || d >= 0.0));
        if !(below && above) {
            continue;
        }
        for x in &corners {
            let p = plane.to_plane(x);
            lo = lo.inf(&p);
            hi = hi.sup(&p);
        }
    }
    if lo.x > hi.x {
        return Ok(Vec::new());
    }
    let na = ((hi.x - lo.x) / step).ceil() as usize + 1;
    let nb = ((hi.y - lo.y) / step).ceil() as usize + 1;
    let samples = (na as u64).saturating_mul(nb as u64);
    if samples > MAX_SECTION_SAMPLES {
        return Err(MeasureError::SectionTooLarge {
            level: level.to_string(),
            step,
            samples,
        });
    }
    let values: Vec<f64> = (0..nb)
        .into_par_iter()
        .flat_map_iter(|j| {
            (0..na).map(move |i| {
                let x =
                    plane.to_world(&Point2::new(lo.x + i as f64 * step, lo.y + j as f64 * step));
                segments
                    .iter()
                    .map(|&s| posed.segment_field(s, &x))
                    .fold(0.0, f64::max)
                    - LEVEL
            })
        })
        .collect();
    Ok(section::trace_outlines(&SectionGrid {
        start: lo,
        step,
        size: (na, nb),
        values,
    }))
}

fn circumference(
    posed: &PosedModel,
    level: &MeasureLevel,
    bones: &[Bone],
    skins: &[Option<SegmentSkin>],
    step: f64,
) -> Result<Circumference, MeasureError> {
    let model = posed.model();
    let name = |s: usize| model.segments()[s].name.clone();
    let plane = plane_of(posed, &bones[level.segment], level.segment, level.at);
    let outlines = skin_outlines(posed, &plane, &level.with, skins, step, &level.name)?;
    let outline = section::enclosing_outline(&outlines, &Point2::origin(), level.with.len() > 1)
        .ok_or_else(|| MeasureError::NoSection {
            level: level.name.clone(),
            segment: name(level.segment),
            at: level.at,
        })?;
    Ok(Circumference {
        name: level.name.clone(),
        segment: name(level.segment),
        at: level.at,
        with: level.with.iter().map(|&s| name(s)).collect(),
        circumference_cm: section::tape_length(outline) * 100.0,
        contour_cm: section::perimeter(outline) * 100.0,
        area_cm2: section::area(outline) * 1e4,
        breadth_cm: section::extent(outline, 0) * 100.0,
        depth_cm: section::extent(outline, 1) * 100.0,
    })
}

#[cfg(test)]
mod tests;
