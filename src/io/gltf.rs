//! Skinned glTF 2.0 binary files (`.glb`): the fitted skin as a mesh bound to the
//! skeleton, and the motion as one animation, for Blender, three.js and every engine
//! that reads glTF.
//!
//! The document is built with the `gltf-json` crate; the binary container (a 12-byte
//! header, a JSON chunk padded with spaces and a BIN chunk padded with zeros, all
//! little-endian) is a few lines written here.
//!
//! # Units and axes
//!
//! * **Metres**, radians, seconds, as glTF requires.
//! * **y up**. A z-up capture world (`model.up() == Axis::Z`) is turned onto y up by
//!   `(x, y, z) → (x, z, −y)`, a rotation of −90° about x; a y-up world is written
//!   unchanged. The model's front (a z-up world's −y) is glTF's +z, its "front".
//!
//! # Content
//!
//! * One node per skeleton joint, named after it, in the skeleton's tree; the node's
//!   rest transform is the joint frame of the rest pose with the fitted shape
//!   (`motion.shape`): node world transform = joint `world_from_joint`, turned to y up.
//!   One more node, at the scene root and without a transform (as glTF requires of a
//!   skinned mesh), holds the mesh and the skin.
//! * The mesh: the fitted skin at the rest pose (`mesh::extract` at `voxel` metres),
//!   `POSITION` (with bounds), `NORMAL` (the field's outward gradient), `u32` indices,
//!   counter-clockwise from outside.
//! * Rigid skin weights: segment `s` is carried by joint `s`, so a vertex of segment `s`
//!   has `JOINTS_0 = (s, 0, 0, 0)` and `WEIGHTS_0 = (1, 0, 0, 0)`. The inverse bind
//!   matrices are the inverses of the rest-pose joint frames.
//! * One animation: a `translation` channel on the root node and a `rotation` channel on
//!   every joint node, `LINEAR`, one key per frame at `t = k / fps`. At key `k` every
//!   node's world transform is the joint frame of frame `k` (turned to y up), and every
//!   skinned vertex lies on the posed skin, as the skin moves rigidly with its segment.
//!   Quaternions keep the sign of the previous key so interpolation takes the short way.
//!
//! # Opening
//!
//! Blender: File → Import → glTF 2.0 (.glb/.gltf), default settings (Blender turns
//! glTF's y up into its z up); the armature plays the motion. three.js: `GLTFLoader`,
//! then an `AnimationMixer` on `gltf.scene` playing `gltf.animations[0]`.

use std::collections::BTreeMap;
use std::path::Path;

use gltf_json as json;
use json::accessor::{ComponentType, GenericComponentType, Type};
use json::animation::Property;
use json::buffer::Target;
use json::mesh::Semantic;
use json::validation::{Checked::Valid, USize64};
use json::{Index, Root};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use super::motion::{Motion, check_motion, y_up_from_world, y_up_joint_frames};
use super::{IoError, write_atomic};
use crate::field::PosedModel;
use crate::mesh::{self, MeshOptions, TriMesh};
use crate::model::Model;

/// Writes `motion` of `model` as a skinned glTF binary file (metres, y up), the skin
/// meshed at `voxel` metres; see the module documentation for the content. Errors name
/// `path`: a motion without frames, a frame rate or voxel that is not a positive number,
/// poses or shape of another model, a skin with nothing to mesh, or the file system
/// refusing the write.
pub fn write_glb(path: &Path, model: &Model, motion: &Motion, voxel: f64) -> Result<(), IoError> {
    check_motion(path, model, motion)?;
    if !(voxel.is_finite() && voxel > 0.0) {
        return Err(IoError::format(
            path,
            format!("the mesh voxel must be a positive number of metres, not {voxel}"),
        ));
    }
    let skin = RestSkin::new(model, motion, voxel);
    if skin.mesh.triangles.is_empty() {
        return Err(IoError::format(
            path,
            format!(
                "the skin of model `{}` has no triangles at a {voxel} m voxel",
                model.name
            ),
        ));
    }
    let mut doc = Document::default();
    doc.add_skeleton(model, &skin.bind);
    let mesh_node = doc.add_skinned_mesh(model, &skin);
    doc.add_animation(model, motion);
    let (json, bin) = doc
        .finish(node_index(0), mesh_node)
        .map_err(|e| IoError::format(path, format!("cannot encode the glTF document: {e}")))?;
    let total = glb_length(json.len(), bin.len())
        .ok_or_else(|| IoError::format(path, "the file would exceed the 4 GiB of a GLB"))?;
    write_atomic(path, |out| write_container(out, total, &json, &bin))
}

