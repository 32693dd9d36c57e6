//! Joint centres per frame as a C3D file (`joints.c3d`), the binary motion-capture format
//! of biomechanics tools (Visual3D, OpenSim, Mokka, ezc3d).
//!
//! The file holds one 3-D point per model joint, labelled with the joint's name, and one
//! frame per captured frame at `POINT:RATE` = the motion's frame rate (frames numbered from
//! 1; frame `k` is at `(k − 1) / fps` seconds).
//!
//! **Units: millimetres** (`POINT:UNITS` = `mm`). The C3D specification makes millimetres
//! the default every reader can rely on (tools read `UNITS` as documentation and many assume
//! mm); positions are stored as 32-bit floats, so millimetres lose nothing against metres
//! (resolution below 0.001 mm within 10 m of the origin). **Axes: y up, right-handed**, as
//! the TRC export: a z-up capture world's (x, y, z) is written as (x, z, −y)
//! ([`super::motion::y_up_from_world`]); a y-up world as it is. `POINT:X_SCREEN` = `+X` and
//! `POINT:Y_SCREEN` = `+Y` tell viewers which axis is up.
//!
//! Layout (written here byte by byte): 512-byte blocks; the header in block 1, the
//! parameter section from block 2 and the point data after it, on Intel (little-endian)
//! processor type 84. Point data are floats (`POINT:SCALE` = −1): per frame and point x, y,
//! z and a fourth word of 0 (residual 0, no camera mask: a computed point, not a measured
//! one). Parameters: `POINT` (`USED`, `FRAMES`, `DATA_START`, `SCALE`, `RATE`, `UNITS`,
//! `LABELS`, `DESCRIPTIONS`, `X_SCREEN`, `Y_SCREEN`), `ANALOG` (`USED` = 0, `RATE`) and
//! `MANUFACTURER` (`COMPANY`, `SOFTWARE`, `VERSION_LABEL`). No analog channels, events or
//! force plates. (The `c3dio` crate's writer only writes to a path, not atomically, so
//! the bytes are made here and written through [`write_atomic`].)
//!
//! Limits of the format that the writer checks (an error names the file): at most 255
//! joints (one `LABELS` parameter), 65 535 frames (16-bit frame numbers) and labels of
//! 1–127 printable ASCII characters without leading or trailing spaces. The specification
//! advises labels of 16 characters or fewer; longer ones are written as they are.

use std::path::Path;

use super::joints::exported_positions;
use super::motion::{Motion, check_motion};
use super::{IoError, write_atomic};
use crate::model::Model;

/// Bytes in a C3D block.
const BLOCK: usize = 512;
/// Intel processor (little-endian integers, IEEE floats), the parameter section's 4th byte.
const PROCESSOR_INTEL: u8 = 84;
/// Longest label written: a parameter dimension in the original (signed) C3D format.
pub const MAX_LABEL_LEN: usize = 127;
/// Most joints one `POINT:LABELS` parameter can name.
pub const MAX_POINTS: usize = 255;
/// Most frames the header's 16-bit frame numbers can count.
pub const MAX_FRAMES: usize = u16::MAX as usize;
/// Millimetres per metre: the file is in millimetres, softcap in metres.
const MM_PER_M: f64 = 1000.0;

/// Writes `path` as a C3D file of every joint centre, millimetres, y up (module
/// documentation).
pub fn write_c3d(path: &Path, model: &Model, motion: &Motion) -> Result<(), IoError> {
    check_motion(path, model, motion)?;
    let labels: Vec<&str> = model
        .skeleton()
        .joints()
        .iter()
        .map(|j| j.name.as_str())
        .collect();
    let rate = motion.fps as f32;
    let positions: Vec<Vec<[f32; 3]>> = exported_positions(model, motion)
        .iter()
        .map(|frame| {
            frame
                .iter()
                .map(|p| p.map(|v| (v * MM_PER_M) as f32))
                .collect()
        })
        .collect();
    let bytes = c3d_bytes(&labels, rate, &positions).map_err(|m| IoError::format(path, m))?;
    write_atomic(path, |out| out.write_all(&bytes))
}

