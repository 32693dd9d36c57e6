//! Volume, first and second moments of a posed model's solid `{x : F(x) ≥ L}`, split by
//! the segment `s*` that attains `F = max_s F_s` at each point, integrated on a voxel
//! grid (world frame, metres).
//!
//! The field is sampled at the voxel corners. A voxel whose eight corners are inside
//! the skin and share one dominant segment is counted whole; one whose corners all lie
//! outside is skipped; every other voxel — the skin or a boundary between segments
//! crosses it — is split into `k³` sub-cells. A sub-cell centred at `x` counts with the
//! occupancy `clamp(½ + d/e, 0, 1)`, where `e` is its edge and `d = (F − L)/|∇F|` the
//! first-order distance to the skin: the fraction of a cell that an axis-aligned plane
//! at distance `d` leaves inside. This smooths the inside indicator over one sub-cell
//! across the skin, which removes most of the lattice-counting error of a hard
//! inside/outside test; on a convex surface of radius `R` it adds a volume of relative
//! size about `(e/2R)²` (below 0.05 % for `e` = 2 mm and `R` ≥ 5 cm). A whole cell is a
//! uniform cube: its own second moment `e²/12` per axis is added to the point mass at
//! its centre. A partly filled one is taken as the slab of its inner side that such a
//! plane leaves, with that slab's centroid and second moment, so the first and second
//! moments get the same first-order correction as the volume.
//!
//! Voxels are summed per slab of the grid, slabs in parallel, and the slabs' sums added
//! in slab order, so the result does not depend on the number of threads.

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;

use crate::field::{FieldSample, PosedModel};
use crate::primitive::LEVEL;

/// The corner code of a point outside the skin (inside: the dominant segment's index).
const OUTSIDE: u16 = u16::MAX;

/// Below this `|∇F|` (m⁻¹) a sub-cell's occupancy is its centre's inside test alone.
const FLAT_GRADIENT: f64 = 1e-9;

/// The integrals over one segment's part of the solid: volume `∫ dV` (m³), first moment
/// `∫ r dV` (m⁴) and second moment `∫ r rᵀ dV` (m⁵), with `r = x − reference` in world
/// axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Moments {
    pub volume: f64,
    pub first: Vector3<f64>,
    pub second: Matrix3<f64>,
}

impl Default for Moments {
    fn default() -> Self {
        Moments {
            volume: 0.0,
            first: Vector3::zeros(),
            second: Matrix3::zeros(),
        }
    }
}

impl Moments {
    /// Adds a uniform cube of edge `edge` (m) centred at offset `r`, weighted by
    /// `weight` (its filled volume, m³).
    fn add_cube(&mut self, weight: f64, r: &Vector3<f64>, edge: f64) {
        self.volume += weight;
        self.first += r * weight;
        self.second += (r * r.transpose() + Matrix3::identity() * (edge * edge / 12.0)) * weight;
    }

    /// Adds the filled part of a cube of edge `edge` (m) centred at offset `r` that a
    /// plane with unit normal `inward` (pointing into the solid) leaves inside, a
    /// fraction `fill` of it: a slab of thickness `fill · edge` against the cube's inner
    /// side, with its centroid `(1 − fill) edge / 2` inward of the centre and its own
    /// second moment `(fill · edge)²/12` across the slab, `edge²/12` along it.
    fn add_slab(&mut self, fill: f64, r: &Vector3<f64>, edge: f64, inward: &Vector3<f64>) {
        let weight = fill * edge * edge * edge;
        let centre = r + inward * ((1.0 - fill) * edge / 2.0);
        let across = inward * inward.transpose();
        let own = (Matrix3::identity() - across) * (edge * edge / 12.0)
            + across * ((fill * edge).powi(2) / 12.0);
        self.volume += weight;
        self.first += centre * weight;
        self.second += (centre * centre.transpose() + own) * weight;
    }

    fn add(&mut self, other: &Moments) {
        self.volume += other.volume;
        self.first += other.first;
        self.second += other.second;
    }

    /// The centre of the volume, as an offset from the reference point (m); zero when
    /// the volume is.
    pub fn centroid(&self) -> Vector3<f64> {
        if self.volume > 0.0 {
            self.first / self.volume
        } else {
            Vector3::zeros()
        }
    }

    /// `∫ (|ρ|² I − ρ ρᵀ) dV` with `ρ` taken from the centroid (m⁵): the inertia tensor
    /// about the centre of volume for unit density, in the world axes.
    pub fn inertia_per_density(&self) -> Matrix3<f64> {
        let c = self.centroid();
        let central = self.second - c * c.transpose() * self.volume;
        Matrix3::identity() * central.trace() - central
    }
}

