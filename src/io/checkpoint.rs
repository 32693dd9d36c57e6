//! `checkpoint.json`: an interrupted run's state ([`crate::pipeline::Checkpoint`]) with
//! the options it ran with, so that `softcap capture --resume` continues only the run
//! it belongs to. Written atomically beside `result.json` while the run goes on and
//! removed when it finishes.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{IoError, write_atomic};
use crate::pipeline::Checkpoint;

/// The file's name in an output folder.
pub const FILE_NAME: &str = "checkpoint.json";

/// A checkpoint and the run it belongs to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointFile {
    /// The command line and options of the run (as in result.json's `run`).
    pub run: serde_json::Value,
    pub checkpoint: Checkpoint,
}

/// Writes `file` to `path` atomically.
pub fn write_checkpoint(path: &Path, file: &CheckpointFile) -> Result<(), IoError> {
    write_atomic(path, |out| {
        serde_json::to_writer(&mut *out, file).map_err(std::io::Error::other)
    })
}

/// Reads a checkpoint file; parameters read back exactly as they were written.
pub fn read_checkpoint(path: &Path) -> Result<CheckpointFile, IoError> {
    let text = std::fs::read_to_string(path).map_err(|e| IoError::os(path, e))?;
    serde_json::from_str(&text)
        .map_err(|e| IoError::format(path, format!("not a softcap checkpoint: {e}")))
}
