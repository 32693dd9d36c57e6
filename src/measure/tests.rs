use super::*;
use std::f64::consts::PI;

/// The isolated metaball's skin sits at this fraction of each semi-axis.
fn skin_fraction() -> f64 {
    (std::f64::consts::LN_2 / 2.0).sqrt()
}

/// Ramanujan's approximation of the perimeter of an ellipse of semi-axes `a`, `b`.
fn ellipse_perimeter(a: f64, b: f64) -> f64 {
    PI * (3.0 * (a + b) - ((3.0 * a + b) * (a + 3.0 * b)).sqrt())
}

fn relative(got: f64, want: f64) -> f64 {
    (got - want).abs() / want.abs()
}

/// A one-segment model `blob` of one metaball of `radii` (m) at `centre`, turned by
/// `rotation` (degrees) in the segment, whose joint is turned by `joint_rotation`; one
/// level `middle` at `at`.
fn one_metaball(
    centre: [f64; 3],
    radii: [f64; 3],
    rotation: [f64; 3],
    joint_rotation: [f64; 3],
    at: f64,
) -> Model {
    let text = format!(
        r#"
name = "blob"

[[joint]]
name = "blob"
offset = [0.3, 1.1, -0.2]
rotation = {joint_rotation:?}
dofs = "xyz"
primitives = [
  {{ centre = {centre:?}, radii = {radii:?}, rotation = {rotation:?} }},
]

[[measure]]
name = "middle"
segment = "blob"
at = {at}
"#
    );
    Model::from_toml_str(&text, "blob.toml").unwrap()
}

#[test]
fn an_ellipsoid_measures_as_an_ellipsoid() {
    let k = skin_fraction();
    let radii = [0.15, 0.25, 0.10];
    let [a, b, c] = radii.map(|r| k * r);
    // The metaball sits on its joint: its skin runs from y = 0 to y = 2b, the level at
    // 0.5 cuts through its centre.
    let model = one_metaball([0.0, b, 0.0], radii, [0.0; 3], [10.0, 20.0, 30.0], 0.5);
    let t = std::time::Instant::now();
    let m = measure(&model, &model.neutral_shape(), &MeasureOptions::default()).unwrap();
    let seconds = t.elapsed().as_secs_f64();
    let seg = &m.segments[0];
    let volume = 4.0 / 3.0 * PI * a * b * c;
    let density = default_density("blob") * 1e3;
    let mass = volume * density;
    let inertia = [
        mass * (b * b + c * c) / 5.0,
        mass * (a * a + c * c) / 5.0,
        mass * (a * a + b * b) / 5.0,
    ];
    let circ = &m.circumferences[0];
    let errors = [
        ("length", relative(seg.length_cm, 200.0 * b)),
        ("volume", relative(seg.volume_l, volume * 1e3)),
        ("body volume", relative(m.body.volume_l, volume * 1e3)),
        ("mass", relative(seg.mass_kg, mass)),
        (
            "circumference",
            relative(circ.circumference_cm, 100.0 * ellipse_perimeter(a, c)),
        ),
        (
            "contour",
            relative(circ.contour_cm, 100.0 * ellipse_perimeter(a, c)),
        ),
        ("area", relative(circ.area_cm2, 1e4 * PI * a * c)),
        ("breadth", relative(circ.breadth_cm, 200.0 * a)),
        ("depth", relative(circ.depth_cm, 200.0 * c)),
        ("Ixx", relative(seg.inertia_kg_m2[0][0], inertia[0])),
        ("Iyy", relative(seg.inertia_kg_m2[1][1], inertia[1])),
        ("Izz", relative(seg.inertia_kg_m2[2][2], inertia[2])),
    ];
    eprintln!("ellipsoid measured in {seconds:.2} s: relative errors {errors:?}");
    for (what, e) in errors {
        assert!(e < 0.005, "{what}: relative error {e}");
    }
    // The centre of mass is the ellipsoid's centre, in the segment frame.
    let com = Vector3::from(seg.com_m);
    assert!((com - Vector3::new(0.0, b, 0.0)).norm() < 1e-4, "{com:?}");
    for (r, row) in seg.inertia_kg_m2.iter().enumerate() {
        for (col, v) in row.iter().enumerate() {
            if r != col {
                assert!(v.abs() < 1e-3 * inertia[0], "I[{r}][{col}] = {v}");
            }
        }
    }
    assert!(seg.length_to.is_none());
}

