//! The bad-input table of docs/bad-inputs.md, row by row: each row's command runs in a
//! folder of its own, on files made for it, and must print exactly the row's message
//! and exit with the row's status — never a panic. The table is this test's output:
//! `SOFTCAP_BLESS=1 cargo test --release --test bad_inputs` rewrites it after a message
//! changed on purpose; without it, any difference fails the test.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{copy_capture, shared};

/// One row: what is wrong, the command (run in the row's folder), and its exit status.
struct Row {
    input: &'static str,
    args: &'static [&'static str],
    setup: fn(&Path),
    exit: i32,
}

/// Two frames of the trinocular CesiumMan capture, masks included.
fn cesium(dir: &Path) {
    copy_capture("rendered/cesiumman_walk_trinocular", dir, 2);
}

fn write(dir: &Path, name: &str, text: &str) {
    let path = dir.join(name);
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, text).unwrap();
}

/// Replaces the first `from` in a text file.
fn edit(path: &Path, from: &str, to: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.contains(from), "{}: no `{from}`", path.display());
    std::fs::write(path, text.replacen(from, to, 1)).unwrap();
}

/// Negates every translation `T_<cam>` of an extri.yml.
fn flip_translations(path: &Path) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut out = String::new();
    let mut rest = text.as_str();
    while let Some(at) = rest.find("T_") {
        let (head, tail) = rest.split_at(at);
        out.push_str(head);
        let open = tail.find('[').unwrap();
        let close = tail.find(']').unwrap();
        out.push_str(&tail[..=open]);
        let negated: Vec<String> = tail[open + 1..close]
            .split(',')
            .map(|v| (-v.trim().parse::<f64>().unwrap()).to_string())
            .collect();
        out.push_str(&negated.join(", "));
        out.push(']');
        rest = &tail[close + 1..];
    }
    out.push_str(rest);
    std::fs::write(path, out).unwrap();
}

fn resize_image(path: &Path, w: u32, h: u32) {
    let img = image::open(path).unwrap();
    img.resize_exact(w, h, image::imageops::FilterType::Triangle)
        .save(path)
        .unwrap();
}

fn ascii_ply(dir: &Path, name: &str, rows: &[&str]) {
    let mut text = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
        rows.len()
    );
    for r in rows {
        text.push_str(r);
        text.push('\n');
    }
    write(dir, name, &text);
}

/// A valid cloud: the human's rest skin sampled.
fn cloud(dir: &Path) {
    let model = softcap::model::Model::human();
    let posed = softcap::field::PosedModel::new(&model, &model.rest_pose(), &model.neutral_shape());
    let mesh = softcap::mesh::extract(&posed, &softcap::mesh::MeshOptions { voxel: 0.03 });
    softcap::io::ply::write_points(&dir.join("cloud.ply"), &mesh.vertices).unwrap();
}

const MODEL_HEAD: &str =
    "name = \"m\"\n[[joint]]\nname = \"root\"\noffset = [0.0, 1.0, 0.0]\ndofs = \"yxz\"\n";

fn model_with_radius(dir: &Path, r: &str) {
    write(
        dir,
        "m.toml",
        &format!(
            "{MODEL_HEAD}primitives = [ {{ centre = [0.0, 0.0, 0.0], radii = [0.1, {r}, 0.1] }} ]\n"
        ),
    );
}

fn grey_png(dir: &Path, name: &str, w: u32, h: u32) {
    let img = image::GrayImage::from_fn(w, h, |x, y| image::Luma([((x * 7 + y * 13) % 251) as u8]));
    img.save(dir.join(name)).unwrap();
}

fn pair(dir: &Path) {
    grey_png(dir, "l.png", 64, 48);
    grey_png(dir, "r.png", 64, 48);
}

fn bad_model(dir: &Path, name: &str) {
    let from = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/bad_models")
        .join(name);
    std::fs::copy(from, dir.join(name)).unwrap();
}

/// A calibration file of the Pose2Sim demo, copied into the row's folder.
fn demo_calib(dir: &Path, file: &str) {
    let from = shared("multiview/pose2sim_demo_singleperson/calibration").join(file);
    std::fs::copy(from, dir.join(file)).unwrap();
}

/// Removes the first line of a text file that contains `what`.
fn remove_line(path: &Path, what: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    let at = text.find(what).unwrap();
    let start = text[..at].rfind('\n').map_or(0, |i| i + 1);
    let end = text[at..].find('\n').map_or(text.len(), |i| at + i + 1);
    std::fs::write(path, format!("{}{}", &text[..start], &text[end..])).unwrap();
}

fn nothing(_: &Path) {}

/// Frames 0 and 50 of the Pose2Sim demo as a capture `dir/cap` of images.
fn pose2sim(dir: &Path) {
    common::pose2sim_two_frames(&dir.join("cap"));
}

