//! Foreground masks for a capture without them, from its static cameras: each camera's
//! background is estimated from its frames ([`crate::contour::background`]) with the
//! body left out — the pixels a first fit's silhouettes cover, widened by a margin —
//! and each frame's mask is what differs from it (shadows excepted), kept where it
//! touches the first fit's silhouette widened by a larger margin, so that another
//! moving person is not taken for the subject. The masks then serve as any capture's
//! masks: silhouette rays, the visual hull, and the IoU that judges the fit.
//!
//! The first fit is the capture's own reconstruction from the other cues (a
//! detector's keypoints): a subject who never leaves some pixels leaves them without
//! background samples, and the model says where that is.

use std::path::{Path, PathBuf};

use image::{GrayImage, Luma, imageops};
use imageproc::distance_transform::Norm;
use imageproc::morphology::dilate;

use super::PipelineError;
use crate::camera::Camera;
use crate::capture::Capture;
use crate::contour::background::{Background, BackgroundOptions, sample_indices};
use crate::field::PosedModel;
use crate::io::{IoError, write_png};
use crate::model::Model;
use crate::pose::{Pose, Shape};
use crate::render::model_silhouettes;

/// Tunables of [`background_masks`].
#[derive(Debug, Clone)]
pub struct MaskOptions {
    /// Default [`BackgroundOptions::default`].
    pub background: BackgroundOptions,
    /// The first fit's silhouette widened by this fraction of the image height is left
    /// out of the background statistics. Default 0.03.
    pub exclude_margin: f64,
    /// A foreground region is kept when it touches the first fit's silhouette widened
    /// by this fraction of the image height. Default 0.05.
    pub prior_margin: f64,
    /// Silhouettes are worked out at 1/`reduce` of the image size. Default 4.
    pub reduce: u32,
}

impl Default for MaskOptions {
    fn default() -> Self {
        MaskOptions {
            background: BackgroundOptions::default(),
            exclude_margin: 0.03,
            prior_margin: 0.05,
            reduce: 4,
        }
    }
}

/// Writes `dir/<camera>/<frame>.png` for every frame of `frames` (name, pose of `model`
/// with `shape`, a first fit) of `capture`; `progress(camera, done, of)` hears of each
/// camera's frames. Returns `dir`.
pub fn background_masks(
    capture: &Capture,
    model: &Model,
    frames: &[(String, Pose)],
    shape: &Shape,
    dir: &Path,
    options: &MaskOptions,
    progress: &mut dyn FnMut(&str, usize, usize),
) -> Result<PathBuf, PipelineError> {
    let calib = capture.calibration();
    let first = frames.first().ok_or_else(|| PipelineError::NoFrames {
        path: capture.root().to_path_buf(),
    })?;
    let sizes = capture.image_sizes(&first.0)?;
    let r = options.reduce.max(1);
    // Each frame's silhouettes, reduced, for every view (one skin per frame).
    let views: Vec<(Camera, u32, u32)> = calib
        .cameras()
        .zip(&sizes)
        .map(|(c, &(w, h))| {
            let k = c.k();
            let s = 1.0 / r as f64;
            let reduced = Camera::new(
                nalgebra::Matrix3::new(
                    k[(0, 0)] * s,
                    k[(0, 1)] * s,
                    (k[(0, 2)] + 0.5) * s - 0.5,
                    0.0,
                    k[(1, 1)] * s,
                    (k[(1, 2)] + 0.5) * s - 0.5,
                    0.0,
                    0.0,
                    1.0,
                ),
                c.distortion(),
                *c.rotation(),
                *c.translation(),
            );
            (
                reduced.unwrap_or_else(|_| c.clone()),
                (w as u32).div_ceil(r),
                (h as u32).div_ceil(r),
            )
        })
        .collect();
    let view_refs: Vec<(&Camera, u32, u32)> = views.iter().map(|(c, w, h)| (c, *w, *h)).collect();
    let silhouettes: Vec<Vec<GrayImage>> = frames
        .iter()
        .map(|(_, pose)| {
            let posed = PosedModel::new(model, pose, shape);
            model_silhouettes(&posed, &view_refs, 0.02)
        })
        .collect();
    let widen = |mask: &GrayImage, fraction: f64, full: (u32, u32)| -> GrayImage {
        let k = (fraction * full.1 as f64 / r as f64)
            .round()
            .clamp(1.0, 250.0) as u8;
        let grown = dilate(mask, Norm::LInf, k);
        imageops::resize(&grown, full.0, full.1, imageops::FilterType::Nearest)
    };
    let samples = sample_indices(frames.len(), options.background.samples);
    for (cam, named) in calib.iter().enumerate() {
        let full = (sizes[cam].0 as u32, sizes[cam].1 as u32);
        let images: Vec<image::RgbImage> = samples
            .iter()
            .map(|&i| capture.load_image(cam, &frames[i].0))
            .collect::<Result<_, _>>()?;
        let excluded: Vec<GrayImage> = samples
            .iter()
            .map(|&i| widen(&silhouettes[i][cam], options.exclude_margin, full))
            .collect();
        let image_refs: Vec<&image::RgbImage> = images.iter().collect();
        let excluded_refs: Vec<&GrayImage> = excluded.iter().collect();
        let background =
            Background::estimate(&image_refs, Some(&excluded_refs), &options.background)
                .map_err(|e| background_error(capture, &named.name, e))?;
        drop(images);
        for (i, (name, _)) in frames.iter().enumerate() {
            let image = capture.load_image(cam, name)?;
            let prior = widen(&silhouettes[i][cam], options.prior_margin, full);
            let mask = background
                .foreground_near(&image, &prior, &options.background)
                .map_err(|e| background_error(capture, &named.name, e))?;
            let binary = GrayImage::from_fn(mask.width(), mask.height(), |x, y| {
                Luma([if mask.get_pixel(x, y)[0] > 0 { 255 } else { 0 }])
            });
            write_png(&dir.join(&named.name).join(format!("{name}.png")), &binary)
                .map_err(crate::capture::CaptureError::from)?;
            progress(&named.name, i + 1, frames.len());
        }
    }
    Ok(dir.to_path_buf())
}

fn background_error(
    capture: &Capture,
    camera: &str,
    e: crate::contour::background::BackgroundError,
) -> PipelineError {
    PipelineError::Capture(crate::capture::CaptureError::Io(IoError::Format {
        path: capture.root().to_path_buf(),
        message: format!("camera `{camera}`: background estimation: {e}"),
    }))
}
