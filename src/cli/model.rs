//! `softcap model …`: check, mesh and picture a body model file.

use std::path::PathBuf;

use anyhow::Context;
use clap::Subcommand;
use softcap::field::PosedModel;
use softcap::io::{ply, pose as pose_io};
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
    }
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
    s
}
