//! The fitted model's body measurements against the true meshes of a rendered capture.
//!
//! For one frame of a `result.json` fitted to a capture that has true meshes
//! (`CAPTURE/gt/meshes/<frame>.ply`, world frame, metres), this measures both bodies in
//! that frame's pose, in the same places:
//!
//! * **circumferences** at every level of the model file: the plane the fitted model's
//!   segment frame places in this pose ([`softcap::measure::level_plane`]) cuts the
//!   fitted skin (as `measure_posed` does) and the true mesh (triangle–plane crossings
//!   chained into loops); on each, the outline around the bone's point is kept and the
//!   tape length is its convex hull's perimeter;
//! * **segment volumes**: voxel centres inside the true mesh (non-zero winding number
//!   along vertical rays) are given to the fitted model's dominant segment there;
//! * **whole-body volume**: the fitted skin's, the true mesh's voxels' and the true
//!   mesh's exact enclosed volume (divergence theorem), which checks the voxel count.
//!
//! ```sh
//! cargo run --release --example measure_meshes -- CAPTURE RESULT.json [--frame NAME] [--voxel 0.005] [--model FILE]
//! ```
//!
//! A result to compare comes from `softcap capture CAPTURE -o OUT` or from
//! `cargo run --release --example fit_meshes -- CAPTURE --frames 4 --result OUT/result.json`.

use std::path::PathBuf;

