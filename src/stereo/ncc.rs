//! Normalized cross-correlation matching of a rectified pair.
//!
//! For a window W of n = (2r+1)² pixels centred on left pixel (x, y) and disparity d:
//!
//! ```text
//! NCC(x, y, d) = (n ΣLR − ΣL ΣR) / sqrt((n ΣL² − (ΣL)²) (n ΣR² − (ΣR)²))
//! ```
//!
//! with L over W at (x, y) and R over W at (x − d, y). ΣL, ΣL² come from integral
//! images; ΣLR is a running sum: per band of rows and per disparity, a column sum of
//! `L(x, y') R(x − d, y')` over the window's rows is slid down one row at a time (add the
//! entering row, subtract the leaving one) and summed horizontally with a sliding
//! window, so each (pixel, disparity) costs a handful of operations whatever r is.
//! Grey levels are integers centred on 128, so every window sum of products is an exact
//! integer in `f32` (≤ 2²⁴ for windows up to 15×15): results do not depend on how rows are
//! split into bands, hence not on the thread schedule.
//!
//! Decisions per pixel: winner-take-all over the allowed disparities; parabola through
//! the NCC at d−1, d, d+1 for the sub-pixel offset; rejection when the window's grey-level
//! standard deviation is below `min_texture`, when the best NCC is below `min_ncc`, when
//! the winner is at the end of the search range, or when the right image's own
//! winner-take-all does not map back (left–right consistency); finally small connected
//! patches that disagree with their surroundings (speckles) are removed.

use rayon::prelude::*;

use super::{DisparityMap, GreyImage, StereoError};

/// Grey level subtracted before correlating (keeps products small and exact).
const GREY_OFFSET: f32 = 128.0;
/// Rows per parallel band; each band re-initialises its column sums (2r+1 rows).
const BAND_ROWS: usize = 24;
/// NCC value meaning "not evaluated".
const NO_SCORE: f32 = -2.0;

/// Tunables of [`match_rectified`].
#[derive(Debug, Clone, PartialEq)]
pub struct MatchOptions {
    /// Half-size r of the square correlation window (window = 2r+1 pixels). Default 4.
    pub window_radius: usize,
    /// Smallest disparity searched, pixels. Default 0.
    pub min_disparity: i32,
    /// Largest disparity searched, pixels. Default 64.
    pub max_disparity: i32,
    /// Smallest accepted correlation score (−1…1). Default 0.5.
    pub min_ncc: f32,
    /// Smallest grey-level standard deviation in the left window (grey levels). Default 2.
    pub min_texture: f32,
    /// Largest |d_left − d_right| accepted by the left–right check, pixels. Default 1.
    /// Negative disables the check.
    pub lr_tolerance: f32,
    /// Connected patches of at most this many pixels whose neighbours differ from them by
    /// more than `speckle_range` are removed. Default 100; 0 disables.
    pub speckle_size: usize,
    /// Disparity step (pixels) that separates two patches for the speckle filter. Default 1.
    pub speckle_range: f32,
    /// Parabola sub-pixel refinement. Default true.
    pub subpixel: bool,
}

impl Default for MatchOptions {
    fn default() -> Self {
        MatchOptions {
            window_radius: 4,
            min_disparity: 0,
            max_disparity: 64,
            min_ncc: 0.5,
            min_texture: 2.0,
            lr_tolerance: 1.0,
            speckle_size: 100,
            speckle_range: 1.0,
            subpixel: true,
        }
    }
}

/// Per-left-pixel disparity bounds (inclusive, pixels), e.g. from a depth range or the
/// predicted body; a pixel with `min > max` is not matched.
#[derive(Debug, Clone, PartialEq)]
pub struct DisparityBounds {
    pub width: usize,
    pub height: usize,
    pub min: Vec<f32>,
    pub max: Vec<f32>,
}

impl DisparityBounds {
    /// Bounds `[min, max]` everywhere.
    pub fn uniform(width: usize, height: usize, min: f32, max: f32) -> Self {
        DisparityBounds {
            width,
            height,
            min: vec![min; width * height],
            max: vec![max; width * height],
        }
    }
    /// Excludes pixel `(x, y)` from matching.
    pub fn exclude(&mut self, x: usize, y: usize) {
        let i = y * self.width + x;
        self.min[i] = f32::INFINITY;
        self.max[i] = f32::NEG_INFINITY;
    }
}

