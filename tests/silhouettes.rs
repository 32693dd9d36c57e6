//! Silhouettes against stereo alone (paper Fig. 2): with 3-D points from one camera pair
//! only the front of the body is seen, so a shape fit may grow the limbs backwards;
//! silhouette rays from cameras around the body pin the widths.

use image::GrayImage;
use nalgebra::Point3;
use rand::{SeedableRng, rngs::StdRng};
use softcap::camera::Camera;
use softcap::contour::{ContourOptions, iou, mask_contour_rays, outer_contour};
use softcap::field::PosedModel;
use softcap::fit::{FitOptions, Frame, SequenceLayout, fit};
use softcap::mesh::{self, MeshOptions};
use softcap::model::Model;
use softcap::observation::{ObservationSet, PointCloud, RaySet};
use softcap::pose::{Pose, ShapeKind};
use softcap::render;
use softcap::synthetic::{front_pair_observation, sample_surface};

const W: u32 = 480;
const H: u32 = 640;

/// Four cameras 90° apart on a 3 m circle, 0.3 m above the hips, looking at them.
fn ring_cameras() -> Vec<Camera> {
    softcap::synthetic::ring_cameras(4, 3.0, 0.3, Point3::new(0.0, 0.95, 0.0)).unwrap()
}

/// What the rig sees of the model at `pose` (neutral shape): stereo from the front pair
/// (camera 0 and a second camera 0.35 m to its right) = skin points both see, 4 mm
/// noise; and every camera's mask.
fn observe(
    model: &Model,
    pose: &Pose,
    cameras: &[Camera],
    seed: u64,
) -> (PointCloud, Vec<GrayImage>) {
    let posed = PosedModel::new(model, pose, &model.neutral_shape());
    let mut rng = StdRng::seed_from_u64(seed);
    let (seen, masks) = front_pair_observation(&posed, cameras, 0.35, 8000, 0.004, &mut rng);
    (PointCloud::new(seen, "front pair").unwrap(), masks)
}

/// Contour rays of every view.
fn contour_rays(cameras: &[Camera], masks: &[GrayImage]) -> Vec<RaySet> {
    cameras
        .iter()
        .zip(masks)
        .filter_map(|(c, m)| mask_contour_rays(c, m, &ContourOptions::default(), "mask").unwrap())
        .collect()
}

struct Scene {
    model: Model,
    truth: Pose,
    cameras: Vec<Camera>,
    stereo: PointCloud,
    masks: Vec<GrayImage>,
}

fn scene() -> Scene {
    let model = Model::human();
    let mut truth = model.rest_pose();
    // Arms a little forward and out, elbows bent: limbs seen edge-on from the front.
    for (name, deg) in [
        ("l_upper_arm.z", 20.0),
        ("r_upper_arm.z", -20.0),
        ("l_forearm.x", -40.0),
        ("r_forearm.x", -30.0),
    ] {
        let i = model.layout().index_of(name).unwrap() - 3;
        truth.angles[i] = f64::to_radians(deg);
    }
    let cameras = ring_cameras();
    let (stereo, masks) = observe(&model, &truth, &cameras, 1);
    Scene {
        model,
        truth,
        cameras,
        stereo,
        masks,
    }
}

struct Outcome {
    /// Median over the shape groups of the width coefficient's error, %.
    width_error_pct: f64,
    surface_error_mm: f64,
    mean_iou: f64,
}

