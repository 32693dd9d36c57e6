//! The subject in a whole-scene stereo cloud, for captures without masks: stereo then
//! matches the floor and the walls too, and the fit must only see the body.
//!
//! Three steps, each a plain geometric rule:
//! 1. the floor: the densest slab of heights (along the world's up axis) in the lowest
//!    part of the cloud is a floor when it holds at least `floor_fraction` of the points;
//!    its points, and everything below it, are dropped;
//! 2. connected pieces: the remaining points are binned into `cluster_voxel` cells and
//!    split into 26-connected components;
//! 3. the subject: of the components that hold at least `min_points`, the one whose
//!    centroid lies nearest where the rig is aimed ([`rig_aim`]): the point closest to
//!    every camera's optical axis, or, for parallel axes, the nearest along their common
//!    line of sight among those within `aim_radius` of it.
//!
//! Hand-written: a histogram and a voxel flood fill; a point-cloud library for this would
//! be a large dependency for little.

use std::collections::HashMap;

use nalgebra::{Point2, Point3, Vector3};

use crate::camera::Camera;

/// Tunables of [`isolate_subject`].
#[derive(Debug, Clone)]
pub struct SubjectOptions {
    /// Height slab of the floor search and half-thickness of the floor removed, metres.
    /// Default 0.03.
    pub floor_slab: f64,
    /// A slab is a floor when it holds at least this fraction of the points. Default 0.1.
    pub floor_fraction: f64,
    /// Cell of the connectivity test, metres. Default 0.04.
    pub cluster_voxel: f64,
    /// The subject must hold at least this many points. Default 200.
    pub min_points: usize,
    /// With parallel camera axes, the subject's centroid must lie within this distance
    /// of their common line of sight, metres. Default 0.75.
    pub aim_radius: f64,
}

impl Default for SubjectOptions {
    fn default() -> Self {
        SubjectOptions {
            floor_slab: 0.03,
            floor_fraction: 0.1,
            cluster_voxel: 0.04,
            min_points: 200,
            aim_radius: 0.75,
        }
    }
}

/// Where a rig looks: the point nearest (least squares) to every camera's optical axis
/// when the axes converge, else (near-parallel axes) the line along their mean direction
/// from the cameras' mean centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Aim {
    Point(Point3<f64>),
    Line(Point3<f64>, Vector3<f64>),
}

/// The rig's [`Aim`]; `None` without cameras.
pub fn rig_aim(cameras: &[&Camera]) -> Option<Aim> {
    if cameras.is_empty() {
        return None;
    }
    let mut a = nalgebra::Matrix3::zeros();
    let mut b = Vector3::zeros();
    let (mut origin, mut direction) = (Vector3::zeros(), Vector3::zeros());
    for camera in cameras {
        let k = camera.k();
        let (o, d) = camera.ray(&Point2::new(k[(0, 2)], k[(1, 2)]));
        let m = nalgebra::Matrix3::identity() - d.as_ref() * d.transpose();
        a += m;
        b += m * o.coords;
        origin += o.coords;
        direction += d.as_ref();
    }
    let n = cameras.len() as f64;
    // Converging axes: the normal matrix is well conditioned in every direction.
    let weakest = a.symmetric_eigen().eigenvalues.min();
    if cameras.len() >= 2 && weakest > 0.05 * n {
        if let Some(inv) = a.try_inverse() {
            return Some(Aim::Point(Point3::from(inv * b)));
        }
    }
    Some(Aim::Line(
        Point3::from(origin / n),
        direction.try_normalize(1e-12).unwrap_or_else(Vector3::z),
    ))
}