/// A regular grid of voxels: `count` voxels of edge `voxel` from corner `lo` (world, m).
#[derive(Debug, Clone, Copy)]
pub struct VoxelGrid {
    pub lo: Vector3<f64>,
    pub voxel: f64,
    pub count: [usize; 3],
}

impl VoxelGrid {
    /// The grid of voxels of edge `voxel` covering the box `lo`–`hi`.
    pub fn covering(lo: &Vector3<f64>, hi: &Vector3<f64>, voxel: f64) -> VoxelGrid {
        let count = [0, 1, 2].map(|k| (((hi[k] - lo[k]) / voxel).ceil() as usize).max(1));
        VoxelGrid {
            lo: *lo,
            voxel,
            count,
        }
    }

    /// The number of voxel corners, the samples of the first pass.
    pub fn corners(&self) -> u64 {
        self.count
            .iter()
            .fold(1u64, |p, &n| p.saturating_mul((n as u64).saturating_add(1)))
    }

    fn corner(&self, i: usize, j: usize, k: usize) -> Point3<f64> {
        Point3::from(self.lo + Vector3::new(i as f64, j as f64, k as f64) * self.voxel)
    }
}

fn code(sample: FieldSample) -> u16 {
    match sample.segment {
        Some(s) if sample.value >= LEVEL => s as u16,
        _ => OUTSIDE,
    }
}

/// The moments of every segment's part of the solid over `grid`, each about
/// `references[s]` (world, m), with `subsamples` sub-cells per axis in the voxels the
/// skin or a segment boundary crosses.
pub fn integrate(
    posed: &PosedModel,
    grid: &VoxelGrid,
    subsamples: usize,
    references: &[Vector3<f64>],
) -> Vec<Moments> {
    let [nx, ny, nz] = grid.count;
    let row = nx + 1;
    let codes: Vec<Vec<u16>> = (0..=nz)
        .into_par_iter()
        .map(|k| {
            let mut layer = Vec::with_capacity(row * (ny + 1));
            for j in 0..=ny {
                for i in 0..=nx {
                    layer.push(code(posed.field(&grid.corner(i, j, k))));
                }
            }
            layer
        })
        .collect();
    let h = grid.voxel;
    let e = h / subsamples as f64;
    let slabs: Vec<Vec<Moments>> = (0..nz)
        .into_par_iter()
        .map(|k| {
            let mut sums = vec![Moments::default(); references.len()];
            let (below, above) = (&codes[k], &codes[k + 1]);
            for j in 0..ny {
                for i in 0..nx {
                    let at = |layer: &[u16], di: usize, dj: usize| layer[i + di + row * (j + dj)];
                    let c = [
                        at(below, 0, 0),
                        at(below, 1, 0),
                        at(below, 0, 1),
                        at(below, 1, 1),
                        at(above, 0, 0),
                        at(above, 1, 0),
                        at(above, 0, 1),
                        at(above, 1, 1),
                    ];
                    let corner = grid.corner(i, j, k);
                    if c.iter().all(|&x| x == c[0]) {
                        if c[0] != OUTSIDE {
                            let s = usize::from(c[0]);
                            let centre = corner.coords + Vector3::repeat(h / 2.0);
                            sums[s].add_cube(h * h * h, &(centre - references[s]), h);
                        }
                        continue;
                    }
                    for (a, b, c) in cells(subsamples) {
                        let x = corner
                            + Vector3::new(a as f64 + 0.5, b as f64 + 0.5, c as f64 + 0.5) * e;
                        let (sample, gradient) = posed.field_with_gradient(&x);
                        let Some(s) = sample.segment else {
                            continue;
                        };
                        let r = x.coords - references[s];
                        let g = gradient.norm();
                        if g > FLAT_GRADIENT {
                            let fill = (0.5 + (sample.value - LEVEL) / g / e).clamp(0.0, 1.0);
                            if fill > 0.0 {
                                sums[s].add_slab(fill, &r, e, &(gradient / g));
                            }
                        } else if sample.value >= LEVEL {
                            sums[s].add_cube(e * e * e, &r, e);
                        }
                    }
                }
            }
            sums
        })
        .collect();
    let mut total = vec![Moments::default(); references.len()];
    for slab in &slabs {
        for (t, m) in total.iter_mut().zip(slab) {
            t.add(m);
        }
    }
    total
}

/// The sub-cells `(a, b, c)` of a voxel split `k` ways per axis.
fn cells(k: usize) -> impl Iterator<Item = (usize, usize, usize)> {
    (0..k).flat_map(move |c| (0..k).flat_map(move |b| (0..k).map(move |a| (a, b, c))))
}
