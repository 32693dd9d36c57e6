#![no_main]
//! `capture.json`: `parse_fps`.

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use softcap::capture::parse_fps;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = parse_fps(text, Path::new("capture.json"));
    }
});
