//! The BVH and glTF exporters, checked by reading their files back with third-party
//! readers (`bvh_anim`, `gltf`) and the Khronos glTF validator, and recomputing the
//! captured joint positions and skin from what was read.
//!
//! The validator runs on Node.js: the test installs the `gltf-validator` npm package
//! under the target folder on first use, so it needs `node` and `npm` on the path.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{Isometry3, Matrix4, Point3, Quaternion, Rotation3, Translation3};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{SeedableRng, rngs::StdRng};
use softcap::field::PosedModel;
use softcap::io::IoError;
use softcap::io::bvh::write_bvh;
use softcap::io::gltf::write_glb;
use softcap::io::motion::Motion;
use softcap::mesh::{self, MeshOptions};
use softcap::model::Model;
use softcap::primitive::LEVEL;
use softcap::skeleton::Axis;
use softcap::synthetic::smooth_motion;

const FRAMES: usize = 10;
const FPS: f64 = 30.0;
/// Mesh spacing of the glTF skin, metres: coarse, for speed.
const VOXEL: f64 = 0.03;

/// A model and a motion of it with a shape away from neutral.
struct Fixture {
    name: &'static str,
    model: Model,
    motion: Motion,
}

/// `model` walking: a smooth swing of every joint, the root moving 0.8 m/s along x
/// and turning about the up axis by 0.05 rad per frame, with a non-neutral shape.
fn fixture(name: &'static str, model: Model, seed: u64) -> Fixture {
    let mut rng = StdRng::seed_from_u64(seed);
    let up = model.up().unit();
    let forward = Vector3::x();
    let poses = smooth_motion(&model, &mut rng, FRAMES, FPS, 0.4);
    let frames = poses
        .into_iter()
        .enumerate()
        .map(|(k, pose)| {
            let t = k as f64 / FPS;
            let centre = pose.translation;
            let mut pose = model
                .turn_about_up(&pose, 0.05 * k as f64, &centre)
                .expect("the root has three rotations");
            pose.translation += forward * (0.8 * t) + up * (0.02 * k as f64);
            (format!("{k:06}"), pose)
        })
        .collect();
    let shape = softcap::pose::Shape {
        coefficients: (0..model.layout().shape_len())
            .map(|i| [1.08, 0.93, 0.96, 1.05][i % 4])
            .collect(),
    };
    Fixture {
        name,
        model,
        motion: Motion {
            shape,
            frames,
            fps: FPS,
        },
    }
}

fn fixtures() -> Vec<Fixture> {
    vec![
        fixture("human_z_up", Model::human().with_up(Axis::Z), 7),
        fixture("quadruped_y_up", Model::quadruped(), 11),
    ]
}

fn out_dir() -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR")).join("exports")
}

/// A capture-world point in the exporters' y-up world.
fn y_up(model: &Model, p: &Point3<f64>) -> Point3<f64> {
    match model.up() {
        Axis::Z => Point3::new(p.x, p.z, -p.y),
        _ => *p,
    }
}

/// The inverse of [`y_up`].
fn from_y_up(model: &Model, p: &Point3<f64>) -> Point3<f64> {
    match model.up() {
        Axis::Z => Point3::new(p.x, -p.z, p.y),
        _ => *p,
    }
}

// ---------------------------------------------------------------------------------
// BVH

/// The rotation of a BVH rotation channel.
fn channel_rotation(kind: bvh_anim::ChannelType, degrees: f64) -> Rotation3<f64> {
    use bvh_anim::ChannelType::*;
    let axis = match kind {
        RotationX => Vector3::x_axis(),
        RotationY => Vector3::y_axis(),
        RotationZ => Vector3::z_axis(),
        _ => unreachable!("not a rotation"),
    };
    Rotation3::from_axis_angle(&axis, degrees.to_radians())
}

