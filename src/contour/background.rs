//! Foreground masks from static cameras by background estimation, with shadows told
//! apart from the body.
//!
//! # Method
//!
//! **Statistics.** Up to [`BackgroundOptions::samples`] frames of one camera, evenly
//! spread over the sequence ([`sample_indices`]), give every pixel and colour channel a
//! robust background value and noise level: the median over the samples and the median
//! absolute deviation (MAD) scaled by 1.4826, so that it estimates a Gaussian's σ. Both
//! ignore a minority of samples in which something else covers the pixel: where the
//! subject covers a pixel in fewer than half of the samples, the median is the
//! background. Samples may carry an exclusion mask (non-zero where the subject probably
//! is, e.g. the predicted silhouette of the model, dilated); excluded samples do not
//! enter the pixel's statistics, so that a body part that stays put in most frames does
//! not become background. A pixel left with fewer than [`BackgroundOptions::min_samples`]
//! non-excluded samples falls back to the statistics of all its samples and is marked
//! *unknown* ([`Background::unknown`]). Its statistics then describe what the exclusion
//! masks put there in every sample, the body, so the test is inverted there: an unknown
//! pixel is foreground when it is within the threshold of its statistics (it looks as
//! the body usually looks there) and background otherwise (the body has left and shows
//! a background never seen, or another part of the body passes). Without exclusion
//! masks no pixel is unknown. An unknown pixel is weak evidence: the caller may weigh it
//! so. Where the exclusion masks' margin around a body part that never moved covers
//! background in every sample, that margin is unknown and matches: it is foreground.
//!
//! **Classification** ([`Background::foreground`]). A pixel's distance to the background
//! is measured in units of its own noise: `D² = Σ_c ((I_c − E_c) / σ_c)²` over the three
//! channels, with `σ_c² = s_c² + floor²` (`s_c` the measured spread, `floor` the
//! [`BackgroundOptions::noise_floor`], which covers quantisation and compression: a pixel
//! that never changed in the samples has `s_c = 0`). `D` is the Mahalanobis distance of a
//! diagonal Gaussian, so the threshold [`BackgroundOptions::threshold`] is a number of
//! standard deviations whatever the pixel's brightness or texture. A pixel beyond it is
//! foreground unless it is a **shadow**: the brightness/chromaticity distortion test of
//! Horprasert, Harwood & Davis (ICCV'99 Frame-Rate workshop, 1999) writes the pixel as
//! `I = α E + r`, with `α` (the brightness distortion) the least-squares scale of the
//! background colour `E` (noise-weighted) and `r` what is left (the chromaticity
//! distortion). A shadow darkens the background by a bounded ratio
//! (`shadow_min_ratio ≤ α ≤ shadow_max_ratio`) and keeps its chromaticity: `r` within
//! [`BackgroundOptions::shadow_chroma`] standard deviations of the noise or within
//! [`BackgroundOptions::shadow_angle`] of the background's
//! colour direction (the angle allows the slight hue change of a shadow lit by ambient
//! light, where the noise is small against the brightness). Pixels darker than the ratio
//! bound are foreground: a shadow does not make a surface black.
//!
//! **Cleanup**, with `imageproc`'s morphology and connected components: an opening
//! (removes speckle), a closing (joins a limb cut by a thin misclassified band), holes
//! filled (background regions not connected to the image border;
//! [`BackgroundOptions::max_hole_area`]), then components smaller than
//! [`BackgroundOptions::min_area`] dropped. [`Background::foreground_near`] further keeps
//! only the components that overlap a prior region (the predicted silhouette, dilated),
//! which drops other people and objects that move.
//!
//! # Assumptions
//!
//! * Static cameras and a static scene apart from the subject (and its shadows); the
//!   lighting and the camera's exposure do not change over the samples.
//! * The subject moves: every pixel shows the background in more than half of its
//!   (non-excluded) samples.
//!
//! # Failure modes
//!
//! * A subject that stays within a small region (balancing, standing, turning on the
//!   spot) covers its trunk's pixels in most samples: without exclusion masks the trunk
//!   is background, and where the median holds the body while a frame shows the room, a
//!   "ghost" is foreground. Exclusion masks are what make such captures work.
//! * A body part that never moves (a standing foot) is in the median: without exclusion
//!   masks it is background, missing from the masks. With exclusion masks that cover it
//!   in every sample it is unknown and found by the inverted test, together with the
//!   exclusion's margin around it (background that matches its never-changing
//!   statistics): a blob larger than the part, by up to that margin.
//! * Body colours like the background's (dark clothes on a dark floor) are background;
//!   a body part darker than the background with the same hue (black shorts in front of
//!   a dark grey platform, skin in front of a beige wall) passes for a shadow. Holes
//!   this leaves inside the silhouette are filled; where it reaches the outline, the
//!   outline is cut.
//! * Shadows darker than `shadow_min_ratio`, or lit by a light of another colour, are
//!   foreground; so are reflections and moving objects other than the subject (use
//!   [`Background::foreground_near`] with a prior).
//! * A change of exposure, white balance or lighting during the sequence makes large
//!   regions foreground; so does light the subject reflects onto its surroundings.
//!
//! Hand-written: no maintained Rust crate estimates background statistics with shadow
//! handling. The `opencv` crate binds OpenCV's MOG2/KNN subtractors (a C++ library to
//! install, and adaptive models that learn the subject into the background when it
//! stays still), and `scirs2-vision`'s background models work on single-channel images
//! (no chromaticity to tell a shadow by). A median and a MAD per pixel, a colour test
//! and `imageproc`'s morphology are all this needs.

use image::{GrayImage, Luma, RgbImage};
use imageproc::distance_transform::Norm;
use imageproc::region_labelling::{Connectivity, connected_components};
use rayon::prelude::*;

/// Consistency constant of the MAD: `1.4826 · MAD` estimates σ for Gaussian noise.
const MAD_TO_SIGMA: f32 = 1.4826;