#[test]
fn a_turned_ellipsoid_has_the_turned_inertia_tensor() {
    let k = skin_fraction();
    let radii = [0.12, 0.2, 0.07];
    let turn = [25.0, -40.0, 60.0];
    // The level crosses the bone at the height of the centre: the skin reaches
    // `e_y = k |row y of U diag(r)|` above it.
    let u = crate::skeleton::rest_rotation_from_degrees(turn);
    let e_y = k
        * (0..3)
            .map(|j| (u[(1, j)] * radii[j]).powi(2))
            .sum::<f64>()
            .sqrt();
    let at = 0.2 / (0.2 + e_y);
    let model = one_metaball([0.02, 0.2, -0.01], radii, turn, [-15.0, 5.0, 40.0], at);
    let m = measure(&model, &model.neutral_shape(), &MeasureOptions::default()).unwrap();
    let [a, b, c] = radii.map(|r| k * r);
    let mass = 4.0 / 3.0 * PI * a * b * c * default_density("blob") * 1e3;
    let principal = Matrix3::from_diagonal(&Vector3::new(
        mass * (b * b + c * c) / 5.0,
        mass * (a * a + c * c) / 5.0,
        mass * (a * a + b * b) / 5.0,
    ));
    let want = u.matrix() * principal * u.matrix().transpose();
    let got = Matrix3::from_fn(|r, c| m.segments[0].inertia_kg_m2[r][c]);
    let scale = want.norm();
    for r in 0..3 {
        for c in 0..3 {
            assert!(
                (got[(r, c)] - want[(r, c)]).abs() < 0.005 * scale,
                "I[{r}][{c}]: {} vs {}",
                got[(r, c)],
                want[(r, c)]
            );
        }
    }
    let com = Vector3::from(m.segments[0].com_m);
    assert!(
        (com - Vector3::new(0.02, 0.2, -0.01)).norm() < 1e-4,
        "{com:?}"
    );
    // The plane y = 0.2 through the centre cuts the ellipse of the (x, z) block of the
    // quadric `A = U diag(1/s²) Uᵀ`: semi-axes `1/√λ` of its eigenvalues.
    let quadric = u.matrix()
        * Matrix3::from_diagonal(&Vector3::new(1.0 / (a * a), 1.0 / (b * b), 1.0 / (c * c)))
        * u.matrix().transpose();
    let block = nalgebra::Matrix2::new(
        quadric[(0, 0)],
        quadric[(0, 2)],
        quadric[(2, 0)],
        quadric[(2, 2)],
    );
    let l = block.symmetric_eigen().eigenvalues;
    let want = ellipse_perimeter(1.0 / l[0].sqrt(), 1.0 / l[1].sqrt()) * 100.0;
    let got = m.circumferences[0].circumference_cm;
    assert!(relative(got, want) < 0.005, "{got} cm vs {want} cm");
    eprintln!("turned ellipsoid section: {got} cm vs {want} cm");
}

/// The skin of a row of metaballs of radius `r`, `delta` apart along y from `t0` to
/// `t1`: the sum is close to the line integral, whose level set has radius
/// `ρ(t)² = (r²/2) ln(2 K(t))` with `K(t) = (r √(π/2) / 2δ) [erf(√2 (t1 + δ/2 − t)/r) −
/// erf(√2 (t0 − δ/2 − t)/r)]`.
fn row_radius2(t: f64, r: f64, delta: f64, t0: f64, t1: f64) -> f64 {
    let s = std::f64::consts::SQRT_2 / r;
    let k = r * (PI / 2.0).sqrt() / (2.0 * delta)
        * (erf(s * (t1 + delta / 2.0 - t)) - erf(s * (t0 - delta / 2.0 - t)));
    (r * r / 2.0 * (2.0 * k).ln()).max(0.0)
}

