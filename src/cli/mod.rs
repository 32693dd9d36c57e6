//! Sub-command implementations of the `softcap` binary, one file per command group.

pub mod capture;
pub mod demo;
pub mod evaluate;
pub mod fit;
pub mod model;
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

/// Writes, for every camera of `capture`, `dir/<camera>/<frame>.png`: the frame's image
/// with the outline of `posed` (green) and of the camera's mask (red) when there is one.
pub fn write_overlays(
    dir: &Path,
    capture: &softcap::capture::Capture,
    posed: &softcap::field::PosedModel,
    frame: &str,
) -> anyhow::Result<()> {
    let loaded = capture.load_frame(frame)?;
    let calib = capture.calibration();
    let views: Vec<_> = calib
        .cameras()
        .zip(&loaded.images)
        .map(|(c, i)| (c, i.width(), i.height()))
        .collect();
    let silhouettes = softcap::render::model_silhouettes(
        posed,
        &views,
        softcap::pipeline::quality::SCORING_VOXEL,
    );
    for (k, silhouette) in silhouettes.iter().enumerate() {
        let mask = loaded.masks.as_ref().and_then(|m| m.get(k));
        let img = softcap::render::overlay_outlines(&loaded.images[k], silhouette, mask);
        let path = dir.join(calib.name(k)).join(format!("{frame}.png"));
        softcap::io::write_atomic(&path, |w| {
            let mut buf = std::io::Cursor::new(Vec::new());
            img.write_to(&mut buf, image::ImageFormat::Png)
                .map_err(std::io::Error::other)?;
            w.write_all(buf.get_ref())
        })?;
    }
    Ok(())
}