/// Forward kinematics of one frame of a parsed BVH file, by its own rules: a joint's
/// world frame is `parent · T(OFFSET + position channels) · R(rotation channels in
/// order)`. World positions by joint name, centimetres.
fn bvh_positions(bvh: &bvh_anim::Bvh, frame: &bvh_anim::Frame) -> HashMap<String, Point3<f64>> {
    let mut world: Vec<Isometry3<f64>> = Vec::new();
    let mut out = HashMap::new();
    for joint in bvh.joints() {
        let data = joint.data();
        let o = data.offset();
        let mut translation = Vector3::new(o.x as f64, o.y as f64, o.z as f64);
        let mut rotation = Rotation3::identity();
        for channel in data.channels() {
            let value = *frame.get(channel).expect("a channel of the frame") as f64;
            use bvh_anim::ChannelType::*;
            match channel.channel_type() {
                PositionX => translation.x += value,
                PositionY => translation.y += value,
                PositionZ => translation.z += value,
                kind => rotation *= channel_rotation(kind, value),
            }
        }
        let local = Isometry3::from_parts(
            Translation3::from(translation),
            UnitQuaternion::from_rotation_matrix(&rotation),
        );
        let frame_of_joint = match data.parent_index() {
            Some(p) => world[p] * local,
            None => local,
        };
        assert_eq!(world.len(), data.index(), "joints in file order");
        out.insert(
            data.name().to_string(),
            Point3::from(frame_of_joint.translation.vector),
        );
        world.push(frame_of_joint);
    }
    out
}

#[test]
fn bvh_read_back_reproduces_the_captured_joint_positions() {
    for f in fixtures() {
        let path = out_dir().join(format!("{}.bvh", f.name));
        write_bvh(&path, &f.model, &f.motion).unwrap();
        let text = std::fs::read(&path).unwrap();
        let bvh = bvh_anim::from_bytes(&text).unwrap_or_else(|e| panic!("{}: {e}", f.name));

        assert_eq!(bvh.frames().len(), FRAMES);
        assert!((bvh.frame_time().as_secs_f64() - 1.0 / FPS).abs() < 1e-8);

        let joints = f.model.skeleton().joints();
        let parsed: Vec<_> = bvh.joints().collect();
        assert_eq!(parsed.len(), joints.len());
        let name_of = |i: usize| parsed[i].data().name().to_string();
        let index_of: HashMap<String, usize> = (0..parsed.len()).map(|i| (name_of(i), i)).collect();
        for (j, joint) in joints.iter().enumerate() {
            let data = parsed[index_of[&joint.name]].data();
            let parent = data.parent_index().map(name_of);
            let expected = joint.parent.map(|p| joints[p].name.clone());
            assert_eq!(parent, expected, "{} parent", joint.name);
            assert_eq!(data.channels().len(), if j == 0 { 6 } else { 3 });
            let leaf = !joints.iter().any(|c| c.parent == Some(j));
            assert_eq!(data.end_site().is_some(), leaf, "{} end site", joint.name);
            if let Some(e) = data.end_site() {
                let length = Vector3::new(e.x, e.y, e.z).norm();
                assert!(length > 0.5 && length < 60.0, "{}: {length} cm", joint.name);
            }
        }

        let mut worst: f64 = 0.0;
        for (k, frame) in bvh.frames().enumerate() {
            let positions = bvh_positions(&bvh, frame);
            let truth = f.motion.joint_positions(&f.model, k);
            for (joint, p) in joints.iter().zip(&truth) {
                let expected = y_up(&f.model, p) * 100.0;
                worst = worst.max((positions[&joint.name] - expected.coords).coords.norm());
            }
        }
        assert!(
            worst < 1e-3,
            "{}: joint positions off by {worst} cm",
            f.name
        );
        eprintln!("{}: BVH joint positions within {worst:.2e} cm", f.name);
    }
}

// ---------------------------------------------------------------------------------
// glTF

/// A parsed GLB file with its binary chunk.
struct Glb {
    gltf: gltf::Gltf,
}

impl Glb {
    fn read(path: &Path) -> Glb {
        let bytes = std::fs::read(path).unwrap();
        Glb {
            gltf: gltf::Gltf::from_slice(&bytes).unwrap(),
        }
    }

