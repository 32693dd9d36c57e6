//! BVH (Biovision Hierarchy) motion files: the fitted skeleton and one pose per frame,
//! for Blender, MotionBuilder and every other tool that reads motion capture.
//!
//! Written by hand: the format is a page of text, and the Rust BVH crates date from 2019
//! (the tests read the files back with one of them, `bvh_anim`).
//!
//! # Units and axes
//!
//! * Lengths in **centimetres**, angles in **degrees**.
//! * **y up**. A z-up capture world (`model.up() == Axis::Z`, the public datasets) is
//!   turned onto y up by `(x, y, z) → (x, z, −y)`, a rotation of −90° about x; a y-up
//!   world is written unchanged. Either way the model's front (the +z of its file, a
//!   z-up world's −y) is the file's +z, so Blender's default "−Z Forward" import shows
//!   the body facing the front view.
//!
//! # Hierarchy
//!
//! One `JOINT` per skeleton joint, in the skeleton's tree. The rest pose of the file
//! (every channel zero) is the model's rest pose with the **fitted shape**
//! (`motion.shape`): every joint frame is axis-aligned with the file's axes there, and a
//! joint's `OFFSET` is its rest position minus its parent's, i.e. the translation of
//! `parent⁻¹ · child` of the rest-pose world frames turned into the file's axes. The
//! root's `OFFSET` is zero: its position channels are its absolute position, which every
//! reader agrees on. A leaf joint ends in an `End Site` along its segment's bone axis,
//! to the segment's metaball centre farthest from the joint (5 cm when that is under
//! 1 cm).
//!
//! # Channels
//!
//! The root has `Xposition Yposition Zposition Zrotation Xrotation Yrotation`, every
//! other joint `Zrotation Xrotation Yrotation`: the local rotation is
//! `R = Rz(γ) · Rx(α) · Ry(β)`, applied as listed, and a joint's world frame is
//! `parent_world · T(OFFSET) · R`. Per frame, `R` is the rotation of
//! `parent_world⁻¹ · joint_world` with each joint's rest orientation taken out
//! (`R = Q_parent · R_parent⁻¹ · R_joint · Q_joint⁻¹`, `Q` the rest-pose world
//! rotations), decomposed exactly, so `OFFSET`s and channels reproduce the captured
//! joint positions. Angles are unwrapped across frames (no 360° jumps). `Frame Time` is
//! `1 / fps`.
//!
//! # Importing into Blender
//!
//! File → Import → Motion Capture (.bvh), with the default "Y Up" and "−Z Forward";
//! set Scale to 0.01 to get metres (Blender's unit) from the file's centimetres.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{Isometry3, Rotation3, UnitQuaternion, Vector3};

use super::motion::{Motion, check_motion, y_up_from_world, y_up_joint_frames};
use super::{IoError, write_atomic};
use crate::field::PosedModel;
use crate::model::Model;
use crate::skeleton::{Axis, BONE_AXIS, euler_angles};

/// Centimetres per metre: BVH lengths are centimetres.
const CM_PER_M: f64 = 100.0;
/// Length of an `End Site` where the segment's metaballs give none, metres.
const DEFAULT_END_SITE: f64 = 0.05;
/// The shortest `End Site` taken from the metaballs, metres.
const MIN_END_SITE: f64 = 0.01;
/// The rotation channel order of every joint: `R = Rz · Rx · Ry`.
const ROTATION_ORDER: [Axis; 3] = [Axis::Z, Axis::X, Axis::Y];

/// Writes `motion` of `model` as a BVH file (centimetres, degrees, y up); see the module
/// documentation for the layout. Errors name `path`: a motion without frames, a frame
/// rate that is not a positive number, poses or shape of another model, or the file
/// system refusing the write.
pub fn write_bvh(path: &Path, model: &Model, motion: &Motion) -> Result<(), IoError> {
    check_motion(path, model, motion)?;
    let rig = Rig::new(model, motion);
    let mut text = String::new();
    write_hierarchy(&mut text, model, &rig);
    write_motion(&mut text, model, motion, &rig);
    write_atomic(path, |out| out.write_all(text.as_bytes()))
}

/// The fitted skeleton in the file's rest pose: rest orientations `Q` (y-up world),
/// `OFFSET`s and `End Site`s (centimetres, file axes).
struct Rig {
    rest_rotation: Vec<UnitQuaternion<f64>>,
    offset: Vec<Vector3<f64>>,
    end_site: Vec<Vector3<f64>>,
    children: Vec<Vec<usize>>,
}

