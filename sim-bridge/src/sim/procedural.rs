//! Seeded procedural indoor scenes: 1–4 rooms in a row, a doorway in each shared wall,
//! furniture (boxes, and the scanned chair and fridge of `assets/scenes/`), floor area
//! 15–80 m², free space connected. The chair and fridge are required: without them
//! `procedural:N` would be a different scene, so a missing file is an error.
//!
//! Surfaces carry no image textures; the renderer gives each material seeded procedural
//! detail (value-noise fbm over world position, five octaves from 1.5 to 24 cycles per metre, amplitude falling by 0.85 per octave,
//! through a smoothstep(0.35, 0.65) to 0.25–1.75 × the base colour), with tile grout lines on floors and
//! brick-like courses on some walls. Textured surfaces (the scanned chair and fridge) get the
//! same detail at lower contrast (0.6–1.4 ×), since their textures are low-resolution.
//! See `render.wgsl`.

use super::gltf_load;
use super::navmesh::FreeSpace;
use super::scene::{Detail, Material, Scene};
use crate::assets::{self, AssetError};
use glam::{Mat4, Quat, Vec2, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const WALL_T: f32 = 0.1;
const DOOR_W: f32 = 0.9;
const DOOR_H: f32 = 2.1;

/// A room on the floor plane: x in [x0, x1], z in [0, depth].
#[derive(Debug, Clone, Copy)]
pub struct Room {
    pub x0: f32,
    pub x1: f32,
    pub depth: f32,
}

impl Room {
    pub fn area(&self) -> f32 {
        (self.x1 - self.x0) * self.depth
    }
    pub fn centre(&self) -> Vec2 {
        Vec2::new((self.x0 + self.x1) / 2.0, self.depth / 2.0)
    }
}

/// What the generator made, beside the scene itself.
#[derive(Debug, Clone)]
pub struct Layout {
    pub rooms: Vec<Room>,
    /// Doorway centres on the floor plane.
    pub doors: Vec<Vec2>,
    pub furniture: Vec<String>,
}

struct Objects {
    chair: Scene,
    fridge: Scene,
}

/// The scanned objects, read from the assets once per process.
fn objects() -> Result<&'static Objects, ProceduralError> {
    static OBJECTS: std::sync::OnceLock<Result<Objects, ProceduralError>> =
        std::sync::OnceLock::new();
    OBJECTS
        .get_or_init(load_objects)
        .as_ref()
        .map_err(Clone::clone)
}

/// Why a procedural scene could not be built.
#[derive(Debug, Clone, thiserror::Error)]
pub enum ProceduralError {
    #[error("procedural scenes need their furniture: {0}")]
    Asset(#[from] AssetError),
    #[error("procedural scenes: {file} is not usable: {error}")]
    Load {
        file: std::path::PathBuf,
        error: String,
    },
}

fn load_objects() -> Result<Objects, ProceduralError> {
    let load = |file: &str| -> Result<Scene, ProceduralError> {
        let path = assets::find(format!("scenes/{file}"))?;
        gltf_load::load_file(&path)
            .map(upright)
            .map_err(|e| ProceduralError::Load {
                file: path,
                error: e.to_string(),
            })
    };
    Ok(Objects {
        chair: load("habitat-chair.glb")?,
        fridge: load("habitat-fridge-body.glb")?,
    })
}

/// Objects exported z-up (the fridge comes from a URDF) stand on their tallest axis.
fn upright(mut object: Scene) -> Scene {
    let size = object.bounds().size();
    if size.z > 1.5 * size.y {
        let m = Mat4::from_rotation_x(-std::f32::consts::FRAC_PI_2);
        for p in &mut object.positions {
            *p = m.transform_point3(*p);
        }
    }
    object
}

fn colour<R: Rng>(rng: &mut R, lo: f32, hi: f32) -> [f32; 4] {
    [
        rng.random_range(lo..hi),
        rng.random_range(lo..hi),
        rng.random_range(lo..hi),
        1.0,
    ]
}

/// Adds a furniture piece to the scene at a floor position.
type Placer = Box<dyn Fn(&mut Scene, Vec2)>;

/// Generates scene `seed`. Deterministic: the same seed gives the same scene.
pub fn generate(seed: u64) -> Result<(Scene, Layout), ProceduralError> {
    let objects = objects()?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0076_616e_7461_6765);
    for _attempt in 0..64 {
        if let Some(out) = try_generate(seed, &mut rng, objects) {
            return Ok(out);
        }
    }
    // unreachable in practice (tested for seeds 0..32); fall back to a bare room
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let rooms = vec![Room {
        x0: 0.0,
        x1: 4.0,
        depth: 4.0,
    }];
    let mut scene = Scene {
        name: format!("procedural:{seed}"),
        ..Default::default()
    };
    build_shell(&mut scene, &rooms, &[], &mut rng);
    Ok((
        scene,
        Layout {
            rooms,
            doors: vec![],
            furniture: vec![],
        },
    ))
}