    fn data<'s>(&'s self) -> impl for<'b> Fn(gltf::Buffer<'b>) -> Option<&'s [u8]> + Clone + 's {
        move |b: gltf::Buffer| match b.source() {
            gltf::buffer::Source::Bin => self.gltf.blob.as_deref(),
            _ => None,
        }
    }

    /// Every node's local transform at animation key `k`: the node's own transform
    /// with the animated paths replaced by the samplers' `k`-th outputs.
    fn locals_at_key(&self, k: usize) -> Vec<Isometry3<f64>> {
        let mut trs: Vec<([f32; 3], [f32; 4])> = self
            .gltf
            .nodes()
            .map(|n| {
                let (t, r, s) = n.transform().decomposed();
                assert_eq!(s, [1.0; 3]);
                (t, r)
            })
            .collect();
        let animation = self.gltf.animations().next().unwrap();
        for channel in animation.channels() {
            let node = channel.target().node().index();
            match channel.reader(self.data()).read_outputs().unwrap() {
                gltf::animation::util::ReadOutputs::Translations(t) => {
                    trs[node].0 = t.clone().nth(k).unwrap();
                }
                gltf::animation::util::ReadOutputs::Rotations(r) => {
                    trs[node].1 = r.into_f32().nth(k).unwrap();
                }
                _ => panic!("only translations and rotations are animated"),
            }
        }
        trs.iter()
            .map(|(t, r)| {
                let t = Vector3::new(t[0], t[1], t[2]).cast::<f64>();
                let q = Quaternion::new(r[3], r[0], r[1], r[2]).cast::<f64>();
                Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_quaternion(q))
            })
            .collect()
    }

    /// Node world transforms at key `k`, composed down from the scene's roots.
    fn worlds_at_key(&self, k: usize) -> Vec<Isometry3<f64>> {
        let locals = self.locals_at_key(k);
        let mut world = vec![Isometry3::identity(); locals.len()];
        let mut stack: Vec<(gltf::Node, Isometry3<f64>)> = self
            .gltf
            .scenes()
            .next()
            .unwrap()
            .nodes()
            .map(|n| (n, Isometry3::identity()))
            .collect();
        while let Some((node, parent)) = stack.pop() {
            world[node.index()] = parent * locals[node.index()];
            let here = world[node.index()];
            stack.extend(node.children().map(|c| (c, here)));
        }
        world
    }
}

fn matrix_of(m: [[f32; 4]; 4]) -> Matrix4<f64> {
    Matrix4::from_fn(|r, c| m[c][r] as f64)
}

#[test]
fn gltf_read_back_reproduces_the_joints_and_the_posed_skin() {
    for f in fixtures() {
        let path = out_dir().join(format!("{}.glb", f.name));
        write_glb(&path, &f.model, &f.motion, VOXEL).unwrap();
        let glb = Glb::read(&path);
        let doc = &glb.gltf;
        let joints = f.model.skeleton().joints();
        let n = joints.len();

        // Nodes: one per joint, named and linked as the skeleton, plus the mesh's.
        assert_eq!(doc.nodes().count(), n + 1);
        for (node, joint) in doc.nodes().zip(joints) {
            assert_eq!(node.name(), Some(joint.name.as_str()));
            for child in node.children() {
                assert_eq!(joints[child.index()].parent, Some(node.index()));
            }
        }
        let skin = doc.skins().next().unwrap();
        let skin_joints: Vec<usize> = skin.joints().map(|j| j.index()).collect();
        assert_eq!(skin_joints, (0..n).collect::<Vec<_>>());
        let inverse_bind: Vec<Matrix4<f64>> = skin
            .reader(glb.data())
            .read_inverse_bind_matrices()
            .unwrap()
            .map(matrix_of)
            .collect();
        assert_eq!(inverse_bind.len(), n);

        // The animation: a key per frame at k / fps; root translation, all rotations.
        let animation = doc.animations().next().unwrap();
        assert_eq!(animation.channels().count(), n + 1);
        for channel in animation.channels() {
            let input = channel.sampler().input();
            assert_eq!(input.count(), FRAMES);
            assert!(input.min().is_some() && input.max().is_some());
            let times: Vec<f32> = channel.reader(glb.data()).read_inputs().unwrap().collect();
            for (k, t) in times.iter().enumerate() {
                assert!((*t as f64 - k as f64 / FPS).abs() < 1e-6);
            }
        }

        // Node world transforms at each key are the captured joint frames.
        let mut worst: f64 = 0.0;
        for k in 0..FRAMES {
            let world = glb.worlds_at_key(k);
            for (j, frame) in f.motion.joint_frames(&f.model, k).iter().enumerate() {
                let expected = y_up(&f.model, &Point3::from(frame.translation.vector));
                worst = worst.max((world[j].translation.vector - expected.coords).norm());
                let turned = match f.model.up() {
                    Axis::Z => {
                        Rotation3::from_axis_angle(&Vector3::x_axis(), -0.5 * std::f64::consts::PI)
                    }
                    _ => Rotation3::identity(),
                };
                let rotation = UnitQuaternion::from_rotation_matrix(&turned) * frame.rotation;
                assert!(
                    world[j].rotation.angle_to(&rotation) < 1e-5,
                    "{} joint {j}",
                    f.name
                );
            }
        }
        assert!(worst < 1e-4, "{}: joint positions off by {worst} m", f.name);

        check_skin(&f, &glb, &inverse_bind);
        eprintln!("{}: glTF joint positions within {worst:.2e} m", f.name);
    }
}