/// The error function (Abramowitz & Stegun 7.1.26 is too coarse here; this is the
/// series / continued fraction pair, accurate to ~1e-13).
fn erf(x: f64) -> f64 {
    if x < 0.0 {
        return -erf(-x);
    }
    if x < 2.5 {
        // Maclaurin series.
        let mut term = x;
        let mut sum = x;
        for n in 1..100 {
            term *= -x * x / n as f64;
            let add = term / (2 * n + 1) as f64;
            sum += add;
            if add.abs() < 1e-17 {
                break;
            }
        }
        2.0 / PI.sqrt() * sum
    } else {
        // Continued fraction for erfc.
        let mut f = 0.0;
        for n in (1..60).rev() {
            f = n as f64 / 2.0 / (x + f);
        }
        1.0 - (-x * x).exp() / PI.sqrt() / (x + f)
    }
}

#[test]
fn a_row_of_metaballs_measures_as_its_smooth_tube() {
    let r = 0.05;
    let delta = r / 5.0;
    let (t0, t1): (f64, f64) = (0.06, 0.46);
    let n = ((t1 - t0) / delta).round() as usize + 1;
    let balls: Vec<String> = (0..n)
        .map(|i| {
            format!(
                "  {{ centre = [0.0, {:.6}, 0.0], radii = [{r}, {r}, {r}] }},",
                t0 + i as f64 * delta
            )
        })
        .collect();
    let text = format!(
        "name = \"tube\"\n[[joint]]\nname = \"tube\"\noffset = [0.0, 1.0, 0.0]\nrotation = [0.0, 0.0, 35.0]\ndofs = \"xyz\"\nprimitives = [\n{}\n]\n\n[[measure]]\nname = \"middle\"\nsegment = \"tube\"\nat = 0.5\n",
        balls.join("\n")
    );
    let model = Model::from_toml_str(&text, "tube.toml").unwrap();
    let m = measure(&model, &model.neutral_shape(), &MeasureOptions::default()).unwrap();
    // The smooth tube by quadrature along its axis.
    let dt = 1e-5;
    let (mut volume, mut first, mut reach) = (0.0, 0.0, 0.0);
    let mut t = t0 - 3.0 * r;
    while t < t1 + 3.0 * r {
        let rho2 = row_radius2(t, r, delta, t0, t1);
        volume += PI * rho2 * dt;
        first += PI * rho2 * t * dt;
        if rho2 > 0.0 {
            reach = t;
        }
        t += dt;
    }
    let centre = first / volume;
    let (mut axial, mut transverse) = (0.0, 0.0);
    let mut t = t0 - 3.0 * r;
    while t < t1 + 3.0 * r {
        let rho2 = row_radius2(t, r, delta, t0, t1);
        axial += PI * rho2 * rho2 / 2.0 * dt;
        transverse += (PI * rho2 * rho2 / 4.0 + PI * rho2 * (t - centre).powi(2)) * dt;
        t += dt;
    }
    let density = DEFAULT_DENSITY * 1e3;
    let seg = &m.segments[0];
    let middle = row_radius2(reach / 2.0, r, delta, t0, t1).sqrt();
    let errors = [
        ("length", relative(seg.length_cm, reach * 100.0)),
        ("volume", relative(seg.volume_l, volume * 1e3)),
        (
            "circumference",
            relative(
                m.circumferences[0].circumference_cm,
                2.0 * PI * middle * 100.0,
            ),
        ),
        ("centre", relative(seg.com_m[1], centre)),
        ("Iyy", relative(seg.inertia_kg_m2[1][1], axial * density)),
        (
            "Ixx",
            relative(seg.inertia_kg_m2[0][0], transverse * density),
        ),
        (
            "Izz",
            relative(seg.inertia_kg_m2[2][2], transverse * density),
        ),
    ];
    eprintln!("tube: relative errors {errors:?}");
    for (what, e) in errors {
        assert!(e < 0.005, "{what}: relative error {e}");
    }
}

/// An upper arm and a forearm hanging from a shoulder joint, 30 cm apart.
const ARM: &str = r#"
name = "arm"

