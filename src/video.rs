//! Video input: a camera's video (`videos/<cam>.mp4`, or any file FFmpeg plays) turned
//! into numbered frames that load like a capture's images.
//!
//! ```no_run
//! use std::path::Path;
//!
//! let video = softcap::video::extract_to_cache(Path::new("videos/cam01.mp4"), &mut |done, total| {
//!     eprintln!("{done}/{total}");
//! })?;
//! let (width, height) = video.frame_size();
//! let frame = video.load(video.frame_count() - 1)?; // an RgbImage of width × height
//! # Ok::<(), softcap::video::VideoError>(())
//! ```
//!
//! **The system FFmpeg, through a pipe.** Videos are decoded by the `ffmpeg` and
//! `ffprobe` programs (FFmpeg 4.4 or newer; Debian/Ubuntu `apt-get install ffmpeg`,
//! macOS `brew install ffmpeg`) rather than by a linked crate: `ffmpeg-next` needs
//! FFmpeg's development packages (about 170 MB) and libclang to build, for every
//! build of softcap, while the programs are one package that plays every codec and
//! container FFmpeg knows (H.264, H.265, VP9, AV1, MJPEG, …, in MP4, MKV, WebM, AVI,
//! MOV). `ffmpeg` decodes the first video stream and writes its frames, converted to
//! 8-bit RGB whatever the source's pixel format (`yuv420p`, `yuvj420p`, 10-bit, …), as
//! uncompressed PAM images on its standard output; softcap reads them there.
//!
//! **Frame numbers.** Frames are numbered from 0 in the order the decoder delivers them
//! (presentation order), every frame exactly once (`-fps_mode passthrough`: none dropped
//! or duplicated to fit a frame rate), which is the numbering of FFmpeg's own
//! `select=eq(n\,N)`. [`probe`] counts the frames by decoding them (`-count_frames`),
//! since a container's stated count can be wrong, and [`extract`] checks that it got
//! exactly as many. A video that states more frames than decode, with decoder errors,
//! is refused as damaged: a dropped frame would shift every later frame against the
//! other cameras.
//!
//! **Extract once, then read PNG files.** A capture visits frames out of order (one frame
//! initialized, tracking forwards then backwards from it, then rounds over all frames),
//! so every frame must be cheap to reach at any time. Measured on the shared 2-core VM,
//! other builds running, with the 100-frame 1080 × 1920 sample videos (`cargo run
//! --release --example video_access`, BENCHMARKS.md):
//!
//! - seeking to one frame (`ffmpeg -ss`, a process per frame) decodes from the key frame
//!   before it: 0.35–0.60 s for frame 0, 0.99–1.7 s for frame 99 (cam01's only key
//!   frame is its frame 0); the right frame every time, but minutes per camera and round
//!   of a 100-frame capture;
//! - decoding in order through a pipe: 32–84 ms a frame (13 ms on an idle machine), but a
//!   cursor that only moves forwards must start again from frame 0 for every step of
//!   tracking backwards, which makes it quadratic (about 1,300 frames decoded to track 50
//!   frames backwards), and keeping decoded frames instead costs 6.2 MB each;
//! - extracting once: 52–75 ms a frame, counting the frames included, then 14–22 ms to
//!   read any frame back, in any order; 1.7–2.3 MB of disk per frame.
//!
//! So [`extract`] decodes the video once, in order, and writes every frame as a PNG file,
//! encoded on all cores while FFmpeg decodes: fast compression after the `Up` filter,
//! the quickest to read back of the filters measured (13–24 ms against 26–47 ms for the
//! adaptive filter, for files 20–33 % larger). FFmpeg's own PNG writer
//! (`-compression_level 1`) took 2.6–2.9 times as long, with files 8–23 % larger that
//! read back in 24–40 ms.
//!
//! **The cache.** `extract(video, dir, …)` writes `dir/000000.png`, `dir/000001.png`, …
//! and `dir/done.json` (the source's path, size and modification time, the frame count
//! and size) into a temporary sibling folder, renamed to `dir` once complete, so an
//! interrupted or failed extraction never leaves a folder that looks complete. A later
//! call with the same video finds `done.json`, checks it against the video and the
//! files, and reuses the frames without starting FFmpeg; a cache of another version of
//! the video, or with frames missing, is extracted again. [`extract_to_cache`] uses
//! `default_cache_dir()/<cache_key(video)>`. Cached frames can be deleted at any time
//! (`rm -r ~/.cache/softcap`).
//!
//! **Several extractions of one video at once.** Within a process, extractions into the
//! same folder take turns (a lock per folder), so threads that open the same capture
//! decode each video once and the later ones reuse the first one's frames. Across
//! processes each extraction writes its own temporary folder
//! (`.NAME.partial-PID-N`), and a complete folder another process renamed into place
//! first is reused, never removed.

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::UNIX_EPOCH;

use image::RgbImage;
use sha2::{Digest, Sha256};

use crate::capture::{CaptureError, MAX_IMAGE_PIXELS, decode_image};

const FFMPEG: &str = "ffmpeg";
const FFPROBE: &str = "ffprobe";

