//! The embedded simulator: scenes load and render, lock-step is deterministic, collisions
//! slide and flag, held-out poses are free and seeded, bad glTF is an error.

use std::path::PathBuf;
use vantage_sim_bridge::sim::{
    gltf_load, mark_visible, navmesh::FreeSpace, procedural, sample_surface, SceneSource,
    SimConfig, Simulator, ViewLimits,
};
use vantage_sim_bridge::wire::Primitive;

fn shared(file: &str) -> PathBuf {
    vantage_sim_bridge::assets::find(format!("scenes/{file}")).unwrap()
}

use vantage_testkit::gpu;

fn small() -> SimConfig {
    SimConfig::sized(64, 64)
}

fn std_dev(rgb: &[u8]) -> f64 {
    let mean = rgb.iter().map(|&v| v as f64).sum::<f64>() / rgb.len() as f64;
    (rgb.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / rgb.len() as f64).sqrt()
}

const ROOMS: [&str; 3] = [
    "godot-living-room.glb",
    "godot-room.glb",
    "habitat-simple-room.glb",
];
const OBJECTS: [&str; 2] = ["habitat-chair.glb", "habitat-fridge-body.glb"];

#[test]
fn every_shared_scene_loads() {
    for f in ROOMS.iter().chain(OBJECTS.iter()) {
        let scene = gltf_load::load_file(&shared(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(scene.triangle_count() > 10, "{f}");
        assert!(!scene.materials.is_empty(), "{f}");
    }
    // the objects carry their embedded textures
    for f in OBJECTS {
        assert_eq!(
            gltf_load::load_file(&shared(f)).unwrap().textures.len(),
            1,
            "{f}"
        );
    }
}

#[test]
fn every_shared_room_renders_with_detail_and_depth() {
    for f in ROOMS {
        let sim = Simulator::with_gpu(gpu(), &SceneSource::File(shared(f)), small(), 3).unwrap();
        assert!(
            sim.free.free_area_m2() > 4.0,
            "{f}: free area {}",
            sim.free.free_area_m2()
        );
        let obs = sim.observe().unwrap();
        assert!(std_dev(&obs.rgb) > 10.0, "{f}: image nearly flat");
        let hit = obs.depth_m.iter().filter(|&&d| d > 0.0).count();
        // the Habitat room is an open slab: only the floor half of the view hits geometry
        assert!(
            hit > obs.depth_m.len() / 3,
            "{f}: only {hit} pixels hit geometry"
        );
    }
}

#[test]
fn objects_render_with_their_texture() {
    // place the camera 1.5 m in front of the object, looking at it
    for f in OBJECTS {
        let mut scene = gltf_load::load_file(&shared(f)).unwrap();
        let b = scene.bounds();
        let centre = (b.min + b.max) / 2.0;
        // give it a floor so the simulator accepts it as a scene
        let m = scene.add_material(scene.materials[0].clone());
        scene.add_box(
            glam::Vec3::new(-3.0, b.min.y - 0.1, -3.0) + centre * glam::Vec3::new(1.0, 0.0, 1.0),
            glam::Vec3::new(3.0, b.min.y, 3.0) + centre * glam::Vec3::new(1.0, 0.0, 1.0),
            m,
        );
        let renderer =
            vantage_sim_bridge::sim::render::Renderer::new(gpu(), &scene, 64, 64, 0).unwrap();
        let distance = 1.5 + b.size().max_element();
        let pose = vantage_sim_bridge::sim::agent::camera_pose(
            centre + glam::Vec3::new(0.0, 0.0, distance),
            0.0,
        );
        let k = small().intrinsics();
        let (mut rgb, mut depth) = (vec![0u8; 64 * 64 * 3], vec![0f32; 64 * 64]);
        renderer.render(&pose, &k, &mut rgb, &mut depth).unwrap();
        let on_object = depth
            .iter()
            .filter(|&&d| d > 0.0 && d < distance + b.size().max_element() / 2.0)
            .count();
        assert!(
            on_object > 100,
            "{f}: object covers only {on_object} pixels"
        );
        assert!(std_dev(&rgb) > 5.0, "{f}");
    }
}

#[test]
fn lock_step_is_deterministic_bit_for_bit() {
    let actions = [
        Primitive::MoveForward,
        Primitive::TurnLeft,
        Primitive::MoveForward,
        Primitive::TurnRight,
        Primitive::MoveForward,
    ];
    let run = || {
        let mut sim = Simulator::with_gpu(gpu(), &SceneSource::Procedural(7), small(), 11).unwrap();
        let mut frames = vec![sim.observe().unwrap()];
        for a in actions {
            sim.step(a);
            frames.push(sim.observe().unwrap());
        }
        frames
    };
    let (a, b) = (run(), run());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.world_from_camera, y.world_from_camera);
        assert!(x.rgb == y.rgb, "colour differs between identical runs");
        assert!(x
            .depth_m
            .iter()
            .map(|d| d.to_bits())
            .eq(y.depth_m.iter().map(|d| d.to_bits())));
    }
    // and the frames do change along the walk
    assert!(a[0].rgb != a[1].rgb);
}

