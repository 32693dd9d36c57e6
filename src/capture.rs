//! Reading a capture directory (docs/method.md §6), the layout of EasyMocap / ZJU-MoCap:
//!
//! ```text
//! <capture>/intri.yml, extri.yml          cameras
//! <capture>/images/<cam>/<frame>.jpg|png  synchronized frames, same names across cameras
//! <capture>/masks/<cam>/<frame>.png       optional foreground masks (non-zero = body)
//! <capture>/clouds/<frame>.ply            optional 3-D points, world frame, metres
//! <capture>/capture.json                  optional: { "fps": 25 } (frames per second)
//! ```
//!
//! Opening a capture reads the calibration and lists the frames (checking that every
//! camera has every frame); images are decoded only when a frame is loaded, so a long
//! sequence costs nothing until it is used.

use std::path::{Path, PathBuf};

use image::{GrayImage, RgbImage};
use nalgebra::Point3;

use crate::calib::{CalibError, Calibration, read_calibration, read_calibration_file};
use crate::io::IoError;
use crate::io::ply::read_points;

const IMAGE_EXTENSIONS: [&str; 3] = ["jpg", "jpeg", "png"];

/// The frame rate assumed for a capture that states none (frames per second).
pub const DEFAULT_FPS: f64 = 30.0;

/// `<capture>/capture.json`: what a capture states about itself.
#[derive(Debug, Clone, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct CaptureInfo {
    /// Frames per second.
    fps: Option<f64>,
    /// Where a 2-D detector's keypoints are and how they are laid out.
    keypoints: Option<KeypointInfo>,
    /// The calibration file (a `.qca.txt` or Pose2Sim `.toml`), relative to the capture,
    /// when it is not intri.yml/extri.yml.
    calibration: Option<String>,
}

/// `capture.json`'s `"keypoints"`: `{"folder": "pose", "layout": "body_25b", "map": "my_map.toml"}`.
#[derive(Debug, Clone, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct KeypointInfo {
    /// The folder holding `<camera>_json/` folders, relative to the capture.
    folder: Option<String>,
    /// The detector layout (`body_25b`, `body_25`, or a layout of `map`).
    layout: Option<String>,
    /// A keypoint-map file of the user's, relative to the capture.
    map: Option<String>,
}

/// One view's keypoint files (OpenPose JSON, one per frame).
#[derive(Debug, Clone, PartialEq)]
pub struct KeypointFiles {
    /// The view's folder (`<capture>/pose/cam01_json`).
    pub folder: PathBuf,
    /// Per frame of the capture, its file; `None` where the detector wrote none.
    pub files: Vec<Option<PathBuf>>,
}

/// A capture's 2-D keypoints: the folder found (or named in `capture.json`), each
/// view's files (`None` for a view without a folder), and what `capture.json` states
/// about their layout.
#[derive(Debug, Clone, PartialEq)]
pub struct KeypointSource {
    pub folder: PathBuf,
    pub views: Vec<Option<KeypointFiles>>,
    pub layout: Option<String>,
    pub map: Option<PathBuf>,
}

