#![no_main]
//! Model files: `Model::from_toml_str` (TOML syntax and every validation rule).

use libfuzzer_sys::fuzz_target;
use softcap::model::Model;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = Model::from_toml_str(text, "fuzz.toml");
    }
});