#[test]
fn walking_into_a_wall_slides_stays_free_and_sets_collided() {
    for seed in [0u64, 1, 2] {
        let mut sim =
            Simulator::with_gpu(gpu(), &SceneSource::Procedural(seed), small(), seed).unwrap();
        let mut collided = 0;
        for _ in 0..20 {
            let m = sim.step(Primitive::MoveForward);
            let p = sim.agent.position_xz;
            assert!(sim.free.is_free(p.x, p.y), "left free space at {p}");
            collided += m.collided as usize;
        }
        // 20 × 0.25 m = 5 m in a straight line reaches a wall in rooms ≤ 5.5 m wide ... unless the
        // heading runs along a long row of rooms; turn to face the shorter axis and walk again
        if collided == 0 {
            sim.agent.yaw_rad = 0.0; // −z: rooms are at most 5 m deep
            for _ in 0..20 {
                collided += sim.step(Primitive::MoveForward).collided as usize;
            }
        }
        assert!(collided > 0, "procedural:{seed}: never collided");
    }
}

#[test]
fn sliding_keeps_the_tangential_motion() {
    let scene = procedural::generate(0).unwrap().0;
    let free = FreeSpace::build(&scene, 0.1);
    // from the middle of the first room, aim at the front wall (z = 0) at 30° off its normal
    let (_, layout) = procedural::generate(0).unwrap();
    let c = layout.rooms[0].centre();
    let start = glam::Vec2::new(c.x, 0.3);
    assert!(free.is_free(start.x, start.y));
    let dir = glam::Vec2::new(0.5, -0.866);
    let (end, collided) = free.slide(start, start + dir * 0.5);
    assert!(collided);
    assert!(
        end.x - start.x > 0.2,
        "slid only {} m along the wall",
        end.x - start.x
    );
}

#[test]
fn held_out_poses_are_free_seeded_and_away_from_start() {
    let sim = Simulator::with_gpu(gpu(), &SceneSource::Procedural(4), small(), 0).unwrap();
    let start = sim.agent.position_xz;
    let a = sim.held_out_poses(16, 99, start, 1.0);
    let b = sim.held_out_poses(16, 99, start, 1.0);
    let c = sim.held_out_poses(16, 100, start, 1.0);
    assert_eq!(a, b);
    assert_ne!(a, c);
    for p in &a {
        let t = p.translation();
        assert!(sim.free.is_free(t.x, t.z));
        assert!((t.y - (sim.free.floor_y + 1.5)).abs() < 1e-5);
        assert!(glam::Vec2::new(t.x, t.z).distance(start) >= 1.0);
        assert!(p.validate().is_ok());
    }
}

#[test]
fn navigable_poses_are_free_seeded_and_leave_the_agent_alone() {
    let sim = Simulator::with_gpu(gpu(), &SceneSource::Procedural(4), small(), 0).unwrap();
    let before = sim.pose();
    let poses: Vec<_> = (0..16).map(|s| sim.navigable_pose(s)).collect();
    assert_eq!(poses[3], sim.navigable_pose(3));
    for p in &poses {
        let t = p.translation();
        assert!(sim.free.is_free(t.x, t.z));
        assert!((t.y - (sim.free.floor_y + 1.5)).abs() < 1e-5);
        assert!(p.validate().is_ok());
    }
    let distinct = (1..16).filter(|&i| poses[i] != poses[0]).count();
    assert_eq!(distinct, 15);
    assert_eq!(sim.pose(), before);
}

