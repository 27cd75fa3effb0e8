//! Tile binning (intersection lists per 16×16 tile, depth order kept) and rasterize (front to
//! back, with the usual clamps and early stop).

use super::{Cutoffs, Pass, Projected, ALPHA_MAX, T_MIN};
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
    /// Binning's scratch: (depth, splat) of the intersections, grouped by tile.
    keys: Vec<(f32, u32)>,
}

/// The tile rectangle `(x0, y0, x1, y1)` (inclusive) that splat `s`'s radius square touches.
#[inline]
fn tile_rect(s: &Projected, width: u32, height: u32, tx: u32, ty: u32) -> (u32, u32, u32, u32) {
    let x0 = ((s.uv.x - s.radius).max(0.0) / TILE as f32) as u32;
    let y0 = ((s.uv.y - s.radius).max(0.0) / TILE as f32) as u32;
    let x1 = (((s.uv.x + s.radius).min(width as f32 - 1.0)) / TILE as f32) as u32;
    let y1 = (((s.uv.y + s.radius).min(height as f32 - 1.0)) / TILE as f32) as u32;
    (x0, y0, x1.min(tx - 1), y1.min(ty - 1))
}

/// Bins splats into the tiles their 3σ square touches, each tile's list nearest first (ties
/// in splat order): a counting sort by tile, then a stable sort by depth within each tile —
/// the order of a stable sort by (tile, depth), without a comparison sort over all keys, and
/// in buffers kept between calls.
pub fn bin_tiles(splats: &[Projected], width: u32, height: u32, tiles: &mut Tiles) {
    let (tx, ty) = (width.div_ceil(TILE), height.div_ceil(TILE));
    tiles.tiles_x = tx;
    tiles.tiles_y = ty;
    let n_tiles = (tx * ty) as usize;
    // counts, then each tile's start (ranges.0 doubles as the write cursor)
    tiles.ranges.clear();
    tiles.ranges.resize(n_tiles, (0, 0));
    for s in splats {
        let (x0, y0, x1, y1) = tile_rect(s, width, height, tx, ty);
        for y in y0..=y1 {
            for x in x0..=x1 {
                tiles.ranges[(y * tx + x) as usize].1 += 1;
            }
        }
    }
    let mut start = 0u32;
    for r in &mut tiles.ranges {
        let count = r.1;
        *r = (start, start);
        start += count;
    }
    tiles.keys.clear();
    tiles.keys.resize(start as usize, (0.0, 0));
    for (k, s) in splats.iter().enumerate() {
        let (x0, y0, x1, y1) = tile_rect(s, width, height, tx, ty);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let r = &mut tiles.ranges[(y * tx + x) as usize];
                tiles.keys[r.1 as usize] = (s.depth, k as u32);
                r.1 += 1;
            }
        }
    }
    tiles.lists.clear();
    for &(a, b) in &tiles.ranges {
        let segment = &mut tiles.keys[a as usize..b as usize];
        segment.sort_by(|p, q| p.0.total_cmp(&q.0));
        tiles.lists.extend(segment.iter().map(|&(_, k)| k));
    }
    // tiles without splats keep (0, 0), as the reference binning left them
    for r in &mut tiles.ranges {
        if r.0 == r.1 {
            *r = (0, 0);
        }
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

/// One band of a [`Rendered`]'s pixel rows, each output's slice.
pub(crate) struct BandMut<'a> {
    pub colour: &'a mut [Vec3],
    pub depth: &'a mut [f32],
    pub alpha: &'a mut [f32],
    pub final_t: &'a mut [f32],
    pub last: &'a mut [u32],
}

