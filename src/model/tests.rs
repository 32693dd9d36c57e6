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
