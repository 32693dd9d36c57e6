//! What the fuzz targets and the seed generator share: the small capture that
//! `init.json` clicks are parsed against.

use std::path::PathBuf;

use nalgebra::Point3;
use softcap::calib::{Calibration, NamedCamera, write_calibration};
use softcap::camera::Camera;
use softcap::capture::Capture;

/// The frame of the click capture.
pub const FRAME: &str = "000000";

/// The cameras of the click capture: two of the synthetic ring (480 × 640 pixels)
/// around the spot a standing human's pelvis is at.
pub fn cameras() -> Vec<(String, Camera)> {
    softcap::synthetic::ring_cameras(4, 3.0, 0.5, Point3::new(0.0, 0.9, 0.0))
        .expect("the ring cameras are valid")
        .into_iter()
        .take(2)
        .enumerate()
        .map(|(i, c)| (format!("{:02}", i + 1), c))
        .collect()
}

/// Writes the click capture (calibration and one black frame per camera) under a
/// folder of the temporary directory unique to this process, opens and returns it.
pub fn click_capture() -> Capture {
    let root: PathBuf = std::env::temp_dir().join(format!("softcap-fuzz-{}", std::process::id()));
    let cameras = cameras();
    let calibration = Calibration::new(
        cameras
            .iter()
            .map(|(name, camera)| NamedCamera {
                name: name.clone(),
                camera: camera.clone(),
            })
            .collect(),
    );
    write_calibration(
        &root.join("intri.yml"),
        &root.join("extri.yml"),
        &calibration,
    )
    .expect("the temporary directory is writable");
    for (name, _) in &cameras {
        let path = root.join("images").join(name).join(format!("{FRAME}.png"));
        softcap::io::write_png(&path, &image::GrayImage::new(480, 640))
            .expect("the temporary directory is writable");
    }
    Capture::open(&root).expect("the click capture opens")
}
