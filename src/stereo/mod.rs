//! Correlation stereo (paper §4.2.1, after Fua 1997): rectify each calibrated camera
//! pair, match by normalized cross-correlation, keep consistent and textured matches,
//! triangulate to world points and keep those inside the expected body volume.
//!
//! * [`rectify`]: Fusiello-style rectification of a calibrated pair (both cameras turned
//!   to a common orientation whose x axis is the baseline, one shared K).
//! * [`ncc`]: NCC window matching with running sums, winner-take-all, parabola sub-pixel
//!   refinement, left–right consistency, texture and speckle rejection.
//! * [`triangulate`]: disparities → world points, and the merging of the pairs of a rig
//!   (a trinocular rig gives two complementary baselines).
//!
//! Disparity convention (Middlebury's): left pixel `(x, y)` with disparity `d > 0`
//! matches right pixel `(x − d, y)`; invalid pixels hold `+inf`.
//!
//! Hand-written because no maintained Rust crate does calibrated rectification or NCC
//! block matching with these checks (imageproc has neither; the `opencv` crate is a
//! binding with a heavy build).

pub mod ncc;
pub mod rectify;
pub mod subject;
pub mod triangulate;

pub use ncc::{DisparityBounds, MatchOptions, match_rectified};
pub use rectify::{DepthMargin, RectifiedPair};
pub use triangulate::{CloudOptions, PairReport, StereoRig, frame_cloud};

use image::{GrayImage, RgbImage};

/// A stereo computation could not run on its inputs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StereoError {
    /// Left and right images differ in size.
    #[error("image sizes differ: left {left:?}, right {right:?} (width, height)")]
    SizeMismatch {
        left: (usize, usize),
        right: (usize, usize),
    },
    /// The cameras given as a rectified pair are not rectified.
    #[error("cameras `{left}` and `{right}` are not a rectified pair: {reason}")]
    NotRectified {
        left: String,
        right: String,
        reason: String,
    },
    /// The two cameras share their optical centre (no baseline).
    #[error("cameras `{left}` and `{right}` have no baseline ({baseline_m} m)")]
    NoBaseline {
        left: String,
        right: String,
        baseline_m: f64,
    },
    /// Per-pixel disparity bounds do not have the image size.
    #[error("disparity bounds are {got:?}, image is {expected:?} (width, height)")]
    BoundsSize {
        expected: (usize, usize),
        got: (usize, usize),
    },
    /// An option is out of its range.
    #[error("option `{option}`: {message}")]
    BadOption {
        option: &'static str,
        message: String,
    },
    /// A frame's image does not have the size the rig was built for.
    #[error("image of camera `{camera}` is {got:?} pixels, the rig was built for {expected:?}")]
    ImageSize {
        camera: String,
        expected: (usize, usize),
        got: (usize, usize),
    },
    /// A camera named in a pair is not in the calibration.
    #[error("no camera `{camera}` in the calibration")]
    UnknownCamera { camera: String },
}

/// A grey image with `f32` samples (grey levels 0–255), row-major from the top.
#[derive(Debug, Clone, PartialEq)]
pub struct GreyImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl GreyImage {
    /// A `width × height` image filled with `value`.
    pub fn filled(width: usize, height: usize, value: f32) -> Self {
        GreyImage {
            width,
            height,
            data: vec![value; width * height],
        }
    }
    /// Grey levels of an RGB image with ITU-R BT.601 weights (OpenCV's `RGB2GRAY`),
    /// rounded to integers.
    pub fn from_rgb(img: &RgbImage) -> Self {
        let (w, h) = img.dimensions();
        let data = img
            .pixels()
            .map(|p| {
                let [r, g, b] = p.0;
                (0.299 * f32::from(r) + 0.587 * f32::from(g) + 0.114 * f32::from(b)).round()
            })
            .collect();
        GreyImage {
            width: w as usize,
            height: h as usize,
            data,
        }
    }
    /// An 8-bit grey image as floats.
    pub fn from_luma(img: &GrayImage) -> Self {
        let (w, h) = img.dimensions();
        GreyImage {
            width: w as usize,
            height: h as usize,
            data: img.as_raw().iter().map(|&v| f32::from(v)).collect(),
        }
    }
    /// Sample at integer pixel `(x, y)`.
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }
    /// Bilinear sample at `(x, y)` (pixel centres at integers); `None` outside.
    pub fn bilinear(&self, x: f64, y: f64) -> Option<f32> {
        if x.is_nan() || y.is_nan() || x < 0.0 || y < 0.0 {
            return None;
        }
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        if x0 >= self.width || y0 >= self.height {
            return None;
        }
        let x1 = (x0 + 1).min(self.width - 1);
        let y1 = (y0 + 1).min(self.height - 1);
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let top = self.at(x0, y0) * (1.0 - fx) + self.at(x1, y0) * fx;
        let bottom = self.at(x0, y1) * (1.0 - fx) + self.at(x1, y1) * fx;
        Some(top * (1.0 - fy) + bottom * fy)
    }
}

/// A disparity map: `+inf` where no disparity was found.
pub type DisparityMap = crate::io::pfm::FloatMap;
