//! Foreground masks of static cameras by background estimation
//! (`softcap::contour::background`).
//!
//! ```text
//! cargo run --release --example background_masks -- IN_FRAMES_DIR OUT_DIR \
//!     [--overlay 0,50,99] [--downsample N] [--samples N] [--keypoints DIR]
//!     [--set OPTION=VALUE]...
//! ```
//!
//! `IN_FRAMES_DIR` holds one folder of frames (PNG or JPEG, in name order) per camera,
//! or the frames of one camera. For every camera, `OUT_DIR/<camera>/` receives
//! `background.png` (the medians), `unknown.png`, `mask_<frame>.png` for every frame
//! and, for the frames listed by `--overlay` (indices; default the first, middle and
//! last), `overlay_<frame>.png`: the frame dimmed, the mask green, the pixels classified
//! as shadow magenta, the mask's outline red. Times are printed: the estimate per camera
//! and the foreground per frame (decoding and writing excluded).
//!
//! `--keypoints DIR` stands in for the model's predicted silhouette: `DIR/<camera>_json/`
//! holds one OpenPose JSON file per frame (BODY_25B, in name order); the most extensive
//! person's confident keypoints, joined by capsules of a radius proportional to the
//! person's height, give each frame a region where the subject probably is. It is the
//! exclusion mask of the frame's sample and the prior of `foreground_near`, and its
//! outline is drawn blue on the overlays. `--set` changes a numeric field of
//! `BackgroundOptions` (`threshold`, `noise_floor`, `shadow_min_ratio`,
//! `shadow_max_ratio`, `shadow_angle`, `shadow_chroma`, `open_radius`, `close_radius`,
//! `min_area`, `min_samples`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use image::{GrayImage, RgbImage};
use softcap::contour::background::{Background, BackgroundOptions, sample_indices};

fn frames_in(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg")
                })
        })
        .collect();
    files.sort();
    Ok(files)
}

/// The JSON files of a folder, in name order.
fn frames_like(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    files.sort();
    Ok(files)
}

fn load(path: &Path) -> Result<RgbImage> {
    Ok(image::open(path)
        .with_context(|| format!("decoding {}", path.display()))?
        .to_rgb8())
}

/// Whether `(x, y)` is a pixel of `mask` with a 4-neighbour outside it (or the border).
fn on_edge(mask: &GrayImage, x: u32, y: u32, width: i64) -> bool {
    let (w, h) = (mask.width() as i64, mask.height() as i64);
    let set = |x: i64, y: i64| {
        x >= 0 && y >= 0 && x < w && y < h && mask.get_pixel(x as u32, y as u32)[0] != 0
    };
    set(x as i64, y as i64)
        && (1..=width).any(|d| {
            [(-d, 0), (d, 0), (0, -d), (0, d)]
                .iter()
                .any(|&(dx, dy)| !set(x as i64 + dx, y as i64 + dy))
        })
}

fn overlay(
    image: &RgbImage,
    mask: &GrayImage,
    shadow: &GrayImage,
    prior: Option<&GrayImage>,
) -> RgbImage {
    let (w, h) = image.dimensions();
    let fg = |x: u32, y: u32| mask.get_pixel(x, y)[0] != 0;
    RgbImage::from_fn(w, h, |x, y| {
        let p = image.get_pixel(x, y).0;
        let mix = |tint: [f32; 3], a: f32| {
            image::Rgb([0, 1, 2].map(|c| ((1.0 - a) * p[c] as f32 + a * tint[c]) as u8))
        };
        if prior.is_some_and(|m| on_edge(m, x, y, 2)) {
            image::Rgb([40, 120, 255])
        } else if on_edge(mask, x, y, 2) {
            image::Rgb([255, 0, 0])
        } else if fg(x, y) {
            mix([0.0, 255.0, 0.0], 0.35)
        } else if shadow.get_pixel(x, y)[0] != 0 {
            mix([255.0, 0.0, 255.0], 0.45)
        } else {
            mix([0.0, 0.0, 0.0], 0.4)
        }
    })
}

/// A pixel position (column, row).
type Pixel = (f64, f64);

/// BODY_25B limbs: keypoint pairs joined by capsules.
const LIMBS: [(usize, usize); 26] = [
    (5, 7),
    (7, 9),
    (6, 8),
    (8, 10),
    (11, 13),
    (13, 15),
    (12, 14),
    (14, 16),
    (15, 19),
    (15, 20),
    (15, 21),
    (16, 22),
    (16, 23),
    (16, 24),
    (17, 18),
    (0, 17),
    (5, 6),
    (11, 12),
    (5, 11),
    (6, 12),
    (5, 12),
    (6, 11),
    (0, 1),
    (0, 2),
    (1, 3),
    (2, 4),
];