#[test]
fn procedural_scenes_meet_the_spec_for_seeds_0_to_31() {
    for seed in 0..32u64 {
        let (scene, layout) = procedural::generate(seed).unwrap();
        let area: f32 = layout.rooms.iter().map(|r| r.area()).sum();
        assert!((15.0..=80.0).contains(&area), "seed {seed}: area {area}");
        assert!((1..=4).contains(&layout.rooms.len()));
        assert_eq!(layout.doors.len(), layout.rooms.len() - 1);
        assert!(
            layout.furniture.len() >= 3,
            "seed {seed}: {:?}",
            layout.furniture
        );
        let free = FreeSpace::build(&scene, 0.1);
        assert!(free.is_connected());
        for r in &layout.rooms {
            let inside = (0..free.free.len())
                .filter(|&i| free.free[i])
                .map(|i| free.cell_centre(i / free.cols, i % free.cols))
                .any(|p| p.x > r.x0 + 0.2 && p.x < r.x1 - 0.2 && p.y > 0.2 && p.y < r.depth - 0.2);
            assert!(inside, "seed {seed}: a room is not reachable");
        }
        let again = procedural::generate(seed).unwrap().0;
        assert_eq!(
            again.positions, scene.positions,
            "seed {seed} not deterministic"
        );
    }
    // the scanned objects are placed (they are required assets)
    let names: Vec<String> = (0..32)
        .flat_map(|s| procedural::generate(s).unwrap().1.furniture)
        .collect();
    assert!(names.iter().any(|n| n == "chair") && names.iter().any(|n| n == "fridge"));
}

#[test]
fn coverage_grows_as_the_agent_turns() {
    let mut sim = Simulator::with_gpu(gpu(), &SceneSource::Procedural(2), small(), 5).unwrap();
    let points = sample_surface(&sim.scene, 4000, 1);
    let mut seen = vec![false; points.len()];
    let k = sim.config.intrinsics();
    let mut fractions = Vec::new();
    for _ in 0..12 {
        let obs = sim.observe().unwrap();
        mark_visible(
            &points,
            &mut seen,
            &obs.world_from_camera,
            &k,
            64,
            64,
            &obs.depth_m,
            &ViewLimits::ANY,
        );
        fractions.push(seen.iter().filter(|&&s| s).count() as f32 / points.len() as f32);
        for _ in 0..3 {
            sim.step(Primitive::TurnLeft);
        }
    }
    assert!(fractions[0] > 0.0);
    assert!(fractions[11] > fractions[0] * 2.0, "{fractions:?}");
    assert!(fractions[11] < 1.0);
    // view limits count fewer: nothing beyond 1.5 m, nothing seen more than 60° off square
    let obs = sim.observe().unwrap();
    let seen_within = |limits: &ViewLimits| {
        let mut seen = vec![false; points.len()];
        let (pose, depth) = (&obs.world_from_camera, &obs.depth_m);
        mark_visible(&points, &mut seen, pose, &k, 64, 64, depth, limits);
        seen
    };
    let count = |limits: &ViewLimits| seen_within(limits).iter().filter(|&&s| s).count();
    let any = count(&ViewLimits::ANY);
    let near = count(&ViewLimits {
        max_distance_m: 1.5,
        max_angle_deg: 90.0,
    });
    let square = count(&ViewLimits {
        max_distance_m: f32::INFINITY,
        max_angle_deg: 60.0,
    });
    assert!(
        any > 0 && near < any && square < any,
        "{any} {near} {square}"
    );
    let centre = obs.world_from_camera.translation();
    let seen = seen_within(&ViewLimits {
        max_distance_m: 1.5,
        max_angle_deg: 60.0,
    });
    for (p, _) in points.iter().zip(&seen).filter(|(_, &s)| s) {
        let ray = p.position - centre;
        assert!(ray.length() <= 1.5);
        assert!(ray.normalize().dot(p.normal).abs() >= 60f32.to_radians().cos() - 1e-5);
    }
}