/// The name of the file that marks a complete frame folder.
pub const DONE_FILE: &str = "done.json";

const DONE_FORMAT: &str = "softcap video frames";
const DONE_VERSION: u32 = 1;

/// What [`probe`] finds out about a video's first video stream.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoInfo {
    /// Frame width in pixels, as decoded (a rotation the file states is applied).
    pub width: u32,
    /// Frame height in pixels.
    pub height: u32,
    /// The number of frames, counted by decoding them.
    pub frames: usize,
    /// FFmpeg's name of the codec: `h264`, `vp9`, `hevc`, …
    pub codec: String,
    /// The average frame rate the file states (frames per second), when it states one.
    pub fps: Option<f64>,
}

/// A video could not be read; every variant names the file (or the frame folder) and
/// says what to do.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    #[error("{path}: no such file")]
    NotFound { path: PathBuf },
    /// The operating system refused an operation on the file.
    #[error("{path}: {error}")]
    Os {
        path: PathBuf,
        error: std::io::Error,
    },
    /// `ffmpeg` or `ffprobe` is not installed (not on the `PATH`).
    #[error(
        "{path}: reading a video needs `{tool}` (part of FFmpeg), which is not on the PATH \
         ({search}); install it: apt-get install ffmpeg (Debian, Ubuntu) or brew install \
         ffmpeg (macOS), or add the folder that holds it to PATH"
    )]
    ToolMissing {
        path: PathBuf,
        tool: &'static str,
        search: String,
    },
    /// FFmpeg cannot play the file: not a video, damaged, or cut short.
    #[error(
        "{path}: not a playable video ({message}); expected a complete video file (MP4, MKV, \
         WebM, AVI, MOV, …)"
    )]
    Unplayable { path: PathBuf, message: String },
    /// The file holds no video stream (audio only, say).
    #[error("{path}: holds no video stream; expected a video file")]
    NoVideoStream { path: PathBuf },
    /// The video stream has no frame that decodes.
    #[error(
        "{path}: no frame of the video decodes{message}; the file is damaged or cut short: \
         copy or export it again"
    )]
    NoFrames { path: PathBuf, message: String },
    /// Fewer frames decode than the file states, with decoder errors.
    #[error(
        "{path}: only {decoded} of the {declared} frames the file states decode ({message}); \
         the file is damaged or cut short: copy or export it again"
    )]
    Damaged {
        path: PathBuf,
        decoded: usize,
        declared: usize,
        message: String,
    },
    /// `ffmpeg` stopped with an error before the end of the video.
    #[error("{path}: ffmpeg failed ({status}) after {frames} of {expected} frames: {message}")]
    Ffmpeg {
        path: PathBuf,
        status: String,
        frames: usize,
        expected: usize,
        message: String,
    },
    /// `ffmpeg` delivered another number of frames than `ffprobe` counted.
    #[error(
        "{path}: ffmpeg decoded {got} frames where ffprobe counted {expected}; the frames \
         cannot be numbered reliably: re-encode the video (ffmpeg -i IN -c:v libx264 OUT.mp4)"
    )]
    FrameCount {
        path: PathBuf,
        expected: usize,
        got: usize,
    },
    /// The frames do not all have one size.
    #[error(
        "{path}: frame {index} is {got:?} pixels but frame 0 is {expected:?}: a video whose \
         frame size changes is not supported; re-encode it at one size (ffmpeg -i IN -vf \
         scale=W:H OUT.mp4)"
    )]
    SizeChange {
        path: PathBuf,
        index: usize,
        expected: (u32, u32),
        got: (u32, u32),
    },
    /// A frame is larger than a capture image may be.
    #[error(
        "{path}: frames of {width} × {height} pixels, more than the {MAX_IMAGE_PIXELS} \
         (8192 × 8192) a capture image may have"
    )]
    TooLarge {
        path: PathBuf,
        width: u32,
        height: u32,
    },
    /// What `ffmpeg` wrote on its output is not the image stream asked for.
    #[error("{path}: unexpected output of ffmpeg: {message}")]
    Output { path: PathBuf, message: String },
    /// The folder given for the frames holds something else.
    #[error("{dir}: not a frame folder ({what}); extract into a new or empty folder")]
    NotACache { dir: PathBuf, what: String },
    /// A frame index beyond the video.
    #[error("{dir}: no frame {index}: the video has {frames} frames (0 to {last})", last = .frames.saturating_sub(1))]
    NoSuchFrame {
        dir: PathBuf,
        index: usize,
        frames: usize,
    },
    /// A cached frame cannot be decoded (the cache was damaged after extraction).
    #[error("{path}: unreadable frame ({message}); delete the folder {dir} to extract it again")]
    Frame {
        path: PathBuf,
        dir: PathBuf,
        message: String,
    },
}

fn os(path: &Path, error: std::io::Error) -> VideoError {
    VideoError::Os {
        path: path.to_path_buf(),
        error,
    }
}

