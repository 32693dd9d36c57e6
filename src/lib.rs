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

pub mod calib;
pub mod camera;
pub mod capture;
pub mod check;
pub mod contour;
pub mod field;
pub mod fit;
pub mod io;
pub mod mesh;
pub mod model;
pub mod observation;
pub mod pipeline;
pub mod pose;
pub mod primitive;
pub mod render;
pub mod skeleton;
pub mod solver;
pub mod stereo;
pub mod synthetic;
