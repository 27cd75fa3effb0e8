//! Tile binning (intersection lists per 16×16 tile, depth order kept) and rasterize (front to
//! back, with the usual clamps and early stop).

use super::{Cutoffs, Projected, ALPHA_MAX, T_MIN};
use glam::Vec3;

/// Tile side, pixels (one GPU workgroup per tile).
pub const TILE: u32 = 16;

/// Per-tile lists of indices into the projected splats, nearest first.
#[derive(Debug, Clone, Default)]
pub struct Tiles {
    pub tiles_x: u32,
    pub tiles_y: u32,
    /// `ranges[t]` is the slice of `lists` for tile `t`.
    pub ranges: Vec<(u32, u32)>,
    pub lists: Vec<u32>,
}

/// Bins splats into the tiles their 3σ square touches; a stable sort by (tile, depth).
pub fn bin_tiles(splats: &[Projected], width: u32, height: u32, tiles: &mut Tiles) {
    let (tx, ty) = (width.div_ceil(TILE), height.div_ceil(TILE));
    let mut keys: Vec<(u32, f32, u32)> = Vec::new();
    for (k, s) in splats.iter().enumerate() {
        let x0 = ((s.uv.x - s.radius).max(0.0) / TILE as f32) as u32;
        let y0 = ((s.uv.y - s.radius).max(0.0) / TILE as f32) as u32;
        let x1 = (((s.uv.x + s.radius).min(width as f32 - 1.0)) / TILE as f32) as u32;
        let y1 = (((s.uv.y + s.radius).min(height as f32 - 1.0)) / TILE as f32) as u32;
        for y in y0..=y1.min(ty - 1) {
            for x in x0..=x1.min(tx - 1) {
                keys.push((y * tx + x, s.depth, k as u32));
            }
        }
    }
    keys.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
    tiles.tiles_x = tx;
    tiles.tiles_y = ty;
    tiles.ranges.clear();
    tiles.ranges.resize((tx * ty) as usize, (0, 0));
    tiles.lists.clear();
    let mut start = 0usize;
    while start < keys.len() {
        let tile = keys[start].0;
        let mut end = start;
        while end < keys.len() && keys[end].0 == tile {
            tiles.lists.push(keys[end].2);
            end += 1;
        }
        tiles.ranges[tile as usize] = (start as u32, end as u32);
        start = end;
    }
}

/// Forward outputs per pixel.
#[derive(Debug, Clone, Default)]
pub struct Rendered {
    pub width: u32,
    pub height: u32,
    /// Linear RGB.
    pub colour: Vec<Vec3>,
    /// `Σ α T z` (expected depth, not divided by alpha), metres.
    pub depth: Vec<f32>,
    /// Accumulated alpha `1 − T_final`.
    pub alpha: Vec<f32>,
    /// Transmittance after the last blended splat.
    pub final_t: Vec<f32>,
    /// How many entries of the pixel's tile list were walked (the last contributor + 1).
    pub last: Vec<u32>,
}

/// Gaussian weight exponent at pixel offset `d = pixel − uv`.
#[inline]
pub fn power(conic: Vec3, dx: f32, dy: f32) -> f32 {
    -0.5 * (conic.x * dx * dx + conic.z * dy * dy) - conic.y * dx * dy
}

/// Rasterizes in [`super::BANDS`] bands of tile rows, each on its own thread.
pub fn rasterize(
    splats: &[Projected],
    tiles: &Tiles,
    width: u32,
    height: u32,
    background: Vec3,
    cutoffs: &Cutoffs,
    out: &mut Rendered,
) {
    rasterize_in_bands(
        splats,
        tiles,
        width,
        height,
        background,
        cutoffs,
        super::BANDS,
        out,
    );
}

/// Pixel rows per band when `tile_rows` rows of tiles are split into `bands` bands.
pub(crate) fn band_rows(tile_rows: u32, bands: usize) -> u32 {
    tile_rows.div_ceil(bands.max(1) as u32).max(1) * TILE
}

/// [`rasterize`] with the band count given (1 = one thread; the benchmark's baseline).
/// Pixels are independent, so the output does not depend on `bands`.
#[allow(clippy::too_many_arguments)]
pub fn rasterize_in_bands(
    splats: &[Projected],
    tiles: &Tiles,
    width: u32,
    height: u32,
    background: Vec3,
    cutoffs: &Cutoffs,
    bands: usize,
    out: &mut Rendered,
) {
    let n = (width * height) as usize;
    out.width = width;
    out.height = height;
    out.colour.clear();
    out.colour.resize(n, Vec3::ZERO);
    out.depth.clear();
    out.depth.resize(n, 0.0);
    out.alpha.clear();
    out.alpha.resize(n, 0.0);
    out.final_t.clear();
    out.final_t.resize(n, 1.0);
    out.last.clear();
    out.last.resize(n, 0);
    if n == 0 {
        return;
    }
    let rows = band_rows(tiles.tiles_y, bands);
    let band_px = (rows * width) as usize;
    let chunks = out
        .colour
        .chunks_mut(band_px)
        .zip(out.depth.chunks_mut(band_px))
        .zip(out.alpha.chunks_mut(band_px))
        .zip(out.final_t.chunks_mut(band_px))
        .zip(out.last.chunks_mut(band_px));
    std::thread::scope(|scope| {
        for (b, ((((colour, depth), alpha), final_t), last)) in chunks.enumerate() {
            let y0 = b as u32 * rows;
            scope.spawn(move || {
                for k in 0..colour.len() {
                    let (x, y) = (k as u32 % width, y0 + k as u32 / width);
                    let (c, d, t, l) = shade(splats, tiles, x, y, cutoffs);
                    colour[k] = c + background * t;
                    depth[k] = d;
                    alpha[k] = 1.0 - t;
                    final_t[k] = t;
                    last[k] = l;
                }
            });
        }
    });
}

/// One pixel front to back: (colour without background, depth, final T, last contributor).
fn shade(
    splats: &[Projected],
    tiles: &Tiles,
    x: u32,
    y: u32,
    cutoffs: &Cutoffs,
) -> (Vec3, f32, f32, u32) {
    let tile = (y / TILE) * tiles.tiles_x + x / TILE;
    let (start, end) = tiles.ranges[tile as usize];
    let (mut t, mut c, mut d) = (1.0f32, Vec3::ZERO, 0.0f32);
    let mut last = 0;
    for (k, &j) in tiles.lists[start as usize..end as usize].iter().enumerate() {
        let s = &splats[j as usize];
        let p = power(s.conic, x as f32 - s.uv.x, y as f32 - s.uv.y);
        if p > 0.0 {
            continue;
        }
        let alpha = (s.opacity * p.exp()).min(ALPHA_MAX);
        if alpha < cutoffs.alpha_min {
            continue;
        }
        let next = t * (1.0 - alpha);
        if next < T_MIN {
            break;
        }
        c += s.colour * (alpha * t);
        d += s.depth * alpha * t;
        t = next;
        last = k as u32 + 1;
    }
    (c, d, t, last)
}
