//! A capture the model cannot describe ends in a clear failure, not a confident wrong
//! body: a human walking, seen by the synthetic ring of cameras, fitted with the
//! quadruped. Either initialization finds no start pose that agrees well enough, or every
//! frame is flagged (what `softcap capture` turns into exit status 1).

use nalgebra::Point3;
use rand::{SeedableRng, rngs::StdRng};
use softcap::model::Model;
use softcap::pipeline::{CaptureOptions, InitError, PipelineError, reconstruct_sequence};
use softcap::synthetic::{observed_sequence, ring_cameras, smooth_motion};

#[test]
fn a_body_the_model_cannot_describe_is_not_trusted() {
    let human = Model::human();
    let mut rng = StdRng::seed_from_u64(3);
    let poses = smooth_motion(&human, &mut rng, 3, 30.0, 0.2);
    let cameras = ring_cameras(4, 3.0, 0.3, Point3::new(0.0, 0.95, 0.0)).unwrap();
    let sequence = observed_sequence(
        &human,
        &human.neutral_shape(),
        &poses,
        &cameras,
        0.35,
        3000,
        0.005,
        7,
    )
    .unwrap();
    let options = CaptureOptions {
        global: None,
        ..CaptureOptions::default()
    };
    let dog = Model::quadruped();
    match reconstruct_sequence(&sequence, &dog, &options, &mut |_| {}) {
        Err(PipelineError::Init(InitError::NoFit { score, needed, .. })) => {
            assert!(score < needed, "{score} ≥ {needed}");
            let message = InitError::NoFit {
                frame: "000000".into(),
                score,
                needed,
            }
            .to_string();
            assert!(message.contains("no start pose fits"), "{message}");
        }
        Err(e) => panic!("failed, but not as a failed initialization: {e}"),
        Ok(r) => assert_eq!(
            r.flagged().count(),
            r.frames.len(),
            "a dog was fitted to a person and trusted: agreement {:?}",
            r.frames
                .iter()
                .map(|f| f.agreement.score())
                .collect::<Vec<_>>()
        ),
    }
    // The same observations with the right model are trusted.
    let fitted = reconstruct_sequence(&sequence, &human, &options, &mut |_| {}).unwrap();
    assert_eq!(fitted.flagged().count(), 0);
}
