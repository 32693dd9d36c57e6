//! A rendered synthetic capture: a textured body of known shape and motion in a textured
//! room, seen by calibrated cameras, written as a capture folder (docs/method.md §6) that
//! `softcap capture` reads like any other, plus the truth to score it against. This is
//! what `softcap demo` runs the pipeline on.
//!
//! The scene, in a z-up world (metres):
//!
//! * the body is the shipped human model with every shape coefficient drawn away from 1
//!   (so the fit does not know its proportions), moving its arms and torso, turning
//!   slowly and swaying; its skin carries a high-contrast value-noise texture fixed to
//!   each body segment (so stereo has something to match and the texture moves with the
//!   limb), in clothing colours;
//! * the room is a floor (z = 0, tiled and textured) inside a cylindrical textured wall;
//! * the cameras are the paper's trinocular rig, 640 × 400 pixels, 2.6 m in front of the
//!   body (baselines 0.4 m, parallel optical axes), plus two cameras to the side and
//!   behind that the fit never sees (`gt/holdout/`). [`Scene::with_image_size`] renders
//!   the same views at another size.
//!
//! Images are shaded with a fixed light (Lambert plus ambient) and a little pixel noise,
//! written as PNG; the masks are exact. The rasteriser is [`crate::render`]'s, with
//! perspective-correct interpolation of each pixel's point on the body.
//!
//! Hand-written, as the rest of [`crate::render`]: a textured z-buffer of a few hundred
//! lines needs no GPU stack.

use std::path::Path;

