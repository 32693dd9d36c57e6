//! PFM (portable float map) grey images, as Middlebury stores disparity maps.
//!
//! Header `Pf\n<width> <height>\n<scale>\n`, then `width × height` 32-bit floats, rows
//! from the **bottom** of the image to the top; a negative scale means little-endian.
//! Middlebury writes unknown disparities as `+inf`; so does [`write_pfm`]'s caller.
//! Hand-written: the format is three header lines and a float array.

use std::io::Read;
use std::path::Path;

use super::{IoError, write_atomic};

/// A grey float image, row-major from the top row, `data.len() == width * height`.
#[derive(Debug, Clone, PartialEq)]
pub struct FloatMap {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

/// Reads a grey (`Pf`) PFM file of either byte order.
pub fn read_pfm(path: &Path) -> Result<FloatMap, IoError> {
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|e| IoError::os(path, e))?;
    parse_pfm(&bytes, path)
}

/// Parses the bytes of a grey PFM file (see [`read_pfm`]); `path` names it in errors.
pub fn parse_pfm(bytes: &[u8], path: &Path) -> Result<FloatMap, IoError> {
    // Three whitespace-terminated header tokens after the magic.
    let mut pos = 0;
    let mut tokens = Vec::new();
    while tokens.len() < 4 {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if start == pos {
            return Err(IoError::format(path, "truncated PFM header"));
        }
        tokens.push(String::from_utf8_lossy(&bytes[start..pos]).into_owned());
    }
    pos += 1; // the single whitespace byte ending the header
    if tokens[0] != "Pf" {
        return Err(IoError::format(
            path,
            format!("expected a grey PFM (`Pf`), got magic `{}`", tokens[0]),
        ));
    }
    let parse_dim = |s: &str, what: &str| {
        s.parse::<usize>().ok().filter(|&v| v > 0).ok_or_else(|| {
            IoError::format(path, format!("PFM {what} `{s}` is not a positive integer"))
        })
    };
    let width = parse_dim(&tokens[1], "width")?;
    let height = parse_dim(&tokens[2], "height")?;
    let scale: f32 = tokens[3]
        .parse()
        .map_err(|_| IoError::format(path, format!("PFM scale `{}` is not a number", tokens[3])))?;
    let n = width
        .checked_mul(height)
        .ok_or_else(|| IoError::format(path, "PFM size overflows"))?;
    let body = bytes.get(pos..).unwrap_or(&[]);
    if body.len() < 4 * n {
        return Err(IoError::format(
            path,
            format!(
                "PFM {width}x{height} needs {} data bytes, file has {}",
                4 * n,
                body.len()
            ),
        ));
    }
    let mut data = vec![0.0f32; n];
    for row in 0..height {
        let dst = (height - 1 - row) * width;
        for x in 0..width {
            let b = &body[4 * (row * width + x)..4 * (row * width + x) + 4];
            let b = [b[0], b[1], b[2], b[3]];
            data[dst + x] = if scale < 0.0 {
                f32::from_le_bytes(b)
            } else {
                f32::from_be_bytes(b)
            };
        }
    }
    Ok(FloatMap {
        width,
        height,
        data,
    })
}

/// Writes a grey little-endian PFM atomically.
pub fn write_pfm(path: &Path, map: &FloatMap) -> Result<(), IoError> {
    if map.data.len() != map.width * map.height {
        return Err(IoError::format(
            path,
            format!(
                "{}x{} map with {} values",
                map.width,
                map.height,
                map.data.len()
            ),
        ));
    }
    write_atomic(path, |out| {
        write!(out, "Pf\n{} {}\n-1.0\n", map.width, map.height)?;
        let mut buf = Vec::with_capacity(4 * map.data.len());
        for row in (0..map.height).rev() {
            for v in &map.data[row * map.width..(row + 1) * map.width] {
                buf.extend_from_slice(&v.to_le_bytes());
            }
        }
        out.write_all(&buf)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_keeps_orientation_and_inf() {
        let dir = std::env::temp_dir().join(format!("softcap_pfm_{}", std::process::id()));
        let path = dir.join("d.pfm");
        let map = FloatMap {
            width: 3,
            height: 2,
            data: vec![1.0, 2.5, f32::INFINITY, -4.0, 0.0, 7.25],
        };
        write_pfm(&path, &map).unwrap();
        assert_eq!(read_pfm(&path).unwrap(), map);
        std::fs::write(&path, b"Pf\n3 2\n-1.0\n\0\0").unwrap();
        assert!(
            read_pfm(&path)
                .unwrap_err()
                .to_string()
                .contains("data bytes")
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
