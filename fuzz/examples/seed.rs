//! Writes the seed corpus of every fuzz target under the folder given as the only
//! argument (`fuzz/seed.sh` runs it): small valid files made with softcap's own
//! writers, plus hand-written variants the writers never produce (ASCII and
//! big-endian PLY, big-endian PFM, list-style calibration names), and the Qualisys and
//! Pose2Sim calibrations of the same cameras, which softcap reads but does not write.

use std::path::{Path, PathBuf};

use image::ImageEncoder;
use nalgebra::{Point3, Vector3};
use softcap::calib::{Calibration, NamedCamera, extrinsics_text, intrinsics_text};
use softcap::camera::Camera;
use softcap::io::pfm::{FloatMap, write_pfm};
use softcap::io::ply::{write_mesh, write_points};
use softcap::io::pose::pose_to_json;
use softcap::io::result::{ResultFile, RunInfo, joints_by_name};
use softcap::mesh::TriMesh;
use softcap::model::Model;
use softcap::pose::{Pose, Shape};

fn put(root: &Path, target: &str, name: &str, bytes: &[u8]) {
    let dir = root.join(target);
    std::fs::create_dir_all(&dir).expect("the corpus folder is writable");
    std::fs::write(dir.join(name), bytes).expect("the corpus folder is writable");
}

/// A Qualisys `.qca.txt` of `cameras` (the conventions of `softcap::calib::qualisys`,
/// inverted); the last camera is inactive and has no `<fov_video>`.
fn qualisys(cameras: &[(String, Camera)], size: (u32, u32)) -> String {
    let mut out = String::from(
        "<?xml version='1.0' encoding='ASCII'?>\n<calibration type=\"regular\">\n  <cameras>\n",
    );
    for (i, (name, cam)) in cameras.iter().enumerate() {
        let last = i + 1 == cameras.len();
        let k = cam.k();
        let d = cam.distortion();
        let r = cam.rotation().matrix();
        let c = cam.centre().coords * 1000.0;
        out += &format!(
            "    <camera active=\"{}\" serial=\"{name}\" model=\"none\">\n",
            if last { 0 } else { 1 }
        );
        if !last {
            out += &format!(
                "      <fov_video bottom=\"{}\" left=\"0\" right=\"{}\" top=\"0\"/>\n",
                size.1 - 1,
                size.0 - 1
            );
        }
        out += "      <transform";
        for row in 0..3 {
            let sign = if row == 0 { 1.0 } else { -1.0 };
            for col in 0..3 {
                out += &format!(" r{}{}=\"{}\"", row + 1, col + 1, sign * r[(row, col)]);
            }
        }
        out += &format!(" x=\"{}\" y=\"{}\" z=\"{}\"/>\n", c.x, c.y, c.z);
        out += &format!(
            "      <intrinsic centerPointU=\"{}\" centerPointV=\"{}\" focalLengthU=\"{}\" focalLengthV=\"{}\" radialDistortion1=\"{}\" radialDistortion2=\"{}\" radialDistortion3=\"{}\" sensorMaxU=\"{}\" sensorMaxV=\"{}\" sensorMinU=\"0\" sensorMinV=\"0\" skew=\"0\" tangentalDistortion1=\"{}\" tangentalDistortion2=\"{}\"/>\n    </camera>\n",
            k[(0, 2)] * 64.0,
            k[(1, 2)] * 64.0,
            k[(0, 0)] * 64.0,
            k[(1, 1)] * 64.0,
            d[0],
            d[1],
            d[4],
            (size.0 - 1) * 64,
            (size.1 - 1) * 64,
            d[2],
            d[3],
        );
    }
    out + "  </cameras>\n</calibration>\n"
}