/// Starts `tool` with no input and its output and messages piped back; a missing
/// program becomes [`VideoError::ToolMissing`] naming `video`.
fn spawn(command: &mut Command, tool: &'static str, video: &Path) -> Result<Child, VideoError> {
    command
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    command.spawn().map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            VideoError::ToolMissing {
                path: video.to_path_buf(),
                tool,
                search: std::env::var("PATH").unwrap_or_else(|_| "PATH is not set".into()),
            }
        } else {
            os(Path::new(tool), e)
        }
    })
}

/// FFmpeg's messages, shortened to their last few distinct lines: the `[demuxer @ 0x…]`
/// prefixes and the input's name removed, at most 400 characters.
fn shorten(stderr: &str, input: &str) -> String {
    let mut lines: Vec<String> = Vec::new();
    for line in stderr.lines() {
        let mut line = line.trim();
        if line.starts_with('[')
            && let Some(end) = line.find("] ")
        {
            line = line[end + 2..].trim();
        }
        if let Some(rest) = line.strip_prefix(input) {
            line = rest.trim_start_matches(':').trim();
        }
        if line.is_empty() {
            continue;
        }
        lines.retain(|l| l != line);
        lines.push(line.to_string());
    }
    let start = lines.len().saturating_sub(3);
    let mut out = lines[start..].join("; ");
    if out.chars().count() > 400 {
        out = format!("{}…", out.chars().take(400).collect::<String>());
    }
    out
}

/// The file's identity: where it is, its size and its modification time.
#[derive(Debug, Clone, PartialEq)]
struct Source {
    canonical: PathBuf,
    size: u64,
    mtime_ns: i64,
}

fn source(video: &Path) -> Result<Source, VideoError> {
    let meta = std::fs::metadata(video).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            VideoError::NotFound {
                path: video.to_path_buf(),
            }
        } else {
            os(video, e)
        }
    })?;
    if !meta.is_file() {
        return Err(VideoError::Unplayable {
            path: video.to_path_buf(),
            message: "a folder, not a file".into(),
        });
    }
    let canonical = std::fs::canonicalize(video).map_err(|e| os(video, e))?;
    let mtime = meta.modified().map_err(|e| os(video, e))?;
    let mtime_ns = match mtime.duration_since(UNIX_EPOCH) {
        Ok(d) => i64::try_from(d.as_nanos()).unwrap_or(i64::MAX),
        Err(e) => i64::try_from(e.duration().as_nanos()).map_or(i64::MIN, |n| -n),
    };
    Ok(Source {
        canonical,
        size: meta.len(),
        mtime_ns,
    })
}

/// The argument that names `path` to FFmpeg as a plain file (`file:` keeps a name
/// such as `a:b.mp4` or `-x.mp4` from being read as a protocol or an option).
fn ffmpeg_input(path: &Path) -> std::ffi::OsString {
    let mut arg = std::ffi::OsString::from("file:");
    arg.push(path.as_os_str());
    arg
}

#[derive(Debug, serde::Deserialize)]
struct ProbeOutput {
    #[serde(default)]
    streams: Vec<ProbeStream>,
}

#[derive(Debug, serde::Deserialize)]
struct ProbeStream {
    codec_name: Option<String>,
    width: Option<u32>,
    height: Option<u32>,
    nb_frames: Option<String>,
    nb_read_frames: Option<String>,
    avg_frame_rate: Option<String>,
    #[serde(default)]
    side_data_list: Vec<ProbeSideData>,
}

#[derive(Debug, serde::Deserialize)]
struct ProbeSideData {
    rotation: Option<f64>,
}

/// `"30000/1001"` → 29.97; `"0/0"` and anything unparsable → `None`.
fn parse_rate(rate: &str) -> Option<f64> {
    let (n, d) = rate.split_once('/').unwrap_or((rate, "1"));
    let fps = n.trim().parse::<f64>().ok()? / d.trim().parse::<f64>().ok()?;
    (fps.is_finite() && fps > 0.0).then_some(fps)
}

/// Reads what a video is: its first video stream's frame size, codec, frame rate and
/// the number of frames, counted by decoding every frame with `ffprobe -count_frames`
/// (about as long as decoding the video once). Errors name `path`: a missing file, a
/// missing `ffprobe`, a file FFmpeg cannot play, no video stream, no frame that decodes,
/// fewer frames decoding than the file states.
pub fn probe(path: &Path) -> Result<VideoInfo, VideoError> {
    probe_with(FFPROBE, path)
}