/// Tunables of [`Background::estimate`] and [`Background::foreground`]. `samples`,
/// `downsample` and `min_samples` act when the background is estimated (a background
/// keeps its reduction factor); the others when a frame is classified, so one
/// background serves several settings.
#[derive(Debug, Clone)]
pub struct BackgroundOptions {
    /// At most this many frames enter the statistics, evenly spread over the frames
    /// given (first and last included). Default 40. Memory: the caller holds the sampled
    /// frames (40 × 6.3 MB at 1088 × 1920); the statistics add 24 bytes a pixel (50 MB).
    pub samples: usize,
    /// Statistics and classification on images reduced by this factor (box average of
    /// `downsample × downsample` pixels); the mask is brought back to full resolution by
    /// pixel repetition, so its outline is `downsample` pixels coarse. Default 1 (full
    /// resolution, affordable at 1088 × 1920: see BENCHMARKS.md).
    pub downsample: u32,
    /// A pixel with fewer non-excluded samples than this uses all its samples and is
    /// marked unknown. Default 1: any sample that saw the background beats the fallback,
    /// whose median is probably the body (the spread of one or two samples is no
    /// measure: the noise floor stands in for it).
    pub min_samples: usize,
    /// Foreground threshold: the noise-weighted distance `D` to the background, in
    /// standard deviations of the pixel's own noise. Default 5 (D² is χ² with 3 degrees
    /// of freedom for Gaussian noise: P(D > 5) ≈ 10⁻⁵; real noise has heavier tails,
    /// which the opening cleans up).
    pub threshold: f32,
    /// Noise floor, grey levels (0–255), added in quadrature to every measured spread:
    /// quantisation and compression noise that samples of a static pixel may not show
    /// (on compressed 8-bit video the MAD of a static pixel is 0 or 1 grey level, so the
    /// floor sets the threshold of most pixels). Default 2.5.
    pub noise_floor: f32,
    /// Shadows are told apart from the body. Default true.
    pub shadows: bool,
    /// A shadow darkens the background to at least this fraction of its brightness.
    /// Default 0.5 (as OpenCV's MOG2 `shadowThreshold`).
    pub shadow_min_ratio: f32,
    /// A shadow darkens the background to at most this fraction of its brightness.
    /// Default 1.0 (any darkening; a brighter pixel is never a shadow).
    pub shadow_max_ratio: f32,
    /// A shadow's colour is within this angle (degrees) of the background colour's
    /// direction in RGB, or within `shadow_chroma`. Default 2 (skin in front of a warm
    /// beige wall, darker by 0.6, differs from it by 3–4°).
    pub shadow_angle: f32,
    /// A shadow's chromaticity distortion (what is left of the pixel once the background
    /// colour is scaled to it: two degrees of freedom) is within this many standard
    /// deviations of the pixel's noise, or within `shadow_angle`. Default 3 (for
    /// Gaussian noise 99 % of a shadow's pixels pass; the opening removes the rest).
    pub shadow_chroma: f32,
    /// Radius (pixels at full resolution, in the L1 metric: a diamond) of the opening
    /// that removes speckle. `imageproc`'s L1 morphology is two passes of a distance
    /// transform; its Euclidean one costs about 0.25 s a frame at 1088 × 1920.
    /// Default 2.
    pub open_radius: u8,
    /// Radius (pixels at full resolution, L1 metric) of the closing that joins fragments.
    /// Default 4.
    pub close_radius: u8,
    /// Holes (background regions not connected to the image border) of at most this many
    /// pixels are filled; `None` fills every hole, `Some(0)` none. Default `None`: a
    /// closed hole is no silhouette contour, and a hole left by a body part passing for
    /// background would read as "the body is not here".
    pub max_hole_area: Option<u64>,
    /// Components (8-connected) smaller than this fraction of the image's area are
    /// dropped. Default 0.0005 (1,044 pixels at 1088 × 1920).
    pub min_area: f64,
}

impl Default for BackgroundOptions {
    fn default() -> Self {
        BackgroundOptions {
            samples: 40,
            downsample: 1,
            min_samples: 1,
            threshold: 5.0,
            noise_floor: 2.5,
            shadows: true,
            shadow_min_ratio: 0.5,
            shadow_max_ratio: 1.0,
            shadow_angle: 2.0,
            shadow_chroma: 3.0,
            open_radius: 2,
            close_radius: 4,
            max_hole_area: None,
            min_area: 0.0005,
        }
    }
}

/// Why a background could not be estimated or applied.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BackgroundError {
    #[error("no frames to estimate the background from")]
    NoFrames,
    #[error("frame {index} is {found:?} pixels (width, height), frame 0 is {expected:?}")]
    FrameSize {
        index: usize,
        expected: (u32, u32),
        found: (u32, u32),
    },
    #[error("{masks} exclusion masks for {frames} frames: one mask per frame")]
    ExcludeCount { frames: usize, masks: usize },
    #[error("exclusion mask {index} is {found:?} pixels (width, height), the frames {expected:?}")]
    ExcludeSize {
        index: usize,
        expected: (u32, u32),
        found: (u32, u32),
    },
    #[error("the image is {found:?} pixels (width, height), the background {expected:?}")]
    ImageSize {
        expected: (u32, u32),
        found: (u32, u32),
    },
    #[error("the prior mask is {found:?} pixels (width, height), the background {expected:?}")]
    PriorSize {
        expected: (u32, u32),
        found: (u32, u32),
    },
    #[error("background option {name} is {value}: {why}")]
    Option {
        name: &'static str,
        value: String,
        why: &'static str,
    },
}

/// Indices of the frames that enter the statistics: all of `count` when
/// `count ≤ samples`, else `samples` indices evenly spread, the first and the last frame
/// included. A caller that decodes frames itself decodes only these.
pub fn sample_indices(count: usize, samples: usize) -> Vec<usize> {
    if count <= samples {
        return (0..count).collect();
    }
    if samples <= 1 {
        return vec![0; samples.min(count)];
    }
    (0..samples)
        .map(|i| (i * (count - 1) + (samples - 1) / 2) / (samples - 1))
        .collect()
}

/// A camera's background: per pixel and channel the median over the samples and the
/// robust spread, at the resolution of the statistics.
#[derive(Debug, Clone)]
pub struct Background {
    /// Full-resolution size (width, height).
    size: (u32, u32),
    /// Reduction factor of the statistics.
    factor: u32,
    /// Size of the statistics (width, height).
    reduced: (u32, u32),
    /// Median per channel, row-major at the reduced size.
    median: Vec<[f32; 3]>,
    /// 1.4826 · MAD per channel (no floor), row-major at the reduced size.
    spread: Vec<[f32; 3]>,
    /// Pixels with too few non-excluded samples.
    unknown: Vec<bool>,
    /// Number of samples used.
    samples: usize,
}

