#![no_main]
//! OpenCV FileStorage calibration files: `parse_intrinsics` and `parse_extrinsics` of
//! the same text.

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use softcap::calib::{parse_extrinsics, parse_intrinsics};

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = parse_intrinsics(text, Path::new("intri.yml"));
        let _ = parse_extrinsics(text, Path::new("extri.yml"));
    }
});
