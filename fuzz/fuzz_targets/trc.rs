#![no_main]
//! TRC marker files: `parse_trc`.

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use softcap::pipeline::reference::parse_trc;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = parse_trc(text, Path::new("fuzz.trc"));
    }
});
