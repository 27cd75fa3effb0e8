//! A scene as the simulator holds it: one world-space triangle soup with per-vertex material
//! indices, the materials, and their textures. Both loaders (glTF and procedural) produce it.

use glam::{Mat4, Vec2, Vec3};

/// Side length all textures are resampled to, so one texture array holds them all.
pub const TEXTURE_SIZE: u32 = 256;

/// How an untextured surface gets its seeded surface detail (see `render.wgsl`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Detail {
    /// 3-D value noise over world position, five octaves from 2 to 32 cycles per metre.
    Noise = 0,
    /// Noise plus grout lines every 0.5 m in x and z: floor tiles.
    Tiles = 1,
    /// Noise plus staggered 0.25 × 0.5 m courses: a brick-like wall.
    Courses = 2,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Material {
    /// Linear RGBA; multiplies the texture or the procedural detail.
    pub base_colour: [f32; 4],
    /// Layer in the texture array, when the material has a base-colour texture.
    pub texture: Option<u32>,
    pub detail: Detail,
    /// Offsets the noise so two materials of one colour do not look alike.
    pub detail_seed: u32,
}

/// RGBA8 texture of `TEXTURE_SIZE`² texels.
#[derive(Debug, Clone)]
pub struct Texture {
    pub rgba: Vec<u8>,
}