fn try_generate(seed: u64, rng: &mut ChaCha8Rng, objects: &Objects) -> Option<(Scene, Layout)> {
    let n_rooms = rng.random_range(1..=4usize);
    let mut rooms = Vec::new();
    let mut x = 0.0;
    for _ in 0..n_rooms {
        let w = rng.random_range(3.0..5.5f32);
        let d = rng.random_range(3.0..5.0f32);
        rooms.push(Room {
            x0: x,
            x1: x + w,
            depth: d,
        });
        x += w;
    }
    let area: f32 = rooms.iter().map(Room::area).sum();
    if !(15.0..=80.0).contains(&area) {
        return None;
    }
    // doorways in each shared wall, within the z range both rooms have
    let mut doors = Vec::new();
    for k in 1..rooms.len() {
        let overlap = rooms[k - 1].depth.min(rooms[k].depth);
        let z = rng.random_range(0.3 + DOOR_W / 2.0..overlap - 0.3 - DOOR_W / 2.0);
        doors.push(Vec2::new(rooms[k].x0, z));
    }
    let mut scene = Scene {
        name: format!("procedural:{seed}"),
        ..Default::default()
    };
    build_shell(&mut scene, &rooms, &doors, rng);

    // furniture: at least three items, some of them the shared objects
    let mut placed: Vec<(Vec2, Vec2)> = Vec::new(); // (min, max) footprints incl. clearance
    let mut names = Vec::new();
    let n_items = rng.random_range(3..=3 + n_rooms + 1);
    for item in 0..n_items * 4 {
        if names.len() >= n_items {
            break;
        }
        let room = rooms[rng.random_range(0..rooms.len())];
        let kind = item % 5;
        let (object, size) = match kind {
            0 => (Some(&objects.chair), Vec3::ZERO),
            1 => (Some(&objects.fridge), Vec3::ZERO),
            2 => (
                None,
                Vec3::new(rng.random_range(0.8..1.6), 0.75, rng.random_range(0.6..1.0)),
            ), // table
            3 => (
                None,
                Vec3::new(rng.random_range(0.8..1.4), rng.random_range(1.2..2.0), 0.4),
            ), // shelf
            _ => (
                None,
                Vec3::new(
                    rng.random_range(0.4..0.9),
                    rng.random_range(0.4..1.0),
                    rng.random_range(0.4..0.9),
                ),
            ), // crate
        };
        let yaw = [
            0.0,
            std::f32::consts::FRAC_PI_2,
            std::f32::consts::PI,
            -std::f32::consts::FRAC_PI_2,
        ][rng.random_range(0..4)];
        let (half, place): (Vec2, Placer) = if let Some(obj) = object {
            let b = obj.bounds();
            let ext = b.size();
            let half = if yaw.abs() == std::f32::consts::FRAC_PI_2 {
                Vec2::new(ext.z, ext.x) / 2.0
            } else {
                Vec2::new(ext.x, ext.z) / 2.0
            };
            let centre = (b.min + b.max) / 2.0;
            let obj = obj.clone();
            (
                half,
                Box::new(move |s: &mut Scene, at: Vec2| {
                    let m = Mat4::from_translation(Vec3::new(at.x, 0.0, at.y))
                        * Mat4::from_quat(Quat::from_rotation_y(yaw))
                        * Mat4::from_translation(Vec3::new(-centre.x, -b.min.y, -centre.z));
                    s.add_scene(&obj, m);
                }),
            )
        } else {
            let c = colour(rng, 0.2, 0.9);
            let seed_m = rng.random::<u32>();
            (
                Vec2::new(size.x, size.z) / 2.0,
                Box::new(move |s: &mut Scene, at: Vec2| {
                    let m = s.add_material(Material {
                        base_colour: c,
                        texture: None,
                        detail: Detail::Noise,
                        detail_seed: seed_m,
                    });
                    let h = Vec3::new(size.x / 2.0, 0.0, size.z / 2.0);
                    let base = Vec3::new(at.x, 0.0, at.y);
                    s.add_box(base - h, base + h + Vec3::Y * size.y, m);
                }),
            )
        };
        let margin = WALL_T / 2.0 + 0.05;
        let lo = Vec2::new(room.x0 + margin + half.x, margin + half.y);
        let hi = Vec2::new(room.x1 - margin - half.x, room.depth - margin - half.y);
        if lo.x >= hi.x || lo.y >= hi.y {
            continue;
        }
        let at = Vec2::new(rng.random_range(lo.x..hi.x), rng.random_range(lo.y..hi.y));
        let clear = Vec2::splat(0.35);
        let (fmin, fmax) = (at - half - clear, at + half + clear);
        let overlaps = placed
            .iter()
            .any(|(a, b)| fmin.x < b.x && fmax.x > a.x && fmin.y < b.y && fmax.y > a.y);
        let blocks_door = doors
            .iter()
            .any(|d| (*d - at).abs().max_element() < 0.9 + half.max_element());
        if overlaps || blocks_door {
            continue;
        }
        place(&mut scene, at);
        placed.push((fmin, fmax));
        names.push(
            match kind {
                0 => "chair",
                1 => "fridge",
                2 => "table",
                3 => "shelf",
                _ => "crate",
            }
            .to_string(),
        );
    }
    if names.len() < 3 {
        return None;
    }
    scene.floor_y = 0.0;
    // every room must be reachable from every other through the doorways
    let free = FreeSpace::build(&scene, 0.1);
    if !rooms.iter().all(|r| {
        (0..9).any(|k| {
            let p = r.centre() + Vec2::new((k % 3) as f32 - 1.0, (k / 3) as f32 - 1.0) * 0.6;
            free.is_free(p.x, p.y)
        })
    }) {
        return None;
    }
    Some((
        scene,
        Layout {
            rooms,
            doors,
            furniture: names,
        },
    ))
}