[[joint]]
name = "l_upper_arm"
offset = [0.0, 1.4, 0.0]
dofs = "xyz"
primitives = [
  { centre = [0.0, -0.05, 0.0], radii = [0.07, 0.1, 0.07] },
  { centre = [0.0, -0.15, 0.0], radii = [0.065, 0.1, 0.065] },
  { centre = [0.0, -0.25, 0.0], radii = [0.06, 0.1, 0.06] },
]

[[joint]]
name = "l_forearm"
parent = "l_upper_arm"
offset = [0.0, -0.3, 0.0]
dofs = "x"
limits = [[-150, 0]]
primitives = [
  { centre = [0.0, -0.05, 0.0], radii = [0.06, 0.1, 0.06] },
  { centre = [0.0, -0.15, 0.0], radii = [0.05, 0.1, 0.05] },
]

[[measure]]
name = "upper arm"
segment = "l_upper_arm"
at = 0.5

[[measure]]
name = "elbow"
segment = "l_forearm"
at = 0.0
with = ["l_upper_arm", "l_forearm"]
"#;

#[test]
fn lengths_run_to_the_child_joint_or_the_end_of_the_skin() {
    let model = Model::from_toml_str(ARM, "arm.toml").unwrap();
    let m = measure(&model, &model.neutral_shape(), &MeasureOptions::default()).unwrap();
    assert_eq!(m.segments[0].length_to.as_deref(), Some("l_forearm"));
    assert!((m.segments[0].length_cm - 30.0).abs() < 1e-9);
    // The forearm ends where the skin of its lower metaball ends, below its joint (−y).
    assert!(m.segments[1].length_to.is_none());
    let lower_end = 0.15 + skin_fraction() * 0.1;
    assert!(
        (m.segments[1].length_cm - 100.0 * lower_end).abs() < 0.5,
        "{} cm vs about {} cm",
        m.segments[1].length_cm,
        100.0 * lower_end
    );
    // The elbow level cuts both segments: the outer outline holds them.
    let elbow = &m.circumferences[1];
    assert_eq!(elbow.with, ["l_upper_arm", "l_forearm"]);
    assert!(elbow.circumference_cm > 0.0);
    // The model's shape scales what is measured.
    let mut longer = model.neutral_shape();
    let length = model.layout().index_of("l_upper_arm.length").unwrap() - model.layout().pose_len();
    longer.coefficients[length] = 1.2;
    let l = measure(&model, &longer, &MeasureOptions::default()).unwrap();
    assert!(
        (l.segments[0].length_cm - 36.0).abs() < 1e-9,
        "{}",
        l.segments[0].length_cm
    );
}

#[test]
fn a_total_mass_scales_every_density_alike() {
    let model = Model::from_toml_str(ARM, "arm.toml").unwrap();
    let shape = model.neutral_shape();
    let plain = measure(&model, &shape, &MeasureOptions::default()).unwrap();
    assert_eq!(plain.body.density_scale, 1.0);
    assert_eq!(plain.segments[0].density_kg_l, 1.07);
    assert_eq!(plain.segments[1].density_kg_l, 1.13);
    let options = MeasureOptions {
        total_mass_kg: Some(7.5),
        ..MeasureOptions::default()
    };
    let scaled = measure(&model, &shape, &options).unwrap();
    let total: f64 = scaled.segments.iter().map(|s| s.mass_kg).sum();
    assert!((total - 7.5).abs() < 1e-9, "{total}");
    assert!((scaled.body.mass_kg - 7.5).abs() < 1e-9);
    let factor = scaled.body.density_scale;
    assert!((factor - 7.5 / plain.body.mass_kg).abs() < 1e-12);
    for (a, b) in plain.segments.iter().zip(&scaled.segments) {
        assert_eq!(a.volume_l, b.volume_l);
        assert!((b.mass_kg - a.mass_kg * factor).abs() < 1e-9);
        assert!((b.density_kg_l - a.density_kg_l * factor).abs() < 1e-12);
        assert!((b.inertia_kg_m2[0][0] - a.inertia_kg_m2[0][0] * factor).abs() < 1e-12);
        assert_eq!(a.com_m, b.com_m);
    }
}