/// The three classes of a pixel before cleanup.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Class {
    Background,
    Shadow,
    Foreground,
}

fn check_options(options: &BackgroundOptions) -> Result<(), BackgroundError> {
    let bad = |name, value: String, why| Err(BackgroundError::Option { name, value, why });
    if options.samples == 0 {
        return bad("samples", "0".into(), "at least one frame is needed");
    }
    if options.downsample == 0 {
        return bad("downsample", "0".into(), "the factor is at least 1");
    }
    if !(options.threshold.is_finite() && options.threshold > 0.0) {
        return bad(
            "threshold",
            options.threshold.to_string(),
            "a positive number of standard deviations",
        );
    }
    if !(options.noise_floor.is_finite() && options.noise_floor >= 0.0) {
        return bad(
            "noise_floor",
            options.noise_floor.to_string(),
            "a non-negative number of grey levels",
        );
    }
    if !(options.shadow_min_ratio >= 0.0 && options.shadow_min_ratio <= options.shadow_max_ratio) {
        return bad(
            "shadow_min_ratio",
            options.shadow_min_ratio.to_string(),
            "between 0 and shadow_max_ratio",
        );
    }
    if !(options.shadow_angle.is_finite() && (0.0..90.0).contains(&options.shadow_angle)) {
        return bad(
            "shadow_angle",
            options.shadow_angle.to_string(),
            "degrees in [0, 90)",
        );
    }
    if !(options.shadow_chroma.is_finite() && options.shadow_chroma >= 0.0) {
        return bad(
            "shadow_chroma",
            options.shadow_chroma.to_string(),
            "a non-negative number of standard deviations",
        );
    }
    if !(options.min_area.is_finite() && options.min_area >= 0.0) {
        return bad(
            "min_area",
            options.min_area.to_string(),
            "a non-negative fraction of the image",
        );
    }
    Ok(())
}

/// `image` reduced by `f` (box average; edge blocks average what they hold).
fn reduce_rgb(image: &RgbImage, f: u32) -> RgbImage {
    if f == 1 {
        return image.clone();
    }
    let (w, h) = image.dimensions();
    let (rw, rh) = (w.div_ceil(f), h.div_ceil(f));
    RgbImage::from_fn(rw, rh, |x, y| {
        let mut sum = [0u32; 3];
        let mut n = 0u32;
        for yy in y * f..((y + 1) * f).min(h) {
            for xx in x * f..((x + 1) * f).min(w) {
                let p = image.get_pixel(xx, yy);
                for c in 0..3 {
                    sum[c] += p[c] as u32;
                }
                n += 1;
            }
        }
        image::Rgb(sum.map(|s| ((s + n / 2) / n) as u8))
    })
}

/// `mask` reduced by `f`: a reduced pixel is set when any of its pixels is.
fn reduce_mask(mask: &GrayImage, f: u32) -> GrayImage {
    if f == 1 {
        return mask.clone();
    }
    let (w, h) = mask.dimensions();
    GrayImage::from_fn(w.div_ceil(f), h.div_ceil(f), |x, y| {
        let any = (y * f..((y + 1) * f).min(h))
            .any(|yy| (x * f..((x + 1) * f).min(w)).any(|xx| mask.get_pixel(xx, yy)[0] != 0));
        Luma([if any { 255 } else { 0 }])
    })
}

/// Twice the median of `v` (reordered), exact in integers: the sum of the two middle
/// values for an even count. `v` is not empty.
fn twice_median(v: &mut [u16]) -> u16 {
    let n = v.len();
    let (below, &mut upper, _) = v.select_nth_unstable(n / 2);
    if n % 2 == 1 {
        2 * upper
    } else {
        upper + below.iter().copied().max().unwrap_or(upper)
    }
}

impl Background {
    /// Estimates the background of one static camera from its frames (at most
    /// `options.samples` of them, [`sample_indices`], enter the statistics).
    /// `exclude[k]`, when given, marks with non-zero the pixels of `frames[k]` that
    /// probably show the subject: they do not enter the statistics (see the module
    /// documentation for pixels left with too few samples).
    pub fn estimate(
        frames: &[&RgbImage],
        exclude: Option<&[&GrayImage]>,
        options: &BackgroundOptions,
    ) -> Result<Background, BackgroundError> {
        check_options(options)?;
        let first = frames.first().ok_or(BackgroundError::NoFrames)?;
        let size = first.dimensions();
        for (index, frame) in frames.iter().enumerate() {
            if frame.dimensions() != size {
                return Err(BackgroundError::FrameSize {
                    index,
                    expected: size,
                    found: frame.dimensions(),
                });
            }
        }
        if let Some(masks) = exclude {
            if masks.len() != frames.len() {
                return Err(BackgroundError::ExcludeCount {
                    frames: frames.len(),
                    masks: masks.len(),
                });
            }
            for (index, mask) in masks.iter().enumerate() {
                if mask.dimensions() != size {
                    return Err(BackgroundError::ExcludeSize {
                        index,
                        expected: size,
                        found: mask.dimensions(),
                    });
                }
            }
        }
        let f = options.downsample;
        let picked = sample_indices(frames.len(), options.samples);
        let reduced_frames: Vec<std::borrow::Cow<RgbImage>> = picked
            .iter()
            .map(|&k| {
                if f == 1 {
                    std::borrow::Cow::Borrowed(frames[k])
                } else {
                    std::borrow::Cow::Owned(reduce_rgb(frames[k], f))
                }
            })
            .collect();
        let reduced_masks: Option<Vec<std::borrow::Cow<GrayImage>>> = exclude.map(|masks| {
            picked
                .iter()
                .map(|&k| {
                    if f == 1 {
                        std::borrow::Cow::Borrowed(masks[k])
                    } else {
                        std::borrow::Cow::Owned(reduce_mask(masks[k], f))
                    }
                })
                .collect()
        });
        let (rw, rh) = reduced_frames[0].dimensions();
        let n = reduced_frames.len();
        let min_samples = options.min_samples.clamp(1, n);
        let len = rw as usize * rh as usize;
        let mut median = vec![[0.0f32; 3]; len];
        let mut spread = vec![[0.0f32; 3]; len];
        let mut unknown = vec![false; len];
        median
            .par_chunks_mut(rw as usize)
            .zip(spread.par_chunks_mut(rw as usize))
            .zip(unknown.par_chunks_mut(rw as usize))
            .enumerate()
            .for_each(|(y, ((med, spr), unk))| {
                let mut values = Vec::with_capacity(n);
                let mut deviations = Vec::with_capacity(n);
                let stride = 3 * rw as usize;
                let frame_rows: Vec<&[u8]> = reduced_frames
                    .iter()
                    .map(|im| &im.as_raw()[y * stride..(y + 1) * stride])
                    .collect();
                let mask_rows: Option<Vec<&[u8]>> = reduced_masks.as_ref().map(|ms| {
                    ms.iter()
                        .map(|m| &m.as_raw()[y * rw as usize..(y + 1) * rw as usize])
                        .collect()
                });
                for x in 0..rw as usize {
                    let kept = |k: usize| mask_rows.as_ref().is_none_or(|mr| mr[k][x] == 0);
                    let count = (0..n).filter(|&k| kept(k)).count();
                    let use_all = count < min_samples;
                    unk[x] = use_all;
                    for c in 0..3 {
                        values.clear();
                        values.extend(
                            (0..n)
                                .filter(|&k| use_all || kept(k))
                                .map(|k| frame_rows[k][3 * x + c] as u16),
                        );
                        let tm = twice_median(&mut values);
                        deviations.clear();
                        deviations.extend(values.iter().map(|&a| (2 * a).abs_diff(tm)));
                        // Deviations are in half grey levels: twice their median is four
                        // times the MAD.
                        med[x][c] = 0.5 * tm as f32;
                        spr[x][c] = MAD_TO_SIGMA * 0.25 * twice_median(&mut deviations) as f32;
                    }
                }
            });
        Ok(Background {
            size,
            factor: f,
            reduced: (rw, rh),
            median,
            spread,
            unknown,
            samples: n,
        })
    }

