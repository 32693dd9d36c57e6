//! Everything a reconstruction is written as, in one output folder — what `softcap
//! capture` writes, callable from the library so a library user gets the same files:
//!
//! ```text
//! OUT/result.json          the result: shape, body measurements, per-frame state, joints, statistics, run
//! OUT/poses/<frame>.json   one pose file per frame (softcap's pose format)
//! OUT/motion.bvh           the fitted skeleton and motion, centimetres, y up (Blender, …)
//! OUT/body.glb             the fitted skin, skinned, with the motion (glTF 2.0, y up)
//! OUT/joints.trc, .csv     joint centres per frame, metres, y up (OpenSim, Pose2Sim)
//! OUT/joints.c3d           the same joint centres as C3D, millimetres, y up (Visual3D, …)
//! OUT/report.html          one offline page: plots of every frame's fit, shape, flags
//! OUT/thumbnails/<cam>/<frame>.png  the shaded fit over a few frames, for the report
//! OUT/meshes/<frame>.ply   with `meshes`: the world-frame skin per frame
//! OUT/overlays/<cam>/<frame>.png   with `overlays`: the fit drawn over every image
//! ```
//!
//! Units and axes of each file are in its module's documentation and in docs/results.md.

use std::path::{Path, PathBuf};

use super::motion::Motion;
use super::report::{Thumbnail, write_report};
use super::result::{ResultFile, RunInfo, write_result};
use super::{IoError, bvh, c3d, gltf, joints, ply, pose as pose_io, write_png};
use crate::capture::{Capture, CaptureError};
use crate::field::PosedModel;
use crate::measure::MeasureOptions;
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
    /// The body could not be measured.
    #[error(transparent)]
    Measure(#[from] crate::measure::MeasureError),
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
    /// How overlays draw the fit.
    pub overlay_style: OverlayStyle,
    /// Frames (evenly spread) with shaded thumbnails in the report (needs the images).
    pub thumbnail_frames: usize,
    /// The body measurements in result.json and the report ([`crate::measure`]); `None`
    /// leaves them out.
    pub measure: Option<MeasureOptions>,
}

/// How an overlay draws the fitted model over an image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OverlayStyle {
    /// The model's outline (green) and the mask's (red).
    Outline,
    /// The model shaded and semi-transparent, as in the paper's figures, with the mask's
    /// outline.
    Shaded,
}

impl Default for OutputOptions {
    fn default() -> Self {
        OutputOptions {
            meshes: false,
            mesh_voxel: 0.008,
            overlays: false,
            overlay_style: OverlayStyle::Outline,
            thumbnail_frames: 6,
            measure: Some(MeasureOptions::default()),
        }
    }
}

/// The files of the output folder that [`write_outputs`] owns (relative paths): what
/// an earlier run left and a new run with `--overwrite` replaces.
pub const OWNED: [&str; 13] = [
    "result.json",
    "checkpoint.json",
    "poses",
    "joints.trc",
    "joints.csv",
    "joints.c3d",
    "motion.bvh",
    "body.glb",
    "meshes",
    "overlays",
    "report.html",
    "thumbnails",
    "masks",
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
        ("joints.c3d", c3d::write_c3d),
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
    let path = dir.join("motion.bvh");
    bvh::write_bvh(&path, model, &motion)?;
    progress("motion.bvh", 1, 1);
    written.push(path);
    let path = dir.join("body.glb");
    gltf::write_glb(&path, model, &motion, options.mesh_voxel)?;
    progress("body.glb", 1, 1);
    written.push(path);
    let mut thumbnails = Vec::new();
    if let Some(capture) = capture {
        if options.overlays {
            for (k, frame) in reconstruction.frames.iter().enumerate() {
                let posed = PosedModel::new(model, &frame.pose, &reconstruction.shape);
                write_overlays(
                    &dir.join("overlays"),
                    capture,
                    &posed,
                    &frame.name,
                    options.overlay_style,
                )?;
                progress("overlays", k + 1, n);
            }
            written.push(dir.join("overlays"));
        }
        let picked = spread(n, options.thumbnail_frames);
        for (done, &k) in picked.iter().enumerate() {
            let frame = &reconstruction.frames[k];
            let posed = PosedModel::new(model, &frame.pose, &reconstruction.shape);
            let pngs = write_overlays(
                &dir.join("thumbnails"),
                capture,
                &posed,
                &frame.name,
                OverlayStyle::Shaded,
            )?;
            for (camera, png) in capture.calibration().names().into_iter().zip(pngs) {
                thumbnails.push(Thumbnail {
                    frame: frame.name.clone(),
                    camera,
                    png,
                });
            }
            progress("thumbnails", done + 1, picked.len());
        }
    }
    let mut file = ResultFile::new(model, reconstruction, info);
    if let Some(measure) = &options.measure {
        file.measurements = Some(crate::measure::measure(
            model,
            &reconstruction.shape,
            measure,
        )?);
        progress("measurements", 1, 1);
    }
    let path = dir.join("report.html");
    write_report(&path, model, &file, &thumbnails)?;
    progress("report.html", 1, 1);
    written.push(path);
    let path = dir.join("result.json");
    write_result(&path, &file)?;
    written.push(path);
    Ok(written)
}

/// `count` frame indices spread evenly over `0..n` (all of them when `n ≤ count`).
fn spread(n: usize, count: usize) -> Vec<usize> {
    if count == 0 || n == 0 {
        return Vec::new();
    }
    if n <= count {
        return (0..n).collect();
    }
    let mut picked: Vec<usize> = (0..count)
        .map(|i| i * (n - 1) / (count - 1).max(1))
        .collect();
    picked.dedup();
    picked
}

/// Writes, for every camera of `capture`, `dir/<camera>/<frame>.png`: the frame's image
/// with `posed` drawn over it in `style`, and the outline of the camera's mask (red) when
/// there is one. Returns the files, in camera order.
pub fn write_overlays(
    dir: &Path,
    capture: &Capture,
    posed: &PosedModel,
    frame: &str,
    style: OverlayStyle,
) -> Result<Vec<PathBuf>, OutputError> {
    let loaded = capture.load_frame(frame)?;
    let calib = capture.calibration();
    let mut files = Vec::new();
    let skin = extract(
        posed,
        &MeshOptions {
            voxel: crate::pipeline::quality::SCORING_VOXEL,
        },
    );
    for (k, camera) in calib.cameras().enumerate() {
        let image = &loaded.images[k];
        let mask = loaded.masks.as_ref().and_then(|m| m.get(k));
        let img = match style {
            OverlayStyle::Outline => {
                let silhouette =
                    crate::render::silhouette(&skin, image.width(), image.height(), |p| {
                        camera.project(p)
                    });
                crate::render::overlay_outlines(image, &silhouette, mask)
            }
            OverlayStyle::Shaded => {
                let shaded = crate::render::overlay_shaded(image, &skin, camera, 0.55);
                match mask {
                    Some(m) => {
                        let empty = image::GrayImage::new(m.width(), m.height());
                        crate::render::overlay_outlines(&shaded, &empty, Some(m))
                    }
                    None => shaded,
                }
            }
        };
        let path = dir.join(calib.name(k)).join(format!("{frame}.png"));
        write_png(&path, &img)?;
        files.push(path);
    }
    Ok(files)
}
