//! Synthetic data from a model: random poses within the joint limits and points sampled
//! on the skin. Used by the scenario tests, the benchmarks and `softcap demo`, so that
//! every claim about recovery can be checked against a known truth.
//!
//! RNGs are passed in and seeded by the caller.

use nalgebra::{Point3, Vector3};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::field::PosedModel;
use crate::model::Model;
use crate::pose::Pose;
use crate::primitive::LEVEL;

pub mod scene;

/// A random pose: every angle uniform in its limits intersected with `±max_angle`
/// (radians; the root's unbounded rotations too), the root moved up to `max_shift` m from
/// its rest position.
pub fn random_pose(model: &Model, rng: &mut impl Rng, max_angle: f64, max_shift: f64) -> Pose {
    let layout = model.layout();
    let mut pose = model.rest_pose();
    for (k, a) in pose.angles.iter_mut().enumerate() {
        let i = layout.angle(k);
        let lo = layout.lower()[i].max(-max_angle);
        let hi = layout.upper()[i].min(max_angle);
        *a = if hi > lo {
            rng.random_range(lo..=hi)
        } else {
            lo
        };
    }
    for t in pose.translation.iter_mut() {
        *t += rng.random_range(-max_shift..=max_shift);
    }
    pose
}

/// A random pose with every bounded angle within `margin` radians of one of its limits.
pub fn pose_near_limits(model: &Model, rng: &mut impl Rng, margin: f64) -> Pose {
    let layout = model.layout();
    let mut pose = model.rest_pose();
    for (k, a) in pose.angles.iter_mut().enumerate() {
        let i = layout.angle(k);
        let (lo, hi) = (layout.lower()[i], layout.upper()[i]);
        if !(lo.is_finite() && hi.is_finite()) {
            *a = rng.random_range(-0.5..0.5);
            continue;
        }
        let m = margin.min(0.5 * (hi - lo));
        *a = if rng.random_bool(0.5) {
            rng.random_range(lo..=lo + m)
        } else {
            rng.random_range(hi - m..=hi)
        };
    }
    pose
}

/// A unit vector uniform on the sphere.
pub fn random_direction(rng: &mut impl Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::from_fn(|_, _| StandardNormal.sample(rng));
        let n: f64 = v.norm();
        if n > 1e-9 {
            return v / n;
        }
    }
}

/// `n` points on the skin `max_s F_s = L` of a posed model, to 1e-9 m: rays from random
/// metaball centres (chosen in proportion to their surface area) in random directions,
/// each stopped where it first leaves the body. Returns the points and the segment each
/// lies on.
pub fn sample_surface(
    posed: &PosedModel,
    n: usize,
    rng: &mut impl Rng,
) -> Vec<(Point3<f64>, usize)> {
    let model = posed.model();
    let mut owners = Vec::new();
    let mut weights = Vec::new();
    for (s, seg) in model.segments().iter().enumerate() {
        let scale = posed.segment_scale(s);
        for m in &model.primitives()[seg.primitives.clone()] {
            let r = m.radii().component_mul(&scale);
            owners.push((s, m));
            weights.push(r.x * r.y + r.y * r.z + r.x * r.z);
        }
    }
    let total: f64 = weights.iter().sum();
    let mut out = Vec::with_capacity(n);
    let mut attempts = 0;
    while out.len() < n && attempts < 50 * n.max(1) {
        attempts += 1;
        let mut pick = rng.random_range(0.0..total);
        let mut idx = 0;
        while idx + 1 < weights.len() && pick >= weights[idx] {
            pick -= weights[idx];
            idx += 1;
        }
        let (s, m) = owners[idx];
        let (rot, origin) = posed.segment_frame(s);
        let start = Point3::from(origin + rot * posed.segment_point(s, m.centre()));
        if posed.field(&start).value <= LEVEL {
            continue;
        }
        let dir = random_direction(rng);
        if let Some(x) = first_exit(posed, &start, &dir) {
            if let Some(seg) = posed.field(&x).segment {
                out.push((x, seg));
            }
        }
    }
    out
}