/// The whole C3D file of `positions` (per frame, one point per label, millimetres) at
/// `rate` frames per second; the message says what the format cannot hold.
pub(crate) fn c3d_bytes(
    labels: &[&str],
    rate: f32,
    positions: &[Vec<[f32; 3]>],
) -> Result<Vec<u8>, String> {
    check_labels(labels)?;
    let frames = positions.len();
    if frames == 0 || frames > MAX_FRAMES {
        return Err(format!(
            "C3D holds 1 to {MAX_FRAMES} frames, the motion has {frames}"
        ));
    }
    if !(rate.is_finite() && rate > 0.0) {
        return Err(format!("frame rate {rate} is not a positive 32-bit float"));
    }
    for (k, frame) in positions.iter().enumerate() {
        if frame.len() != labels.len() {
            return Err(format!(
                "frame {k} has {} points, {} labels",
                frame.len(),
                labels.len()
            ));
        }
        if let Some(j) = frame.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(format!(
                "frame {k}: joint `{}` is not a finite 32-bit position in millimetres",
                labels[j]
            ));
        }
    }
    let n = labels.len() as u16;
    let frames16 = frames as u16;

    // The parameter section, whose length gives the data's first block.
    let width = labels.iter().map(|l| l.len()).max().unwrap_or(1).max(1);
    let description = "joint centre";
    let mut params = Parameters::default();
    params.group(1, "POINT", "3-D point parameters");
    params.param(1, "USED", Value::Int(&[n]), "number of points");
    params.param(1, "FRAMES", Value::Int(&[frames16]), "number of frames");
    // DATA_START is filled in below, once the section's length is known.
    let data_start_at = params.param(1, "DATA_START", Value::Int(&[0]), "first data block");
    params.param(1, "SCALE", Value::Float(&[-1.0]), "negative: float data");
    params.param(1, "RATE", Value::Float(&[rate]), "frames per second");
    params.param(1, "UNITS", Value::Text(&["mm"]), "units of the points");
    params.param(1, "LABELS", Value::Texts(labels, width), "joint names");
    let descriptions = vec![description; labels.len()];
    params.param(
        1,
        "DESCRIPTIONS",
        Value::Texts(&descriptions, description.len()),
        "what each point is",
    );
    params.param(1, "X_SCREEN", Value::Text(&["+X"]), "screen right");
    params.param(1, "Y_SCREEN", Value::Text(&["+Y"]), "screen up");
    params.group(2, "ANALOG", "analog channels");
    params.param(2, "USED", Value::Int(&[0]), "number of channels");
    params.param(2, "RATE", Value::Float(&[rate]), "samples per second");
    params.group(3, "MANUFACTURER", "the software that wrote the file");
    params.param(3, "COMPANY", Value::Text(&["softcap"]), "");
    params.param(3, "SOFTWARE", Value::Text(&["softcap"]), "");
    params.param(
        3,
        "VERSION_LABEL",
        Value::Text(&[env!("CARGO_PKG_VERSION")]),
        "",
    );
    let mut section = params.finish();
    let param_blocks = section.len() / BLOCK;
    if param_blocks > u8::MAX as usize {
        return Err("the parameter section is longer than 255 blocks".into());
    }
    section[2] = param_blocks as u8;
    let data_start = (2 + param_blocks) as u16;
    section[data_start_at..data_start_at + 2].copy_from_slice(&data_start.to_le_bytes());

    let mut file = Vec::with_capacity(BLOCK * (1 + param_blocks) + frames * labels.len() * 16);
    file.extend_from_slice(&header(n, frames16, data_start, rate));
    file.extend_from_slice(&section);
    for frame in positions {
        for p in frame {
            for v in p {
                file.extend_from_slice(&v.to_le_bytes());
            }
            // Residual 0 and no cameras: a valid, computed point.
            file.extend_from_slice(&0f32.to_le_bytes());
        }
    }
    let padding = (BLOCK - file.len() % BLOCK) % BLOCK;
    file.resize(file.len() + padding, 0);
    Ok(file)
}

/// The 512-byte header block (16-bit words, Intel byte order).
fn header(points: u16, frames: u16, data_start: u16, rate: f32) -> [u8; BLOCK] {
    let mut h = [0u8; BLOCK];
    h[0] = 2; // the parameter section's first block
    h[1] = 0x50; // the C3D key
    let mut word = |index: usize, bytes: &[u8]| {
        let at = 2 * (index - 1);
        h[at..at + bytes.len()].copy_from_slice(bytes);
    };
    word(2, &points.to_le_bytes());
    word(3, &0u16.to_le_bytes()); // analog samples per frame, all channels
    word(4, &1u16.to_le_bytes()); // first frame
    word(5, &frames.to_le_bytes()); // last frame
    word(6, &0u16.to_le_bytes()); // maximum interpolation gap
    word(7, &(-1f32).to_le_bytes()); // scale, words 7–8: negative for float data
    word(9, &data_start.to_le_bytes());
    word(10, &0u16.to_le_bytes()); // analog samples per frame, per channel
    word(11, &rate.to_le_bytes()); // frame rate, words 11–12
    h
}