/// The fitted skin at the rest pose in the y-up world: mesh, unit outward normals and
/// the rest-pose joint frames it is bound to.
struct RestSkin {
    mesh: TriMesh,
    normals: Vec<Vector3<f64>>,
    labels: Vec<u32>,
    bind: Vec<Isometry3<f64>>,
}

impl RestSkin {
    fn new(model: &Model, motion: &Motion, voxel: f64) -> RestSkin {
        let posed = PosedModel::new(model, &model.rest_pose(), &motion.shape);
        let mut mesh = mesh::extract(&posed, &MeshOptions { voxel });
        let labels = mesh.labels.take().unwrap_or_default();
        let turn = y_up_from_world(model.up());
        let normals = outward_normals(&posed, &mesh, &labels)
            .iter()
            .map(|n| turn * n)
            .collect();
        for v in &mut mesh.vertices {
            *v = turn * *v;
        }
        let bind = y_up_rest_frames(model, motion);
        RestSkin {
            mesh,
            normals,
            labels,
            bind,
        }
    }
}

/// The rest-pose joint frames with the fitted shape, y-up world.
fn y_up_rest_frames(model: &Model, motion: &Motion) -> Vec<Isometry3<f64>> {
    let rest = Motion {
        shape: motion.shape.clone(),
        frames: vec![(String::new(), model.rest_pose())],
        fps: motion.fps,
    };
    y_up_joint_frames(model, &rest, 0)
}

/// Unit outward normal of every vertex (capture world): minus the gradient of its
/// segment's field, or the area-weighted normal of its triangles where the gradient
/// vanishes, or +y where both do.
fn outward_normals(posed: &PosedModel, mesh: &TriMesh, labels: &[u32]) -> Vec<Vector3<f64>> {
    let mut faces = vec![Vector3::zeros(); mesh.vertices.len()];
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|v| mesh.vertices[v as usize]);
        let n = (b - a).cross(&(c - a));
        for v in t {
            faces[*v as usize] += n;
        }
    }
    mesh.vertices
        .iter()
        .zip(faces)
        .enumerate()
        .map(|(i, (x, face))| {
            let s = labels.get(i).copied().unwrap_or(0) as usize;
            let (_, gradient) = posed.segment_field_with_gradient(s, x);
            [-gradient, face]
                .into_iter()
                .find_map(|n| n.try_normalize(1e-12))
                .unwrap_or_else(Vector3::y)
        })
        .collect()
}

/// A glTF document being built and its binary buffer.
#[derive(Default)]
struct Document {
    root: Root,
    bin: Vec<u8>,
}

impl Document {
    /// Appends `bytes` as a buffer view, 4-byte aligned.
    fn view(&mut self, bytes: &[u8], target: Option<Target>) -> Index<json::buffer::View> {
        self.bin.resize(self.bin.len().next_multiple_of(4), 0);
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        self.root.push(json::buffer::View {
            buffer: Index::new(0),
            byte_length: USize64::from(bytes.len()),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            name: None,
            target: target.map(Valid),
            extensions: None,
            extras: Default::default(),
        })
    }