/// Where the ray `start + t dir` (start inside) first crosses `F = L`, by 2 mm steps and
/// bisection.
fn first_exit(posed: &PosedModel, start: &Point3<f64>, dir: &Vector3<f64>) -> Option<Point3<f64>> {
    const STEP: f64 = 0.002;
    let inside = |t: f64| posed.field(&(start + dir * t)).value > LEVEL;
    let mut t = 0.0;
    while inside(t + STEP) {
        t += STEP;
        if t > 2.0 {
            return None;
        }
    }
    let (mut lo, mut hi) = (t, t + STEP);
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if inside(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(start + dir * (0.5 * (lo + hi)))
}

/// A synthetic stereo cloud: `n` skin points with isotropic Gaussian noise of standard
/// deviation `noise` (m), plus `outlier_fraction · n` outliers uniform in the skin's
/// bounding box grown by `margin` (m). Returns the points and the noise-free skin points.
pub fn noisy_cloud(
    posed: &PosedModel,
    n: usize,
    noise: f64,
    outlier_fraction: f64,
    margin: f64,
    rng: &mut impl Rng,
) -> (Vec<Point3<f64>>, Vec<Point3<f64>>) {
    let clean: Vec<Point3<f64>> = sample_surface(posed, n, rng)
        .into_iter()
        .map(|p| p.0)
        .collect();
    let mut points: Vec<Point3<f64>> = clean
        .iter()
        .map(|p| {
            p + Vector3::from_fn(|_, _| {
                let z: f64 = StandardNormal.sample(rng);
                noise * z
            })
        })
        .collect();
    let (lo, hi) = clean.iter().fold(
        (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        ),
        |(lo, hi), p| (lo.inf(&p.coords), hi.sup(&p.coords)),
    );
    let outliers = (outlier_fraction * n as f64).round() as usize;
    for _ in 0..outliers {
        points.push(Point3::from(Vector3::from_fn(|k, _| {
            rng.random_range(lo[k] - margin..=hi[k] + margin)
        })));
    }
    (points, clean)
}

/// `pose` with every angle moved by up to `max_angle` (rad, uniform, then clamped to the
/// limits) and the root by up to `max_shift` (m) per axis.
pub fn perturb_pose(
    model: &Model,
    pose: &Pose,
    rng: &mut impl Rng,
    max_angle: f64,
    max_shift: f64,
) -> Pose {
    let mut p = pose.clone();
    for a in p.angles.iter_mut() {
        *a += rng.random_range(-max_angle..=max_angle);
    }
    for t in p.translation.iter_mut() {
        *t += rng.random_range(-max_shift..=max_shift);
    }
    p.clamp_to_limits(model.layout());
    p
}

/// Whether skin point `p` is seen from `eye` (no part of the body in between): the line
/// from `eye` is sampled every 5 mm from where it enters the segments' bounding spheres
/// to 1 cm before `p`, and must stay outside the skin.
pub fn visible_from(posed: &PosedModel, eye: &Point3<f64>, p: &Point3<f64>) -> bool {
    let d = p - eye;
    let length = d.norm();
    let dir = d / length;
    let mut start = length;
    for s in 0..posed.model().segments().len() {
        if let Some((c, r)) = posed.segment_sphere(s) {
            let oc = c - eye;
            let along = oc.dot(&dir);
            let miss2 = oc.norm_squared() - along * along;
            if miss2 < r * r {
                start = start.min((along - (r * r - miss2).sqrt()).max(0.0));
            }
        }
    }
    let mut t = start;
    while t < length - 0.01 {
        if posed.field(&(eye + dir * t)).value > LEVEL {
            return false;
        }
        t += 0.005;
    }
    true
}

/// A pinhole camera at `eye` looking at `target` in a y-up world (image x to the right,
/// y down, OpenCV convention), `width × height` pixels, focal length `focal` pixels,
/// principal point at the image centre.
pub fn look_at(
    eye: Point3<f64>,
    target: Point3<f64>,
    width: u32,
    height: u32,
    focal: f64,
) -> Result<crate::camera::Camera, crate::camera::CameraError> {
    let z = (target - eye).normalize();
    let x = z.cross(&Vector3::y()).normalize();
    let y = z.cross(&x);
    let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_rows(&[
        x.transpose(),
        y.transpose(),
        z.transpose(),
    ]));
    let t = -(r * eye.coords);
    let (cx, cy) = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
    crate::camera::Camera::pinhole(focal, cx, cy, r, t)
}

/// `count` cameras evenly spaced on a horizontal circle of `radius` m around `target`
/// (the first on +z), `raised` m above it, each looking at it: the synthetic rig of the
/// silhouette tests and benchmarks (480 × 640 portrait, f = 700 px).
pub fn ring_cameras(
    count: usize,
    radius: f64,
    raised: f64,
    target: Point3<f64>,
) -> Result<Vec<crate::camera::Camera>, crate::camera::CameraError> {
    (0..count)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / count as f64;
            let eye = target + Vector3::new(radius * a.sin(), raised, radius * a.cos());
            look_at(eye, target, 480, 640, 700.0)
        })
        .collect()
}