/// The mesh is the fitted skin at the rest pose with rigid weights of each vertex's
/// segment, and skinning it at key `k` puts every vertex on the skin of frame `k`.
fn check_skin(f: &Fixture, glb: &Glb, inverse_bind: &[Matrix4<f64>]) {
    let doc = &glb.gltf;
    let mesh = doc.meshes().next().unwrap();
    let primitive = mesh.primitives().next().unwrap();
    let position = primitive.get(&gltf::Semantic::Positions).unwrap();
    assert!(position.min().is_some() && position.max().is_some());
    let reader = primitive.reader(glb.data());
    let vertices: Vec<Point3<f64>> = reader
        .read_positions()
        .unwrap()
        .map(|p| Point3::new(p[0], p[1], p[2]).cast())
        .collect();
    let normals: Vec<Vector3<f64>> = reader
        .read_normals()
        .unwrap()
        .map(|n| Vector3::new(n[0], n[1], n[2]).cast())
        .collect();
    let joint_of: Vec<[u16; 4]> = reader.read_joints(0).unwrap().into_u16().collect();
    let weights: Vec<[f32; 4]> = reader.read_weights(0).unwrap().into_f32().collect();
    let indices = reader.read_indices().unwrap().into_u32().count();

    let rest = PosedModel::new(&f.model, &f.model.rest_pose(), &f.motion.shape);
    let truth = mesh::extract(&rest, &MeshOptions { voxel: VOXEL });
    let labels = truth.labels.clone().unwrap();
    assert_eq!(vertices.len(), truth.vertices.len());
    assert_eq!(indices, 3 * truth.triangles.len());
    for i in 0..vertices.len() {
        let expected = y_up(&f.model, &truth.vertices[i]);
        assert!(
            (vertices[i] - expected).norm() < 1e-5,
            "{}: vertex {i}",
            f.name
        );
        assert_eq!(joint_of[i][0] as u32, labels[i]);
        assert_eq!(weights[i], [1.0, 0.0, 0.0, 0.0]);
        assert!((normals[i].norm() - 1.0).abs() < 1e-5);
        let (_, gradient) =
            rest.segment_field_with_gradient(labels[i] as usize, &truth.vertices[i]);
        let outward = y_up(&f.model, &Point3::from(-gradient)).coords;
        assert!(
            normals[i].dot(&outward) > 0.0,
            "{}: normal {i} points inward",
            f.name
        );
    }

    // Skinning moves each vertex rigidly with its segment: where the segment's frame
    // takes the rest vertex, on the posed skin as the rest vertex is on the rest skin.
    let on_skin = |posed: &PosedModel, s: usize, x: &Point3<f64>| {
        let (value, gradient) = posed.segment_field_with_gradient(s, x);
        (value - LEVEL).abs() / gradient.norm().max(1e-9)
    };
    let at_rest: Vec<f64> = (0..vertices.len())
        .map(|i| on_skin(&rest, labels[i] as usize, &truth.vertices[i]))
        .collect();
    let mut worst_move: f64 = 0.0;
    let mut worst_change: f64 = 0.0;
    for k in [0, FRAMES / 2, FRAMES - 1] {
        let world = glb.worlds_at_key(k);
        let posed = PosedModel::new(&f.model, &f.motion.frames[k].1, &f.motion.shape);
        for (i, v) in vertices.iter().enumerate() {
            let j = joint_of[i][0] as usize;
            let skinned = world[j].to_homogeneous() * inverse_bind[j] * v.to_homogeneous();
            let x = from_y_up(&f.model, &Point3::from_homogeneous(skinned).unwrap());
            let (r_rest, o_rest) = rest.segment_frame(j);
            let (r, o) = posed.segment_frame(j);
            let expected = o + r * (r_rest.transpose() * (truth.vertices[i].coords - o_rest));
            worst_move = worst_move.max((x.coords - expected).norm());
            worst_change = worst_change.max((on_skin(&posed, j, &x) - at_rest[i]).abs());
        }
    }
    assert!(
        worst_move < 1e-5,
        "{}: skinned vertices {worst_move} m off",
        f.name
    );
    assert!(
        worst_change < 1e-4,
        "{}: skin distance changed {worst_change} m",
        f.name
    );
    // And the rest mesh is on the skin, to the mesher's accuracy at this coarse voxel.
    let mut sorted = at_rest.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let p95 = sorted[sorted.len() * 95 / 100];
    assert!(
        median < VOXEL / 4.0 && p95 < VOXEL,
        "{}: median {median}, p95 {p95}",
        f.name
    );
    eprintln!(
        "{}: skinned vertices within {worst_move:.1e} m of their rigid place; \
         skin distance median {median:.4} m, 95% {p95:.4} m",
        f.name
    );
}