#[test]
fn bad_options_are_refused_with_their_reason() {
    let model = Model::from_toml_str(ARM, "arm.toml").unwrap();
    let shape = model.neutral_shape();
    for mass in [-70.0, 0.0, f64::NAN, f64::INFINITY] {
        let options = MeasureOptions {
            total_mass_kg: Some(mass),
            ..MeasureOptions::default()
        };
        let err = measure(&model, &shape, &options).unwrap_err();
        assert!(matches!(err, MeasureError::BadMass { .. }), "{err}");
        assert!(
            err.to_string()
                .contains("give a positive, finite number of kilograms"),
            "{err}"
        );
    }
    assert_eq!(
        measure(
            &model,
            &shape,
            &MeasureOptions {
                total_mass_kg: Some(-70.0),
                ..MeasureOptions::default()
            }
        )
        .unwrap_err()
        .to_string(),
        "total body mass -70 kg: give a positive, finite number of kilograms"
    );
    let err = measure(
        &model,
        &shape,
        &MeasureOptions {
            voxel: 0.0,
            ..MeasureOptions::default()
        },
    )
    .unwrap_err();
    assert!(
        err.to_string()
            .starts_with("voxel 0 m: give a positive length"),
        "{err}"
    );
    let err = measure(
        &model,
        &Shape {
            coefficients: vec![1.0; 3],
        },
        &MeasureOptions::default(),
    )
    .unwrap_err();
    assert_eq!(
        err.to_string(),
        "the shape has 3 coefficients, but model `arm` has 4"
    );
    let err = measure(
        &model,
        &shape,
        &MeasureOptions {
            voxel: 0.0002,
            ..MeasureOptions::default()
        },
    )
    .unwrap_err();
    assert!(matches!(err, MeasureError::GridTooLarge { .. }), "{err}");
}

#[test]
fn a_level_missing_the_skin_is_an_error_naming_it() {
    // A level on a segment whose skin lies beside its bone, not around it.
    let text = r#"
name = "offset"
[[joint]]
name = "root"
offset = [0.0, 1.0, 0.0]
primitives = [ { centre = [0.3, 0.1, 0.0], radii = [0.05, 0.05, 0.05] } ]
[[measure]]
name = "beside"
segment = "root"
at = 0.5
"#;
    let model = Model::from_toml_str(text, "offset.toml").unwrap();
    let err = measure(&model, &model.neutral_shape(), &MeasureOptions::default()).unwrap_err();
    assert!(matches!(err, MeasureError::NoSection { .. }), "{err}");
    assert!(err.to_string().contains("level `beside`"), "{err}");
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let model = Model::from_toml_str(ARM, "arm.toml").unwrap();
    let shape = model.neutral_shape();
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| measure(&model, &shape, &MeasureOptions::default()).unwrap())
    };
    let (one, three) = (run(1), run(3));
    assert_eq!(
        serde_json::to_string(&one).unwrap(),
        serde_json::to_string(&three).unwrap()
    );
}

