//! glTF 2.0 / GLB loading: node hierarchies with TRS, several primitives per mesh, indexed
//! triangles, base-colour factors and embedded PNG/JPEG base-colour textures.
//!
//! Every byte range is checked before it is read, so a truncated or hostile file is an error,
//! never a panic.

use super::scene::{Detail, Material, Scene, Texture};
use glam::{Mat4, Vec2, Vec3};
use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum LoadError {
    #[error("scene file {path:?} cannot be read: {source}; check the path (relative paths are from the working directory)")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{what} is not valid glTF/GLB: {reason}")]
    Format { what: String, reason: String },
    #[error("{what}: {reason}")]
    Invalid { what: String, reason: String },
    #[error("{what} has no triangles to render")]
    Empty { what: String },
}

fn invalid(what: &str, reason: impl Into<String>) -> LoadError {
    LoadError::Invalid {
        what: what.to_string(),
        reason: reason.into(),
    }
}

/// Loads a `.glb` or `.gltf` file (external buffers relative to the file).
pub fn load_file(path: &Path) -> Result<Scene, LoadError> {
    let bytes = std::fs::read(path).map_err(|source| LoadError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    load_slice(&bytes, &name, path.parent())
}

/// Loads glTF from memory; `base_dir` resolves external buffer URIs (None: embedded only).
pub fn load_slice(bytes: &[u8], name: &str, base_dir: Option<&Path>) -> Result<Scene, LoadError> {
    // a GLB's header states its length and its chunks' lengths: lengths that disagree with
    // the file are refused with an error that says so, before the parser sees them
    if bytes.starts_with(b"glTF") {
        check_glb_lengths(bytes).map_err(|reason| invalid(name, reason))?;
    }
    let format = |e: gltf::Error| LoadError::Format {
        what: name.to_string(),
        reason: e.to_string(),
    };
    let raw = gltf::Gltf::from_slice_without_validation(bytes).map_err(format)?;
    // gltf-json 1.4's validation indexes a primitive's POSITION accessor before checking
    // that it exists, and panics on such a file (found by tests/tests/fuzz.rs): that index
    // is checked first. The panic's default hook alone, with RUST_BACKTRACE set, held 60 MB
    // symbolising its backtrace; the catch below stays as a backstop only.
    check_position_accessors(name, raw.document.as_json())?;
    let gltf::Gltf { document, blob } = raw;
    let document = std::panic::catch_unwind(|| gltf::Document::from_json(document.into_json()))
        .map_err(|_| {
            invalid(
                name,
                "the glTF parser failed on it (an accessor index out of range?)",
            )
        })?
        .map_err(format)?;
    let gltf = gltf::Gltf { document, blob };
    let mut buffers: Vec<Vec<u8>> = Vec::new();
    for buffer in gltf.buffers() {
        let data = match buffer.source() {
            gltf::buffer::Source::Bin => gltf.blob.clone().ok_or_else(|| {
                invalid(
                    name,
                    "buffer refers to the GLB binary chunk, which is missing",
                )
            })?,
            gltf::buffer::Source::Uri(uri) => {
                if uri.starts_with("data:") {
                    return Err(invalid(
                        name,
                        "data: URIs are not supported; convert to .glb",
                    ));
                }
                let dir = base_dir.ok_or_else(|| {
                    invalid(name, format!("external buffer {uri:?} needs a file path"))
                })?;
                let p = dir.join(uri);
                std::fs::read(&p).map_err(|source| LoadError::Io { path: p, source })?
            }
        };
        if data.len() < buffer.length() {
            return Err(invalid(
                name,
                format!(
                    "buffer {} declares {} bytes but holds {} (truncated file?)",
                    buffer.index(),
                    buffer.length(),
                    data.len()
                ),
            ));
        }
        buffers.push(data);
    }

    let mut scene = Scene {
        name: name.to_string(),
        ..Default::default()
    };

    // textures: one array layer per glTF image that a material uses as base colour
    let mut layer_of_image = vec![None; gltf.images().len()];
    for material in gltf.materials() {
        let Some(info) = material.pbr_metallic_roughness().base_color_texture() else {
            continue;
        };
        let image = info.texture().source();
        if layer_of_image[image.index()].is_some() {
            continue;
        }
        let bytes = match image.source() {
            gltf::image::Source::View { view, .. } => view_bytes(name, &buffers, &view)?,
            gltf::image::Source::Uri { uri, .. } => {
                return Err(invalid(
                    name,
                    format!("external image {uri:?} not supported; embed textures (.glb)"),
                ))
            }
        };
        let decoded = image::load_from_memory(bytes).map_err(|e| {
            invalid(
                name,
                format!("texture {} cannot be decoded: {e}", image.index()),
            )
        })?;
        scene
            .textures
            .push(Texture::from_image(&decoded.to_rgba8()));
        layer_of_image[image.index()] = Some((scene.textures.len() - 1) as u32);
    }
    let mut material_ids = Vec::new();
    for material in gltf.materials() {
        let pbr = material.pbr_metallic_roughness();
        let texture = pbr
            .base_color_texture()
            .and_then(|t| layer_of_image[t.texture().source().index()]);
        material_ids.push(scene.add_material(Material {
            base_colour: pbr.base_color_factor(),
            texture,
            detail: Detail::Noise,
            detail_seed: material.index().unwrap_or(0) as u32 * 7919 + 17,
        }));
    }
    let default_material = scene.add_material(Material {
        base_colour: [0.8, 0.8, 0.8, 1.0],
        texture: None,
        detail: Detail::Noise,
        detail_seed: 1,
    });

    let gscene = gltf
        .default_scene()
        .or_else(|| gltf.scenes().next())
        .ok_or_else(|| invalid(name, "file has no scene"))?;
    let mut stack: Vec<(gltf::Node, Mat4, usize)> =
        gscene.nodes().map(|n| (n, Mat4::IDENTITY, 0)).collect();
    // glTF nodes form trees: a node reached twice (a cycle, or shared children that would
    // instance geometry exponentially often) is refused
    let mut reached = vec![false; gltf.nodes().len()];
    while let Some((node, parent, depth)) = stack.pop() {
        if std::mem::replace(&mut reached[node.index()], true) {
            return Err(invalid(
                name,
                format!(
                    "node {} is reached twice in the scene's hierarchy (glTF nodes form trees: each has at most one parent)",
                    node.index()
                ),
            ));
        }
        if depth > 64 {
            return Err(invalid(name, "node hierarchy deeper than 64"));
        }
        let world = parent * Mat4::from_cols_array_2d(&node.transform().matrix());
        if let Some(mesh) = node.mesh() {
            for prim in mesh.primitives() {
                if prim.mode() != gltf::mesh::Mode::Triangles {
                    continue;
                }
                let material = prim
                    .material()
                    .index()
                    .map(|i| material_ids[i])
                    .unwrap_or(default_material);
                add_primitive(name, &mut scene, &buffers, &prim, world, material)?;
            }
        }
        for child in node.children() {
            stack.push((child, world, depth + 1));
        }
    }
    if scene.indices.is_empty() {
        return Err(LoadError::Empty {
            what: name.to_string(),
        });
    }
    if looks_z_up(&scene) {
        tracing::info!(
            "{name}: geometry is z-up (as some Habitat assets); rotating to glTF's y-up"
        );
        let y_up_from_z_up = Mat4::from_rotation_x(-std::f32::consts::FRAC_PI_2);
        for p in &mut scene.positions {
            *p = y_up_from_z_up.transform_point3(*p);
        }
    }
    scene.floor_y = estimate_floor(&scene);
    Ok(scene)
}

/// Every primitive's POSITION accessor exists (what gltf-json's validation assumes).
fn check_position_accessors(name: &str, root: &gltf::json::Root) -> Result<(), LoadError> {
    use gltf::json::validation::Checked;
    let semantic = Checked::Valid(gltf::json::mesh::Semantic::Positions);
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, prim) in mesh.primitives.iter().enumerate() {
            if let Some(i) = prim.attributes.get(&semantic) {
                if i.value() >= root.accessors.len() {
                    return Err(invalid(
                        name,
                        format!(
                            "mesh {m} primitive {p}: POSITION names accessor {} of {}",
                            i.value(),
                            root.accessors.len()
                        ),
                    ));
                }
            }
        }
    }
    Ok(())
}

