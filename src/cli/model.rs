//! `softcap model …`: check, mesh, picture and measure a body model file.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Subcommand;
use softcap::field::PosedModel;
use softcap::io::{ply, pose as pose_io, result as result_io};
use softcap::measure::{self, MeasureOptions, Measurements};
use softcap::mesh::{self, MeshOptions};
use softcap::model::Model;
use softcap::pose::{Pose, Shape};
use softcap::render::{self, View};

#[derive(Subcommand)]
pub enum ModelCommand {
    /// Load and validate a model file; print joints, DOFs, metaballs and presets.
    Check {
        /// Model file (TOML), or `human` / `quadruped` for the built-in ones.
        model: PathBuf,
    },
    /// Extract the skin as a PLY mesh (world frame, metres; `segment` vertex property).
    Mesh {
        model: PathBuf,
        /// Output PLY file.
        #[arg(short, long)]
        output: PathBuf,
        /// Pose file (JSON) to pose the body; default the rest pose.
        #[arg(long)]
        pose: Option<PathBuf>,
        /// The world's up axis the pose is expressed in (default: the pose file's own
        /// `up`, else y).
        #[arg(long, value_enum)]
        up: Option<super::fit::Up>,
        /// Grid spacing in metres.
        #[arg(long, default_value_t = 0.005)]
        voxel: f64,
    },
    /// Draw the body from the front and the side into a PNG.
    Picture {
        model: PathBuf,
        /// Output PNG file.
        #[arg(short, long)]
        output: PathBuf,
        /// Pose file (JSON); default the rest pose.
        #[arg(long)]
        pose: Option<PathBuf>,
        /// The world's up axis the pose is expressed in (default: the pose file's own
        /// `up`, else y); the picture is drawn upright either way.
        #[arg(long, value_enum)]
        up: Option<super::fit::Up>,
        /// Picture height in pixels.
        #[arg(long, default_value_t = 800)]
        height: u32,
    },
    /// Measure the body from its skin in the rest pose: segment lengths, circumferences
    /// at the model file's levels (tape measure: around the section's convex hull),
    /// volumes, masses, centres of mass and inertia tensors.
    Measure {
        model: PathBuf,
        /// The shape to measure: the shape coefficients of a result.json or of a pose
        /// file; default the model's own shape.
        #[arg(long)]
        shape: Option<PathBuf>,
        /// Total body mass in kg: the segments' default densities are scaled so that
        /// their masses add up to it.
        #[arg(long, value_name = "KG", allow_negative_numbers = true)]
        mass: Option<f64>,
        /// Also write the measurements as JSON to this file.
        #[arg(long, value_name = "OUT.json")]
        json: Option<PathBuf>,
        /// Edge of the voxels the volumes are integrated on, metres.
        #[arg(long, default_value_t = 0.006)]
        voxel: f64,
    },
}

/// The most memory `model mesh` may take for its grids, bytes.
const MESH_MEMORY_LIMIT: u64 = 2_000_000_000;

/// The tallest picture `model picture` draws, pixels.
const MAX_PICTURE_HEIGHT: u32 = 8192;

