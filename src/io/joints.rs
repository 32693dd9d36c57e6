//! Joint centres per frame for biomechanics tools: TRC (the marker layout OpenSim and
//! Pose2Sim read) and CSV. The same joint centres in C3D, in millimetres, are written by
//! [`super::c3d::write_c3d`].
//!
//! Both hold, per frame, every joint centre of the fitted model in **metres**, in a
//! **y-up** right-handed frame: a z-up capture world's (x, y, z) is written as
//! (x, z, −y) ([`super::motion::y_up_from_world`]); a y-up world as it is. Frame `k`
//! (from 1 in TRC, as OpenSim numbers them) is at time `k / fps` seconds from the first.
//!
//! TRC, tab-separated, as Pose2Sim writes it:
//!
//! ```text
//! PathFileType  4  (X/Y/Z)  joints.trc
//! DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
//! 25  25  20  19  m  25  1  20
//! Frame#  Time  pelvis      abdomen     …
//!               X1  Y1  Z1  X2  Y2  Z2  …
//! 1  0.000000  0.012  0.951  -0.003  …
//! ```
//!
//! CSV: a header `frame,time_s,<joint>_x,<joint>_y,<joint>_z,…` and one row per frame, the
//! frame named as in the capture.

use std::path::Path;

use super::motion::{Motion, check_motion, y_up_from_world};
use super::{IoError, write_atomic};
use crate::model::Model;

/// Joint centres of every frame in the export frame (metres, y up), per frame in joint
/// order; shared with the C3D writer ([`super::c3d`]).
pub(crate) fn exported_positions(model: &Model, motion: &Motion) -> Vec<Vec<[f64; 3]>> {
    let turn = y_up_from_world(model.up());
    (0..motion.frames.len())
        .map(|k| {
            motion
                .joint_positions(model, k)
                .iter()
                .map(|p| (turn * p.coords).into())
                .collect()
        })
        .collect()
}

/// Writes `path` as a TRC file of every joint centre (module documentation).
pub fn write_trc(path: &Path, model: &Model, motion: &Motion) -> Result<(), IoError> {
    check_motion(path, model, motion)?;
    let joints = model.skeleton().joints();
    let positions = exported_positions(model, motion);
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "joints.trc".into());
    let n = positions.len();
    write_atomic(path, |out| {
        writeln!(out, "PathFileType\t4\t(X/Y/Z)\t{file_name}")?;
        writeln!(
            out,
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames"
        )?;
        let rate = motion.fps;
        writeln!(
            out,
            "{rate}\t{rate}\t{n}\t{}\tm\t{rate}\t1\t{n}",
            joints.len()
        )?;
        write!(out, "Frame#\tTime")?;
        for j in joints {
            write!(out, "\t{}\t\t", j.name)?;
        }
        writeln!(out)?;
        write!(out, "\t")?;
        for k in 1..=joints.len() {
            write!(out, "\tX{k}\tY{k}\tZ{k}")?;
        }
        writeln!(out)?;
        for (f, frame) in positions.iter().enumerate() {
            write!(out, "{}\t{:.6}", f + 1, f as f64 / rate)?;
            for p in frame {
                write!(out, "\t{:.6}\t{:.6}\t{:.6}", p[0], p[1], p[2])?;
            }
            writeln!(out)?;
        }
        Ok(())
    })
}

/// Writes `path` as CSV of every joint centre (module documentation).
pub fn write_csv(path: &Path, model: &Model, motion: &Motion) -> Result<(), IoError> {
    check_motion(path, model, motion)?;
    let joints = model.skeleton().joints();
    let positions = exported_positions(model, motion);
    write_atomic(path, |out| {
        write!(out, "frame,time_s")?;
        for j in joints {
            write!(out, ",{0}_x,{0}_y,{0}_z", j.name)?;
        }
        writeln!(out)?;
        for (f, (frame, (name, _))) in positions.iter().zip(&motion.frames).enumerate() {
            write!(out, "{name},{:.6}", f as f64 / motion.fps)?;
            for p in frame {
                write!(out, ",{:.6},{:.6},{:.6}", p[0], p[1], p[2])?;
            }
            writeln!(out)?;
        }
        Ok(())
    })
}
