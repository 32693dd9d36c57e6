//! Qualisys and Pose2Sim calibrations: the Pose2Sim demo's three calibration files,
//! their numbers against the files' text, the `.qca.txt` against Pose2Sim's own
//! conversion of it, and `softcap calib convert` round trips.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{Matrix3, Point3, Rotation3, Vector3};
use softcap::calib::{
    Calibration, read_calibration, read_calibration_file, read_pose2sim, read_qualisys,
};

use common::shared;

fn demo(file: &str) -> PathBuf {
    shared("multiview/pose2sim_demo_singleperson/calibration").join(file)
}

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("calib_formats_{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * a.abs().max(b.abs()).max(1e-300)
}

#[test]
#[allow(clippy::excessive_precision)] // the digits exactly as the files write them
fn the_qca_reads_as_its_text_says() {
    let calib = read_qualisys(&demo("Calib.qca.txt")).unwrap();
    assert_eq!(calib.names(), ["cam01", "cam02", "cam03", "cam04"]);
    let cam = calib.camera_at(0);
    let k = cam.k();
    assert_eq!(k[(0, 0)], 107599.671875 / 64.0);
    assert_eq!(k[(1, 1)], 107588.828125 / 64.0);
    assert_eq!(k[(0, 2)], 34110.316406 / 64.0);
    assert_eq!(k[(1, 2)], 60680.792969 / 64.0);
    assert_eq!(k[(0, 1)], 0.0);
    // k1 k2 p1 p2 k3 as written, not divided by 64.
    assert_eq!(
        cam.distortion(),
        [-0.046183, 0.139983, 0.000608, 0.00069, 0.0]
    );
    // fov_video 0..1087 × 0..1919, the sensor 69568/64 + 1 by 122816/64 + 1: both
    // 1088 × 1920, portrait.
    for i in 0..4 {
        assert_eq!(calib.image_size(i), Some((1088, 1920)));
    }
    // The transform's x y z is the camera centre in mm.
    let c = cam.centre();
    let want = Vector3::new(1460.2323709212087, -1909.1590482454608, 1896.5058524092062) / 1000.0;
    assert!((c.coords - want).norm() < 1e-12, "{c}");
    // R = diag(1, -1, -1) · R_q: row 1 as written, rows 2 and 3 negated.
    let r = cam.rotation().matrix();
    let r_q = Matrix3::new(
        0.5536380477336265,
        0.8046719867383512,
        0.2144479094331626,
        -0.4345300743838753,
        0.05946489349975602,
        0.8986921279821063,
        0.7104002579937896,
        -0.5907342212870501,
        0.3825762057979294,
    );
    let flip = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    assert!((r - flip * r_q).amax() < 1e-14, "{r}");
}

/// Pose2Sim's conversion of the same `.qca.txt` agrees on K, R and t (to rounding:
/// the conventions of the qualisys module are Pose2Sim's); its distortion is the
/// `.qca.txt`'s divided by 64.
#[test]
fn the_qca_agrees_with_pose2sims_conversion_of_it() {
    let qca = read_qualisys(&demo("Calib.qca.txt")).unwrap();
    let toml = read_pose2sim(&demo("Calib_qualisys_converted_by_pose2sim.toml")).unwrap();
    assert_eq!(toml.names(), ["cam_01", "cam_02", "cam_03", "cam_04"]);
    assert_eq!(qca.len(), toml.len());
    for i in 0..qca.len() {
        // The names differ (`cam01`, `cam_01`) but designate the same camera.
        assert_eq!(toml.find(qca.name(i)), Some(i));
        assert_eq!(qca.find(toml.name(i)), Some(i));
        let (a, b) = (qca.camera_at(i), toml.camera_at(i));
        for (x, y) in a.k().iter().zip(b.k().iter()) {
            assert!(close(*x, *y, 1e-12), "{}: K {x} vs {y}", qca.name(i));
        }
        // No principal-point flip: cx = centerPointU / 64 in both.
        let gap = rotation_gap(a.rotation(), b.rotation());
        assert!(
            gap < 1e-12,
            "{}: rotation matrices {gap:e} apart",
            qca.name(i)
        );
        let dt = (a.translation() - b.translation()).norm();
        assert!(
            dt < 1e-12 * a.translation().norm(),
            "{}: translations {dt:e} m apart",
            qca.name(i)
        );
        for (x, y) in a.distortion().iter().zip(b.distortion()) {
            assert!(
                close(x / 64.0, y, 1e-12),
                "{}: distortion {x} / 64 vs {y}",
                qca.name(i)
            );
        }
        assert_eq!(qca.image_size(i), toml.image_size(i));
        // The same world point lands on the same pixel (distortion aside: pinhole K R t).
        let p = Point3::new(0.2, -0.1, 1.0);
        let (pa, pb) = (pinhole(a, &p), pinhole(b, &p));
        assert!((pa - pb).norm() < 1e-4, "{}: {pa} vs {pb}", qca.name(i));
    }
}

/// The pixel of world point `p` by K, R and t alone (no distortion).
fn pinhole(cam: &softcap::camera::Camera, p: &Point3<f64>) -> Vector3<f64> {
    let c = cam.k() * cam.camera_from_world(p).coords;
    c / c.z
}

/// The largest entry of the difference of two rotations' matrices (`angle_to` is
/// imprecise for nearly equal rotations).
fn rotation_gap(a: &Rotation3<f64>, b: &Rotation3<f64>) -> f64 {
    (a.matrix() - b.matrix()).amax()
}

