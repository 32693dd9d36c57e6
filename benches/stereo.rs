//! NCC matching of Middlebury Cones (450×375, 64 disparities) and rectification of a
//! trinocular pair. `cargo bench --bench stereo`.

use std::path::PathBuf;

use softcap::calib::read_calibration;
use softcap::stereo::{GreyImage, MatchOptions, RectifiedPair, match_rectified};

fn data() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data")
}

fn grey(rel: &str) -> GreyImage {
    let img = image::open(data().join(rel)).expect("bench data");
    GreyImage::from_rgb(&img.to_rgb8())
}

fn main() {
    divan::main();
}

#[divan::bench(args = [0, 1])]
fn match_cones(bencher: divan::Bencher, window_shift: usize) {
    let left = grey("stereo/middlebury2005_2006_sgm/cone/im2.png");
    let right = grey("stereo/middlebury2005_2006_sgm/cone/im6.png");
    let options = MatchOptions {
        max_disparity: 63,
        window_shift,
        ..MatchOptions::default()
    };
    bencher.bench(|| match_rectified(&left, &right, &options, None));
}

#[divan::bench]
fn rectify_trinocular_vertical_pair(bencher: divan::Bencher) {
    let dir = data().join("rendered/cesiumman_walk_trinocular");
    let calib = read_calibration(&dir.join("intri.yml"), &dir.join("extri.yml")).expect("calib");
    bencher.bench(|| {
        RectifiedPair::new(
            ("01", "03"),
            calib.camera_at(0),
            (640, 400),
            calib.camera_at(2),
            (640, 400),
        )
    });
}