    /// Full-resolution area, pixels.
    fn area(&self) -> u64 {
        self.size.0 as u64 * self.size.1 as u64
    }

    /// Full-resolution size (width, height) of the frames.
    pub fn dimensions(&self) -> (u32, u32) {
        self.size
    }

    /// Per channel, the median over the pixels of the measured spread (1.4826 · MAD, no
    /// floor): the camera's typical noise, to set [`BackgroundOptions::noise_floor`]
    /// against.
    pub fn median_spread(&self) -> [f32; 3] {
        [0, 1, 2].map(|c| {
            let mut v: Vec<f32> = self.spread.iter().map(|s| s[c]).collect();
            let mid = v.len() / 2;
            *v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1
        })
    }

    /// Number of frames that entered the statistics.
    pub fn sample_count(&self) -> usize {
        self.samples
    }

    /// The background image (the medians, rounded), at full resolution.
    pub fn image(&self) -> RgbImage {
        let (rw, _) = self.reduced;
        let f = self.factor;
        RgbImage::from_fn(self.size.0, self.size.1, |x, y| {
            let m = self.median[((y / f) * rw + x / f) as usize];
            image::Rgb(m.map(|v| v.round().clamp(0.0, 255.0) as u8))
        })
    }

    /// The pixels (255) with too few non-excluded samples, whose statistics fell back
    /// to all samples, at full resolution.
    pub fn unknown(&self) -> GrayImage {
        self.expand(&self.unknown)
    }

    /// `bits` (reduced, row-major) as a full-resolution 0/255 mask.
    fn expand(&self, bits: &[bool]) -> GrayImage {
        let (rw, _) = self.reduced;
        let f = self.factor;
        GrayImage::from_fn(self.size.0, self.size.1, |x, y| {
            Luma([if bits[((y / f) * rw + x / f) as usize] {
                255
            } else {
                0
            }])
        })
    }

    /// Classifies every pixel of `image` (reduced), before cleanup.
    fn classify(
        &self,
        image: &RgbImage,
        options: &BackgroundOptions,
    ) -> Result<Vec<Class>, BackgroundError> {
        check_options(options)?;
        if image.dimensions() != self.size {
            return Err(BackgroundError::ImageSize {
                expected: self.size,
                found: image.dimensions(),
            });
        }
        let reduced = reduce_rgb_cow(image, self.factor);
        let raw = reduced.as_raw();
        let t2 = options.threshold * options.threshold;
        let floor2 = options.noise_floor * options.noise_floor;
        let chroma2 = options.shadow_chroma * options.shadow_chroma;
        let tan2 = options.shadow_angle.to_radians().tan().powi(2);
        Ok(raw
            .par_chunks_exact(3)
            .zip(self.median.par_iter())
            .zip(self.spread.par_iter())
            .zip(self.unknown.par_iter())
            .map(|(((px, e), s), &unknown)| {
                let i = [px[0] as f32, px[1] as f32, px[2] as f32];
                let w = [0, 1, 2].map(|c| 1.0 / (s[c] * s[c] + floor2).max(1e-6));
                let d2: f32 = (0..3).map(|c| (i[c] - e[c]).powi(2) * w[c]).sum();
                if unknown {
                    // The statistics describe what the exclusion masks put there in every
                    // sample: the body.
                    return if d2 <= t2 {
                        Class::Foreground
                    } else {
                        Class::Background
                    };
                }
                if d2 <= t2 {
                    return Class::Background;
                }
                if !options.shadows {
                    return Class::Foreground;
                }
                let ee: f32 = (0..3).map(|c| e[c] * e[c] * w[c]).sum();
                if ee <= t2 {
                    // The background is within noise of black: no shadow darkens it.
                    return Class::Foreground;
                }
                let alpha = (0..3).map(|c| i[c] * e[c] * w[c]).sum::<f32>() / ee;
                if alpha < options.shadow_min_ratio || alpha > options.shadow_max_ratio {
                    return Class::Foreground;
                }
                let cd2: f32 = (0..3).map(|c| (i[c] - alpha * e[c]).powi(2) * w[c]).sum();
                let r2: f32 = (0..3).map(|c| (i[c] - alpha * e[c]).powi(2)).sum();
                let b2: f32 = alpha * alpha * (0..3).map(|c| e[c] * e[c]).sum::<f32>();
                if cd2 <= chroma2 || r2 <= tan2 * b2 {
                    Class::Shadow
                } else {
                    Class::Foreground
                }
            })
            .collect())
    }

