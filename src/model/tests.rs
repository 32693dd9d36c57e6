use super::*;

#[test]
fn shipped_models_load() {
    let h = Model::human();
    assert!(
        (150..=250).contains(&h.primitives().len()),
        "{}",
        h.primitives().len()
    );
    let q = Model::quadruped();
    assert!(q.primitives().len() > 50);
    let upper = h.preset("upper_body").expect("upper-body preset");
    assert!((24..=30).contains(&upper.len()), "{}", upper.len());
}

#[test]
fn turning_about_up_turns_the_whole_body() {
    use crate::field::PosedModel;
    use crate::skeleton::Axis;
    use rand::{SeedableRng, rngs::StdRng};
    let mut rng = StdRng::seed_from_u64(4);
    for model in [
        Model::human(),
        Model::quadruped(),
        Model::human().with_up(Axis::Z),
        Model::quadruped().with_up(Axis::Z),
    ] {
        let pose = crate::synthetic::random_pose(&model, &mut rng, 0.6, 0.2);
        let centre = Vector3::new(0.3, -0.2, 0.1);
        let angle = 2.3;
        let turned = model.turn_about_up(&pose, angle, &centre).unwrap();
        assert_eq!(turned.angles[6..], pose.angles[6..]);
        let shape = model.neutral_shape();
        let (a, b) = (
            PosedModel::new(&model, &pose, &shape),
            PosedModel::new(&model, &turned, &shape),
        );
        let turn = model.up().rotation(angle);
        for j in 0..model.segments().len() {
            let expected = centre + turn * (a.joint_position(j).coords - centre);
            let got = b.joint_position(j).coords;
            assert!((expected - got).norm() < 1e-9, "{}: joint {j}", model.name);
        }
    }
}