fn probe_with(ffprobe: &'static str, path: &Path) -> Result<VideoInfo, VideoError> {
    let src = source(path)?;
    let input = ffmpeg_input(&src.canonical);
    let child = spawn(
        Command::new(ffprobe)
            .args(["-v", "warning", "-select_streams", "V:0", "-count_frames"])
            .args([
                "-show_entries",
                "stream=codec_name,width,height,nb_frames,nb_read_frames,avg_frame_rate\
                 :stream_side_data=rotation",
                "-of",
                "json",
            ])
            .arg(&input),
        ffprobe,
        path,
    )?;
    let out = child.wait_with_output().map_err(|e| os(path, e))?;
    let message = shorten(
        &String::from_utf8_lossy(&out.stderr),
        &input.to_string_lossy(),
    );
    let unplayable = |message: String| VideoError::Unplayable {
        path: path.to_path_buf(),
        message: if message.is_empty() {
            "ffprobe failed without a message".into()
        } else {
            message
        },
    };
    if !out.status.success() {
        return Err(unplayable(message));
    }
    let parsed: ProbeOutput = serde_json::from_slice(&out.stdout)
        .map_err(|e| unplayable(format!("ffprobe's report is unreadable: {e}")))?;
    let Some(stream) = parsed.streams.into_iter().next() else {
        return Err(VideoError::NoVideoStream {
            path: path.to_path_buf(),
        });
    };
    let decoded = stream
        .nb_read_frames
        .as_deref()
        .and_then(|n| n.parse::<usize>().ok())
        .unwrap_or(0);
    if decoded == 0 {
        return Err(VideoError::NoFrames {
            path: path.to_path_buf(),
            message: if message.is_empty() {
                String::new()
            } else {
                format!(" ({message})")
            },
        });
    }
    let declared = stream
        .nb_frames
        .as_deref()
        .and_then(|n| n.parse::<usize>().ok());
    if let Some(declared) = declared
        && declared > decoded
        && !message.is_empty()
    {
        return Err(VideoError::Damaged {
            path: path.to_path_buf(),
            decoded,
            declared,
            message,
        });
    }
    let (Some(mut width), Some(mut height)) = (stream.width, stream.height) else {
        return Err(unplayable("ffprobe states no frame size".into()));
    };
    // FFmpeg turns frames by the rotation the file states (a phone held upright).
    let quarter_turn = stream
        .side_data_list
        .iter()
        .filter_map(|s| s.rotation)
        .any(|r| (r.round() as i64).rem_euclid(180) == 90);
    if quarter_turn {
        std::mem::swap(&mut width, &mut height);
    }
    Ok(VideoInfo {
        width,
        height,
        frames: decoded,
        codec: stream.codec_name.unwrap_or_else(|| "unknown".into()),
        fps: stream.avg_frame_rate.as_deref().and_then(parse_rate),
    })
}

/// `dir/done.json`: what a complete frame folder was extracted from.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
struct Done {
    format: String,
    version: u32,
    source: PathBuf,
    source_size: u64,
    source_mtime_ns: i64,
    frames: usize,
    width: u32,
    height: u32,
    codec: String,
    fps: Option<f64>,
}

/// A video's frames extracted into a folder, one PNG file per frame.
#[derive(Debug, Clone)]
pub struct ExtractedVideo {
    dir: PathBuf,
    info: VideoInfo,
    reused: bool,
}

impl ExtractedVideo {
    /// The folder that holds the frames.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The video's description; `width` and `height` are those of the frames written.
    pub fn info(&self) -> &VideoInfo {
        &self.info
    }

    /// The number of frames, numbered `0..frame_count()`.
    pub fn frame_count(&self) -> usize {
        self.info.frames
    }

    /// Every frame's (width, height) in pixels.
    pub fn frame_size(&self) -> (u32, u32) {
        (self.info.width, self.info.height)
    }

    /// Whether the frames were found already extracted (no FFmpeg run).
    pub fn reused(&self) -> bool {
        self.reused
    }

    /// The PNG file of frame `index` (`dir/000042.png`), whether or not it exists.
    pub fn frame_path(&self, index: usize) -> PathBuf {
        self.dir.join(frame_name(index))
    }

    /// Decodes frame `index` (from 0).
    pub fn load(&self, index: usize) -> Result<RgbImage, VideoError> {
        if index >= self.info.frames {
            return Err(VideoError::NoSuchFrame {
                dir: self.dir.clone(),
                index,
                frames: self.info.frames,
            });
        }
        let path = self.frame_path(index);
        let bytes = std::fs::read(&path).map_err(|e| os(&path, e))?;
        let frame_error = |message: String| VideoError::Frame {
            path: path.clone(),
            dir: self.dir.clone(),
            message,
        };
        let image = decode_image(&bytes, &path)
            .map_err(|e| {
                frame_error(match e {
                    CaptureError::Unreadable { message, .. } => message,
                    e => e.to_string(),
                })
            })?
            .into_rgb8();
        if image.dimensions() != self.frame_size() {
            return Err(frame_error(format!(
                "{:?} pixels where the video's frames are {:?}",
                image.dimensions(),
                self.frame_size()
            )));
        }
        Ok(image)
    }
}

fn frame_name(index: usize) -> String {
    format!("{index:06}.png")
}