use image::{GrayImage, Luma, Rgb, RgbImage};
use nalgebra::{Matrix3, Point2, Point3, Rotation3, Vector3};
use rand::{Rng, SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;

use crate::calib::{Calibration, NamedCamera, write_calibration};
use crate::camera::{Camera, CameraError};
use crate::field::PosedModel;
use crate::io::{IoError, write_atomic, write_png};
use crate::mesh::{MeshOptions, TriMesh, extract};
use crate::model::Model;
use crate::pose::{Pose, Shape};
use crate::skeleton::Axis;

/// The scene could not be built or written.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error(transparent)]
    Camera(#[from] CameraError),
    #[error(transparent)]
    Calib(#[from] crate::calib::CalibError),
    #[error(transparent)]
    Io(#[from] IoError),
    #[error("{0}")]
    Scene(String),
}

/// Image size of every camera of the demo rig (pixels), as in the paper; the default of
/// [`Scene::width`] and [`Scene::height`].
pub const WIDTH: u32 = 640;
pub const HEIGHT: u32 = 400;
/// Focal length of the demo rig at [`WIDTH`] × [`HEIGHT`] (pixels).
const FOCAL: f64 = 420.0;
/// Radius of the room's wall around the body (metres).
const WALL_RADIUS: f64 = 4.5;
/// Finest texture cell on the body and on the room (metres).
const BODY_CELL: f64 = 0.018;
const ROOM_CELL: f64 = 0.04;
/// Standard deviation of the pixel noise (grey levels).
const PIXEL_NOISE: f64 = 1.5;

/// A synthetic capture before it is written: the truth and the cameras.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The model the body is drawn from, in the scene's z-up world.
    pub model: Model,
    /// The body's true shape and per-frame pose.
    pub shape: Shape,
    pub poses: Vec<Pose>,
    /// Frames per second.
    pub fps: f64,
    /// The cameras of the capture (fitted) and the held-out ones.
    pub cameras: Vec<NamedCamera>,
    pub holdout: Vec<NamedCamera>,
    /// Image size of every camera (pixels): [`WIDTH`] × [`HEIGHT`] unless
    /// [`Scene::with_image_size`] changed it.
    pub width: u32,
    pub height: u32,
    /// Seed of the texture and pixel noise.
    pub seed: u64,
}

/// One angle of the demo motion: `centre + amplitude · sin(2π · hertz · t + phase)`,
/// degrees.
struct Swing {
    angle: &'static str,
    centre: f64,
    amplitude: f64,
    hertz: f64,
}

/// Arms and torso move; the legs shift a little; the body turns slowly. (Abduction of
/// the right upper arm is negative: the model mirrors the right limbs' angles.)
const DEMO_MOTION: [Swing; 17] = [
    Swing {
        angle: "pelvis.y",
        centre: 0.0,
        amplitude: 20.0,
        hertz: 0.25,
    },
    Swing {
        angle: "abdomen.x",
        centre: 4.0,
        amplitude: 8.0,
        hertz: 0.4,
    },
    Swing {
        angle: "abdomen.y",
        centre: 0.0,
        amplitude: 12.0,
        hertz: 0.35,
    },
    Swing {
        angle: "chest.z",
        centre: 0.0,
        amplitude: 6.0,
        hertz: 0.5,
    },
    Swing {
        angle: "head.x",
        centre: 0.0,
        amplitude: 10.0,
        hertz: 0.45,
    },
    Swing {
        angle: "l_upper_arm.z",
        centre: 35.0,
        amplitude: 25.0,
        hertz: 0.55,
    },
    Swing {
        angle: "l_upper_arm.x",
        centre: -25.0,
        amplitude: 30.0,
        hertz: 0.4,
    },
    Swing {
        angle: "l_forearm.x",
        centre: -55.0,
        amplitude: 35.0,
        hertz: 0.6,
    },
    Swing {
        angle: "r_upper_arm.z",
        centre: -30.0,
        amplitude: 20.0,
        hertz: 0.45,
    },
    Swing {
        angle: "r_upper_arm.x",
        centre: -20.0,
        amplitude: 35.0,
        hertz: 0.5,
    },
    Swing {
        angle: "r_forearm.x",
        centre: -45.0,
        amplitude: 30.0,
        hertz: 0.7,
    },
    Swing {
        angle: "l_hand.x",
        centre: 0.0,
        amplitude: 15.0,
        hertz: 0.6,
    },
    Swing {
        angle: "r_hand.x",
        centre: 0.0,
        amplitude: 15.0,
        hertz: 0.6,
    },
    Swing {
        angle: "l_thigh.x",
        centre: -6.0,
        amplitude: 8.0,
        hertz: 0.4,
    },
    Swing {
        angle: "r_thigh.x",
        centre: -4.0,
        amplitude: 8.0,
        hertz: 0.35,
    },
    Swing {
        angle: "l_shin.x",
        centre: 10.0,
        amplitude: 8.0,
        hertz: 0.4,
    },
    Swing {
        angle: "r_shin.x",
        centre: 8.0,
        amplitude: 8.0,
        hertz: 0.35,
    },
];

impl Scene {
    /// The demo scene: `frames` frames at 25 fps of the shipped human with a shape drawn
    /// from `seed` (every coefficient 4–8 % away from 1, either way), the trinocular rig
    /// and two held-out cameras.
    pub fn demo(frames: usize, seed: u64) -> Result<Scene, SceneError> {
        if frames == 0 {
            return Err(SceneError::Scene("a scene needs at least one frame".into()));
        }
        let model = Model::human().with_up(Axis::Z);
        let layout = model.layout();
        let mut rng = StdRng::seed_from_u64(seed);
        let shape = Shape {
            coefficients: (0..layout.shape_len())
                .map(|_| {
                    let off = rng.random_range(0.04..0.08);
                    if rng.random_bool(0.5) {
                        1.0 + off
                    } else {
                        1.0 - off
                    }
                })
                .collect(),
        };
        let fps = 25.0;
        let phases: Vec<f64> = DEMO_MOTION
            .iter()
            .map(|_| rng.random_range(0.0..std::f64::consts::TAU))
            .collect();
        let rest = model.rest_pose();
        let poses = (0..frames)
            .map(|f| {
                let t = f as f64 / fps;
                let mut pose = rest.clone();
                for (s, phase) in DEMO_MOTION.iter().zip(&phases) {
                    if let Some(i) = layout.index_of(s.angle) {
                        let k = i - crate::pose::TRANSLATION_LEN;
                        let a = s.centre
                            + s.amplitude * (std::f64::consts::TAU * s.hertz * t + phase).sin();
                        pose.angles[k] = a.to_radians();
                    }
                }
                pose.translation += Vector3::new(
                    0.03 * (1.3 * t + phases[0]).sin(),
                    0.02 * (0.9 * t + phases[1]).sin(),
                    0.0,
                );
                pose.clamp_to_limits(layout);
                pose
            })
            .collect::<Vec<_>>();
        // Stand the body on the floor: its lowest skin point at the rest pose on z = 0.
        let mut poses = poses;
        let skin = extract(
            &PosedModel::new(&model, &poses[0], &shape),
            &MeshOptions { voxel: 0.02 },
        );
        let (lo, hi) = crate::render::bounds(&skin);
        for p in &mut poses {
            p.translation.z -= lo.z;
        }
        let middle = 0.5 * (hi.z - lo.z);
        let front = Rotation3::from_matrix_unchecked(Matrix3::new(
            1.0, 0.0, 0.0, //
            0.0, 0.0, -1.0, //
            0.0, 1.0, 0.0,
        ));
        let at = |name: &str, eye: Point3<f64>, r: Rotation3<f64>| {
            let cx = (WIDTH as f64 - 1.0) / 2.0;
            let cy = (HEIGHT as f64 - 1.0) / 2.0;
            Camera::pinhole(FOCAL, cx, cy, r, -(r * eye.coords)).map(|camera| NamedCamera {
                name: name.into(),
                camera,
            })
        };
        let (y, z) = (-2.6, middle + 0.2);
        let cameras = vec![
            at("01", Point3::new(-0.2, y, z), front)?,
            at("02", Point3::new(0.2, y, z), front)?,
            at("03", Point3::new(-0.2, y, z - 0.4), front)?,
        ];
        let target = Point3::new(0.0, 0.0, middle);
        let holdout = vec![
            at(
                "04",
                Point3::new(2.5, -1.6, middle + 0.4),
                look_at_z_up(Point3::new(2.5, -1.6, middle + 0.4), target),
            )?,
            at(
                "05",
                Point3::new(-2.1, 2.0, middle + 0.7),
                look_at_z_up(Point3::new(-2.1, 2.0, middle + 0.7), target),
            )?,
        ];
        Ok(Scene {
            model,
            shape,
            poses,
            fps,
            cameras,
            holdout,
            width: WIDTH,
            height: HEIGHT,
            seed,
        })
    }

    /// The same scene rendered at `width × height` pixels with the same field of view:
    /// every camera keeps its pose, its focal length is scaled by `width / WIDTH`
    /// (horizontally the same view; vertically too when `height / width` is the demo's
    /// 400 / 640) and its principal point is moved to the new image's centre. Errors for
    /// an image under 16 pixels either way.
    pub fn with_image_size(mut self, width: u32, height: u32) -> Result<Scene, SceneError> {
        if width < 16 || height < 16 {
            return Err(SceneError::Scene(format!(
                "{width} × {height} pixels: images need at least 16 pixels either way"
            )));
        }
        let focal = FOCAL * width as f64 / WIDTH as f64;
        let (cx, cy) = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
        for named in self.cameras.iter_mut().chain(&mut self.holdout) {
            let c = &named.camera;
            named.camera = Camera::pinhole(focal, cx, cy, *c.rotation(), *c.translation())?;
        }
        self.width = width;
        self.height = height;
        Ok(self)
    }

    /// Frame names, as written (`000000`, …).
    pub fn frame_names(&self) -> Vec<String> {
        (0..self.poses.len()).map(|k| format!("{k:06}")).collect()
    }

    /// Writes the capture folder `dir`: `intri.yml`, `extri.yml`, `capture.json` (the
    /// frame rate), `images/<cam>/<frame>.png`, `masks/<cam>/<frame>.png`, and the truth
    /// in `gt/`: `gt/truth.json` (the shape and poses, by name) and `gt/holdout/` (a
    /// capture folder of the held-out cameras with their images and masks).
    /// `progress(done)` hears of every frame rendered.
    pub fn write(&self, dir: &Path, progress: &(dyn Fn(usize) + Sync)) -> Result<(), SceneError> {
        let calibration = Calibration::new(self.cameras.clone());
        write_calibration(&dir.join("intri.yml"), &dir.join("extri.yml"), &calibration)?;
        let holdout_dir = dir.join("gt").join("holdout");
        let holdout = Calibration::new(self.holdout.clone());
        write_calibration(
            &holdout_dir.join("intri.yml"),
            &holdout_dir.join("extri.yml"),
            &holdout,
        )?;
        let meta = format!("{{ \"fps\": {} }}\n", self.fps);
        write_atomic(&dir.join("capture.json"), |out| {
            out.write_all(meta.as_bytes())
        })?;
        let truth = self.truth_json();
        write_atomic(&dir.join("gt").join("truth.json"), |out| {
            out.write_all(truth.as_bytes())
        })?;
        let room: Vec<Vec<[f32; 3]>> = self
            .cameras
            .iter()
            .chain(&self.holdout)
            .map(|c| room_colours(&c.camera, self.width, self.height, self.seed))
            .collect();
        let names = self.frame_names();
        let done = std::sync::atomic::AtomicUsize::new(0);
        names.par_iter().zip(&self.poses).enumerate().try_for_each(
            |(f, (name, pose))| -> Result<(), SceneError> {
                let posed = PosedModel::new(&self.model, pose, &self.shape);
                let body = TexturedBody::new(&posed);
                let mut rng =
                    StdRng::seed_from_u64(self.seed.wrapping_mul(7919).wrapping_add(f as u64));
                for (k, cam) in self.cameras.iter().chain(&self.holdout).enumerate() {
                    let root = if k < self.cameras.len() {
                        dir.to_path_buf()
                    } else {
                        holdout_dir.clone()
                    };
                    let (image, mask) =
                        body.render(&cam.camera, self.width, self.height, &room[k], &mut rng);
                    let file = format!("{name}.png");
                    write_png(&root.join("images").join(&cam.name).join(&file), &image)?;
                    write_png(&root.join("masks").join(&cam.name).join(&file), &mask)?;
                }
                progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
                Ok(())
            },
        )
    }

    /// The truth as JSON: `{ "model", "up", "fps", "shape": {name: coefficient},
    /// "frames": [ { "name", "translation_m", "angles_deg", "joints_m": {name: [x, y, z]} } ] }`.
    pub fn truth_json(&self) -> String {
        let frames: Vec<serde_json::Value> = self
            .frame_names()
            .iter()
            .zip(&self.poses)
            .map(|(name, pose)| {
                let joints = crate::io::result::joints_by_name(&self.model, pose, &self.shape);
                serde_json::json!({
                    "name": name,
                    "translation_m": [pose.translation.x, pose.translation.y, pose.translation.z],
                    "angles_deg": crate::io::pose::angles_by_name(&self.model, pose),
                    "joints_m": joints,
                })
            })
            .collect();
        let value = serde_json::json!({
            "model": self.model.name,
            "up": "z",
            "fps": self.fps,
            "shape": crate::io::pose::shape_by_name(&self.model, &self.shape),
            "frames": frames,
        });
        serde_json::to_string_pretty(&value).unwrap_or_default()
    }
}

/// World → camera rotation of a camera at `eye` looking at `target` with the world's
/// +z up in the image (OpenCV: x right, y down, z forward).
fn look_at_z_up(eye: Point3<f64>, target: Point3<f64>) -> Rotation3<f64> {
    let z = (target - eye).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[
        x.transpose(),
        y.transpose(),
        z.transpose(),
    ]))
}

