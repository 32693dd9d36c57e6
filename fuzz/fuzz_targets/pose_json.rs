#![no_main]
//! Pose files: `parse_pose` for the built-in human model, and `parse_pose_up`.

use std::sync::LazyLock;

use libfuzzer_sys::fuzz_target;
use softcap::io::pose::{parse_pose, parse_pose_up};
use softcap::model::Model;

static HUMAN: LazyLock<Model> = LazyLock::new(Model::human);

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = parse_pose(text, &HUMAN);
        let _ = parse_pose_up(text);
    }
});