/// The index of a file name written by [`extract`] (`000042.png` → 42).
fn frame_index(name: &str) -> Option<usize> {
    let digits = name.strip_suffix(".png")?;
    if digits.len() < 6 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// A complete frame folder of this very source, or `None`.
fn reuse(dir: &Path, src: &Source) -> Option<ExtractedVideo> {
    let text = std::fs::read(dir.join(DONE_FILE)).ok()?;
    let done: Done = serde_json::from_slice(&text).ok()?;
    if done.format != DONE_FORMAT
        || done.version != DONE_VERSION
        || done.source != src.canonical
        || done.source_size != src.size
        || done.source_mtime_ns != src.mtime_ns
        || done.frames == 0
    {
        return None;
    }
    // Every frame present and not empty, nothing else numbered.
    let mut seen = vec![false; done.frames];
    for entry in std::fs::read_dir(dir).ok()? {
        let entry = entry.ok()?;
        let Some(index) = entry.file_name().to_str().and_then(frame_index) else {
            continue;
        };
        if index >= done.frames || entry.metadata().ok()?.len() == 0 {
            return None;
        }
        seen[index] = true;
    }
    if !seen.iter().all(|&s| s) {
        return None;
    }
    Some(ExtractedVideo {
        dir: dir.to_path_buf(),
        info: VideoInfo {
            width: done.width,
            height: done.height,
            frames: done.frames,
            codec: done.codec,
            fps: done.fps,
        },
        reused: true,
    })
}

/// Refuses to replace a folder that holds anything but frames and `done.json`.
fn check_replaceable(dir: &Path) -> Result<(), VideoError> {
    let meta = match std::fs::symlink_metadata(dir) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(os(dir, e)),
    };
    let not_a_cache = |what: String| VideoError::NotACache {
        dir: dir.to_path_buf(),
        what,
    };
    if !meta.is_dir() {
        return Err(not_a_cache("it is a file".into()));
    }
    for entry in std::fs::read_dir(dir).map_err(|e| os(dir, e))? {
        let entry = entry.map_err(|e| os(dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let is_file = entry.file_type().map_err(|e| os(dir, e))?.is_file();
        if !is_file || (name != DONE_FILE && frame_index(&name).is_none()) {
            return Err(not_a_cache(format!("it holds `{name}`")));
        }
    }
    Ok(())
}

/// Extracts every frame of `video` into `dir` as `dir/000000.png`, `dir/000001.png`, …
/// (8-bit RGB, numbered from 0 in decoding order, none dropped or duplicated), or
/// reuses `dir` when it already holds this video's frames (same path, size and
/// modification time, every frame present). `progress(done, total)` is called as
/// frames are decoded.
///
/// The frames are written into a temporary sibling folder that becomes `dir` only when
/// complete; a failed extraction removes it and leaves `dir` as it was. An existing `dir`
/// holding anything but frames and `done.json` is refused, never emptied.
pub fn extract(
    video: &Path,
    dir: &Path,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ExtractedVideo, VideoError> {
    extract_with((FFPROBE, FFMPEG), video, dir, progress)
}

/// [`extract`] into `default_cache_dir()/<cache_key(video)>`.
pub fn extract_to_cache(
    video: &Path,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ExtractedVideo, VideoError> {
    let dir = default_cache_dir().join(cache_key(video)?);
    extract(video, &dir, progress)
}

/// The lock that extractions into `dir` take within this process, so that two threads
/// never decode the same video into the same folder at once.
fn folder_lock(dir: &Path) -> Arc<Mutex<()>> {
    static LOCKS: Mutex<Option<HashMap<PathBuf, Arc<Mutex<()>>>>> = Mutex::new(None);
    let mut locks = LOCKS.lock().unwrap_or_else(|e| e.into_inner());
    let key = std::path::absolute(dir).unwrap_or_else(|_| dir.to_path_buf());
    locks
        .get_or_insert_with(HashMap::new)
        .entry(key)
        .or_default()
        .clone()
}

/// A temporary folder name unique to this extraction: `.NAME.partial-PID-N`.
fn partial_name(name: &str) -> String {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    format!(".{name}.partial-{}-{n}", std::process::id())
}

fn extract_with(
    (ffprobe, ffmpeg): (&'static str, &'static str),
    video: &Path,
    dir: &Path,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ExtractedVideo, VideoError> {
    let src = source(video)?;
    let lock = folder_lock(dir);
    let _turn = lock.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(done) = reuse(dir, &src) {
        progress(done.frame_count(), done.frame_count());
        return Ok(done);
    }
    check_replaceable(dir)?;
    let probed = probe_with(ffprobe, video)?;

    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "frames".into());
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).map_err(|e| os(&parent, e))?;
    remove_abandoned(&parent, &name);
    let tmp = parent.join(partial_name(&name));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| os(&tmp, e))?;
    }
    std::fs::create_dir(&tmp).map_err(|e| os(&tmp, e))?;

    let result = (|| {
        let (frames, (width, height)) =
            decode_into(ffmpeg, video, &src, &tmp, probed.frames, progress)?;
        if frames != probed.frames {
            return Err(VideoError::FrameCount {
                path: video.to_path_buf(),
                expected: probed.frames,
                got: frames,
            });
        }
        let info = VideoInfo {
            width,
            height,
            ..probed
        };
        let done = Done {
            format: DONE_FORMAT.into(),
            version: DONE_VERSION,
            source: src.canonical.clone(),
            source_size: src.size,
            source_mtime_ns: src.mtime_ns,
            frames,
            width,
            height,
            codec: info.codec.clone(),
            fps: info.fps,
        };
        let path = tmp.join(DONE_FILE);
        let text = serde_json::to_vec_pretty(&done).expect("done.json serializes");
        std::fs::write(&path, text).map_err(|e| os(&path, e))?;
        // Another process may have completed the same extraction meanwhile: its frames
        // are as good as these, and someone may be reading them already.
        if let Some(done) = reuse(dir, &src) {
            return Ok(done);
        }
        if std::fs::symlink_metadata(dir).is_ok() {
            std::fs::remove_dir_all(dir).map_err(|e| os(dir, e))?;
        }
        if let Err(e) = std::fs::rename(&tmp, dir) {
            return match reuse(dir, &src) {
                Some(done) => Ok(done),
                None => Err(os(dir, e)),
            };
        }
        Ok(ExtractedVideo {
            dir: dir.to_path_buf(),
            info,
            reused: false,
        })
    })();
    if tmp.exists() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result
}

/// Removes the temporary folders `.NAME.partial-PID-N` beside the frame folder `NAME`
/// that were left by extractions killed before they finished: those of processes that
/// no longer run (known only where `/proc` lists processes; elsewhere they stay).
fn remove_abandoned(parent: &Path, name: &str) {
    let proc = Path::new("/proc");
    if !proc.join("self").exists() {
        return;
    }
    let prefix = format!(".{name}.partial-");
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    for entry in entries.flatten() {
        let file = entry.file_name();
        let Some(rest) = file.to_str().and_then(|f| f.strip_prefix(&prefix)) else {
            continue;
        };
        let pid = rest.split('-').next().unwrap_or(rest);
        if pid.parse::<u32>().is_ok() && !proc.join(pid).exists() {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}

/// Runs `ffmpeg` on `video`, writing its frames into `out` as PNG files; returns the
/// number of frames and their size.
fn decode_into(
    ffmpeg: &'static str,
    video: &Path,
    src: &Source,
    out: &Path,
    expected: usize,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<(usize, (u32, u32)), VideoError> {
    // `-fps_mode` appeared in FFmpeg 5.1; `-vsync` is its older name.
    let mut last = None;
    for sync in [["-fps_mode", "passthrough"], ["-vsync", "passthrough"]] {
        match run_ffmpeg(ffmpeg, &sync, video, src, out, expected, progress) {
            Err(VideoError::Ffmpeg {
                frames: 0, message, ..
            }) if message.contains(sync[0].trim_start_matches('-'))
                && message.contains("ption") =>
            {
                last = Some(message);
            }
            result => return result,
        }
    }
    Err(VideoError::Ffmpeg {
        path: video.to_path_buf(),
        status: "refused its options".into(),
        frames: 0,
        expected,
        message: last.unwrap_or_default(),
    })
}

fn run_ffmpeg(
    ffmpeg: &'static str,
    sync: &[&str],
    video: &Path,
    src: &Source,
    out: &Path,
    expected: usize,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<(usize, (u32, u32)), VideoError> {
    let input = ffmpeg_input(&src.canonical);
    let mut child = spawn(
        Command::new(ffmpeg)
            .args(["-nostdin", "-hide_banner", "-loglevel", "error", "-i"])
            .arg(&input)
            .args(["-map", "0:V:0"])
            .args(sync)
            .args(["-pix_fmt", "rgb24", "-c:v", "pam", "-f", "image2pipe", "-"]),
        ffmpeg,
        video,
    )?;
    let stdout = child.stdout.take().expect("piped stdout");
    let mut stderr = child.stderr.take().expect("piped stderr");
    let errors = std::thread::spawn(move || {
        let mut text = Vec::new();
        let _ = stderr.read_to_end(&mut text);
        text
    });

    let failed = AtomicBool::new(false);
    let first_error: Mutex<Option<VideoError>> = Mutex::new(None);
    let fail = |e: VideoError| {
        let mut slot = first_error.lock().unwrap_or_else(|p| p.into_inner());
        slot.get_or_insert(e);
        failed.store(true, Ordering::SeqCst);
    };
    let workers = rayon::current_num_threads().clamp(1, 16);
    let (tx, rx) = mpsc::sync_channel::<(usize, RgbImage)>(workers);
    let rx = Mutex::new(rx);
    let mut count = 0;
    let mut size = None;
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                loop {
                    let next = rx.lock().unwrap_or_else(|p| p.into_inner()).recv();
                    let Ok((index, frame)) = next else { break };
                    if failed.load(Ordering::SeqCst) {
                        continue; // drain, so that the reader never blocks
                    }
                    let path = out.join(frame_name(index));
                    if let Err(e) = write_png(&path, &frame) {
                        fail(os(&path, e));
                    }
                }
            });
        }
        let mut reader = BufReader::with_capacity(1 << 20, stdout);
        while !failed.load(Ordering::SeqCst) {
            match read_pam(&mut reader) {
                Ok(None) => break,
                Ok(Some(frame)) => {
                    let dims = frame.dimensions();
                    let first = *size.get_or_insert(dims);
                    if u64::from(dims.0) * u64::from(dims.1) > MAX_IMAGE_PIXELS {
                        fail(VideoError::TooLarge {
                            path: video.to_path_buf(),
                            width: dims.0,
                            height: dims.1,
                        });
                        break;
                    }
                    if dims != first {
                        fail(VideoError::SizeChange {
                            path: video.to_path_buf(),
                            index: count,
                            expected: first,
                            got: dims,
                        });
                        break;
                    }
                    if tx.send((count, frame)).is_err() {
                        break;
                    }
                    count += 1;
                    progress(count.min(expected), expected);
                }
                Err(message) => {
                    fail(VideoError::Output {
                        path: video.to_path_buf(),
                        message,
                    });
                    break;
                }
            }
        }
        drop(tx);
        if failed.load(Ordering::SeqCst) {
            let _ = child.kill();
        }
    });
    let status = child.wait().map_err(|e| os(video, e))?;
    let stderr = errors.join().unwrap_or_default();
    if let Some(e) = first_error.into_inner().unwrap_or_else(|p| p.into_inner()) {
        return Err(e);
    }
    if !status.success() {
        let message = shorten(&String::from_utf8_lossy(&stderr), &input.to_string_lossy());
        return Err(VideoError::Ffmpeg {
            path: video.to_path_buf(),
            status: status.to_string(),
            frames: count,
            expected,
            message: if message.is_empty() {
                "no message".into()
            } else {
                message
            },
        });
    }
    let Some(size) = size else {
        return Err(VideoError::NoFrames {
            path: video.to_path_buf(),
            message: String::new(),
        });
    };
    Ok((count, size))
}