    /// An accessor of `count` elements of `type_` in a view of its own.
    fn accessor(
        &mut self,
        bytes: &[u8],
        count: usize,
        (component, type_): (ComponentType, Type),
        target: Option<Target>,
        bounds: Option<(Vec<f32>, Vec<f32>)>,
    ) -> Index<json::Accessor> {
        let view = self.view(bytes, target);
        let (min, max) = match bounds {
            Some((lo, hi)) => (Some(lo.into()), Some(hi.into())),
            None => (None, None),
        };
        self.root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64::from(count),
            component_type: Valid(GenericComponentType(component)),
            extensions: None,
            extras: Default::default(),
            type_: Valid(type_),
            min,
            max,
            name: None,
            normalized: false,
            sparse: None,
        })
    }

    /// An accessor of `f32` vectors of `type_` (`width` components each).
    fn floats(
        &mut self,
        values: &[f32],
        type_: Type,
        target: Option<Target>,
        with_bounds: bool,
    ) -> Index<json::Accessor> {
        let width = type_.multiplicity();
        let bounds = with_bounds.then(|| bounds(values, width));
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let kind = (ComponentType::F32, type_);
        self.accessor(&bytes, values.len() / width, kind, target, bounds)
    }

    /// One node per joint (node index = joint index) in the skeleton's tree, at the
    /// rest-pose `frames` (y-up world).
    fn add_skeleton(&mut self, model: &Model, frames: &[Isometry3<f64>]) {
        let joints = model.skeleton().joints();
        let mut children: Vec<Vec<Index<json::Node>>> = vec![Vec::new(); joints.len()];
        for (j, joint) in joints.iter().enumerate() {
            if let Some(p) = joint.parent {
                children[p].push(node_index(j));
            }
        }
        let rest = local_transforms(model, frames);
        for ((joint, children), local) in joints.iter().zip(children).zip(rest) {
            self.root.push(json::Node {
                name: Some(joint.name.clone()),
                children: (!children.is_empty()).then_some(children),
                translation: Some(vector_f32(&local.translation.vector)),
                rotation: Some(json::scene::UnitQuaternion(quaternion_f32(&local.rotation))),
                ..Default::default()
            });
        }
    }

    /// The skin's mesh, its rigid weights and the skin binding it to the joint nodes,
    /// on a node of its own. Returns that node.
    fn add_skinned_mesh(&mut self, model: &Model, skin: &RestSkin) -> Index<json::Node> {
        let mesh = &skin.mesh;
        let n_joints = model.skeleton().joints().len();
        let positions: Vec<f32> = mesh
            .vertices
            .iter()
            .flat_map(|v| vector_f32(&v.coords))
            .collect();
        let normals: Vec<f32> = skin.normals.iter().flat_map(vector_f32).collect();
        let indices: Vec<u8> = mesh
            .triangles
            .iter()
            .flatten()
            .flat_map(|i| i.to_le_bytes())
            .collect();
        let array = Some(Target::ArrayBuffer);
        let mut attributes = BTreeMap::new();
        let position = self.floats(&positions, Type::Vec3, array, true);
        attributes.insert(Valid(Semantic::Positions), position);
        let normal = self.floats(&normals, Type::Vec3, array, false);
        attributes.insert(Valid(Semantic::Normals), normal);
        attributes.insert(
            Valid(Semantic::Joints(0)),
            self.joint_indices(&skin.labels, n_joints),
        );
        let weights: Vec<f32> = skin
            .labels
            .iter()
            .flat_map(|_| [1.0, 0.0, 0.0, 0.0])
            .collect();
        let weight = self.floats(&weights, Type::Vec4, array, false);
        attributes.insert(Valid(Semantic::Weights(0)), weight);
        let indices = self.accessor(
            &indices,
            mesh.triangles.len() * 3,
            (ComponentType::U32, Type::Scalar),
            Some(Target::ElementArrayBuffer),
            None,
        );
        let mesh = self.root.push(json::Mesh {
            name: Some(format!("{} skin", model.name)),
            primitives: vec![json::mesh::Primitive {
                attributes,
                indices: Some(indices),
                material: None,
                mode: Valid(json::mesh::Mode::Triangles),
                targets: None,
                extensions: None,
                extras: Default::default(),
            }],
            weights: None,
            extensions: None,
            extras: Default::default(),
        });
        let inverse_bind: Vec<f32> = skin
            .bind
            .iter()
            .flat_map(|f| {
                f.inverse()
                    .to_homogeneous()
                    .map(|v| v as f32)
                    .as_slice()
                    .to_vec()
            })
            .collect();
        let inverse_bind = self.floats(&inverse_bind, Type::Mat4, None, false);
        let skin = self.root.push(json::Skin {
            name: Some(model.name.clone()),
            inverse_bind_matrices: Some(inverse_bind),
            joints: (0..n_joints).map(node_index).collect(),
            skeleton: Some(node_index(0)),
            extensions: None,
            extras: Default::default(),
        });
        self.root.push(json::Node {
            name: Some(format!("{} skin", model.name)),
            mesh: Some(mesh),
            skin: Some(skin),
            ..Default::default()
        })
    }

    /// `JOINTS_0`: each vertex's segment (= its joint) then three unused zeros, as
    /// `u8` when every joint index fits, `u16` otherwise.
    fn joint_indices(&mut self, labels: &[u32], n_joints: usize) -> Index<json::Accessor> {
        let array = Some(Target::ArrayBuffer);
        let kind = |c| (c, Type::Vec4);
        if n_joints <= 256 {
            let bytes: Vec<u8> = labels.iter().flat_map(|&s| [s as u8, 0, 0, 0]).collect();
            self.accessor(&bytes, labels.len(), kind(ComponentType::U8), array, None)
        } else {
            let bytes: Vec<u8> = labels
                .iter()
                .flat_map(|&s| [s as u16, 0, 0, 0])
                .flat_map(u16::to_le_bytes)
                .collect();
            self.accessor(&bytes, labels.len(), kind(ComponentType::U16), array, None)
        }
    }

    /// The motion: key times, the root's translation and every joint's rotation.
    fn add_animation(&mut self, model: &Model, motion: &Motion) {
        let n = motion.frames.len();
        let times: Vec<f32> = (0..n).map(|k| (k as f64 / motion.fps) as f32).collect();
        let input = self.floats(&times, Type::Scalar, None, true);
        let locals: Vec<Vec<Isometry3<f64>>> = (0..n)
            .map(|k| local_transforms(model, &y_up_joint_frames(model, motion, k)))
            .collect();
        let mut samplers = Vec::new();
        let mut channels = Vec::new();
        let mut channel = |node: usize, path, output| {
            channels.push(json::animation::Channel {
                sampler: Index::new(samplers.len() as u32),
                target: json::animation::Target {
                    node: node_index(node),
                    path: Valid(path),
                    extensions: None,
                    extras: Default::default(),
                },
                extensions: None,
                extras: Default::default(),
            });
            samplers.push(json::animation::Sampler {
                input,
                interpolation: Valid(json::animation::Interpolation::Linear),
                output,
                extensions: None,
                extras: Default::default(),
            });
        };
        let root: Vec<f32> = locals
            .iter()
            .flat_map(|l| vector_f32(&l[0].translation.vector))
            .collect();
        channel(
            0,
            Property::Translation,
            self.floats(&root, Type::Vec3, None, false),
        );
        for j in 0..model.skeleton().joints().len() {
            let rotations = continuous(locals.iter().map(|l| l[j].rotation));
            let values: Vec<f32> = rotations.iter().flat_map(quaternion_f32).collect();
            channel(
                j,
                Property::Rotation,
                self.floats(&values, Type::Vec4, None, false),
            );
        }
        self.root.push(json::Animation {
            name: Some("motion".to_string()),
            channels,
            samplers,
            extensions: None,
            extras: Default::default(),
        });
    }

    /// The buffer, the scene and the asset; then the JSON text and the binary chunk.
    fn finish(
        mut self,
        skeleton_root: Index<json::Node>,
        mesh_node: Index<json::Node>,
    ) -> Result<(Vec<u8>, Vec<u8>), json::Error> {
        self.bin.resize(self.bin.len().next_multiple_of(4), 0);
        self.root.push(json::Buffer {
            byte_length: USize64::from(self.bin.len()),
            name: None,
            uri: None,
            extensions: None,
            extras: Default::default(),
        });
        let scene = self.root.push(json::Scene {
            name: None,
            nodes: vec![skeleton_root, mesh_node],
            extensions: None,
            extras: Default::default(),
        });
        self.root.scene = Some(scene);
        self.root.asset = json::Asset {
            generator: Some(format!("softcap {}", env!("CARGO_PKG_VERSION"))),
            ..Default::default()
        };
        Ok((self.root.to_vec()?, self.bin))
    }
}