impl Rig {
    fn new(model: &Model, motion: &Motion) -> Rig {
        let joints = model.skeleton().joints();
        let turn = y_up_from_world(model.up());
        let posed = PosedModel::new(model, &model.rest_pose(), &motion.shape);
        let frames = &posed.skeleton().world_from_joint;
        let mut children = vec![Vec::new(); joints.len()];
        for (j, joint) in joints.iter().enumerate() {
            if let Some(p) = joint.parent {
                children[p].push(j);
            }
        }
        let rest_rotation: Vec<UnitQuaternion<f64>> = frames
            .iter()
            .map(|f| UnitQuaternion::from_rotation_matrix(&turn) * f.rotation)
            .collect();
        let offset = joints
            .iter()
            .enumerate()
            .map(|(j, joint)| match joint.parent {
                Some(p) => {
                    let local = (frames[p].inverse() * frames[j]).translation.vector;
                    rest_rotation[p] * local * CM_PER_M
                }
                None => Vector3::zeros(),
            })
            .collect();
        let end_site = (0..joints.len())
            .map(|j| {
                rest_rotation[j] * Vector3::y() * (end_site_length(model, &posed, j) * CM_PER_M)
            })
            .collect();
        Rig {
            rest_rotation,
            offset,
            end_site,
            children,
        }
    }

    /// The local rotation of every joint in one frame, from the y-up world frames.
    fn local_rotations(&self, frames: &[Isometry3<f64>], model: &Model) -> Vec<Rotation3<f64>> {
        model
            .skeleton()
            .joints()
            .iter()
            .enumerate()
            .map(|(j, joint)| {
                let own = frames[j].rotation * self.rest_rotation[j].inverse();
                let local = match joint.parent {
                    Some(p) => {
                        (frames[p].rotation * self.rest_rotation[p].inverse()).inverse() * own
                    }
                    None => own,
                };
                local.to_rotation_matrix()
            })
            .collect()
    }
}

/// Where along its bone axis segment `j`'s metaball centre farthest from the joint
/// lies (metres, signed, fitted shape): where the segment's flesh ends, give or take its
/// radius; 5 cm when that is under a centimetre (no metaballs, or all at the joint).
fn end_site_length(model: &Model, posed: &PosedModel, j: usize) -> f64 {
    let along = posed.segment_scale(j)[BONE_AXIS];
    let farthest = model.primitives()[model.segments()[j].primitives.clone()]
        .iter()
        .map(|m| m.centre()[BONE_AXIS] * along)
        .fold(0.0, |far: f64, y| if y.abs() > far.abs() { y } else { far });
    if farthest.abs() > MIN_END_SITE {
        farthest
    } else {
        DEFAULT_END_SITE
    }
}

/// A BVH name: joint names with whitespace would split into two tokens.
fn bvh_name(name: &str) -> String {
    name.split_whitespace().collect::<Vec<_>>().join("_")
}

/// A number as written: six decimals, without a sign on zero.
fn decimal(v: f64) -> String {
    format!("{:.6}", (v * 1e6).round() / 1e6 + 0.0)
}

fn write_vector(text: &mut String, v: &Vector3<f64>) {
    let _ = write!(text, "{} {} {}", decimal(v.x), decimal(v.y), decimal(v.z));
}

fn write_hierarchy(text: &mut String, model: &Model, rig: &Rig) {
    text.push_str("HIERARCHY\n");
    write_joint(text, model, rig, 0, 0);
}

fn write_joint(text: &mut String, model: &Model, rig: &Rig, j: usize, depth: usize) {
    let joint = &model.skeleton().joints()[j];
    let pad = "\t".repeat(depth);
    let keyword = if joint.parent.is_none() {
        "ROOT"
    } else {
        "JOINT"
    };
    let _ = writeln!(text, "{pad}{keyword} {}\n{pad}{{", bvh_name(&joint.name));
    let _ = write!(text, "{pad}\tOFFSET ");
    write_vector(text, &rig.offset[j]);
    text.push('\n');
    let rotations = ROTATION_ORDER.map(|a| format!("{}rotation", a.letter().to_ascii_uppercase()));
    let rotations = rotations.join(" ");
    if joint.parent.is_none() {
        let _ = writeln!(
            text,
            "{pad}\tCHANNELS 6 Xposition Yposition Zposition {rotations}"
        );
    } else {
        let _ = writeln!(text, "{pad}\tCHANNELS 3 {rotations}");
    }
    for &c in &rig.children[j] {
        write_joint(text, model, rig, c, depth + 1);
    }
    if rig.children[j].is_empty() {
        let _ = write!(text, "{pad}\tEnd Site\n{pad}\t{{\n{pad}\t\tOFFSET ");
        write_vector(text, &rig.end_site[j]);
        let _ = writeln!(text, "\n{pad}\t}}");
    }
    let _ = writeln!(text, "{pad}}}");
}

