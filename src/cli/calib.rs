//! `softcap calib …`: calibration files.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Subcommand;
use softcap::calib::{read_calibration_file, write_calibration};

#[derive(Subcommand)]
pub enum CalibCommand {
    /// Convert a Qualisys .qca.txt or Pose2Sim .toml calibration into the intri.yml and
    /// extri.yml of a capture folder (OpenCV conventions, metres).
    Convert {
        /// Calibration file: `*.qca.txt` / `*.qca` (Qualisys) or `*.toml` (Pose2Sim).
        input: PathBuf,
        /// Folder to write intri.yml and extri.yml into (made when missing).
        #[arg(short, long)]
        output: PathBuf,
        /// Replace an intri.yml or extri.yml already in the folder.
        #[arg(long)]
        overwrite: bool,
    },
}

pub fn run(cmd: CalibCommand) -> anyhow::Result<()> {
    match cmd {
        CalibCommand::Convert {
            input,
            output,
            overwrite,
        } => convert(&input, &output, overwrite),
    }
}

fn convert(input: &Path, out: &Path, overwrite: bool) -> anyhow::Result<()> {
    anyhow::ensure!(
        !super::same_file(out, input),
        "-o {}: is the input {}; give a folder for intri.yml and extri.yml",
        out.display(),
        input.display()
    );
    anyhow::ensure!(
        !out.exists() || out.is_dir(),
        "-o {}: is a file; give a folder for intri.yml and extri.yml",
        out.display()
    );
    let intri = out.join("intri.yml");
    let extri = out.join("extri.yml");
    if !overwrite {
        for file in [&intri, &extri] {
            anyhow::ensure!(
                !file.exists(),
                "-o {}: holds {} already; pass --overwrite to replace it, or choose another folder",
                out.display(),
                file.display()
            );
        }
    }
    let calib = read_calibration_file(input)?;
    std::fs::create_dir_all(out).with_context(|| format!("-o {}", out.display()))?;
    write_calibration(&intri, &extri, &calib)?;
    println!(
        "{}: {} camera{} written to {} and {}",
        input.display(),
        calib.len(),
        if calib.len() == 1 { "" } else { "s" },
        intri.display(),
        extri.display()
    );
    for (i, named) in calib.iter().enumerate() {
        let cam = &named.camera;
        let c = cam.centre();
        let size = calib
            .image_size(i)
            .map_or("size unknown".to_string(), |(w, h)| {
                format!("{w}×{h} pixels")
            });
        println!(
            "  {:<12} {size}, fx {:.1} fy {:.1}, centre ({:.3}, {:.3}, {:.3}) m",
            named.name,
            cam.k()[(0, 0)],
            cam.k()[(1, 1)],
            c.x,
            c.y,
            c.z
        );
    }
    println!(
        "A capture folder holds these files and images/<camera>/ for each camera above; \
         intri.yml does not store the image sizes."
    );
    Ok(())
}