/// [`pose2sim`] with videos instead of images: `videos/<cam>.mp4` of the two frames
/// (`frames` of them for `short`), made with ffmpeg.
fn pose2sim_videos(dir: &Path, short: Option<(&str, usize)>) {
    pose2sim(dir);
    let cap = dir.join("cap");
    std::fs::create_dir_all(cap.join("videos")).unwrap();
    for cam in ["cam01", "cam02", "cam03", "cam04"] {
        let images = cap.join("images").join(cam);
        let frames = short.filter(|s| s.0 == cam).map_or(2, |s| s.1);
        let status = Command::new("ffmpeg")
            .args([
                "-v",
                "error",
                "-y",
                "-framerate",
                "60",
                "-pattern_type",
                "glob",
                "-i",
            ])
            .arg(images.join("*.png"))
            .args([
                "-frames:v",
                &frames.to_string(),
                "-c:v",
                "libx264",
                "-pix_fmt",
                "yuv420p",
            ])
            .arg(cap.join("videos").join(format!("{cam}.mp4")))
            .status()
            .expect("ffmpeg is installed (the README's setup installs it)");
        assert!(status.success());
        std::fs::remove_dir_all(&images).unwrap();
    }
    std::fs::remove_dir_all(cap.join("images")).unwrap();
}

/// Rewrites a keypoint file of the demo capture with `edit` applied to its text.
fn edit_keypoints(dir: &Path, cam: &str, frame: usize, edit: impl Fn(&str) -> String) {
    let path = dir
        .join("cap/pose")
        .join(format!("{cam}_json"))
        .join(format!("{cam}.{frame:04}.json"));
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&path, edit(&text)).unwrap();
}

