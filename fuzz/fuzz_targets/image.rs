#![no_main]
//! Images and masks of a capture (PNG, JPEG): `decode_image`, then the conversions
//! `load_images` (RGB) and `load_masks` (grey) apply.

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use softcap::capture::decode_image;

fuzz_target!(|data: &[u8]| {
    if let Ok(image) = decode_image(data, Path::new("fuzz.png")) {
        let _ = image.to_rgb8();
        let _ = image.to_luma8();
    }
});
