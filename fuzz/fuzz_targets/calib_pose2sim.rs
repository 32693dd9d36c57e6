#![no_main]
//! Pose2Sim `Calib*.toml` calibration files: `parse_pose2sim`.

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use softcap::calib::parse_pose2sim;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = parse_pose2sim(text, Path::new("Calib.toml"));
    }
});