/// A capture directory could not be read; every variant names the file or folder.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    #[error(transparent)]
    Calib(#[from] CalibError),
    #[error(transparent)]
    Io(#[from] IoError),
    /// `intri.yml` or `extri.yml` is missing.
    #[error(
        "{path}: no such file; a capture folder holds intri.yml and extri.yml (OpenCV YAML, the EasyMocap layout), a Qualisys *.qca.txt or a Pose2Sim Calib*.toml, and images/<camera>/ or videos/<camera>.mp4"
    )]
    MissingCalibration { path: PathBuf },
    /// Several calibration files and nothing says which.
    #[error(
        "{path}: several calibration files ({found}); name the one to use in capture.json: {{\"calibration\": \"{example}\"}}"
    )]
    SeveralCalibrations {
        path: PathBuf,
        found: String,
        example: String,
    },
    /// A video of a camera the calibration does not have.
    #[error(
        "{path}: no camera of this name in {calibration} (cameras: {cameras}); calibrate it, or move the video out of videos/"
    )]
    UncalibratedVideo {
        path: PathBuf,
        calibration: PathBuf,
        cameras: String,
    },
    /// A video could not be decoded.
    #[error(transparent)]
    Video(Box<crate::video::VideoError>),
    /// Videos of one capture with different frame counts.
    #[error(
        "{path}: {frames} frames, but {reference} has {expected}: the videos of a capture are synchronized frame by frame; trim them to the same frames"
    )]
    VideoLength {
        path: PathBuf,
        frames: usize,
        reference: PathBuf,
        expected: usize,
    },
    /// Neither `images/<cam>/` nor `videos/<cam>.<ext>` exists for a calibrated camera.
    #[error("{path}: no image folder for camera `{camera}` (nor a video videos/<camera>.mp4)")]
    MissingCamera { path: PathBuf, camera: String },
    /// A camera lacks a frame that the first camera has (or has an extra one).
    #[error("{path}: camera `{camera}` has no frame `{frame}` (present for camera `{reference}`)")]
    MissingFrame {
        path: PathBuf,
        camera: String,
        frame: String,
        reference: String,
    },
    /// The capture has masks but not for this camera and frame.
    #[error("{path}: missing mask of camera `{camera}` for frame `{frame}`")]
    MissingMask {
        path: PathBuf,
        camera: String,
        frame: String,
    },
    /// The requested frame is not in the capture.
    #[error("{path}: no frame `{frame}` in this capture")]
    UnknownFrame { path: PathBuf, frame: String },
    /// The capture has no frames.
    #[error("{path}: no images found")]
    NoFrames { path: PathBuf },
    /// An image could not be decoded.
    #[error("{path}: unreadable image: {message}")]
    Unreadable { path: PathBuf, message: String },
    /// `capture.json` is not what it should be.
    #[error("{path}: {message}")]
    Info { path: PathBuf, message: String },
    /// An image or mask does not have the size of the camera's other images.
    #[error("{path}: image of camera `{camera}` is {got:?} pixels, expected {expected:?}")]
    ImageSize {
        path: PathBuf,
        camera: String,
        expected: (u32, u32),
        got: (u32, u32),
    },
}

/// An opened capture: calibration and frame list; images load on demand.
#[derive(Debug, Clone)]
pub struct Capture {
    root: PathBuf,
    calibration: Calibration,
    /// Frame names (file stems), sorted.
    frames: Vec<String>,
    /// Per camera, per frame: the image file name (extensions may differ).
    files: Vec<Vec<String>>,
    /// Per camera, the folder of its images (`images/<cam>/`, or a video's frames).
    image_dirs: Vec<PathBuf>,
    /// Per camera, the video its images were decoded from, if any.
    videos: Vec<Option<PathBuf>>,
    /// The calibration file(s): (intrinsics, extrinsics); the same file for a
    /// calibration in one file.
    calibration_files: (PathBuf, PathBuf),
    /// The folder of the masks (`masks/` of the capture, or another given).
    masks_dir: PathBuf,
    has_masks: bool,
    /// Frames per second, when `capture.json` (or, failing it, a video) states it.
    fps: Option<f64>,
    /// Whether `fps` is the videos' rather than `capture.json`'s.
    fps_from_video: bool,
    keypoints: Option<KeypointSource>,
}

/// The images of one frame, one per camera in calibration order.
#[derive(Debug, Clone)]
pub struct Frame {
    pub name: String,
    pub images: Vec<RgbImage>,
    /// Foreground masks (non-zero = body) when the capture has `masks/`.
    pub masks: Option<Vec<GrayImage>>,
}

