//! The pipeline on material nobody here made: scans sampled from the posed skin of the
//! CesiumMan character (glTF sample model, CC-BY 4.0, © 2017 Cesium) in
//! `../shared/data/rendered/cesiumman_walk_trinocular/gt/meshes`, fitted by the same
//! driver as `softcap capture`. Full figures: `cargo run --release --example fit_meshes`
//! (BENCHMARKS.md).

mod common;

use rand::{SeedableRng, rngs::StdRng};
use softcap::field::PosedModel;
use softcap::io::ply;
use softcap::mesh::sample_triangles;
use softcap::model::Model;
use softcap::observation::{FrameObservations, PointCloud};
use softcap::pipeline::evaluate::surface_distances;
use softcap::pipeline::{CaptureOptions, ObservedSequence, reconstruct_sequence};
use softcap::pose::{SHAPE_MAX, SHAPE_MIN};
use softcap::skeleton::Axis;

use common::shared;

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

#[test]
fn pipeline_fits_scans_of_an_animated_character_both_ways() {
    let dir = shared("rendered/cesiumman_walk_trinocular/gt/meshes");
    let meshes: Vec<_> = (0..6)
        .map(|k| ply::read_mesh(&dir.join(format!("{k:06}.ply"))).unwrap())
        .collect();
    let model = Model::human().with_up(Axis::Z);
    let mut rng = StdRng::seed_from_u64(0);
    let frames: Vec<FrameObservations> = meshes
        .iter()
        .map(|m| FrameObservations {
            points: Some(PointCloud::new(sample_triangles(m, 4000, &mut rng), "scan").unwrap()),
            ..Default::default()
        })
        .collect();
    let sequence = ObservedSequence::scans(frames);
    let result =
        reconstruct_sequence(&sequence, &model, &CaptureOptions::default(), &mut |_| {}).unwrap();
    let (mut to_skin, mut to_truth) = (Vec::new(), Vec::new());
    for (frame, mesh) in result.frames.iter().zip(&meshes) {
        assert!(frame.trusted(), "{}: {:?}", frame.name, frame.flags);
        let posed = PosedModel::new(&model, &frame.pose, &result.shape);
        let (a, b) = surface_distances(&posed, mesh);
        to_skin.extend(a);
        to_truth.extend(b);
    }
    let (to_skin, to_truth) = (mean(&to_skin) * 1e3, mean(&to_truth) * 1e3);
    // A cartoon (large round head, thin limbs) the model only approximates; both ways,
    // so that a skin too big or with stretched limbs cannot pass.
    assert!(to_skin < 20.0, "true surface to skin {to_skin:.1} mm");
    assert!(to_truth < 20.0, "skin to true surface {to_truth:.1} mm");
    for (k, c) in result.shape.coefficients.iter().enumerate() {
        assert!(
            *c > SHAPE_MIN * 1.05 && *c < SHAPE_MAX * 0.95,
            "shape coefficient {k} = {c} near its bound"
        );
    }
    // The fit beats the scaled rest pose by far.
    let rest = PosedModel::new(&model, &model.rest_pose(), &result.shape);
    let (a, _) = surface_distances(&rest, &meshes[0]);
    assert!(mean(&a) * 1e3 > 2.0 * to_skin);
}
