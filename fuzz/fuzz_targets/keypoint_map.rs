#![no_main]
//! Keypoint-map files for the built-in human model: `KeypointMap::parse` and `layouts`.

use std::path::Path;
use std::sync::LazyLock;

use libfuzzer_sys::fuzz_target;
use softcap::model::Model;
use softcap::pipeline::detections::KeypointMap;

static HUMAN: LazyLock<Model> = LazyLock::new(Model::human);

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let path = Path::new("fuzz.toml");
        let _ = KeypointMap::parse(text, path, "body_25b", &HUMAN);
        let _ = KeypointMap::layouts(text, path, &HUMAN);
    }
});
