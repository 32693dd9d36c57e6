//! A real capture: Pose2Sim's four-camera demo (a person balancing on a force
//! platform, Qualisys calibration, OpenPose BODY_25B keypoints, Pose2Sim's own
//! triangulated keypoints), read as it ships, and a few of its frames fitted from the
//! keypoints.

mod common;

use std::path::Path;

use common::shared;
use softcap::capture::Capture;
use softcap::model::Model;
use softcap::pipeline::detections::Detections;
use softcap::pipeline::reference::{Axes, Reference, compare, read_trc};
use softcap::pipeline::{CaptureOptions, SilhouetteSource, reconstruct};

const DEMO: &str = "multiview/pose2sim_demo_singleperson";
const TRC: &str = "pose3d_trc/S00_P00_T01_BalancingTrial_0-100.trc";

fn has_ffmpeg() -> bool {
    let found = std::process::Command::new("ffprobe")
        .arg("-version")
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        found || std::env::var_os("CI").is_none(),
        "ffmpeg is not installed: install it (apt-get install ffmpeg), the README's setup does"
    );
    if !found {
        eprintln!("skipped: ffmpeg is not installed");
    }
    found
}

/// The folder as Pose2Sim ships it: the Qualisys calibration wins over the TOMLs, the
/// videos are the images (two of them 8 pixels narrower than the calibration), and the
/// keypoint folder is found and matched to the cameras by name.
#[test]
fn the_shipped_folder_opens_as_it_is() {
    if !has_ffmpeg() {
        return;
    }
    let root = shared(DEMO);
    let capture = Capture::open(&root).unwrap();
    assert_eq!(
        capture.calibration().names(),
        ["cam01", "cam02", "cam03", "cam04"]
    );
    assert!(capture.calibration_files().0.ends_with("Calib.qca.txt"));
    assert_eq!(capture.frames().len(), 100);
    assert_eq!(capture.fps(), Some(60.0));
    assert_eq!(
        capture.image_sizes("000000").unwrap(),
        [(1080, 1920), (1080, 1920), (1088, 1920), (1088, 1920)]
    );
    let keypoints = capture.keypoints().expect("the keypoint folder is found");
    assert!(keypoints.folder.ends_with("pose2d_openpose_body25b"));
    assert!(keypoints.views.iter().all(|v| {
        v.as_ref()
            .is_some_and(|v| v.files.iter().all(Option::is_some))
    }));
    let scope = softcap::preflight::CheckScope {
        frames: Some(2),
        masks: false,
    };
    let warnings = softcap::preflight::check_capture(&capture, scope).unwrap();
    assert_eq!(warnings.len(), 2, "{warnings:?}");
    assert!(warnings[0].contains("1080×1920") && warnings[0].contains("1088×1920"));
}

/// Frames 0 and 50 of every view as a capture of images, stating its layout.
fn two_frames(dir: &Path) -> std::path::PathBuf {
    let cap = dir.join("cap");
    common::pose2sim_two_frames(&cap);
    std::fs::write(
        cap.join("capture.json"),
        r#"{"fps": 60, "keypoints": {"layout": "body_25b"}}"#,
    )
    .unwrap();
    cap
}

/// Frames 0 and 50 as a capture of images: the body is found from the keypoints in
/// both, and cam01's bystander is not taken for the subject.
#[test]
fn the_subject_is_found_among_the_people() {
    let tmp = std::env::temp_dir().join(format!("softcap-pose2sim-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let cap = two_frames(&tmp);
    let capture = Capture::open(&cap).unwrap();
    let model = Model::human();
    let detections = Detections::from_capture(&capture, &model, Default::default(), &mut |_| {})
        .unwrap()
        .unwrap();
    let markers = read_trc(&shared(DEMO).join(TRC)).unwrap();
    let axes: Axes = "Z,X,Y".parse().unwrap();
    let neck = markers.names.iter().position(|n| n == "Neck").unwrap();
    for (f, frame) in [(0, 0), (1, 50)] {
        // cam01 and cam02 see two people.
        assert_eq!(detections.people(f), [2, 2, 1, 1], "frame {frame}");
        // The subject's neck in every view is near where Pose2Sim's triangulated neck
        // projects (within 5 % of the image height; the bystander is metres away).
        let at = axes.world(markers.rows[frame][neck].as_ref().unwrap(), markers.scale);
        for v in 0..4 {
            let seen = detections
                .subject(f, v)
                .unwrap_or_else(|| panic!("frame {frame} view {v}: no subject"))[17]
                .unwrap();
            let q = capture.calibration().camera_at(v).project(&at).unwrap();
            let d = (q - seen.pixel).norm();
            assert!(d < 96.0, "frame {frame} view {v}: {d:.1} px");
        }
    }
    let mut options = CaptureOptions::default();
    options.evidence.silhouettes = SilhouetteSource::None;
    options.threads = Some(2);
    // Frames 0 and 50 are not neighbours: no smoothness prior between them.
    options.global = None;
    let result = reconstruct(&capture, &model, &options, &mut |_| {}).unwrap();
    assert_eq!(result.frames.len(), 2);
    assert!(result.frames.iter().all(|f| f.trusted()));
    let _ = std::fs::remove_dir_all(&tmp);
}

/// The first frames of the videos, from the keypoints alone: the body is where
/// Pose2Sim's triangulation of the same keypoints puts it, within a few centimetres,
/// and reprojects about as close to the detections as it.
#[test]
fn keypoints_alone_agree_with_pose2sims_triangulation() {
    if !has_ffmpeg() {
        return;
    }
    let root = shared(DEMO);
    let capture = Capture::open(&root).unwrap();
    let model = Model::human();
    let mut options = CaptureOptions::default();
    options.evidence.silhouettes = SilhouetteSource::None;
    options.max_frames = Some(5);
    options.threads = Some(2);
    let result = reconstruct(&capture, &model, &options, &mut |_| {}).unwrap();
    assert!(
        result.frames.iter().all(|f| f.trusted()),
        "{:?}",
        result.frames.iter().map(|f| &f.flags).collect::<Vec<_>>()
    );
    let reference = Reference::read(&root.join(TRC), "Z,X,Y".parse().unwrap()).unwrap();
    let maps = softcap::pipeline::evaluate::parse_joint_maps(
        softcap::pipeline::evaluate::JOINT_MAPS_TOML,
        Path::new("models/joint_maps.toml"),
    )
    .unwrap();
    let frames: Vec<_> = result
        .frames
        .iter()
        .map(|f| (f.name.clone(), f.pose.clone()))
        .collect();
    let detections = Detections::from_capture(&capture, &model, Default::default(), &mut |_| {})
        .unwrap()
        .unwrap();
    let a = compare(
        &reference,
        &model,
        &frames,
        &result.shape,
        &maps,
        Some(&detections),
    )
    .unwrap();
    assert_eq!((a.frames, a.joints.len()), (5, 13));
    assert!(a.mean_mm < 45.0, "mean {:.1} mm", a.mean_mm);
    let (model_px, _) = a.model_px.unwrap();
    let (reference_px, _) = a.reference_px.unwrap();
    assert!(
        model_px < 1.3 * reference_px,
        "{model_px:.1} px against the reference's {reference_px:.1} px"
    );
}
