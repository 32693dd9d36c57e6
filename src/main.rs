//! The `softcap` command line: argument parsing, progress and file plumbing only.
//! Every algorithm lives in the library; each sub-command is a thin call into it.

mod cli;

use clap::{Parser, Subcommand};

/// Markerless shape and motion capture with articulated soft objects.
#[derive(Parser)]
#[command(name = "softcap", version, about)]
struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the built-in demonstration: models, meshes, pictures, synthetic data.
    Demo(cli::demo::DemoArgs),
    /// Shape and motion from a capture folder: initialization, tracking, global fit of
    /// shape and motion; result.json, poses per frame and overlays.
    Capture(cli::capture::CaptureArgs),
    /// Score a result against a capture's ground truth (gt/): IoU in every camera,
    /// surface distance both ways, joint-centre error.
    Evaluate(cli::evaluate::EvaluateArgs),
    /// Fit a model's pose (and optionally shape) to a point cloud.
    Fit(cli::fit::FitArgs),
    /// Work with body model files: check, mesh, picture.
    #[command(subcommand)]
    Model(cli::model::ModelCommand),
    /// Work with calibration files: convert Qualisys and Pose2Sim calibrations.
    #[command(subcommand)]
    Calib(cli::calib::CalibCommand),
    /// Disparity map of an already rectified image pair (PFM, +inf = none).
    Disparity(cli::vision::DisparityArgs),
    /// World point cloud of one frame of a capture, by correlation stereo.
    Stereo(cli::vision::StereoArgs),
}

/// Exit status: 0 done, 1 nothing computed (an error), 2 a command line clap cannot
/// parse, 3 a result written whose frames are not all trusted (docs/results.md).
fn main() -> std::process::ExitCode {
    let args = Args::parse();
    match run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {e:?}");
            std::process::ExitCode::from(if e.downcast_ref::<cli::Untrusted>().is_some() {
                3
            } else {
                1
            })
        }
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        Command::Demo(args) => cli::demo::run(args),
        Command::Capture(args) => cli::capture::run(args),
        Command::Evaluate(args) => cli::evaluate::run(args),
        Command::Fit(args) => cli::fit::run(args),
        Command::Model(cmd) => cli::model::run(cmd),
        Command::Calib(cmd) => cli::calib::run(cmd),
        Command::Disparity(args) => cli::vision::disparity(args),
        Command::Stereo(args) => cli::vision::stereo(args),
    }
}