/// A Pose2Sim `Calib.toml` of `cameras`, with a `[metadata]` table; the last camera
/// has no `name` or `size` and five distortion coefficients.
fn pose2sim(cameras: &[(String, Camera)], size: (u32, u32)) -> String {
    let mut out = String::new();
    for (i, (name, cam)) in cameras.iter().enumerate() {
        let last = i + 1 == cameras.len();
        let k = cam.k();
        let d = cam.distortion();
        let r = cam.rotation().scaled_axis();
        let t = cam.translation();
        out += &format!("[int_cam{name}_img]\n");
        if !last {
            out += &format!(
                "name = \"cam_{name}\"\nsize = [ {}.0, {}.0]\n",
                size.0, size.1
            );
        }
        out += &format!(
            "matrix = [ [ {:?}, 0.0, {:?}], [ 0.0, {:?}, {:?}], [ 0.0, 0.0, 1.0]]\n",
            k[(0, 0)],
            k[(0, 2)],
            k[(1, 1)],
            k[(1, 2)]
        );
        let n = if last { 5 } else { 4 };
        let dist: Vec<String> = d[..n].iter().map(|v| format!("{v:?}")).collect();
        out += &format!("distortions = [ {}]\n", dist.join(", "));
        out += &format!(
            "rotation = [ {:?}, {:?}, {:?}]\ntranslation = [ {:?}, {:?}, {:?}]\nfisheye = false\n\n",
            r.x, r.y, r.z, t.x, t.y, t.z
        );
    }
    out + "[metadata]\nadjusted = false\nerror = 0.0\n"
}

