//! Sub-command implementations of the `softcap` binary, one file per command group.

pub mod model;
pub mod vision;