fn rows() -> Vec<Row> {
    vec![
        // capture: the folder and its files
        Row {
            input: "a capture folder that does not exist",
            args: &["capture", "nocap", "-o", "out"],
            setup: nothing,
            exit: 1,
        },
        Row {
            input: "a capture without intri.yml",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                cesium(d);
                std::fs::remove_file(d.join("cap/intri.yml")).unwrap();
            },
            exit: 1,
        },
        Row {
            input: "intri.yml with a syntax error",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                cesium(d);
                edit(&d.join("cap/intri.yml"), "rows: 3", "rows 3");
            },
            exit: 1,
        },
        Row {
            input: "extri.yml without one of intri.yml's cameras",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                cesium(d);
                edit(&d.join("cap/extri.yml"), "   - \"03\"\n", "");
            },
            exit: 1,
        },
        Row {
            input: "a calibrated camera without an image folder",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                cesium(d);
                std::fs::remove_dir_all(d.join("cap/images/02")).unwrap();
            },
            exit: 1,
        },
        Row {
            input: "a camera missing a frame the others have",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                cesium(d);
                std::fs::remove_file(d.join("cap/images/03/000001.jpg")).unwrap();
            },
            exit: 1,
        },
        Row {
            input: "one image 320×200 among 640×400 frames (masks present)",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                cesium(d);
                resize_image(&d.join("cap/images/02/000001.jpg"), 320, 200);
            },
            exit: 1,
        },
        Row {
            input: "one image 320×200 among 640×400 frames (no masks)",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                cesium(d);
                std::fs::remove_dir_all(d.join("cap/masks")).unwrap();
                resize_image(&d.join("cap/images/02/000001.jpg"), 320, 200);
            },
            exit: 1,
        },
        Row {
            input: "a mask of another size than its image",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                cesium(d);
                resize_image(&d.join("cap/masks/01/000000.png"), 320, 200);
            },
            exit: 1,
        },
        Row {
            input: "a frame without its mask in a capture with masks",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                cesium(d);
                std::fs::remove_file(d.join("cap/masks/03/000001.png")).unwrap();
            },
            exit: 1,
        },
        Row {
            input: "a JPEG truncated at 20 kB",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                cesium(d);
                let p = d.join("cap/images/01/000001.jpg");
                let bytes = std::fs::read(&p).unwrap();
                std::fs::write(&p, &bytes[..20_000]).unwrap();
            },
            exit: 1,
        },
        Row {
            input: "a text file named like an image",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                cesium(d);
                write(d, "cap/images/02/000000.jpg", "not an image\n");
            },
            exit: 1,
        },
        Row {
            input: "translations' signs flipped (a ring of cameras facing away)",
            args: &["capture", "cap", "--model", "quadruped", "-o", "out"],
            setup: |d| {
                copy_capture("rendered/fox_walk_ring5", d, 1);
                flip_translations(&d.join("cap/extri.yml"));
            },
            exit: 1,
        },
        Row {
            input: "a calibration for another image size (principal point outside the image)",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                cesium(d);
                edit(&d.join("cap/intri.yml"), "319.5", "1319.5");
            },
            exit: 1,
        },
        Row {
            input: "a calibration of one camera",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                cesium(d);
                for f in ["intri.yml", "extri.yml"] {
                    edit(&d.join("cap").join(f), "   - \"02\"\n   - \"03\"\n", "");
                }
            },
            exit: 1,
        },
        Row {
            input: "capture.json with a frame rate of 0",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                cesium(d);
                write(d, "cap/capture.json", "{ \"fps\": 0 }");
            },
            exit: 1,
        },
        Row {
            input: "capture.json with an unknown field",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                cesium(d);
                write(d, "cap/capture.json", "{ \"fps\": 25, \"rate\": 25 }");
            },
            exit: 1,
        },
        // capture: options
        Row {
            input: "--frames 0",
            args: &["capture", "cap", "--frames", "0", "-o", "out"],
            setup: cesium,
            exit: 1,
        },
        Row {
            input: "--frames 10 on a 2-frame capture",
            args: &["capture", "cap", "--frames", "10", "-o", "out"],
            setup: cesium,
            exit: 1,
        },
        Row {
            input: "--threads 0",
            args: &["capture", "cap", "--threads", "0", "-o", "out"],
            setup: cesium,
            exit: 1,
        },
        Row {
            input: "--lambda-points 0",
            args: &["capture", "cap", "--lambda-points", "0", "-o", "out"],
            setup: cesium,
            exit: 1,
        },
        Row {
            input: "--smoothness nan",
            args: &["capture", "cap", "--smoothness", "nan", "-o", "out"],
            setup: cesium,
            exit: 1,
        },
        Row {
            input: "--fps 0",
            args: &["capture", "cap", "--fps", "0", "-o", "out"],
            setup: cesium,
            exit: 1,
        },
        Row {
            input: "--rounds 1000",
            args: &["capture", "cap", "--rounds", "1000", "-o", "out"],
            setup: cesium,
            exit: 1,
        },
        Row {
            input: "--contours masks on a capture without masks",
            args: &["capture", "cap", "--contours", "masks", "-o", "out"],
            setup: |d| {
                cesium(d);
                std::fs::remove_dir_all(d.join("cap/masks")).unwrap();
            },
            exit: 1,
        },
        Row {
            input: "--init naming a file that does not exist",
            args: &["capture", "cap", "--init", "clicks.json", "-o", "out"],
            setup: cesium,
            exit: 1,
        },
        Row {
            input: "--preset the model does not have",
            args: &["capture", "cap", "--preset", "arms", "-o", "out"],
            setup: cesium,
            exit: 1,
        },
        Row {
            input: "--model naming a file that does not exist",
            args: &["capture", "cap", "--model", "body.toml", "-o", "out"],
            setup: cesium,
            exit: 1,
        },
        Row {
            input: "an option softcap does not have",
            args: &["capture", "cap", "--keys", "0", "-o", "out"],
            setup: cesium,
            exit: 2,
        },
        // capture: the output folder
        Row {
            input: "-o an existing file",
            args: &["capture", "cap", "-o", "notes.txt"],
            setup: |d| {
                cesium(d);
                write(d, "notes.txt", "mine\n");
            },
            exit: 1,
        },
        Row {
            input: "-o the capture folder itself",
            args: &["capture", "cap", "-o", "cap"],
            setup: cesium,
            exit: 1,
        },
        Row {
            input: "-o a folder holding an earlier run",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                cesium(d);
                write(d, "out/result.json", "{}");
                write(d, "out/poses/000003.json", "{}");
            },
            exit: 1,
        },
        Row {
            input: "--resume where no run was interrupted",
            args: &["capture", "cap", "--resume", "-o", "out"],
            setup: cesium,
            exit: 1,
        },
        Row {
            input: "--resume with other options than the interrupted run's",
            args: &["capture", "cap", "--resume", "--frames", "1", "-o", "out"],
            setup: |d| {
                cesium(d);
                let checkpoint = softcap::io::checkpoint::CheckpointFile {
                    // The options of `softcap capture cap -o out`.
                    run: serde_json::json!({ "options": {
                        "auto_init": false, "capture": "cap", "contours": null, "fps": 30.0,
                        "frames": null, "ignore_masks": false, "init": null,
                        "lambda_keypoints": 1.0, "lambda_points": 1.0,
                        "lambda_silhouettes": 1.0, "model": "human", "no_global": false,
                        "preset": null, "rounds": 1, "shape_from": null, "shape_prior": null,
                        "smoothness": null, "threads": null, "up": "z"
                    } }),
                    checkpoint: softcap::pipeline::Checkpoint {
                        format: softcap::pipeline::resume::FORMAT.into(),
                        version: softcap::pipeline::resume::VERSION,
                        model: "human".into(),
                        model_sha256: String::new(),
                        frames: vec!["000000".into(), "000001".into()],
                        first: 0,
                        shape: Vec::new(),
                        initialization: softcap::pipeline::resume::InitState {
                            frame: "000000".into(),
                            clicks: None,
                            hypotheses: Vec::new(),
                            score: 0.0,
                            refined_around: None,
                        },
                        tracked: vec![None, None],
                    },
                };
                softcap::io::checkpoint::write_checkpoint(
                    &d.join("out/checkpoint.json"),
                    &checkpoint,
                )
                .unwrap();
            },
            exit: 1,
        },
        Row {
            input: "a human capture fitted with the quadruped model",
            args: &[
                "capture",
                "cap",
                "--model",
                "quadruped",
                "--frames",
                "1",
                "--no-global",
                "-q",
                "-o",
                "out",
            ],
            setup: cesium,
            exit: 3,
        },
        // fit
        Row {
            input: "-o the input cloud",
            args: &["fit", "cloud.ply", "-o", "cloud.ply"],
            setup: cloud,
            exit: 1,
        },
        Row {
            input: "a cloud file that does not exist",
            args: &["fit", "none.ply", "-o", "pose.json"],
            setup: nothing,
            exit: 1,
        },
        Row {
            input: "an ASCII PLY with `nan`",
            args: &["fit", "nan.ply", "-o", "pose.json"],
            setup: |d| ascii_ply(d, "nan.ply", &["0 0 0", "nan 1 2", "1 1 1"]),
            exit: 1,
        },
        Row {
            input: "a binary PLY declaring 100 vertices and holding 4,000",
            args: &["fit", "many.ply", "-o", "pose.json"],
            setup: |d| {
                let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement vertex 100\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
                for i in 0..4000 {
                    for c in [i as f32 * 1e-4, 1.0, 0.0] {
                        bytes.extend(c.to_le_bytes());
                    }
                }
                std::fs::write(d.join("many.ply"), bytes).unwrap();
            },
            exit: 1,
        },
        Row {
            input: "a PLY without a `z` property",
            args: &["fit", "flat.ply", "-o", "pose.json"],
            setup: |d| {
                write(
                    d,
                    "flat.ply",
                    "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n0 0\n",
                )
            },
            exit: 1,
        },
        Row {
            input: "a 3-point cloud",
            args: &["fit", "three.ply", "-o", "pose.json"],
            setup: |d| ascii_ply(d, "three.ply", &["0 0 0", "0 1 0", "1 1 1"]),
            exit: 1,
        },
        Row {
            input: "a cloud the body cannot fit (a flat sheet of points)",
            args: &["fit", "sheet.ply", "-o", "pose.json"],
            setup: |d| {
                let rows: Vec<String> = (0..400)
                    .map(|i| format!("{} {} 0", (i % 20) as f64 * 0.2, (i / 20) as f64 * 0.2))
                    .collect();
                let rows: Vec<&str> = rows.iter().map(String::as_str).collect();
                ascii_ply(d, "sheet.ply", &rows);
            },
            exit: 1,
        },
        Row {
            input: "--init pose file of another model",
            args: &["fit", "cloud.ply", "--init", "quad.json", "-o", "pose.json"],
            setup: |d| {
                cloud(d);
                write(
                    d,
                    "quad.json",
                    r#"{"model": "quadruped", "translation_m": [0, 1, 0]}"#,
                );
            },
            exit: 1,
        },
        Row {
            input: "a pose file with \"up\": \"w\"",
            args: &["fit", "cloud.ply", "--init", "up.json", "-o", "pose.json"],
            setup: |d| {
                cloud(d);
                write(
                    d,
                    "up.json",
                    r#"{"model": "human", "up": "w", "translation_m": [0, 1, 0]}"#,
                );
            },
            exit: 1,
        },
        Row {
            input: "a pose file that is not JSON",
            args: &["fit", "cloud.ply", "--init", "pose.txt", "-o", "pose.json"],
            setup: |d| {
                cloud(d);
                write(d, "pose.txt", "translation 0 1 0\n");
            },
            exit: 1,
        },
        // model files
        Row {
            input: "a model with no metaballs",
            args: &["model", "check", "m.toml"],
            setup: |d| write(d, "m.toml", MODEL_HEAD),
            exit: 1,
        },
        Row {
            input: "a metaball semi-axis of 1e-12 m",
            args: &["model", "check", "m.toml"],
            setup: |d| model_with_radius(d, "1e-12"),
            exit: 1,
        },
        Row {
            input: "a metaball semi-axis of 1e6 m",
            args: &["model", "check", "m.toml"],
            setup: |d| model_with_radius(d, "1e6"),
            exit: 1,
        },
        Row {
            input: "a model with an empty name",
            args: &["model", "check", "m.toml"],
            setup: |d| {
                write(
                    d,
                    "m.toml",
                    "name = \"\"\n[[joint]]\nname = \"root\"\noffset = [0.0, 1.0, 0.0]\nprimitives = [ { centre = [0.0, 0.0, 0.0], radii = [0.1, 0.1, 0.1] } ]\n",
                )
            },
            exit: 1,
        },
        Row {
            input: "a model of 10,000 joints",
            args: &["model", "check", "m.toml"],
            setup: |d| {
                let mut text = format!(
                    "{MODEL_HEAD}primitives = [ {{ centre = [0.0, 0.0, 0.0], radii = [0.1, 0.1, 0.1] }} ]\n"
                );
                for i in 1..10_000 {
                    let parent = if i == 1 {
                        "root".to_string()
                    } else {
                        format!("j{}", i - 1)
                    };
                    text.push_str(&format!(
                        "[[joint]]\nname = \"j{i}\"\nparent = \"{parent}\"\noffset = [0.0, 0.01, 0.0]\ndofs = \"x\"\nprimitives = [ {{ centre = [0.0, 0.0, 0.0], radii = [0.01, 0.01, 0.01] }} ]\n"
                    ));
                }
                write(d, "m.toml", &text);
            },
            exit: 1,
        },
        Row {
            input: "a joint offset in millimetres (1200 m)",
            args: &["model", "check", "m.toml"],
            setup: |d| {
                write(
                    d,
                    "m.toml",
                    "name = \"m\"\n[[joint]]\nname = \"root\"\noffset = [0.0, 1200.0, 0.0]\nprimitives = [ { centre = [0.0, 0.0, 0.0], radii = [0.1, 0.1, 0.1] } ]\n",
                )
            },
            exit: 1,
        },
        Row {
            input: "a model file with a TOML syntax error",
            args: &["model", "check", "syntax.toml"],
            setup: |d| bad_model(d, "syntax.toml"),
            exit: 1,
        },
        Row {
            input: "parent links forming a cycle",
            args: &["model", "check", "cycle.toml"],
            setup: |d| bad_model(d, "cycle.toml"),
            exit: 1,
        },
        Row {
            input: "two joints of one name",
            args: &["model", "check", "duplicate_name.toml"],
            setup: |d| bad_model(d, "duplicate_name.toml"),
            exit: 1,
        },
        Row {
            input: "a parent that is not a joint",
            args: &["model", "check", "unknown_parent.toml"],
            setup: |d| bad_model(d, "unknown_parent.toml"),
            exit: 1,
        },
        Row {
            input: "two root joints",
            args: &["model", "check", "two_roots.toml"],
            setup: |d| bad_model(d, "two_roots.toml"),
            exit: 1,
        },
        Row {
            input: "a DOF axis that is not x, y or z",
            args: &["model", "check", "bad_axis.toml"],
            setup: |d| bad_model(d, "bad_axis.toml"),
            exit: 1,
        },
        Row {
            input: "a lower joint limit above the upper",
            args: &["model", "check", "inverted_limits.toml"],
            setup: |d| bad_model(d, "inverted_limits.toml"),
            exit: 1,
        },
        Row {
            input: "a `nan` offset",
            args: &["model", "check", "nan_offset.toml"],
            setup: |d| bad_model(d, "nan_offset.toml"),
            exit: 1,
        },
        Row {
            input: "a field the format does not have",
            args: &["model", "check", "unknown_field.toml"],
            setup: |d| bad_model(d, "unknown_field.toml"),
            exit: 1,
        },
        Row {
            input: "--voxel 0.0002 (a grid of hundreds of gigabytes)",
            args: &["model", "mesh", "human", "--voxel", "0.0002", "-o", "m.ply"],
            setup: nothing,
            exit: 1,
        },
        Row {
            input: "--voxel 0",
            args: &["model", "mesh", "human", "--voxel", "0", "-o", "m.ply"],
            setup: nothing,
            exit: 1,
        },
        Row {
            input: "--height 0",
            args: &["model", "picture", "human", "--height", "0", "-o", "m.png"],
            setup: nothing,
            exit: 1,
        },
        Row {
            input: "-o the model file itself",
            args: &["model", "mesh", "m.toml", "-o", "m.toml"],
            setup: |d| model_with_radius(d, "0.1"),
            exit: 1,
        },
        // disparity
        Row {
            input: "--max-disp 0",
            args: &[
                "disparity",
                "l.png",
                "r.png",
                "--max-disp",
                "0",
                "-o",
                "d.pfm",
            ],
            setup: pair,
            exit: 1,
        },
        Row {
            input: "--min-disp 50 --max-disp 10",
            args: &[
                "disparity",
                "l.png",
                "r.png",
                "--min-disp",
                "50",
                "--max-disp",
                "10",
                "-o",
                "d.pfm",
            ],
            setup: pair,
            exit: 1,
        },
        Row {
            input: "--min-ncc nan",
            args: &[
                "disparity",
                "l.png",
                "r.png",
                "--max-disp",
                "8",
                "--min-ncc",
                "nan",
                "-o",
                "d.pfm",
            ],
            setup: pair,
            exit: 1,
        },
        Row {
            input: "--min-ncc 2",
            args: &[
                "disparity",
                "l.png",
                "r.png",
                "--max-disp",
                "8",
                "--min-ncc",
                "2",
                "-o",
                "d.pfm",
            ],
            setup: pair,
            exit: 1,
        },
        Row {
            input: "--uniqueness -1",
            args: &[
                "disparity",
                "l.png",
                "r.png",
                "--max-disp",
                "8",
                "--uniqueness",
                "-1",
                "-o",
                "d.pfm",
            ],
            setup: pair,
            exit: 1,
        },
        Row {
            input: "--window-shift 1000",
            args: &[
                "disparity",
                "l.png",
                "r.png",
                "--max-disp",
                "8",
                "--window-shift",
                "1000",
                "-o",
                "d.pfm",
            ],
            setup: pair,
            exit: 1,
        },
        Row {
            input: "--window-radius 0",
            args: &[
                "disparity",
                "l.png",
                "r.png",
                "--max-disp",
                "8",
                "--window-radius",
                "0",
                "-o",
                "d.pfm",
            ],
            setup: pair,
            exit: 1,
        },
        Row {
            input: "left and right images of different sizes",
            args: &[
                "disparity",
                "l.png",
                "r.png",
                "--max-disp",
                "8",
                "-o",
                "d.pfm",
            ],
            setup: |d| {
                grey_png(d, "l.png", 64, 48);
                grey_png(d, "r.png", 60, 48);
            },
            exit: 1,
        },
        Row {
            input: "a left image that does not exist",
            args: &[
                "disparity",
                "l.png",
                "r.png",
                "--max-disp",
                "8",
                "-o",
                "d.pfm",
            ],
            setup: |d| grey_png(d, "r.png", 64, 48),
            exit: 1,
        },
        Row {
            input: "-o the left image",
            args: &[
                "disparity",
                "l.png",
                "r.png",
                "--max-disp",
                "8",
                "-o",
                "l.png",
            ],
            setup: pair,
            exit: 1,
        },
        // stereo, evaluate
        Row {
            input: "a frame the capture does not have",
            args: &["stereo", "cap", "--frame", "000009", "-o", "c.ply"],
            setup: cesium,
            exit: 1,
        },
        Row {
            input: "a result file that is not one",
            args: &["evaluate", "cap", "result.json"],
            setup: |d| {
                cesium(d);
                write(d, "result.json", "{ \"frames\": [] }");
            },
            exit: 1,
        },
        // calib convert
        Row {
            input: "a Qualisys calibration with a decimal comma",
            args: &["calib", "convert", "Calib.qca.txt", "-o", "cap"],
            setup: |d| {
                demo_calib(d, "Calib.qca.txt");
                edit(&d.join("Calib.qca.txt"), "107599.671875", "107599,671875");
            },
            exit: 1,
        },
        Row {
            input: "a Qualisys camera without its `<intrinsic>`",
            args: &["calib", "convert", "Calib.qca.txt", "-o", "cap"],
            setup: |d| {
                demo_calib(d, "Calib.qca.txt");
                remove_line(&d.join("Calib.qca.txt"), "<intrinsic ");
            },
            exit: 1,
        },
        Row {
            input: "a Pose2Sim calibration with a 2×3 `matrix`",
            args: &["calib", "convert", "Calib_scene.toml", "-o", "cap"],
            setup: |d| {
                demo_calib(d, "Calib_scene.toml");
                edit(&d.join("Calib_scene.toml"), ", [ 0.0, 0.0, 1.0]]", "]");
            },
            exit: 1,
        },
        Row {
            input: "a Pose2Sim fisheye camera",
            args: &["calib", "convert", "Calib_scene.toml", "-o", "cap"],
            setup: |d| {
                demo_calib(d, "Calib_scene.toml");
                edit(
                    &d.join("Calib_scene.toml"),
                    "fisheye = false",
                    "fisheye = true",
                );
            },
            exit: 1,
        },
        Row {
            input: "a calibration of a format softcap does not read",
            args: &["calib", "convert", "calib.json", "-o", "cap"],
            setup: |d| write(d, "calib.json", "{}"),
            exit: 1,
        },
        Row {
            input: "-o the calibration file itself",
            args: &["calib", "convert", "Calib.qca.txt", "-o", "Calib.qca.txt"],
            setup: |d| demo_calib(d, "Calib.qca.txt"),
            exit: 1,
        },
        Row {
            input: "-o a folder that already holds a calibration",
            args: &["calib", "convert", "Calib.qca.txt", "-o", "cap"],
            setup: |d| {
                cesium(d);
                demo_calib(d, "Calib.qca.txt");
            },
            exit: 1,
        },
        // Pose2Sim's demo: keypoints, videos, calibration
        Row {
            input: "an OpenPose file whose people have 24 keypoints (BODY_25B has 25)",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                pose2sim(d);
                std::fs::write(
                    d.join("cap/capture.json"),
                    r#"{"keypoints": {"layout": "body_25b"}}"#,
                )
                .unwrap();
                edit_keypoints(d, "cam03", 50, |t| {
                    let at = t.find("\"pose_keypoints_2d\":[").unwrap() + 21;
                    let comma = at + t[at..].find(',').unwrap();
                    let c2 = comma + 1 + t[comma + 1..].find(',').unwrap();
                    let c3 = c2 + 1 + t[c2 + 1..].find(',').unwrap();
                    format!("{}{}", &t[..at], &t[c3 + 1..])
                });
            },
            exit: 1,
        },
        Row {
            input: "an OpenPose file with a NaN confidence",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                pose2sim(d);
                edit_keypoints(d, "cam02", 0, |t| {
                    let at = t.find("\"pose_keypoints_2d\":[").unwrap() + 21;
                    let comma = at + t[at..].find(',').unwrap();
                    let c2 = comma + 1 + t[comma + 1..].find(',').unwrap();
                    let c3 = c2 + 1 + t[c2 + 1..].find(',').unwrap();
                    format!("{}NaN{}", &t[..c2 + 1], &t[c3..])
                });
            },
            exit: 1,
        },
        Row {
            input: "a keypoint map naming a joint the model does not have",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                pose2sim(d);
                write(
                    d,
                    "cap/capture.json",
                    r#"{"keypoints": {"layout": "mine", "map": "map.toml"}}"#,
                );
                write(
                    d,
                    "cap/map.toml",
                    "[mine]\nmodel = \"human\"\nkeypoints = [\"Nose\", \"LEye\", \"REye\", \"LEar\", \"REar\", \"LShoulder\", \"RShoulder\", \"LElbow\", \"RElbow\", \"LWrist\", \"RWrist\", \"LHip\", \"RHip\", \"LKnee\", \"RKnee\", \"LAnkle\", \"RAnkle\", \"Neck\", \"Head\", \"LBigToe\", \"LSmallToe\", \"LHeel\", \"RBigToe\", \"RSmallToe\", \"RHeel\"]\njoints = { LElbow = \"l_elbow\" }\n",
                );
            },
            exit: 1,
        },
        Row {
            input: "a text file named like a video",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                pose2sim_videos(d, None);
                write(d, "cap/videos/cam02.mp4", "not a video\n");
            },
            exit: 1,
        },
        Row {
            input: "a video with fewer frames than the others",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| pose2sim_videos(d, Some(("cam03", 1))),
            exit: 1,
        },
        Row {
            input: "a .qca.txt without a camera whose video the capture has",
            args: &["capture", "cap", "-o", "out"],
            setup: |d| {
                pose2sim_videos(d, None);
                let path = d.join("cap/calibration/Calib.qca.txt");
                let text = std::fs::read_to_string(&path).unwrap();
                let start = text.find("<camera active=\"1\" avg-residual=\"0.").unwrap();
                let at = text.find("serial=\"cam04\"").unwrap();
                let start = text[..at].rfind("<camera ").unwrap_or(start);
                let end = at + text[at..].find("</camera>").unwrap() + "</camera>".len();
                std::fs::write(&path, format!("{}{}", &text[..start], &text[end..])).unwrap();
            },
            exit: 1,
        },
        // shape spaces
        Row {
            input: "a shape coefficient without bounds",
            args: &["model", "check", "shape_no_bounds.toml"],
            setup: |d| bad_model(d, "shape_no_bounds.toml"),
            exit: 1,
        },
        Row {
            input: "a shape coefficient softcap does not know",
            args: &["model", "check", "shape_unknown_coefficient.toml"],
            setup: |d| bad_model(d, "shape_unknown_coefficient.toml"),
            exit: 1,
        },
        Row {
            input: "shape bounds that leave out 1 (the file's own size)",
            args: &["model", "check", "shape_bad_bounds.toml"],
            setup: |d| bad_model(d, "shape_bad_bounds.toml"),
            exit: 1,
        },
        Row {
            input: "a profile on a segment whose metaballs lie at one place along the bone",
            args: &["model", "check", "shape_flat_profile.toml"],
            setup: |d| bad_model(d, "shape_flat_profile.toml"),
            exit: 1,
        },
        Row {
            input: "a tie between unlike segments (a leg and an arm in one shape group)",
            args: &["model", "check", "shape_unlike_tie.toml"],
            setup: |d| bad_model(d, "shape_unlike_tie.toml"),
            exit: 1,
        },
        Row {
            input: "a [shape.<group>] table for a group no joint has",
            args: &["model", "check", "shape_unknown_group.toml"],
            setup: |d| bad_model(d, "shape_unknown_group.toml"),
            exit: 1,
        },
        Row {
            input: "--mass 0 for a capture",
            args: &["capture", "cap", "--mass", "0", "-o", "out"],
            setup: cesium,
            exit: 1,
        },
        // body measurements
        Row {
            input: "a measurement level on a segment the model does not have",
            args: &["model", "measure", "m.toml"],
            setup: |d| model_with_level(d, "segment = \"abdomen\"\nat = 0.4\n"),
            exit: 1,
        },
        Row {
            input: "a measurement level at 1.5 of its segment's bone",
            args: &["model", "measure", "m.toml"],
            setup: |d| model_with_level(d, "segment = \"root\"\nat = 1.5\n"),
            exit: 1,
        },
        Row {
            input: "--mass -3 (a negative body mass)",
            args: &["model", "measure", "human", "--mass", "-3"],
            setup: |_| {},
            exit: 1,
        },
        Row {
            input: "--shape naming a pose file of another model",
            args: &["model", "measure", "human", "--shape", "quad.json"],
            setup: |d| {
                write(
                    d,
                    "quad.json",
                    r#"{"model": "quadruped", "translation_m": [0, 1, 0]}"#,
                )
            },
            exit: 1,
        },
    ]
}

