//! Stereo matching on real Middlebury data, rectified-pair checks, and the CLI.

use std::path::PathBuf;
use std::process::Command;

use softcap::calib::read_calibration;
use softcap::io::pfm::read_pfm;
use softcap::io::ply::read_points;
use softcap::stereo::{
    DisparityBounds, GreyImage, MatchOptions, RectifiedPair, StereoError, match_rectified,
};

fn data() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data")
}

fn grey(rel: &str) -> GreyImage {
    GreyImage::from_rgb(&image::open(data().join(rel)).unwrap().to_rgb8())
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("softcap_stereo_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn cones_disparities_match_ground_truth() {
    let left = grey("stereo/middlebury2005_2006_sgm/cone/im2.png");
    let right = grey("stereo/middlebury2005_2006_sgm/cone/im6.png");
    let gt = image::open(data().join("stereo/middlebury2005_2006_sgm/cone/disp2.png"))
        .unwrap()
        .to_luma8();
    let options = MatchOptions {
        max_disparity: 63,
        ..MatchOptions::default()
    };
    let disp = match_rectified(&left, &right, &options, None).unwrap();
    let (mut known, mut with, mut bad) = (0, 0, 0);
    for (d, g) in disp.data.iter().zip(gt.as_raw()) {
        if *g == 0 {
            continue;
        }
        known += 1;
        if d.is_finite() {
            with += 1;
            bad += usize::from((d - f32::from(*g) / 4.0).abs() > 1.0);
        }
    }
    let coverage = with as f64 / known as f64;
    let bad = bad as f64 / with as f64;
    // Over all GT pixels (occluded included): see BENCHMARKS.md for the non-occluded figures.
    assert!(
        coverage > 0.75 && bad < 0.06,
        "coverage {coverage:.3}, bad {bad:.3}"
    );
    // Deterministic: a second run is bit-identical.
    assert_eq!(
        match_rectified(&left, &right, &options, None).unwrap(),
        disp
    );
}

#[test]
fn bounds_restrict_the_search() {
    let left = grey("stereo/middlebury2005_2006_sgm/cone/im2.png");
    let right = grey("stereo/middlebury2005_2006_sgm/cone/im6.png");
    let options = MatchOptions {
        max_disparity: 63,
        ..MatchOptions::default()
    };
    let bounds = DisparityBounds::uniform(left.width, left.height, 30.0, 40.0);
    let disp = match_rectified(&left, &right, &options, Some(&bounds)).unwrap();
    assert!(
        disp.data
            .iter()
            .filter(|d| d.is_finite())
            .all(|d| (30.0..=40.0).contains(d))
    );
    assert!(disp.data.iter().any(|d| d.is_finite()));
    let wrong = DisparityBounds::uniform(10, 10, 0.0, 1.0);
    let err = match_rectified(&left, &right, &options, Some(&wrong)).unwrap_err();
    assert!(matches!(err, StereoError::BoundsSize { .. }), "{err}");
}

#[test]
fn mismatched_sizes_are_rejected() {
    let left = grey("stereo/middlebury_classic_acv/tsukuba/im3.png");
    let right = grey("stereo/middlebury2005_2006_sgm/cone/im6.png");
    let err = match_rectified(&left, &right, &MatchOptions::default(), None).unwrap_err();
    assert_eq!(
        err,
        StereoError::SizeMismatch {
            left: (384, 288),
            right: (450, 375)
        }
    );
}

#[test]
fn rectified_pair_check_on_the_trinocular_rig() {
    let dir = data().join("rendered/cesiumman_walk_trinocular");
    let calib = read_calibration(&dir.join("intri.yml"), &dir.join("extri.yml")).unwrap();
    let (c1, c2, c3) = (calib.camera_at(0), calib.camera_at(1), calib.camera_at(2));
    // 01-02 is rectified as rendered (parallel axes, horizontal baseline)...
    let pair = RectifiedPair::from_rectified(("01", "02"), c1, c2, (640, 400)).unwrap();
    assert!((pair.baseline - 0.35).abs() < 1e-12);
    // ...01-03 is not (vertical baseline) and 02-01 has the baseline towards −x.
    for (names, a, b) in [(("01", "03"), c1, c3), (("02", "01"), c2, c1)] {
        let err = RectifiedPair::from_rectified(names, a, b, (640, 400)).unwrap_err();
        assert!(matches!(err, StereoError::NotRectified { .. }), "{err}");
    }
    // General rectification handles 01-03: rows become the vertical epipolar lines.
    let pair = RectifiedPair::new(("01", "03"), c1, (640, 400), c3, (640, 400)).unwrap();
    assert_eq!((pair.width, pair.height), (400, 640));
    let p = nalgebra::Point3::new(0.05, -0.1, 1.0);
    let x1 = pair.rotation * (p - c1.centre());
    let x3 = pair.rotation * (p - c3.centre());
    assert!((x1.y / x1.z - x3.y / x3.z).abs() < 1e-12);
}

#[test]
fn reads_middlebury_pfm() {
    let gt =
        read_pfm(&data().join("stereo/middlebury2014_motorcycle_skimage/disp0GT.pfm")).unwrap();
    assert_eq!((gt.width, gt.height), (741, 500));
    assert_eq!(gt.data.iter().filter(|v| v.is_infinite()).count(), 27_226);
}

#[test]
fn cli_disparity_and_stereo() {
    let out = scratch("cli");
    let exe = env!("CARGO_BIN_EXE_softcap");
    let cone = data().join("stereo/middlebury2005_2006_sgm/cone");
    let pfm = out.join("cone.pfm");
    let status = Command::new(exe)
        .args(["disparity"])
        .arg(cone.join("im2.png"))
        .arg(cone.join("im6.png"))
        .args(["--max-disp", "64", "-o"])
        .arg(&pfm)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let map = read_pfm(&pfm).unwrap();
    assert_eq!((map.width, map.height), (450, 375));

    let bad = Command::new(exe)
        .args(["disparity"])
        .arg(cone.join("im2.png"))
        .arg(data().join("stereo/middlebury_classic_acv/tsukuba/im4.png"))
        .args(["--max-disp", "64", "-o"])
        .arg(out.join("bad.pfm"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let msg = String::from_utf8_lossy(&bad.stderr);
    assert!(msg.contains("im4.png") && msg.contains("384×288"), "{msg}");

    let ply = out.join("cloud.ply");
    let run = Command::new(exe)
        .arg("stereo")
        .arg(data().join("rendered/cesiumman_walk_trinocular"))
        .args(["--frame", "000003", "--near", "2.0", "--far", "3.6", "-o"])
        .arg(&ply)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let points = read_points(&ply).unwrap();
    assert!(points.len() > 5000, "{}", points.len());
    let _ = std::fs::remove_dir_all(&out);
}