/// The GLB header's total length is the file's, and each chunk lies inside it.
fn check_glb_lengths(bytes: &[u8]) -> Result<(), String> {
    let word = |at: usize| {
        bytes
            .get(at..at + 4)
            .map(|w| u32::from_le_bytes([w[0], w[1], w[2], w[3]]) as usize)
    };
    let total = word(8).ok_or("GLB header is cut short")?;
    if total != bytes.len() {
        return Err(format!(
            "GLB header says {total} bytes but the file has {} (truncated or corrupt?)",
            bytes.len()
        ));
    }
    let mut at = 12;
    while at < total {
        let len = word(at).ok_or("a GLB chunk header is cut short")?;
        let end = (at + 8).checked_add(len).filter(|&e| e <= total);
        at = end.ok_or_else(|| {
            format!("a GLB chunk at byte {at} claims {len} bytes, past the end of the file")
        })?;
    }
    Ok(())
}

/// Loads a scene to walk in: the file plus a backdrop for views out of open scenes.
pub fn load_room(path: &Path) -> Result<Scene, LoadError> {
    let mut scene = load_file(path)?;
    scene.add_backdrop();
    Ok(scene)
}

/// glTF is y-up by specification, but some Habitat test scenes were exported z-up. A room
/// exported z-up is shallower along z than along y and has most of its area (floor and
/// ceiling) facing ±z; a y-up room is the other way round.
fn looks_z_up(scene: &Scene) -> bool {
    let size = scene.bounds().size();
    let (mut area_y, mut area_z) = (0.0f32, 0.0f32);
    for t in 0..scene.triangle_count() {
        let [a, b, c] = scene.triangle(t);
        let n = (b - a).cross(c - a) / 2.0;
        area_y += n.y.abs();
        area_z += n.z.abs();
    }
    size.z < size.y && area_z > 1.5 * area_y
}

