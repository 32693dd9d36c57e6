//! Everything a reconstruction is written as, in one output folder — what `softcap
//! capture` writes, callable from the library so a library user gets the same files:
//!
//! ```text
//! OUT/result.json          the result: shape, per-frame state, joints, statistics, run
//! OUT/poses/<frame>.json   one pose file per frame (softcap's pose format)
//! OUT/joints.trc, .csv     joint centres per frame, metres, y up (OpenSim, Pose2Sim)
//! OUT/meshes/<frame>.ply   with `meshes`: the world-frame skin per frame
//! OUT/overlays/<cam>/<frame>.png   with `overlays`: the fit drawn over every image
//! ```
//!
//! Units and axes of each file are in its module's documentation and in docs/outputs.md.

use std::path::{Path, PathBuf};

use super::motion::Motion;
use super::result::{ResultFile, RunInfo, write_result};
use super::{IoError, joints, ply, pose as pose_io, write_atomic};
use crate::capture::{Capture, CaptureError};
use crate::field::PosedModel;
use crate::mesh::{MeshOptions, extract};
use crate::model::Model;
use crate::pipeline::Reconstruction;

/// Writing the outputs failed; names the file.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error(transparent)]
    Io(#[from] IoError),
    /// An image needed for an overlay could not be read.
    #[error(transparent)]
    Capture(#[from] CaptureError),
}

/// Which optional outputs to write.
#[derive(Debug, Clone)]
pub struct OutputOptions {
    /// `meshes/<frame>.ply`.
    pub meshes: bool,
    /// Grid spacing of the meshes (metres).
    pub mesh_voxel: f64,
    /// `overlays/<cam>/<frame>.png` (needs the capture's images).
    pub overlays: bool,
}

impl Default for OutputOptions {
    fn default() -> Self {
        OutputOptions {
            meshes: false,
            mesh_voxel: 0.008,
            overlays: false,
        }
    }
}

/// The files of the output folder that [`write_outputs`] owns (relative paths): what
/// an earlier run left and a new run with `--overwrite` replaces.
pub const OWNED: [&str; 10] = [
    "result.json",
    "poses",
    "joints.trc",
    "joints.csv",
    "motion.bvh",
    "body.glb",
    "meshes",
    "overlays",
    "report.html",
    "thumbnails",
];

/// Writes every output of `reconstruction` into `dir` (module documentation);
/// `progress(what, done, of)` hears of each file or frame written. Returns the paths
/// written, result.json last (it is rewritten when everything else is done, so a result
/// file that says `complete` has its exports beside it).
pub fn write_outputs(
    dir: &Path,
    model: &Model,
    reconstruction: &Reconstruction,
    capture: Option<&Capture>,
    info: &RunInfo,
    options: &OutputOptions,
    progress: &mut dyn FnMut(&str, usize, usize),
) -> Result<Vec<PathBuf>, OutputError> {
    let mut written = Vec::new();
    let motion = Motion::of(reconstruction, info.fps);
    let n = reconstruction.frames.len();
    for (k, frame) in reconstruction.frames.iter().enumerate() {
        let path = dir.join("poses").join(format!("{}.json", frame.name));
        pose_io::write_pose(&path, model, &frame.pose, &reconstruction.shape)?;
        progress("poses", k + 1, n);
    }
    written.push(dir.join("poses"));
    for (name, write) in [
        (
            "joints.trc",
            joints::write_trc as fn(&Path, &Model, &Motion) -> Result<(), IoError>,
        ),
        ("joints.csv", joints::write_csv),
    ] {
        let path = dir.join(name);
        write(&path, model, &motion)?;
        written.push(path);
        progress(name, 1, 1);
    }
    if options.meshes {
        for (k, frame) in reconstruction.frames.iter().enumerate() {
            let posed = PosedModel::new(model, &frame.pose, &reconstruction.shape);
            let mesh = extract(
                &posed,
                &MeshOptions {
                    voxel: options.mesh_voxel,
                },
            );
            ply::write_mesh(
                &dir.join("meshes").join(format!("{}.ply", frame.name)),
                &mesh,
            )?;
            progress("meshes", k + 1, n);
        }
        written.push(dir.join("meshes"));
    }
    if options.overlays
        && let Some(capture) = capture
    {
        for (k, frame) in reconstruction.frames.iter().enumerate() {
            let posed = PosedModel::new(model, &frame.pose, &reconstruction.shape);
            write_overlays(&dir.join("overlays"), capture, &posed, &frame.name)?;
            progress("overlays", k + 1, n);
        }
        written.push(dir.join("overlays"));
    }
    let path = dir.join("result.json");
    write_result(&path, &ResultFile::new(model, reconstruction, info))?;
    written.push(path);
    Ok(written)
}

/// Writes, for every camera of `capture`, `dir/<camera>/<frame>.png`: the frame's image
/// with the outline of `posed` (green) and of the camera's mask (red) when there is one.
pub fn write_overlays(
    dir: &Path,
    capture: &Capture,
    posed: &PosedModel,
    frame: &str,
) -> Result<(), OutputError> {
    let loaded = capture.load_frame(frame)?;
    let calib = capture.calibration();
    let views: Vec<_> = calib
        .cameras()
        .zip(&loaded.images)
        .map(|(c, i)| (c, i.width(), i.height()))
        .collect();
    let silhouettes =
        crate::render::model_silhouettes(posed, &views, crate::pipeline::quality::SCORING_VOXEL);
    for (k, silhouette) in silhouettes.iter().enumerate() {
        let mask = loaded.masks.as_ref().and_then(|m| m.get(k));
        let img = crate::render::overlay_outlines(&loaded.images[k], silhouette, mask);
        write_png(&dir.join(calib.name(k)).join(format!("{frame}.png")), &img)?;
    }
    Ok(())
}

/// Writes an image as PNG, atomically.
pub fn write_png(path: &Path, img: &image::RgbImage) -> Result<(), IoError> {
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png)
        .map_err(|e| IoError::format(path, format!("cannot encode PNG: {e}")))?;
    write_atomic(path, |w| w.write_all(buf.get_ref()))
}