fn node_index(j: usize) -> Index<json::Node> {
    Index::new(j as u32)
}

/// Quaternions with each one's sign flipped where needed to lie on the previous one's
/// side (`q` and `−q` are the same rotation; linear interpolation wants neighbours).
fn continuous(rotations: impl Iterator<Item = UnitQuaternion<f64>>) -> Vec<UnitQuaternion<f64>> {
    let mut out: Vec<UnitQuaternion<f64>> = Vec::new();
    for q in rotations {
        let q = match out.last() {
            Some(p) if p.coords.dot(&q.coords) < 0.0 => {
                UnitQuaternion::new_unchecked(-q.into_inner())
            }
            _ => q,
        };
        out.push(q);
    }
    out
}

/// Every joint's transform relative to its parent (the root's: its world transform).
fn local_transforms(model: &Model, frames: &[Isometry3<f64>]) -> Vec<Isometry3<f64>> {
    model
        .skeleton()
        .joints()
        .iter()
        .enumerate()
        .map(|(j, joint)| match joint.parent {
            Some(p) => frames[p].inverse() * frames[j],
            None => frames[j],
        })
        .collect()
}

/// Per-component minimum and maximum of `width`-vectors.
fn bounds(values: &[f32], width: usize) -> (Vec<f32>, Vec<f32>) {
    let mut lo = vec![f32::INFINITY; width];
    let mut hi = vec![f32::NEG_INFINITY; width];
    for chunk in values.chunks(width) {
        for (k, v) in chunk.iter().enumerate() {
            lo[k] = lo[k].min(*v);
            hi[k] = hi[k].max(*v);
        }
    }
    (lo, hi)
}

