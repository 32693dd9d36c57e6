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
//! The matched signal is, by default, the horizontal Sobel derivative clipped to ±2
//! grey levels per pixel (OpenCV's block-matcher prefilter, with a much lower cap):
//! clipping keeps the occluding contour, usually the strongest edge in a window, from
//! dominating the correlation, which halves the errors next to depth edges on the
//! Middlebury pairs. [`MatchOptions::textured_surface`] instead correlates grey levels,
//! which is more precise below a pixel on a textured body. Windows are
//! *shiftable* along the row (Fusiello et al. 1997's multiple windows, in max form): the
//! score of (x, y, d) is the best NCC among the windows centred within `window_shift`
//! pixels on the same row, so that near a depth edge one window can lie on a single
//! surface. (Shifting across rows as well was measured: more coverage, but more errors
//! and a third more time.)
//!
//! Decisions per pixel: winner-take-all over the allowed disparities; parabola through
//! the NCC at d−1, d, d+1 for the sub-pixel offset; rejection when the window's grey-level
//! standard deviation is below `min_texture`, when the best NCC is below `min_ncc`, when
//! the winner is at the end of the search range, when another disparity (not adjacent
//! to the winner) scores almost as well (uniqueness), or when the right image's own
//! winner-take-all does not map back (left–right consistency); finally small connected
//! patches that disagree with their surroundings (speckles) are removed.
//!
//! Layout: per left pixel the disparities are contiguous (the right rows are stored
//! reversed and padded so that R(x − d) is contiguous in d), so every inner loop runs
//! over disparities in vectors of 8 lanes; the band kernel is compiled a second time
//! for AVX2 and chosen at run time.

use rayon::prelude::*;

use super::{DisparityMap, GreyImage, StereoError};

/// Grey level subtracted before correlating (keeps products small and exact).
const GREY_OFFSET: f32 = 128.0;
/// Fewest rows per parallel band; each band re-initialises its column sums (2r+1 rows).
const MIN_BAND_ROWS: usize = 16;
/// Bands per worker thread (a little slack for load balance).
const BANDS_PER_THREAD: usize = 4;
/// NCC value meaning "not evaluated".
const NO_SCORE: f32 = -2.0;
/// Largest window radius for which all window sums stay exact in `f32`.
/// The largest correlation-window half-size, pixels.
pub const MAX_RADIUS: usize = 7;

/// The largest shiftable-window radius, pixels.
pub const MAX_SHIFT: usize = 16;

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
    /// Smallest standard deviation of the matched signal (grey levels, or grey levels per
    /// pixel with the prefilter) in the left window. Default 0.5.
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
    /// Shiftable windows along the row: the score of (x, y, d) is the best NCC of the
    /// windows centred on (x ± s, y), s ≤ this many pixels, so that next to a depth edge
    /// (across which the disparity jumps along the row) some window lies on one surface
    /// only: less "foreground fattening". 0 disables. Default 1.
    pub window_shift: usize,
    /// When > 0, match the horizontal Sobel derivative (scaled by 1/4, i.e. grey levels
    /// per pixel) clipped to ±this value instead of the grey levels, as OpenCV's block
    /// matcher does (`preFilterCap`); 0 matches grey levels. Default 2 (a nearly
    /// ternary edge signal, which gave the fewest errors next to depth edges on the
    /// Middlebury pairs).
    pub prefilter_cap: f32,
    /// Smooth both images with the 3×3 binomial kernel before matching (suppresses
    /// sensor noise and JPEG artefacts; improves sub-pixel precision on fine texture).
    /// Default false.
    pub presmooth: bool,
    /// Uniqueness margin u: a winner with cost c = 1 − NCC is rejected when another
    /// disparity (not adjacent to it) costs less than c (1 + u). Default 0.1; 0 disables.
    pub uniqueness: f32,
}