/// Labels C3D readers all take: 1 to 127 printable ASCII characters, no space at either
/// end (readers trim them), at most 255 of them, all different.
fn check_labels(labels: &[&str]) -> Result<(), String> {
    if labels.is_empty() || labels.len() > MAX_POINTS {
        return Err(format!(
            "C3D holds 1 to {MAX_POINTS} points, the model has {} joints",
            labels.len()
        ));
    }
    for (k, label) in labels.iter().enumerate() {
        let printable = label.bytes().all(|b| (0x20..0x7f).contains(&b));
        if label.is_empty() || label.len() > MAX_LABEL_LEN || !printable || label.trim() != *label {
            return Err(format!(
                "joint name `{label}` cannot be a C3D label (1 to {MAX_LABEL_LEN} printable \
                 ASCII characters, no space at either end)"
            ));
        }
        if labels[..k].contains(label) {
            return Err(format!("joint name `{label}` appears twice"));
        }
    }
    Ok(())
}

/// A parameter's value, as C3D types it.
enum Value<'a> {
    /// 16-bit integers (C3D type 2), written as unsigned where the format counts.
    Int(&'a [u16]),
    /// 32-bit floats (type 4).
    Float(&'a [f32]),
    /// One string (type −1, one dimension: its length).
    Text(&'a [&'a str]),
    /// Strings space-padded to `width` (type −1, dimensions width × count).
    Texts(&'a [&'a str], usize),
}

/// The parameter section being written: records back to back, each pointing to the next.
#[derive(Default)]
struct Parameters {
    bytes: Vec<u8>,
}

impl Parameters {
    /// Adds group `id` (a positive number; stored negated).
    fn group(&mut self, id: i8, name: &str, description: &str) {
        self.bytes.push(name.len() as u8);
        self.bytes.push((-id) as u8);
        self.bytes.extend_from_slice(name.as_bytes());
        // From this offset word to the next record: the word, the description's length
        // byte and the description.
        let next = 2 + 1 + description.len();
        self.bytes.extend_from_slice(&(next as u16).to_le_bytes());
        self.bytes.push(description.len() as u8);
        self.bytes.extend_from_slice(description.as_bytes());
    }

    /// Adds a parameter of group `group`; returns the offset (from the section's start)
    /// of its data.
    fn param(&mut self, group: i8, name: &str, value: Value, description: &str) -> usize {
        let (kind, dims, data): (i8, Vec<u8>, Vec<u8>) = match value {
            Value::Int(v) => (
                2,
                scalar_or_vector(v.len()),
                v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            ),
            Value::Float(v) => (
                4,
                scalar_or_vector(v.len()),
                v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            ),
            Value::Text(v) => (-1, vec![v[0].len() as u8], v[0].as_bytes().to_vec()),
            Value::Texts(v, width) => {
                let mut data = Vec::with_capacity(width * v.len());
                for s in v {
                    data.extend_from_slice(s.as_bytes());
                    data.resize(data.len() + width - s.len(), b' ');
                }
                (-1, vec![width as u8, v.len() as u8], data)
            }
        };
        self.bytes.push(name.len() as u8);
        self.bytes.push(group as u8);
        self.bytes.extend_from_slice(name.as_bytes());
        let next = 2 + 1 + 1 + dims.len() + data.len() + 1 + description.len();
        self.bytes.extend_from_slice(&(next as u16).to_le_bytes());
        self.bytes.push(kind as u8);
        self.bytes.push(dims.len() as u8);
        self.bytes.extend_from_slice(&dims);
        let at = 4 + self.bytes.len();
        self.bytes.extend_from_slice(&data);
        self.bytes.push(description.len() as u8);
        self.bytes.extend_from_slice(description.as_bytes());
        at
    }

    /// The section: its 4-byte start (block count at byte 2, to be set), the records, a
    /// record of zero name length ending them, padded with zeros to whole blocks.
    fn finish(self) -> Vec<u8> {
        let mut section = vec![1, 0x50, 0, PROCESSOR_INTEL];
        section.extend_from_slice(&self.bytes);
        section.extend_from_slice(&[0, 0]);
        let padding = (BLOCK - section.len() % BLOCK) % BLOCK;
        section.resize(section.len() + padding, 0);
        section
    }
}