/// What a rig sees of a posed model: `n` noisy skin points (`noise` m, Gaussian) kept
/// when both cameras of a stereo pair see them — `cameras[0]` and a second camera
/// `baseline` m to its right (world +x) — and every camera's silhouette (255 = body).
pub fn front_pair_observation(
    posed: &PosedModel,
    cameras: &[crate::camera::Camera],
    baseline: f64,
    n: usize,
    noise: f64,
    rng: &mut impl Rng,
) -> (Vec<Point3<f64>>, Vec<image::GrayImage>) {
    let mut seen = Vec::new();
    if let Some(first) = cameras.first() {
        let left = first.centre();
        let right = left + Vector3::new(baseline, 0.0, 0.0);
        let (points, clean) = noisy_cloud(posed, n, noise, 0.0, 0.0, rng);
        seen = points
            .into_iter()
            .zip(&clean)
            .filter(|(_, c)| visible_from(posed, &left, c) && visible_from(posed, &right, c))
            .map(|(p, _)| p)
            .collect();
    }
    let skin = crate::mesh::extract(posed, &crate::mesh::MeshOptions { voxel: 0.006 });
    let masks = cameras
        .iter()
        .map(|c| {
            let (w, h) = (2.0 * c.k()[(0, 2)] + 1.0, 2.0 * c.k()[(1, 2)] + 1.0);
            crate::render::silhouette(&skin, w.round() as u32, h.round() as u32, |p| c.project(p))
        })
        .collect();
    (seen, masks)
}

/// The arm-against-the-body sequence of the paper's Figs. 3 and 6, for the shipped human
/// model: over `frames` frames the left upper arm comes 20° forward (from 10°) while the
/// elbow bends by `flexion` degrees (from 20°), until the forearm lies in front of the
/// belly. `None` when the model lacks the left arm's angles.
pub fn arm_sweep(model: &Model, frames: usize, flexion: f64) -> Option<Vec<Pose>> {
    let layout = model.layout();
    let angle = |name: &str| Some(layout.index_of(name)? - crate::pose::TRANSLATION_LEN);
    let (out, forward, elbow) = (
        angle("l_upper_arm.z")?,
        angle("l_upper_arm.x")?,
        angle("l_forearm.x")?,
    );
    Some(
        (0..frames)
            .map(|k| {
                let s = k as f64 / (frames.max(2) - 1) as f64;
                let mut pose = model.rest_pose();
                pose.angles[out] = 10f64.to_radians();
                pose.angles[forward] = -(10.0 + 20.0 * s).to_radians();
                pose.angles[elbow] = -(20.0 + flexion * s).to_radians();
                pose
            })
            .collect(),
    )
}

/// A smooth synthetic motion of `frames` frames at `fps`: every angle swings as
/// `c + a sin(2π ν t + φ)` (amplitude `a` up to `max_amplitude` rad, centre `c` up to
/// `max_amplitude` from the rest pose, frequency ν in 0.3–1.2 Hz, random phase), clamped
/// to its limits; the root's unbounded rotations turn slowly (up to ±`max_amplitude`
/// over the sequence) and the root sways by up to 5 cm. Angular speed is smooth, as the
/// global fit's prior assumes of real motion; the body stays near its rest pose, as a
/// person walking or gesturing does.
pub fn smooth_motion(
    model: &Model,
    rng: &mut impl Rng,
    frames: usize,
    fps: f64,
    max_amplitude: f64,
) -> Vec<Pose> {
    let layout = model.layout();
    let rest = model.rest_pose();
    let tau = std::f64::consts::TAU;
    struct Swing {
        centre: f64,
        amplitude: f64,
        frequency: f64,
        phase: f64,
    }
    let swings: Vec<Swing> = (0..layout.n_angles())
        .map(|k| {
            let i = layout.angle(k);
            let bounded = layout.lower()[i].is_finite() && layout.upper()[i].is_finite();
            let frequency = rng.random_range(0.3..1.2);
            Swing {
                centre: rest.angles[k]
                    + if bounded {
                        rng.random_range(-max_amplitude..=max_amplitude)
                    } else {
                        0.0
                    },
                amplitude: rng.random_range(0.0..=max_amplitude),
                frequency: if bounded { frequency } else { frequency * 0.25 },
                phase: rng.random_range(0.0..tau),
            }
        })
        .collect();
    let sway: Vec<(f64, f64, f64)> = (0..3)
        .map(|_| {
            (
                rng.random_range(0.0..0.05),
                rng.random_range(0.2..0.8),
                rng.random_range(0.0..tau),
            )
        })
        .collect();
    (0..frames)
        .map(|f| {
            let t = f as f64 / fps;
            let mut pose = rest.clone();
            for (a, s) in pose.angles.iter_mut().zip(&swings) {
                *a = s.centre + s.amplitude * (tau * s.frequency * t + s.phase).sin();
            }
            for (k, (amp, freq, phase)) in sway.iter().enumerate() {
                pose.translation[k] += amp * (tau * freq * t + phase).sin();
            }
            pose.clamp_to_limits(layout);
            pose
        })
        .collect()
}