/// The skin of a posed body with, per vertex, its point in its segment's frame (where
/// the texture is fixed) and its segment.
struct TexturedBody {
    mesh: TriMesh,
    local: Vec<Vector3<f64>>,
    /// Linear RGB of each segment's clothing.
    colours: Vec<[f64; 3]>,
}

/// Clothing colours by segment name (linear RGB).
fn segment_colour(name: &str) -> [f64; 3] {
    let part = name.trim_start_matches("l_").trim_start_matches("r_");
    match part {
        "head" | "neck" | "hand" => [0.80, 0.60, 0.48],
        "pelvis" | "thigh" | "shin" => [0.25, 0.30, 0.45],
        "foot" => [0.30, 0.22, 0.18],
        "forearm" => [0.80, 0.60, 0.48],
        _ => [0.75, 0.35, 0.25],
    }
}

impl TexturedBody {
    fn new(posed: &PosedModel) -> TexturedBody {
        let mesh = extract(posed, &MeshOptions { voxel: 0.008 });
        let labels = mesh
            .labels
            .clone()
            .unwrap_or_else(|| vec![0; mesh.vertices.len()]);
        let local = mesh
            .vertices
            .iter()
            .zip(&labels)
            .map(|(v, &s)| {
                let (r, o) = posed.segment_frame(s as usize);
                r.transpose() * (v.coords - o) + Vector3::repeat(17.0 * s as f64)
            })
            .collect();
        let colours = posed
            .model()
            .segments()
            .iter()
            .map(|s| segment_colour(&s.name))
            .collect();
        TexturedBody {
            mesh,
            local,
            colours,
        }
    }

