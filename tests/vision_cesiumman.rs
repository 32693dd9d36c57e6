//! Trinocular stereo on the rendered CesiumMan capture: the merged cloud must lie on the
//! true (ground-truth) skin surface. Frame 000011 is the worst of the 30 frames (see
//! `examples/trinocular_eval.rs` for all of them).

use std::path::PathBuf;

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use softcap::capture::Capture;
use softcap::io::ply::read_mesh;
use softcap::stereo::{CloudOptions, StereoRig};

fn capture_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/rendered/cesiumman_walk_trinocular")
}

/// Closest point of triangle (a, b, c) to p (Ericson, Real-Time Collision Detection §5.1.5).
fn closest_on_triangle(
    p: &Point3<f64>,
    a: &Point3<f64>,
    b: &Point3<f64>,
    c: &Point3<f64>,
) -> Point3<f64> {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

fn distances(points: &[Point3<f64>], vertices: &[Point3<f64>], triangles: &[[u32; 3]]) -> Vec<f64> {
    points
        .par_iter()
        .map(|p| {
            let mut best = f64::MAX;
            for t in triangles {
                let [a, b, c] = t.map(|i| vertices[i as usize]);
                // Cheap rejection by the triangle's bounding sphere about a.
                let reach = (b - a).norm().max((c - a).norm());
                if (p - a).norm() - reach > best {
                    continue;
                }
                let q: Vector3<f64> = p - closest_on_triangle(p, &a, &b, &c);
                best = best.min(q.norm());
            }
            best
        })
        .collect()
}

#[test]
fn trinocular_cloud_lies_on_the_true_surface() {
    let dir = capture_dir();
    let capture = Capture::open(&dir).unwrap();
    assert_eq!(capture.calibration().names, ["01", "02", "03"]);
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
        let d = distances(&points, &mesh.vertices, &mesh.triangles);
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
        .map(|(_, _, rect)| rect.bounds_from_points(&samples, 0.02, 2))
        .collect();
    let options = CloudOptions {
        use_masks: false,
        ..CloudOptions::default()
    };
    let (points, _) = rig.cloud_within(&frame, &options, Some(&bounds)).unwrap();
    let d = distances(&points, &mesh.vertices, &mesh.triangles);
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