pub fn run(cmd: ModelCommand) -> anyhow::Result<()> {
    match cmd {
        ModelCommand::Check { model } => {
            let m = super::load_model(&model)?;
            print!("{}", summary(&m));
            Ok(())
        }
        ModelCommand::Mesh {
            model,
            output,
            pose,
            up,
            voxel,
        } => {
            let m = super::load_model(&model)?.with_up(world_up(up, pose.as_deref())?);
            let (p, s) = pose_or_rest(&m, pose.as_deref())?;
            anyhow::ensure!(
                voxel > 0.0 && voxel.is_finite(),
                "--voxel {voxel}: must be a positive length in metres"
            );
            super::distinct_output(&output, &[&model])?;
            let posed = PosedModel::new(&m, &p, &s);
            let options = MeshOptions { voxel };
            let need = mesh::memory_estimate(&posed, &options);
            if need > MESH_MEMORY_LIMIT {
                // Memory grows as voxel⁻³: the voxel that fits the limit.
                let fits = voxel * (need as f64 / MESH_MEMORY_LIMIT as f64).cbrt();
                anyhow::bail!(
                    "--voxel {voxel}: meshing `{}` on a {:.2} mm grid needs about {:.1} GB, above the {} GB softcap allows; use --voxel {:.4} or more",
                    m.name,
                    voxel * 1e3,
                    need as f64 / 1e9,
                    MESH_MEMORY_LIMIT / 1_000_000_000,
                    (fits * 1e4).ceil() / 1e4
                );
            }
            let mesh = mesh::extract(&posed, &options);
            ply::write_mesh(&output, &mesh)?;
            println!(
                "{}: {} vertices, {} triangles",
                output.display(),
                mesh.vertices.len(),
                mesh.triangles.len()
            );
            Ok(())
        }
        ModelCommand::Picture {
            model,
            output,
            pose,
            up,
            height,
        } => {
            anyhow::ensure!(
                (16..=MAX_PICTURE_HEIGHT).contains(&height),
                "--height {height}: must be 16 to {MAX_PICTURE_HEIGHT} pixels"
            );
            super::distinct_output(&output, &[&model])?;
            let m = super::load_model(&model)?.with_up(world_up(up, pose.as_deref())?);
            let (p, s) = pose_or_rest(&m, pose.as_deref())?;
            write_picture(&m, &p, &s, &output, height)
        }
        ModelCommand::Measure {
            model,
            shape,
            mass,
            json,
            voxel,
        } => {
            if let Some(kg) = mass {
                measure::check_mass(kg).map_err(|e| anyhow::anyhow!("--mass {kg}: {e}"))?;
            }
            anyhow::ensure!(
                voxel.is_finite() && voxel >= measure::MIN_STEP,
                "--voxel {voxel}: must be a positive length of at least {} m",
                measure::MIN_STEP
            );
            if let Some(out) = &json {
                anyhow::ensure!(
                    !out.is_dir(),
                    "--json {}: is a folder; give a file name for the measurements",
                    out.display()
                );
                for input in std::iter::once(&model).chain(shape.as_ref()) {
                    anyhow::ensure!(
                        !super::same_file(out, input),
                        "--json {}: is the input {}; writing there would destroy it, give another file",
                        out.display(),
                        input.display()
                    );
                }
            }
            let m = super::load_model(&model)?;
            let s = match &shape {
                Some(path) => shape_from_file(&m, path)?,
                None => m.neutral_shape(),
            };
            let options = MeasureOptions {
                voxel,
                total_mass_kg: mass,
                ..MeasureOptions::default()
            };
            let measured = measure::measure(&m, &s, &options)?;
            let source = match &shape {
                Some(path) => format!("the shape of {}", path.display()),
                None => "its own shape".to_string(),
            };
            print!("{}", measurements_table(&measured, &source));
            if let Some(out) = &json {
                let text = serde_json::to_string_pretty(&measured)?;
                softcap::io::write_atomic(out, |w| w.write_all(text.as_bytes()))?;
                println!("{}: measurements written", out.display());
            }
            Ok(())
        }
    }
}

/// The shape coefficients of a result.json or a pose file, for `model`.
fn shape_from_file(model: &Model, path: &Path) -> anyhow::Result<Shape> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--shape {}: cannot read it", path.display()))?;
    let json: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
        anyhow::anyhow!(
            "--shape {}: not JSON ({e}); give a softcap result.json or a pose file",
            path.display()
        )
    })?;
    let is_result = json.get("format").and_then(|f| f.as_str()) == Some(result_io::FORMAT);
    let kind = if is_result { "result" } else { "pose file" };
    if let Some(of) = json.get("model").and_then(|m| m.as_str()) {
        anyhow::ensure!(
            of == model.name,
            "--shape {}: a {kind} of model `{of}`, not of `{}`; measure it with its own model (softcap model measure {of} --shape {})",
            path.display(),
            model.name,
            path.display()
        );
    }
    if is_result {
        let file = result_io::parse_result(&text, path)?;
        pose_io::shape_from_names(model, &file.shape)
            .map_err(|e| anyhow::anyhow!("--shape {}: {e}", path.display()))
    } else {
        let up = pose_io::read_pose_up(path)?;
        let (_, shape) = pose_io::read_pose(path, &model.with_up(up))?;
        Ok(shape)
    }
}

