//! Sub-command implementations of the `softcap` binary, one file per command group.

pub mod calib;
pub mod capture;
pub mod demo;
pub mod evaluate;
pub mod fit;
pub mod model;
pub mod progress;
pub mod vision;

use std::path::Path;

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
    anyhow::ensure!(
        arg.exists(),
        "{}: no such model file (give a model file, or `human` or `quadruped` for the built-in ones)",
        arg.display()
    );
    // The model's errors name the file and the line.
    Ok(Model::from_toml_file(arg)?)
}

/// A run that wrote its result, some of whose frames are not trusted: exit status 3.
#[derive(Debug)]
pub struct Untrusted(pub String);

impl std::fmt::Display for Untrusted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Untrusted {}

/// Whether two paths name the same existing file or folder.
pub fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

/// Refuses an output file that is one of the command's inputs (it would be destroyed)
/// or a folder.
pub fn distinct_output(output: &Path, inputs: &[&Path]) -> anyhow::Result<()> {
    anyhow::ensure!(
        !output.is_dir(),
        "-o {}: is a folder; give a file name for the output",
        output.display()
    );
    for input in inputs {
        anyhow::ensure!(
            !same_file(output, input),
            "-o {}: is the input {}; writing there would destroy it, give another output file",
            output.display(),
            input.display()
        );
    }
    Ok(())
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