/// Reads one PAM image (`P7`, RGB, 8 bits) from FFmpeg's output; `None` at the end of
/// the stream.
fn read_pam(reader: &mut impl BufRead) -> Result<Option<RgbImage>, String> {
    let (mut width, mut height, mut depth, mut maxval) = (None, None, None, None);
    let mut line = Vec::new();
    let mut first = true;
    loop {
        line.clear();
        let n = reader
            .by_ref()
            .take(256)
            .read_until(b'\n', &mut line)
            .map_err(|e| e.to_string())?;
        if n == 0 {
            return if first {
                Ok(None)
            } else {
                Err("the stream ends inside a frame header".into())
            };
        }
        let text = String::from_utf8_lossy(&line);
        let text = text.trim();
        if first {
            if text != "P7" {
                return Err(format!("a frame starts with {text:?}, not a PAM header"));
            }
            first = false;
            continue;
        }
        if text == "ENDHDR" {
            break;
        }
        let (key, value) = text.split_once(' ').unwrap_or((text, ""));
        let value = value.trim().parse::<u32>().ok();
        match key {
            "WIDTH" => width = value,
            "HEIGHT" => height = value,
            "DEPTH" => depth = value,
            "MAXVAL" => maxval = value,
            _ => {}
        }
    }
    let (Some(width), Some(height)) = (width, height) else {
        return Err("a frame header without WIDTH or HEIGHT".into());
    };
    if depth != Some(3) || maxval != Some(255) {
        return Err(format!(
            "frames of depth {depth:?} and maximum {maxval:?}, not 8-bit RGB"
        ));
    }
    if width == 0 || height == 0 || u64::from(width) * u64::from(height) > 4 * MAX_IMAGE_PIXELS {
        return Err(format!("a frame of {width} × {height} pixels"));
    }
    let mut data = vec![0u8; width as usize * height as usize * 3];
    reader.read_exact(&mut data).map_err(|e| {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            "the stream ends inside a frame".to_string()
        } else {
            e.to_string()
        }
    })?;
    Ok(RgbImage::from_raw(width, height, data))
}

