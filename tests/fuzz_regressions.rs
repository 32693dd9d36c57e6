//! Inputs the fuzz targets (`fuzz/`, see RELIABILITY.md) found to crash or exhaust a
//! parser, each kept as the smallest file that did. Every one must now be refused with
//! an error naming the file, quickly and without a panic.

use std::path::Path;

use softcap::io::ply::{parse_mesh, parse_points};

/// A binary PLY declaring a huge number of entries of an element without properties:
/// each entry takes no bytes, so the reader used to collect empty entries until the
/// allocator gave up (out of memory after a few seconds).
#[test]
fn ply_element_without_properties_is_refused() {
    for element in ["face", "vertex"] {
        let bytes = format!(
            "ply\nformat binary_little_endian 1.0\nelement {element} 1000000000000\nend_header\n"
        );
        let path = Path::new("empty_entries.ply");
        for err in [
            parse_points(bytes.as_bytes(), path).unwrap_err(),
            parse_mesh(bytes.as_bytes(), path).map(|_| ()).unwrap_err(),
        ] {
            let message = err.to_string();
            assert!(message.contains("empty_entries.ply"), "{message}");
            assert!(message.contains("no properties"), "{message}");
        }
    }
}

/// A 16 × 12 JPEG whose frame header is changed to declare `width × height` pixels; the
/// scan data stays that of the small image, so the file is a few hundred bytes.
fn jpeg_declaring(width: u16, height: u16, color: image::ExtendedColorType) -> Vec<u8> {
    use image::ImageEncoder;
    let channels = if color == image::ExtendedColorType::L8 {
        1
    } else {
        3
    };
    let pixels = vec![128u8; 16 * 12 * channels];
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 75)
        .write_image(&pixels, 16, 12, color)
        .unwrap();
    let sof = out
        .windows(2)
        .position(|w| w == [0xff, 0xc0])
        .expect("a baseline JPEG has a SOF0 marker");
    out[sof + 5..sof + 7].copy_from_slice(&height.to_be_bytes());
    out[sof + 7..sof + 9].copy_from_slice(&width.to_be_bytes());
    out
}

/// A 689-byte grey JPEG declaring 32784 × 11532 pixels decoded (the missing scan data
/// filled in) to a 378-megapixel image, and converting it to RGB as `load_images` does
/// took over 10 s and 1.5 GB. Such headers are now refused before decoding.
#[test]
fn jpeg_declaring_a_huge_image_is_refused() {
    use softcap::capture::decode_image;
    let path = Path::new("huge.jpg");
    for (width, height, color) in [
        (32784, 11532, image::ExtendedColorType::L8),
        (13000, 13000, image::ExtendedColorType::Rgb8),
        (65535, 65535, image::ExtendedColorType::Rgb8),
    ] {
        let bytes = jpeg_declaring(width, height, color);
        assert!(bytes.len() < 1000);
        let message = decode_image(&bytes, path).unwrap_err().to_string();
        assert!(message.contains("huge.jpg"), "{message}");
        assert!(message.contains("8192 × 8192"), "{message}");
    }
    // An 8K frame is within the limit (its scan data is missing, which the decoder
    // tolerates: the point is only that the size is not refused).
    let bytes = jpeg_declaring(7680, 4320, image::ExtendedColorType::L8);
    if let Err(e) = decode_image(&bytes, path) {
        assert!(!e.to_string().contains("8192 × 8192"), "{e}");
    }
}

/// A 497-byte JPEG declaring 65521 × 244 pixels (16 megapixels, within the size limit)
/// took 12 s to decode under the fuzzer: the decoder fills in every missing block. A JPEG
/// cannot hold that many pixels in so few bytes, so it is refused before decoding.
#[test]
fn jpeg_declaring_more_pixels_than_its_bytes_can_hold_is_refused() {
    use softcap::capture::decode_image;
    let bytes = jpeg_declaring(65521, 244, image::ExtendedColorType::L8);
    assert!(bytes.len() < 1000);
    let message = decode_image(&bytes, Path::new("thin.jpg"))
        .unwrap_err()
        .to_string();
    assert!(
        message.contains("thin.jpg") && message.contains("damaged or cut short"),
        "{message}"
    );
    // A real image passes.
    let img = image::RgbImage::from_fn(640, 400, |x, y| image::Rgb([x as u8, y as u8, 7]));
    let mut real = std::io::Cursor::new(Vec::new());
    img.write_to(&mut real, image::ImageFormat::Jpeg).unwrap();
    decode_image(&real.into_inner(), Path::new("real.jpg")).unwrap();
}