    /// The `width × height` image (body over `room`, the empty room's colours of this
    /// camera) and the body's mask.
    fn render(
        &self,
        camera: &Camera,
        width: u32,
        height: u32,
        room: &[[f32; 3]],
        rng: &mut StdRng,
    ) -> (RgbImage, GrayImage) {
        let (w, h) = (width as usize, height as usize);
        let n = self.mesh.vertices.len();
        let mut pixel = Vec::with_capacity(n);
        let mut depth = Vec::with_capacity(n);
        for v in &self.mesh.vertices {
            let pc = camera.camera_from_world(v);
            depth.push(pc.z);
            pixel.push(if pc.z > 0.05 { camera.project(v) } else { None });
        }
        // Nearest triangle per pixel and its perspective-correct barycentrics: the
        // corners carry 1/z, linear across the screen.
        let mut nearest = vec![f64::NEG_INFINITY; w * h];
        let mut hit: Vec<Option<(usize, [f64; 3])>> = vec![None; w * h];
        let labels = self.mesh.labels.as_deref();
        for (t, tri) in self.mesh.triangles.iter().enumerate() {
            let [Some(a), Some(b), Some(c)] = tri.map(|i| pixel[i as usize]) else {
                continue;
            };
            let inv_z = tri.map(|i| 1.0 / depth[i as usize]);
            let corners = [(a, inv_z[0]), (b, inv_z[1]), (c, inv_z[2])]
                .map(|(p, iz)| Vector3::new(p.x, p.y, iz));
            crate::render::scan_triangle(corners, 0..width, height, 0.0, |px, py, iz, l| {
                let k = py as usize * w + px as usize;
                if iz > nearest[k] {
                    nearest[k] = iz;
                    hit[k] = Some((t, [0, 1, 2].map(|i| l[i] * inv_z[i] / iz)));
                }
            });
        }
        let light = Vector3::new(0.3, -0.6, 0.75).normalize();
        let noise = Normal::new(0.0, PIXEL_NOISE).ok();
        let mut image = RgbImage::new(width, height);
        let mut mask = GrayImage::new(width, height);
        let eye = camera.centre();
        for k in 0..w * h {
            let colour = match hit[k] {
                Some((t, bary)) => {
                    let tri = self.mesh.triangles[t].map(|i| i as usize);
                    let world: Vector3<f64> = tri
                        .iter()
                        .zip(bary)
                        .map(|(&i, b)| self.mesh.vertices[i].coords * b)
                        .sum();
                    if world.z < 0.0 {
                        None // under the floor
                    } else {
                        mask.put_pixel((k % w) as u32, (k / w) as u32, Luma([255]));
                        let local: Vector3<f64> =
                            tri.iter().zip(bary).map(|(&i, b)| self.local[i] * b).sum();
                        let [pa, pb, pc] = tri.map(|i| self.mesh.vertices[i]);
                        let mut normal = (pb - pa).cross(&(pc - pa)).normalize();
                        if normal.dot(&(eye.coords - world)) < 0.0 {
                            normal = -normal;
                        }
                        let label = labels.map_or(0, |l| l[tri[0]]) as usize;
                        let base = self.colours.get(label).copied().unwrap_or([0.6; 3]);
                        let texture = contrast(fbm(&local, BODY_CELL, 1), 2.4);
                        let lambert = 0.35 + 0.65 * normal.dot(&light).max(0.0);
                        Some(base.map(|c| (c * (0.25 + 0.75 * texture) * lambert) as f32))
                    }
                }
                None => None,
            };
            let c = colour.unwrap_or(room[k]);
            let rgb = c.map(|v| {
                (srgb(v as f64) * 255.0 + noise.map_or(0.0, |n| n.sample(rng)))
                    .round()
                    .clamp(0.0, 255.0) as u8
            });
            image.put_pixel((k % w) as u32, (k / w) as u32, Rgb(rgb));
        }
        (image, mask)
    }
}