/// Floors, ceilings and walls (with doorways) of a row of rooms.
fn build_shell<R: Rng>(scene: &mut Scene, rooms: &[Room], doors: &[Vec2], rng: &mut R) {
    let height = rng.random_range(2.5..3.0f32);
    for room in rooms {
        let floor = scene.add_material(Material {
            base_colour: colour(rng, 0.35, 0.8),
            texture: None,
            detail: Detail::Tiles,
            detail_seed: rng.random(),
        });
        let ceiling = scene.add_material(Material {
            base_colour: colour(rng, 0.6, 0.95),
            texture: None,
            detail: Detail::Noise,
            detail_seed: rng.random(),
        });
        let (x0, x1, d) = (room.x0, room.x1, room.depth);
        scene.add_quad(
            [
                Vec3::new(x0, 0.0, 0.0),
                Vec3::new(x1, 0.0, 0.0),
                Vec3::new(x1, 0.0, d),
                Vec3::new(x0, 0.0, d),
            ],
            floor,
        );
        scene.add_quad(
            [
                Vec3::new(x0, height, 0.0),
                Vec3::new(x0, height, d),
                Vec3::new(x1, height, d),
                Vec3::new(x1, height, 0.0),
            ],
            ceiling,
        );
        let wall = scene.add_material(Material {
            base_colour: colour(rng, 0.3, 0.9),
            texture: None,
            detail: if rng.random_bool(0.5) {
                Detail::Courses
            } else {
                Detail::Noise
            },
            detail_seed: rng.random(),
        });
        let t = WALL_T / 2.0;
        // front (z = 0) and back (z = d) walls
        scene.add_box(
            Vec3::new(x0 - t, 0.0, -t),
            Vec3::new(x1 + t, height, t),
            wall,
        );
        scene.add_box(
            Vec3::new(x0 - t, 0.0, d - t),
            Vec3::new(x1 + t, height, d + t),
            wall,
        );
    }
    // walls across x: the outer ones, and the shared ones with doorways
    let wall = scene.add_material(Material {
        base_colour: colour(rng, 0.3, 0.9),
        texture: None,
        detail: Detail::Courses,
        detail_seed: rng.random(),
    });
    let t = WALL_T / 2.0;
    let first = rooms[0];
    let last = rooms[rooms.len() - 1];
    scene.add_box(
        Vec3::new(first.x0 - t, 0.0, 0.0),
        Vec3::new(first.x0 + t, height, first.depth),
        wall,
    );
    scene.add_box(
        Vec3::new(last.x1 - t, 0.0, 0.0),
        Vec3::new(last.x1 + t, height, last.depth),
        wall,
    );
    for (k, door) in doors.iter().enumerate() {
        let depth = rooms[k].depth.max(rooms[k + 1].depth);
        let x = door.x;
        let (z0, z1) = (door.y - DOOR_W / 2.0, door.y + DOOR_W / 2.0);
        scene.add_box(
            Vec3::new(x - t, 0.0, 0.0),
            Vec3::new(x + t, height, z0),
            wall,
        );
        scene.add_box(
            Vec3::new(x - t, 0.0, z1),
            Vec3::new(x + t, height, depth),
            wall,
        );
        scene.add_box(
            Vec3::new(x - t, DOOR_H, z0),
            Vec3::new(x + t, height, z1),
            wall,
        );
    }
    // where neighbouring rooms differ in depth, close the step with a wall
    for k in 1..rooms.len() {
        let (a, b) = (rooms[k - 1], rooms[k]);
        if (a.depth - b.depth).abs() > 1e-3 {
            let x = b.x0;
            let (lo, hi) = (a.depth.min(b.depth), a.depth.max(b.depth));
            scene.add_box(
                Vec3::new(x - t, 0.0, lo),
                Vec3::new(x + t, height, hi),
                wall,
            );
        }
    }
}
