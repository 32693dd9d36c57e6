//! Video input (`softcap::video`): frame-accurate extraction of the sample videos (H.264
//! and VP9), generated clips in several codecs and pixel formats, bad inputs, and the
//! frame cache. Needs `ffmpeg` and `ffprobe` on the PATH: without them the tests are
//! skipped with a note, or fail when `CI` is set.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use image::RgbImage;
use softcap::video::{self, DONE_FILE, ExtractedVideo, VideoError};

const DEMO: &str = "multiview/pose2sim_demo_singleperson";

/// Whether `ffmpeg` and `ffprobe` run; fails under CI when they do not.
fn have_ffmpeg() -> bool {
    let runs = |tool: &str| {
        Command::new(tool)
            .arg("-version")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if runs("ffmpeg") && runs("ffprobe") {
        return true;
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "ffmpeg and ffprobe are not on the PATH, and tests/video.rs needs them: install them \
         (apt-get install ffmpeg on Debian/Ubuntu, brew install ffmpeg on macOS)"
    );
    eprintln!("skipped: ffmpeg or ffprobe is not on the PATH (apt-get install ffmpeg)");
    false
}

/// An empty folder of this test's own.
fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("video")
        .join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn sample(cam: &str) -> PathBuf {
    common::shared(&format!("{DEMO}/videos/{cam}.mp4"))
}

fn reference(cam: &str, frame: usize) -> RgbImage {
    let path = common::shared(&format!("{DEMO}/frames/{cam}_frame{frame:04}.png"));
    image::open(path).unwrap().into_rgb8()
}

fn max_difference(a: &RgbImage, b: &RgbImage) -> u8 {
    assert_eq!(a.dimensions(), b.dimensions());
    a.as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(x, y)| x.abs_diff(*y))
        .max()
        .unwrap()
}

fn mean(image: &RgbImage) -> f64 {
    image.as_raw().iter().map(|&v| f64::from(v)).sum::<f64>() / image.as_raw().len() as f64
}

