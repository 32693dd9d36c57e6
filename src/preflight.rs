//! Checks before computing: everything about a capture that can be known without
//! fitting — every image readable and complete, one size per camera, masks beside
//! their images, calibrations that fit the images and cameras that face a common
//! space — found in one pass over the files' headers and tails and reported together,
//! one line per problem, so that a run never stops minutes in on something visible at
//! the start.
//!
//! Nothing here decodes pixels: a header gives an image's size, and the last bytes of
//! a file tell a complete JPEG (the end-of-image marker `FF D9`) or PNG (the `IEND`
//! chunk) from one cut short in a copy; a truncated JPEG would otherwise decode
//! "successfully" as grey below the cut.

use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use crate::camera::closest_point_to_rays;
use crate::capture::{Capture, MAX_IMAGE_PIXELS};

/// At most this many problems of one kind are listed per camera; the rest are counted.
const LISTED_PER_CAMERA: usize = 3;

/// What the check found wrong, one sentence per problem, each naming its file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}: {} found before any work:\n  {}", path.display(), count(problems.len()), problems.join("\n  "))]
pub struct CaptureProblems {
    /// The capture folder.
    pub path: PathBuf,
    pub problems: Vec<String>,
}

fn count(n: usize) -> String {
    if n == 1 {
        "1 problem".into()
    } else {
        format!("{n} problems")
    }
}

/// What to check: the frames that will be used and whether their masks are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckScope {
    /// The first this many frames (all when `None`).
    pub frames: Option<usize>,
    /// Whether the masks will be read (each frame then needs one per camera, of its
    /// image's size).
    pub masks: bool,
}

