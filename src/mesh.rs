//! Display meshes of the skin `max_s F_s = L` (docs/method.md §1, "Display surface").
//!
//! Each segment's level set `F_s = L` is extracted on its own regular grid (in the
//! segment frame, so the grid follows the bone) with Naive Surface Nets from the
//! `fast-surface-nets` crate, then placed in the world. Every vertex is tagged with its
//! segment, which gives rigid skin weights for export. The result is one closed piece
//! per segment; pieces interpenetrate at the joints exactly as the segments' solids do,
//! so the union seen from outside is the skin. Field evaluation stays the truth; meshes
//! are for people.

use fast_surface_nets::ndshape::{RuntimeShape, Shape as _};
use fast_surface_nets::{SurfaceNetsBuffer, surface_nets};
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use crate::field::PosedModel;
use crate::primitive::LEVEL;

/// A triangle mesh: vertex positions (world frame, metres) and counter-clockwise
/// triangles (outward normals by the right-hand rule).
#[derive(Debug, Clone, Default)]
pub struct TriMesh {
    pub vertices: Vec<Point3<f64>>,
    pub triangles: Vec<[u32; 3]>,
    /// Optional per-vertex label (for body meshes: the segment index).
    pub labels: Option<Vec<u32>>,
}

/// Options of mesh extraction.
#[derive(Debug, Clone)]
pub struct MeshOptions {
    /// Grid spacing, metres. Default 5 mm.
    pub voxel: f64,
}

impl Default for MeshOptions {
    fn default() -> Self {
        MeshOptions { voxel: 0.005 }
    }
}

/// Bytes per grid sample while a segment is meshed: its field value (`f32`) and the
/// surface-nets index of the sample (`u32`).
const BYTES_PER_SAMPLE: u64 = 8;

/// Above this many bytes for all segments' grids together, [`extract`] meshes the
/// segments one after another (each grid still filled in parallel) instead of at once.
const PARALLEL_BYTES: u64 = 1 << 30;

/// The bytes of each segment's grid.
fn grid_bytes(posed: &PosedModel, options: &MeshOptions) -> Vec<u64> {
    let h = options.voxel;
    (0..posed.model().segments().len())
        .map(|s| {
            surface_box(posed, s).map_or(0, |(lo, hi)| {
                (0..3)
                    .map(|k| ((hi[k] - lo[k]) / h).ceil().min(1e7) as u64 + 5)
                    .fold(1u64, u64::saturating_mul)
                    .saturating_mul(BYTES_PER_SAMPLE)
            })
        })
        .collect()
}

/// The memory [`extract`] needs at most for its grids, bytes: all segments' grids when
/// they are meshed at once (up to 1 GiB), else the largest one. Grows as `1 / voxel³`:
/// halving the voxel takes 8 times more. It does not depend on the number of threads.
pub fn memory_estimate(posed: &PosedModel, options: &MeshOptions) -> u64 {
    let grids = grid_bytes(posed, options);
    let all = grids.iter().copied().fold(0u64, u64::saturating_add);
    if all <= PARALLEL_BYTES {
        all
    } else {
        grids.into_iter().max().unwrap_or(0)
    }
}

/// Extracts the skin of a posed model as a triangle mesh (world frame, metres,
/// counter-clockwise seen from outside), with each vertex labelled by its segment.
pub fn extract(posed: &PosedModel, options: &MeshOptions) -> TriMesh {
    let n = posed.model().segments().len();
    let all = grid_bytes(posed, options)
        .into_iter()
        .fold(0u64, u64::saturating_add);
    // Segments at once while their grids are small together; else one at a time, so
    // that memory is bounded by the largest grid (`memory_estimate`).
    let pieces: Vec<TriMesh> = if all <= PARALLEL_BYTES {
        (0..n)
            .into_par_iter()
            .map(|s| extract_segment(posed, s, options))
            .collect()
    } else {
        (0..n).map(|s| extract_segment(posed, s, options)).collect()
    };
    let mut out = TriMesh {
        labels: Some(Vec::new()),
        ..TriMesh::default()
    };
    for (s, piece) in pieces.into_iter().enumerate() {
        let base = out.vertices.len() as u32;
        out.vertices.extend(piece.vertices.iter());
        if let Some(labels) = out.labels.as_mut() {
            labels.extend(std::iter::repeat_n(s as u32, piece.vertices.len()));
        }
        out.triangles
            .extend(piece.triangles.iter().map(|t| t.map(|v| v + base)));
    }
    out
}