impl Texture {
    /// Resamples any RGBA8 image to the array size (bilinear).
    pub fn from_image(img: &image::RgbaImage) -> Self {
        let resized = image::imageops::resize(
            img,
            TEXTURE_SIZE,
            TEXTURE_SIZE,
            image::imageops::FilterType::Triangle,
        );
        Texture {
            rgba: resized.into_raw(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: Vec3,
    pub max: Vec3,
}

impl Aabb {
    pub const EMPTY: Aabb = Aabb {
        min: Vec3::splat(f32::INFINITY),
        max: Vec3::splat(f32::NEG_INFINITY),
    };
    pub fn grow(&mut self, p: Vec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }
    pub fn size(&self) -> Vec3 {
        self.max - self.min
    }
    pub fn is_empty(&self) -> bool {
        self.min.x > self.max.x
    }
}

#[derive(Debug, Clone, Default)]
pub struct Scene {
    pub name: String,
    pub positions: Vec<Vec3>,
    pub uvs: Vec<Vec2>,
    pub material_of_vertex: Vec<u32>,
    /// Triangles, three indices each, into the vertex arrays.
    pub indices: Vec<u32>,
    pub materials: Vec<Material>,
    pub textures: Vec<Texture>,
    /// Height of the walkable floor (y, metres); the agent's camera sits 1.5 m above it.
    pub floor_y: f32,
    /// Triangles from this index on are the backdrop (see [`Scene::add_backdrop`]), not
    /// scene surface: coverage does not count them.
    pub backdrop_from: Option<usize>,
}

impl Scene {
    pub fn triangle_count(&self) -> usize {
        self.indices.len() / 3
    }

    /// Triangles that are scene surface (all but the backdrop).
    pub fn surface_triangle_count(&self) -> usize {
        self.backdrop_from.unwrap_or(self.triangle_count())
    }

    /// Encloses the scene in a large textured box, 15 m beyond its bounds, so that views out
    /// of an open scene (Habitat's test room is a bare slab) see texture rather than black.
    /// Invisible from inside a closed room.
    pub fn add_backdrop(&mut self) {
        if self.backdrop_from.is_some() {
            return;
        }
        let b = self.bounds();
        let m = self.add_material(Material {
            base_colour: [0.55, 0.6, 0.65, 1.0],
            texture: None,
            detail: Detail::Noise,
            detail_seed: 0x0bac_d409,
        });
        let start = self.triangle_count();
        let pad = Vec3::new(15.0, 0.0, 15.0);
        self.add_box(b.min - pad - Vec3::Y * 5.0, b.max + pad + Vec3::Y * 10.0, m);
        self.backdrop_from = Some(start);
    }

    pub fn triangle(&self, t: usize) -> [Vec3; 3] {
        let i = &self.indices[3 * t..3 * t + 3];
        [
            self.positions[i[0] as usize],
            self.positions[i[1] as usize],
            self.positions[i[2] as usize],
        ]
    }

    pub fn bounds(&self) -> Aabb {
        let mut b = Aabb::EMPTY;
        for &p in &self.positions {
            b.grow(p);
        }
        b
    }

    pub fn add_material(&mut self, m: Material) -> u32 {
        self.materials.push(m);
        (self.materials.len() - 1) as u32
    }

    /// Appends triangles (local vertices transformed by `world_from_local`).
    pub fn add_mesh(
        &mut self,
        world_from_local: Mat4,
        positions: &[Vec3],
        uvs: &[Vec2],
        indices: &[u32],
        material: u32,
    ) {
        let base = self.positions.len() as u32;
        for (k, &p) in positions.iter().enumerate() {
            self.positions.push(world_from_local.transform_point3(p));
            self.uvs.push(uvs.get(k).copied().unwrap_or(Vec2::ZERO));
            self.material_of_vertex.push(material);
        }
        // a mirroring transform flips winding (glTF spec): swap two corners to keep normals out
        if world_from_local.determinant() < 0.0 {
            for t in indices.chunks_exact(3) {
                self.indices.extend([base + t[0], base + t[2], base + t[1]]);
            }
        } else {
            self.indices.extend(indices.iter().map(|i| base + i));
        }
    }

    /// Appends another scene (e.g. a furniture object) placed by `world_from_object`.
    pub fn add_scene(&mut self, other: &Scene, world_from_object: Mat4) {
        let tex_base = self.textures.len() as u32;
        self.textures.extend(other.textures.iter().cloned());
        let mat_base = self.materials.len() as u32;
        for m in &other.materials {
            let mut m = m.clone();
            m.texture = m.texture.map(|t| t + tex_base);
            self.materials.push(m);
        }
        let base = self.positions.len() as u32;
        for (k, &p) in other.positions.iter().enumerate() {
            self.positions.push(world_from_object.transform_point3(p));
            self.uvs.push(other.uvs[k]);
            self.material_of_vertex
                .push(other.material_of_vertex[k] + mat_base);
        }
        self.indices.extend(other.indices.iter().map(|i| base + i));
    }

    /// An axis-aligned box as 12 triangles, with UVs in metres (for tiling).
    pub fn add_box(&mut self, min: Vec3, max: Vec3, material: u32) {
        let c = |x: bool, y: bool, z: bool| {
            Vec3::new(
                if x { max.x } else { min.x },
                if y { max.y } else { min.y },
                if z { max.z } else { min.z },
            )
        };
        let faces = [
            [
                c(false, false, false),
                c(false, false, true),
                c(false, true, true),
                c(false, true, false),
            ],
            [
                c(true, false, false),
                c(true, true, false),
                c(true, true, true),
                c(true, false, true),
            ],
            [
                c(false, false, false),
                c(true, false, false),
                c(true, false, true),
                c(false, false, true),
            ],
            [
                c(false, true, false),
                c(false, true, true),
                c(true, true, true),
                c(true, true, false),
            ],
            [
                c(false, false, false),
                c(false, true, false),
                c(true, true, false),
                c(true, false, false),
            ],
            [
                c(false, false, true),
                c(true, false, true),
                c(true, true, true),
                c(false, true, true),
            ],
        ];
        for quad in faces {
            self.add_quad(quad, material);
        }
    }

    /// A planar quad (corners in order), UVs from the two dominant axes in metres.
    pub fn add_quad(&mut self, corners: [Vec3; 4], material: u32) {
        let n = (corners[1] - corners[0])
            .cross(corners[2] - corners[0])
            .abs();
        let uv = |p: Vec3| {
            if n.x >= n.y && n.x >= n.z {
                Vec2::new(p.z, p.y)
            } else if n.y >= n.z {
                Vec2::new(p.x, p.z)
            } else {
                Vec2::new(p.x, p.y)
            }
        };
        let uvs: Vec<Vec2> = corners.iter().map(|&p| uv(p)).collect();
        self.add_mesh(
            Mat4::IDENTITY,
            &corners,
            &uvs,
            &[0, 1, 2, 0, 2, 3],
            material,
        );
    }
}