/// Writes a frame as PNG: fast compression (fdeflate) after the `Up` filter, the
/// quickest to read back (BENCHMARKS.md).
fn write_png(path: &Path, frame: &RgbImage) -> std::io::Result<()> {
    use image::ImageEncoder;
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    let file = std::fs::File::create(path)?;
    let mut out = std::io::BufWriter::with_capacity(1 << 20, file);
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Up)
        .write_image(
            frame.as_raw(),
            frame.width(),
            frame.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map_err(std::io::Error::other)?;
    out.flush()
}

/// Where extracted frames go unless told otherwise: `$SOFTCAP_CACHE` when set, else
/// `$XDG_CACHE_HOME/softcap`, else `$HOME/.cache/softcap`, else `softcap` in the system's
/// temporary folder.
pub fn default_cache_dir() -> PathBuf {
    let var = |name: &str| std::env::var_os(name).filter(|v| !v.is_empty());
    if let Some(dir) = var("SOFTCAP_CACHE") {
        return PathBuf::from(dir);
    }
    if let Some(dir) = var("XDG_CACHE_HOME").map(PathBuf::from)
        && dir.is_absolute()
    {
        return dir.join("softcap");
    }
    if let Some(home) = var("HOME") {
        return PathBuf::from(home).join(".cache").join("softcap");
    }
    std::env::temp_dir().join("softcap")
}