/// Makes a 64 × 48 clip of `frames` flat grey frames whose luma is 16 + 16 n in frame n
/// (RGB 18.6 n once decoded), encoded with `codec` (ffmpeg arguments) into `path`.
fn generate(path: &Path, frames: usize, codec: &[&str]) {
    let source = format!(
        "color=c=black:s=64x48:r=12,trim=end_frame={frames},\
         geq=lum='16+16*N':cb=128:cr=128"
    );
    let out = Command::new("ffmpeg")
        .args([
            "-nostdin", "-v", "error", "-y", "-f", "lavfi", "-i", &source,
        ])
        .args(codec)
        .arg(path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "generating {}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The brightness of every frame follows its index: frame n is decoded n-th.
fn check_order(video: &ExtractedVideo, frames: usize) {
    assert_eq!(video.frame_count(), frames);
    assert_eq!(video.frame_size(), (64, 48));
    for n in 0..frames {
        let frame = video.load(n).unwrap();
        assert_eq!(frame.dimensions(), (64, 48));
        let expected = 16.0 * n as f64 * 255.0 / 219.0;
        let got = mean(&frame);
        assert!(
            (got - expected).abs() < 4.0,
            "{}: frame {n} has mean {got:.1}, expected {expected:.1}",
            video.dir().display()
        );
    }
}

/// cam03 and cam04 (cam01 and cam02 are probed by the extraction below).
#[test]
fn sample_videos_are_probed_exactly() {
    if !have_ffmpeg() {
        return;
    }
    for (cam, codec, width) in [("cam03", "h264", 1088), ("cam04", "h264", 1088)] {
        let info = video::probe(&sample(cam)).unwrap();
        assert_eq!(info.frames, 100, "{cam}");
        assert_eq!((info.width, info.height), (width, 1920), "{cam}");
        assert_eq!(info.codec, codec, "{cam}");
        assert_eq!(info.fps, Some(60.0), "{cam}");
    }
}

/// Frames 0 and 50 of an H.264 and a VP9 video equal FFmpeg's own lossless
/// `select=eq(n\,N)` decoding of them.
#[test]
fn sample_frames_are_reproduced_exactly() {
    if !have_ffmpeg() {
        return;
    }
    let dir = scratch("samples");
    for (cam, codec) in [("cam01", "h264"), ("cam02", "vp9")] {
        let video = video::extract(&sample(cam), &dir.join(cam), &mut |_, _| {}).unwrap();
        assert_eq!(video.frame_count(), 100, "{cam}");
        assert_eq!(video.frame_size(), (1080, 1920), "{cam}");
        assert_eq!(video.info().codec, codec, "{cam}");
        assert_eq!(video.info().fps, Some(60.0), "{cam}");
        assert!(!video.reused());
        for n in [0, 50] {
            let got = video.load(n).unwrap();
            let diff = max_difference(&got, &reference(cam, n));
            assert!(
                diff <= 1,
                "{cam} frame {n}: differs by up to {diff} grey levels"
            );
        }
        // The neighbours differ: the frame is the one asked for, not one beside it.
        assert!(max_difference(&video.load(51).unwrap(), &reference(cam, 50)) > 1);
        assert!(matches!(
            video.load(100),
            Err(VideoError::NoSuchFrame { frames: 100, .. })
        ));
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Generated clips: H.264 with B-frames (decoding order differs from display order),
/// VP9, full-range JPEG (`yuvj420p`) and 10-bit FFV1, each frame in its place.
#[test]
fn generated_clips_keep_count_size_and_order() {
    if !have_ffmpeg() {
        return;
    }
    let dir = scratch("generated");
    let clips: [(&str, &[&str]); 4] = [
        (
            "h264.mp4",
            &[
                "-c:v", "libx264", "-pix_fmt", "yuv420p", "-g", "5", "-bf", "2",
            ],
        ),
        (
            "vp9.mp4",
            &[
                "-c:v",
                "libvpx-vp9",
                "-deadline",
                "realtime",
                "-cpu-used",
                "8",
            ],
        ),
        (
            "mjpeg.avi",
            &["-c:v", "mjpeg", "-pix_fmt", "yuvj420p", "-q:v", "2"],
        ),
        ("ffv1.mkv", &["-c:v", "ffv1", "-pix_fmt", "yuv420p10le"]),
    ];
    for (name, codec) in clips {
        let path = dir.join(name);
        generate(&path, 12, codec);
        let info = video::probe(&path).unwrap();
        assert_eq!(
            (info.frames, info.width, info.height),
            (12, 64, 48),
            "{name}"
        );
        let video =
            video::extract(&path, &dir.join(format!("{name}.frames")), &mut |_, _| {}).unwrap();
        check_order(&video, 12);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Asserts that `result` failed naming `file`, and that nothing that looks like frames
/// was left in `frames` or beside it.
fn assert_refused(
    result: Result<ExtractedVideo, VideoError>,
    file: &Path,
    frames: &Path,
) -> String {
    let e = result.unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains(&file.display().to_string()),
        "the message does not name {}: {text}",
        file.display()
    );
    assert!(!frames.exists(), "{text}: {} was made", frames.display());
    let parent = frames.parent().unwrap();
    for entry in std::fs::read_dir(parent).unwrap() {
        let name = entry.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!name.contains(".partial"), "{name} left behind");
    }
    text
}

#[test]
fn bad_inputs_are_refused_naming_the_file() {
    let dir = scratch("bad");
    let frames = dir.join("frames");

    // A missing file: refused before FFmpeg is needed.
    let missing = dir.join("missing.mp4");
    let text = assert_refused(
        video::extract(&missing, &frames, &mut |_, _| {}),
        &missing,
        &frames,
    );
    assert!(text.ends_with("no such file"), "{text}");
    if !have_ffmpeg() {
        return;
    }

    // Text named .mp4.
    let text_file = dir.join("notes.mp4");
    std::fs::write(&text_file, "a text file, not a video\n").unwrap();
    let text = assert_refused(
        video::extract(&text_file, &frames, &mut |_, _| {}),
        &text_file,
        &frames,
    );
    assert!(text.contains("not a playable video"), "{text}");
    assert!(text.contains("Invalid data"), "{text}");

    // The first 20 KB of a sample: cam01 keeps its index at the end (nothing playable),
    // cam02 at the start (an index, no frame that decodes).
    let bytes = std::fs::read(sample("cam01")).unwrap();
    let cut = dir.join("cut01.mp4");
    std::fs::write(&cut, &bytes[..20_000]).unwrap();
    let text = assert_refused(video::extract(&cut, &frames, &mut |_, _| {}), &cut, &frames);
    assert!(text.contains("moov atom not found"), "{text}");
    let bytes = std::fs::read(sample("cam02")).unwrap();
    let cut = dir.join("cut02.mp4");
    std::fs::write(&cut, &bytes[..20_000]).unwrap();
    let text = assert_refused(video::extract(&cut, &frames, &mut |_, _| {}), &cut, &frames);
    assert!(text.contains("no frame of the video decodes"), "{text}");
    assert!(text.contains("cut short"), "{text}");

    // Cut after 60 of its 100 frames: the frames that remain would play, but the file
    // states 100 and its end is missing.
    let cut = dir.join("half02.mp4");
    std::fs::write(&cut, &bytes[..300_000]).unwrap();
    let e = video::extract(&cut, &frames, &mut |_, _| {});
    assert!(
        matches!(
            e,
            Err(VideoError::Damaged {
                decoded: 60,
                declared: 100,
                ..
            })
        ),
        "{e:?}"
    );
    assert_refused(e, &cut, &frames);

    // Sound only.
    let audio = dir.join("sound.wav");
    let out = Command::new("ffmpeg")
        .args(["-nostdin", "-v", "error", "-f", "lavfi", "-i", "sine=d=0.2"])
        .arg(&audio)
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = assert_refused(
        video::extract(&audio, &frames, &mut |_, _| {}),
        &audio,
        &frames,
    );
    assert!(text.contains("no video stream"), "{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_folder_of_other_files_is_never_replaced() {
    if !have_ffmpeg() {
        return;
    }
    let dir = scratch("foreign");
    let clip = dir.join("clip.mp4");
    generate(&clip, 3, &["-c:v", "libx264"]);
    let frames = dir.join("frames");
    std::fs::create_dir(&frames).unwrap();
    std::fs::write(frames.join("notes.txt"), "keep me").unwrap();
    let e = video::extract(&clip, &frames, &mut |_, _| {}).unwrap_err();
    assert!(matches!(e, VideoError::NotACache { .. }), "{e}");
    assert!(e.to_string().contains("notes.txt"), "{e}");
    assert_eq!(
        std::fs::read_to_string(frames.join("notes.txt")).unwrap(),
        "keep me"
    );
    // A file in the folder's place.
    let file = dir.join("file");
    std::fs::write(&file, "x").unwrap();
    let e = video::extract(&clip, &file, &mut |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("it is a file"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Threads that open the same video at once (tests of one binary, a library user's
/// workers) decode it once between them, and every one gets complete frames.
#[test]
fn simultaneous_extractions_share_one_folder() {
    if !have_ffmpeg() {
        return;
    }
    let dir = scratch("simultaneous");
    let clip = dir.join("clip.mp4");
    generate(&clip, 10, &["-c:v", "libx264"]);
    let frames = dir.join("cache").join("clip");
    let results: Vec<_> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..4)
            .map(|_| s.spawn(|| video::extract(&clip, &frames, &mut |_, _| {})))
            .collect();
        workers.into_iter().map(|w| w.join().unwrap()).collect()
    });
    let mut decoded = 0;
    for result in results {
        let video = result.unwrap();
        decoded += usize::from(!video.reused());
        check_order(&video, 10);
    }
    assert_eq!(decoded, 1, "the video was decoded {decoded} times");
    let left: Vec<_> = std::fs::read_dir(dir.join("cache"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(left, ["clip"], "temporary folders left behind");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_cache_is_reused_and_redone_when_stale() {
    if !have_ffmpeg() {
        return;
    }
    let dir = scratch("cache");
    let clip = dir.join("clip.mp4");
    generate(&clip, 12, &["-c:v", "libx264"]);
    let frames = dir.join("cache").join("clip");
    let mut calls = Vec::new();
    let first =
        video::extract(&clip, &frames, &mut |done, total| calls.push((done, total))).unwrap();
    assert!(!first.reused());
    assert_eq!(calls.last(), Some(&(12, 12)));
    check_order(&first, 12);
    let done = frames.join(DONE_FILE);
    let stamp = std::fs::metadata(&done).unwrap().modified().unwrap();
    let text = std::fs::read_to_string(&done).unwrap();
    assert!(text.contains("\"frames\": 12"), "{text}");

    // Again: reused, nothing rewritten, and FFmpeg not run (the progress is reported
    // complete at once).
    let mut again_calls = Vec::new();
    let again = video::extract(&clip, &frames, &mut |done, total| {
        again_calls.push((done, total))
    })
    .unwrap();
    assert!(again.reused());
    assert_eq!(again_calls, [(12, 12)]);
    assert_eq!(again.info(), first.info());
    assert_eq!(std::fs::metadata(&done).unwrap().modified().unwrap(), stamp);

    // A frame missing: extracted again. The folder of an extraction killed earlier
    // (a process that no longer runs) is removed on the way.
    std::fs::remove_file(frames.join("000007.png")).unwrap();
    let abandoned = dir.join("cache").join(".clip.partial-4000000000-0");
    std::fs::create_dir(&abandoned).unwrap();
    std::fs::write(abandoned.join("000000.png"), "cut").unwrap();
    let redone = video::extract(&clip, &frames, &mut |_, _| {}).unwrap();
    assert!(!redone.reused());
    check_order(&redone, 12);
    if Path::new("/proc/self").exists() {
        assert!(!abandoned.exists());
    }

    // The same video touched (another modification time): extracted again.
    let file = std::fs::File::options().write(true).open(&clip).unwrap();
    file.set_modified(
        std::time::SystemTime::UNIX_EPOCH + std::time::Duration::from_secs(1_000_000),
    )
    .unwrap();
    drop(file);
    let key_before = video::cache_key(&clip).unwrap();
    let touched = video::extract(&clip, &frames, &mut |_, _| {}).unwrap();
    assert!(!touched.reused());
    assert!(
        std::fs::read_to_string(&done)
            .unwrap()
            .contains("1000000000000000")
    );

    // Another video in its place (another size): its frames, not the old ones.
    generate(&clip, 6, &["-c:v", "libx264"]);
    assert_ne!(video::cache_key(&clip).unwrap(), key_before);
    let replaced = video::extract(&clip, &frames, &mut |_, _| {}).unwrap();
    assert!(!replaced.reused());
    check_order(&replaced, 6);
    assert!(!frames.join("000006.png").exists());
    assert!(
        video::extract(&clip, &frames, &mut |_, _| {})
            .unwrap()
            .reused()
    );

    // A failed extraction over a complete cache of another video leaves no cache that
    // passes for the new file's.
    std::fs::write(&clip, "no longer a video").unwrap();
    assert_refused(
        video::extract(&clip, &dir.join("other"), &mut |_, _| {}),
        &clip,
        &dir.join("other"),
    );
    assert!(video::extract(&clip, &frames, &mut |_, _| {}).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}
