//! Plane sections of a skin: the closed outlines where a plane cuts a field's level set
//! (marching squares on a grid in the plane) or a triangle mesh (triangle–plane
//! intersections chained into loops), and what a tape measure reads around one of them
//! (the perimeter of its convex hull).
//!
//! Outlines are polygons in the plane's own coordinates `(a, b)`, metres, with the
//! plane's origin at `(0, 0)`.

use nalgebra::{Point2, Point3, Vector3};

use crate::mesh::TriMesh;

/// A plane in the world with an orthonormal frame: `x = origin + a u + b v`, `normal =
/// u × v` up to sign. Metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SectionPlane {
    pub origin: Point3<f64>,
    /// Unit normal (for a measurement level, the bone direction).
    pub normal: Vector3<f64>,
    /// Unit in-plane axes, perpendicular to each other and to `normal`.
    pub u: Vector3<f64>,
    pub v: Vector3<f64>,
}

impl SectionPlane {
    /// The world point at plane coordinates `p`.
    pub fn to_world(&self, p: &Point2<f64>) -> Point3<f64> {
        self.origin + self.u * p.x + self.v * p.y
    }

    /// The plane coordinates of the projection of `x` onto the plane.
    pub fn to_plane(&self, x: &Point3<f64>) -> Point2<f64> {
        let d = x - self.origin;
        Point2::new(d.dot(&self.u), d.dot(&self.v))
    }

    /// Signed distance of `x` from the plane along `normal`, metres.
    pub fn distance(&self, x: &Point3<f64>) -> f64 {
        (x - self.origin).dot(&self.normal)
    }
}

/// A closed outline: its vertices in order (the last joins the first).
pub type Outline = Vec<Point2<f64>>;

/// A regular grid of samples in a plane: `value(i, j)` at plane coordinates
/// `start + (i step, j step)`; the level set `value = 0` is traced, positive inside.
pub struct SectionGrid {
    pub start: Point2<f64>,
    pub step: f64,
    /// Samples per axis.
    pub size: (usize, usize),
    /// Row-major values, `i + size.0 · j`; positive inside.
    pub values: Vec<f64>,
}

/// Traces every closed outline of `value = 0` on a grid by marching squares, with the
/// crossing on each cell edge placed by linear interpolation. Samples beyond the grid's
/// border count as outside, so every outline closes. Saddle cells are resolved by the
/// mean of their four corners.
pub fn trace_outlines(grid: &SectionGrid) -> Vec<Outline> {
    let (na, nb) = grid.size;
    // A frame of outside samples around the grid.
    let w = na + 2;
    let h = nb + 2;
    let value = |i: usize, j: usize| -> f64 {
        if i == 0 || j == 0 || i > na || j > nb {
            -1.0
        } else {
            grid.values[(i - 1) + na * (j - 1)]
        }
    };
    let position = |i: usize, j: usize| -> Point2<f64> {
        Point2::new(
            grid.start.x + (i as f64 - 1.0) * grid.step,
            grid.start.y + (j as f64 - 1.0) * grid.step,
        )
    };
    // Edge ids: horizontal edge (i, j)–(i+1, j) is 2 (i + w j), vertical (i, j)–(i, j+1)
    // is 2 (i + w j) + 1.
    let horizontal = |i: usize, j: usize| 2 * (i + w * j);
    let vertical = |i: usize, j: usize| 2 * (i + w * j) + 1;
    let crossing = |edge: usize| -> Point2<f64> {
        let cell = edge / 2;
        let (i, j) = (cell % w, cell / w);
        let (i1, j1) = if edge % 2 == 0 {
            (i + 1, j)
        } else {
            (i, j + 1)
        };
        let (v0, v1) = (value(i, j), value(i1, j1));
        let t = (v0 / (v0 - v1)).clamp(0.0, 1.0);
        let (p0, p1) = (position(i, j), position(i1, j1));
        p0 + (p1 - p0) * t
    };
    let mut segments: Vec<[usize; 2]> = Vec::new();
    for j in 0..h - 1 {
        for i in 0..w - 1 {
            let v = [
                value(i, j),
                value(i + 1, j),
                value(i + 1, j + 1),
                value(i, j + 1),
            ];
            let case = v
                .iter()
                .enumerate()
                .fold(0, |c, (k, &x)| c | (usize::from(x >= 0.0) << k));
            if case == 0 || case == 15 {
                continue;
            }
            let e = [
                horizontal(i, j),
                vertical(i + 1, j),
                horizontal(i, j + 1),
                vertical(i, j),
            ];
            let centre_inside = v.iter().sum::<f64>() >= 0.0;
            let mut push = |a: usize, b: usize| segments.push([e[a], e[b]]);
            match case {
                1 | 14 => push(3, 0),
                2 | 13 => push(0, 1),
                3 | 12 => push(3, 1),
                4 | 11 => push(1, 2),
                6 | 9 => push(0, 2),
                7 | 8 => push(3, 2),
                5 => {
                    if centre_inside {
                        push(0, 1);
                        push(2, 3);
                    } else {
                        push(3, 0);
                        push(1, 2);
                    }
                }
                10 => {
                    if centre_inside {
                        push(3, 0);
                        push(1, 2);
                    } else {
                        push(0, 1);
                        push(2, 3);
                    }
                }
                _ => {}
            }
        }
    }
    chain(&segments, crossing)
        .into_iter()
        .filter(|o| o.len() >= 3)
        .collect()
}

