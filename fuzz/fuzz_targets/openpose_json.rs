#![no_main]
//! OpenPose keypoint files: `parse_openpose`, with BODY_25's count and with any count.

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use softcap::io::openpose::parse_openpose;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = parse_openpose(text, Path::new("fuzz.json"), Some(25));
        let _ = parse_openpose(text, Path::new("fuzz.json"), None);
    }
});
