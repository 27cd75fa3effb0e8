//! Renders one view of a scene to PNG: `cargo run -p vantage-sim-bridge --example render_png -- <scene> <out.png> [seed]`.
use vantage_sim_bridge::sim::{SceneSource, SimConfig, Simulator};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let source: SceneSource = args[1].parse().unwrap();
    let seed = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(0);
    let sim = Simulator::new(&source, SimConfig::default(), seed).unwrap();
    let obs = sim.observe().unwrap();
    println!(
        "{} adapter={} free={:.1}m2 floor_y={} pose={:?}",
        source,
        sim.adapter(),
        sim.free.free_area_m2(),
        sim.free.floor_y,
        obs.world_from_camera
    );
    image::save_buffer(&args[2], &obs.rgb, 256, 256, image::ExtendedColorType::Rgb8).unwrap();
}
