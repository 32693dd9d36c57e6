//! Scores the trinocular stereo cloud of the rendered CesiumMan capture against its
//! ground-truth meshes, frame by frame.
//!
//! ```text
//! cargo run --release --example trinocular_eval [-- --every N] [--mask-erosion PX]
//! ```
//!
//! Prints, per frame: points, the fraction within 1 cm of the true surface
//! (point-to-triangle distance to `gt/meshes/<frame>.ply`), the median distance and the
//! time of the stereo step; then the totals. Uses [`CloudOptions::default`] (masks,
//! pair cross-check) with a 2.0–3.6 m depth range.

use std::path::PathBuf;
use std::time::Instant;

use softcap::capture::Capture;
use softcap::io::ply::read_mesh;
use softcap::mesh::distances_to_mesh;
use softcap::stereo::{CloudOptions, StereoRig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let every: usize = args
        .iter()
        .position(|a| a == "--every")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(1)
        .max(1);
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/rendered/cesiumman_walk_trinocular");
    let capture = Capture::open(&dir)?;
    let mut options = CloudOptions {
        depth_range: Some((2.0, 3.6)),
        ..CloudOptions::default()
    };
    if let Some(e) = args
        .iter()
        .position(|a| a == "--mask-erosion")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
    {
        options.mask_erosion = e;
    }
    let mut rig = None;
    let (mut total, mut within_total) = (0usize, 0usize);
    println!("| frame | points | within 1 cm % | median mm | stereo ms |");
    println!("|---|---|---|---|---|");
    for name in capture.frames().iter().step_by(every) {
        let frame = capture.load_frame(name)?;
        let sizes: Vec<(usize, usize)> = frame
            .images
            .iter()
            .map(|i| (i.width() as usize, i.height() as usize))
            .collect();
        if rig.is_none() {
            rig = Some(StereoRig::reference_pairs(
                capture.calibration(),
                &sizes,
                "01",
            )?);
        }
        let rig = rig.as_ref().ok_or("no rig")?;
        let t = Instant::now();
        let (points, _) = rig.cloud(&frame, &options)?;
        let ms = 1e3 * t.elapsed().as_secs_f64();
        let mesh = read_mesh(&dir.join("gt/meshes").join(format!("{name}.ply")))?;
        let mut d = distances_to_mesh(&points, &mesh);
        d.sort_by(f64::total_cmp);
        let within = d.iter().filter(|&&v| v <= 0.01).count();
        total += d.len();
        within_total += within;
        println!(
            "| {name} | {} | {:.1} | {:.2} | {ms:.0} |",
            d.len(),
            100.0 * within as f64 / d.len().max(1) as f64,
            1e3 * d.get(d.len() / 2).copied().unwrap_or(f64::NAN)
        );
    }
    println!(
        "\nall frames: {total} points, {:.1} % within 1 cm",
        100.0 * within_total as f64 / total.max(1) as f64
    );
    Ok(())
}
