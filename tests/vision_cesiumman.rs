//! Trinocular stereo on the rendered CesiumMan capture: the merged cloud must lie on the
//! true (ground-truth) skin surface. Frame 000011 is the worst of the 30 frames (see
//! `examples/trinocular_eval.rs` for all of them).

use std::path::PathBuf;

use nalgebra::Point3;
use softcap::capture::Capture;
use softcap::io::ply::read_mesh;
use softcap::mesh::distances_to_mesh;
use softcap::stereo::{CloudOptions, StereoRig};

fn capture_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/rendered/cesiumman_walk_trinocular")
}

#[test]
fn trinocular_cloud_lies_on_the_true_surface() {
    let dir = capture_dir();
    let capture = Capture::open(&dir).unwrap();
    assert_eq!(capture.calibration().names(), ["01", "02", "03"]);
    let options = CloudOptions {
        depth_range: Some((2.0, 3.6)),
        ..CloudOptions::default()
    };
    let mut rig = None;
    for frame_name in ["000000", "000011"] {
        let frame = capture.load_frame(frame_name).unwrap();
        let sizes: Vec<(usize, usize)> = frame
            .images
            .iter()
            .map(|i| (i.width() as usize, i.height() as usize))
            .collect();
        let rig = rig.get_or_insert_with(|| {
            StereoRig::reference_pairs(capture.calibration(), &sizes, "01").unwrap()
        });
        let (points, reports) = rig.cloud(&frame, &options).unwrap();
        let mesh = read_mesh(&dir.join("gt/meshes").join(format!("{frame_name}.ply"))).unwrap();
        let d = distances_to_mesh(&points, &mesh);
        let within = d.iter().filter(|&&v| v <= 0.01).count() as f64 / d.len().max(1) as f64;
        let mut sorted = d.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN);
        println!(
            "frame {frame_name}: {} points ({:?}), {:.1} % within 1 cm, median {:.2} mm",
            points.len(),
            reports.iter().map(|r| r.kept).collect::<Vec<_>>(),
            100.0 * within,
            1e3 * median
        );
        assert!(points.len() > 5000, "{} points", points.len());
        assert!(within >= 0.9, "{:.3} of points within 1 cm", within);
    }
}

#[test]
fn predicted_body_bounds_replace_masks() {
    // Without masks, disparity bounds from a predicted surface (here the true mesh of the
    // frame, ±2 cm) keep the matching on the body.
    let dir = capture_dir();
    let capture = Capture::open(&dir).unwrap();
    let frame = capture.load_frame("000000").unwrap();
    let sizes: Vec<(usize, usize)> = frame
        .images
        .iter()
        .map(|i| (i.width() as usize, i.height() as usize))
        .collect();
    let rig = StereoRig::reference_pairs(capture.calibration(), &sizes, "01").unwrap();
    let mesh = read_mesh(&dir.join("gt/meshes/000000.ply")).unwrap();
    // Densify the prediction with triangle centroids.
    let mut samples = mesh.vertices.clone();
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.vertices[i as usize].coords);
        samples.push(Point3::from((a + b + c) / 3.0));
    }
    let bounds: Vec<_> = rig
        .pairs()
        .iter()
        .map(|(_, _, rect)| {
            rect.bounds_from_points(&samples, &softcap::stereo::DepthMargin::symmetric(0.02), 2)
        })
        .collect();
    let options = CloudOptions {
        use_masks: false,
        ..CloudOptions::default()
    };
    let (points, _) = rig.cloud_within(&frame, &options, Some(&bounds)).unwrap();
    let d = distances_to_mesh(&points, &mesh);
    let within = d.iter().filter(|&&v| v <= 0.01).count() as f64 / d.len().max(1) as f64;
    println!(
        "predicted bounds, no masks: {} points, {:.1} % within 1 cm",
        points.len(),
        100.0 * within
    );
    assert!(points.len() > 5000, "{}", points.len());
    assert!(within >= 0.85, "{within:.3}");
    let wrong = vec![bounds[0].clone()];
    assert!(rig.cloud_within(&frame, &options, Some(&wrong)).is_err());
}

#[test]
fn frame_of_another_size_is_rejected() {
    let capture = Capture::open(&capture_dir()).unwrap();
    let mut frame = capture.load_frame("000000").unwrap();
    let rig = StereoRig::reference_pairs(capture.calibration(), &[(640, 400); 3], "01").unwrap();
    frame.images[2] = image::imageops::crop_imm(&frame.images[2], 0, 0, 320, 200).to_image();
    let err = rig.cloud(&frame, &CloudOptions::default()).unwrap_err();
    assert_eq!(
        err,
        softcap::stereo::StereoError::ImageSize {
            camera: "03".into(),
            expected: (640, 400),
            got: (320, 200)
        }
    );
}