impl Rendered {
    /// Sized `width × height`, every pixel empty (no splat, transmittance 1).
    pub(crate) fn reset(&mut self, width: u32, height: u32) {
        let n = (width * height) as usize;
        (self.width, self.height) = (width, height);
        self.colour.clear();
        self.colour.resize(n, Vec3::ZERO);
        self.depth.clear();
        self.depth.resize(n, 0.0);
        self.alpha.clear();
        self.alpha.resize(n, 0.0);
        self.final_t.clear();
        self.final_t.resize(n, 1.0);
        self.last.clear();
        self.last.resize(n, 0);
    }

    /// The outputs in bands of `band_px` pixels, for one thread each.
    pub(crate) fn bands_mut(&mut self, band_px: usize) -> impl Iterator<Item = BandMut<'_>> {
        self.colour
            .chunks_mut(band_px)
            .zip(self.depth.chunks_mut(band_px))
            .zip(self.alpha.chunks_mut(band_px))
            .zip(self.final_t.chunks_mut(band_px))
            .zip(self.last.chunks_mut(band_px))
            .map(|((((colour, depth), alpha), final_t), last)| BandMut {
                colour,
                depth,
                alpha,
                final_t,
                last,
            })
    }
}

/// Gaussian weight exponent at pixel offset `d = pixel − uv`.
#[inline]
pub fn power(conic: Vec3, dx: f32, dy: f32) -> f32 {
    -0.5 * (conic.x * dx * dx + conic.z * dy * dy) - conic.y * dx * dy
}

/// Rasterizes in [`super::BANDS`] bands of tile rows, each on its own thread.
pub fn rasterize(pass: Pass, width: u32, height: u32, out: &mut Rendered) {
    rasterize_in_bands(pass, width, height, super::BANDS, out);
}

/// Pixel rows per band when `tile_rows` rows of tiles are split into `bands` bands.
pub(crate) fn band_rows(tile_rows: u32, bands: usize) -> u32 {
    tile_rows.div_ceil(bands.max(1) as u32).max(1) * TILE
}

/// [`rasterize`] with the band count given (1 = one thread; the benchmark's baseline).
/// Pixels are independent, so the output does not depend on `bands`.
pub fn rasterize_in_bands(pass: Pass, width: u32, height: u32, bands: usize, out: &mut Rendered) {
    let (tiles, background) = (pass.tiles, pass.background);
    out.reset(width, height);
    if width * height == 0 {
        return;
    }
    let rows = band_rows(tiles.tiles_y, bands);
    std::thread::scope(|scope| {
        for (b, band) in out.bands_mut((rows * width) as usize).enumerate() {
            let y0 = b as u32 * rows;
            scope.spawn(move || {
                for k in 0..band.colour.len() {
                    let (x, y) = (k as u32 % width, y0 + k as u32 / width);
                    let (c, d, t, l) = shade(&pass, x, y);
                    band.colour[k] = c + background * t;
                    band.depth[k] = d;
                    band.alpha[k] = 1.0 - t;
                    band.final_t[k] = t;
                    band.last[k] = l;
                }
            });
        }
    });
}

/// One pixel's front-to-back blending state: transmittance, colour and depth so far.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Blending {
    pub t: f32,
    pub c: Vec3,
    pub d: f32,
}

impl Blending {
    pub const EMPTY: Blending = Blending {
        t: 1.0,
        c: Vec3::ZERO,
        d: 0.0,
    };
}

/// What one splat did to one pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Blend {
    /// Under the alpha cut-off: the pixel is unchanged.
    Skipped,
    Blended,
    /// Transmittance would drop below [`T_MIN`]: the pixel is done, unchanged.
    Saturated,
}