/// Window sums ΣI and 1/sqrt(n ΣI² − (ΣI)²) per pixel (0 where the window leaves the
/// image or the texture is below `min_std`).
fn window_stats(img: &[f32], w: usize, h: usize, r: usize, min_std: f32) -> (Vec<f32>, Vec<f32>) {
    let iw = w + 1;
    let mut s1 = vec![0.0f64; iw * (h + 1)];
    let mut s2 = vec![0.0f64; iw * (h + 1)];
    for y in 0..h {
        let (mut a1, mut a2) = (0.0f64, 0.0f64);
        for x in 0..w {
            let v = f64::from(img[y * w + x]);
            a1 += v;
            a2 += v * v;
            s1[(y + 1) * iw + x + 1] = s1[y * iw + x + 1] + a1;
            s2[(y + 1) * iw + x + 1] = s2[y * iw + x + 1] + a2;
        }
    }
    let n = ((2 * r + 1) * (2 * r + 1)) as f64;
    let min_var_n2 = f64::from(min_std).powi(2) * n * n;
    let mut sum = vec![0.0f32; w * h];
    let mut inv = vec![0.0f32; w * h];
    if w <= 2 * r || h <= 2 * r {
        return (sum, inv);
    }
    for y in r..h - r {
        for x in r..w - r {
            let (x0, x1, y0, y1) = (x - r, x + r + 1, y - r, y + r + 1);
            let box_of =
                |s: &[f64]| s[y1 * iw + x1] - s[y0 * iw + x1] - s[y1 * iw + x0] + s[y0 * iw + x0];
            let a = box_of(&s1);
            let q = n * box_of(&s2) - a * a;
            sum[y * w + x] = a as f32;
            if q > min_var_n2.max(1e-9) {
                inv[y * w + x] = (1.0 / q.sqrt()) as f32;
            }
        }
    }
    (sum, inv)
}

/// Result of the winner-take-all of one view for one row.
struct RowWinners {
    /// Left view: best disparity index (or usize::MAX) and its NCC, per x.
    left: Vec<(usize, f32)>,
    /// Right view: best disparity index per right x.
    right: Vec<usize>,
}