/// The subject's points of a whole-scene cloud (see the module doc); `up` is the world's
/// unit up vector, `aim` where the rig looks ([`rig_aim`]). Empty when no piece fits.
pub fn isolate_subject(
    points: &[Point3<f64>],
    up: &Vector3<f64>,
    aim: &Aim,
    options: &SubjectOptions,
) -> Vec<Point3<f64>> {
    if points.is_empty() {
        return Vec::new();
    }
    // 1. The floor: the fullest height slab among the lowest half of the heights.
    let heights: Vec<f64> = points.iter().map(|p| p.coords.dot(up)).collect();
    let mut sorted = heights.clone();
    sorted.sort_by(f64::total_cmp);
    let (low, median) = (sorted[0], sorted[sorted.len() / 2]);
    let slab = options.floor_slab;
    let bins = (((median - low) / slab).ceil() as usize).max(1);
    let mut counts = vec![0usize; bins + 1];
    for &h in &heights {
        if h <= median {
            counts[(((h - low) / slab) as usize).min(bins)] += 1;
        }
    }
    let (fullest, &count) = counts
        .iter()
        .enumerate()
        .max_by_key(|&(_, c)| *c)
        .unwrap_or((0, &0));
    let floor = (count as f64 >= options.floor_fraction * points.len() as f64)
        .then_some(low + (fullest as f64 + 0.5) * slab);
    let kept: Vec<Point3<f64>> = points
        .iter()
        .zip(&heights)
        .filter(|(_, h)| floor.is_none_or(|f| **h > f + slab))
        .map(|(p, _)| *p)
        .collect();
    // 2. 26-connected pieces of occupied cells.
    let cell = |p: &Point3<f64>| {
        let c = p.coords / options.cluster_voxel;
        (c.x.floor() as i64, c.y.floor() as i64, c.z.floor() as i64)
    };
    let mut cells: HashMap<(i64, i64, i64), Vec<usize>> = HashMap::new();
    for (i, p) in kept.iter().enumerate() {
        cells.entry(cell(p)).or_default().push(i);
    }
    let mut keys: Vec<(i64, i64, i64)> = cells.keys().copied().collect();
    keys.sort_unstable();
    let mut label: HashMap<(i64, i64, i64), usize> = HashMap::new();
    let mut pieces: Vec<Vec<usize>> = Vec::new();
    for &start in &keys {
        if label.contains_key(&start) {
            continue;
        }
        let id = pieces.len();
        let mut members = Vec::new();
        let mut stack = vec![start];
        label.insert(start, id);
        while let Some(c) = stack.pop() {
            members.extend_from_slice(&cells[&c]);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        let n = (c.0 + dx, c.1 + dy, c.2 + dz);
                        if cells.contains_key(&n) && !label.contains_key(&n) {
                            label.insert(n, id);
                            stack.push(n);
                        }
                    }
                }
            }
        }
        pieces.push(members);
    }
    // 3. The large-enough piece nearest the centre of view.
    pieces
        .into_iter()
        .filter(|m| m.len() >= options.min_points)
        .filter_map(|m| {
            let c = m.iter().map(|&i| kept[i].coords).sum::<Vector3<f64>>() / m.len() as f64;
            let score = match aim {
                Aim::Point(p) => (c - p.coords).norm(),
                Aim::Line(o, d) => {
                    let along = (c - o.coords).dot(d);
                    let off = (c - o.coords - d * along).norm();
                    if off > options.aim_radius || along <= 0.0 {
                        return None;
                    }
                    along
                }
            };
            Some((score, m))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, m)| m.into_iter().map(|i| kept[i]).collect())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_body_is_kept_and_the_floor_and_wall_dropped() {
        let up = Vector3::z();
        let mut points = Vec::new();
        // Floor: a 4 × 4 m grid at z = 0.
        for i in 0..200 {
            for j in 0..200 {
                points.push(Point3::new(
                    -2.0 + i as f64 * 0.02,
                    -2.0 + j as f64 * 0.02,
                    0.0,
                ));
            }
        }
        // A wall 4 m behind, 2 m high.
        for i in 0..200 {
            for k in 1..100 {
                points.push(Point3::new(-2.0 + i as f64 * 0.02, 4.0, k as f64 * 0.02));
            }
        }
        // The "body": a vertical column of points at the centre, standing on the floor.
        let body: Vec<Point3<f64>> = (0..2000)
            .map(|k| {
                let a = k as f64 * 0.7;
                Point3::new(0.15 * a.cos(), 0.15 * a.sin(), 0.01 + k as f64 * 0.0009)
            })
            .collect();
        points.extend(&body);
        let subject = isolate_subject(
            &points,
            &up,
            &Aim::Point(Point3::new(0.0, 0.0, 1.0)),
            &SubjectOptions::default(),
        );
        // The body's lowest few centimetres go with the floor.
        assert!(
            subject.len() > 1800 && subject.len() <= body.len(),
            "{}",
            subject.len()
        );
        assert!(subject.iter().all(|p| p.x.abs() < 0.2 && p.y.abs() < 0.2));
        // Seen by parallel cameras from −y: the nearest piece on their line of sight.
        let line = Aim::Line(Point3::new(0.0, -3.0, 1.0), Vector3::y());
        let along = isolate_subject(&points, &up, &line, &SubjectOptions::default());
        assert_eq!(along, subject);
    }
}
