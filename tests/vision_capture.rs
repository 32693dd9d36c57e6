//! The capture reader on the rendered captures and on broken copies of them.

use std::path::{Path, PathBuf};

use softcap::capture::{Capture, CaptureError};

fn cesium() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/rendered/cesiumman_walk_trinocular")
}

#[test]
fn lists_frames_and_loads_one_lazily() {
    let capture = Capture::open(&cesium()).unwrap();
    assert_eq!(capture.frames().len(), 30);
    assert_eq!(capture.frames()[0], "000000");
    assert_eq!(capture.frames()[29], "000029");
    assert!(capture.has_masks());
    let frame = capture.load_frame("000007").unwrap();
    assert_eq!(frame.images.len(), 3);
    for img in &frame.images {
        assert_eq!(img.dimensions(), (640, 400));
    }
    let masks = frame.masks.unwrap();
    assert!(masks[0].pixels().any(|p| p.0[0] == 255));
    assert!(capture.cloud("000007").unwrap().is_none());
    let err = capture.load_frame("999999").unwrap_err();
    assert!(matches!(err, CaptureError::UnknownFrame { .. }), "{err}");
}

/// A small capture in a temporary folder: the real calibration, tiny images.
fn tiny_capture(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("softcap_capture_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    for cam in ["01", "02", "03"] {
        std::fs::create_dir_all(dir.join("images").join(cam)).unwrap();
        for frame in ["000000", "000001"] {
            image::RgbImage::from_pixel(8, 6, image::Rgb([10, 20, 30]))
                .save(dir.join("images").join(cam).join(format!("{frame}.png")))
                .unwrap();
        }
    }
    for f in ["intri.yml", "extri.yml"] {
        std::fs::copy(cesium().join(f), dir.join(f)).unwrap();
    }
    dir
}

fn message(dir: &Path) -> String {
    match Capture::open(dir) {
        Ok(_) => panic!("{} opened", dir.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn broken_captures_give_clear_errors() {
    // A camera without images.
    let dir = tiny_capture("nocam");
    std::fs::remove_dir_all(dir.join("images/02")).unwrap();
    let msg = message(&dir);
    assert!(msg.contains("images/02") && msg.contains("`02`"), "{msg}");

    // A camera missing a frame.
    let dir = tiny_capture("noframe");
    std::fs::remove_file(dir.join("images/03/000001.png")).unwrap();
    let msg = message(&dir);
    assert!(msg.contains("`03`") && msg.contains("000001"), "{msg}");

    // A camera with an extra frame.
    let dir = tiny_capture("extra");
    std::fs::copy(
        dir.join("images/02/000000.png"),
        dir.join("images/02/000002.png"),
    )
    .unwrap();
    let msg = message(&dir);
    assert!(msg.contains("000002"), "{msg}");

    // A calibration without the extrinsics file.
    let dir = tiny_capture("noextri");
    std::fs::remove_file(dir.join("extri.yml")).unwrap();
    let msg = message(&dir);
    assert!(msg.contains("extri.yml"), "{msg}");

    // An unreadable image: named in the error at load time, not at open time.
    let dir = tiny_capture("garbage");
    std::fs::write(dir.join("images/01/000001.png"), b"not a png at all").unwrap();
    let capture = Capture::open(&dir).unwrap();
    assert!(capture.load_frame("000000").is_ok());
    let err = capture.load_frame("000001").unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, CaptureError::Unreadable { .. }), "{msg}");
    assert!(msg.contains("images/01/000001.png"), "{msg}");

    // A mask of the wrong size.
    let dir = tiny_capture("masksize");
    for cam in ["01", "02", "03"] {
        std::fs::create_dir_all(dir.join("masks").join(cam)).unwrap();
        let (w, h) = if cam == "02" { (9, 6) } else { (8, 6) };
        image::GrayImage::from_pixel(w, h, image::Luma([255]))
            .save(dir.join("masks").join(cam).join("000000.png"))
            .unwrap();
    }
    let capture = Capture::open(&dir).unwrap();
    let err = capture.load_frame("000000").unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(
            err,
            CaptureError::ImageSize {
                expected: (8, 6),
                got: (9, 6),
                ..
            }
        ),
        "{msg}"
    );
    assert!(msg.contains("masks/02/000000.png"), "{msg}");
    // A mask missing for a frame that has images.
    let err = capture.load_frame("000001").unwrap_err();
    assert!(matches!(err, CaptureError::MissingMask { .. }), "{err}");
    let err = err.to_string();
    assert!(
        err.contains("masks/01/000001.png") && err.contains("`01`"),
        "{err}"
    );

    for name in [
        "nocam", "noframe", "extra", "noextri", "garbage", "masksize",
    ] {
        let _ = std::fs::remove_dir_all(
            std::env::temp_dir().join(format!("softcap_capture_{name}_{}", std::process::id())),
        );
    }
}
