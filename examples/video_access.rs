//! What reaching a video's frames costs, three ways (`softcap::video`, BENCHMARKS.md):
//! seeking to each frame with `ffmpeg -ss`, decoding in order through a pipe, and
//! extracting once to PNG files then reading them back; also FFmpeg's own PNG writer.
//!
//! ```sh
//! cargo run --release --example video_access -- VIDEO [VIDEO …]
//! ```

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};
use softcap::video;

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Decodes `video` with ffmpeg to raw RGB, after `before` (e.g. a seek), `frames`
/// frames at most; returns the bytes (`expected` of them: allocated up front).
fn ffmpeg_raw(video: &Path, before: &[String], frames: Option<usize>, expected: usize) -> Vec<u8> {
    let mut cmd = Command::new("ffmpeg");
    cmd.args(["-nostdin", "-v", "error"])
        .args(before)
        .arg("-i")
        .arg(video);
    cmd.args(["-map", "0:V:0", "-fps_mode", "passthrough"]);
    if let Some(n) = frames {
        cmd.args(["-frames:v", &n.to_string()]);
    }
    let mut child = cmd
        .args(["-pix_fmt", "rgb24", "-f", "rawvideo", "-"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("ffmpeg runs");
    let mut out = Vec::with_capacity(expected);
    child.stdout.take().unwrap().read_to_end(&mut out).unwrap();
    assert!(child.wait().unwrap().success());
    out
}

fn folder_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum()
}

fn main() {
    let videos: Vec<PathBuf> = std::env::args().skip(1).map(PathBuf::from).collect();
    if videos.is_empty() {
        eprintln!("usage: video_access VIDEO [VIDEO …]");
        std::process::exit(2);
    }
    let scratch = std::env::temp_dir().join(format!("softcap-video-access-{}", std::process::id()));
    for path in &videos {
        let name = path.file_stem().unwrap().to_string_lossy().into_owned();
        println!("## {}", path.display());

        let t = Instant::now();
        let info = video::probe(path).expect("probe");
        let probe_ms = ms(t);
        let n = info.frames;
        let (w, h) = (info.width as usize, info.height as usize);
        println!(
            "probe (counting frames): {probe_ms:.0} ms: {} × {}, {n} frames, {}, {:?} fps",
            info.width, info.height, info.codec, info.fps
        );

        let t = Instant::now();
        let raw = ffmpeg_raw(path, &[], None, n * w * h * 3);
        let pipe_ms = ms(t);
        assert_eq!(raw.len(), n * w * h * 3);
        println!(
            "sequential pipe, all frames: {pipe_ms:.0} ms, {:.1} ms per frame",
            pipe_ms / n as f64
        );

        let dir = scratch.join(&name);
        let _ = std::fs::remove_dir_all(&dir);
        let t = Instant::now();
        let frames = video::extract(path, &dir, &mut |_, _| {}).expect("extract");
        let extract_ms = ms(t);
        let bytes = folder_bytes(&dir);
        println!(
            "extract (probe + decode + PNG): {extract_ms:.0} ms, {:.1} ms per frame, {:.2} MB per frame",
            extract_ms / n as f64,
            bytes as f64 / n as f64 / 1e6
        );
        let t = Instant::now();
        let again = video::extract(path, &dir, &mut |_, _| {}).expect("extract again");
        assert!(again.reused());
        println!("extract again (reused): {:.2} ms", ms(t));

        // Read-back, in order and in a scattered order; each equal to the pipe's frame.
        let mut in_order = Vec::new();
        for i in 0..n {
            let t = Instant::now();
            let img = frames.load(i).unwrap();
            in_order.push(ms(t));
            assert_eq!(img.as_raw()[..], raw[i * w * h * 3..(i + 1) * w * h * 3]);
        }
        let mut scattered = Vec::new();
        for k in 0..n {
            let i = (k * 37 + 11) % n;
            let t = Instant::now();
            std::hint::black_box(frames.load(i).unwrap());
            scattered.push(ms(t));
        }
        println!(
            "PNG read-back: {:.1} ms per frame in order, {:.1} ms scattered (medians)",
            median(in_order),
            median(scattered)
        );

        // The PNG filters with fast compression, on the middle frame: write, size, read.
        let middle = frames.load(n / 2).unwrap();
        let mut row = Vec::new();
        for (label, filter) in [
            ("Up", FilterType::Up),
            ("Sub", FilterType::Sub),
            ("Paeth", FilterType::Paeth),
            ("Adaptive", FilterType::Adaptive),
        ] {
            let (mut write, mut read) = (Vec::new(), Vec::new());
            let mut buf = Vec::new();
            for _ in 0..5 {
                buf.clear();
                let t = Instant::now();
                PngEncoder::new_with_quality(&mut buf, CompressionType::Fast, filter)
                    .write_image(
                        middle.as_raw(),
                        middle.width(),
                        middle.height(),
                        ExtendedColorType::Rgb8,
                    )
                    .unwrap();
                write.push(ms(t));
                let t = Instant::now();
                std::hint::black_box(image::load_from_memory(&buf).unwrap());
                read.push(ms(t));
            }
            row.push(format!(
                "{label} {:.1} ms write, {:.2} MB, {:.1} ms read",
                median(write),
                buf.len() as f64 / 1e6,
                median(read)
            ));
        }
        println!(
            "PNG filters (fast compression, frame {}): {}",
            n / 2,
            row.join("; ")
        );

        // Seeking to single frames: one ffmpeg process per frame.
        let fps = info.fps.unwrap_or(30.0);
        let mut row = Vec::new();
        for i in [0, n / 4, n / 2, 3 * n / 4, n - 1] {
            let start = if i == 0 { 0.0 } else { (i as f64 - 0.5) / fps };
            let t = Instant::now();
            let one = ffmpeg_raw(
                path,
                &["-ss".into(), format!("{start:.6}")],
                Some(1),
                w * h * 3,
            );
            let took = ms(t);
            let exact = one[..] == raw[i * w * h * 3..(i + 1) * w * h * 3];
            row.push(format!(
                "frame {i}: {took:.0} ms{}",
                if exact { "" } else { " (WRONG FRAME)" }
            ));
        }
        println!("seek per frame (-ss): {}", row.join(", "));

        // FFmpeg writing the PNG files itself.
        let own = scratch.join(format!("{name}-ffmpeg"));
        let _ = std::fs::remove_dir_all(&own);
        std::fs::create_dir_all(&own).unwrap();
        let t = Instant::now();
        let status = Command::new("ffmpeg")
            .args(["-nostdin", "-v", "error", "-i"])
            .arg(path)
            .args([
                "-map",
                "0:V:0",
                "-fps_mode",
                "passthrough",
                "-pix_fmt",
                "rgb24",
            ])
            .args([
                "-c:v",
                "png",
                "-compression_level",
                "1",
                "-start_number",
                "0",
            ])
            .arg(own.join("%06d.png"))
            .status()
            .unwrap();
        assert!(status.success());
        let own_ms = ms(t);
        let mut reads = Vec::new();
        for i in 0..n.min(20) {
            let t = Instant::now();
            std::hint::black_box(image::open(own.join(format!("{i:06}.png"))).unwrap());
            reads.push(ms(t));
        }
        println!(
            "ffmpeg's PNG writer (-compression_level 1): {own_ms:.0} ms, {:.1} ms per frame, {:.2} MB per frame, read-back {:.1} ms",
            own_ms / n as f64,
            folder_bytes(&own) as f64 / n as f64 / 1e6,
            median(reads)
        );
        let _ = std::fs::remove_dir_all(&own);
        let _ = std::fs::remove_dir_all(&dir);
        println!();
    }
    let _ = std::fs::remove_dir_all(&scratch);
}