    /// The foreground mask of `image` (255 = body, 0 = background), cleaned up (module
    /// documentation).
    pub fn foreground(
        &self,
        image: &RgbImage,
        options: &BackgroundOptions,
    ) -> Result<GrayImage, BackgroundError> {
        let classes = self.classify(image, options)?;
        let raw = self.to_mask(&classes, |c| c == Class::Foreground);
        Ok(self.upsample(&cleanup(raw, options, self.factor, self.area())))
    }

    /// [`foreground`](Self::foreground), keeping only the components that share at least
    /// one pixel with `prior` (non-zero: where the subject may be, e.g. the predicted
    /// silhouette dilated by the prediction's uncertainty). Other moving people and
    /// objects are dropped; so is a body part the closing did not join to a component
    /// that the prior touches.
    pub fn foreground_near(
        &self,
        image: &RgbImage,
        prior: &GrayImage,
        options: &BackgroundOptions,
    ) -> Result<GrayImage, BackgroundError> {
        if prior.dimensions() != self.size {
            return Err(BackgroundError::PriorSize {
                expected: self.size,
                found: prior.dimensions(),
            });
        }
        let classes = self.classify(image, options)?;
        let prior = reduce_mask(prior, self.factor);
        let raw = self.to_mask(&classes, |c| c == Class::Foreground);
        let mask = cleanup(raw, options, self.factor, self.area());
        let labels = connected_components(&mask, Connectivity::Eight, Luma([0u8]));
        let mut keep = vec![false; labels.pixels().map(|p| p[0]).max().unwrap_or(0) as usize + 1];
        for (l, p) in labels.pixels().zip(prior.pixels()) {
            if l[0] != 0 && p[0] != 0 {
                keep[l[0] as usize] = true;
            }
        }
        let kept = GrayImage::from_fn(mask.width(), mask.height(), |x, y| {
            Luma([if keep[labels.get_pixel(x, y)[0] as usize] {
                255
            } else {
                0
            }])
        });
        Ok(self.upsample(&kept))
    }

    /// The pixels of `image` classified as shadow (255), before any cleanup: the
    /// background pixels that were darker by a bounded ratio with the same chromaticity.
    /// For inspection.
    pub fn shadow_mask(
        &self,
        image: &RgbImage,
        options: &BackgroundOptions,
    ) -> Result<GrayImage, BackgroundError> {
        let classes = self.classify(image, options)?;
        Ok(self.upsample(&self.to_mask(&classes, |c| c == Class::Shadow)))
    }

    /// A reduced 0/255 mask of the classes `pick` selects.
    fn to_mask(&self, classes: &[Class], pick: impl Fn(Class) -> bool) -> GrayImage {
        let (rw, rh) = self.reduced;
        GrayImage::from_raw(
            rw,
            rh,
            classes
                .iter()
                .map(|&c| if pick(c) { 255 } else { 0 })
                .collect(),
        )
        .expect("one class per reduced pixel")
    }

    /// A reduced mask at full resolution (pixel repetition).
    fn upsample(&self, mask: &GrayImage) -> GrayImage {
        if self.factor == 1 {
            return mask.clone();
        }
        let f = self.factor;
        GrayImage::from_fn(self.size.0, self.size.1, |x, y| {
            *mask.get_pixel(x / f, y / f)
        })
    }
}

fn reduce_rgb_cow(image: &RgbImage, f: u32) -> std::borrow::Cow<'_, RgbImage> {
    if f == 1 {
        std::borrow::Cow::Borrowed(image)
    } else {
        std::borrow::Cow::Owned(reduce_rgb(image, f))
    }
}

/// Opening, closing, hole filling and small-component removal of a 0/255 mask at
/// `factor` times less than full resolution (radii and areas are scaled to it).
fn cleanup(
    mut mask: GrayImage,
    options: &BackgroundOptions,
    factor: u32,
    full_area: u64,
) -> GrayImage {
    let scale = |r: u8| ((r as u32 + factor / 2) / factor).min(255) as u8;
    let open = scale(options.open_radius);
    if open > 0 {
        imageproc::morphology::open_mut(&mut mask, Norm::L1, open);
    }
    let close = scale(options.close_radius);
    if close > 0 {
        imageproc::morphology::close_mut(&mut mask, Norm::L1, close);
    }
    let per_pixel = (factor as f64).powi(2);
    if options.max_hole_area != Some(0) {
        fill_holes(
            &mut mask,
            options.max_hole_area.map(|a| a as f64 / per_pixel),
        );
    }
    let min_area = options.min_area * full_area as f64 / per_pixel;
    if min_area > 0.0 {
        let labels = connected_components(&mask, Connectivity::Eight, Luma([0u8]));
        let mut counts = vec![0u64; labels.pixels().map(|p| p[0]).max().unwrap_or(0) as usize + 1];
        for l in labels.pixels() {
            counts[l[0] as usize] += 1;
        }
        for (m, l) in mask.pixels_mut().zip(labels.pixels()) {
            if l[0] != 0 && (counts[l[0] as usize] as f64) < min_area {
                m[0] = 0;
            }
        }
    }
    mask
}