/// The measurements as a table for people.
pub fn measurements_table(m: &Measurements, source: &str) -> String {
    let mut s = format!(
        "model `{}` standing in its rest pose, with {source}\n\nsegment lengths (cm)\n",
        m.model
    );
    for seg in &m.segments {
        let how = match &seg.length_to {
            Some(child) => format!("joint to joint ({child})"),
            None => "joint to the end of the skin".to_string(),
        };
        s += &format!("  {:<16} {:>6.1}  {how}\n", seg.name, seg.length_cm);
    }
    if m.circumferences.is_empty() {
        s += "\ncircumferences: the model file has no [[measure]] levels\n";
    } else {
        s += "\ncircumferences (cm; tape = around the section's convex hull, outline = along the section itself;\nbreadth and depth: the section's extent along the segment's x and z)\n";
        s += &format!(
            "  {:<12} {:<24} {:>7} {:>8} {:>8} {:>6}\n",
            "level", "plane", "tape", "outline", "breadth", "depth"
        );
        for c in &m.circumferences {
            let plane = format!("{} at {:.2}", c.segment, c.at);
            s += &format!(
                "  {:<12} {:<24} {:>7.1} {:>8.1} {:>8.1} {:>6.1}\n",
                c.name, plane, c.circumference_cm, c.contour_cm, c.breadth_cm, c.depth_cm
            );
        }
    }
    s += &format!(
        "\nvolumes and masses (voxels of {:.1} mm{})\n",
        m.voxel_m * 1e3,
        if m.body.density_scale != 1.0 {
            format!(
                "; densities scaled by {:.3} to the total mass",
                m.body.density_scale
            )
        } else {
            String::new()
        }
    );
    s += &format!(
        "  {:<16} {:>9} {:>13} {:>8}   {}\n",
        "segment",
        "volume l",
        "density kg/l",
        "mass kg",
        "centre of mass in the segment frame (cm)"
    );
    for seg in &m.segments {
        let [x, y, z] = seg.com_m.map(|v| v * 100.0);
        s += &format!(
            "  {:<16} {:>9.3} {:>13.3} {:>8.3}   ({x:6.1}, {y:6.1}, {z:6.1})\n",
            seg.name, seg.volume_l, seg.density_kg_l, seg.mass_kg
        );
    }
    s += &format!(
        "  {:<16} {:>9.3} {:>13} {:>8.3}\n",
        "body", m.body.volume_l, "", m.body.mass_kg
    );
    s
}

/// The world's up axis: `--up` when given, else the pose file's own `up`, else y.
fn world_up(
    up: Option<super::fit::Up>,
    pose: Option<&std::path::Path>,
) -> anyhow::Result<softcap::skeleton::Axis> {
    if let Some(u) = up {
        return Ok(u.into());
    }
    match pose {
        Some(p) => Ok(pose_io::read_pose_up(p)?),
        None => Ok(softcap::skeleton::Axis::Y),
    }
}

/// The pose in `path`, or the model's rest pose.
pub fn pose_or_rest(
    model: &Model,
    path: Option<&std::path::Path>,
) -> anyhow::Result<(Pose, Shape)> {
    Ok(match path {
        Some(p) => pose_io::read_pose(p, model)?,
        None => (model.rest_pose(), model.neutral_shape()),
    })
}

/// Front and side picture of a posed model.
pub fn write_picture(
    model: &Model,
    pose: &Pose,
    shape: &Shape,
    output: &std::path::Path,
    height: u32,
) -> anyhow::Result<()> {
    let posed = PosedModel::new(model, pose, shape);
    let mut mesh = mesh::extract(&posed, &MeshOptions::default());
    // The views are y-up: a z-up world is turned upright first.
    let upright = softcap::io::motion::y_up_from_world(model.up());
    for v in &mut mesh.vertices {
        *v = upright * *v;
    }
    let img = render::picture(
        &mesh,
        &[View::front(), View::left_side()],
        height.clamp(64, 8192),
    );
    softcap::io::write_png(output, &img)
        .with_context(|| format!("writing {}", output.display()))?;
    println!(
        "{}: {}x{} picture",
        output.display(),
        img.width(),
        img.height()
    );
    Ok(())
}

/// A human-readable summary of a model.
pub fn summary(m: &Model) -> String {
    let layout = m.layout();
    let mut s = format!(
        "model `{}`: {} joints/segments, {} metaballs, {} angles + 3 root translations, {} shape coefficients ({} groups)\n",
        m.name,
        m.segments().len(),
        m.primitives().len(),
        layout.n_angles(),
        layout.shape_len(),
        m.shape_groups().len()
    );
    for (j, joint) in m.skeleton().joints().iter().enumerate() {
        let seg = &m.segments()[j];
        let dofs: Vec<String> = joint
            .dofs
            .iter()
            .map(|d| {
                if d.lower.is_finite() {
                    format!(
                        "{}[{:.0},{:.0}]",
                        d.axis.letter(),
                        d.lower.to_degrees(),
                        d.upper.to_degrees()
                    )
                } else {
                    d.axis.letter().to_string()
                }
            })
            .collect();
        s += &format!(
            "  {:<14} parent {:<14} dofs {:<34} metaballs {:>3}  shape {}\n",
            joint.name,
            joint
                .parent
                .map_or("-", |p| m.skeleton().joints()[p].name.as_str()),
            dofs.join(" "),
            seg.primitives.len(),
            m.shape_groups()[seg.shape_group]
        );
    }
    for name in m.preset_names() {
        s += &format!(
            "  preset `{name}`: {} free parameters\n",
            m.preset(name).map_or(0, |p| p.len())
        );
    }
    for level in m.measure_levels() {
        let name = |s: usize| m.segments()[s].name.as_str();
        s += &format!(
            "  measure `{}`: across {} at {:.2}, cutting {}\n",
            level.name,
            name(level.segment),
            level.at,
            level
                .with
                .iter()
                .map(|&s| name(s))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    s
}
