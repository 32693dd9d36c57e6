#![no_main]
//! `result.json`: `parse_result`, then the poses it holds for the built-in human model.

use std::path::Path;
use std::sync::LazyLock;

use libfuzzer_sys::fuzz_target;
use softcap::io::result::parse_result;
use softcap::model::Model;

static HUMAN: LazyLock<Model> = LazyLock::new(Model::human);

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data)
        && let Ok(file) = parse_result(text, Path::new("result.json"))
    {
        let _ = file.poses(&HUMAN);
    }
});