/// Joints in the order their channels appear in a frame: depth first, as written.
fn channel_order(rig: &Rig) -> Vec<usize> {
    let mut order = Vec::with_capacity(rig.children.len());
    let mut stack = vec![0];
    while let Some(j) = stack.pop() {
        order.push(j);
        stack.extend(rig.children[j].iter().rev());
    }
    order
}

fn write_motion(text: &mut String, model: &Model, motion: &Motion, rig: &Rig) {
    let _ = writeln!(
        text,
        "MOTION\nFrames: {}\nFrame Time: {:.9}",
        motion.frames.len(),
        1.0 / motion.fps
    );
    let order = channel_order(rig);
    let mut previous: Option<Vec<[f64; 3]>> = None;
    for k in 0..motion.frames.len() {
        let frames = y_up_joint_frames(model, motion, k);
        let angles: Vec<[f64; 3]> = rig
            .local_rotations(&frames, model)
            .iter()
            .enumerate()
            .map(|(j, r)| {
                let degrees = zxy_degrees(r);
                match &previous {
                    Some(p) => unwrapped(degrees, p[j]),
                    None => degrees,
                }
            })
            .collect();
        let root = frames[0].translation.vector * CM_PER_M;
        write_vector(text, &root);
        for &j in &order {
            for a in angles[j] {
                let _ = write!(text, " {}", decimal(a));
            }
        }
        text.push('\n');
        previous = Some(angles);
    }
}

/// `r = Rz(γ) · Rx(α) · Ry(β)` as `[γ, α, β]`, degrees.
fn zxy_degrees(r: &Rotation3<f64>) -> [f64; 3] {
    euler_angles(ROTATION_ORDER, r)
        .unwrap_or_else(|| unreachable!("the channel axes are distinct"))
        .map(f64::to_degrees)
}

/// Each angle moved by a multiple of 360° to lie within 180° of the previous frame's.
fn unwrapped(angles: [f64; 3], previous: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| {
        let turns = ((previous[i] - angles[i]) / 360.0).round();
        angles[i] + 360.0 * turns
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::Pose;

    fn still(model: &Model, frames: usize, fps: f64) -> Motion {
        Motion {
            shape: model.neutral_shape(),
            frames: (0..frames)
                .map(|k| (format!("{k:06}"), model.rest_pose()))
                .collect(),
            fps,
        }
    }

    #[test]
    fn the_rest_pose_has_zero_rotations_and_offsets_add_up() {
        let model = Model::quadruped().with_up(Axis::Z);
        let motion = still(&model, 1, 25.0);
        let rig = Rig::new(&model, &motion);
        let frames = y_up_joint_frames(&model, &motion, 0);
        for r in rig.local_rotations(&frames, &model) {
            assert!((r.matrix() - nalgebra::Matrix3::identity()).amax() < 1e-12);
        }
        for (j, joint) in model.skeleton().joints().iter().enumerate() {
            if let Some(p) = joint.parent {
                let d = (frames[j].translation.vector - frames[p].translation.vector) * CM_PER_M
                    - rig.offset[j];
                assert!(d.norm() < 1e-9, "{}", joint.name);
            }
        }
    }

    #[test]
    fn unwrapping_keeps_angles_continuous() {
        let a = unwrapped([-179.0, 10.0, 181.0], [179.0, 370.0, -178.0]);
        assert_eq!(a, [181.0, 370.0, 181.0 - 360.0]);
    }

    #[test]
    fn bad_motions_are_format_errors_naming_the_file() {
        let model = Model::human();
        let dir = std::env::temp_dir().join(format!("softcap-bvh-bad-{}", std::process::id()));
        let path = &dir.join("walk.bvh");
        let mut bad = vec![still(&model, 0, 30.0), still(&model, 2, 0.0)];
        bad.push(still(&model, 2, f64::NAN));
        let mut short = still(&model, 2, 30.0);
        short.frames[1].1 = Pose {
            translation: Vector3::zeros(),
            angles: vec![0.0; 3],
        };
        bad.push(short);
        let mut infinite = still(&model, 2, 30.0);
        infinite.frames[0].1.translation.x = f64::INFINITY;
        bad.push(infinite);
        for motion in bad {
            match write_bvh(path, &model, &motion) {
                Err(IoError::Format { path: p, .. }) => assert_eq!(&p, path),
                other => panic!("expected a format error, got {other:?}"),
            }
        }
        assert!(!path.exists());
    }
}
