//! Scores softcap's NCC matcher on the Middlebury pairs of `../shared/data/stereo`.
//!
//! ```text
//! cargo run --release --example middlebury_eval [-- --out DIR] [--data DIR]
//! ```
//!
//! For each pair: bad-pixel rates (|d − d_gt| > 1 px and > 2 px, in pixels of the images
//! as stored, GT divided by its scale factor) over the non-occluded pixels where the
//! matcher returns a disparity, coverage (fraction of non-occluded pixels with a
//! disparity) and the matching time (best of 3). Non-occluded: where the pair has GT for
//! both views, pixels whose left GT maps to a right pixel whose right GT agrees within
//! 1 px (a left–right GT check); otherwise every pixel with known left GT. The disparity
//! search range is [0, N) with N the GT maximum rounded up to a multiple of 16 (what
//! OpenCV's `numDisparities` needs, so `bench/stereo_opencv.py` uses the same N).
//! `--window-radius R`, `--min-ncc V`, `--uniqueness U`, `--min-texture T` and
//! `--speckle-size S` override the matcher's defaults. With `--out DIR` each disparity map is written as `DIR/<pair>.pfm` and the pair list,
//! ranges and timings as `DIR/softcap.json` (read by `bench/stereo_opencv.py`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use softcap::io::pfm::{FloatMap, read_pfm, write_pfm};
use softcap::stereo::{GreyImage, MatchOptions, match_rectified};

struct Pair {
    name: &'static str,
    left: &'static str,
    right: &'static str,
    gt_left: &'static str,
    gt_right: Option<&'static str>,
    /// GT file value per pixel of disparity.
    scale: f32,
}

const PAIRS: [Pair; 8] = [
    Pair {
        name: "tsukuba",
        left: "middlebury_classic_acv/tsukuba/im3.png",
        right: "middlebury_classic_acv/tsukuba/im4.png",
        gt_left: "middlebury_classic_acv/tsukuba/disp3.pgm",
        gt_right: None,
        scale: 16.0,
    },
    Pair {
        name: "venus",
        left: "middlebury_classic_acv/venus/im2.png",
        right: "middlebury_classic_acv/venus/im6.png",
        gt_left: "middlebury_classic_acv/venus/disp2.pgm",
        gt_right: None,
        scale: 8.0,
    },
    Pair {
        name: "teddy",
        left: "middlebury_classic_acv/teddy/im2.png",
        right: "middlebury_classic_acv/teddy/im6.png",
        gt_left: "middlebury_classic_acv/teddy/disp2.png",
        gt_right: None,
        scale: 4.0,
    },
    Pair {
        name: "cones",
        left: "middlebury2005_2006_sgm/cone/im2.png",
        right: "middlebury2005_2006_sgm/cone/im6.png",
        gt_left: "middlebury2005_2006_sgm/cone/disp2.png",
        gt_right: Some("middlebury2005_2006_sgm/cone/disp6.png"),
        scale: 4.0,
    },
    Pair {
        name: "cloth3",
        left: "middlebury2005_2006_sgm/Cloth3/view1.png",
        right: "middlebury2005_2006_sgm/Cloth3/view5.png",
        gt_left: "middlebury2005_2006_sgm/Cloth3/disp1.png",
        gt_right: Some("middlebury2005_2006_sgm/Cloth3/disp5.png"),
        scale: 2.0,
    },
    Pair {
        name: "reindeer",
        left: "middlebury2005_2006_sgm/Reindeer/view1.png",
        right: "middlebury2005_2006_sgm/Reindeer/view5.png",
        gt_left: "middlebury2005_2006_sgm/Reindeer/disp1.png",
        gt_right: Some("middlebury2005_2006_sgm/Reindeer/disp5.png"),
        scale: 2.0,
    },
    Pair {
        name: "wood2",
        left: "middlebury2005_2006_sgm/Wood2/view1.png",
        right: "middlebury2005_2006_sgm/Wood2/view5.png",
        gt_left: "middlebury2005_2006_sgm/Wood2/disp1.png",
        gt_right: Some("middlebury2005_2006_sgm/Wood2/disp5.png"),
        scale: 2.0,
    },
    Pair {
        name: "motorcycle",
        left: "middlebury2014_motorcycle_skimage/motorcycle_left.png",
        right: "middlebury2014_motorcycle_skimage/motorcycle_right.png",
        gt_left: "middlebury2014_motorcycle_skimage/disp0GT.pfm",
        gt_right: None,
        scale: 1.0,
    },
];