fn view_bytes<'a>(
    name: &str,
    buffers: &'a [Vec<u8>],
    view: &gltf::buffer::View,
) -> Result<&'a [u8], LoadError> {
    let buf = &buffers[view.buffer().index()];
    let end = view.offset().saturating_add(view.length());
    buf.get(view.offset()..end).ok_or_else(|| {
        invalid(
            name,
            format!(
                "buffer view {} reaches byte {end} of a {}-byte buffer",
                view.index(),
                buf.len()
            ),
        )
    })
}

/// Checks that every element of an accessor lies inside its buffer view.
fn check_accessor(name: &str, buffers: &[Vec<u8>], acc: &gltf::Accessor) -> Result<(), LoadError> {
    let view = acc.view().ok_or_else(|| {
        invalid(
            name,
            format!(
                "accessor {} has no buffer view (sparse accessors are not supported)",
                acc.index()
            ),
        )
    })?;
    let bytes = view_bytes(name, buffers, &view)?;
    let elem = acc.size();
    let stride = view.stride().unwrap_or(elem);
    // elements closer than their size overlap (gltf's reader asserts against it)
    if stride < elem {
        return Err(invalid(
            name,
            format!(
                "accessor {}: its buffer view's byteStride {stride} is smaller than one element ({elem} bytes)",
                acc.index()
            ),
        ));
    }
    if acc.count() == 0 {
        return Ok(());
    }
    // a count from the file can be anything: overflow means it does not fit either
    let needed = stride
        .checked_mul(acc.count() - 1)
        .and_then(|n| n.checked_add(acc.offset() + elem))
        .unwrap_or(usize::MAX);
    if needed > bytes.len() {
        return Err(invalid(
            name,
            format!(
                "accessor {} needs {needed} bytes but its buffer view has {} (truncated?)",
                acc.index(),
                bytes.len()
            ),
        ));
    }
    Ok(())
}

