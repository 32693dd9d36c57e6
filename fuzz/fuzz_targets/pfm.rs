#![no_main]
//! Grey PFM disparity maps: `parse_pfm`.

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use softcap::io::pfm::parse_pfm;

fuzz_target!(|data: &[u8]| {
    let _ = parse_pfm(data, Path::new("fuzz.pfm"));
});