/// 8-bit binary PGM (P5), the format of two classic GT files.
fn read_pgm(path: &Path) -> Result<FloatMap, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut tokens = Vec::new();
    let mut pos = 0;
    while tokens.len() < 4 {
        while pos < bytes.len() && (bytes[pos].is_ascii_whitespace() || bytes[pos] == b'#') {
            if bytes[pos] == b'#' {
                while pos < bytes.len() && bytes[pos] != b'\n' {
                    pos += 1;
                }
            } else {
                pos += 1;
            }
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        tokens.push(String::from_utf8_lossy(&bytes[start..pos]).into_owned());
    }
    pos += 1;
    let bad = || format!("{}: not an 8-bit P5 PGM", path.display());
    if tokens[0] != "P5" || tokens[3] != "255" {
        return Err(bad());
    }
    let w: usize = tokens[1].parse().map_err(|_| bad())?;
    let h: usize = tokens[2].parse().map_err(|_| bad())?;
    let data = bytes.get(pos..pos + w * h).ok_or_else(bad)?;
    Ok(FloatMap {
        width: w,
        height: h,
        data: data.iter().map(|&v| f32::from(v)).collect(),
    })
}

fn read_gt(path: &Path, scale: f32) -> Result<FloatMap, String> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    let mut map = match ext {
        "pgm" => read_pgm(path)?,
        "pfm" => read_pfm(path).map_err(|e| e.to_string())?,
        _ => {
            let img = image::open(path)
                .map_err(|e| format!("{}: {e}", path.display()))?
                .to_luma8();
            FloatMap {
                width: img.width() as usize,
                height: img.height() as usize,
                data: img.as_raw().iter().map(|&v| f32::from(v)).collect(),
            }
        }
    };
    for v in &mut map.data {
        // 0 (PNG/PGM) and inf (PFM) mean unknown.
        *v = if *v > 0.0 && v.is_finite() {
            *v / scale
        } else {
            f32::NAN
        };
    }
    Ok(map)
}

fn grey(path: &Path) -> Result<GreyImage, String> {
    let img = image::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(GreyImage::from_rgb(&img.to_rgb8()))
}