/// One synthetic pose-recovery trial, as the recovery test, the basin and accuracy
/// evaluations and the tracking benchmark use it.
#[derive(Debug, Clone)]
pub struct PoseTrial {
    pub truth: Pose,
    /// 4,000 noisy skin points of `truth` (neutral shape): 5 mm noise, 10 % outliers in
    /// the body's bounding box grown by 10 cm.
    pub cloud: crate::observation::PointCloud,
    /// `truth` perturbed by up to the trial's angle and shift.
    pub start: Pose,
}

/// Draws a [`PoseTrial`]: a random body with every angle within `±truth_angle` (rad),
/// its cloud, and a start up to `max_angle` (rad) per joint and `max_shift` (m) away.
pub fn pose_trial(
    model: &Model,
    rng: &mut impl Rng,
    truth_angle: f64,
    max_angle: f64,
    max_shift: f64,
) -> PoseTrial {
    let truth = random_pose(model, rng, truth_angle, 0.0);
    let posed = PosedModel::new(model, &truth, &model.neutral_shape());
    let (points, _) = noisy_cloud(&posed, 4000, 0.005, 0.1, 0.1, rng);
    let cloud = crate::observation::PointCloud::new(points, "synthetic")
        .expect("a posed model's skin sample is not empty");
    let start = perturb_pose(model, &truth, rng, max_angle, max_shift);
    PoseTrial {
        truth,
        cloud,
        start,
    }
}

/// A synthetic capture of `model` with `shape` moving through `poses` (one per frame):
/// every frame has the noisy stereo points of a front pair (`cameras[0]` and a camera
/// `baseline` m to its right; `points` samples, Gaussian noise `noise` m), their lines of
/// sight from `cameras[0]`, and every camera's silhouette (contour rays and, to judge
/// fits, the mask). Frames are drawn in parallel, frame `f` from the seed `seed + f`.
#[allow(clippy::too_many_arguments)]
pub fn observed_sequence(
    model: &Model,
    shape: &crate::pose::Shape,
    poses: &[Pose],
    cameras: &[crate::camera::Camera],
    baseline: f64,
    points: usize,
    noise: f64,
    seed: u64,
) -> Result<crate::pipeline::ObservedSequence, crate::observation::ObservationError> {
    use crate::contour::{ContourOptions, mask_contour_rays};
    use crate::observation::{FrameObservations, PointCloud, SightLines};
    use rand::SeedableRng;
    use rayon::prelude::*;
    let eye = cameras.first().map(|c| c.centre());
    let frames: Vec<(FrameObservations, Vec<image::GrayImage>)> = poses
        .par_iter()
        .enumerate()
        .map(|(f, pose)| {
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed.wrapping_add(f as u64));
            let posed = PosedModel::new(model, pose, shape);
            let (seen, masks) =
                front_pair_observation(&posed, cameras, baseline, points, noise, &mut rng);
            let mut silhouettes = Vec::new();
            for (c, m) in cameras.iter().zip(&masks) {
                if let Some(rays) = mask_contour_rays(c, m, &ContourOptions::default(), "mask")? {
                    silhouettes.push(rays);
                }
            }
            let free_space = match eye {
                Some(eye) if !seen.is_empty() => {
                    let step = seen.len().div_ceil(300).max(1);
                    let chosen: Vec<Point3<f64>> = seen.iter().step_by(step).copied().collect();
                    Some(SightLines::new(
                        eye,
                        &chosen,
                        0.03,
                        "synthetic lines of sight",
                    )?)
                }
                _ => None,
            };
            Ok((
                FrameObservations {
                    points: Some(PointCloud::new(seen, "synthetic stereo")?),
                    silhouettes,
                    free_space,
                    ..Default::default()
                },
                masks,
            ))
        })
        .collect::<Result<_, crate::observation::ObservationError>>()?;
    let (frames, masks): (Vec<_>, Vec<_>) = frames.into_iter().unzip();
    Ok(crate::pipeline::ObservedSequence {
        names: (0..poses.len()).map(|k| format!("{k:06}")).collect(),
        frames,
        source: crate::pipeline::PointSource::Stereo,
        cameras: cameras
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let (w, h) = (2.0 * c.k()[(0, 2)] + 1.0, 2.0 * c.k()[(1, 2)] + 1.0);
                (
                    format!("{k}"),
                    c.clone(),
                    w.round() as u32,
                    h.round() as u32,
                )
            })
            .collect(),
        masks,
        seen_from: eye,
    })
}
