//! Memory and time of a long capture: the demo scene ([`Scene::demo`], seed 1) rendered
//! at a small image size for FRAMES frames, then [`softcap::reconstruct`] on it with the
//! options `softcap capture` uses by default on a capture with masks, while a thread
//! samples the process's resident memory (`VmRSS` in `/proc/self/status`) every 0.2 s.
//! The capture is rendered by a child process (this example run with `--render`), so that
//! the figures are the reconstruction's alone; the held-out cameras are not rendered
//! (the fit never reads them).
//!
//! Printed: the resident memory after opening the capture, at the start and end of each
//! stage and its peak during it, the process's peak (`VmHWM`), each stage's time, the
//! result's accuracy against the truth (joint centres, shape coefficients, trusted
//! frames), and the evidence the frames hold (observations per frame and their bytes;
//! one frame's evidence with silhouettes from the masks and from the images).
//!
//! ```sh
//! cargo run --release --example long_run -- FRAMES [--width W --height H] [--threads N] [--dir DIR]
//! ```
//!
//! Defaults: 320 × 200 pixels, 1 thread, the capture in `target/long_run/<FRAMES>f_<W>x<H>`
//! (kept, and reused by a later run with the same frames and size).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use softcap::capture::Capture;
use softcap::field::PosedModel;
use softcap::io::result::joints_by_name;
use softcap::model::Model;
use softcap::pipeline::{CaptureEvidence, CaptureOptions, Progress, SilhouetteSource, body_size};
use softcap::skeleton::Axis;
use softcap::synthetic::scene::Scene;

const SEED: u64 = 1;

struct Args {
    frames: usize,
    width: u32,
    height: u32,
    threads: usize,
    dir: Option<PathBuf>,
    render: bool,
}

fn parse() -> anyhow::Result<Args> {
    let mut args = Args {
        frames: 0,
        width: 320,
        height: 200,
        threads: 1,
        dir: None,
        render: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut value = |name: &str| it.next().with_context(|| format!("{name} needs a value"));
        match a.as_str() {
            "--width" => args.width = value("--width")?.parse()?,
            "--height" => args.height = value("--height")?.parse()?,
            "--threads" => args.threads = value("--threads")?.parse()?,
            "--dir" => args.dir = Some(value("--dir")?.into()),
            "--render" => args.render = true,
            _ => args.frames = a.parse().with_context(|| format!("FRAMES: `{a}`"))?,
        }
    }
    anyhow::ensure!(
        args.frames >= 2,
        "usage: long_run FRAMES (at least 2) [--width W --height H] [--threads N] [--dir DIR]"
    );
    anyhow::ensure!(args.threads >= 1, "--threads: at least 1");
    Ok(args)
}

fn scene(args: &Args) -> anyhow::Result<Scene> {
    Ok(Scene::demo(args.frames, SEED)?.with_image_size(args.width, args.height)?)
}

/// `VmRSS` and `VmHWM` of this process, bytes.
fn memory() -> (u64, u64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
            .map_or(0, |kb| kb * 1024)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

fn mib(bytes: u64) -> String {
    format!("{:.1} MiB", bytes as f64 / (1024.0 * 1024.0))
}

/// Resident memory sampled every 0.2 s: the peak since the last [`Sampler::mark`].
struct Sampler {
    peak: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Sampler {
    fn start() -> Sampler {
        let peak = Arc::new(AtomicU64::new(memory().0));
        let stop = Arc::new(AtomicBool::new(false));
        let (p, s) = (peak.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                p.fetch_max(memory().0, Ordering::Relaxed);
                std::thread::sleep(Duration::from_millis(200));
            }
        });
        Sampler {
            peak,
            stop,
            thread: Some(thread),
        }
    }

    /// The current resident memory and the peak sampled since the last mark (this
    /// sample included); starts a new interval.
    fn mark(&self) -> (u64, u64) {
        let now = memory().0;
        let peak = self.peak.swap(now, Ordering::Relaxed).max(now);
        (now, peak)
    }
}

