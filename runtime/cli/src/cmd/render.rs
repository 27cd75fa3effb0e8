//! `vantage render`: one view of a scene to PNG (ground truth at any pose).

use anyhow::{bail, Context, Result};
use std::path::PathBuf;
use vantage_sim_bridge::sim::{agent::camera_pose, SceneSource, SimConfig, Simulator};

/// Render one view of a scene to PNG (ground truth at any pose).
#[derive(clap::Args)]
pub struct RenderArgs {
    #[arg(long, default_value = "procedural:0")]
    pub scene: String,
    /// Camera position and heading, "x,y,z,yaw_deg" (world metres, y up; yaw 0 looks
    /// along −z, positive turns left). Default: the seeded start pose.
    #[arg(long)]
    pub pose: Option<String>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value_t = 256)]
    pub width: u32,
    #[arg(long, default_value_t = 256)]
    pub height: u32,
    /// Output PNG.
    #[arg(short, long, default_value = "render.png")]
    pub output: PathBuf,
}

pub fn run(args: RenderArgs) -> Result<()> {
    let source: SceneSource = args.scene.parse()?;
    let (width, height) = (args.width, args.height);
    let config = SimConfig::sized(width, height);
    let sim = Simulator::new(&source, config, args.seed)?;
    let pose = match &args.pose {
        Some(p) => parse_pose(p)?,
        None => sim.pose(),
    };
    let obs = sim.render_at(&pose)?;
    vantage_runtime::files::write_png_rgb(&args.output, &obs.rgb, width, height)?;
    println!(
        "{}: {source} at {:?} ({})",
        args.output.display(),
        pose.translation_m,
        sim.adapter()
    );
    Ok(())
}

fn parse_pose(s: &str) -> Result<vantage_sim_bridge::wire::Pose> {
    let v: Vec<f32> = s
        .split(',')
        .map(|x| x.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("pose {s:?}: expected four numbers \"x,y,z,yaw_deg\""))?;
    if v.len() != 4 || v.iter().any(|x| !x.is_finite()) {
        bail!("pose {s:?}: expected four finite numbers \"x,y,z,yaw_deg\"");
    }
    Ok(camera_pose(
        glam::Vec3::new(v[0], v[1], v[2]),
        v[3].to_radians(),
    ))
}