impl MatchOptions {
    /// Checks every field's range; the error names the field (`min_ncc`, …).
    pub fn validate(&self) -> Result<(), StereoError> {
        let bad =
            |option: &'static str, message: String| Err(StereoError::BadOption { option, message });
        if self.window_radius == 0 || self.window_radius > MAX_RADIUS {
            return bad(
                "window_radius",
                format!("{} is outside 1..={MAX_RADIUS}", self.window_radius),
            );
        }
        if self.max_disparity < self.min_disparity {
            return bad(
                "max_disparity",
                format!(
                    "{} is below min_disparity {}",
                    self.max_disparity, self.min_disparity
                ),
            );
        }
        if !(-1.0..=1.0).contains(&self.min_ncc) {
            return bad("min_ncc", format!("{} is outside −1…1", self.min_ncc));
        }
        if !(self.min_texture.is_finite() && self.min_texture >= 0.0) {
            return bad(
                "min_texture",
                format!("{} is not a number ≥ 0", self.min_texture),
            );
        }
        if !(self.uniqueness.is_finite() && (0.0..1.0).contains(&self.uniqueness)) {
            return bad(
                "uniqueness",
                format!("{} is outside [0, 1)", self.uniqueness),
            );
        }
        if self.window_shift > MAX_SHIFT {
            return bad(
                "window_shift",
                format!("{} is above {MAX_SHIFT}", self.window_shift),
            );
        }
        if !(self.prefilter_cap.is_finite() && self.prefilter_cap >= 0.0) {
            return bad(
                "prefilter_cap",
                format!("{} is not a number ≥ 0", self.prefilter_cap),
            );
        }
        if self.lr_tolerance.is_nan()
            || !(self.speckle_range.is_finite() && self.speckle_range >= 0.0)
        {
            return bad(
                "lr_tolerance",
                "the left-right tolerance and the speckle range must be numbers".into(),
            );
        }
        Ok(())
    }

    /// For captures of a densely textured surface (a body with a painted or printed
    /// pattern, as in the paper): grey-level NCC on 7×7 centred windows, which keeps the
    /// best sub-pixel precision (depth precision is what a 1 cm surface target needs),
    /// with a stricter uniqueness margin and texture threshold.
    pub fn textured_surface() -> Self {
        MatchOptions {
            window_radius: 3,
            min_texture: 2.0,
            uniqueness: 0.5,
            window_shift: 0,
            prefilter_cap: 0.0,
            presmooth: true,
            ..MatchOptions::default()
        }
    }
}

