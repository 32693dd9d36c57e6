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