fn fit_shape(scene: &Scene, with_silhouettes: bool) -> Outcome {
    let model = &scene.model;
    let layout = model.layout();
    let rays = contour_rays(&scene.cameras, &scene.masks);
    let mut observations: Vec<&dyn ObservationSet> = vec![&scene.stereo];
    if with_silhouettes {
        observations.extend(rays.iter().map(|r| r as &dyn ObservationSet));
    }
    let frames = [Frame { observations }];
    let seq = SequenceLayout::new(model, 1);
    // Start from the true pose and a body 10 % wider and longer everywhere.
    let mut start_shape = model.neutral_shape();
    start_shape.coefficients.iter_mut().for_each(|c| *c = 1.1);
    let init = seq.assemble(&[scene.truth.to_params(&start_shape)]);
    // Shape only: the pose is known (the paper's Fig. 2 is about the widths).
    let free: Vec<usize> = (0..seq.shape_len).collect();
    let result = fit(model, &frames, &init, &free, &FitOptions::field_only());
    let (pose, shape) = Pose::from_params(layout, &seq.frame_params(&result.params, 0));
    let widths: Vec<f64> = (0..model.shape_groups().len())
        .filter_map(|g| layout.shape_index(g, ShapeKind::Width))
        .map(|i| shape.coefficients[i - layout.pose_len()])
        .collect();
    // The median over the shape groups: the feet, at the bottom edge of the pair's
    // views, are barely seen by either fit and one of them can run to a bound.
    let mut errors: Vec<f64> = widths.iter().map(|w| (w - 1.0).abs()).collect();
    errors.sort_by(f64::total_cmp);
    let width_error_pct = errors[errors.len() / 2] * 100.0;
    // Surface error, symmetric: true skin points to the fitted skin and fitted skin points
    // to the true skin (an inflated limb shows only in the second).
    let truth_posed = PosedModel::new(model, &scene.truth, &model.neutral_shape());
    let mut rng = StdRng::seed_from_u64(2);
    let skin: Vec<Point3<f64>> = sample_surface(&truth_posed, 3000, &mut rng)
        .into_iter()
        .map(|p| p.0)
        .collect();
    let fitted = PosedModel::new(model, &pose, &shape);
    let (mut d, _) = fitted.distances_to_skin(&skin);
    let fitted_skin: Vec<Point3<f64>> = sample_surface(&fitted, 3000, &mut rng)
        .into_iter()
        .map(|p| p.0)
        .collect();
    d.extend(truth_posed.distances_to_skin(&fitted_skin).0);
    let fitted_mesh = mesh::extract(&fitted, &MeshOptions { voxel: 0.006 });
    let mean_iou = scene
        .cameras
        .iter()
        .zip(&scene.masks)
        .map(|(c, m)| iou(m, &render::silhouette(&fitted_mesh, W, H, |p| c.project(p))))
        .sum::<f64>()
        / scene.cameras.len() as f64;
    Outcome {
        width_error_pct,
        surface_error_mm: d.iter().sum::<f64>() / d.len() as f64 * 1e3,
        mean_iou,
    }
}

#[test]
fn silhouettes_correct_the_shape_stereo_alone_gets_wrong() {
    let scene = scene();
    let stereo = fit_shape(&scene, false);
    let both = fit_shape(&scene, true);
    println!(
        "stereo alone: median width error {:.1} %, surface error {:.1} mm, IoU {:.3}; with silhouettes: {:.1} %, {:.1} mm, IoU {:.3}",
        stereo.width_error_pct,
        stereo.surface_error_mm,
        stereo.mean_iou,
        both.width_error_pct,
        both.surface_error_mm,
        both.mean_iou
    );
    assert!(both.width_error_pct < 0.6 * stereo.width_error_pct);
    assert!(both.surface_error_mm < stereo.surface_error_mm);
    assert!(both.mean_iou > stereo.mean_iou && both.mean_iou > 0.9);
}

/// Contours from images (paper §5.2): each view's image is the true silhouette, bright
/// and noisy on a dark noisy background; the model is predicted 4° per joint and 2 cm
/// off. The snake must move the predicted outline onto the true one.
#[test]
fn image_contours_find_the_true_outline() {
    use rand::Rng;
    use softcap::pipeline::{ImageContourOptions, image_contours};
    use softcap::synthetic::perturb_pose;
    let scene = scene();
    let model = &scene.model;
    let mut rng = StdRng::seed_from_u64(8);
    let images: Vec<image::RgbImage> = scene
        .masks
        .iter()
        .map(|m| {
            image::RgbImage::from_fn(W, H, |x, y| {
                let base = if m.get_pixel(x, y)[0] > 0 {
                    170.0
                } else {
                    70.0
                };
                image::Rgb([(base + rng.random_range(-20.0..20.0)) as u8; 3])
            })
        })
        .collect();
    let posed_truth = PosedModel::new(model, &scene.truth, &model.neutral_shape());
    let stereo: Vec<Point3<f64>> = sample_surface(&posed_truth, 20000, &mut rng)
        .into_iter()
        .map(|p| p.0)
        .collect();
    let predicted = perturb_pose(model, &scene.truth, &mut rng, 4f64.to_radians(), 0.02);
    let posed = PosedModel::new(model, &predicted, &model.neutral_shape());
    let views: Vec<(&Camera, &image::RgbImage)> = scene.cameras.iter().zip(&images).collect();
    let contours = image_contours(&posed, &views, &stereo, &ImageContourOptions::default());
    let predicted_masks = softcap::render::model_silhouettes(
        &posed,
        &views.iter().map(|v| (v.0, W, H)).collect::<Vec<_>>(),
        0.008,
    );
    let one_px = ContourOptions {
        spacing: 1,
        ..ContourOptions::default()
    };
    // Mean distance (px) of `pixels` to the true outline.
    let distance = |pixels: &[nalgebra::Point2<f64>], mask: &GrayImage| {
        let outline = outer_contour(mask, &one_px);
        pixels
            .iter()
            .map(|p| {
                outline
                    .iter()
                    .map(|q| (p - q).norm())
                    .fold(f64::INFINITY, f64::min)
            })
            .sum::<f64>()
            / pixels.len() as f64
    };
    for (view, (c, mask)) in contours.iter().zip(&scene.masks).enumerate() {
        let before = distance(
            &outer_contour(&predicted_masks[view], &ContourOptions::default()),
            mask,
        );
        let after = distance(&c.pixels, mask);
        eprintln!(
            "view {view}: {} of {} snaxels kept, predicted outline {before:.2} px from the \
             true one, refined {after:.2} px",
            c.pixels.len(),
            c.predicted
        );
        assert!(c.pixels.len() * 10 >= c.predicted * 6, "view {view}: {c:?}");
        // The outline pixels are the body's outermost pixels; the edge lies half a pixel
        // beyond them.
        assert!(
            after < 1.5 && after < 0.3 * before,
            "view {view}: {after} vs {before}"
        );
    }
}