/// Chains segments between keyed points into closed loops; segments whose chain does
/// not close (an open mesh) are dropped. `point` gives a key's position. Loops start at
/// their lowest-numbered segment, so the result does not depend on hashing.
fn chain<K: Ord + Copy>(segments: &[[K; 2]], point: impl Fn(K) -> Point2<f64>) -> Vec<Outline> {
    // Every key's segments, through a sorted list of (key, segment).
    let mut ends: Vec<(K, usize)> = segments
        .iter()
        .enumerate()
        .flat_map(|(s, &[a, b])| [(a, s), (b, s)])
        .collect();
    ends.sort_unstable_by(|x, y| x.0.cmp(&y.0).then(x.1.cmp(&y.1)));
    let next_at = |key: K, used: &[bool]| -> Option<usize> {
        let start = ends.partition_point(|e| e.0 < key);
        ends[start..]
            .iter()
            .take_while(|e| e.0 == key)
            .map(|e| e.1)
            .find(|&s| !used[s])
    };
    let mut used = vec![false; segments.len()];
    let mut loops = Vec::new();
    for first in 0..segments.len() {
        if used[first] {
            continue;
        }
        used[first] = true;
        let [start, mut key] = segments[first];
        let mut outline = vec![point(start)];
        let closed = loop {
            if key == start {
                break true;
            }
            outline.push(point(key));
            let Some(next) = next_at(key, &used) else {
                break false;
            };
            used[next] = true;
            let [a, b] = segments[next];
            key = if a == key { b } else { a };
        };
        if closed {
            loops.push(outline);
        }
    }
    loops
}

/// The outlines where `plane` cuts a closed triangle mesh: each triangle the plane
/// crosses gives a segment between the crossings of two of its edges, and segments that
/// share an edge are chained. Vertices at identical positions are merged first (meshes
/// split at texture seams); a vertex exactly on the plane counts as on its positive
/// side. Chains that do not close (holes in the mesh) are dropped.
pub fn mesh_outlines(mesh: &TriMesh, plane: &SectionPlane) -> Vec<Outline> {
    let weld = weld_vertices(&mesh.vertices);
    let distance: Vec<f64> = mesh.vertices.iter().map(|x| plane.distance(x)).collect();
    let side = |v: u32| distance[weld[v as usize] as usize] >= 0.0;
    let mut segments: Vec<[(u32, u32); 2]> = Vec::new();
    for t in &mesh.triangles {
        let t = t.map(|v| weld[v as usize]);
        let mut crossed = [(0u32, 0u32); 2];
        let mut n = 0;
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            if side(a) != side(b) {
                if n < 2 {
                    crossed[n] = (a.min(b), a.max(b));
                }
                n += 1;
            }
        }
        if n == 2 {
            segments.push(crossed);
        }
    }
    chain(&segments, |(a, b)| {
        let (da, db) = (distance[a as usize], distance[b as usize]);
        let t = da / (da - db);
        let x =
            mesh.vertices[a as usize] + (mesh.vertices[b as usize] - mesh.vertices[a as usize]) * t;
        plane.to_plane(&x)
    })
}