/// Checks the frames of `capture` that `scope` names; `Ok` holds warnings (things that
/// work but may surprise), `Err` every problem found.
pub fn check_capture(capture: &Capture, scope: CheckScope) -> Result<Vec<String>, CaptureProblems> {
    let mut problems = Vec::new();
    let mut warnings = Vec::new();
    let root = capture.root();
    let calib = capture.calibration();
    let (intri, _) = capture.calibration_files();
    if calib.len() < 2 {
        problems.push(format!(
            "{}: {} camera{} ({}); softcap needs at least two calibrated views",
            intri.display(),
            calib.len(),
            if calib.len() == 1 { "" } else { "s" },
            calib
                .names()
                .iter()
                .map(|n| format!("`{n}`"))
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    let all = capture.frames().len();
    let frames = scope.frames.map_or(all, |n| n.min(all));
    for (cam, named) in calib.iter().enumerate() {
        let mut size_problems = Vec::new();
        let sizes: Vec<Option<(u32, u32)>> = (0..frames)
            .map(|index| {
                let path = capture.image_path(cam, index);
                match image_header(&path).and_then(|size| complete(&path).map(|()| size)) {
                    Ok(size) => Some(size),
                    Err(why) => {
                        size_problems.push(format!("{}: {why}", path.display()));
                        None
                    }
                }
            })
            .collect();
        // The camera's size is the one most of its images have (the earliest on a tie).
        let mut counts: Vec<((u32, u32), usize)> = Vec::new();
        for size in sizes.iter().flatten() {
            match counts.iter_mut().find(|(s, _)| s == size) {
                Some((_, n)) => *n += 1,
                None => counts.push((*size, 1)),
            }
        }
        let reference = counts
            .iter()
            .fold(None::<&((u32, u32), usize)>, |best, c| match best {
                Some(b) if b.1 >= c.1 => Some(b),
                _ => Some(c),
            })
            .map(|(s, _)| *s);
        for (index, size) in sizes.iter().enumerate() {
            let Some(size) = *size else { continue };
            let path = capture.image_path(cam, index);
            if let Some(expected) = reference.filter(|e| *e != size) {
                size_problems.push(format!(
                    "{}: {}, but camera `{}`'s other images are {}",
                    path.display(),
                    pixels(size),
                    named.name,
                    pixels(expected),
                ));
            }
            if scope.masks {
                let mask = capture.mask_path(cam, index);
                if !mask.is_file() {
                    size_problems.push(format!(
                        "{}: no such mask (the capture has masks/, so every camera needs one per frame: add it, or move masks/ out of the capture to work without masks)",
                        mask.display()
                    ));
                    continue;
                }
                match image_header(&mask) {
                    Ok(m) if m != size => size_problems.push(format!(
                        "{}: {}, but its image {} is {}",
                        mask.display(),
                        pixels(m),
                        path.display(),
                        pixels(size)
                    )),
                    Ok(_) => {
                        if let Err(why) = complete(&mask) {
                            size_problems.push(format!("{}: {why}", mask.display()));
                        }
                    }
                    Err(why) => size_problems.push(format!("{}: {why}", mask.display())),
                }
            }
        }
        let more = size_problems.len().saturating_sub(LISTED_PER_CAMERA);
        problems.extend(size_problems.into_iter().take(LISTED_PER_CAMERA));
        if more > 0 {
            problems.push(format!(
                "{}: … and {more} more such problems for camera `{}`",
                root.join("images").join(&named.name).display(),
                named.name
            ));
        }
        if let Some((w, h)) = reference {
            let k = named.camera.k();
            let (cx, cy) = (k[(0, 2)], k[(1, 2)]);
            if !(0.0..=w as f64).contains(&cx) || !(0.0..=h as f64).contains(&cy) {
                problems.push(format!(
                    "{}: K_{}'s principal point ({cx}, {cy}) lies outside the camera's images of {}: the calibration is for another image size{}",
                    intri.display(),
                    named.name,
                    pixels((w, h)),
                    if (0.0..=h as f64).contains(&cx) && (0.0..=w as f64).contains(&cy) {
                        " (width and height look swapped: portrait images for a landscape calibration, or the reverse)"
                    } else {
                        ""
                    }
                ));
            } else if (cx - w as f64 / 2.0).abs() > 0.25 * w as f64
                || (cy - h as f64 / 2.0).abs() > 0.25 * h as f64
            {
                warnings.push(format!(
                    "{}: K_{}'s principal point ({cx}, {cy}) is far from the centre of the camera's images of {}; check that the calibration is for this image size",
                    intri.display(),
                    named.name,
                    pixels((w, h))
                ));
            }
            // A calibration that states its image size: a view a few pixels off (a
            // crop at the right or bottom edge) keeps its intrinsics; one of another
            // size is another camera mode.
            if let Some((cw, ch)) = calib.image_size(cam) {
                let off = |a: u32, b: u32| (a as f64 - b as f64).abs() / b as f64;
                if (cw, ch) != (w, h) {
                    if off(w, cw) <= 0.02 && off(h, ch) <= 0.02 {
                        warnings.push(format!(
                            "{}: camera `{}`'s images are {}, its calibration's {}: used as they are (a crop of a few pixels at the right or bottom edge keeps the intrinsics)",
                            intri.display(),
                            named.name,
                            pixels((w, h)),
                            pixels((cw, ch))
                        ));
                    } else {
                        problems.push(format!(
                            "{}: camera `{}`'s images are {}, but the calibration is for {}: calibrate this image size, or give the images the calibration's",
                            intri.display(),
                            named.name,
                            pixels((w, h)),
                            pixels((cw, ch))
                        ));
                    }
                }
            }
        }
    }
    let (problem, warning) = facing(capture);
    problems.extend(problem);
    warnings.extend(warning);
    if problems.is_empty() {
        Ok(warnings)
    } else {
        Err(CaptureProblems {
            path: root.to_path_buf(),
            problems,
        })
    }
}

fn pixels((w, h): (u32, u32)) -> String {
    format!("{w}×{h} pixels")
}

/// An image's size from its header, refusing sizes beyond [`MAX_PIXELS`].
fn image_header(path: &Path) -> Result<(u32, u32), String> {
    let (w, h) = image::ImageReader::open(path)
        .map_err(|e| format!("cannot open the image: {e}"))?
        .with_guessed_format()
        .map_err(|e| format!("cannot read the image: {e}"))?
        .into_dimensions()
        .map_err(|e| format!("not a readable image: {e}"))?;
    if w as u64 * h as u64 > MAX_IMAGE_PIXELS {
        return Err(format!(
            "{}: larger than the {:.0} megapixels softcap decodes per view",
            pixels((w, h)),
            MAX_IMAGE_PIXELS as f64 / 1e6
        ));
    }
    if w == 0 || h == 0 {
        return Err(format!("{}: an empty image", pixels((w, h))));
    }
    Ok((w, h))
}

/// Whether a JPEG or PNG file ends as a complete one does (trailing padding allowed).
fn complete(path: &Path) -> Result<(), String> {
    const TAIL: u64 = 256;
    let mut file = std::fs::File::open(path).map_err(|e| format!("cannot open the image: {e}"))?;
    let mut head = [0u8; 8];
    let read = file
        .read(&mut head)
        .map_err(|e| format!("cannot read the image: {e}"))?;
    let len = file
        .seek(SeekFrom::End(0))
        .map_err(|e| format!("cannot read the image: {e}"))?;
    file.seek(SeekFrom::Start(len.saturating_sub(TAIL)))
        .map_err(|e| format!("cannot read the image: {e}"))?;
    let mut tail = Vec::with_capacity(TAIL as usize);
    file.read_to_end(&mut tail)
        .map_err(|e| format!("cannot read the image: {e}"))?;
    let head = &head[..read];
    let ends_with = |marker: &[u8]| tail.windows(marker.len()).any(|w| w == marker);
    // Some cameras append data after the end-of-image marker (maker trailers, padding):
    // then the file's segments are walked to find it.
    let jpeg_ends = || -> Result<bool, String> {
        if ends_with(&[0xFF, 0xD9]) {
            return Ok(true);
        }
        let all = std::fs::read(path).map_err(|e| format!("cannot read the image: {e}"))?;
        Ok(jpeg_reaches_its_end(&all))
    };
    if head.starts_with(&[0xFF, 0xD8]) && !jpeg_ends()? {
        return Err(format!(
            "the JPEG is cut short ({len} bytes, no end-of-image marker): it was copied or written incompletely"
        ));
    }
    if head.starts_with(b"\x89PNG") && !ends_with(b"IEND") {
        return Err(format!(
            "the PNG is cut short ({len} bytes, no IEND chunk): it was copied or written incompletely"
        ));
    }
    Ok(())
}

/// The smallest spread of the optical axes for which their meeting point is judged:
/// `λ_min / λ_max` of `Σ (I − d dᵀ)`, about `1 − cos 10°`. Nearly parallel axes (a
/// frontal stereo rig) or opposed ones meet at a point that calibration noise of a
/// tenth of a degree moves from far in front to far behind: they are not judged.
const MIN_AXIS_SPREAD: f64 = 0.015;

/// Where the cameras' optical axes meet, when they are spread enough to tell: behind most
/// cameras is a problem (a calibration whose translations or rotations are the wrong way
/// round: a flipped sign, or camera-to-world saved as world-to-camera), behind a few a
/// warning. Cameras of a capture face a common space.
fn facing(capture: &Capture) -> (Option<String>, Option<String>) {
    let calib = capture.calibration();
    let axes: Vec<_> = calib
        .cameras()
        .map(|c| {
            let k = c.k();
            c.ray(&nalgebra::Point2::new(k[(0, 2)], k[(1, 2)]))
        })
        .collect();
    let spread = axes
        .iter()
        .map(|(_, d)| nalgebra::Matrix3::identity() - d.as_ref() * d.transpose())
        .sum::<nalgebra::Matrix3<f64>>()
        .symmetric_eigen()
        .eigenvalues;
    if spread.min() < MIN_AXIS_SPREAD * spread.max() {
        return (None, None);
    }
    let Some(meet) = closest_point_to_rays(&axes) else {
        return (None, None);
    };
    let behind: Vec<String> = calib
        .iter()
        .filter(|c| c.camera.camera_from_world(&meet).z <= 0.0)
        .map(|c| format!("`{}`", c.name))
        .collect();
    if behind.is_empty() {
        return (None, None);
    }
    let text = format!(
        "{}: the cameras' optical axes meet at ({:.2}, {:.2}, {:.2}) m, behind camera{} {}",
        capture.calibration_files().1.display(),
        meet.x,
        meet.y,
        meet.z,
        if behind.len() == 1 { "" } else { "s" },
        behind.join(", ")
    );
    if 2 * behind.len() > calib.len() {
        (
            Some(format!(
                "{text} — cameras of a capture face a common space; the translations' signs may be flipped, or the file may hold camera-to-world poses where world-to-camera ones belong (Xc = R·X + T)"
            )),
            None,
        )
    } else {
        (
            None,
            Some(format!("{text}; check that those cameras face the subject")),
        )
    }
}

/// Whether a JPEG's segments lead to its end-of-image marker before the file ends: the
/// header segments are skipped by their lengths and each scan's entropy-coded data up to
/// the next marker (byte stuffing keeps `FF` followed by anything but `00` or a restart
/// marker out of it). A structure that cannot be followed counts as complete: the
/// decoder judges it.
fn jpeg_reaches_its_end(data: &[u8]) -> bool {
    let restart = |m: u8| (0xD0..=0xD7).contains(&m);
    let mut i = 2;
    loop {
        let (Some(&ff), Some(&m)) = (data.get(i), data.get(i + 1)) else {
            return false;
        };
        if ff != 0xFF {
            return true;
        }
        match m {
            0xD9 => return true,
            0xFF => i += 1,
            0x01 => i += 2,
            m if restart(m) => i += 2,
            m => {
                let (Some(&hi), Some(&lo)) = (data.get(i + 2), data.get(i + 3)) else {
                    return false;
                };
                i += 2 + usize::from(u16::from_be_bytes([hi, lo]));
                if m == 0xDA {
                    loop {
                        let (Some(&a), Some(&b)) = (data.get(i), data.get(i + 1)) else {
                            return false;
                        };
                        if a == 0xFF && b != 0x00 && !restart(b) {
                            break;
                        }
                        i += 1;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small real JPEG (the image crate's encoder).
    fn jpeg() -> Vec<u8> {
        let img =
            image::RgbImage::from_fn(64, 48, |x, y| image::Rgb([x as u8 * 4, y as u8 * 5, 77]));
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
        out.into_inner()
    }

    #[test]
    fn a_jpeg_is_complete_with_trailing_data_and_not_when_cut() {
        let full = jpeg();
        assert!(jpeg_reaches_its_end(&full));
        let mut trailer = full.clone();
        trailer.extend(std::iter::repeat_n(0xAB, 4000));
        assert!(jpeg_reaches_its_end(&trailer));
        for cut in [full.len() - 2, full.len() / 2, 200] {
            assert!(!jpeg_reaches_its_end(&full[..cut]), "cut at {cut}");
        }
    }

    #[test]
    fn files_cut_short_are_found_and_trailers_pass() {
        let dir = std::env::temp_dir().join(format!("softcap-preflight-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let full = jpeg();
        let cases = [
            ("full.jpg", full.clone(), true),
            ("cut.jpg", full[..full.len() / 2].to_vec(), false),
            (
                "trailer.jpg",
                [full.clone(), vec![0x55; 3000]].concat(),
                true,
            ),
        ];
        for (name, bytes, ok) in cases {
            let path = dir.join(name);
            std::fs::write(&path, bytes).unwrap();
            assert_eq!(complete(&path).is_ok(), ok, "{name}");
        }
        let mut png = std::io::Cursor::new(Vec::new());
        image::GrayImage::new(32, 32)
            .write_to(&mut png, image::ImageFormat::Png)
            .unwrap();
        let png = png.into_inner();
        std::fs::write(dir.join("cut.png"), &png[..png.len() - 12]).unwrap();
        assert!(complete(&dir.join("cut.png")).is_err());
        std::fs::write(dir.join("full.png"), &png).unwrap();
        assert!(complete(&dir.join("full.png")).is_ok());
    }
}