// ---------------------------------------------------------------------------------
// Khronos validator

/// The folder holding `node_modules/gltf-validator`, installed there on first use.
fn validator() -> PathBuf {
    let prefix = Path::new(env!("CARGO_TARGET_TMPDIR")).join("npm");
    if prefix
        .join("node_modules/gltf-validator/package.json")
        .exists()
    {
        return prefix;
    }
    let status = Command::new("npm")
        .args(["install", "--no-audit", "--no-fund", "--prefix"])
        .arg(&prefix)
        .arg("gltf-validator")
        .status()
        .unwrap_or_else(|e| {
            panic!("the export tests need Node.js and npm (to run the Khronos glTF validator): {e}")
        });
    assert!(
        status.success(),
        "npm install gltf-validator failed: {status}"
    );
    prefix
}

const VALIDATE_JS: &str = r#"
const validator = require(process.argv[2] + "/node_modules/gltf-validator");
const bytes = new Uint8Array(require("fs").readFileSync(process.argv[3]));
validator.validateBytes(bytes).then(
  (report) => console.log(JSON.stringify(report.issues)),
  (error) => { console.error(error); process.exit(2); });
"#;

#[test]
fn khronos_validator_finds_no_errors() {
    let prefix = validator();
    let script = out_dir().join("validate.js");
    std::fs::create_dir_all(out_dir()).unwrap();
    std::fs::write(&script, VALIDATE_JS).unwrap();
    for f in fixtures() {
        let path = out_dir().join(format!("{}-validated.glb", f.name));
        write_glb(&path, &f.model, &f.motion, VOXEL).unwrap();
        let output = Command::new("node")
            .arg(&script)
            .arg(&prefix)
            .arg(&path)
            .output()
            .unwrap_or_else(|e| panic!("the export tests need Node.js (`node`): {e}"));
        assert!(
            output.status.success(),
            "validator: {}",
            String::from_utf8_lossy(&output.stderr)
        );
        let issues: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
        let count = |key: &str| issues[key].as_u64().unwrap();
        eprintln!(
            "{}: validator {} errors, {} warnings, {} infos, {} hints",
            f.name,
            count("numErrors"),
            count("numWarnings"),
            count("numInfos"),
            count("numHints")
        );
        for message in issues["messages"].as_array().unwrap() {
            eprintln!("  {message}");
        }
        assert_eq!(count("numErrors"), 0, "{}: {}", f.name, issues["messages"]);
    }
}

// ---------------------------------------------------------------------------------
// Errors

#[test]
fn bad_motions_and_unwritable_paths_are_errors_naming_the_file() {
    let f = &fixtures()[1];
    let dir = out_dir().join("errors");
    std::fs::create_dir_all(&dir).unwrap();
    let mut empty = f.motion.clone();
    empty.frames.clear();
    let mut no_rate = f.motion.clone();
    no_rate.fps = f64::INFINITY;
    for motion in [&empty, &no_rate] {
        let bvh = dir.join("bad.bvh");
        let glb = dir.join("bad.glb");
        let errors = [
            write_bvh(&bvh, &f.model, motion).unwrap_err(),
            write_glb(&glb, &f.model, motion, VOXEL).unwrap_err(),
        ];
        for (err, path) in errors.iter().zip([&bvh, &glb]) {
            assert!(matches!(err, IoError::Format { .. }), "{err}");
            assert!(err.to_string().contains(&*path.to_string_lossy()), "{err}");
            assert!(!path.exists());
        }
    }
    // A path below a regular file cannot be created.
    let file = dir.join("a-file");
    std::fs::write(&file, b"").unwrap();
    let bvh = file.join("walk.bvh");
    let err = write_bvh(&bvh, &f.model, &f.motion).unwrap_err();
    assert!(matches!(err, IoError::Os { .. }), "{err}");
    assert!(err.to_string().contains("a-file"), "{err}");
    let glb = file.join("walk.glb");
    let err = write_glb(&glb, &f.model, &f.motion, VOXEL).unwrap_err();
    assert!(err.to_string().contains("a-file"), "{err}");
}