/// The box (segment frame `y`) outside which `F_s < L` for sure: a segment of `n`
/// metaballs reaches `L` only where some metaball has `d ≤ ln(2n)/2`.
fn surface_box(posed: &PosedModel, s: usize) -> Option<(Vector3<f64>, Vector3<f64>)> {
    let model = posed.model();
    let range = model.segments()[s].primitives.clone();
    if range.is_empty() {
        return None;
    }
    let reach = ((2.0 * range.len() as f64).ln() / 2.0).sqrt() / crate::primitive::CUTOFF_D.sqrt();
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    for m in &model.primitives()[range] {
        let half = m.cutoff_half_extents() * reach;
        let (a, b) = posed.segment_box(s, &(m.centre() - half), &(m.centre() + half));
        lo = lo.inf(&a);
        hi = hi.sup(&b);
    }
    Some((lo, hi))
}

fn extract_segment(posed: &PosedModel, s: usize, options: &MeshOptions) -> TriMesh {
    let Some((lo, hi)) = surface_box(posed, s) else {
        return TriMesh::default();
    };
    let h = options.voxel;
    // Two voxels of padding outside the surface box keep every boundary sample outside.
    let origin = lo - Vector3::repeat(2.0 * h);
    let dims: [u32; 3] = std::array::from_fn(|k| (((hi[k] - lo[k]) / h).ceil() as u32) + 5);
    let shape = RuntimeShape::<u32, 3>::new(dims);
    let ln_level = LEVEL.ln() as f32;
    let sdf: Vec<f32> = (0..shape.size())
        .into_par_iter()
        .map(|i| {
            let [x, y, z] = shape.delinearize(i);
            let p = origin + Vector3::new(x as f64, y as f64, z as f64) * h;
            let f = posed.segment_field_local(s, &p);
            ln_level - (f.max(1e-30).ln() as f32)
        })
        .collect();
    let mut buffer = SurfaceNetsBuffer::default();
    surface_nets(&sdf, &shape, [0; 3], dims.map(|d| d - 1), &mut buffer);
    let (rot, o) = posed.segment_frame(s);
    let vertices: Vec<Point3<f64>> = buffer
        .positions
        .iter()
        .map(|p| {
            let y = origin + Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) * h;
            Point3::from(o + rot * y)
        })
        .collect();
    let mut triangles: Vec<[u32; 3]> = buffer
        .indices
        .chunks_exact(3)
        .map(|t| [t[0], t[1], t[2]])
        .collect();
    if signed_volume(&vertices, &triangles) < 0.0 {
        for t in triangles.iter_mut() {
            t.swap(1, 2);
        }
    }
    TriMesh {
        vertices,
        triangles,
        labels: None,
    }
}

/// `n` points uniform on the surface of a triangle mesh (area-weighted triangle, then
/// uniform barycentric coordinates); turns a posed character mesh into a synthetic scan.
pub fn sample_triangles(mesh: &TriMesh, n: usize, rng: &mut impl rand::Rng) -> Vec<Point3<f64>> {
    let areas: Vec<f64> = mesh
        .triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
            0.5 * (b - a).cross(&(c - a)).norm()
        })
        .collect();
    let mut cumulative = Vec::with_capacity(areas.len());
    let mut total = 0.0;
    for a in &areas {
        total += a;
        cumulative.push(total);
    }
    if total <= 0.0 {
        return Vec::new();
    }
    (0..n)
        .map(|_| {
            let pick = rng.random_range(0.0..total);
            let k = cumulative
                .partition_point(|&c| c < pick)
                .min(areas.len() - 1);
            let [a, b, c] = mesh.triangles[k].map(|i| mesh.vertices[i as usize]);
            let (mut u, mut v) = (rng.random_range(0.0..1.0), rng.random_range(0.0..1.0));
            if u + v > 1.0 {
                (u, v) = (1.0 - u, 1.0 - v);
            }
            a + (b - a) * u + (c - a) * v
        })
        .collect()
}

/// Closest point of triangle (a, b, c) to p (Ericson, Real-Time Collision Detection §5.1.5).
pub fn closest_point_on_triangle(
    p: &Point3<f64>,
    a: &Point3<f64>,
    b: &Point3<f64>,
    c: &Point3<f64>,
) -> Point3<f64> {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// Distance (m) from each point to the nearest triangle of `mesh` (exact; parallel).
/// For scoring clouds and fits against a true surface.
pub fn distances_to_mesh(points: &[Point3<f64>], mesh: &TriMesh) -> Vec<f64> {
    let index = TriangleGrid::new(mesh);
    points.par_iter().map(|p| index.distance(p)).collect()
}

/// Triangles binned into a uniform grid of cells (each triangle in every cell its
/// bounding box touches), for nearest-triangle queries: rings of cells around the query
/// are searched outwards until no nearer triangle can lie beyond them.
///
/// Hand-written: a spatial index for one query type is a few dozen lines; the geometry
/// crates that offer one bring their own, different nalgebra.
struct TriangleGrid<'m> {
    mesh: &'m TriMesh,
    origin: Vector3<f64>,
    cell: f64,
    dims: [usize; 3],
    /// Triangle indices of each cell, as ranges of `entries`.
    starts: Vec<u32>,
    entries: Vec<u32>,
}

