//! The pipeline on material nobody here made: scans sampled from the posed skin of the
//! CesiumMan character (glTF sample model, CC-BY 4.0, © 2017 Cesium) in
//! `../shared/data/rendered/cesiumman_walk_trinocular/gt/meshes`. Full figures:
//! `cargo run --release --example fit_meshes` (BENCHMARKS.md).

use std::path::PathBuf;

use rand::{SeedableRng, rngs::StdRng};
use softcap::field::PosedModel;
use softcap::io::ply;
use softcap::mesh::sample_triangles;
use softcap::model::Model;
use softcap::observation::PointCloud;
use softcap::pipeline::{fit_sequence, skin_distances};
use softcap::skeleton::Axis;

fn shared(path: &str) -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(path);
    assert!(
        p.exists(),
        "{} is missing: the tests read the shared data beside the checkout",
        p.display()
    );
    p
}

#[test]
fn human_model_fits_scans_of_an_animated_character() {
    let dir = shared("rendered/cesiumman_walk_trinocular/gt/meshes");
    let files: Vec<PathBuf> = (0..6).map(|k| dir.join(format!("{k:06}.ply"))).collect();
    let meshes: Vec<_> = files.iter().map(|f| ply::read_mesh(f).unwrap()).collect();
    let model = Model::human().with_up(Axis::Z);
    let mut rng = StdRng::seed_from_u64(0);
    let clouds: Vec<PointCloud> = meshes
        .iter()
        .map(|m| PointCloud::new(sample_triangles(m, 4000, &mut rng), "scan").unwrap())
        .collect();
    let result = fit_sequence(&model, &clouds, 2);
    let (mut total, mut count) = (0.0, 0);
    for (frame, mesh) in result.frames.iter().zip(&meshes) {
        assert!(frame.fit.failure.is_none(), "{:?}", frame.fit.failure);
        let posed = PosedModel::new(&model, &frame.pose, &result.shape);
        let (d, lost) = skin_distances(&posed, &mesh.vertices);
        assert!(
            lost < mesh.vertices.len() / 50,
            "{lost} vertices far from the skin"
        );
        total += d.iter().sum::<f64>();
        count += d.len();
    }
    let mean_mm = total / count as f64 * 1e3;
    // The character is a cartoon (big head, thin limbs) the model only approximates:
    // about 19 mm over the whole clip; the rest pose alone is far worse.
    assert!(mean_mm < 25.0, "mean vertex distance {mean_mm:.1} mm");
    let rest = PosedModel::new(
        &model,
        &softcap::pipeline::standing_at_median(&model, &clouds[0]),
        &model.neutral_shape(),
    );
    let (d, _) = skin_distances(&rest, &meshes[0].vertices);
    let rest_mm = d.iter().sum::<f64>() / d.len() as f64 * 1e3;
    assert!(
        rest_mm > 1.5 * mean_mm,
        "rest {rest_mm:.1} mm vs fit {mean_mm:.1} mm"
    );
}