/// For every vertex, the index of the first vertex at exactly the same position.
fn weld_vertices(vertices: &[Point3<f64>]) -> Vec<u32> {
    let key = |i: usize| vertices[i].coords.map(f64::to_bits);
    let mut order: Vec<usize> = (0..vertices.len()).collect();
    order.sort_by(|&a, &b| {
        let (ka, kb) = (key(a), key(b));
        (ka.x, ka.y, ka.z, a).cmp(&(kb.x, kb.y, kb.z, b))
    });
    let mut weld: Vec<u32> = (0..vertices.len() as u32).collect();
    for pair in order.windows(2) {
        if key(pair[0]) == key(pair[1]) {
            weld[pair[1]] = weld[pair[0]];
        }
    }
    weld
}

/// Whether `p` lies inside the outline (even–odd rule).
pub fn contains(outline: &[Point2<f64>], p: &Point2<f64>) -> bool {
    let mut inside = false;
    let n = outline.len();
    for k in 0..n {
        let (a, b) = (outline[k], outline[(k + 1) % n]);
        if (a.y > p.y) != (b.y > p.y) {
            let x = a.x + (p.y - a.y) / (b.y - a.y) * (b.x - a.x);
            if x > p.x {
                inside = !inside;
            }
        }
    }
    inside
}

/// The area an outline encloses, m² (absolute: either orientation).
pub fn area(outline: &[Point2<f64>]) -> f64 {
    let n = outline.len();
    (0..n)
        .map(|k| {
            let (a, b) = (outline[k], outline[(k + 1) % n]);
            a.x * b.y - b.x * a.y
        })
        .sum::<f64>()
        .abs()
        / 2.0
}

/// The length of an outline, closing edge included, metres.
pub fn perimeter(outline: &[Point2<f64>]) -> f64 {
    let n = outline.len();
    (0..n)
        .map(|k| (outline[(k + 1) % n] - outline[k]).norm())
        .sum()
}

/// The extent of an outline along plane axis `axis` (0: `u`, 1: `v`), metres.
pub fn extent(outline: &[Point2<f64>], axis: usize) -> f64 {
    let values = outline.iter().map(|p| p[axis]);
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    (hi - lo).max(0.0)
}