#[test]
fn malformed_gltf_is_an_error_not_a_crash() {
    let good = std::fs::read(shared("habitat-simple-room.glb")).unwrap();
    // truncated
    for len in [0, 11, 20, good.len() / 2, good.len() - 1] {
        assert!(
            gltf_load::load_slice(&good[..len], "truncated", None).is_err(),
            "len {len}"
        );
    }
    // wrong magic
    let mut bad = good.clone();
    bad[0..4].copy_from_slice(b"glTX");
    assert!(gltf_load::load_slice(&bad, "magic", None).is_err());
    // missing file
    let e = gltf_load::load_file(std::path::Path::new("/nonexistent/scene.glb")).unwrap_err();
    assert!(e.to_string().contains("/nonexistent/scene.glb"));
    // out-of-range index: a hand-made glTF with one triangle indexing vertex 7 of 3
    let positions: [f32; 9] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    let indices: [u16; 3] = [0, 1, 7];
    let mut bin: Vec<u8> = bytemuck_bytes(&positions);
    bin.extend(indices.iter().flat_map(|i| i.to_le_bytes()));
    bin.extend([0, 0]);
    let json = format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
        "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1}}]}}],
        "buffers":[{{"byteLength":{len}}}],
        "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":6}}],
        "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,0,1]}},
                     {{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}}]}}"#,
        len = bin.len()
    );
    let glb = vantage_testkit::glb(json.as_bytes(), &bin);
    let e = gltf_load::load_slice(&glb, "bad-index", None).unwrap_err();
    assert!(e.to_string().contains("index 7 is out of range"), "{e}");
    // the same file with a valid index loads
    let mut fixed_bin = bin.clone();
    fixed_bin[40..42].copy_from_slice(&2u16.to_le_bytes());
    assert!(gltf_load::load_slice(
        &vantage_testkit::glb(json.as_bytes(), &fixed_bin),
        "ok",
        None
    )
    .is_ok());
    // an accessor running past its buffer view
    let json_long = json.replace(r#""count":3,"type":"VEC3""#, r#""count":30,"type":"VEC3""#);
    assert!(gltf_load::load_slice(
        &vantage_testkit::glb(json_long.as_bytes(), &fixed_bin),
        "long",
        None
    )
    .is_err());
    // an accessor whose count overflows the byte arithmetic (tests/tests/fuzz.rs)
    let json_huge = json.replace(
        r#""count":3,"type":"VEC3""#,
        r#""count":18446744073709551615,"type":"VEC3""#,
    );
    assert!(gltf_load::load_slice(
        &vantage_testkit::glb(json_huge.as_bytes(), &fixed_bin),
        "huge",
        None
    )
    .is_err());
    // shared children: 40 nodes each with the next one twice would instance the mesh 2⁴⁰
    // times; a node reached twice is refused (so is a cycle)
    let nodes: Vec<String> = (0..40)
        .map(|i| format!(r#"{{"mesh":0,"children":[{},{}]}}"#, i + 1, i + 1))
        .chain([r#"{"mesh":0}"#.to_string()])
        .collect();
    let json_dag = json.replace(
        r#""nodes":[{"mesh":0}]"#,
        &format!(r#""nodes":[{}]"#, nodes.join(",")),
    );
    assert_ne!(json_dag, json);
    let e = gltf_load::load_slice(
        &vantage_testkit::glb(json_dag.as_bytes(), &fixed_bin),
        "dag",
        None,
    )
    .unwrap_err();
    assert!(e.to_string().contains("reached twice"), "{e}");
    let json_cycle = json.replace(
        r#""nodes":[{"mesh":0}]"#,
        r#""nodes":[{"mesh":0,"children":[1]},{"children":[0]}]"#,
    );
    assert!(gltf_load::load_slice(
        &vantage_testkit::glb(json_cycle.as_bytes(), &fixed_bin),
        "cycle",
        None
    )
    .is_err());
    // found by the fuzz run (each a panic inside gltf 1.4's reader or validation before):
    // a POSITION naming an accessor that does not exist, …
    let load = |json: &str, what: &str| {
        gltf_load::load_slice(
            &vantage_testkit::glb(json.as_bytes(), &fixed_bin),
            what,
            None,
        )
    };
    let e = load(
        &json.replace(r#""POSITION":0"#, r#""POSITION":5"#),
        "no-accessor",
    )
    .unwrap_err();
    assert!(
        e.to_string().contains("POSITION names accessor 5 of 2"),
        "{e}"
    );
    // … a byteStride smaller than an element (overlapping elements), …
    let e = load(
        &json.replace(r#""byteLength":36}"#, r#""byteLength":36,"byteStride":4}"#),
        "stride",
    )
    .unwrap_err();
    assert!(e.to_string().contains("smaller than one element"), "{e}");
    // … positions that are not VEC3 of FLOAT, …
    let e = load(
        &json.replace(r#""count":3,"type":"VEC3""#, r#""count":3,"type":"VEC2""#),
        "vec2",
    )
    .unwrap_err();
    assert!(e.to_string().contains("POSITION as Vec2"), "{e}");
    // … and accessors of no elements (the reader computed `count - 1`): nothing to draw
    let e = load(
        &json.replace(
            r#""count":3,"type":"SCALAR""#,
            r#""count":0,"type":"SCALAR""#,
        ),
        "empty",
    )
    .unwrap_err();
    assert!(e.to_string().contains("no triangles"), "{e}");
    // an unknown scene spec
    assert!("procedural:x".parse::<SceneSource>().is_err());
}

fn bytemuck_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|f| f.to_le_bytes()).collect()
}

/// Supersampling renders at s× the size and box-filters: the 32² view with `supersample: 2`
/// is exactly the 2×2 average of the 64² view at the same pose (colour rounded, depth over
/// valid samples), and close to the plain 32² view, whose surface detail is filtered.
#[test]
fn supersampled_frames_are_the_box_filtered_large_render() {
    let source = SceneSource::Procedural(7);
    let large = Simulator::with_gpu(gpu(), &source, small(), 3).unwrap();
    let ss = Simulator::with_gpu(
        gpu(),
        &source,
        SimConfig {
            width: 32,
            height: 32,
            supersample: 2,
            ..SimConfig::default()
        },
        3,
    )
    .unwrap();
    let plain = Simulator::with_gpu(gpu(), &source, SimConfig::sized(32, 32), 3).unwrap();
    let pose = large.pose();
    assert_eq!(pose, ss.pose(), "same seed, same start");
    let (big, small_ss, small_plain) = (
        large.render_at(&pose).unwrap(),
        ss.render_at(&pose).unwrap(),
        plain.render_at(&pose).unwrap(),
    );
    for y in 0..32usize {
        for x in 0..32usize {
            let taps =
                [(0, 0), (1, 0), (0, 1), (1, 1)].map(|(dx, dy)| (2 * y + dy) * 64 + 2 * x + dx);
            for c in 0..3 {
                let sum: u32 = taps.iter().map(|&i| big.rgb[3 * i + c] as u32).sum();
                assert_eq!(
                    small_ss.rgb[3 * (y * 32 + x) + c] as u32,
                    (sum + 2) / 4,
                    "({x}, {y})"
                );
            }
            let valid: Vec<f32> = taps
                .iter()
                .map(|&i| big.depth_m[i])
                .filter(|d| *d > 0.0)
                .collect();
            let want = if valid.is_empty() {
                0.0
            } else {
                valid.iter().sum::<f32>() / valid.len() as f32
            };
            assert!((small_ss.depth_m[y * 32 + x] - want).abs() < 1e-5);
        }
    }
    // the plain 32² view filters its surface detail over the pixel footprint, so it is close
    // to the box-filtered large render (what a camera integrating over its pixels sees)
    let mse = small_plain
        .rgb
        .iter()
        .zip(&small_ss.rgb)
        .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
        .sum::<f64>()
        / small_plain.rgb.len() as f64;
    let psnr = 10.0 * (255.0f64 * 255.0 / mse).log10();
    // measured: 20.54 dB; 17.27 dB with the detail point-sampled (before the filter)
    println!("plain 32² vs 2× supersampled: {psnr:.2} dB");
    assert!(psnr > 19.0, "plain 32² vs 2× supersampled: {psnr:.2} dB");
}