impl<'m> TriangleGrid<'m> {
    fn new(mesh: &'m TriMesh) -> TriangleGrid<'m> {
        let (mut lo, mut hi) = (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        );
        for v in &mesh.vertices {
            lo = lo.inf(&v.coords);
            hi = hi.sup(&v.coords);
        }
        let extent = (hi - lo).map(|e| e.max(1e-6));
        // About as many cells as triangles, at most 64 per axis.
        let volume = extent.x * extent.y * extent.z;
        let cell = (volume / mesh.triangles.len().max(1) as f64)
            .cbrt()
            .max(extent.max() / 64.0)
            .max(1e-6);
        let dims = [0, 1, 2].map(|k| ((extent[k] / cell).ceil() as usize).max(1));
        let cell_of = |p: &Vector3<f64>| {
            [0, 1, 2].map(|k| (((p[k] - lo[k]) / cell).floor().max(0.0) as usize).min(dims[k] - 1))
        };
        let flat = |c: [usize; 3]| (c[2] * dims[1] + c[1]) * dims[0] + c[0];
        let mut buckets: Vec<Vec<u32>> = vec![Vec::new(); dims[0] * dims[1] * dims[2]];
        for (t, tri) in mesh.triangles.iter().enumerate() {
            let [a, b, c] = tri.map(|i| mesh.vertices[i as usize].coords);
            let (c0, c1) = (cell_of(&a.inf(&b).inf(&c)), cell_of(&a.sup(&b).sup(&c)));
            for z in c0[2]..=c1[2] {
                for y in c0[1]..=c1[1] {
                    for x in c0[0]..=c1[0] {
                        buckets[flat([x, y, z])].push(t as u32);
                    }
                }
            }
        }
        let mut starts = Vec::with_capacity(buckets.len() + 1);
        let mut entries = Vec::new();
        for b in buckets {
            starts.push(entries.len() as u32);
            entries.extend(b);
        }
        starts.push(entries.len() as u32);
        TriangleGrid {
            mesh,
            origin: lo,
            cell,
            dims,
            starts,
            entries,
        }
    }

    fn distance(&self, p: &Point3<f64>) -> f64 {
        let [nx, ny, nz] = self.dims.map(|d| d as i64);
        let centre: [i64; 3] =
            [0, 1, 2].map(|k| ((p[k] - self.origin[k]) / self.cell).floor() as i64);
        // Distance from p to the grid's box: rings nearer than that are empty.
        let mut best = f64::INFINITY;
        let max_ring = nx.max(ny).max(nz) + centre.iter().map(|c| c.abs()).max().unwrap_or(0) + 1;
        for ring in 0..=max_ring {
            // Every triangle not yet seen lies at least (ring − 1) cells away.
            if best.is_finite() && best <= (ring as f64 - 1.0) * self.cell {
                break;
            }
            for z in centre[2] - ring..=centre[2] + ring {
                for y in centre[1] - ring..=centre[1] + ring {
                    for x in centre[0] - ring..=centre[0] + ring {
                        let on_shell = (x - centre[0]).abs() == ring
                            || (y - centre[1]).abs() == ring
                            || (z - centre[2]).abs() == ring;
                        if !on_shell || x < 0 || y < 0 || z < 0 || x >= nx || y >= ny || z >= nz {
                            continue;
                        }
                        let flat = ((z * ny + y) * nx + x) as usize;
                        let range = self.starts[flat] as usize..self.starts[flat + 1] as usize;
                        for &t in &self.entries[range] {
                            let [a, b, c] = self.mesh.triangles[t as usize]
                                .map(|i| self.mesh.vertices[i as usize]);
                            best = best.min((p - closest_point_on_triangle(p, &a, &b, &c)).norm());
                        }
                    }
                }
            }
        }
        best
    }
}

/// Signed volume enclosed by a closed triangle mesh (positive for outward normals).
pub fn signed_volume(vertices: &[Point3<f64>], triangles: &[[u32; 3]]) -> f64 {
    triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| vertices[i as usize].coords);
            a.dot(&b.cross(&c)) / 6.0
        })
        .sum()
}

/// Counts of a mesh's topology, to check that it is closed and in one piece per label.
#[derive(Debug, Clone, PartialEq)]
pub struct Topology {
    /// Edges not shared by exactly two triangles of opposite orientation.
    pub open_or_bad_edges: usize,
    /// Connected components (through shared vertices) per label.
    pub components_per_label: Vec<usize>,
}