/// The convex hull of points (Andrew's monotone chain), counter-clockwise, without
/// collinear points.
pub fn convex_hull(points: &[Point2<f64>]) -> Vec<Point2<f64>> {
    let mut p: Vec<Point2<f64>> = points.to_vec();
    p.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>| {
        (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
    };
    let half = |points: &mut dyn Iterator<Item = &Point2<f64>>| {
        let mut chain: Vec<Point2<f64>> = Vec::new();
        for q in points {
            while chain.len() >= 2
                && cross(&chain[chain.len() - 2], &chain[chain.len() - 1], q) <= 0.0
            {
                chain.pop();
            }
            chain.push(*q);
        }
        chain.pop();
        chain
    };
    let mut hull = half(&mut p.iter());
    hull.extend(half(&mut p.iter().rev()));
    hull
}

/// What a tape measure reads around an outline: the perimeter of its convex hull,
/// metres. A tape bridges every concavity (the hollow of a back, the gap between the
/// buttocks) instead of following it.
pub fn tape_length(outline: &[Point2<f64>]) -> f64 {
    perimeter(&convex_hull(outline))
}

/// The outline a tape goes round at a level: among the outlines enclosing `reference`,
/// the smallest (`outermost` false: the section of one segment around its bone) or the
/// largest (`outermost` true: a level cutting several segments, whose outline holds
/// them all). `None` when no outline encloses the reference point.
pub fn enclosing_outline<'a>(
    outlines: &'a [Outline],
    reference: &Point2<f64>,
    outermost: bool,
) -> Option<&'a Outline> {
    let candidates = outlines.iter().filter(|o| contains(o, reference));
    if outermost {
        candidates.max_by(|a, b| area(a).total_cmp(&area(b)))
    } else {
        candidates.min_by(|a, b| area(a).total_cmp(&area(b)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn circle_grid(radius: f64, step: f64, centre: Point2<f64>) -> SectionGrid {
        let n = (2.6 * radius / step) as usize;
        let start = Point2::new(centre.x - 1.3 * radius, centre.y - 1.3 * radius);
        let mut values = Vec::with_capacity(n * n);
        for j in 0..n {
            for i in 0..n {
                let p = Point2::new(start.x + i as f64 * step, start.y + j as f64 * step);
                values.push(radius - (p - centre).norm());
            }
        }
        SectionGrid {
            start,
            step,
            size: (n, n),
            values,
        }
    }

    #[test]
    fn a_traced_circle_has_the_circle_perimeter_and_area() {
        let r = 0.1;
        let grid = circle_grid(r, 0.001, Point2::new(0.013, -0.02));
        let outlines = trace_outlines(&grid);
        assert_eq!(outlines.len(), 1);
        let o = &outlines[0];
        let exact = 2.0 * std::f64::consts::PI * r;
        assert!(
            (perimeter(o) / exact - 1.0).abs() < 2e-4,
            "{}",
            perimeter(o)
        );
        assert!((tape_length(o) / exact - 1.0).abs() < 2e-4);
        assert!((area(o) / (std::f64::consts::PI * r * r) - 1.0).abs() < 2e-4);
        assert!((extent(o, 0) / (2.0 * r) - 1.0).abs() < 1e-4);
        assert!((extent(o, 1) / (2.0 * r) - 1.0).abs() < 1e-4);
        assert!(contains(o, &Point2::new(0.013, -0.02)));
        assert!(!contains(o, &Point2::new(0.2, 0.0)));
    }

    #[test]
    fn a_tape_bridges_concavities() {
        // Two overlapping discs: the outline follows the waist between them, the tape
        // does not.
        let r = 0.05;
        let step = 0.0005;
        let n = 500;
        let start = Point2::new(-0.125, -0.125);
        let (c1, c2) = (Point2::new(-0.04, 0.0), Point2::new(0.04, 0.0));
        let mut values = Vec::new();
        for j in 0..n {
            for i in 0..n {
                let p = Point2::new(start.x + i as f64 * step, start.y + j as f64 * step);
                values.push((r - (p - c1).norm()).max(r - (p - c2).norm()));
            }
        }
        let grid = SectionGrid {
            start,
            step,
            size: (n, n),
            values,
        };
        let outlines = trace_outlines(&grid);
        assert_eq!(outlines.len(), 1);
        // Hull of two discs 8 cm apart: two half circles and two 8 cm straights.
        let hull = 2.0 * std::f64::consts::PI * r + 2.0 * 0.08;
        assert!((tape_length(&outlines[0]) / hull - 1.0).abs() < 1e-3);
        assert!(perimeter(&outlines[0]) > tape_length(&outlines[0]) + 0.005);
    }

    #[test]
    fn nested_and_separate_outlines_are_told_apart() {
        // A ring (outer r 0.1, inner r 0.05) and a small disc beside it.
        let step = 0.001;
        let n = 400;
        let start = Point2::new(-0.15, -0.15);
        let disc = Point2::new(0.2, 0.0);
        let mut values = Vec::new();
        for j in 0..n {
            for i in 0..n {
                let p = Point2::new(start.x + i as f64 * step, start.y + j as f64 * step);
                let ring = (0.1 - p.coords.norm()).min(p.coords.norm() - 0.05);
                values.push(ring.max(0.02 - (p - disc).norm()));
            }
        }
        let grid = SectionGrid {
            start,
            step,
            size: (n, n),
            values,
        };
        let outlines = trace_outlines(&grid);
        assert_eq!(outlines.len(), 3);
        let centre = Point2::origin();
        let inner = enclosing_outline(&outlines, &centre, false).unwrap();
        let outer = enclosing_outline(&outlines, &centre, true).unwrap();
        assert!((perimeter(inner) / (2.0 * std::f64::consts::PI * 0.05) - 1.0).abs() < 1e-3);
        assert!((perimeter(outer) / (2.0 * std::f64::consts::PI * 0.1) - 1.0).abs() < 1e-3);
        assert!(enclosing_outline(&outlines, &Point2::new(0.0, 0.13), false).is_none());
    }

    #[test]
    fn convex_hull_of_a_square_with_inner_and_collinear_points() {
        let pts: Vec<Point2<f64>> = [
            (0.0, 0.0),
            (1.0, 0.0),
            (0.5, 0.0),
            (1.0, 1.0),
            (0.0, 1.0),
            (0.5, 0.5),
            (0.2, 0.7),
            (1.0, 0.5),
        ]
        .iter()
        .map(|&(x, y)| Point2::new(x, y))
        .collect();
        let hull = convex_hull(&pts);
        assert_eq!(hull.len(), 4, "{hull:?}");
        assert!((perimeter(&hull) - 4.0).abs() < 1e-12);
    }

    /// A closed octahedron mesh of "radius" 1 about `c`.
    fn octahedron(c: Vector3<f64>) -> TriMesh {
        let v = [
            Vector3::x(),
            -Vector3::x(),
            Vector3::y(),
            -Vector3::y(),
            Vector3::z(),
            -Vector3::z(),
        ];
        let faces = [
            [0, 2, 4],
            [2, 1, 4],
            [1, 3, 4],
            [3, 0, 4],
            [2, 0, 5],
            [1, 2, 5],
            [3, 1, 5],
            [0, 3, 5],
        ];
        TriMesh {
            vertices: v.iter().map(|d| Point3::from(c + d)).collect(),
            triangles: faces.to_vec(),
            labels: None,
        }
    }

    #[test]
    fn mesh_sections_of_an_octahedron_are_squares() {
        let mesh = octahedron(Vector3::new(0.5, -0.25, 2.0));
        // A horizontal plane at height h above the centre cuts a square of half-diagonal
        // 1 − h.
        for h in [0.0, 0.3, -0.6] {
            let plane = SectionPlane {
                origin: Point3::new(0.5, -0.25, 2.0 + h),
                normal: Vector3::z(),
                u: Vector3::x(),
                v: Vector3::y(),
            };
            let outlines = mesh_outlines(&mesh, &plane);
            assert_eq!(outlines.len(), 1, "h {h}");
            let side = (1.0 - f64::abs(h)) * std::f64::consts::SQRT_2;
            assert!(
                (perimeter(&outlines[0]) - 4.0 * side).abs() < 1e-12,
                "h {h}"
            );
            assert!(contains(&outlines[0], &Point2::origin()));
        }
        // A plane missing the mesh cuts nothing.
        let plane = SectionPlane {
            origin: Point3::new(0.0, 0.0, 5.0),
            normal: Vector3::z(),
            u: Vector3::x(),
            v: Vector3::y(),
        };
        assert!(mesh_outlines(&mesh, &plane).is_empty());
    }

    #[test]
    fn split_seams_are_welded_and_open_meshes_give_no_outline() {
        let mut mesh = octahedron(Vector3::zeros());
        // Split vertex 0 for the last four triangles, as a texture seam does.
        mesh.vertices.push(mesh.vertices[0]);
        for t in mesh.triangles.iter_mut().skip(4) {
            for v in t.iter_mut() {
                if *v == 0 {
                    *v = 6;
                }
            }
        }
        let plane = SectionPlane {
            origin: Point3::new(0.0, 0.0, 0.1),
            normal: Vector3::z(),
            u: Vector3::x(),
            v: Vector3::y(),
        };
        assert_eq!(mesh_outlines(&mesh, &plane).len(), 1);
        mesh.triangles.remove(0);
        assert!(mesh_outlines(&mesh, &plane).is_empty());
    }
}
