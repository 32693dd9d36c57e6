//! The paper's Figures 3 and 6: an arm moving close to the body. Stereo from one pair of
//! cameras in front sees the forearm merge with the belly, so tracking on stereo alone
//! may let the elbow slide; silhouette rays from a ring of cameras outline the arm.
//!
//! A synthetic sequence on the four-camera ring of the silhouette tests: the left arm
//! comes forward and the elbow bends until the forearm lies in front of the belly.
//! Each frame is tracked from the previous one (starting from the true first pose) on
//! the front pair's stereo points alone, then on the same points plus mask contour rays
//! of all four views, for several draws of the stereo noise. Printed: the elbow's
//! position error (mm), mean over the sequence and in its last frame.
//!
//! ```sh
//! cargo run --release --example elbow [-- FRAMES [DEGREES_OF_ELBOW_FLEXION [NOISE_DRAWS]]]
//! ```

use nalgebra::{Point3, Vector3};
use rand::{SeedableRng, rngs::StdRng};
use softcap::contour::{ContourOptions, mask_contour_rays};
use softcap::field::PosedModel;
use softcap::fit::track::{TrackOptions, track};
use softcap::model::Model;
use softcap::observation::{ObservationSet, PointCloud, RaySet};
use softcap::pose::Pose;
use softcap::synthetic::{arm_sweep, front_pair_observation, ring_cameras};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let frames: usize = args.first().map(|a| a.parse()).transpose()?.unwrap_or(12);
    let flexion: f64 = args.get(1).map(|a| a.parse()).transpose()?.unwrap_or(90.0);
    let seeds: usize = args.get(2).map(|a| a.parse()).transpose()?.unwrap_or(5);
    anyhow::ensure!(frames >= 2, "at least 2 frames");
    let model = Model::human();
    let cameras = ring_cameras(4, 3.0, 0.3, Point3::new(0.0, 0.95, 0.0))?;
    let truth = arm_sweep(&model, frames, flexion)
        .ok_or_else(|| anyhow::anyhow!("the model has no left-arm angles"))?;
    let shape = model.neutral_shape();
    let forearm = model
        .segment_index("l_forearm")
        .ok_or_else(|| anyhow::anyhow!("no l_forearm"))?;
    let elbow_at = |pose: &Pose| -> Vector3<f64> {
        PosedModel::new(&model, pose, &shape)
            .segment_frame(forearm)
            .1
    };
    println!(
        "{frames} frames, elbow flexion 20° → {:.0}° ({:.1}° per frame), {seeds} noise draws",
        20.0 + flexion,
        flexion / (frames - 1) as f64
    );
    println!(
        "prediction          draw  elbow error (mm): stereo alone mean / last   stereo + silhouettes mean / last"
    );
    let mut summary = vec![Vec::new(); 4];
    for seed in 0..seeds {
        let mut rng = StdRng::seed_from_u64(seed as u64);
        let mut clouds = Vec::new();
        let mut rays: Vec<Vec<RaySet>> = Vec::new();
        for pose in &truth {
            let posed = PosedModel::new(&model, pose, &shape);
            let (points, masks) =
                front_pair_observation(&posed, &cameras, 0.35, 8000, 0.004, &mut rng);
            clouds.push(PointCloud::new(points, "front pair")?);
            rays.push(
                cameras
                    .iter()
                    .zip(&masks)
                    .filter_map(|(c, m)| {
                        mask_contour_rays(c, m, &ContourOptions::default(), "mask").transpose()
                    })
                    .collect::<Result<_, _>>()?,
            );
        }
        for (p, (label, constant_velocity)) in
            [("previous pose", false), ("constant velocity", true)]
                .into_iter()
                .enumerate()
        {
            let options = TrackOptions {
                constant_velocity,
                ..TrackOptions::default()
            };
            let mut row = Vec::new();
            for with_silhouettes in [false, true] {
                let observations: Vec<Vec<&dyn ObservationSet>> = clouds
                    .iter()
                    .zip(&rays)
                    .map(|(c, r)| {
                        let mut v: Vec<&dyn ObservationSet> = vec![c];
                        if with_silhouettes {
                            v.extend(r.iter().map(|s| s as &dyn ObservationSet));
                        }
                        v
                    })
                    .collect();
                let tracked = track(
                    &model,
                    &shape,
                    &observations,
                    &truth[0],
                    &options,
                    |_, _| {},
                );
                let errors: Vec<f64> = tracked
                    .iter()
                    .zip(&truth)
                    .map(|(t, p)| (elbow_at(&t.pose) - elbow_at(p)).norm() * 1e3)
                    .collect();
                let mean = errors.iter().sum::<f64>() / errors.len() as f64;
                let last = errors.last().copied().unwrap_or(0.0);
                summary[2 * p + with_silhouettes as usize].push((mean, last));
                row.push((mean, last));
            }
            println!(
                "{label:<18}  {seed:>4}  {:>28.1} / {:<5.1}  {:>26.1} / {:.1}",
                row[0].0, row[0].1, row[1].0, row[1].1
            );
        }
    }
    println!("\nover {seeds} draws (mean of per-draw means; worst last frame):");
    for (k, runs) in summary.iter().enumerate() {
        let mean = runs.iter().map(|r| r.0).sum::<f64>() / runs.len().max(1) as f64;
        let worst = runs.iter().map(|r| r.1).fold(0.0, f64::max);
        println!(
            "  {:<18} {:<22} mean elbow error {mean:5.1} mm, worst last frame {worst:5.1} mm",
            if k < 2 {
                "previous pose"
            } else {
                "constant velocity"
            },
            if k % 2 == 0 {
                "stereo alone"
            } else {
                "stereo + silhouettes"
            }
        );
    }
    Ok(())
}
