#![no_main]
//! Qualisys `.qca.txt` calibration files (XML): `parse_qualisys`.

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use softcap::calib::parse_qualisys;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = parse_qualisys(text, Path::new("Calib.qca.txt"));
    }
});
