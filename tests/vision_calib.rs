//! Calibration files: the real EasyMocap / ZJU-MoCap-layout samples, exact round trips,
//! and the errors that bad files give.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Point3, Rotation3, Vector3};
use softcap::calib::{
    CalibError, Calibration, NamedCamera, extrinsics_text, intrinsics_text, read_calibration,
    read_intrinsics, write_calibration,
};
use softcap::camera::Camera;
use softcap::capture::Capture;
use softcap::io::ply::read_mesh;

fn data() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("softcap_calib_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
#[allow(clippy::excessive_precision)] // the digits exactly as the file writes them
fn reads_the_rendered_captures() {
    for capture in ["cesiumman_walk_trinocular", "fox_walk_ring5"] {
        let dir = data().join("rendered").join(capture);
        let calib = read_calibration(&dir.join("intri.yml"), &dir.join("extri.yml")).unwrap();
        let expected: &[&str] = if capture.starts_with("fox") {
            &["01", "03", "05"]
        } else {
            &["01", "02", "03"]
        };
        assert_eq!(calib.names(), expected);
        for cam in calib.cameras() {
            assert!(cam.is_distortion_free());
        }
    }
    let dir = data().join("rendered/cesiumman_walk_trinocular");
    let calib = read_calibration(&dir.join("intri.yml"), &dir.join("extri.yml")).unwrap();
    let c1 = calib.camera("01").unwrap();
    assert_eq!(c1.k()[(0, 0)], 404.80000000000001);
    assert_eq!(c1.k()[(0, 2)], 319.5);
    assert_eq!(c1.translation().y, 1.0726130958743205);
    // Camera 01 sits 2.75 m in front of the subject (y = -2.75) looking along +y.
    let centre = c1.centre();
    assert!((centre.y + 2.75).abs() < 1e-9, "{centre:?}");
    let axis = c1.rotation().inverse() * Vector3::z();
    assert!((axis - Vector3::y()).norm() < 1e-12);
    // Horizontal baseline 01-02 and vertical 01-03 of 0.35 m.
    let c2 = calib.camera("02").unwrap().centre();
    let c3 = calib.camera("03").unwrap().centre();
    assert!(((c2 - centre).norm() - 0.35).abs() < 1e-12);
    assert!(((c3 - centre).norm() - 0.35).abs() < 1e-12);
}

#[test]
fn gt_mesh_projects_onto_the_masks() {
    let dir = data().join("rendered/cesiumman_walk_trinocular");
    let capture = Capture::open(&dir).unwrap();
    let frame = capture.load_frame("000000").unwrap();
    let mesh = read_mesh(&dir.join("gt/meshes/000000.ply")).unwrap();
    let masks = frame.masks.unwrap();
    for (cam, mask) in capture.calibration().cameras().zip(&masks) {
        let on_mask = mesh
            .vertices
            .iter()
            .filter(|p| {
                let Some(px) = cam.project(p) else {
                    return false;
                };
                let (x, y) = (px.x.round() as i64, px.y.round() as i64);
                (-2..=2).any(|dy| {
                    (-2..=2).any(|dx| {
                        let (xx, yy) = (x + dx, y + dy);
                        xx >= 0
                            && yy >= 0
                            && (xx as u32) < mask.width()
                            && (yy as u32) < mask.height()
                            && mask.get_pixel(xx as u32, yy as u32).0[0] > 0
                    })
                })
            })
            .count();
        // The floor hides a few foot vertices; everything else is on the mask.
        assert!(
            on_mask as f64 > 0.97 * mesh.vertices.len() as f64,
            "{on_mask} of {}",
            mesh.vertices.len()
        );
    }
}

#[test]
#[allow(clippy::excessive_precision)] // the digits exactly as the file writes them
fn reads_easymocap_intrinsics_only_file() {
    let path = data().join("multiview/easymocap_calib_example_NC/intri.yml");
    let intr = read_intrinsics(&path).unwrap();
    assert_eq!(intr.len(), 8);
    assert_eq!(intr[0].0, "1");
    assert_eq!(intr[0].1.k[(0, 0)], 9.0927224982003611e+02);
    assert_eq!(intr[0].1.k[(1, 2)], 5.4293008226872905e+02);
}

fn generic_calibration() -> Calibration {
    let mut cameras = Vec::new();
    for i in 0..3 {
        let f = i as f64;
        let k = Matrix3::new(
            812.345678901 + f,
            0.0,
            331.2,
            0.0,
            798.1e0 - f / 3.0,
            241.9,
            0.0,
            0.0,
            1.0,
        );
        let dist = [-0.2134567, 0.0812345, 1.2e-3 * f, -9.1e-4, -0.0151];
        let r = Rotation3::from_scaled_axis(Vector3::new(0.3 + f, -0.5, 0.2 / 7.0));
        cameras.push(Camera::new(k, dist, r, Vector3::new(0.1 / 3.0, -0.2 * f, 3.0)).unwrap());
    }
    Calibration::new(
        ["a", "10", "cam_3"]
            .into_iter()
            .zip(cameras)
            .map(|(name, camera)| NamedCamera {
                name: name.into(),
                camera,
            })
            .collect(),
    )
}

#[test]
fn write_then_read_is_exact() {
    let dir = scratch("roundtrip");
    let calib = generic_calibration();
    write_calibration(&dir.join("intri.yml"), &dir.join("extri.yml"), &calib).unwrap();
    let back = read_calibration(&dir.join("intri.yml"), &dir.join("extri.yml")).unwrap();
    assert_eq!(back, calib);
    // Real files survive read → write → read unchanged too.
    let src = data().join("rendered/cesiumman_walk_trinocular");
    let real = read_calibration(&src.join("intri.yml"), &src.join("extri.yml")).unwrap();
    write_calibration(&dir.join("i2.yml"), &dir.join("e2.yml"), &real).unwrap();
    assert_eq!(
        read_calibration(&dir.join("i2.yml"), &dir.join("e2.yml")).unwrap(),
        real
    );
    let text = intrinsics_text(&calib);
    assert!(text.starts_with("%YAML:1.0\n---\nnames:\n   - \"a\"\n"));
    assert!(extrinsics_text(&calib).contains("Rot_cam_3: !!opencv-matrix"));
    let p = Point3::new(0.1, 0.2, 0.3);
    assert_eq!(
        back.camera_at(1).project(&p),
        calib.camera_at(1).project(&p)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

const INTRI: &str = "%YAML:1.0\n---\nnames:\n   - \"01\"\n   - \"02\"\nK_01: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 500., 0., 320., 0., 500., 240., 0., 0., 1. ]\nK_02: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 500., 0., 320., 0., 500., 240., 0., 0., 1. ]\n";
const EXTRI_01: &str = "R_01: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ 0., 0., 0. ]\nT_01: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ 0., 0., 0. ]\n";

#[test]
fn missing_camera_names_file_and_camera() {
    let dir = scratch("missing");
    let intri = write(&dir, "intri.yml", INTRI);
    let extri = write(
        &dir,
        "extri.yml",
        &format!("%YAML:1.0\n---\nnames:\n   - \"01\"\n{EXTRI_01}"),
    );
    let err = read_calibration(&intri, &extri).unwrap_err();
    assert!(
        matches!(&err, CalibError::MissingCamera { camera, .. } if camera == "02"),
        "{err}"
    );
    let msg = err.to_string();
    assert!(msg.contains("extri.yml") && msg.contains("`02`"), "{msg}");
    // A listed camera without its T_ field.
    let extri = write(
        &dir,
        "extri2.yml",
        &format!(
            "%YAML:1.0\n---\nnames:\n   - \"01\"\n   - \"02\"\n{EXTRI_01}R_02: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ 0., 0., 0. ]\n"
        ),
    );
    let msg = read_calibration(&intri, &extri).unwrap_err().to_string();
    assert!(msg.contains("extri2.yml") && msg.contains("T_02"), "{msg}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn singular_k_names_file_and_field() {
    let dir = scratch("singular");
    let bad = INTRI.replacen(
        "data: [ 500., 0., 320., 0., 500., 240., 0., 0., 1. ]\nK_02",
        "data: [ 0., 0., 320., 0., 0., 240., 0., 0., 1. ]\nK_02",
        1,
    );
    let intri = write(&dir, "intri.yml", &bad);
    let err = read_intrinsics(&intri).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, CalibError::Camera { .. }));
    assert!(
        msg.contains("intri.yml") && msg.contains("K_01") && msg.contains("singular"),
        "{msg}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn corrupted_yaml_names_file_and_field() {
    let dir = scratch("corrupt");
    let cases = [
        ("truncated.yml", INTRI[..INTRI.len() - 30].to_string(), "K_02"),
        ("word.yml", INTRI.replace("500., 0., 320.", "500., zero, 320."), "K_01"),
        ("shape.yml", INTRI.replacen("rows: 3", "rows: 2", 1), "K_01"),
        ("nan.yml", INTRI.replacen("320.", ".Nan", 1), "K_01"),
        ("header.yml", INTRI.replace("%YAML:1.0\n", ""), "YAML"),
        ("names.yml", INTRI.replace("names:\n   - \"01\"\n   - \"02\"\n", ""), "names"),
        ("indent.yml", INTRI.replace("   rows: 3\n   cols: 3\n   dt: d\n   data: [ 500., 0., 320., 0., 500., 240., 0., 0., 1. ]\nK_02", "   rows: 3\n   cols: 3\n   dt: d\n   data: [ 500., 0., 320., 0., 500., 240., 0., 0., 1. ]\nK_02: !!opencv-matrix\n  garbage\nK_03"), "K_02"),
    ];
    for (name, text, field) in cases {
        let path = write(&dir, name, &text);
        let msg = match read_intrinsics(&path) {
            Ok(v) => panic!("{name} was accepted: {v:?}"),
            Err(e) => e.to_string(),
        };
        assert!(msg.contains(name) && msg.contains(field), "{name}: {msg}");
    }
    let err = read_intrinsics(&dir.join("absent.yml"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("absent.yml"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn rodrigues_only_and_disagreeing_rotations() {
    let dir = scratch("rodrigues");
    let intri = write(&dir, "intri.yml", INTRI);
    let rod = "%YAML:1.0\n---\nnames: [ \"01\", \"02\" ]\nR_01: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ 0.1, -0.2, 0.3 ]\nT_01: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ 0.5, 0., 2. ]\nR_02: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ 0., 0., 0. ]\nT_02: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ 0., 0., 0. ]\n";
    let extri = write(&dir, "extri.yml", rod);
    let calib = read_calibration(&intri, &extri).unwrap();
    let expected = Rotation3::from_scaled_axis(Vector3::new(0.1, -0.2, 0.3));
    assert!((calib.camera_at(0).rotation().matrix() - expected.matrix()).amax() < 1e-15);
    assert_eq!(
        calib.camera_at(0).translation(),
        &Vector3::new(0.5, 0.0, 2.0)
    );
    // Rot_ and R_ that disagree are an error naming the field.
    let both = format!(
        "{rod}Rot_02: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 0., -1., 0., 1., 0., 0., 0., 0., 1. ]\n"
    );
    let extri = write(&dir, "both.yml", &both);
    let msg = read_calibration(&intri, &extri).unwrap_err().to_string();
    assert!(
        msg.contains("both.yml") && msg.contains("R_02") && msg.contains("Rot_02"),
        "{msg}"
    );
    // A Rot_ that is not a rotation.
    let bad = both.replace(
        "data: [ 0., -1., 0., 1., 0., 0., 0., 0., 1. ]",
        "data: [ 2., 0., 0., 0., 1., 0., 0., 0., 1. ]",
    );
    let extri = write(&dir, "scaled.yml", &bad);
    let msg = read_calibration(&intri, &extri).unwrap_err().to_string();
    assert!(
        msg.contains("scaled.yml") && msg.contains("Rot_02") && msg.contains("not a rotation"),
        "{msg}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
