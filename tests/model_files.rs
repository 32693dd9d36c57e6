//! Model files: the shipped models load, and every malformed file in
//! `tests/data/bad_models/` gives an error that names the file, the line where it can,
//! and the problem — never a panic.

use std::path::PathBuf;

use softcap::model::{Model, ModelErrorKind};

fn bad(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/bad_models")
        .join(name)
}

/// Loads a bad file and returns (message, kind, line).
fn load_err(name: &str) -> (String, ModelErrorKind, Option<usize>) {
    let err = Model::from_toml_file(&bad(name)).expect_err(name);
    let message = err.to_string();
    assert!(message.contains(name), "message names the file: {message}");
    (message, *err.kind, err.line)
}

#[test]
fn malformed_files_are_reported_with_file_line_and_problem() {
    let cases: &[(&str, &str, Option<usize>)] = &[
        ("unknown_parent.toml", "unknown parent `torso`", Some(10)),
        ("cycle.toml", "form a cycle", Some(9)),
        (
            "duplicate_name.toml",
            "duplicate joint name `root`",
            Some(9),
        ),
        (
            "zero_radius.toml",
            "semi-axis 0 m is not positive",
            Some(12),
        ),
        (
            "negative_radius.toml",
            "semi-axis -0.05 m is not positive",
            Some(12),
        ),
        ("bad_axis.toml", "bad DOF axis sequence `xw`", Some(12)),
        ("shape_no_bounds.toml", "`depth` has no bounds", Some(12)),
        (
            "shape_unknown_coefficient.toml",
            "`middle` is not a shape coefficient",
            Some(12),
        ),
        (
            "shape_bad_bounds.toml",
            "bounds [1.2, 2] must be finite, positive and hold 1",
            Some(10),
        ),
        (
            "shape_flat_profile.toml",
            "`distal` needs a profile along the bone",
            Some(12),
        ),
        (
            "shape_unlike_tie.toml",
            "joint `r_arm` shares shape group `leg` with joint `l_leg`",
            Some(21),
        ),
        (
            "shape_unknown_group.toml",
            "no joint has `shape = \"torso\"`",
            Some(9),
        ),
        ("repeated_axis.toml", "bad DOF axis sequence `xx`", Some(12)),
        (
            "inverted_limits.toml",
            "lower limit 150° is above upper limit 0°",
            Some(13),
        ),
        ("limit_count.toml", "1 limit pairs for 2 DOFs", Some(13)),
        (
            "nan_offset.toml",
            "offset of joint `arm` is not a finite number",
            Some(11),
        ),
        (
            "infinite_centre.toml",
            "primitive 0 is not a finite number",
            Some(12),
        ),
        ("two_roots.toml", "more than one root joint", Some(9)),
        (
            "unknown_preset_param.toml",
            "unknown parameter `elbow.x`",
            Some(9),
        ),
        ("syntax.toml", "not a valid model file", Some(11)),
        ("unknown_field.toml", "unknown field `length`", Some(12)),
        ("no_joints.toml", "no joints", None),
        (
            "measure_unknown_segment.toml",
            "measurement level `waist`: `segment` names unknown segment `abdomen`",
            Some(10),
        ),
        (
            "measure_unknown_with.toml",
            "measurement level `hips`: `with` names unknown segment `thigh`",
            Some(12),
        ),
        (
            "measure_outside.toml",
            "measurement level `waist`: `at` = 1.5 is a measurement level outside its segment",
            Some(11),
        ),
        (
            "measure_duplicate.toml",
            "duplicate measurement level name `waist`",
            Some(14),
        ),
    ];
    for (file, fragment, line) in cases {
        let (message, _, got_line) = load_err(file);
        assert!(
            message.contains(fragment),
            "{file}: `{message}` lacks `{fragment}`"
        );
        assert_eq!(got_line, *line, "{file}: {message}");
    }
}

#[test]
fn error_kinds_carry_the_offending_values() {
    match load_err("unknown_parent.toml").1 {
        ModelErrorKind::UnknownParent { joint, parent } => {
            assert_eq!((joint.as_str(), parent.as_str()), ("arm", "torso"))
        }
        other => panic!("{other:?}"),
    }
    match load_err("cycle.toml").1 {
        ModelErrorKind::Cycle { joints } => assert_eq!(joints, ["a", "b"]),
        other => panic!("{other:?}"),
    }
}

#[test]
fn measurement_levels_are_read_with_segment_indices() {
    let m = Model::human();
    let levels = m.measure_levels();
    let hips = levels
        .iter()
        .find(|l| l.name == "hips")
        .expect("a hips level");
    assert_eq!(hips.segment, m.segment_index("pelvis").unwrap());
    assert_eq!(
        hips.with,
        ["pelvis", "l_thigh", "r_thigh"].map(|s| m.segment_index(s).unwrap())
    );
    let waist = levels
        .iter()
        .find(|l| l.name == "waist")
        .expect("a waist level");
    assert_eq!(waist.with, [waist.segment]);
    assert!(levels.iter().all(|l| (0.0..=1.0).contains(&l.at)));
    assert!(Model::quadruped().measure_levels().is_empty());
    // Without `with`, a level cuts its own segment alone.
    let text = "name = \"m\"\n[[joint]]\nname = \"root\"\noffset = [0.0, 1.0, 0.0]\nprimitives = [ { centre = [0.0, 0.0, 0.0], radii = [0.1, 0.1, 0.1] } ]\n[[measure]]\nname = \"round\"\nsegment = \"root\"\nat = 1\n";
    let m = Model::from_toml_str(text, "m.toml").unwrap();
    assert_eq!(m.measure_levels()[0].with, [0]);
    assert_eq!(m.measure_levels()[0].at, 1.0);
}

#[test]
fn a_missing_file_is_an_error_naming_it() {
    let err = Model::from_toml_file(&bad("does_not_exist.toml")).unwrap_err();
    assert!(err.to_string().contains("does_not_exist.toml"));
}

#[test]
fn shipped_model_files_on_disk_match_the_built_in_models() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models");
    for (file, builtin) in [
        ("human.toml", Model::human()),
        ("quadruped.toml", Model::quadruped()),
    ] {
        let m = Model::from_toml_file(&root.join(file)).unwrap();
        assert_eq!(m.primitives(), builtin.primitives());
        assert_eq!(m.layout().names(), builtin.layout().names());
    }
}

#[test]
fn human_model_has_the_anatomy_the_pipeline_expects() {
    let m = Model::human();
    for seg in [
        "pelvis",
        "abdomen",
        "chest",
        "neck",
        "head",
        "l_upper_arm",
        "l_forearm",
        "l_hand",
        "r_upper_arm",
        "r_forearm",
        "r_hand",
        "l_thigh",
        "l_shin",
        "l_foot",
        "r_thigh",
        "r_shin",
        "r_foot",
    ] {
        let s = m
            .segment_index(seg)
            .unwrap_or_else(|| panic!("segment {seg}"));
        assert!(!m.segments()[s].primitives.is_empty(), "{seg} has flesh");
    }
    // Left and right limbs share their shape coefficients.
    for (l, r) in [
        ("l_thigh", "r_thigh"),
        ("l_forearm", "r_forearm"),
        ("l_hand", "r_hand"),
    ] {
        let (l, r) = (m.segment_index(l).unwrap(), m.segment_index(r).unwrap());
        assert_eq!(m.segments()[l].shape_group, m.segments()[r].shape_group);
    }
}