/// Computes [`Topology`] of a labelled mesh (labels absent: one label).
pub fn topology(mesh: &TriMesh) -> Topology {
    use std::collections::HashMap;
    let mut edges: HashMap<(u32, u32), i32> = HashMap::new();
    for t in &mesh.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let key = (a.min(b), a.max(b));
            *edges.entry(key).or_insert(0) += if a < b { 1 } else { 1000 };
        }
    }
    let open_or_bad_edges = edges.values().filter(|&&v| v != 1001).count();
    // Union-find over vertices.
    let mut parent: Vec<u32> = (0..mesh.vertices.len() as u32).collect();
    fn find(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            parent[i as usize] = parent[parent[i as usize] as usize];
            i = parent[i as usize];
        }
        i
    }
    for t in &mesh.triangles {
        let a = find(&mut parent, t[0]);
        for &v in &t[1..] {
            let b = find(&mut parent, v);
            parent[b as usize] = a;
        }
    }
    let labels = mesh
        .labels
        .clone()
        .unwrap_or_else(|| vec![0; mesh.vertices.len()]);
    let n_labels = labels.iter().max().map_or(0, |m| *m as usize + 1);
    let mut roots: Vec<std::collections::BTreeSet<u32>> = vec![Default::default(); n_labels];
    for v in 0..mesh.vertices.len() as u32 {
        let r = find(&mut parent, v);
        roots[labels[v as usize] as usize].insert(r);
    }
    Topology {
        open_or_bad_edges,
        components_per_label: roots.iter().map(|r| r.len()).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Model;

    #[test]
    fn distances_to_a_triangle_are_exact() {
        let mesh = TriMesh {
            vertices: vec![
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(1.0, 0.0, 0.0),
                Point3::new(0.0, 1.0, 0.0),
            ],
            triangles: vec![[0, 1, 2]],
            labels: None,
        };
        let points = [
            Point3::new(0.2, 0.2, 0.5),   // above the face
            Point3::new(-1.0, -1.0, 0.0), // nearest the corner at the origin
            Point3::new(0.5, -2.0, 0.0),  // nearest the edge on the x axis
            Point3::new(1.0, 1.0, 0.0),   // nearest the hypotenuse
        ];
        let d = distances_to_mesh(&points, &mesh);
        let expected = [0.5, 2f64.sqrt(), 2.0, 0.5f64.sqrt()];
        for (got, want) in d.iter().zip(expected) {
            assert!((got - want).abs() < 1e-12, "{got} vs {want}");
        }
    }

    #[test]
    fn grid_distances_equal_brute_force() {
        use rand::{Rng, SeedableRng, rngs::StdRng};
        let model = Model::human();
        let posed = PosedModel::new(&model, &model.rest_pose(), &model.neutral_shape());
        let mesh = extract(&posed, &MeshOptions { voxel: 0.02 });
        let mut rng = StdRng::seed_from_u64(1);
        let points: Vec<Point3<f64>> = (0..300)
            .map(|_| {
                Point3::new(
                    rng.random_range(-1.5..1.5),
                    rng.random_range(-0.5..2.5),
                    rng.random_range(-1.5..1.5),
                )
            })
            .collect();
        let fast = distances_to_mesh(&points, &mesh);
        for (p, d) in points.iter().zip(fast) {
            let brute = mesh
                .triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
                    (p - closest_point_on_triangle(p, &a, &b, &c)).norm()
                })
                .fold(f64::INFINITY, f64::min);
            assert!((d - brute).abs() < 1e-12, "{d} vs {brute}");
        }
    }

    #[test]
    fn human_mesh_is_closed_one_piece_per_segment_and_person_sized() {
        let model = Model::human();
        let posed = PosedModel::new(&model, &model.rest_pose(), &model.neutral_shape());
        let mesh = extract(&posed, &MeshOptions::default());
        let topo = topology(&mesh);
        assert_eq!(topo.open_or_bad_edges, 0);
        assert_eq!(topo.components_per_label, vec![1; model.segments().len()]);
        let (lo, hi) = mesh
            .vertices
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v.y), hi.max(v.y))
            });
        let height = hi - lo;
        assert!((1.6..=1.9).contains(&height), "height {height}");
        assert!(lo.abs() < 0.02, "feet on the floor: {lo}");
        // Every vertex lies on its segment's level set to within a fraction of a voxel.
        for (v, &s) in mesh
            .vertices
            .iter()
            .zip(mesh.labels.as_ref().unwrap())
            .step_by(37)
        {
            let (f, g) = posed.segment_field_with_gradient(s as usize, v);
            let distance = (f - LEVEL).abs() / g.norm();
            assert!(
                distance < 0.003,
                "vertex {v} off the surface by {distance} m"
            );
        }
    }
}
