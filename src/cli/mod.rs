//! Sub-command implementations of the `softcap` binary, one file per command group.

pub mod capture;
pub mod demo;
pub mod evaluate;
pub mod fit;
pub mod model;
pub mod progress;
pub mod vision;

use std::path::Path;

use anyhow::Context;
use softcap::model::Model;

/// A model given on the command line: a file path, or `human` / `quadruped` for the
/// built-in models when no such file exists.
pub fn load_model(arg: &Path) -> anyhow::Result<Model> {
    if !arg.exists() {
        match arg.to_str() {
            Some("human") => return Ok(Model::human()),
            Some("quadruped") => return Ok(Model::quadruped()),
            _ => {}
        }
    }
    Model::from_toml_file(arg).with_context(|| format!("loading model {}", arg.display()))
}

/// The library's overlays ([`softcap::io::outputs::write_overlays`]), for the commands.
pub fn write_overlays(
    dir: &Path,
    capture: &softcap::capture::Capture,
    posed: &softcap::field::PosedModel,
    frame: &str,
) -> anyhow::Result<()> {
    softcap::io::outputs::write_overlays(
        dir,
        capture,
        posed,
        frame,
        softcap::io::outputs::OverlayStyle::Outline,
    )?;
    Ok(())
}