fn list_images(dir: &Path) -> Result<Vec<(String, String)>, IoError> {
    let mut out = Vec::new();
    let entries = std::fs::read_dir(dir).map_err(|e| IoError::os(dir, e))?;
    for entry in entries {
        let entry = entry.map_err(|e| IoError::os(dir, e))?;
        let path = entry.path();
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        if ext.is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.as_str()))
            && let (Some(stem), Some(file)) = (
                path.file_stem().and_then(|s| s.to_str()),
                path.file_name().and_then(|s| s.to_str()),
            )
        {
            out.push((stem.to_string(), file.to_string()));
        }
    }
    out.sort();
    Ok(out)
}

fn decode(path: &Path) -> Result<image::DynamicImage, CaptureError> {
    let bytes = std::fs::read(path).map_err(|e| IoError::os(path, e))?;
    decode_image(&bytes, path)
}

/// The most pixels an image or mask of a capture may have: 8192 × 8192, twice an 8K
/// (7680 × 4320) frame. The header is checked before anything is decoded, so a small
/// file declaring a huge image is refused at once instead of taking seconds and
/// gigabytes to decode and convert.
pub const MAX_IMAGE_PIXELS: u64 = 1 << 26;

/// The most pixels a JPEG may declare per byte of its file: ten times what a flat grey
/// 8K frame compresses to (85).
pub const MAX_JPEG_PIXELS_PER_BYTE: u64 = 1024;

/// Decodes the bytes of an image or mask file (PNG or JPEG, recognised by content) as a
/// capture's frames are decoded; `path` names it in errors. Images of more than
/// [`MAX_IMAGE_PIXELS`] are refused.
pub fn decode_image(bytes: &[u8], path: &Path) -> Result<image::DynamicImage, CaptureError> {
    let unreadable = |message: String| CaptureError::Unreadable {
        path: path.to_path_buf(),
        message,
    };
    let reader = || {
        image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| IoError::os(path, e))
    };
    let (width, height) = reader()?
        .into_dimensions()
        .map_err(|e| unreadable(e.to_string()))?;
    if u64::from(width) * u64::from(height) > MAX_IMAGE_PIXELS {
        return Err(unreadable(format!(
            "{width} × {height} pixels, more than the {MAX_IMAGE_PIXELS} (8192 × 8192) a \
             capture image may have"
        )));
    }
    // Even a flat grey JPEG takes a byte per ~100 pixels (a bit or two per 8 × 8 block):
    // one declaring far more pixels than its bytes can hold is cut short or damaged, and
    // decoding it would only fill seconds of work with made-up pixels.
    let pixels = u64::from(width) * u64::from(height);
    if bytes.starts_with(&[0xFF, 0xD8]) && pixels > MAX_JPEG_PIXELS_PER_BYTE * bytes.len() as u64 {
        return Err(unreadable(format!(
            "{width} × {height} pixels in only {} bytes: a JPEG needs at least one byte per \
             {MAX_JPEG_PIXELS_PER_BYTE} pixels, so the file is damaged or cut short",
            bytes.len()
        )));
    }
    let mut limits = image::Limits::default();
    // The decoded buffer: at most 8 bytes (16-bit RGBA) per pixel.
    limits.max_alloc = Some(8 * MAX_IMAGE_PIXELS);
    let mut reader = reader()?;
    reader.limits(limits);
    reader.decode().map_err(|e| unreadable(e.to_string()))
}

/// Reads `capture.json` when it exists.
/// Video files a capture may hold in `videos/`.
const VIDEO_EXTENSIONS: [&str; 7] = ["mp4", "mov", "avi", "mkv", "webm", "m4v", "mpg"];