/// The region a person's keypoints (OpenPose JSON, BODY_25B) say the subject covers:
/// capsules along the limbs, the torso filled, wider discs at the hands and the head.
/// `None` when the file lists no person.
fn keypoint_region(path: &Path, w: u32, h: u32) -> Result<Option<GrayImage>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let json: serde_json::Value = serde_json::from_str(&text)?;
    let people = json["people"].as_array().cloned().unwrap_or_default();
    let mut best: Option<(f64, Vec<Option<Pixel>>)> = None;
    for person in people {
        let k: Vec<f64> = person["pose_keypoints_2d"]
            .as_array()
            .map(|a| a.iter().filter_map(|v| v.as_f64()).collect())
            .unwrap_or_default();
        let points: Vec<Option<Pixel>> = k
            .chunks_exact(3)
            .map(|p| (p[2] > 0.2).then_some((p[0], p[1])))
            .collect();
        let (xs, ys): (Vec<f64>, Vec<f64>) = points.iter().flatten().copied().unzip();
        if xs.len() < 4 {
            continue;
        }
        let span = |v: &[f64]| {
            v.iter().copied().fold(f64::MIN, f64::max) - v.iter().copied().fold(f64::MAX, f64::min)
        };
        let extent = span(&xs) * span(&ys);
        if best.as_ref().is_none_or(|(e, _)| extent > *e) {
            best = Some((extent, points));
        }
    }
    let Some((_, points)) = best else {
        return Ok(None);
    };
    let ys: Vec<f64> = points.iter().flatten().map(|p| p.1).collect();
    let height =
        ys.iter().copied().fold(f64::MIN, f64::max) - ys.iter().copied().fold(f64::MAX, f64::min);
    let r = (0.07 * height).max(10.0);
    let mut capsules: Vec<(Pixel, Pixel, f64)> = LIMBS
        .iter()
        .filter_map(|&(a, b)| Some((points.get(a).copied()??, points.get(b).copied()??, r)))
        .collect();
    for (joint, scale) in [(9, 1.8), (10, 1.8), (18, 1.6), (0, 1.6)] {
        if let Some(Some(p)) = points.get(joint) {
            capsules.push((*p, *p, scale * r));
        }
    }
    let mut mask = GrayImage::new(w, h);
    for (a, b, r) in capsules {
        let x0 = (a.0.min(b.0) - r).floor().max(0.0) as u32;
        let x1 = ((a.0.max(b.0) + r).ceil().max(0.0) as u32).min(w);
        let y0 = (a.1.min(b.1) - r).floor().max(0.0) as u32;
        let y1 = ((a.1.max(b.1) + r).ceil().max(0.0) as u32).min(h);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len2 = dx * dx + dy * dy;
        for y in y0..y1 {
            for x in x0..x1 {
                let (px, py) = (x as f64 - a.0, y as f64 - a.1);
                let t = if len2 > 0.0 {
                    ((px * dx + py * dy) / len2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (ex, ey) = (px - t * dx, py - t * dy);
                if ex * ex + ey * ey <= r * r {
                    mask.put_pixel(x, y, image::Luma([255]));
                }
            }
        }
    }
    Ok(Some(mask))
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut positional = Vec::new();
    let mut overlays: Option<Vec<usize>> = None;
    let mut options = BackgroundOptions::default();
    let mut keypoints: Option<PathBuf> = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--overlay" => {
                let v = it
                    .next()
                    .context("--overlay needs a list of frame indices")?;
                overlays = Some(
                    v.split(',')
                        .map(|s| s.trim().parse())
                        .collect::<Result<_, _>>()
                        .context("--overlay: frame indices")?,
                );
            }
            "--downsample" => {
                options.downsample = it.next().context("--downsample needs N")?.parse()?;
            }
            "--samples" => options.samples = it.next().context("--samples needs N")?.parse()?,
            "--keypoints" => {
                keypoints = Some(PathBuf::from(it.next().context("--keypoints needs DIR")?));
            }
            "--set" => {
                let v = it.next().context("--set needs OPTION=VALUE")?;
                let (name, value) = v.split_once('=').context("--set OPTION=VALUE")?;
                let o = &mut options;
                match name {
                    "threshold" => o.threshold = value.parse()?,
                    "noise_floor" => o.noise_floor = value.parse()?,
                    "shadow_min_ratio" => o.shadow_min_ratio = value.parse()?,
                    "shadow_max_ratio" => o.shadow_max_ratio = value.parse()?,
                    "shadow_angle" => o.shadow_angle = value.parse()?,
                    "shadow_chroma" => o.shadow_chroma = value.parse()?,
                    "open_radius" => o.open_radius = value.parse()?,
                    "close_radius" => o.close_radius = value.parse()?,
                    "min_area" => o.min_area = value.parse()?,
                    "min_samples" => o.min_samples = value.parse()?,
                    _ => bail!("--set: unknown option {name}"),
                }
            }
            _ => positional.push(a.clone()),
        }
    }
    let [input, output] = positional.as_slice() else {
        bail!(
            "usage: background_masks IN_FRAMES_DIR OUT_DIR [--overlay 0,50,99] [--downsample N] [--samples N]"
        );
    };
    let input = Path::new(input);
    let mut cameras: Vec<PathBuf> = std::fs::read_dir(input)
        .with_context(|| format!("reading {}", input.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    cameras.sort();
    if cameras.is_empty() {
        cameras.push(input.to_path_buf());
    }
    println!(
        "camera  size  samples  estimate_s  foreground_ms(median/mean)  median spread R,G,B  unknown_px"
    );
    for camera in &cameras {
        let files = frames_in(camera)?;
        if files.is_empty() {
            continue;
        }
        let name = camera
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "camera".into());
        let out = Path::new(output).join(&name);
        std::fs::create_dir_all(&out)?;
        let picked = sample_indices(files.len(), options.samples);
        let samples: Vec<RgbImage> = picked
            .iter()
            .map(|&k| load(&files[k]))
            .collect::<Result<_>>()?;
        let (w, h) = samples[0].dimensions();
        let regions: Option<Vec<Option<GrayImage>>> = match &keypoints {
            Some(dir) => {
                let json = frames_like(&dir.join(format!("{name}_json")))?;
                if json.len() != files.len() {
                    bail!(
                        "{} keypoint files for {} frames of {name}",
                        json.len(),
                        files.len()
                    );
                }
                Some(
                    json.iter()
                        .map(|p| keypoint_region(p, w, h))
                        .collect::<Result<_>>()?,
                )
            }
            None => None,
        };
        let empty = GrayImage::new(w, h);
        let excluded: Option<Vec<&GrayImage>> = regions.as_ref().map(|r| {
            picked
                .iter()
                .map(|&k| r[k].as_ref().unwrap_or(&empty))
                .collect()
        });
        let refs: Vec<&RgbImage> = samples.iter().collect();
        let t = Instant::now();
        let background = Background::estimate(&refs, excluded.as_deref(), &options)?;
        let estimate_s = t.elapsed().as_secs_f64();
        drop(refs);
        drop(samples);
        let bg_image = background.image();
        bg_image.save(out.join("background.png"))?;
        let unknown = background.unknown();
        unknown.save(out.join("unknown.png"))?;
        let noise = background.median_spread();
        let wanted = overlays
            .clone()
            .unwrap_or_else(|| vec![0, files.len() / 2, files.len() - 1]);
        let mut times = Vec::with_capacity(files.len());
        let mut lines = Vec::new();
        for (k, file) in files.iter().enumerate() {
            let image = load(file)?;
            let prior = regions.as_ref().and_then(|r| r[k].as_ref());
            let t = Instant::now();
            let mask = match prior {
                Some(prior) => background.foreground_near(&image, prior, &options)?,
                None => background.foreground(&image, &options)?,
            };
            times.push(t.elapsed().as_secs_f64() * 1e3);
            let stem = file.file_stem().unwrap().to_string_lossy();
            mask.save(out.join(format!("mask_{stem}.png")))?;
            if wanted.contains(&k) {
                let shadow = background.shadow_mask(&image, &options)?;
                overlay(&image, &mask, &shadow, prior)
                    .save(out.join(format!("overlay_{stem}.png")))?;
                let n = mask.pixels().filter(|p| p[0] != 0).count();
                let s = shadow.pixels().filter(|p| p[0] != 0).count();
                lines.push(format!(
                    "  {name} frame {k} ({stem}): foreground {n} px, raw shadow {s} px"
                ));
            }
        }
        let mean = times.iter().sum::<f64>() / times.len() as f64;
        println!(
            "{name}  {w}x{h}  {}  {estimate_s:.2}  {:.0}/{mean:.0}  {:.2},{:.2},{:.2}  {}",
            background.sample_count(),
            median(&mut times),
            noise[0],
            noise[1],
            noise[2],
            unknown.pixels().filter(|p| p[0] != 0).count()
        );
        for l in lines {
            println!("{l}");
        }
    }
    Ok(())
}
