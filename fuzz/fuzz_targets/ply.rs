#![no_main]
//! PLY files of every flavour: `parse_points` and `parse_mesh` of the same bytes.

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use softcap::io::ply::{parse_mesh, parse_points};

fuzz_target!(|data: &[u8]| {
    let _ = parse_points(data, Path::new("fuzz.ply"));
    let _ = parse_mesh(data, Path::new("fuzz.ply"));
});