/// Fills the background regions (4-connected) of `mask` that do not touch the image
/// border and hold at most `max_area` pixels (all of them when `None`): what a flood
/// fill from outside the image does not reach.
fn fill_holes(mask: &mut GrayImage, max_area: Option<f64>) {
    let (w, h) = mask.dimensions();
    let mut padded = GrayImage::new(w + 2, h + 2);
    image::imageops::replace(&mut padded, &*mask, 1, 1);
    imageproc::drawing::flood_fill_mut(&mut padded, 0, 0, Luma([128u8]));
    let hole = |x: u32, y: u32| padded.get_pixel(x + 1, y + 1)[0] == 0;
    match max_area {
        None => {
            for (x, y, m) in mask.enumerate_pixels_mut() {
                if hole(x, y) {
                    m[0] = 255;
                }
            }
        }
        Some(max_area) => {
            let holes = GrayImage::from_fn(w, h, |x, y| Luma([if hole(x, y) { 255 } else { 0 }]));
            let labels = connected_components(&holes, Connectivity::Four, Luma([0u8]));
            let mut sizes =
                vec![0u64; labels.pixels().map(|p| p[0]).max().unwrap_or(0) as usize + 1];
            for l in labels.pixels() {
                sizes[l[0] as usize] += 1;
            }
            for (m, l) in mask.pixels_mut().zip(labels.pixels()) {
                let l = l[0] as usize;
                if l != 0 && sizes[l] as f64 <= max_area {
                    m[0] = 255;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{SeedableRng, rngs::StdRng};
    use rand_distr::{Distribution, Normal};

    const W: u32 = 240;
    const H: u32 = 120;

    /// The noiseless textured background.
    fn background(x: u32, y: u32) -> [f32; 3] {
        let (x, y) = (x as f32, y as f32);
        let check = if ((x as u32 / 8) + (y as u32 / 8)) % 2 == 0 {
            25.0
        } else {
            -25.0
        };
        [
            110.0 + 50.0 * (x / 7.0).sin() + check,
            120.0 + 40.0 * (y / 5.0).cos() - check,
            100.0 + 45.0 * ((x + y) / 9.0).sin() + 0.5 * check,
        ]
    }

    /// The disc of radius 15 at `(cx, 45)`.
    fn in_blob(cx: f32, x: u32, y: u32) -> bool {
        (x as f32 - cx).powi(2) + (y as f32 - 45.0).powi(2) <= 15.0 * 15.0
    }

    /// The shadow the disc casts: an ellipse below and to the right of it.
    fn in_shadow(cx: f32, x: u32, y: u32) -> bool {
        ((x as f32 - cx - 12.0) / 28.0).powi(2) + ((y as f32 - 88.0) / 12.0).powi(2) <= 1.0
    }

    /// A frame: the background, the shadow (background × 0.6) and the blob
    /// (a textured red) where given, Gaussian noise σ = 3.
    fn frame(rng: &mut StdRng, blob: Option<f32>, shadow: bool) -> RgbImage {
        let noise = Normal::new(0.0f32, 3.0).unwrap();
        RgbImage::from_fn(W, H, |x, y| {
            let mut v = background(x, y);
            if let Some(cx) = blob {
                if shadow && in_shadow(cx, x, y) {
                    v = v.map(|a| 0.6 * a);
                }
                if in_blob(cx, x, y) {
                    let t = 20.0 * ((x + 2 * y) as f32 / 4.0).sin();
                    v = [200.0 + t, 50.0 - 0.5 * t, 40.0];
                }
            }
            image::Rgb(v.map(|a| (a + noise.sample(rng)).round().clamp(0.0, 255.0) as u8))
        })
    }

    fn truth(f: impl Fn(u32, u32) -> bool) -> GrayImage {
        GrayImage::from_fn(W, H, |x, y| Luma([if f(x, y) { 255 } else { 0 }]))
    }

    fn iou(a: &GrayImage, b: &GrayImage) -> f64 {
        let (mut i, mut u) = (0u32, 0u32);
        for (p, q) in a.pixels().zip(b.pixels()) {
            let (p, q) = (p[0] != 0, q[0] != 0);
            i += (p && q) as u32;
            u += (p || q) as u32;
        }
        i as f64 / u as f64
    }

    /// Fraction of the pixels of `region` that `mask` calls background.
    fn background_fraction(mask: &GrayImage, region: &GrayImage) -> f64 {
        let (mut n, mut bg) = (0u32, 0u32);
        for (m, r) in mask.pixels().zip(region.pixels()) {
            if r[0] != 0 {
                n += 1;
                bg += (m[0] == 0) as u32;
            }
        }
        bg as f64 / n as f64
    }

    /// 20 frames of the blob and its shadow crossing the image.
    fn moving(rng: &mut StdRng) -> Vec<RgbImage> {
        (0..20)
            .map(|k| frame(rng, Some(20.0 + 10.0 * k as f32), true))
            .collect()
    }

    fn refs<T>(v: &[T]) -> Vec<&T> {
        v.iter().collect()
    }

    #[test]
    fn moving_blob_found_and_its_shadow_is_background() {
        let mut rng = StdRng::seed_from_u64(1);
        let frames = moving(&mut rng);
        let options = BackgroundOptions::default();
        let bg = Background::estimate(&refs(&frames), None, &options).unwrap();
        assert_eq!(bg.sample_count(), 20);
        // The noise (σ = 3) is measured; the blob and its shadow cover every pixel in at
        // most 6 of the 20 samples, which inflates the MAD a little.
        for s in bg.median_spread() {
            assert!((2.5..3.8).contains(&s), "median spread {s}");
        }
        assert_eq!(bg.unknown().pixels().filter(|p| p[0] != 0).count(), 0);
        // The background image is the noiseless background within noise.
        let image = bg.image();
        let err = image
            .enumerate_pixels()
            .map(|(x, y, p)| {
                let e = background(x, y);
                (0..3)
                    .map(|c| (p[c] as f32 - e[c]).abs())
                    .fold(0.0, f32::max)
            })
            .fold(0.0, f32::max);
        assert!(err < 12.0, "background off by {err}");
        for cx in [47.0, 83.0, 121.0, 165.0] {
            let test = frame(&mut rng, Some(cx), true);
            let mask = bg.foreground(&test, &options).unwrap();
            let blob = truth(|x, y| in_blob(cx, x, y));
            let shadow = truth(|x, y| in_shadow(cx, x, y) && !in_blob(cx, x, y));
            let iou = iou(&mask, &blob);
            let shadow_bg = background_fraction(&mask, &shadow);
            assert!(iou >= 0.9, "blob at {cx}: IoU {iou}");
            assert!(
                shadow_bg >= 0.95,
                "blob at {cx}: shadow {shadow_bg} background"
            );
            let rest = truth(|x, y| !in_blob(cx, x, y) && !in_shadow(cx, x, y));
            assert!(background_fraction(&mask, &rest) > 0.995);
            // The raw shadow classification covers the shadow.
            let shadows = bg.shadow_mask(&test, &options).unwrap();
            assert!(1.0 - background_fraction(&shadows, &shadow) > 0.9);
        }
    }

    #[test]
    fn without_shadow_handling_the_shadow_is_foreground() {
        let mut rng = StdRng::seed_from_u64(2);
        let frames = moving(&mut rng);
        let options = BackgroundOptions {
            shadows: false,
            ..Default::default()
        };
        let bg = Background::estimate(&refs(&frames), None, &options).unwrap();
        let test = frame(&mut rng, Some(83.0), true);
        let mask = bg.foreground(&test, &options).unwrap();
        let shadow = truth(|x, y| in_shadow(83.0, x, y) && !in_blob(83.0, x, y));
        assert!(background_fraction(&mask, &shadow) < 0.1);
    }

    #[test]
    fn a_darker_body_of_another_colour_is_no_shadow() {
        // A grey blob darker than the background (0.7 of its mean): brightness within
        // the shadow bounds. Where the background's colour is far from grey, the
        // chromaticity tells it from a shadow; where the background is nearly grey, it
        // is a shadow indeed (not tested).
        let mut rng = StdRng::seed_from_u64(3);
        let frames = moving(&mut rng);
        let options = BackgroundOptions::default();
        let bg = Background::estimate(&refs(&frames), None, &options).unwrap();
        let noise = Normal::new(0.0f32, 3.0).unwrap();
        let grey = |e: [f32; 3]| 0.7 * (e[0] + e[1] + e[2]) / 3.0;
        let test = RgbImage::from_fn(W, H, |x, y| {
            let e = background(x, y);
            let v = if in_blob(83.0, x, y) { [grey(e); 3] } else { e };
            image::Rgb(v.map(|a| (a + noise.sample(&mut rng)).round().clamp(0.0, 255.0) as u8))
        });
        let mask = bg.foreground(&test, &options).unwrap();
        let coloured = truth(|x, y| {
            let e = background(x, y);
            let norm = (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt();
            let cos = (e[0] + e[1] + e[2]) / (3f32.sqrt() * norm);
            in_blob(83.0, x, y) && cos.acos().to_degrees() > 8.0
        });
        let n = coloured.pixels().filter(|p| p[0] != 0).count();
        let blob = truth(|x, y| in_blob(83.0, x, y));
        let all = blob.pixels().filter(|p| p[0] != 0).count();
        assert!(
            n * 2 > all,
            "{n} of {all} blob pixels on a coloured background"
        );
        let found = 1.0 - background_fraction(&mask, &coloured);
        assert!(found >= 0.95, "{found} of the blob on colour found");
    }

    #[test]
    fn exclusion_masks_recover_a_blob_that_rarely_leaves() {
        // The blob stands at x = 80 in all frames but a few: the median of all samples is
        // the blob; with the blob's frames excluded there, the free samples give the
        // background, even a single one.
        for away in [&[3usize, 10, 16][..], &[10]] {
            let mut rng = StdRng::seed_from_u64(4);
            let frames: Vec<RgbImage> = (0..20)
                .map(|k| {
                    let blob = (!away.contains(&k)).then_some(80.0);
                    frame(&mut rng, blob, false)
                })
                .collect();
            let dilated =
                imageproc::morphology::dilate(&truth(|x, y| in_blob(80.0, x, y)), Norm::L2, 4);
            let empty = GrayImage::new(W, H);
            let masks: Vec<&GrayImage> = (0..20)
                .map(|k| if away.contains(&k) { &empty } else { &dilated })
                .collect();
            let options = BackgroundOptions::default();
            let test = frame(&mut rng, Some(80.0), false);
            let blob = truth(|x, y| in_blob(80.0, x, y));

            let plain = Background::estimate(&refs(&frames), None, &options).unwrap();
            let lost = iou(&plain.foreground(&test, &options).unwrap(), &blob);
            assert!(
                lost < 0.1,
                "away in {away:?}, without exclusion: IoU {lost}"
            );

            let bg = Background::estimate(&refs(&frames), Some(&masks), &options).unwrap();
            assert_eq!(bg.unknown().pixels().filter(|p| p[0] != 0).count(), 0);
            let found = iou(&bg.foreground(&test, &options).unwrap(), &blob);
            assert!(
                found >= 0.9,
                "away in {away:?}, with exclusion: IoU {found}"
            );

            // More free samples required than there are: the pixels are unknown, fall back
            // to all samples, whose median is the blob, and the inverted test finds the
            // blob with the exclusion's margin.
            let strict = BackgroundOptions {
                min_samples: away.len() + 1,
                ..Default::default()
            };
            let bg = Background::estimate(&refs(&frames), Some(&masks), &strict).unwrap();
            assert_eq!(bg.unknown(), dilated);
            let fallback = iou(&bg.foreground(&test, &strict).unwrap(), &dilated);
            assert!(
                fallback > 0.95,
                "away in {away:?}, fallback: IoU {fallback}"
            );
        }
    }

    #[test]
    fn a_pixel_excluded_in_every_frame_is_unknown() {
        // The blob never moves and the exclusion masks cover it (and a margin of 4
        // pixels) in every frame: nothing is known of the background there. The
        // documented fallback: all samples, whose median is the blob, and the inverted
        // test: the blob is found, with the margin (where the background never changed).
        let mut rng = StdRng::seed_from_u64(5);
        let frames: Vec<RgbImage> = (0..20)
            .map(|_| frame(&mut rng, Some(80.0), false))
            .collect();
        let blob = truth(|x, y| in_blob(80.0, x, y));
        let dilated = imageproc::morphology::dilate(&blob, Norm::L2, 4);
        let masks: Vec<&GrayImage> = (0..20).map(|_| &dilated).collect();
        let options = BackgroundOptions::default();
        let bg = Background::estimate(&refs(&frames), Some(&masks), &options).unwrap();
        assert_eq!(bg.unknown(), dilated);
        let test = frame(&mut rng, Some(80.0), false);
        let mask = bg.foreground(&test, &options).unwrap();
        assert!(iou(&mask, &dilated) > 0.97, "IoU {}", iou(&mask, &dilated));
        let near = bg.foreground_near(&test, &dilated, &options).unwrap();
        assert_eq!(near, mask);
        // The blob gone, the pixels that showed it differ from their statistics: only
        // the margin, a ring 4 pixels wide, matches; the opening (radius 2) keeps most
        // of it.
        let gone = frame(&mut rng, None, false);
        let mask = bg.foreground(&gone, &options).unwrap();
        assert!(background_fraction(&mask, &blob) > 0.95);
    }

    #[test]
    fn foreground_near_drops_components_away_from_the_prior() {
        let mut rng = StdRng::seed_from_u64(6);
        let frames = moving(&mut rng);
        let options = BackgroundOptions::default();
        let bg = Background::estimate(&refs(&frames), None, &options).unwrap();
        // Two blobs: at 40 and at 120.
        let a = frame(&mut rng, Some(40.0), false);
        let b = frame(&mut rng, Some(120.0), false);
        let test = RgbImage::from_fn(W, H, |x, y| {
            if in_blob(120.0, x, y) {
                *b.get_pixel(x, y)
            } else {
                *a.get_pixel(x, y)
            }
        });
        let both = bg.foreground(&test, &options).unwrap();
        let two = truth(|x, y| in_blob(40.0, x, y) || in_blob(120.0, x, y));
        assert!(iou(&both, &two) >= 0.9);
        let prior = truth(|x, y| (x as f32 - 45.0).abs() < 10.0 && (y as f32 - 45.0).abs() < 10.0);
        let near = bg.foreground_near(&test, &prior, &options).unwrap();
        let one = truth(|x, y| in_blob(40.0, x, y));
        assert!(iou(&near, &one) >= 0.9);
        assert_eq!(
            bg.foreground_near(&test, &GrayImage::new(3, 3), &options),
            Err(BackgroundError::PriorSize {
                expected: (W, H),
                found: (3, 3)
            })
        );
    }

    #[test]
    fn downsampled_statistics_still_find_the_blob() {
        let mut rng = StdRng::seed_from_u64(7);
        let frames = moving(&mut rng);
        let options = BackgroundOptions {
            downsample: 2,
            ..Default::default()
        };
        let bg = Background::estimate(&refs(&frames), None, &options).unwrap();
        let test = frame(&mut rng, Some(83.0), true);
        let mask = bg.foreground(&test, &options).unwrap();
        assert_eq!(mask.dimensions(), (W, H));
        let blob = truth(|x, y| in_blob(83.0, x, y));
        let shadow = truth(|x, y| in_shadow(83.0, x, y) && !in_blob(83.0, x, y));
        assert!(iou(&mask, &blob) >= 0.85);
        assert!(background_fraction(&mask, &shadow) >= 0.95);
    }

    #[test]
    fn cleanup_fills_holes_and_drops_specks() {
        let mut rng = StdRng::seed_from_u64(8);
        let frames = moving(&mut rng);
        let options = BackgroundOptions::default();
        let bg = Background::estimate(&refs(&frames), None, &options).unwrap();
        // The blob with a hole showing the background, and a 4 × 4 speck elsewhere.
        let mut test = frame(&mut rng, Some(83.0), false);
        let clean = frame(&mut rng, None, false);
        for (x, y, p) in test.enumerate_pixels_mut() {
            let hole = (x as f32 - 83.0).powi(2) + (y as f32 - 45.0).powi(2) <= 36.0;
            if hole {
                *p = *clean.get_pixel(x, y);
            }
            if (140..144).contains(&x) && (100..104).contains(&y) {
                *p = image::Rgb([255, 0, 255]);
            }
        }
        let mask = bg.foreground(&test, &options).unwrap();
        let blob = truth(|x, y| in_blob(83.0, x, y));
        assert!(iou(&mask, &blob) >= 0.9);
        assert_eq!(mask.get_pixel(83, 45)[0], 255);
        assert_eq!(mask.get_pixel(141, 101)[0], 0);
        let keep_holes = BackgroundOptions {
            max_hole_area: Some(0),
            ..Default::default()
        };
        let mask = bg.foreground(&test, &keep_holes).unwrap();
        assert_eq!(mask.get_pixel(83, 45)[0], 0);
        // The hole is a disc of radius 6 (113 pixels).
        let small_holes = BackgroundOptions {
            max_hole_area: Some(60),
            ..Default::default()
        };
        assert_eq!(
            bg.foreground(&test, &small_holes)
                .unwrap()
                .get_pixel(83, 45)[0],
            0
        );
        let large_holes = BackgroundOptions {
            max_hole_area: Some(200),
            ..Default::default()
        };
        assert_eq!(
            bg.foreground(&test, &large_holes)
                .unwrap()
                .get_pixel(83, 45)[0],
            255
        );
    }

    #[test]
    fn sample_indices_are_evenly_spread() {
        assert_eq!(sample_indices(5, 40), vec![0, 1, 2, 3, 4]);
        assert_eq!(sample_indices(100, 5), vec![0, 25, 50, 74, 99]);
        let s = sample_indices(100, 40);
        assert_eq!(s.len(), 40);
        assert_eq!((s[0], s[39]), (0, 99));
        assert!(s.windows(2).all(|w| w[1] > w[0] && w[1] - w[0] <= 3));
    }

    #[test]
    fn errors_say_what_is_wrong() {
        let options = BackgroundOptions::default();
        let a = RgbImage::new(8, 6);
        let b = RgbImage::new(6, 8);
        let m = GrayImage::new(8, 6);
        assert_eq!(
            Background::estimate(&[], None, &options).unwrap_err(),
            BackgroundError::NoFrames
        );
        let e = Background::estimate(&[&a, &b], None, &options).unwrap_err();
        assert_eq!(
            e,
            BackgroundError::FrameSize {
                index: 1,
                expected: (8, 6),
                found: (6, 8)
            }
        );
        assert!(e.to_string().contains("frame 1"));
        let e = Background::estimate(&[&a, &a], Some(&[&m]), &options).unwrap_err();
        assert_eq!(
            e.to_string(),
            "1 exclusion masks for 2 frames: one mask per frame"
        );
        let small = GrayImage::new(2, 2);
        let e = Background::estimate(&[&a, &a], Some(&[&m, &small]), &options).unwrap_err();
        assert!(matches!(e, BackgroundError::ExcludeSize { index: 1, .. }));
        let bg = Background::estimate(&[&a, &a], None, &options).unwrap();
        assert!(matches!(
            bg.foreground(&b, &options),
            Err(BackgroundError::ImageSize { .. })
        ));
        let zero = BackgroundOptions {
            samples: 0,
            ..Default::default()
        };
        let e = Background::estimate(&[&a], None, &zero).unwrap_err();
        assert!(e.to_string().starts_with("background option samples is 0"));
    }
}