/// Linear → sRGB.
fn srgb(c: f64) -> f64 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// The empty room seen by `camera` in a `width × height` image (linear RGB per pixel,
/// row-major): the floor z = 0 in 0.5 m tiles of varying brightness with fine noise, and
/// the wall, a cylinder of radius [`WALL_RADIUS`] about the z axis, with coarser noise.
fn room_colours(camera: &Camera, width: u32, height: u32, seed: u64) -> Vec<[f32; 3]> {
    let (w, h) = (width as usize, height as usize);
    let light: Vector3<f64> = Vector3::new(0.3, -0.6, 0.75).normalize();
    (0..w * h)
        .into_par_iter()
        .map(|k| {
            let (o, d) = camera.ray(&Point2::new((k % w) as f64, (k / w) as f64));
            let d = d.into_inner();
            let floor_t = if d.z < -1e-9 {
                -o.z / d.z
            } else {
                f64::INFINITY
            };
            let on_floor = o + d * floor_t;
            if floor_t.is_finite() && on_floor.coords.xy().norm() < WALL_RADIUS {
                let tile =
                    (on_floor.x / 0.5).floor() as i64 * 31 + (on_floor.y / 0.5).floor() as i64;
                let brightness = 0.8 + 0.2 * hash(tile, 7, 3, seed);
                let flat = Vector3::new(on_floor.x, on_floor.y, 0.0);
                let n = contrast(fbm(&flat, 0.03, seed.wrapping_add(11)), 2.0);
                let lambert = 0.35 + 0.65 * light.z.max(0.0);
                [0.70, 0.62, 0.50].map(|c| (c * (0.45 + 0.55 * n) * brightness * lambert) as f32)
            } else {
                // |o_xy + t d_xy| = R, the far root.
                let a = d.x * d.x + d.y * d.y;
                let b = 2.0 * (o.x * d.x + o.y * d.y);
                let c = o.x * o.x + o.y * o.y - WALL_RADIUS * WALL_RADIUS;
                let t = (-b + (b * b - 4.0 * a * c).max(0.0).sqrt()) / (2.0 * a.max(1e-12));
                let p = o + d * t;
                let n = contrast(fbm(&p.coords, ROOM_CELL, seed.wrapping_add(23)), 2.0);
                let normal = -Vector3::new(p.x, p.y, 0.0) / WALL_RADIUS;
                let lambert = 0.35 + 0.65 * normal.dot(&light).max(0.0);
                [0.50, 0.60, 0.74].map(|c| (c * (0.40 + 0.60 * n) * lambert) as f32)
            }
        })
        .collect()
}