fn vector_f32(v: &Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

/// glTF's `[x, y, z, w]`, renormalized after rounding to `f32`.
fn quaternion_f32(q: &UnitQuaternion<f64>) -> [f32; 4] {
    let c = q.coords;
    let f = [c.x as f32, c.y as f32, c.z as f32, c.w as f32];
    let norm = f.iter().map(|v| v * v).sum::<f32>().sqrt();
    f.map(|v| v / norm)
}

/// Chunk types of the GLB container.
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;

/// The length of the whole file: header, then each chunk's 8-byte header and content
/// padded to 4 bytes; `None` beyond the format's `u32`.
fn glb_length(json: usize, bin: usize) -> Option<u32> {
    let total = 12 + 8 + json.next_multiple_of(4) + 8 + bin.next_multiple_of(4);
    u32::try_from(total).ok()
}

/// The GLB container: `glTF`, version 2, total length; the JSON chunk (padded with
/// spaces); the BIN chunk (padded with zeros).
fn write_container(
    out: &mut dyn std::io::Write,
    total: u32,
    json: &[u8],
    bin: &[u8],
) -> std::io::Result<()> {
    out.write_all(b"glTF")?;
    out.write_all(&2u32.to_le_bytes())?;
    out.write_all(&total.to_le_bytes())?;
    write_chunk(out, CHUNK_JSON, json, b' ')?;
    write_chunk(out, CHUNK_BIN, bin, 0)
}

fn write_chunk(
    out: &mut dyn std::io::Write,
    kind: u32,
    data: &[u8],
    pad: u8,
) -> std::io::Result<()> {
    let padded = data.len().next_multiple_of(4);
    // `glb_length` checked that the whole file, so every chunk, fits a u32.
    out.write_all(&(padded as u32).to_le_bytes())?;
    out.write_all(&kind.to_le_bytes())?;
    out.write_all(data)?;
    out.write_all(&vec![pad; padded - data.len()])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_container_is_aligned_and_padded() {
        let mut out = Vec::new();
        let total = glb_length(5, 6).unwrap();
        write_container(&mut out, total, b"{\"a\"}", &[1, 2, 3, 4, 5, 6]).unwrap();
        assert_eq!(out.len(), total as usize);
        assert_eq!(out.len(), 12 + 8 + 8 + 8 + 8);
        assert_eq!(&out[0..4], b"glTF");
        assert_eq!(u32::from_le_bytes(out[12..16].try_into().unwrap()), 8);
        assert_eq!(&out[20..28], b"{\"a\"}   ");
        assert_eq!(&out[36..44], &[1, 2, 3, 4, 5, 6, 0, 0]);
    }

    #[test]
    fn quaternions_stay_on_one_side() {
        let a = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
        let b = UnitQuaternion::new_unchecked(-a.into_inner());
        let q = continuous([a, b, a].into_iter());
        assert!(q.windows(2).all(|w| w[0].coords.dot(&w[1].coords) > 0.0));
    }

    #[test]
    fn a_bad_voxel_is_a_format_error_naming_the_file() {
        let model = Model::quadruped();
        let motion = Motion {
            shape: model.neutral_shape(),
            frames: vec![("0".into(), model.rest_pose())],
            fps: 30.0,
        };
        let path = std::env::temp_dir().join(format!("softcap-glb-bad-{}.glb", std::process::id()));
        for voxel in [0.0, -0.01, f64::NAN] {
            let err = write_glb(&path, &model, &motion, voxel).unwrap_err();
            assert!(matches!(err, IoError::Format { .. }), "{err}");
            assert!(err.to_string().contains("softcap-glb-bad"), "{err}");
        }
        assert!(!path.exists());
    }
}
