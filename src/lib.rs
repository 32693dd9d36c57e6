//! softcap: markerless shape and motion capture with articulated soft objects.
//!
//! A kinematic skeleton carries ellipsoidal Gaussian metaballs; the skin is the level
//! set `F = 0.5` of their summed field, blended within one body segment only
//! (Plänkers & Fua, *Articulated Soft Objects for Multi-View Shape and Motion Capture*,
//! IEEE PAMI 25(10), 2003).
//!
//! Units: metres and radians everywhere inside the library; model files state limits
//! and rest orientations in degrees. Camera conventions are OpenCV's (x right, y down,
//! z forward; extrinsics map world → camera).
//!
//! The library's entry point is [`reconstruct`]: a capture folder and a body model in,
//! the body's shape and every frame's pose out, each frame trusted or flagged with its
//! reasons. Every policy is a field of [`CaptureOptions`], whose `Default` is what
//! `softcap capture` runs.
//!
//! ```no_run
//! use softcap::{CaptureOptions, Progress, capture::Capture, model::Model, reconstruct};
//!
//! let capture = Capture::open(std::path::Path::new("my_capture"))?;
//! let model = Model::human();
//! let result = reconstruct(&capture, &model, &CaptureOptions::default(), &mut |p| {
//!     if let Progress::Step { stage, frame, .. } = p {
//!         eprintln!("{stage:?} {frame}");
//!     }
//! })?;
//! for frame in &result.frames {
//!     println!("{} trusted: {}", frame.name, frame.trusted());
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! The method, with every formula the code names, is in `docs/method.md`; the result
//! files in `docs/results.md`.

pub mod calib;
pub mod camera;
pub mod capture;
pub mod check;
pub mod contour;
pub mod field;
pub mod fit;
pub mod io;
pub mod measure;
pub mod mesh;
pub mod model;
pub mod observation;
pub mod pipeline;
pub mod pose;
pub mod preflight;
pub mod primitive;
pub mod render;
pub mod skeleton;
pub mod solver;
pub mod stereo;
pub mod synthetic;
pub mod video;

pub use pipeline::{CaptureOptions, Progress, Reconstruction, reconstruct};
