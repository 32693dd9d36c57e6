//! Helpers shared by the integration tests (each test file includes this module; a file
//! uses what it needs).
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// A path in the shared data beside the checkout, which must exist.
pub fn shared(path: &str) -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(path);
    assert!(
        p.exists(),
        "{} is missing: the tests read the shared data beside the checkout",
        p.display()
    );
    p
}

/// Copies the calibration and the first `frames` frames (images and masks) of a shared
/// capture into `dir/cap`.
pub fn copy_capture(from: &str, dir: &Path, frames: usize) {
    let src = shared(from);
    let dst = dir.join("cap");
    std::fs::create_dir_all(&dst).unwrap();
    for f in ["intri.yml", "extri.yml"] {
        std::fs::copy(src.join(f), dst.join(f)).unwrap();
    }
    for sub in ["images", "masks"] {
        let Ok(cams) = std::fs::read_dir(src.join(sub)) else {
            continue;
        };
        for cam in cams {
            let cam = cam.unwrap().path();
            let mut files: Vec<PathBuf> = std::fs::read_dir(&cam)
                .unwrap()
                .map(|e| e.unwrap().path())
                .collect();
            files.sort();
            let to = dst.join(sub).join(cam.file_name().unwrap());
            std::fs::create_dir_all(&to).unwrap();
            for f in files.iter().take(frames) {
                std::fs::copy(f, to.join(f.file_name().unwrap())).unwrap();
            }
        }
    }
}
