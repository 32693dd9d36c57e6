//! The capture pipeline on point clouds (DESIGN.md §5): initialization, a joint fit of
//! shape and pose on key frames, then tracking of every frame with that shape.
//!
//! Each stage is a function of explicit inputs; the CLI and the evaluation examples call
//! these, so that what is measured is what users run.

use nalgebra::{Point3, Vector3};

use crate::field::PosedModel;
use crate::fit::{FitOptions, Frame, SequenceLayout, fit};
use crate::model::Model;
use crate::observation::{ObservationSet, PointCloud};
use crate::pose::{Pose, Shape};
use crate::track::{TrackOptions, TrackedFrame, track};

/// The rest pose moved so that the model's rest centroid (of its segment origins) sits on
/// the cloud's per-axis median: a start for a fit without any other hint.
pub fn standing_at_median(model: &Model, cloud: &PointCloud) -> Pose {
    let median = |k: usize| {
        let mut v: Vec<f64> = cloud.points().iter().map(|p| p[k]).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mut pose = model.rest_pose();
    let posed = PosedModel::new(model, &pose, &model.neutral_shape());
    let n = model.segments().len() as f64;
    let centre: Vector3<f64> = (0..model.segments().len())
        .map(|s| posed.segment_frame(s).1)
        .sum::<Vector3<f64>>()
        / n;
    pose.translation += Vector3::new(median(0), median(1), median(2)) - centre;
    pose
}

/// The result of [`fit_sequence`].
pub struct SequenceFit {
    pub shape: Shape,
    /// Indices of the key frames the shape was fitted on.
    pub keys: Vec<usize>,
    pub frames: Vec<TrackedFrame>,
}

/// Shape and motion from a sequence of point clouds: `key_count` key frames spread over
/// the sequence are each posed from [`standing_at_median`], then fitted together with
/// the shape, then every frame is tracked from the first key pose.
pub fn fit_sequence(model: &Model, clouds: &[PointCloud], key_count: usize) -> SequenceFit {
    let layout = model.layout();
    let pose_free: Vec<usize> = (0..layout.pose_len()).collect();
    let key_count = key_count.clamp(1, clouds.len().max(1));
    let keys: Vec<usize> = (0..key_count)
        .map(|k| {
            if key_count == 1 {
                0
            } else {
                k * (clouds.len() - 1) / (key_count - 1)
            }
        })
        .collect();
    let one = SequenceLayout::new(model, 1);
    let key_params: Vec<Vec<f64>> = keys
        .iter()
        .map(|&k| {
            let start = standing_at_median(model, &clouds[k]);
            let frames = [Frame {
                observations: vec![&clouds[k]],
            }];
            let r = fit(
                model,
                &frames,
                &one.assemble(&[start.to_params(&model.neutral_shape())]),
                &one.in_every_frame(&pose_free),
                &FitOptions::default(),
            );
            one.frame_params(&r.params, 0)
        })
        .collect();
    let seq = SequenceLayout::new(model, keys.len());
    let frames: Vec<Frame> = keys
        .iter()
        .map(|&k| Frame {
            observations: vec![&clouds[k]],
        })
        .collect();
    let all: Vec<usize> = (0..seq.len()).collect();
    let joint = fit(
        model,
        &frames,
        &seq.assemble(&key_params),
        &all,
        &FitOptions::default(),
    );
    let (first, shape) = Pose::from_params(layout, &seq.frame_params(&joint.params, 0));
    let observations: Vec<Vec<&dyn ObservationSet>> = clouds
        .iter()
        .map(|c| vec![c as &dyn ObservationSet])
        .collect();
    let tracked = track(
        model,
        &shape,
        &observations,
        &first,
        &TrackOptions::default(),
        |_, _| {},
    );
    SequenceFit {
        shape,
        keys,
        frames: tracked,
    }
}

/// Distances (m) of `points` to the skin of a posed model (see
/// [`PosedModel::distance_to_skin`]), and how many were too far to measure.
pub fn skin_distances(posed: &PosedModel, points: &[Point3<f64>]) -> (Vec<f64>, usize) {
    let d: Vec<f64> = points
        .iter()
        .filter_map(|p| posed.distance_to_skin(p))
        .collect();
    let lost = points.len() - d.len();
    (d, lost)
}