fn add_primitive(
    name: &str,
    scene: &mut Scene,
    buffers: &[Vec<u8>],
    prim: &gltf::Primitive,
    world: Mat4,
    material: u32,
) -> Result<(), LoadError> {
    use gltf::accessor::{DataType, Dimensions};
    // what gltf's reader assumes and only debug-asserts: each accessor read has the element
    // type it is read as, and at least one element
    let shape = |acc: &gltf::Accessor, what: &str, dims: Dimensions, types: &[DataType]| {
        if acc.dimensions() != dims || !types.contains(&acc.data_type()) {
            return Err(invalid(
                name,
                format!(
                    "accessor {} holds {what} as {:?} of {:?}; glTF wants {dims:?} of {types:?}",
                    acc.index(),
                    acc.dimensions(),
                    acc.data_type()
                ),
            ));
        }
        Ok(acc.count() > 0)
    };
    let (mut has_positions, mut has_uvs) = (None, false);
    for (semantic, acc) in prim.attributes() {
        check_accessor(name, buffers, &acc)?;
        match semantic {
            gltf::Semantic::Positions => {
                has_positions = Some(shape(&acc, "POSITION", Dimensions::Vec3, &[DataType::F32])?)
            }
            gltf::Semantic::TexCoords(0) => {
                let types = [DataType::F32, DataType::U8, DataType::U16];
                has_uvs = shape(&acc, "TEXCOORD_0", Dimensions::Vec2, &types)?
            }
            _ => {}
        }
    }
    if let Some(acc) = prim.indices() {
        check_accessor(name, buffers, &acc)?;
        let types = [DataType::U8, DataType::U16, DataType::U32];
        if !shape(&acc, "indices", Dimensions::Scalar, &types)? {
            return Ok(()); // no triangles
        }
    }
    match has_positions {
        None => return Err(invalid(name, "a primitive has no POSITION attribute")),
        Some(false) => return Ok(()), // no vertices
        Some(true) => {}
    }
    let reader = prim.reader(|b| buffers.get(b.index()).map(|v| v.as_slice()));
    let positions: Vec<Vec3> = reader
        .read_positions()
        .ok_or_else(|| invalid(name, "a primitive has no POSITION attribute"))?
        .map(Vec3::from_array)
        .collect();
    if positions.iter().any(|p| !p.is_finite()) {
        return Err(invalid(name, "a vertex position is NaN or infinite"));
    }
    let uvs: Vec<Vec2> = match reader.read_tex_coords(0).filter(|_| has_uvs) {
        Some(t) => t.into_f32().map(Vec2::from_array).collect(),
        None => vec![Vec2::ZERO; positions.len()],
    };
    if uvs.len() != positions.len() {
        return Err(invalid(
            name,
            format!(
                "a primitive has {} TEXCOORD_0 elements for {} positions",
                uvs.len(),
                positions.len()
            ),
        ));
    }
    let indices: Vec<u32> = match reader.read_indices() {
        Some(i) => i.into_u32().collect(),
        None => (0..positions.len() as u32).collect(),
    };
    if let Some(&bad) = indices.iter().find(|&&i| i as usize >= positions.len()) {
        return Err(invalid(
            name,
            format!(
                "index {bad} is out of range for a primitive with {} vertices",
                positions.len()
            ),
        ));
    }
    let whole = indices.len() / 3 * 3;
    scene.add_mesh(world, &positions, &uvs, &indices[..whole], material);
    Ok(())
}

/// The walkable floor: the lowest height holding a large share of the horizontal area
/// (area-weighted mean height within that 5 cm band); when the floor is a slab (another
/// such band less than 0.5 m above), its top. Face orientation is not trusted: exported
/// rooms often have floors wound either way.
fn estimate_floor(scene: &Scene) -> f32 {
    let bounds = scene.bounds();
    let bin = 0.05f32;
    let nbins = ((bounds.size().y / bin).ceil() as usize).max(1) + 1;
    // upward-facing area per 5 cm band, kept sparse: one stray vertex 2,000 km away made a
    // dense histogram of 42 million bands (335 MB, found by the 10⁵-case fuzz run)
    let mut bands: Vec<(usize, f32, f32)> = Vec::new();
    for t in 0..scene.triangle_count() {
        let [a, b, c] = scene.triangle(t);
        let n = (b - a).cross(c - a);
        let len = n.length();
        if len <= 0.0 || n.y.abs() / len < 0.95 {
            continue;
        }
        let y = (a.y + b.y + c.y) / 3.0;
        let k = (((y - bounds.min.y) / bin) as usize).min(nbins - 1);
        bands.push((k, len / 2.0, y * len / 2.0));
    }
    bands.sort_unstable_by_key(|b| b.0);
    bands.dedup_by(|next, kept| {
        if next.0 == kept.0 {
            kept.1 += next.1;
            kept.2 += next.2;
            true
        } else {
            false
        }
    });
    let best = bands.iter().map(|b| b.1).fold(0.0, f32::max);
    if best <= 0.0 {
        return bounds.min.y;
    }
    let big = |b: &&(usize, f32, f32)| b.1 >= 0.5 * best;
    // lowest band with at least half the largest upward area, in the lower half of the scene
    let half = (nbins / 2).max(1);
    let Some(mut floor) = bands.iter().filter(|b| b.0 < half).find(big).copied() else {
        return bounds.min.y;
    };
    // climb to the top of a slab: the highest big band within 0.5 m above, repeatedly
    let slab = (0.5 / bin) as usize;
    while let Some(top) = bands
        .iter()
        .filter(|b| b.0 > floor.0 && b.0 < (floor.0 + slab).min(nbins))
        .rfind(big)
        .copied()
    {
        floor = top;
    }
    floor.2 / floor.1
}