use anyhow::Context;
use nalgebra::{Point2, Point3, Vector3};
use rayon::prelude::*;
use softcap::field::PosedModel;
use softcap::io::{ply, result::read_result};
use softcap::measure::section::{enclosing_outline, extent, mesh_outlines, tape_length};
use softcap::measure::{MeasureOptions, level_plane, measure_posed};
use softcap::mesh::TriMesh;
use softcap::model::Model;
use softcap::skeleton::Axis;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
    };
    let positional: Vec<&String> = args
        .iter()
        .enumerate()
        .filter(|(i, a)| !a.starts_with("--") && (*i == 0 || !args[i - 1].starts_with("--")))
        .map(|(_, a)| a)
        .collect();
    let [capture, result_path] = positional[..] else {
        anyhow::bail!(
            "usage: measure_meshes CAPTURE RESULT.json [--frame NAME] [--voxel M] [--model FILE]"
        );
    };
    let capture = PathBuf::from(capture);
    let result_path = PathBuf::from(result_path);
    let voxel: f64 = match flag("--voxel") {
        Some(v) => v.parse().context("--voxel: a length in metres")?,
        None => 0.005,
    };
    anyhow::ensure!(
        voxel >= 0.001 && voxel.is_finite(),
        "--voxel {voxel}: 1 mm or more"
    );
    let result = read_result(&result_path)?;
    let model = match flag("--model") {
        Some(file) => Model::from_toml_file(std::path::Path::new(file))?,
        None => match result.model.as_str() {
            "human" => Model::human(),
            "quadruped" => Model::quadruped(),
            other => anyhow::bail!("model `{other}`: pass its file with --model"),
        },
    };
    let up = match result.up.as_str() {
        "z" => Axis::Z,
        _ => Axis::Y,
    };
    let model = model.with_up(up);
    let (shape, frames) = result
        .poses(&model)
        .map_err(|e| anyhow::anyhow!("{}: {e}", result_path.display()))?;
    let (frame, pose) = match flag("--frame") {
        Some(name) => frames
            .iter()
            .find(|(n, _)| n == name)
            .with_context(|| format!("{}: no frame {name}", result_path.display()))?,
        None => frames
            .first()
            .with_context(|| format!("{}: no frames", result_path.display()))?,
    };
    let mesh_path = capture.join("gt/meshes").join(format!("{frame}.ply"));
    let mesh = ply::read_mesh(&mesh_path)?;

    let options = MeasureOptions::default();
    let t = std::time::Instant::now();
    let fitted = measure_posed(&model, pose, &shape, &options)?;
    let seconds = t.elapsed().as_secs_f64();
    let posed = PosedModel::new(&model, pose, &shape);
    println!(
        "{} frame {frame}: the model of {} against the true mesh {} ({} triangles); model measured in {seconds:.1} s",
        capture.display(),
        result_path.display(),
        mesh_path.display(),
        mesh.triangles.len()
    );
    println!(
        "shape: {}",
        softcap::io::pose::describe_shape(&model, &shape)
    );

    let error = |model: f64, truth: f64| 100.0 * (model - truth) / truth;
    println!(
        "\ncircumferences in this pose (cm; tape = convex hull of the section; b × d: its breadth along the segment's x and depth along its z)"
    );
    println!(
        "  {:<12} {:<20} {:>8} {:>8} {:>8}   {:>15} {:>15}",
        "level", "plane", "model", "truth", "error %", "model b × d", "truth b × d"
    );
    for (level, c) in model.measure_levels().iter().zip(&fitted.circumferences) {
        let plane = level_plane(&posed, level);
        let outlines = mesh_outlines(&mesh, &plane);
        let truth = enclosing_outline(&outlines, &Point2::origin(), level.with.len() > 1);
        let place = format!("{} at {:.2}", c.segment, c.at);
        let size = |b: f64, d: f64| format!("{b:.1} × {d:.1}");
        match truth {
            Some(o) => println!(
                "  {:<12} {:<20} {:>8.1} {:>8.1} {:>+8.1}   {:>15} {:>15}",
                c.name,
                place,
                c.circumference_cm,
                tape_length(o) * 100.0,
                error(c.circumference_cm, tape_length(o) * 100.0),
                size(c.breadth_cm, c.depth_cm),
                size(extent(o, 0) * 100.0, extent(o, 1) * 100.0)
            ),
            None => println!(
                "  {:<12} {:<20} {:>8.1} {:>8} (the true section does not enclose the fitted bone; {} outlines)",
                c.name,
                place,
                c.circumference_cm,
                "-",
                outlines.len()
            ),
        }
    }

    let t = std::time::Instant::now();
    let (truth_volumes, unassigned) = mesh_volumes(&mesh, &posed, voxel);
    let exact = softcap::mesh::signed_volume(&mesh.vertices, &mesh.triangles).abs() * 1e3;
    println!(
        "\nsegment volumes in this pose (l; truth: the true mesh's {:.0} mm voxels given to the fitted model's dominant segment, in {:.1} s)",
        voxel * 1e3,
        t.elapsed().as_secs_f64()
    );
    println!(
        "  {:<16} {:>8} {:>8} {:>8}",
        "segment", "model", "truth", "error %"
    );
    for (seg, truth) in fitted.segments.iter().zip(&truth_volumes) {
        println!(
            "  {:<16} {:>8.3} {:>8.3} {:>+8.1}",
            seg.name,
            seg.volume_l,
            truth,
            error(seg.volume_l, *truth)
        );
    }
    let voxels: f64 = truth_volumes.iter().sum::<f64>() + unassigned;
    println!(
        "  {:<16} {:>8.3} {:>8.3} {:>+8.1}   (the true mesh encloses exactly {exact:.3} l: voxel count {:+.2} %; {unassigned:.3} l lies where no segment of the model reaches)",
        "body",
        fitted.body.volume_l,
        voxels,
        error(fitted.body.volume_l, exact),
        error(voxels, exact)
    );
    Ok(())
}