fn is_video(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| VIDEO_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

/// The calibration of a capture (see [`Capture::open_with`]) and its files.
fn find_calibration(
    root: &Path,
    named: Option<&str>,
) -> Result<(Calibration, (PathBuf, PathBuf)), CaptureError> {
    if let Some(file) = named {
        let path = root.join(file);
        if !path.is_file() {
            return Err(CaptureError::Info {
                path: root.join("capture.json"),
                message: format!("calibration `{file}`: no such file in the capture"),
            });
        }
        let calibration = read_calibration_file(&path)?;
        return Ok((calibration, (path.clone(), path)));
    }
    let (intri, extri) = (root.join("intri.yml"), root.join("extri.yml"));
    if intri.is_file() || extri.is_file() {
        for path in [&intri, &extri] {
            if !path.is_file() {
                return Err(CaptureError::MissingCalibration { path: path.clone() });
            }
        }
        return Ok((read_calibration(&intri, &extri)?, (intri, extri)));
    }
    let mut qca = Vec::new();
    let mut toml = Vec::new();
    for dir in [root.to_path_buf(), root.join("calibration")] {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for path in entries.flatten().map(|e| e.path()) {
            let name = path
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or_default()
                .to_lowercase();
            if !path.is_file() {
                continue;
            }
            if name.ends_with(".qca.txt") || name.ends_with(".qca") {
                qca.push(path);
            } else if name.starts_with("calib") && name.ends_with(".toml") {
                toml.push(path);
            }
        }
    }
    qca.sort();
    toml.sort();
    // The Qualisys file is the marker system's own calibration: it wins over TOMLs
    // derived from it or made otherwise.
    let candidates = if qca.is_empty() { &toml } else { &qca };
    match candidates.len() {
        0 => Err(CaptureError::MissingCalibration { path: intri }),
        1 => {
            let path = candidates[0].clone();
            Ok((read_calibration_file(&path)?, (path.clone(), path)))
        }
        _ => Err(CaptureError::SeveralCalibrations {
            path: root.to_path_buf(),
            found: candidates
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
            example: candidates[0]
                .strip_prefix(root)
                .unwrap_or(&candidates[0])
                .display()
                .to_string(),
        }),
    }
}

/// The keypoint folder of a capture: the one `capture.json` names, else the capture
/// itself or the one of its sub-folders that holds `<camera>_json/` folders.
fn find_keypoints(
    root: &Path,
    info: Option<&KeypointInfo>,
    calibration: &Calibration,
    frames: &[String],
) -> Result<Option<KeypointSource>, CaptureError> {
    let info_path = root.join("capture.json");
    let views_in = |dir: &Path| -> Result<Vec<Option<PathBuf>>, CaptureError> {
        let mut views = vec![None; calibration.len()];
        let Ok(entries) = std::fs::read_dir(dir) else {
            return Ok(views);
        };
        let mut subdirs: Vec<PathBuf> = entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect();
        subdirs.sort();
        for sub in subdirs {
            let Some(name) = sub.file_name().and_then(|n| n.to_str()) else {
                continue;
            };
            let Some(camera) = name.strip_suffix("_json") else {
                continue;
            };
            if let Some(i) = calibration.find(camera) {
                if let Some(other) = &views[i] {
                    return Err(CaptureError::Info {
                        path: sub.clone(),
                        message: format!(
                            "a second keypoint folder for camera `{}` (also {})",
                            calibration.name(i),
                            PathBuf::from(other).display()
                        ),
                    });
                }
                views[i] = Some(sub);
            }
        }
        Ok(views)
    };
    let (folder, views) = match info.and_then(|k| k.folder.as_ref()) {
        Some(f) => {
            let folder = root.join(f);
            if !folder.is_dir() {
                return Err(CaptureError::Info {
                    path: info_path,
                    message: format!("keypoints.folder `{f}`: no such folder in the capture"),
                });
            }
            let views = views_in(&folder)?;
            if views.iter().all(Option::is_none) {
                return Err(CaptureError::Info {
                    path: folder,
                    message: format!(
                        "no <camera>_json folder for any camera ({}) here",
                        calibration.names().join(", ")
                    ),
                });
            }
            (folder, views)
        }
        None => {
            let mut candidates = vec![root.to_path_buf()];
            if let Ok(entries) = std::fs::read_dir(root) {
                let mut subs: Vec<PathBuf> = entries
                    .flatten()
                    .map(|e| e.path())
                    .filter(|p| p.is_dir())
                    .collect();
                subs.sort();
                candidates.extend(subs);
            }
            let mut found = Vec::new();
            for c in candidates {
                let views = views_in(&c)?;
                if views.iter().any(Option::is_some) {
                    found.push((c, views));
                }
            }
            match found.len() {
                0 => {
                    if info.is_some() {
                        return Err(CaptureError::Info {
                            path: info_path,
                            message: "keypoints are described but no <camera>_json folder was found; name it with keypoints.folder".into(),
                        });
                    }
                    return Ok(None);
                }
                1 => found.remove(0),
                _ => {
                    return Err(CaptureError::Info {
                        path: root.to_path_buf(),
                        message: format!(
                            "several keypoint folders ({}); name one in capture.json: {{\"keypoints\": {{\"folder\": \"…\"}}}}",
                            found
                                .iter()
                                .map(|(p, _)| p.display().to_string())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    });
                }
            }
        }
    };
    let numbers: Vec<u64> = frames
        .iter()
        .map(|f| {
            crate::io::openpose::last_number(f).ok_or_else(|| CaptureError::Info {
                path: folder.clone(),
                message: format!(
                    "frame `{f}` has no number, so its keypoint file cannot be found (keypoint files are matched to frames by number)"
                ),
            })
        })
        .collect::<Result<_, _>>()?;
    let mut out = Vec::with_capacity(views.len());
    for view in views {
        let Some(dir) = view else {
            out.push(None);
            continue;
        };
        let listed = crate::io::openpose::list_files(&dir)?;
        let files = numbers
            .iter()
            .map(|n| {
                listed
                    .binary_search_by_key(n, |(m, _)| *m)
                    .ok()
                    .map(|i| listed[i].1.clone())
            })
            .collect();
        out.push(Some(KeypointFiles { folder: dir, files }));
    }
    Ok(Some(KeypointSource {
        folder,
        views: out,
        layout: info.and_then(|k| k.layout.clone()),
        map: info.and_then(|k| k.map.as_ref()).map(|m| root.join(m)),
    }))
}

fn read_info(path: &Path) -> Result<CaptureInfo, CaptureError> {
    if !path.exists() {
        return Ok(CaptureInfo::default());
    }
    let text = std::fs::read_to_string(path).map_err(|e| IoError::os(path, e))?;
    parse_info(&text, path)
}

/// The frame rate the text of a `capture.json` states (`None` when it states none);
/// `path` names it in errors.
pub fn parse_fps(text: &str, path: &Path) -> Result<Option<f64>, CaptureError> {
    Ok(parse_info(text, path)?.fps)
}

fn parse_info(text: &str, path: &Path) -> Result<CaptureInfo, CaptureError> {
    let info: CaptureInfo = serde_json::from_str(text).map_err(|e| CaptureError::Info {
        path: path.to_path_buf(),
        message: format!("{e} (expected e.g. {{ \"fps\": 25 }})"),
    })?;
    if let Some(fps) = info.fps
        && !(fps.is_finite() && fps > 0.0 && fps <= 10_000.0)
    {
        return Err(CaptureError::Info {
            path: path.to_path_buf(),
            message: format!("fps {fps}: must be a frame rate in (0, 10000] frames per second"),
        });
    }
    Ok(info)
}

impl Capture {
    /// Opens `<root>`: reads the calibration and lists the frames of every camera
    /// (decoding videos into the frame cache first, see [`Capture::open_with`]).
    pub fn open(root: &Path) -> Result<Self, CaptureError> {
        Capture::open_with(root, &mut |_, _, _| {})
    }

    /// [`Capture::open`], reporting the decoding of each video: `progress(video, done,
    /// total)`.
    ///
    /// The calibration is, in this order: the file `capture.json` names
    /// (`{"calibration": "calibration/Calib.qca.txt"}`); `intri.yml` and `extri.yml`;
    /// the only Qualisys `*.qca.txt` in the capture or its `calibration/` folder; the
    /// only Pose2Sim `Calib*.toml` there. A camera's images are `images/<cam>/`, else its
    /// video `videos/<cam>.<ext>`, decoded once into the frame cache
    /// ([`crate::video`]); camera names match across files by [`crate::calib::camera_key`]
    /// (`cam01`, `cam_01`). Video frames are named by number (`000000`, …).
    pub fn open_with(
        root: &Path,
        progress: &mut dyn FnMut(&Path, usize, usize),
    ) -> Result<Self, CaptureError> {
        let info = read_info(&root.join("capture.json"))?;
        let (calibration, calibration_files) = find_calibration(root, info.calibration.as_deref())?;
        let image_root = root.join("images");
        let subdirs = |dir: &Path| -> Vec<PathBuf> {
            let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
                .map(|e| e.flatten().map(|e| e.path()).collect())
                .unwrap_or_default();
            v.sort();
            v
        };
        let image_folders: Vec<PathBuf> = subdirs(&image_root)
            .into_iter()
            .filter(|p| p.is_dir())
            .collect();
        let video_files: Vec<PathBuf> = subdirs(&root.join("videos"))
            .into_iter()
            .filter(|p| p.is_file() && is_video(p))
            .collect();
        // Each camera's source: its image folder, else its video.
        let named = |paths: &[PathBuf], name: &str, stem: bool| -> Option<PathBuf> {
            let label = |p: &PathBuf| -> Option<String> {
                let n = if stem { p.file_stem() } else { p.file_name() }?;
                n.to_str().map(String::from)
            };
            paths
                .iter()
                .find(|p| label(p).as_deref() == Some(name))
                .or_else(|| {
                    let key = crate::calib::camera_key(name);
                    let mut m = paths
                        .iter()
                        .filter(|p| label(p).is_some_and(|l| crate::calib::camera_key(&l) == key));
                    match (m.next(), m.next()) {
                        (Some(p), None) => Some(p),
                        _ => None,
                    }
                })
                .cloned()
        };
        for video in &video_files {
            let stem = video
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or_default();
            if calibration.find(stem).is_none() && image_folders.is_empty() {
                return Err(CaptureError::UncalibratedVideo {
                    path: video.clone(),
                    calibration: calibration_files.0.clone(),
                    cameras: calibration.names().join(", "),
                });
            }
        }
        let mut frames: Option<Vec<String>> = None;
        let mut files = Vec::new();
        let mut image_dirs: Vec<PathBuf> = Vec::new();
        let mut videos = Vec::new();
        let mut fps = None;
        let mut reference_video: Option<(PathBuf, usize)> = None;
        for name in calibration.names() {
            let (dir, listed, video) = if let Some(dir) = named(&image_folders, &name, false) {
                let listed = list_images(&dir)?;
                (dir, listed, None)
            } else if let Some(video) = named(&video_files, &name, true) {
                let extracted =
                    crate::video::extract_to_cache(&video, &mut |d, t| progress(&video, d, t))
                        .map_err(|e| CaptureError::Video(Box::new(e)))?;
                let count = extracted.frame_count();
                match &reference_video {
                    None => reference_video = Some((video.clone(), count)),
                    Some((first, n)) if *n != count => {
                        return Err(CaptureError::VideoLength {
                            path: video.clone(),
                            frames: count,
                            reference: first.clone(),
                            expected: *n,
                        });
                    }
                    _ => {}
                }
                if fps.is_none() {
                    fps = extracted.info().fps;
                }
                let listed = (0..count)
                    .map(|i| {
                        let file = extracted
                            .frame_path(i)
                            .file_name()
                            .and_then(|n| n.to_str())
                            .unwrap_or_default()
                            .to_string();
                        (format!("{i:06}"), file)
                    })
                    .collect();
                (extracted.dir().to_path_buf(), listed, Some(video))
            } else {
                return Err(CaptureError::MissingCamera {
                    path: image_root.join(&name),
                    camera: name.clone(),
                });
            };
            let stems: Vec<String> = listed.iter().map(|(s, _)| s.clone()).collect();
            match &frames {
                None => frames = Some(stems),
                Some(reference) => {
                    let first = calibration.name(0);
                    if let Some(f) = reference.iter().find(|f| !stems.contains(f)) {
                        return Err(CaptureError::MissingFrame {
                            path: dir,
                            camera: name.clone(),
                            frame: f.clone(),
                            reference: first.to_string(),
                        });
                    }
                    if let Some(f) = stems.iter().find(|f| !reference.contains(f)) {
                        return Err(CaptureError::MissingFrame {
                            path: image_dirs[0].clone(),
                            camera: first.to_string(),
                            frame: f.clone(),
                            reference: name.clone(),
                        });
                    }
                }
            }
            files.push(listed.into_iter().map(|(_, f)| f).collect());
            image_dirs.push(dir);
            videos.push(video);
        }
        let frames = frames.unwrap_or_default();
        if frames.is_empty() {
            return Err(CaptureError::NoFrames { path: image_root });
        }
        let has_masks = root.join("masks").is_dir();
        let keypoints = find_keypoints(root, info.keypoints.as_ref(), &calibration, &frames)?;
        Ok(Capture {
            root: root.to_path_buf(),
            calibration,
            frames,
            files,
            image_dirs,
            videos,
            calibration_files,
            masks_dir: root.join("masks"),
            has_masks,
            fps_from_video: info.fps.is_none() && fps.is_some(),
            fps: info.fps.or(fps),
            keypoints,
        })
    }

    /// The same capture with its foreground masks taken from `dir`
    /// (`dir/<camera>/<frame>.png`) instead of its own `masks/`: masks made for it, e.g.
    /// by background subtraction.
    pub fn with_masks(mut self, dir: &Path) -> Capture {
        self.masks_dir = dir.to_path_buf();
        self.has_masks = dir.is_dir();
        self
    }

    /// The calibration's files: (intrinsics, extrinsics), the same file twice for a
    /// calibration in one file.
    pub fn calibration_files(&self) -> (&Path, &Path) {
        (&self.calibration_files.0, &self.calibration_files.1)
    }

    /// The video camera `cam` (calibration index) was decoded from, if any.
    pub fn video(&self, cam: usize) -> Option<&Path> {
        self.videos.get(cam)?.as_deref()
    }

    /// Frames per second, when the capture states it (`capture.json`: `{ "fps": 25 }`, else
    /// its videos' frame rate).
    pub fn fps(&self) -> Option<f64> {
        self.fps
    }

    /// Where [`Capture::fps`] comes from: `capture.json` or `video`.
    pub fn fps_source(&self) -> &'static str {
        if self.fps_from_video {
            "video"
        } else {
            "capture.json"
        }
    }

    /// The capture folder.
    pub fn root(&self) -> &Path {
        &self.root
    }
    /// Cameras, in the order of `intri.yml`.
    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }
    /// Frame names, sorted.
    pub fn frames(&self) -> &[String] {
        &self.frames
    }
    /// Whether the capture has a `masks/` folder.
    pub fn has_masks(&self) -> bool {
        self.has_masks
    }

    /// The capture's 2-D keypoints, when it has a keypoint folder.
    pub fn keypoints(&self) -> Option<&KeypointSource> {
        self.keypoints.as_ref()
    }

    fn frame_index(&self, frame: &str) -> Result<usize, CaptureError> {
        self.frames
            .iter()
            .position(|f| f == frame)
            .ok_or_else(|| CaptureError::UnknownFrame {
                path: self.root.clone(),
                frame: frame.to_string(),
            })
    }

    /// The image file of camera `cam` (calibration index) in frame `index`.
    pub(crate) fn image_path(&self, cam: usize, index: usize) -> PathBuf {
        self.image_dirs[cam].join(&self.files[cam][index])
    }

    /// The mask file of camera `cam` (calibration index) in frame `index`.
    pub(crate) fn mask_path(&self, cam: usize, index: usize) -> PathBuf {
        self.masks_dir
            .join(self.calibration.name(cam))
            .join(format!("{}.png", self.frames[index]))
    }

    /// The image size (width, height) of every camera in `frame`, in calibration order,
    /// read from the files' headers.
    pub fn image_sizes(&self, frame: &str) -> Result<Vec<(usize, usize)>, CaptureError> {
        let index = self.frame_index(frame)?;
        (0..self.calibration.len())
            .map(|cam| {
                let path = self.image_path(cam, index);
                let (w, h) =
                    image::image_dimensions(&path).map_err(|e| CaptureError::Unreadable {
                        path: path.clone(),
                        message: e.to_string(),
                    })?;
                Ok((w as usize, h as usize))
            })
            .collect()
    }

    /// Decodes the image of camera `cam` (calibration index) in `frame`.
    pub fn load_image(&self, cam: usize, frame: &str) -> Result<RgbImage, CaptureError> {
        let index = self.frame_index(frame)?;
        if cam >= self.image_dirs.len() {
            return Err(CaptureError::UnknownFrame {
                path: self.root.clone(),
                frame: format!("{frame} of camera {cam}"),
            });
        }
        Ok(decode(&self.image_path(cam, index))?.to_rgb8())
    }

    /// Decodes the images of `frame` only, in calibration order.
    pub fn load_images(&self, frame: &str) -> Result<Vec<RgbImage>, CaptureError> {
        let index = self.frame_index(frame)?;
        (0..self.calibration.len())
            .map(|cam| Ok(decode(&self.image_path(cam, index))?.to_rgb8()))
            .collect()
    }

    /// Decodes the masks of `frame` (`None` when the capture has none), in calibration
    /// order; each must have the size of its image.
    pub fn load_masks(&self, frame: &str) -> Result<Option<Vec<GrayImage>>, CaptureError> {
        if !self.has_masks {
            return Ok(None);
        }
        let sizes = self.image_sizes(frame)?;
        let mut masks = Vec::with_capacity(sizes.len());
        for (cam, (w, h)) in sizes.into_iter().enumerate() {
            masks.push(self.mask(self.calibration.name(cam), frame, (w as u32, h as u32))?);
        }
        Ok(Some(masks))
    }

    /// The mask of camera `cam` in `frame`, which must be `size` (the image's).
    fn mask(&self, cam: &str, frame: &str, size: (u32, u32)) -> Result<GrayImage, CaptureError> {
        let path = self.masks_dir.join(cam).join(format!("{frame}.png"));
        if !path.is_file() {
            return Err(CaptureError::MissingMask {
                path,
                camera: cam.to_string(),
                frame: frame.to_string(),
            });
        }
        let mask = decode(&path)?.to_luma8();
        if mask.dimensions() != size {
            return Err(CaptureError::ImageSize {
                path,
                camera: cam.to_string(),
                expected: size,
                got: mask.dimensions(),
            });
        }
        Ok(mask)
    }

    /// Decodes the images (and masks, when present) of `frame`, in calibration order.
    /// A mask must have the size of its image.
    pub fn load_frame(&self, frame: &str) -> Result<Frame, CaptureError> {
        let index = self.frame_index(frame)?;
        let mut images = Vec::with_capacity(self.files.len());
        let mut masks = self.has_masks.then(Vec::new);
        for cam in 0..self.calibration.len() {
            let image = decode(&self.image_path(cam, index))?.to_rgb8();
            if let Some(masks) = masks.as_mut() {
                masks.push(self.mask(self.calibration.name(cam), frame, image.dimensions())?);
            }
            images.push(image);
        }
        Ok(Frame {
            name: frame.to_string(),
            images,
            masks,
        })
    }

    /// The point cloud `clouds/<frame>.ply`, if the capture has one for this frame.
    pub fn cloud(&self, frame: &str) -> Result<Option<Vec<Point3<f64>>>, CaptureError> {
        self.frame_index(frame)?;
        let path = self.root.join("clouds").join(format!("{frame}.ply"));
        if !path.is_file() {
            return Ok(None);
        }
        Ok(Some(read_points(&path)?))
    }
}
