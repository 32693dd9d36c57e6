//! `softcap model …`: check, mesh and picture a body model file.

use clap::Subcommand;

#[derive(Subcommand)]
pub enum ModelCommand {
    /// Load and validate a model file, print a summary.
    Check {
        /// Model file (TOML).
        model: std::path::PathBuf,
    },
}

pub fn run(cmd: ModelCommand) -> anyhow::Result<()> {
    match cmd {
        ModelCommand::Check { model } => {
            println!("{}", model.display());
            Ok(())
        }
    }
}