/// The volume (l) of the voxel centres inside `mesh` given to each segment of `posed`
/// that dominates there, and of those no segment reaches. Inside: a non-zero winding
/// number, counted along a vertical ray from below through every triangle it crosses.
fn mesh_volumes(mesh: &TriMesh, posed: &PosedModel, voxel: f64) -> (Vec<f64>, f64) {
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    for v in &mesh.vertices {
        lo = lo.inf(&v.coords);
        hi = hi.sup(&v.coords);
    }
    let n = (hi - lo).map(|e| (e / voxel).ceil() as usize + 1);
    // Triangles by the columns their footprint covers.
    let mut columns: Vec<Vec<u32>> = vec![Vec::new(); n.x * n.y];
    let cell = |v: f64, origin: f64, count: usize| {
        (((v - origin) / voxel - 0.5).max(0.0) as usize).min(count - 1)
    };
    for (t, tri) in mesh.triangles.iter().enumerate() {
        let p = tri.map(|i| mesh.vertices[i as usize]);
        let (x0, x1) = (
            p.iter().map(|q| q.x).fold(f64::INFINITY, f64::min),
            p.iter().map(|q| q.x).fold(f64::NEG_INFINITY, f64::max),
        );
        let (y0, y1) = (
            p.iter().map(|q| q.y).fold(f64::INFINITY, f64::min),
            p.iter().map(|q| q.y).fold(f64::NEG_INFINITY, f64::max),
        );
        for j in cell(y0, lo.y, n.y)..=(cell(y1, lo.y, n.y) + 1).min(n.y - 1) {
            for i in cell(x0, lo.x, n.x)..=(cell(x1, lo.x, n.x) + 1).min(n.x - 1) {
                columns[i + n.x * j].push(t as u32);
            }
        }
    }
    let segments = posed.model().segments().len();
    let rows: Vec<(Vec<usize>, usize)> = (0..n.y)
        .into_par_iter()
        .map(|j| {
            let mut counts = vec![0usize; segments];
            let mut none = 0;
            for i in 0..n.x {
                let x = lo.x + (i as f64 + 0.5) * voxel;
                let y = lo.y + (j as f64 + 0.5) * voxel;
                let mut crossings: Vec<(f64, i32)> = columns[i + n.x * j]
                    .iter()
                    .filter_map(|&t| {
                        let [a, b, c] =
                            mesh.triangles[t as usize].map(|v| mesh.vertices[v as usize]);
                        crossing(&a, &b, &c, x, y)
                    })
                    .collect();
                crossings.sort_by(|a, b| a.0.total_cmp(&b.0));
                let mut winding = 0;
                let mut next = 0;
                for k in 0..n.z {
                    let z = lo.z + (k as f64 + 0.5) * voxel;
                    while next < crossings.len() && crossings[next].0 < z {
                        winding += crossings[next].1;
                        next += 1;
                    }
                    if winding != 0 {
                        match posed.field(&Point3::new(x, y, z)).segment {
                            Some(s) => counts[s] += 1,
                            None => none += 1,
                        }
                    }
                }
            }
            (counts, none)
        })
        .collect();
    let litres = voxel.powi(3) * 1e3;
    let mut volumes = vec![0.0; segments];
    let mut unassigned = 0.0;
    for (counts, none) in &rows {
        for (v, c) in volumes.iter_mut().zip(counts) {
            *v += *c as f64 * litres;
        }
        unassigned += *none as f64 * litres;
    }
    (volumes, unassigned)
}

/// Where the vertical line through `(x, y)` crosses triangle `abc`, and the winding
/// number it adds going up: +1 entering through a face whose normal points down, −1
/// leaving through one pointing up.
fn crossing(
    a: &Point3<f64>,
    b: &Point3<f64>,
    c: &Point3<f64>,
    x: f64,
    y: f64,
) -> Option<(f64, i32)> {
    let orient = |p: &Point3<f64>, q: &Point3<f64>, rx: f64, ry: f64| {
        (q.x - p.x) * (ry - p.y) - (q.y - p.y) * (rx - p.x)
    };
    let area = orient(a, b, c.x, c.y);
    if area == 0.0 {
        return None;
    }
    let (wa, wb, wc) = (orient(b, c, x, y), orient(c, a, x, y), orient(a, b, x, y));
    // A line through an edge or a vertex exactly (measure zero) is counted by neither.
    let inside = [wa, wb, wc].iter().all(|w| w * area > 0.0);
    if !inside {
        return None;
    }
    let z = (wa * a.z + wb * b.z + wc * c.z) / area;
    // The normal's z has the sign of the footprint's orientation.
    Some((z, if area > 0.0 { -1 } else { 1 }))
}