/// The paper's Figs. 3 and 6 (`cargo run --release --example elbow` prints the table):
/// the forearm swings in front of the belly, 8° per frame; tracked with a
/// constant-velocity prediction, stereo from the front pair lets the elbow slide, the
/// silhouettes of the four views hold it.
#[test]
fn silhouettes_keep_the_elbow_from_sliding() {
    use softcap::fit::track::{TrackOptions, track};
    use softcap::synthetic::arm_sweep;
    let model = Model::human();
    let cameras = ring_cameras();
    let truth = arm_sweep(&model, 12, 90.0).unwrap();
    // The noise of draw 3 of the example, in which stereo alone slides.
    let mut rng = StdRng::seed_from_u64(3);
    let observed: Vec<(PointCloud, Vec<RaySet>)> = truth
        .iter()
        .map(|pose| {
            let posed = PosedModel::new(&model, pose, &model.neutral_shape());
            let (points, masks) =
                front_pair_observation(&posed, &cameras, 0.35, 8000, 0.004, &mut rng);
            let cloud = PointCloud::new(points, "front pair").unwrap();
            (cloud, contour_rays(&cameras, &masks))
        })
        .collect();
    let forearm = model.segment_index("l_forearm").unwrap();
    let shape = model.neutral_shape();
    let elbow = |pose: &Pose| {
        PosedModel::new(&model, pose, &shape)
            .segment_frame(forearm)
            .1
    };
    let options = TrackOptions {
        constant_velocity: true,
        ..TrackOptions::default()
    };
    let errors = |with_silhouettes: bool| -> Vec<f64> {
        let frames: Vec<Vec<&dyn ObservationSet>> = observed
            .iter()
            .map(|(c, r)| {
                let mut v: Vec<&dyn ObservationSet> = vec![c];
                if with_silhouettes {
                    v.extend(r.iter().map(|s| s as &dyn ObservationSet));
                }
                v
            })
            .collect();
        track(&model, &shape, &frames, &truth[0], &options, |_, _| {})
            .iter()
            .zip(&truth)
            .map(|(t, p)| (elbow(&t.pose) - elbow(p)).norm() * 1e3)
            .collect()
    };
    let (alone, with) = (errors(false), errors(true));
    eprintln!("elbow error (mm), stereo alone: {alone:.1?}\nwith silhouettes: {with:.1?}");
    assert!(with.iter().all(|&e| e < 5.0), "{with:?}");
    let last = |e: &[f64]| e[e.len() - 1];
    assert!(last(&with) * 3.0 < last(&alone), "{alone:?} vs {with:?}");
}

/// Which joints a frame observed (`quality::joint_views`, result.json `inferred`): a ring
/// of four views sees every joint; one view alone observes none (each joint needs two);
/// stereo points on a segment count as their pair's two views, visual-hull points as none.
#[test]
fn joints_are_observed_where_two_views_see_them() {
    use softcap::observation::FrameObservations;
    use softcap::pipeline::quality::joint_views;
    let scene = scene();
    let model = &scene.model;
    let posed = PosedModel::new(model, &scene.truth, &model.neutral_shape());
    let rays = contour_rays(&scene.cameras, &scene.masks);
    let name = |j: usize| model.skeleton().joints()[j].name.clone();
    let ring = FrameObservations {
        silhouettes: rays.clone(),
        ..Default::default()
    };
    let views = joint_views(&posed, &ring, false);
    for (j, v) in views.iter().enumerate() {
        assert!(*v >= 2, "{}: {v} views of the ring see it", name(j));
    }
    let one = FrameObservations {
        silhouettes: rays[..1].to_vec(),
        ..Default::default()
    };
    assert!(joint_views(&posed, &one, false).iter().all(|&v| v <= 1));
    let with_points = FrameObservations {
        points: Some(scene.stereo.clone()),
        silhouettes: rays[..1].to_vec(),
        ..Default::default()
    };
    let chest = model
        .skeleton()
        .joints()
        .iter()
        .position(|j| j.name == "chest")
        .unwrap();
    assert!(joint_views(&posed, &with_points, true)[chest] >= 2);
    assert!(
        joint_views(&posed, &with_points, false)
            .iter()
            .all(|&v| v <= 1)
    );
}