/// Non-occluded pixels: left GT known and, with right GT, confirmed by it within 1 px.
fn non_occluded(gt_l: &FloatMap, gt_r: Option<&FloatMap>) -> Vec<bool> {
    let w = gt_l.width;
    (0..gt_l.data.len())
        .map(|i| {
            let d = gt_l.data[i];
            if d.is_nan() {
                return false;
            }
            let Some(gr) = gt_r else { return true };
            let xr = (i % w) as f32 - d;
            if xr < -0.5 {
                return false;
            }
            let j = (i / w) * w + ((xr + 0.5).floor() as usize).min(w - 1);
            let dr = gr.data[j];
            !dr.is_nan() && (dr - d).abs() <= 1.0
        })
        .collect()
}

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().collect();
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .map(PathBuf::from)
    };
    let data = flag("--data")
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/stereo"));
    let out = flag("--out");
    let mut json = Vec::new();
    println!("| pair | size | N | bad>1 % | bad>2 % | coverage % | time ms |");
    println!("|---|---|---|---|---|---|---|");
    for p in &PAIRS {
        let left = grey(&data.join(p.left))?;
        let right = grey(&data.join(p.right))?;
        let gt_l = read_gt(&data.join(p.gt_left), p.scale)?;
        let gt_r = p
            .gt_right
            .map(|f| read_gt(&data.join(f), p.scale))
            .transpose()?;
        let gt_max = gt_l
            .data
            .iter()
            .copied()
            .filter(|v| !v.is_nan())
            .fold(0.0f32, f32::max);
        let n = ((gt_max.floor() as i32 + 1 + 15) / 16) * 16;
        let mut options = MatchOptions {
            max_disparity: n - 1,
            ..MatchOptions::default()
        };
        let num =
            |name: &str| flag(name).and_then(|v| v.to_str().and_then(|s| s.parse::<f32>().ok()));
        if let Some(v) = num("--window-radius") {
            options.window_radius = v as usize;
        }
        if let Some(v) = num("--min-ncc") {
            options.min_ncc = v;
        }
        if let Some(v) = num("--uniqueness") {
            options.uniqueness = v;
        }
        if let Some(v) = num("--min-texture") {
            options.min_texture = v;
        }
        if let Some(v) = num("--speckle-size") {
            options.speckle_size = v as usize;
        }
        if let Some(v) = num("--speckle-range") {
            options.speckle_range = v;
        }
        if let Some(v) = num("--prefilter-cap") {
            options.prefilter_cap = v;
        }
        if let Some(v) = num("--presmooth") {
            options.presmooth = v > 0.0;
        }
        if let Some(v) = num("--window-shift") {
            options.window_shift = v as usize;
        }
        if let Some(v) = num("--lr-tolerance") {
            options.lr_tolerance = v;
        }
        let mut best = f64::MAX;
        let mut disp = None;
        for _ in 0..3 {
            let t = Instant::now();
            let d = match_rectified(&left, &right, &options, None).map_err(|e| e.to_string())?;
            best = best.min(t.elapsed().as_secs_f64());
            disp = Some(d);
        }
        let disp = disp.ok_or("no run")?;
        let mask = non_occluded(&gt_l, gt_r.as_ref());
        let (mut total, mut with, mut bad1, mut bad2) = (0usize, 0usize, 0usize, 0usize);
        for (i, _) in mask.iter().enumerate().filter(|(_, m)| **m) {
            total += 1;
            let d = disp.data[i];
            if d.is_finite() {
                with += 1;
                let e = (d - gt_l.data[i]).abs();
                bad1 += usize::from(e > 1.0);
                bad2 += usize::from(e > 2.0);
            }
        }
        let pct = |a: usize, b: usize| 100.0 * a as f64 / b.max(1) as f64;
        println!(
            "| {} | {}x{} | {} | {:.2} | {:.2} | {:.1} | {:.1} |",
            p.name,
            left.width,
            left.height,
            n,
            pct(bad1, with),
            pct(bad2, with),
            pct(with, total),
            best * 1e3
        );
        if let Some(dir) = &out {
            write_pfm(&dir.join(format!("{}.pfm", p.name)), &disp).map_err(|e| e.to_string())?;
        }
        json.push(format!(
            "{{\"name\":\"{}\",\"left\":\"{}\",\"right\":\"{}\",\"gt_left\":\"{}\",\"gt_right\":{},\"scale\":{},\"num_disparities\":{},\"time_s\":{}}}",
            p.name,
            p.left,
            p.right,
            p.gt_left,
            p.gt_right.map(|s| format!("\"{s}\"")).unwrap_or("null".into()),
            p.scale,
            n,
            best
        ));
    }
    if let Some(dir) = &out {
        let text = format!(
            "{{\"data\":\"{}\",\"pairs\":[{}]}}\n",
            data.display(),
            json.join(",")
        );
        std::fs::write(dir.join("softcap.json"), text).map_err(|e| e.to_string())?;
    }
    Ok(())
}
