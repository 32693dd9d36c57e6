//! File formats: reading and writing what users bring and take away.
//!
//! Every writer is atomic: it writes a temporary file beside the target and renames it,
//! so an interrupted run never leaves a half-written output.

pub mod bvh;
pub mod c3d;
pub mod checkpoint;
pub mod gltf;
pub mod joints;
pub mod motion;
pub mod openpose;
pub mod outputs;
pub mod pfm;
pub mod ply;
pub mod pose;
pub mod report;
pub mod result;

use std::io::Write;
use std::path::{Path, PathBuf};

/// A failure reading or writing a file; always names the file.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The operating system refused an operation on the file (the message states the
    /// system's reason, so it is not repeated as a source).
    #[error("{path}: {error}")]
    Os {
        path: PathBuf,
        error: std::io::Error,
    },
    /// The file was read but its content is not what the format requires.
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
}

impl IoError {
    pub(crate) fn os(path: &Path, source: std::io::Error) -> Self {
        IoError::Os {
            path: path.to_path_buf(),
            error: source,
        }
    }
    pub(crate) fn format(path: &Path, message: impl Into<String>) -> Self {
        IoError::Format {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}

/// Writes `path` atomically: `write` fills a temporary sibling file, which is then
/// renamed over `path`. Parent folders are created when missing.
pub fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<(), IoError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| IoError::os(dir, e))?;
    }
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(format!(".{}.tmp", std::process::id()));
    let tmp = PathBuf::from(tmp);
    let result = (|| {
        let file = std::fs::File::create(&tmp)?;
        let mut out = std::io::BufWriter::new(file);
        write(&mut out)?;
        out.flush()?;
        out.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(IoError::os(path, e));
    }
    Ok(())
}

/// Writes `img` (RGB, grey, …) as a PNG file, atomically.
pub fn write_png<P>(
    path: &Path,
    img: &image::ImageBuffer<P, Vec<P::Subpixel>>,
) -> Result<(), IoError>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
{
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png)
        .map_err(|e| IoError::format(path, format!("cannot encode PNG: {e}")))?;
    write_atomic(path, |w| w.write_all(buf.get_ref()))
}
