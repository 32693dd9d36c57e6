#![no_main]
//! Clicked joints (`init.json`): `parse_clicks` against a two-camera capture and the
//! built-in human model, triangulation included.

use std::path::Path;
use std::sync::LazyLock;

use libfuzzer_sys::fuzz_target;
use softcap::capture::Capture;
use softcap::model::Model;
use softcap::pipeline::init::parse_clicks;

static HUMAN: LazyLock<Model> = LazyLock::new(Model::human);
static CAPTURE: LazyLock<Capture> = LazyLock::new(softcap_fuzz::click_capture);

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = parse_clicks(text, Path::new("init.json"), &CAPTURE, &HUMAN);
    }
});