#[test]
fn the_human_is_measured_at_every_level() {
    let model = Model::human();
    let t = std::time::Instant::now();
    let m = measure(&model, &model.neutral_shape(), &MeasureOptions::default()).unwrap();
    eprintln!(
        "human measured in {:.2} s: {:.1} l, {:.1} kg",
        t.elapsed().as_secs_f64(),
        m.body.volume_l,
        m.body.mass_kg
    );
    for c in &m.circumferences {
        eprintln!(
            "  {:<10} {:>6.1} cm (outline {:.1} cm)",
            c.name, c.circumference_cm, c.contour_cm
        );
    }
    let names: Vec<&str> = m.circumferences.iter().map(|c| c.name.as_str()).collect();
    for level in [
        "chest",
        "waist",
        "hips",
        "mid-thigh",
        "calf",
        "upper arm",
        "forearm",
    ] {
        assert!(names.contains(&level), "{level} in {names:?}");
    }
    let get = |name: &str| {
        m.circumferences
            .iter()
            .find(|c| c.name == name)
            .map(|c| c.circumference_cm)
            .unwrap()
    };
    // An adult of 1.75 m: every figure in the range of adult anthropometric surveys.
    for (level, lo, hi) in [
        ("chest", 80.0, 115.0),
        ("waist", 65.0, 105.0),
        ("hips", 80.0, 115.0),
        ("mid-thigh", 40.0, 65.0),
        ("calf", 30.0, 45.0),
        ("upper arm", 22.0, 38.0),
        ("forearm", 20.0, 32.0),
    ] {
        let c = get(level);
        assert!((lo..=hi).contains(&c), "{level}: {c} cm");
    }
    assert!(
        (55.0..=90.0).contains(&m.body.volume_l),
        "{}",
        m.body.volume_l
    );
    let seg = |name: &str| m.segments.iter().find(|s| s.name == name).unwrap();
    let joints = model.skeleton().joints();
    let shin = model.segment_index("l_shin").unwrap();
    assert!((seg("l_thigh").length_cm - joints[shin].offset.norm() * 100.0).abs() < 1e-9);
    assert_eq!(seg("pelvis").length_to.as_deref(), Some("abdomen"));
    assert_eq!(seg("chest").length_to.as_deref(), Some("neck"));
    for end in ["head", "l_hand", "r_foot"] {
        assert!(seg(end).length_to.is_none(), "{end}");
    }
    assert!(
        (18.0..=30.0).contains(&seg("head").length_cm),
        "{}",
        seg("head").length_cm
    );
    // Left and right are mirror images.
    for (l, r) in [("l_thigh", "r_thigh"), ("l_forearm", "r_forearm")] {
        assert!(relative(seg(l).volume_l, seg(r).volume_l) < 0.01, "{l}/{r}");
    }
    // Every segment has flesh and a positive definite inertia.
    for s in &m.segments {
        assert!(s.volume_l > 0.0 && s.mass_kg > 0.0, "{}", s.name);
        let i = Matrix3::from_fn(|r, c| s.inertia_kg_m2[r][c]);
        assert!(
            i.symmetric_eigen().eigenvalues.min() > 0.0,
            "{}: {i}",
            s.name
        );
    }
    let sum: f64 = m.segments.iter().map(|s| s.volume_l).sum();
    assert!((sum - m.body.volume_l).abs() < 1e-9);
}

#[test]
fn single_segment_circumferences_do_not_depend_on_the_pose() {
    let model = Model::human();
    let shape = model.neutral_shape();
    let mut pose = model.rest_pose();
    for (name, degrees) in [
        ("l_forearm.x", -60.0),
        ("l_upper_arm.z", 40.0),
        ("abdomen.x", 20.0),
    ] {
        let i = model.layout().index_of(name).unwrap() - crate::pose::TRANSLATION_LEN;
        pose.angles[i] = f64::to_radians(degrees);
    }
    let options = MeasureOptions::default();
    let rest = measure(&model, &shape, &options).unwrap();
    let posed = measure_posed(&model, &pose, &shape, &options).unwrap();
    for (a, b) in rest.circumferences.iter().zip(&posed.circumferences) {
        if a.with.len() == 1 {
            assert!(
                (a.circumference_cm - b.circumference_cm).abs() < 0.05,
                "{}: {} vs {}",
                a.name,
                a.circumference_cm,
                b.circumference_cm
            );
        }
    }
    for (a, b) in rest.segments.iter().zip(&posed.segments) {
        assert!((a.length_cm - b.length_cm).abs() < 0.05, "{}", a.name);
    }
    // The bent elbow and trunk change how the solid is shared out, a little.
    assert!(relative(posed.body.volume_l, rest.body.volume_l) < 0.03);
}

#[test]
fn level_planes_cross_the_bone_at_their_fraction() {
    let model = Model::from_toml_str(ARM, "arm.toml").unwrap();
    let posed = PosedModel::new(&model, &model.rest_pose(), &model.neutral_shape());
    let plane = level_plane(&posed, &model.measure_levels()[0]);
    // Half way down the upper arm (its joint at 1.4 m, the elbow 30 cm below).
    assert!((plane.origin - Point3::new(0.0, 1.25, 0.0)).norm() < 1e-12);
    assert!((plane.normal - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
}
