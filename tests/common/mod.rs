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

/// Frames 0 and 50 of every view of the Pose2Sim demo (the lossless PNGs beside its
/// videos) as a capture of images at `cap`: the Qualisys calibration, `images/<cam>/`
/// and those frames' OpenPose keypoints (`pose/<cam>_json/`).
pub fn pose2sim_two_frames(cap: &Path) {
    let src = shared("multiview/pose2sim_demo_singleperson");
    std::fs::create_dir_all(cap.join("calibration")).unwrap();
    std::fs::copy(
        src.join("calibration/Calib.qca.txt"),
        cap.join("calibration/Calib.qca.txt"),
    )
    .unwrap();
    for cam in ["cam01", "cam02", "cam03", "cam04"] {
        let images = cap.join("images").join(cam);
        let json = cap.join("pose").join(format!("{cam}_json"));
        std::fs::create_dir_all(&images).unwrap();
        std::fs::create_dir_all(&json).unwrap();
        for frame in [0, 50] {
            std::fs::copy(
                src.join(format!("frames/{cam}_frame{frame:04}.png")),
                images.join(format!("{frame:06}.png")),
            )
            .unwrap();
            let name = format!("{cam}.{frame:04}.json");
            std::fs::copy(
                src.join("pose2d_openpose_body25b")
                    .join(format!("{cam}_json"))
                    .join(&name),
                json.join(&name),
            )
            .unwrap();
        }
    }
}