/// A hash of a lattice point into [0, 1].
fn hash(x: i64, y: i64, z: i64, salt: u64) -> f64 {
    let mut h = (x as u64).wrapping_mul(73_856_093)
        ^ (y as u64).wrapping_mul(19_349_663)
        ^ (z as u64).wrapping_mul(83_492_791)
        ^ salt.wrapping_mul(2_654_435_761);
    h ^= h >> 33;
    h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
    h ^= h >> 33;
    h = h.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
    h ^= h >> 33;
    (h & 0xff_ffff) as f64 / 0xff_ffff as f64
}

/// Trilinear value noise in [0, 1] with lattice cells of `cell` metres (smooth-stepped).
fn value_noise(p: &Vector3<f64>, cell: f64, salt: u64) -> f64 {
    let q = p / cell;
    let i = q.map(f64::floor);
    let f = (q - i).map(|t| t * t * (3.0 - 2.0 * t));
    let i = i.map(|v| v as i64);
    let mut out = 0.0;
    for dx in 0..2 {
        let wx = if dx == 1 { f.x } else { 1.0 - f.x };
        for dy in 0..2 {
            let wy = if dy == 1 { f.y } else { 1.0 - f.y };
            for dz in 0..2 {
                let wz = if dz == 1 { f.z } else { 1.0 - f.z };
                out += wx * wy * wz * hash(i.x + dx, i.y + dy, i.z + dz, salt);
            }
        }
    }
    out
}