/// Matches a rectified pair; returns the left disparity map (`+inf` = no match).
/// `bounds`, when given, restricts each left pixel's disparities (it must have the
/// image size).
pub fn match_rectified(
    left: &GreyImage,
    right: &GreyImage,
    options: &MatchOptions,
    bounds: Option<&DisparityBounds>,
) -> Result<DisparityMap, StereoError> {
    let (w, h) = (left.width, left.height);
    if (right.width, right.height) != (w, h)
        || left.data.len() != w * h
        || right.data.len() != w * h
    {
        return Err(StereoError::SizeMismatch {
            left: (left.width, left.height),
            right: (right.width, right.height),
        });
    }
    if let Some(b) = bounds
        && ((b.width, b.height) != (w, h) || b.min.len() != w * h || b.max.len() != w * h)
    {
        return Err(StereoError::BoundsSize {
            expected: (w, h),
            got: (b.width, b.height),
        });
    }
    if options.max_disparity < options.min_disparity {
        return Err(StereoError::BadOption {
            option: "max_disparity",
            message: format!(
                "{} is below min_disparity {}",
                options.max_disparity, options.min_disparity
            ),
        });
    }
    if options.window_radius == 0 || options.window_radius > 7 {
        return Err(StereoError::BadOption {
            option: "window_radius",
            message: format!("{} is outside 1..=7", options.window_radius),
        });
    }
    let r = options.window_radius;
    let n = ((2 * r + 1) * (2 * r + 1)) as f32;
    let dmin = options.min_disparity;
    let nd = (options.max_disparity - dmin + 1) as usize;
    let lc: Vec<f32> = left.data.iter().map(|v| v.round() - GREY_OFFSET).collect();
    let rc: Vec<f32> = right.data.iter().map(|v| v.round() - GREY_OFFSET).collect();
    let (sum_l, inv_l) = window_stats(&lc, w, h, r, options.min_texture);
    let (sum_r, inv_r) = window_stats(&rc, w, h, r, 0.0);

    let mut out = vec![f32::INFINITY; w * h];
    if w <= 2 * r || h <= 2 * r {
        return Ok(DisparityMap {
            width: w,
            height: h,
            data: out,
        });
    }
    let lc = &lc;
    let rc = &rc;
    out.par_chunks_mut(BAND_ROWS * w)
        .enumerate()
        .for_each(|(band, out_band)| {
            let y_begin = band * BAND_ROWS;
            let y_end = (y_begin + BAND_ROWS).min(h);
            // Column sums of L(x, y') R(x − d, y') for y' in the window of the current row.
            let mut col = vec![0.0f32; nd * w];
            let mut score = vec![NO_SCORE; nd * w];
            let add_row = |col: &mut [f32], yy: usize, sign: f32| {
                let lrow = &lc[yy * w..(yy + 1) * w];
                let rrow = &rc[yy * w..(yy + 1) * w];
                for k in 0..nd {
                    let d = dmin + k as i32;
                    let c = &mut col[k * w..(k + 1) * w];
                    let x0 = d.max(0) as usize;
                    let x1 = (w as i32 + d.min(0)) as usize;
                    for x in x0..x1 {
                        c[x] += sign * lrow[x] * rrow[(x as i32 - d) as usize];
                    }
                }
            };
            let first = y_begin.max(r);
            for y in y_begin..y_end {
                if y < r || y + r >= h {
                    continue;
                }
                if y == first {
                    for yy in y - r..=y + r {
                        add_row(&mut col, yy, 1.0);
                    }
                } else {
                    add_row(&mut col, y + r, 1.0);
                    add_row(&mut col, y - r - 1, -1.0);
                }
                // NCC per disparity along the row.
                let row = y * w;
                for k in 0..nd {
                    let d = dmin + k as i32;
                    let c = &col[k * w..(k + 1) * w];
                    let s = &mut score[k * w..(k + 1) * w];
                    s.fill(NO_SCORE);
                    // Left centre x needs x − r ≥ 0, x + r < w, x − d − r ≥ 0, x − d + r < w.
                    let xa = (r as i32).max(r as i32 + d);
                    let xb = (w as i32 - 1 - r as i32).min(w as i32 - 1 - r as i32 + d);
                    if xa > xb {
                        continue;
                    }
                    let (xa, xb) = (xa as usize, xb as usize);
                    let mut acc: f32 = c[xa - r..=xa + r].iter().sum();
                    for x in xa..=xb {
                        if x > xa {
                            acc += c[x + r] - c[x - r - 1];
                        }
                        let xr = (x as i32 - d) as usize;
                        let il = inv_l[row + x];
                        let ir = inv_r[row + xr];
                        if il > 0.0 && ir > 0.0 {
                            s[x] = (n * acc - sum_l[row + x] * sum_r[row + xr]) * il * ir;
                        }
                    }
                }
                let winners = winners_of_row(&score, w, nd, dmin, bounds, row);
                let out_row = &mut out_band[(y - y_begin) * w..(y - y_begin + 1) * w];
                decide_row(&score, &winners, w, nd, dmin, options, out_row);
            }
        });
    let mut map = DisparityMap {
        width: w,
        height: h,
        data: out,
    };
    if options.speckle_size > 0 {
        remove_speckles(&mut map, options.speckle_size, options.speckle_range);
    }
    Ok(map)
}

fn winners_of_row(
    score: &[f32],
    w: usize,
    nd: usize,
    dmin: i32,
    bounds: Option<&DisparityBounds>,
    row: usize,
) -> RowWinners {
    let mut left = vec![(usize::MAX, NO_SCORE); w];
    let mut right_best = vec![(usize::MAX, NO_SCORE); w];
    for k in 0..nd {
        let d = dmin + k as i32;
        let s = &score[k * w..(k + 1) * w];
        for x in 0..w {
            let v = s[x];
            if v <= NO_SCORE {
                continue;
            }
            if let Some(b) = bounds {
                let df = d as f32;
                if df < b.min[row + x] || df > b.max[row + x] {
                    continue;
                }
            }
            if v > left[x].1 {
                left[x] = (k, v);
            }
            let xr = (x as i32 - d) as usize;
            if v > right_best[xr].1 {
                right_best[xr] = (k, v);
            }
        }
    }
    RowWinners {
        left,
        right: right_best.into_iter().map(|(k, _)| k).collect(),
    }
}

