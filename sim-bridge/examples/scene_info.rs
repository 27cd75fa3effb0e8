//! Prints what the loader and free-space map make of a scene: `cargo run -p vantage-sim-bridge --example scene_info -- <scene>`.
use vantage_sim_bridge::sim::{navmesh::FreeSpace, SceneSource};

fn main() {
    let source: SceneSource = std::env::args().nth(1).expect("scene").parse().unwrap();
    let scene = source.load().unwrap();
    let b = scene.bounds();
    let free = FreeSpace::build(&scene, 0.1);
    if std::env::var("DUMP").is_ok() {
        dump(&scene);
    }
    println!(
        "{source}: {} triangles, {} materials, {} textures, bounds {:?}..{:?}, floor_y {:.3}, free {:.2} m2",
        scene.triangle_count(),
        scene.materials.len(),
        scene.textures.len(),
        b.min,
        b.max,
        scene.floor_y,
        free.free_area_m2()
    );
}

#[allow(dead_code)]
fn dump(scene: &vantage_sim_bridge::sim::scene::Scene) {
    for t in 0..scene.triangle_count() {
        let tri = scene.triangle(t);
        let n = (tri[1] - tri[0]).cross(tri[2] - tri[0]).normalize_or_zero();
        println!(
            "{t}: n={n:.2} y={:.2}/{:.2}/{:.2} x={:.1}/{:.1}/{:.1}",
            tri[0].y, tri[1].y, tri[2].y, tri[0].x, tri[1].x, tri[2].x
        );
    }
}