impl Default for MatchOptions {
    fn default() -> Self {
        MatchOptions {
            window_radius: 4,
            min_disparity: 0,
            max_disparity: 64,
            min_ncc: 0.5,
            min_texture: 0.5,
            lr_tolerance: 1.0,
            speckle_size: 100,
            speckle_range: 1.0,
            subpixel: true,
            uniqueness: 0.1,
            window_shift: 1,
            prefilter_cap: 2.0,
            presmooth: false,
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
    options.validate()?;
    let range = i64::from(options.max_disparity) - i64::from(options.min_disparity) + 1;
    if range > w as i64 {
        return Err(StereoError::BadOption {
            option: "max_disparity",
            message: format!(
                "a range of {range} disparities ({}..={}) exceeds the image width {w}",
                options.min_disparity, options.max_disparity
            ),
        });
    }
    let r = options.window_radius;
    let mut out = vec![f32::INFINITY; w * h];
    if w <= 2 * r || h <= 2 * r {
        return Ok(DisparityMap {
            width: w,
            height: h,
            data: out,
        });
    }
    let smoothed;
    let (left, right) = if options.presmooth {
        smoothed = rayon::join(|| binomial_3x3(left), || binomial_3x3(right));
        (&smoothed.0, &smoothed.1)
    } else {
        (left, right)
    };
    let (lc, rc) = if options.prefilter_cap > 0.0 {
        rayon::join(
            || sobel_x_clipped(left, options.prefilter_cap),
            || sobel_x_clipped(right, options.prefilter_cap),
        )
    } else {
        (
            left.data.iter().map(|v| v.round() - GREY_OFFSET).collect(),
            right.data.iter().map(|v| v.round() - GREY_OFFSET).collect(),
        )
    };
    let ((sum_l, inv_l), (sum_r, inv_r)) = rayon::join(
        || window_stats(&lc, w, h, r, options.min_texture),
        || window_stats(&rc, w, h, r, 0.0),
    );
    let geometry = Geometry::new(w, options.min_disparity, options.max_disparity);
    // Right-image rows reversed and zero-padded, so that for left x the values at
    // x − d, d = dmin + k, are contiguous and increasing in k (see `Geometry::base`).
    let rev = |img: &[f32]| -> Vec<f32> {
        let mut outp = vec![0.0f32; h * geometry.padded];
        for y in 0..h {
            for x in 0..w {
                outp[y * geometry.padded + geometry.index_of_right(x)] = img[y * w + x];
            }
        }
        outp
    };
    let ctx = Context {
        w,
        h,
        r,
        n: ((2 * r + 1) * (2 * r + 1)) as f32,
        g: geometry,
        lc: &lc,
        rc_rev: rev(&rc),
        sum_l: &sum_l,
        inv_l: &inv_l,
        sum_r_rev: rev(&sum_r),
        inv_r_rev: rev(&inv_r),
        bounds,
        options,
    };
    // Few, tall bands: each pays 2r+1 rows of column-sum set-up. The split does not
    // change the result (exact sums).
    let band_rows = h
        .div_ceil(BANDS_PER_THREAD * rayon::current_num_threads())
        .max(MIN_BAND_ROWS);
    out.par_chunks_mut(band_rows * w)
        .enumerate()
        .for_each(|(band, out_band)| ctx.band(band * band_rows, band_rows, out_band));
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

/// Index arithmetic of the padded, reversed right rows.
#[derive(Debug, Clone, Copy)]
struct Geometry {
    w: usize,
    dmin: i32,
    nd: usize,
    /// `nd` rounded up to a multiple of [`LANES`]: the per-pixel stride of the score
    /// and column-sum buffers (the extra disparities are computed, never chosen).
    stride: usize,
    pad: usize,
    padded: usize,
}

impl Geometry {
    fn new(w: usize, dmin: i32, dmax: i32) -> Self {
        let nd = (dmax - dmin + 1) as usize;
        let stride = nd.div_ceil(LANES) * LANES;
        let pad = dmin.unsigned_abs().max(dmax.unsigned_abs()) as usize + 1 + (stride - nd);
        Geometry {
            w,
            dmin,
            nd,
            stride,
            pad,
            padded: w + 2 * pad,
        }
    }
    /// Position of right pixel `xr` in a reversed padded row.
    fn index_of_right(&self, xr: usize) -> usize {
        self.w - 1 - xr + self.pad
    }
    /// Position of right pixel `x − dmin` (k = 0) for left pixel `x`; `x − d` for
    /// d = dmin + k is at `base + k`.
    fn base(&self, x: usize) -> usize {
        (self.w as i64 - 1 - x as i64 + i64::from(self.dmin) + self.pad as i64) as usize
    }
}

struct Context<'a> {
    w: usize,
    h: usize,
    r: usize,
    n: f32,
    g: Geometry,
    lc: &'a [f32],
    rc_rev: Vec<f32>,
    sum_l: &'a [f32],
    inv_l: &'a [f32],
    sum_r_rev: Vec<f32>,
    inv_r_rev: Vec<f32>,
    bounds: Option<&'a DisparityBounds>,
    options: &'a MatchOptions,
}

impl Context<'_> {
    #[inline(always)]
    /// Adds `sign ·` row `yy`'s products L(x) R(x − d) to the column sums.
    fn add_row(&self, col: &mut [f32], yy: usize, sign: f32) {
        let nd = self.g.stride;
        let lrow = &self.lc[yy * self.w..(yy + 1) * self.w];
        let rrow = &self.rc_rev[yy * self.g.padded..(yy + 1) * self.g.padded];
        for (x, &l) in lrow.iter().enumerate() {
            let l = sign * l;
            let base = self.g.base(x);
            let c = &mut col[x * nd..(x + 1) * nd];
            for (c8, r8) in c
                .chunks_exact_mut(LANES)
                .zip(rrow[base..base + nd].chunks_exact(LANES))
            {
                if let (Ok(c8), Ok(r8)) = (c8.try_into(), r8.try_into()) {
                    add_scaled(c8, l, r8);
                }
            }
        }
    }

    /// Adds row `y_in`'s products and removes row `y_out`'s in one pass (exact: all
    /// terms are integers below 2²⁴).
    #[inline(always)]
    fn slide_rows(&self, col: &mut [f32], y_in: usize, y_out: usize) {
        let nd = self.g.stride;
        let (w, p) = (self.w, self.g.padded);
        let (l_in, l_out) = (
            &self.lc[y_in * w..(y_in + 1) * w],
            &self.lc[y_out * w..(y_out + 1) * w],
        );
        let (r_in, r_out) = (
            &self.rc_rev[y_in * p..(y_in + 1) * p],
            &self.rc_rev[y_out * p..(y_out + 1) * p],
        );
        for x in 0..w {
            let base = self.g.base(x);
            let (a, b) = (l_in[x], l_out[x]);
            let c = &mut col[x * nd..(x + 1) * nd];
            for ((c8, ri), ro) in c
                .chunks_exact_mut(LANES)
                .zip(r_in[base..base + nd].chunks_exact(LANES))
                .zip(r_out[base..base + nd].chunks_exact(LANES))
            {
                if let (Ok(c8), Ok(ri), Ok(ro)) = (c8.try_into(), ri.try_into(), ro.try_into()) {
                    slide_lanes(c8, a, ri, b, ro);
                }
            }
        }
    }

    /// Disparity index range allowed at left pixel `i` (empty when lo > hi).
    #[inline(always)]
    fn allowed(&self, i: usize) -> (usize, usize) {
        let nd = self.g.nd;
        match self.bounds {
            None => (0, nd - 1),
            Some(b) => {
                let lo = (b.min[i] - self.g.dmin as f32).ceil().max(0.0);
                let hi = (b.max[i] - self.g.dmin as f32).floor().min((nd - 1) as f32);
                if lo <= hi {
                    (lo as usize, hi as usize)
                } else {
                    (1, 0)
                }
            }
        }
    }

    /// One band of rows, compiled for AVX2 when the CPU has it (same results: no
    /// fused or reordered arithmetic is introduced, only wider vectors).
    fn band(&self, y_begin: usize, band_rows: usize, out_band: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            unsafe { self.band_avx2(y_begin, band_rows, out_band) };
            return;
        }
        self.band_generic(y_begin, band_rows, out_band);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn band_avx2(&self, y_begin: usize, band_rows: usize, out_band: &mut [f32]) {
        self.band_generic(y_begin, band_rows, out_band);
    }

    #[inline(always)]
    fn band_generic(&self, y_begin: usize, band_rows: usize, out_band: &mut [f32]) {
        let (w, h, r, nd) = (self.w, self.h, self.r, self.g.stride);
        let shift = self.options.window_shift;
        let y_end = (y_begin + band_rows).min(h);
        // Rows where a window fits.
        let first = y_begin.max(r);
        let last = (y_end - 1).min(h - 1 - r);
        if first > last {
            return;
        }
        let mut col = vec![0.0f32; nd * w];
        let mut raw = vec![NO_SCORE; if shift > 0 { nd * w } else { 0 }];
        let mut scores = vec![NO_SCORE; nd * w];
        let mut acc = vec![0.0f32; nd];
        let mut right_val = vec![NO_SCORE; self.g.padded];
        let mut right_k = vec![u32::MAX; self.g.padded];
        let mut left_k = vec![u32::MAX; w];
        for y in first..=last {
            if y == first {
                for yy in y - r..=y + r {
                    self.add_row(&mut col, yy, 1.0);
                }
            } else {
                self.slide_rows(&mut col, y + r, y - r - 1);
            }
            if shift == 0 {
                self.score_row(y, &col, &mut acc, &mut scores);
            } else {
                self.score_row(y, &col, &mut acc, &mut raw);
                // Shiftable window along the row: best score of the windows centred
                // within ± shift pixels.
                for x in 0..w {
                    let d = &mut scores[x * nd..(x + 1) * nd];
                    d.copy_from_slice(&raw[x * nd..(x + 1) * nd]);
                    for xx in x.saturating_sub(shift)..=(x + shift).min(w - 1) {
                        if xx == x {
                            continue;
                        }
                        let src = &raw[xx * nd..(xx + 1) * nd];
                        for (a8, b8) in d.chunks_exact_mut(LANES).zip(src.chunks_exact(LANES)) {
                            if let (Ok(a8), Ok(b8)) = (a8.try_into(), b8.try_into()) {
                                max_into(a8, b8);
                            }
                        }
                    }
                }
            }
            self.winners(y, &scores, &mut left_k, &mut right_val, &mut right_k);
            let out_row = &mut out_band[(y - y_begin) * w..(y - y_begin + 1) * w];
            self.decide_row(&scores, &left_k, &right_k, y * w, out_row);
        }
    }

    /// NCC of every (x, d) of row `y` from the column sums `col` (NO_SCORE where not
    /// evaluated).
    #[inline(always)]
    fn score_row(&self, y: usize, col: &[f32], acc: &mut [f32], score: &mut [f32]) {
        let (w, r, nd) = (self.w, self.r, self.g.stride);
        let row = y * w;
        let sr = &self.sum_r_rev[y * self.g.padded..(y + 1) * self.g.padded];
        let ir = &self.inv_r_rev[y * self.g.padded..(y + 1) * self.g.padded];
        score.fill(NO_SCORE);
        acc.fill(0.0);
        for xx in 0..2 * r {
            for (a, c) in acc.iter_mut().zip(&col[xx * nd..(xx + 1) * nd]) {
                *a += c;
            }
        }
        for x in r..w - r {
            // acc = Σ col[x − r ..= x + r]
            let enter = &col[(x + r) * nd..(x + r + 1) * nd];
            if x > r {
                let leave = &col[(x - r - 1) * nd..(x - r) * nd];
                for ((a8, e8), l8) in acc
                    .chunks_exact_mut(LANES)
                    .zip(enter.chunks_exact(LANES))
                    .zip(leave.chunks_exact(LANES))
                {
                    if let (Ok(a8), Ok(e8), Ok(l8)) = (a8.try_into(), e8.try_into(), l8.try_into())
                    {
                        add_difference(a8, e8, l8);
                    }
                }
            } else {
                for (a, e) in acc.iter_mut().zip(enter) {
                    *a += e;
                }
            }
            let il = self.inv_l[row + x];
            let (lo, hi) = self.allowed(row + x);
            if il == 0.0 || lo > hi {
                continue;
            }
            let sl = self.sum_l[row + x];
            let base = self.g.base(x);
            let n = self.n;
            let s = &mut score[x * nd..(x + 1) * nd];
            for (((sk, &ak), &srk), &irk) in s[lo..=hi]
                .iter_mut()
                .zip(&acc[lo..=hi])
                .zip(&sr[base + lo..=base + hi])
                .zip(&ir[base + lo..=base + hi])
            {
                let v = (n * ak - sl * srk) * il * irk;
                *sk = if irk > 0.0 { v } else { NO_SCORE };
            }
        }
    }

    /// Winner-take-all of row `y`: left winners per x, right winners scattered per
    /// right pixel.
    #[inline(always)]
    fn winners(
        &self,
        y: usize,
        scores: &[f32],
        left_k: &mut [u32],
        right_val: &mut [f32],
        right_k: &mut [u32],
    ) {
        let nd = self.g.stride;
        right_val.fill(NO_SCORE);
        right_k.fill(u32::MAX);
        left_k.fill(u32::MAX);
        for x in 0..self.w {
            let (lo, hi) = self.allowed(y * self.w + x);
            if lo > hi {
                continue;
            }
            let s = &scores[x * nd..(x + 1) * nd];
            let (kbest, vbest) = lane_argmax(&s[lo..=hi]);
            if vbest <= NO_SCORE {
                continue;
            }
            left_k[x] = (lo + kbest) as u32;
            let base = self.g.base(x);
            let rv = &mut right_val[base + lo..=base + hi];
            let rk = &mut right_k[base + lo..=base + hi];
            for (j, ((&v, rvj), rkj)) in s[lo..=hi].iter().zip(rv).zip(rk).enumerate() {
                let take = v > *rvj;
                *rvj = if take { v } else { *rvj };
                *rkj = if take { (lo + j) as u32 } else { *rkj };
            }
        }
    }

    #[inline(always)]
    fn decide_row(
        &self,
        score: &[f32],
        left_k: &[u32],
        right_k: &[u32],
        row: usize,
        out_row: &mut [f32],
    ) {
        let nd = self.g.stride;
        let o = self.options;
        for (x, &k) in left_k.iter().enumerate() {
            if k == u32::MAX {
                continue;
            }
            let k = k as usize;
            let s = &score[x * nd..(x + 1) * nd];
            let best = s[k];
            let (lo, hi) = self.allowed(row + x);
            if best < o.min_ncc || k == lo || k == hi {
                continue;
            }
            if o.lr_tolerance >= 0.0 {
                let kr = right_k[self.g.base(x) + k];
                if kr == u32::MAX || (kr as f32 - k as f32).abs() > o.lr_tolerance {
                    continue;
                }
            }
            if o.uniqueness > 0.0 {
                // Cost 1 − NCC of the best candidate away from the winner's neighbours.
                let below = if k >= lo + 2 {
                    lane_max(&s[lo..k - 1])
                } else {
                    NO_SCORE
                };
                let above = if k + 2 <= hi {
                    lane_max(&s[k + 2..=hi])
                } else {
                    NO_SCORE
                };
                let other = below.max(above);
                if 1.0 - other < (1.0 - best) * (1.0 + o.uniqueness) {
                    continue;
                }
            }
            let mut disparity = (self.g.dmin + k as i32) as f32;
            if o.subpixel {
                let (a, c) = (s[k - 1], s[k + 1]);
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
}

/// The image convolved with the 3×3 binomial kernel (1 2 1)ᵀ(1 2 1)/16; the border
/// rows and columns are kept.
fn binomial_3x3(img: &GreyImage) -> GreyImage {
    let (w, h) = (img.width, img.height);
    let mut out = img.clone();
    if w < 3 || h < 3 {
        return out;
    }
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let at = |dx: usize, dy: usize| img.data[(y + dy - 1) * w + x + dx - 1];
            let top = at(0, 0) + 2.0 * at(1, 0) + at(2, 0);
            let mid = at(0, 1) + 2.0 * at(1, 1) + at(2, 1);
            let bottom = at(0, 2) + 2.0 * at(1, 2) + at(2, 2);
            out.data[y * w + x] = (top + 2.0 * mid + bottom) / 16.0;
        }
    }
    out
}

/// Horizontal Sobel derivative of the rounded grey levels, clipped to ±`cap` and
/// rounded (integers, so window sums stay exact). Clipping bounds the weight a strong
/// edge (typically the occluding contour itself) has in a window.
fn sobel_x_clipped(img: &GreyImage, cap: f32) -> Vec<f32> {
    let (w, h) = (img.width, img.height);
    let g: Vec<f32> = img.data.iter().map(|v| v.round()).collect();
    let mut out = vec![0.0f32; w * h];
    if w < 3 || h < 3 {
        return out;
    }
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let at = |dx: usize, dy: usize| g[(y + dy - 1) * w + x + dx - 1];
            let v = (at(2, 0) - at(0, 0)) + 2.0 * (at(2, 1) - at(0, 1)) + (at(2, 2) - at(0, 2));
            out[y * w + x] = (v / 4.0).round().clamp(-cap, cap);
        }
    }
    out
}