/// A one-metaball model with a `[[measure]]` level `waist` whose other keys are `keys`.
fn model_with_level(dir: &Path, keys: &str) {
    write(
        dir,
        "m.toml",
        &format!(
            "{MODEL_HEAD}primitives = [ {{ centre = [0.0, 0.1, 0.0], radii = [0.1, 0.1, 0.1] }} ]\n\n[[measure]]\nname = \"waist\"\n{keys}"
        ),
    );
}

/// A message as one table cell.
fn cell(text: &str) -> String {
    text.trim()
        .replace('|', "\\|")
        .lines()
        .map(str::trim_end)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("<br>")
}

const BEGIN: &str = "<!-- table: written by tests/bad_inputs.rs -->";
const END: &str = "<!-- end of table -->";

#[test]
fn every_bad_input_is_refused_with_its_documented_message() {
    let root = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("bad_inputs");
    let _ = std::fs::remove_dir_all(&root);
    let rows = rows();
    assert!(rows.len() >= 40, "{} rows", rows.len());
    let mut table =
        String::from("| # | command | input | message | exit |\n|---|---|---|---|---|\n");
    let mut failures = Vec::new();
    for (i, row) in rows.iter().enumerate() {
        let dir = root.join(format!("{:02}", i + 1));
        std::fs::create_dir_all(&dir).unwrap();
        (row.setup)(&dir);
        let out = Command::new(env!("CARGO_BIN_EXE_softcap"))
            .args(row.args)
            .current_dir(&dir)
            // Videos decoded by a row stay in its folder.
            .env("SOFTCAP_CACHE", dir.join(".cache"))
            .env("RUST_BACKTRACE", "0")
            .env_remove("RUST_LIB_BACKTRACE")
            .output()
            .expect("run softcap");
        let stderr = String::from_utf8_lossy(&out.stderr);
        let code = out.status.code().unwrap_or(-1);
        if stderr.contains("panicked") || code != row.exit || stderr.trim().is_empty() {
            failures.push(format!(
                "row {} ({}): exit {code}, expected {}:\n{stderr}",
                i + 1,
                row.input,
                row.exit
            ));
        }
        table.push_str(&format!(
            "| {} | `softcap {}` | {} | {} | {code} |\n",
            i + 1,
            row.args.join(" "),
            row.input,
            cell(&stderr)
        ));
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));

    let doc_path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("docs/bad-inputs.md");
    let doc = std::fs::read_to_string(&doc_path).expect("docs/bad-inputs.md");
    let (Some(begin), Some(end)) = (doc.find(BEGIN), doc.find(END)) else {
        panic!("docs/bad-inputs.md lacks the table markers");
    };
    let documented = doc[begin + BEGIN.len()..end].trim();
    if std::env::var_os("SOFTCAP_BLESS").is_some() {
        let new = format!(
            "{}{BEGIN}\n{}\n{}",
            &doc[..begin],
            table.trim(),
            &doc[end..]
        );
        std::fs::write(&doc_path, new).unwrap();
        return;
    }
    let (want, got): (Vec<&str>, Vec<&str>) =
        (documented.lines().collect(), table.trim().lines().collect());
    let differ: Vec<String> = want
        .iter()
        .zip(&got)
        .filter(|(a, b)| a != b)
        .map(|(a, b)| format!("documented: {a}\n       now: {b}"))
        .collect();
    assert!(
        differ.is_empty() && want.len() == got.len(),
        "docs/bad-inputs.md differs from what softcap prints ({} rows documented, {} now); rerun with SOFTCAP_BLESS=1 if the change is meant:\n{}",
        want.len().saturating_sub(2),
        got.len().saturating_sub(2),
        differ.join("\n")
    );
}