/// Dimensions of `len` numbers: none for a scalar, else one.
fn scalar_or_vector(len: usize) -> Vec<u8> {
    if len == 1 {
        Vec::new()
    } else {
        vec![len as u8]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(frames: usize) -> Vec<Vec<[f32; 3]>> {
        (0..frames)
            .map(|k| {
                (0..3)
                    .map(|j| [k as f32, 1000.0 + j as f32, -0.5 * k as f32])
                    .collect()
            })
            .collect()
    }

    #[test]
    fn header_and_sections_sit_on_block_boundaries() {
        let bytes = c3d_bytes(&["pelvis", "l_thigh", "r_thigh"], 25.0, &sample(4)).unwrap();
        assert_eq!(bytes.len() % BLOCK, 0);
        assert_eq!((bytes[0], bytes[1]), (2, 0x50));
        let param_blocks = bytes[BLOCK + 2] as usize;
        assert_eq!(
            &bytes[BLOCK..BLOCK + 4],
            &[1, 0x50, param_blocks as u8, PROCESSOR_INTEL]
        );
        let word = |i: usize| u16::from_le_bytes([bytes[2 * i - 2], bytes[2 * i - 1]]);
        let data_start = 2 + param_blocks;
        assert_eq!(
            (word(2), word(4), word(5), word(9)),
            (3, 1, 4, data_start as u16)
        );
        let float = |i: usize| f32::from_le_bytes(bytes[2 * i - 2..2 * i + 2].try_into().unwrap());
        assert_eq!((float(7), float(11)), (-1.0, 25.0));
        // The parameter records end before the data block; the data are 4 frames of 3
        // points of 16 bytes, padded to a block.
        assert_eq!(bytes.len(), (data_start - 1) * BLOCK + BLOCK);
        // Frame 1, point 2.
        let at = (data_start - 1) * BLOCK + 16;
        let y = f32::from_le_bytes(bytes[at + 4..at + 8].try_into().unwrap());
        assert_eq!(y, 1001.0);
    }

    #[test]
    fn c3dio_reads_it_back() {
        let labels = ["pelvis", "l_thigh", "r_thigh"];
        let positions = sample(6);
        let bytes = c3d_bytes(&labels, 30.0, &positions).unwrap();
        let c3d = c3dio::C3d::from_bytes(&bytes).unwrap();
        assert_eq!(c3d.points.labels, labels);
        assert_eq!(c3d.points.frame_rate, 30.0);
        assert_eq!(c3d.points.units, ['m', 'm', ' ', ' ']);
        assert_eq!((c3d.points.rows(), c3d.points.cols()), (6, 3));
        for (k, frame) in positions.iter().enumerate() {
            for (j, p) in frame.iter().enumerate() {
                assert_eq!(c3d.points[k][j].point, *p);
            }
        }
    }

    #[test]
    fn many_frames_count_as_unsigned() {
        let positions = vec![vec![[1.0, 2.0, 3.0]]; 40_000];
        let bytes = c3d_bytes(&["root"], 100.0, &positions).unwrap();
        let c3d = c3dio::C3d::from_bytes(&bytes).unwrap();
        assert_eq!(c3d.points.rows(), 40_000);
        let too_many = vec![vec![[1.0, 2.0, 3.0]]; MAX_FRAMES + 1];
        let err = c3d_bytes(&["root"], 100.0, &too_many).unwrap_err();
        assert!(err.contains("65535"), "{err}");
    }

    #[test]
    fn labels_c3d_cannot_hold_are_refused() {
        let one = sample(1);
        for bad in [
            "",
            " pelvis",
            "bassin\u{e9}",
            &"x".repeat(MAX_LABEL_LEN + 1),
        ] {
            let labels = [bad, "a", "b"];
            let err = c3d_bytes(&labels, 25.0, &one).unwrap_err();
            assert!(err.contains("cannot be a C3D label"), "{bad:?}: {err}");
        }
        let err = c3d_bytes(&["a", "b", "a"], 25.0, &one).unwrap_err();
        assert!(err.contains("twice"), "{err}");
        let long = "x".repeat(MAX_LABEL_LEN);
        assert!(c3d_bytes(&[long.as_str(), "a", "b"], 25.0, &one).is_ok());
    }
}