/// Three octaves of value noise, the finest (cell `finest`) weighted most: a fine
/// pattern for correlation stereo.
fn fbm(p: &Vector3<f64>, finest: f64, salt: u64) -> f64 {
    let weights = [1.0, 0.6, 0.35];
    let total: f64 = weights
        .iter()
        .enumerate()
        .map(|(k, w)| {
            w * value_noise(
                p,
                finest * (1 << k) as f64,
                salt.wrapping_add(101 * k as u64),
            )
        })
        .sum();
    total / weights.iter().sum::<f64>()
}

/// Stretches noise values around 0.5 into a high-contrast pattern in [0, 1].
fn contrast(n: f64, gain: f64) -> f64 {
    (0.5 + gain * (n - 0.5)).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rig_sees_the_whole_body_in_every_frame() {
        let scene = Scene::demo(6, 3).unwrap();
        for pose in &scene.poses {
            let posed = PosedModel::new(&scene.model, pose, &scene.shape);
            let skin = extract(&posed, &MeshOptions { voxel: 0.03 });
            for cam in scene.cameras.iter().chain(&scene.holdout) {
                for v in &skin.vertices {
                    let p = cam.camera.project(v).unwrap();
                    assert!(
                        p.x > 2.0
                            && p.y > 2.0
                            && p.x < WIDTH as f64 - 3.0
                            && p.y < HEIGHT as f64 - 3.0,
                        "camera {} sees {v} at {p}",
                        cam.name
                    );
                }
            }
        }
    }

    #[test]
    fn renders_a_textured_body_over_the_room_with_an_exact_mask() {
        let scene = Scene::demo(1, 5).unwrap();
        let posed = PosedModel::new(&scene.model, &scene.poses[0], &scene.shape);
        let body = TexturedBody::new(&posed);
        let cam = &scene.cameras[0].camera;
        let room = room_colours(cam, WIDTH, HEIGHT, 5);
        let (image, mask) = body.render(cam, WIDTH, HEIGHT, &room, &mut StdRng::seed_from_u64(1));
        let silhouette = crate::render::model_silhouettes(&posed, &[(cam, WIDTH, HEIGHT)], 0.008);
        let iou = crate::contour::iou(&mask, &silhouette[0]);
        assert!(iou > 0.97, "mask against the model's silhouette: IoU {iou}");
        // Texture: neighbouring body pixels differ (something for stereo to match).
        let inside: Vec<f64> = mask
            .enumerate_pixels()
            .filter(|(_, _, m)| m[0] > 0)
            .map(|(x, y, _)| image.get_pixel(x, y)[1] as f64)
            .collect();
        let mean = inside.iter().sum::<f64>() / inside.len() as f64;
        let sd =
            (inside.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / inside.len() as f64).sqrt();
        assert!(
            inside.len() > 5000 && sd > 15.0,
            "{} body pixels, grey sd {sd}",
            inside.len()
        );
    }
}