/// Blends splat `s` at pixel offset `(dx, dy)` into `px` — the one front-to-back step the
/// reference and the footprint path share. `p_cut` is an exponent below which the pair is
/// certainly under the cut-off (skipping the `exp`); `f32::NEG_INFINITY` skips nothing.
#[inline(always)]
pub(crate) fn blend(
    px: &mut Blending,
    s: &Projected,
    dx: f32,
    dy: f32,
    cutoffs: &Cutoffs,
    p_cut: f32,
) -> Blend {
    let p = power(s.conic, dx, dy);
    if p > 0.0 || p < p_cut {
        return Blend::Skipped;
    }
    let alpha = (s.opacity * p.exp()).min(ALPHA_MAX);
    if alpha < cutoffs.alpha_min {
        return Blend::Skipped;
    }
    let next = px.t * (1.0 - alpha);
    if next < T_MIN {
        return Blend::Saturated;
    }
    px.c += s.colour * (alpha * px.t);
    px.d += s.depth * alpha * px.t;
    px.t = next;
    Blend::Blended
}

/// One pixel front to back: (colour without background, depth, final T, last contributor).
fn shade(pass: &Pass, x: u32, y: u32) -> (Vec3, f32, f32, u32) {
    let (splats, tiles, cutoffs) = (pass.splats, pass.tiles, pass.cutoffs);
    let tile = (y / TILE) * tiles.tiles_x + x / TILE;
    let (start, end) = tiles.ranges[tile as usize];
    let mut px = Blending::EMPTY;
    let mut last = 0;
    for (k, &j) in tiles.lists[start as usize..end as usize].iter().enumerate() {
        let s = &splats[j as usize];
        match blend(
            &mut px,
            s,
            x as f32 - s.uv.x,
            y as f32 - s.uv.y,
            cutoffs,
            f32::NEG_INFINITY,
        ) {
            Blend::Skipped => {}
            Blend::Blended => last = k as u32 + 1,
            Blend::Saturated => break,
        }
    }
    (px.c, px.d, px.t, last)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec2;

    /// The binning as first written: every intersection a key, one comparison sort.
    fn naive(splats: &[Projected], width: u32, height: u32) -> (Vec<(u32, u32)>, Vec<u32>) {
        let (tx, ty) = (width.div_ceil(TILE), height.div_ceil(TILE));
        let mut keys: Vec<(u32, f32, u32)> = Vec::new();
        for (k, s) in splats.iter().enumerate() {
            let (x0, y0, x1, y1) = tile_rect(s, width, height, tx, ty);
            for y in y0..=y1 {
                for x in x0..=x1 {
                    keys.push((y * tx + x, s.depth, k as u32));
                }
            }
        }
        keys.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
        let mut ranges = vec![(0u32, 0u32); (tx * ty) as usize];
        let mut start = 0;
        while start < keys.len() {
            let mut end = start;
            while end < keys.len() && keys[end].0 == keys[start].0 {
                end += 1;
            }
            ranges[keys[start].0 as usize] = (start as u32, end as u32);
            start = end;
        }
        (ranges, keys.iter().map(|k| k.2).collect())
    }

    #[test]
    fn counting_sort_binning_gives_the_comparison_sorts_lists() {
        let mut tiles = Tiles::default();
        for (n, w, h) in [
            (500usize, 100u32, 70u32),
            (40, 16, 16),
            (0, 32, 32),
            (300, 33, 17),
        ] {
            let splats: Vec<Projected> = (0..n)
                .map(|i| {
                    let f = i as f32;
                    Projected {
                        index: i as u32,
                        uv: Vec2::new((f * 37.3) % w as f32, (f * 11.7) % h as f32),
                        // repeated depths: ties must keep splat order
                        depth: 1.0 + (i % 17) as f32 * 0.25,
                        conic: Vec3::new(1.0, 0.0, 1.0),
                        radius: 1.0 + (i % 9) as f32 * 3.0,
                        colour: Vec3::ONE,
                        opacity: 0.5,
                    }
                })
                .collect();
            bin_tiles(&splats, w, h, &mut tiles);
            let (ranges, lists) = naive(&splats, w, h);
            assert_eq!(tiles.lists, lists, "{n} splats, {w}×{h}");
            assert_eq!(tiles.ranges, ranges, "{n} splats, {w}×{h}");
        }
    }
}