/// A short name for `video`'s frame folder: 16 hex digits of the SHA-256 of its
/// canonical path, size and modification time, so that another file, or the same file
/// changed, gets another folder.
pub fn cache_key(video: &Path) -> Result<String, VideoError> {
    let src = source(video)?;
    let mut hash = Sha256::new();
    hash.update(src.canonical.as_os_str().as_encoded_bytes());
    hash.update([0]);
    hash.update(src.size.to_le_bytes());
    hash.update(src.mtime_ns.to_le_bytes());
    Ok(hash
        .finalize()
        .iter()
        .take(8)
        .map(|b| format!("{b:02x}"))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates() {
        assert_eq!(parse_rate("60/1"), Some(60.0));
        assert!((parse_rate("30000/1001").unwrap() - 29.97).abs() < 1e-3);
        assert_eq!(parse_rate("0/0"), None);
        assert_eq!(parse_rate("25"), Some(25.0));
        assert_eq!(parse_rate("x"), None);
    }

    #[test]
    fn frame_names() {
        assert_eq!(frame_name(0), "000000.png");
        assert_eq!(frame_name(1234567), "1234567.png");
        assert_eq!(frame_index("000042.png"), Some(42));
        assert_eq!(frame_index("1234567.png"), Some(1234567));
        assert_eq!(frame_index("42.png"), None);
        assert_eq!(frame_index("00004a.png"), None);
        assert_eq!(frame_index("000042.jpg"), None);
    }

    #[test]
    fn messages_are_shortened() {
        let stderr = "[mov,mp4,m4a,3gp,3g2,mj2 @ 0x56453241fc00] moov atom not found\n\
                      file:/v/a.mp4: Invalid data found when processing input\n";
        assert_eq!(
            shorten(stderr, "file:/v/a.mp4"),
            "moov atom not found; Invalid data found when processing input"
        );
        let many: String = (0..10).map(|i| format!("line {}\nsame\n", i % 5)).collect();
        assert_eq!(shorten(&many, "x"), "line 3; line 4; same");
        assert!(shorten(&"é".repeat(1000), "x").chars().count() <= 401);
        assert_eq!(shorten("", "x"), "");
    }

    #[test]
    fn pam_stream() {
        let mut bytes = Vec::new();
        for v in [10u8, 20] {
            bytes.extend_from_slice(
                b"P7\nWIDTH 2\nHEIGHT 1\nDEPTH 3\nMAXVAL 255\nTUPLTYPE RGB\nENDHDR\n",
            );
            bytes.extend_from_slice(&[v; 6]);
        }
        let mut r = std::io::Cursor::new(&bytes);
        assert_eq!(read_pam(&mut r).unwrap().unwrap().as_raw(), &vec![10; 6]);
        assert_eq!(read_pam(&mut r).unwrap().unwrap().as_raw(), &vec![20; 6]);
        assert!(read_pam(&mut r).unwrap().is_none());
        // Cut short inside the data, or not a PAM header.
        let mut r = std::io::Cursor::new(&bytes[..bytes.len() / 2 - 2]);
        assert!(read_pam(&mut r).unwrap_err().contains("inside a frame"));
        let mut r = std::io::Cursor::new(b"P6\n2 1\n255\n......".as_slice());
        assert!(read_pam(&mut r).unwrap_err().contains("not a PAM header"));
    }

    #[test]
    fn missing_tools_are_named() {
        let dir = std::env::temp_dir().join(format!("softcap-video-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let video = dir.join("cam01.mp4");
        std::fs::write(&video, b"not looked at").unwrap();
        let e = probe_with("softcap-no-such-ffprobe", &video).unwrap_err();
        let text = e.to_string();
        assert!(matches!(e, VideoError::ToolMissing { .. }), "{text}");
        assert!(text.contains("cam01.mp4") && text.contains("softcap-no-such-ffprobe"));
        assert!(text.contains("apt-get install ffmpeg") && text.contains("PATH"));
        let frames = dir.join("frames");
        let e = extract_with(
            ("softcap-no-such-ffprobe", "softcap-no-such-ffmpeg"),
            &video,
            &frames,
            &mut |_, _| {},
        )
        .unwrap_err();
        assert!(matches!(e, VideoError::ToolMissing { .. }), "{e}");
        assert!(!frames.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn cache_dir_and_key() {
        let dir = std::env::temp_dir().join(format!("softcap-video-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (a, b) = (dir.join("a.mp4"), dir.join("b.mp4"));
        std::fs::write(&a, b"one").unwrap();
        std::fs::write(&b, b"one").unwrap();
        let key = cache_key(&a).unwrap();
        assert_eq!(key.len(), 16);
        assert!(key.bytes().all(|c| c.is_ascii_hexdigit()));
        assert_eq!(key, cache_key(&a).unwrap());
        assert_ne!(key, cache_key(&b).unwrap());
        std::fs::write(&a, b"longer").unwrap();
        assert_ne!(key, cache_key(&a).unwrap());
        assert!(matches!(
            cache_key(&dir.join("none.mp4")),
            Err(VideoError::NotFound { .. })
        ));
        assert!(default_cache_dir().is_absolute() || std::env::var_os("SOFTCAP_CACHE").is_some());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