fn main() {
    let root = PathBuf::from(
        std::env::args()
            .nth(1)
            .expect("usage: seed <corpus folder>"),
    );
    let human = Model::human();
    let layout = human.layout();
    let shape = Shape::neutral(layout);
    let pose = Pose {
        translation: Vector3::new(0.0, 0.9, 0.0),
        angles: vec![0.0; layout.n_angles()],
    };

    // Calibration.
    let cameras = softcap_fuzz::cameras();
    let calibration = Calibration::new(
        cameras
            .iter()
            .map(|(name, camera)| NamedCamera {
                name: name.clone(),
                camera: camera.clone(),
            })
            .collect(),
    );
    put(
        &root,
        "calib_yaml",
        "intri.yml",
        intrinsics_text(&calibration).as_bytes(),
    );
    put(
        &root,
        "calib_yaml",
        "extri.yml",
        extrinsics_text(&calibration).as_bytes(),
    );
    put(
        &root,
        "calib_yaml",
        "listed.yml",
        b"%YAML:1.0\n---\nnames: [ \"a\", 'b' ] # two\nK_a: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 700., 0., 320.,\n       0., 700., 240., 0., 0., 1. ]\ndist_a: !!opencv-matrix\n   rows: 5\n   cols: 1\n   dt: d\n   data: [ 0.1, -0.01, 0., 0., 0. ]\nK_b:\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 700., 0., 320., 0., 700., 240., 0., 0., 1. ]\nR_a: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ 0., 0.1, 0. ]\nT_a: !!opencv-matrix\n   rows: 1\n   cols: 3\n   dt: d\n   data: [ 0., 0., 3. ]\nR_b: !!opencv-matrix\n   rows: 1\n   cols: 3\n   dt: d\n   data: [ 0., 0., 0. ]\nT_b: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ 0.5, 0., 3. ]\n",
    );

    // Qualisys and Pose2Sim: three cameras of the synthetic ring, 480 × 640 pixels,
    // with some lens distortion.
    let dist = [-0.05, 0.1, 0.001, -0.0005, 0.01];
    let ring: Vec<(String, Camera)> =
        softcap::synthetic::ring_cameras(3, 3.0, 0.5, Point3::new(0.0, 0.9, 0.0))
            .expect("the ring cameras are valid")
            .into_iter()
            .enumerate()
            .map(|(i, c)| {
                let c = Camera::new(*c.k(), dist, *c.rotation(), *c.translation())
                    .expect("the ring cameras are valid");
                (format!("{:02}", i + 1), c)
            })
            .collect();
    put(
        &root,
        "calib_qualisys",
        "Calib.qca.txt",
        qualisys(&ring, (480, 640)).as_bytes(),
    );
    put(
        &root,
        "calib_pose2sim",
        "Calib.toml",
        pose2sim(&ring, (480, 640)).as_bytes(),
    );

    // PLY: binary little-endian from the writers, ASCII and big-endian by hand.
    let tmp = std::env::temp_dir().join(format!("softcap-seed-{}", std::process::id()));
    let mesh = TriMesh {
        vertices: vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
            Point3::new(0.0, 0.0, 1.0),
        ],
        triangles: vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]],
        labels: Some(vec![0, 1, 2, 3]),
    };
    let file = tmp.join("f.ply");
    write_mesh(&file, &mesh).expect("the temporary folder is writable");
    put(&root, "ply", "mesh_le.ply", &std::fs::read(&file).unwrap());
    write_mesh(
        &file,
        &TriMesh {
            labels: None,
            ..mesh.clone()
        },
    )
    .unwrap();
    put(
        &root,
        "ply",
        "mesh_le_unlabelled.ply",
        &std::fs::read(&file).unwrap(),
    );
    write_points(&file, &mesh.vertices).unwrap();
    put(
        &root,
        "ply",
        "points_le.ply",
        &std::fs::read(&file).unwrap(),
    );
    put(
        &root,
        "ply",
        "points_ascii.ply",
        b"ply\nformat ascii 1.0\ncomment points\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nend_header\n0 0 0 255\n1 0.5 -2 0\n1e-3 2 3 7\n",
    );
    put(
        &root,
        "ply",
        "mesh_ascii.ply",
        b"ply\nformat ascii 1.0\nelement vertex 4\nproperty double x\nproperty double y\nproperty double z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n4 0 1 2 3\n",
    );
    let mut be = b"ply\nformat binary_big_endian 1.0\nelement vertex 2\nproperty short x\nproperty int y\nproperty double z\nelement face 1\nproperty list uchar ushort vertex_index\nend_header\n".to_vec();
    for v in [(1i16, -2i32, 0.5f64), (3, 4, -1.0)] {
        be.extend_from_slice(&v.0.to_be_bytes());
        be.extend_from_slice(&v.1.to_be_bytes());
        be.extend_from_slice(&v.2.to_be_bytes());
    }
    be.push(3);
    for i in [0u16, 1, 1] {
        be.extend_from_slice(&i.to_be_bytes());
    }
    put(&root, "ply", "mesh_be.ply", &be);

    // PFM: little-endian from the writer, big-endian by hand.
    let file = tmp.join("d.pfm");
    let map = FloatMap {
        width: 3,
        height: 2,
        data: vec![1.0, 2.5, f32::INFINITY, -4.0, 0.0, 7.25],
    };
    write_pfm(&file, &map).unwrap();
    put(&root, "pfm", "le.pfm", &std::fs::read(&file).unwrap());
    let mut pfm = b"Pf\n2 2\n1.0\n".to_vec();
    for v in [0.5f32, 1.0, f32::INFINITY, -3.0] {
        pfm.extend_from_slice(&v.to_be_bytes());
    }
    put(&root, "pfm", "be.pfm", &pfm);

    // Pose files.
    let mut bent = pose.clone();
    bent.angles[0] = 0.3;
    put(
        &root,
        "pose_json",
        "rest.json",
        pose_to_json(&human, &pose, &shape).as_bytes(),
    );
    put(
        &root,
        "pose_json",
        "bent.json",
        pose_to_json(&human, &bent, &shape).as_bytes(),
    );
    put(
        &root,
        "pose_json",
        "short.json",
        b"{\"model\": \"human\", \"up\": \"y\", \"translation_m\": [0.0, 0.95, 0.0], \"angles_deg\": {\"l_knee.x\": 30.0}, \"shape\": {\"thigh.length\": 1.05}}",
    );

    // Clicks: the rest pose's joints projected into both cameras of the click capture.
    let joints = joints_by_name(&human, &pose, &shape);
    let mut views = serde_json::Map::new();
    for (name, camera) in &cameras {
        let mut clicked = serde_json::Map::new();
        for (joint, p) in &joints {
            if let Some(px) = camera.project(&Point3::from(*p)) {
                clicked.insert(joint.clone(), serde_json::json!([px.x, px.y]));
            }
        }
        views.insert(name.clone(), serde_json::Value::Object(clicked));
    }
    let clicks = serde_json::json!({ "frame": softcap_fuzz::FRAME, "views": views });
    put(
        &root,
        "init_json",
        "all.json",
        clicks.to_string().as_bytes(),
    );
    let few: serde_json::Map<_, _> = views
        .iter()
        .map(|(cam, v)| {
            let keep: serde_json::Map<_, _> = v
                .as_object()
                .unwrap()
                .iter()
                .take(5)
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect();
            (cam.clone(), serde_json::Value::Object(keep))
        })
        .collect();
    let clicks = serde_json::json!({ "frame": softcap_fuzz::FRAME, "views": few });
    put(
        &root,
        "init_json",
        "five.json",
        clicks.to_string().as_bytes(),
    );

    // result.json of an unfinished two-frame run.
    let names = calibration.names();
    let info = RunInfo {
        fps: 25.0,
        fps_from: "capture.json".into(),
        run: serde_json::json!({ "command": "fit" }),
    };
    let result = ResultFile::unfinished(
        &human,
        &names,
        &shape,
        &[("000000".into(), pose.clone()), ("000001".into(), bent)],
        &info,
    );
    put(
        &root,
        "result_json",
        "unfinished.json",
        serde_json::to_string(&result).unwrap().as_bytes(),
    );
    let one = ResultFile::unfinished(&human, &names, &shape, &[], &info);
    put(
        &root,
        "result_json",
        "empty.json",
        serde_json::to_string(&one).unwrap().as_bytes(),
    );

    // capture.json.
    put(&root, "capture_json", "fps.json", b"{ \"fps\": 25 }");
    put(&root, "capture_json", "fraction.json", b"{\"fps\":29.97}");
    put(&root, "capture_json", "empty.json", b"{}");

    // Images and masks: PNG of several colour types and depths, baseline JPEG.
    let rgb = image::RgbImage::from_fn(16, 12, |x, y| {
        image::Rgb([(x * 16) as u8, (y * 20) as u8, 128])
    });
    let grey = image::GrayImage::from_fn(16, 12, |x, y| image::Luma([if x > y { 255 } else { 0 }]));
    let png = |bytes: &[u8], w, h, color: image::ExtendedColorType| {
        let mut out = Vec::new();
        image::codecs::png::PngEncoder::new(&mut out)
            .write_image(bytes, w, h, color)
            .unwrap();
        out
    };
    put(
        &root,
        "image",
        "rgb.png",
        &png(rgb.as_raw(), 16, 12, image::ExtendedColorType::Rgb8),
    );
    put(
        &root,
        "image",
        "mask.png",
        &png(grey.as_raw(), 16, 12, image::ExtendedColorType::L8),
    );
    let rgba16: Vec<u8> = (0..4 * 4 * 4)
        .flat_map(|i: u16| (i * 1000).to_be_bytes())
        .collect();
    put(
        &root,
        "image",
        "rgba16.png",
        &png(&rgba16, 4, 4, image::ExtendedColorType::Rgba16),
    );
    let jpeg = |bytes: &[u8], w, h, color: image::ExtendedColorType| {
        let mut out = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 75)
            .write_image(bytes, w, h, color)
            .unwrap();
        out
    };
    put(
        &root,
        "image",
        "rgb.jpg",
        &jpeg(rgb.as_raw(), 16, 12, image::ExtendedColorType::Rgb8),
    );
    put(
        &root,
        "image",
        "grey.jpg",
        &jpeg(grey.as_raw(), 16, 12, image::ExtendedColorType::L8),
    );

    let _ = std::fs::remove_dir_all(&tmp);
}