fn decide_row(
    score: &[f32],
    winners: &RowWinners,
    w: usize,
    nd: usize,
    dmin: i32,
    options: &MatchOptions,
    out_row: &mut [f32],
) {
    for x in 0..w {
        let (k, best) = winners.left[x];
        if k == usize::MAX || best < options.min_ncc || k == 0 || k + 1 >= nd {
            continue;
        }
        let d = dmin + k as i32;
        if options.lr_tolerance >= 0.0 {
            let xr = (x as i32 - d) as usize;
            let kr = winners.right[xr];
            if kr == usize::MAX || (kr as f32 - k as f32).abs() > options.lr_tolerance {
                continue;
            }
        }
        let mut disparity = d as f32;
        if options.subpixel {
            let (a, c) = (score[(k - 1) * w + x], score[(k + 1) * w + x]);
            if a > NO_SCORE && c > NO_SCORE {
                let denom = a - 2.0 * best + c;
                if denom < 0.0 {
                    disparity += (0.5 * (a - c) / denom).clamp(-0.5, 0.5);
                }
            }
        }
        out_row[x] = disparity;
    }
}

/// Removes connected patches (4-neighbours within `range`) of at most `max_size` pixels.
pub fn remove_speckles(map: &mut DisparityMap, max_size: usize, range: f32) {
    let (w, h) = (map.width, map.height);
    let mut label = vec![0u32; w * h];
    let mut next = 0u32;
    let mut stack = Vec::new();
    let mut members = Vec::new();
    for start in 0..w * h {
        if label[start] != 0 || !map.data[start].is_finite() {
            continue;
        }
        next += 1;
        label[start] = next;
        stack.push(start);
        members.clear();
        while let Some(i) = stack.pop() {
            members.push(i);
            let (x, y) = (i % w, i / w);
            let v = map.data[i];
            let mut visit = |j: usize| {
                if label[j] == 0 && map.data[j].is_finite() && (map.data[j] - v).abs() <= range {
                    label[j] = next;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
        if members.len() <= max_size {
            for &i in &members {
                map.data[i] = f32::INFINITY;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_texture(w: usize, h: usize, seed: u64) -> GreyImage {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let data = (0..w * h)
            .map(|_| rng.random_range(0..=255) as f32)
            .collect();
        GreyImage {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn recovers_constant_shift() {
        let (w, h) = (80, 40);
        let right = random_texture(w, h, 3);
        let mut left = GreyImage::filled(w, h, 0.0);
        let shift = 7;
        for y in 0..h {
            for x in 0..w {
                left.data[y * w + x] = right.data[y * w + x.saturating_sub(shift)];
            }
        }
        let opts = MatchOptions {
            max_disparity: 16,
            ..MatchOptions::default()
        };
        let disp = match_rectified(&left, &right, &opts, None).unwrap();
        let valid: Vec<f32> = disp
            .data
            .iter()
            .copied()
            .filter(|d| d.is_finite())
            .collect();
        assert!(valid.len() > (w - 30) * (h - 10) / 2, "{}", valid.len());
        let close = valid
            .iter()
            .filter(|&&d| (d - shift as f32).abs() < 0.1)
            .count();
        assert!(valid.iter().all(|&d| (d - shift as f32).abs() <= 1.0));
        assert!(
            close as f64 > 0.95 * valid.len() as f64,
            "{close} of {}",
            valid.len()
        );
    }

    #[test]
    fn size_mismatch_is_an_error() {
        let a = GreyImage::filled(10, 10, 0.0);
        let b = GreyImage::filled(11, 10, 0.0);
        let err = match_rectified(&a, &b, &MatchOptions::default(), None).unwrap_err();
        assert!(matches!(err, StereoError::SizeMismatch { .. }));
    }

    #[test]
    fn flat_images_give_no_disparity() {
        let a = GreyImage::filled(40, 20, 90.0);
        let disp = match_rectified(
            &a,
            &a,
            &MatchOptions {
                max_disparity: 8,
                ..Default::default()
            },
            None,
        )
        .unwrap();
        assert!(disp.data.iter().all(|d| d.is_infinite()));
    }
}