#[test]
#[allow(clippy::excessive_precision)]
fn calib_scene_reads_as_its_text_says() {
    let calib = read_pose2sim(&demo("Calib_scene.toml")).unwrap();
    // The [metadata] table is not a camera; the names are the tables' `name`s.
    assert_eq!(
        calib.names(),
        [
            "int_cam01_img",
            "int_cam02_img",
            "int_cam03_img",
            "int_cam04_img"
        ]
    );
    let cam = calib.camera_at(0);
    assert_eq!(
        cam.k(),
        &Matrix3::new(
            1671.5012042021037,
            0.0,
            564.6403499852015,
            0.0,
            1671.3866928599075,
            933.0074897877159,
            0.0,
            0.0,
            1.0
        )
    );
    assert_eq!(
        cam.distortion(),
        [
            -0.05310342256182765,
            0.1510044676505964,
            -0.00011989435671705446,
            0.0006503403122568441,
            0.0
        ]
    );
    let rod = Vector3::new(1.678784562972848, 1.031972654261743, -0.3910235872501538);
    assert!(rotation_gap(cam.rotation(), &Rotation3::from_scaled_axis(rod)) < 1e-15);
    assert_eq!(
        cam.translation(),
        &Vector3::new(0.2609476905995074, 0.9641586618892432, 2.932963441842366)
    );
    assert_eq!(calib.image_size(3), Some((1088, 1920)));
    // Another calibration of the same cameras: names match the .qca's by key, and the
    // camera centres agree within a few centimetres.
    let qca = read_qualisys(&demo("Calib.qca.txt")).unwrap();
    for i in 0..qca.len() {
        let j = calib.find(qca.name(i)).unwrap();
        assert_eq!(j, i);
        let d = (qca.camera_at(i).centre() - calib.camera_at(j).centre()).norm();
        assert!(d < 0.2, "{}: centres {d} m apart", qca.name(i));
    }
}

/// Projects the world origin (on the force platform, seen by every camera) and a point
/// above it through every camera of a calibration.
fn pixels(calib: &Calibration) -> Vec<[f64; 4]> {
    calib
        .cameras()
        .map(|cam| {
            let a = cam.project(&Point3::origin()).unwrap();
            let b = cam.project(&Point3::new(0.0, 0.0, 1.0)).unwrap();
            [a.x, a.y, b.x, b.y]
        })
        .collect()
}

#[test]
fn the_demo_platform_is_in_every_image() {
    for file in ["Calib.qca.txt", "Calib_scene.toml"] {
        let calib = read_calibration_file(&demo(file)).unwrap();
        for (i, px) in pixels(&calib).iter().enumerate() {
            let (w, h) = calib.image_size(i).unwrap();
            for p in px.chunks(2) {
                assert!(
                    (0.0..w as f64).contains(&p[0]) && (0.0..h as f64).contains(&p[1]),
                    "{file}: camera {}: {p:?} outside {w}×{h}",
                    calib.name(i)
                );
            }
        }
    }
}

fn softcap(dir: &Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_softcap"))
        .args(args)
        .current_dir(dir)
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("run softcap")
}

#[test]
fn convert_writes_intri_and_extri_that_read_back_the_same() {
    for file in [
        "Calib.qca.txt",
        "Calib_scene.toml",
        "Calib_qualisys_converted_by_pose2sim.toml",
    ] {
        let dir = scratch(&file.replace('.', "_"));
        let input = demo(file);
        let out = softcap(
            &dir,
            &["calib", "convert", input.to_str().unwrap(), "-o", "cap"],
        );
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{file}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            stdout.contains("4 cameras written to cap/intri.yml and cap/extri.yml"),
            "{stdout}"
        );
        assert!(stdout.contains("1088×1920 pixels"), "{stdout}");
        let original = read_calibration_file(&input).unwrap();
        let back =
            read_calibration(&dir.join("cap/intri.yml"), &dir.join("cap/extri.yml")).unwrap();
        assert_eq!(back.names(), original.names(), "{file}");
        for (a, b) in original.cameras().zip(back.cameras()) {
            assert_eq!(a.k(), b.k());
            assert_eq!(a.distortion(), b.distortion());
            assert_eq!(a.translation(), b.translation());
            assert!(rotation_gap(a.rotation(), b.rotation()) < 1e-15);
        }
        assert_eq!(pixels(&back), pixels(&original), "{file}");

        // A second run refuses to replace the files unless told to.
        let again = softcap(
            &dir,
            &["calib", "convert", input.to_str().unwrap(), "-o", "cap"],
        );
        assert_eq!(again.status.code(), Some(1));
        let stderr = String::from_utf8_lossy(&again.stderr);
        assert!(stderr.contains("--overwrite"), "{stderr}");
        let again = softcap(
            &dir,
            &[
                "calib",
                "convert",
                input.to_str().unwrap(),
                "-o",
                "cap",
                "--overwrite",
            ],
        );
        assert!(again.status.success());
    }
}

#[test]
fn convert_refuses_the_input_as_output() {
    let dir = scratch("input_as_output");
    std::fs::copy(demo("Calib.qca.txt"), dir.join("Calib.qca.txt")).unwrap();
    let out = softcap(
        &dir,
        &["calib", "convert", "Calib.qca.txt", "-o", "Calib.qca.txt"],
    );
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("is the input Calib.qca.txt"), "{stderr}");
    assert!(dir.join("Calib.qca.txt").is_file());
}