/// Lanes of the vectorisable reductions below.
const LANES: usize = 8;

/// `c += l r`, one vector of lanes (separate references let the compiler vectorise).
#[inline(always)]
fn add_scaled(c: &mut [f32; LANES], l: f32, r: &[f32; LANES]) {
    for i in 0..LANES {
        c[i] += l * r[i];
    }
}

/// `c += a ri − b ro`, one vector of lanes.
#[inline(always)]
fn slide_lanes(c: &mut [f32; LANES], a: f32, ri: &[f32; LANES], b: f32, ro: &[f32; LANES]) {
    for i in 0..LANES {
        c[i] += a * ri[i] - b * ro[i];
    }
}

/// `a += e − l`, one vector of lanes.
#[inline(always)]
fn add_difference(a: &mut [f32; LANES], e: &[f32; LANES], l: &[f32; LANES]) {
    for i in 0..LANES {
        a[i] += e[i] - l[i];
    }
}

/// `a = max(a, b)`, one vector of lanes.
#[inline(always)]
fn max_into(a: &mut [f32; LANES], b: &[f32; LANES]) {
    for i in 0..LANES {
        a[i] = if b[i] > a[i] { b[i] } else { a[i] };
    }
}

/// Largest value of a slice (`NO_SCORE` when empty), in a form that vectorises.
#[inline(always)]
fn lane_max(v: &[f32]) -> f32 {
    let mut m = [NO_SCORE; LANES];
    let chunks = v.chunks_exact(LANES);
    let rest = chunks.remainder();
    for c in chunks {
        for i in 0..LANES {
            m[i] = if c[i] > m[i] { c[i] } else { m[i] };
        }
    }
    let mut best = rest.iter().copied().fold(NO_SCORE, f32::max);
    for x in m {
        best = best.max(x);
    }
    best
}