impl Drop for Sampler {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// One interval of the run: what ran, its time, resident memory at its end and its peak.
struct Interval {
    name: String,
    seconds: f64,
    end: u64,
    peak: u64,
}

fn main() -> anyhow::Result<()> {
    let args = parse()?;
    let dir = args.dir.clone().unwrap_or_else(|| {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("target")
            .join("long_run")
            .join(format!("{}f_{}x{}", args.frames, args.width, args.height))
    });
    if args.render {
        // The child: render the capture (on `--threads` threads) and exit.
        rayon::ThreadPoolBuilder::new()
            .num_threads(args.threads)
            .build_global()?;
        let mut scene = scene(&args)?;
        scene.holdout.clear();
        scene.write(&dir, &|_| {})?;
        std::fs::write(dir.join("rendered"), b"")?;
        return Ok(());
    }
    let (start_rss, _) = memory();
    if !dir.join("rendered").is_file() {
        if dir.exists() {
            std::fs::remove_dir_all(&dir)?;
        }
        let t = Instant::now();
        let status = std::process::Command::new(std::env::current_exe()?)
            .arg(args.frames.to_string())
            .args(["--width", &args.width.to_string()])
            .args(["--height", &args.height.to_string()])
            .arg("--dir")
            .arg(&dir)
            .arg("--render")
            .status()?;
        anyhow::ensure!(status.success(), "rendering failed");
        println!(
            "rendered {} frames, 3 cameras {} × {}, into {} in {:.1} s",
            args.frames,
            args.width,
            args.height,
            dir.display(),
            t.elapsed().as_secs_f64()
        );
    } else {
        println!("reusing the capture in {}", dir.display());
    }

    let sampler = Sampler::start();
    let t0 = Instant::now();
    let model = Model::human().with_up(Axis::Z);
    let capture = Capture::open(&dir)?;
    let options = CaptureOptions {
        threads: Some(args.threads),
        ..CaptureOptions::default()
    };
    let (open_rss, _) = sampler.mark();
    let intervals: Mutex<Vec<Interval>> = Mutex::new(Vec::new());
    let current = Mutex::new(("opening".to_string(), t0));
    let close = |next: &str| {
        let (rss, peak) = sampler.mark();
        let mut cur = current.lock().unwrap();
        intervals.lock().unwrap().push(Interval {
            name: cur.0.clone(),
            seconds: cur.1.elapsed().as_secs_f64(),
            end: rss,
            peak,
        });
        *cur = (next.to_string(), Instant::now());
    };
    close("checks and stereo rig");
    let mut progress = |p: Progress| {
        if let Progress::Stage { stage, .. } = p {
            close(&stage.to_string());
        }
    };
    let result = softcap::reconstruct(&capture, &model, &options, &mut progress)?;
    close("");
    let total = t0.elapsed().as_secs_f64();
    let (_, hwm) = memory();
    drop(sampler);

    println!(
        "{} frames, {} × {} px, {} thread(s): peak resident memory {} (VmHWM); {} before opening the capture, {} after",
        args.frames,
        args.width,
        args.height,
        args.threads,
        mib(hwm),
        mib(start_rss),
        mib(open_rss)
    );
    println!(
        "{:<24} {:>10} {:>14} {:>14}",
        "interval", "time (s)", "RSS at end", "peak in it"
    );
    for i in intervals.lock().unwrap().iter() {
        println!(
            "{:<24} {:>10.1} {:>14} {:>14}",
            i.name,
            i.seconds,
            mib(i.end),
            mib(i.peak)
        );
    }
    println!("total {total:.1} s; pipeline timings: {:?}", result.timings);

    // Accuracy against the truth (after the measurement).
    let truth = scene(&args)?;
    let mut joint_sum = 0.0;
    let mut joint_count = 0usize;
    for (f, t) in result.frames.iter().zip(&truth.poses) {
        let got = joints_by_name(&model, &f.pose, &result.shape);
        let want = joints_by_name(&truth.model, t, &truth.shape);
        for (name, w) in &want {
            if let Some(g) = got.get(name) {
                joint_sum += (0..3).map(|k| (g[k] - w[k]).powi(2)).sum::<f64>().sqrt();
                joint_count += 1;
            }
        }
    }
    let shape_off: Vec<f64> = result
        .shape
        .coefficients
        .iter()
        .zip(&truth.shape.coefficients)
        .map(|(g, w)| 100.0 * (g - w).abs() / w)
        .collect();
    let trusted = result.frames.iter().filter(|f| f.trusted()).count();
    println!(
        "accuracy: joint centres {:.1} mm mean; shape coefficients {:.2} % off at most ({:.2} % mean); {} of {} frames trusted; global fit {} iterations",
        1000.0 * joint_sum / joint_count.max(1) as f64,
        shape_off.iter().copied().fold(0.0, f64::max),
        shape_off.iter().sum::<f64>() / shape_off.len().max(1) as f64,
        trusted,
        result.frames.len(),
        result.global_iterations
    );

    // What the frames' evidence holds while the global fit and scoring run: counts from
    // the result, bytes at each element's size, and at the capacity the vectors are built
    // with (the stereo points and the sight lines are pushed one by one, so their
    // capacity is the next power of two; the silhouette rays are collected exactly).
    let point = std::mem::size_of::<nalgebra::Point3<f64>>();
    let ray = std::mem::size_of::<softcap::observation::Ray>();
    let lines = |points: usize| {
        let n = options.evidence.free_space_lines;
        if n == 0 || points == 0 {
            0
        } else {
            points.div_ceil(points.div_ceil(n).max(1))
        }
    };
    let pushed = |n: usize| {
        if n == 0 {
            0
        } else {
            n.next_power_of_two().max(4)
        }
    };
    let n = result.frames.len().max(1) as f64;
    let (mut points, mut rays, mut sight) = (0usize, 0usize, 0usize);
    let (mut used, mut held) = (0usize, 0usize);
    for f in &result.frames {
        let r: usize = f.rays.iter().sum();
        let s = lines(f.points);
        points += f.points;
        rays += r;
        sight += s;
        used += f.points * point + r * ray + s * (ray + 8);
        held += pushed(f.points) * point + r * ray + pushed(s) * (ray + 8);
    }
    println!(
        "observations per frame (mean over the result): {:.0} points ({point} B), {:.0} silhouette rays ({ray} B), {:.0} sight lines ({} B): {:.0} B used, {:.0} B at the vectors' capacity",
        points as f64 / n,
        rays as f64 / n,
        sight as f64 / n,
        ray + 8,
        used as f64 / n,
        held as f64 / n
    );

    // One frame's evidence gathered again (the middle frame, around its true pose), with
    // the capture's masks and with contours from the images.
    let middle = args.frames / 2;
    let posed = PosedModel::new(&truth.model, &truth.poses[middle], &truth.shape);
    for silhouettes in [SilhouetteSource::Masks, SilhouetteSource::Images] {
        let mut ev = options.evidence.clone();
        ev.silhouettes = silhouettes;
        let evidence = CaptureEvidence::new(&capture, body_size(&model), model.up(), ev)?;
        let frame = evidence.frame(&capture.frames()[middle], Some(&posed))?;
        let o = &frame.observations;
        let contour_pixels: usize = frame.contours.iter().map(|c| c.pixels.len()).sum();
        println!(
            "frame {} with silhouettes from {silhouettes:?}: {} points, {} silhouette rays, {} background rays, {} sight lines, {} image contours of {contour_pixels} pixels ({} B)",
            capture.frames()[middle],
            o.point_count(),
            o.silhouettes.iter().map(|s| s.rays().len()).sum::<usize>(),
            o.background.iter().map(|s| s.rays().len()).sum::<usize>(),
            o.free_space.as_ref().map_or(0, |s| s.rays().len()),
            frame.contours.len(),
            contour_pixels * std::mem::size_of::<nalgebra::Point2<f64>>()
        );
    }
    Ok(())
}