/// Index and value of the first largest element (index 0 and `NO_SCORE` when all are
/// `NO_SCORE`), vectorisable.
#[inline(always)]
fn lane_argmax(v: &[f32]) -> (usize, f32) {
    let mut m = [NO_SCORE; LANES];
    let mut at = [0u32; LANES];
    let chunks = v.chunks_exact(LANES);
    let rest = chunks.remainder();
    for (ci, c) in chunks.enumerate() {
        for i in 0..LANES {
            let take = c[i] > m[i];
            m[i] = if take { c[i] } else { m[i] };
            at[i] = if take { (ci * LANES + i) as u32 } else { at[i] };
        }
    }
    let mut best = (0usize, NO_SCORE);
    let mut consider = |k: usize, val: f32| {
        if val > best.1 || (val == best.1 && k < best.0) {
            best = (k, val);
        }
    };
    for i in 0..LANES {
        if m[i] > NO_SCORE {
            consider(at[i] as usize, m[i]);
        }
    }
    let offset = v.len() - rest.len();
    for (i, &val) in rest.iter().enumerate() {
        if val > NO_SCORE {
            consider(offset + i, val);
        }
    }
    best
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

    #[test]
    fn absurd_ranges_are_rejected() {
        let a = GreyImage::filled(40, 20, 90.0);
        for (min_disparity, max_disparity) in [(0, 1_000_000), (5, 2), (-30, 30)] {
            let o = MatchOptions {
                min_disparity,
                max_disparity,
                ..Default::default()
            };
            let err = match_rectified(&a, &a, &o, None).unwrap_err();
            assert!(matches!(err, StereoError::BadOption { .. }), "{err}");
        }
    }
}
