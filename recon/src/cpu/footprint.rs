//! The fast CPU path: rasterize and backward bounded by each splat's footprint in the tile.
//!
//! The reference ([`super::rasterize`], [`super::backward`]) walks a tile's whole
//! depth-ordered list for every pixel, although each splat covers a few pixels of it: in the
//! benchmark case only ~4.5 % of those pair evaluations blend. Here a tile keeps its 256
//! pixels' blending state and walks its list once, front to back; each splat visits only the
//! pixels of its opacity-aware box — where `opacity · exp(power)` can reach the alpha
//! cut-off — and the walk ends when every pixel of the tile is saturated. Backward walks the
//! same list once in reverse with the pixels' state, and each splat's screen-space gradient
//! is summed over the tile before it is written, once.
//!
//! Per pixel the same steps run in the same order as the reference — the one `blend` and
//! `unblend` both call; outside a box no pixel could pass the cut-off, and the box has a pixel
//! of margin — so the forward output is the reference's to the bit; backward differs only in
//! the order its sums are added.

use super::backward::{sum_bands_and_chain, unblend, PixelGrads, SplatGrad, Unblending};
use super::rasterize::{band_rows, blend, Blend, Blending, Rendered, Tiles, TILE};
use super::{Cutoffs, Pass, Projected};
use crate::gaussians::{Camera, Gaussians, Grads};

const TILE_PX: usize = (TILE * TILE) as usize;

/// Below this Gaussian exponent a pair is certainly under the alpha cut-off: the exponent
/// where `opacity · exp(p)` meets it, less a margin far above the rounding of `ln`, `exp`
/// and the product, so skipping the `exp` there never changes a pixel.
const P_MARGIN: f32 = 1e-4;

/// Where splat `s` can pass `cutoffs.alpha_min` inside the tile at `(x0, y0)` of `tw × th`
/// pixels: the pixel box (inclusive, tile-local) and the exponent below which no pair can;
/// `None` when no pixel can.
#[inline]
fn footprint(
    s: &Projected,
    cutoffs: &Cutoffs,
    x0: u32,
    y0: u32,
    tw: u32,
    th: u32,
) -> Option<([u32; 4], f32)> {
    let full = Some(([0, 0, tw - 1, th - 1], f32::NEG_INFINITY));
    if cutoffs.alpha_min <= 0.0 {
        return full;
    }
    // alpha ≥ alpha_min ⇔ dᵀQd ≤ reach
    let reach = cutoffs.reach(s.opacity);
    if reach.is_nan() || reach < 0.0 {
        return None;
    }
    let (a, b, c) = (s.conic.x, s.conic.y, s.conic.z);
    let det = a * c - b * b;
    if det <= 0.0 || !det.is_finite() || !reach.is_finite() {
        return full;
    }
    let p_cut = -0.5 * reach - P_MARGIN;
    // the ellipse's bounding box: |dx| ≤ √(reach · Σxx), Σ = Q⁻¹; one pixel of margin
    let ex = (reach * c / det).sqrt() + 1.0;
    let ey = (reach * a / det).sqrt() + 1.0;
    let (u, v) = (s.uv.x - x0 as f32, s.uv.y - y0 as f32);
    let (lx, hx) = ((u - ex).ceil(), (u + ex).floor());
    let (ly, hy) = ((v - ey).ceil(), (v + ey).floor());
    if hx < 0.0 || hy < 0.0 || lx > (tw - 1) as f32 || ly > (th - 1) as f32 {
        return None;
    }
    Some((
        [
            lx.max(0.0) as u32,
            ly.max(0.0) as u32,
            (hx as u32).min(tw - 1),
            (hy as u32).min(th - 1),
        ],
        p_cut,
    ))
}

/// How much work a footprint rasterize did: splat–pixel pairs whose Gaussian weight was
/// evaluated, and those that blended (passed the alpha cut-off before saturation).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PairCounts {
    pub evaluated: u64,
    pub blended: u64,
}

/// [`super::rasterize`]'s output, by the footprint-bounded walk (same bands of tile rows).
pub fn rasterize(pass: Pass, width: u32, height: u32, out: &mut Rendered) -> PairCounts {
    let (tiles, background) = (pass.tiles, pass.background);
    out.reset(width, height);
    if width * height == 0 {
        return PairCounts::default();
    }
    let rows = band_rows(tiles.tiles_y, super::BANDS);
    std::thread::scope(|scope| {
        let handles: Vec<_> = out
            .bands_mut((rows * width) as usize)
            .enumerate()
            .map(|(b, band)| {
                let y_band = b as u32 * rows;
                scope.spawn(move || {
                    let mut counts = PairCounts::default();
                    let band_h = band.colour.len() as u32 / width;
                    for ty in (0..band_h).step_by(TILE as usize) {
                        for tx in (0..width).step_by(TILE as usize) {
                            let rect = TileRect::at(tiles, tx, y_band + ty, width, y_band + band_h);
                            let st = shade_tile(&pass, rect, &mut counts);
                            for ly in 0..rect.h {
                                for lx in 0..rect.w {
                                    let (p, o) = (
                                        (ly * TILE + lx) as usize,
                                        ((ty + ly) * width + tx + lx) as usize,
                                    );
                                    let px = &st.px[p];
                                    band.colour[o] = px.c + background * px.t;
                                    band.depth[o] = px.d;
                                    band.alpha[o] = 1.0 - px.t;
                                    band.final_t[o] = px.t;
                                    band.last[o] = st.last[p];
                                }
                            }
                        }
                    }
                    counts
                })
            })
            .collect();
        handles.into_iter().fold(PairCounts::default(), |total, h| {
            let c = h.join().expect("a rasterize band panicked");
            PairCounts {
                evaluated: total.evaluated + c.evaluated,
                blended: total.blended + c.blended,
            }
        })
    })
}

/// A tile of the image: its index in the tile lists and its pixel rectangle.
#[derive(Debug, Clone, Copy)]
struct TileRect {
    index: u32,
    x0: u32,
    y0: u32,
    w: u32,
    h: u32,
}

impl TileRect {
    /// The tile whose corner pixel is `(x0, y0)`, cut at column `width` and row `y_end`.
    fn at(tiles: &Tiles, x0: u32, y0: u32, width: u32, y_end: u32) -> TileRect {
        TileRect {
            index: (y0 / TILE) * tiles.tiles_x + x0 / TILE,
            x0,
            y0,
            w: TILE.min(width - x0),
            h: TILE.min(y_end - y0),
        }
    }
}

/// A tile's blending state, pixel `ly · TILE + lx`.
struct TileState {
    px: [Blending; TILE_PX],
    last: [u32; TILE_PX],
}

fn shade_tile(pass: &Pass, rect: TileRect, counts: &mut PairCounts) -> TileState {
    let (splats, tiles, cutoffs) = (pass.splats, pass.tiles, pass.cutoffs);
    let (tile, x0, y0, tw, th) = (rect.index, rect.x0, rect.y0, rect.w, rect.h);
    let mut st = TileState {
        px: [Blending::EMPTY; TILE_PX],
        last: [0; TILE_PX],
    };
    let mut done = [false; TILE_PX];
    let mut live = (tw * th) as usize;
    let (start, end) = tiles.ranges[tile as usize];
    for (k, &j) in tiles.lists[start as usize..end as usize].iter().enumerate() {
        let s = &splats[j as usize];
        let Some(([bx0, by0, bx1, by1], p_cut)) = footprint(s, cutoffs, x0, y0, tw, th) else {
            continue;
        };
        for ly in by0..=by1 {
            let dy = (y0 + ly) as f32 - s.uv.y;
            for lx in bx0..=bx1 {
                let p = (ly * TILE + lx) as usize;
                if done[p] {
                    continue;
                }
                counts.evaluated += 1;
                let dx = (x0 + lx) as f32 - s.uv.x;
                match blend(&mut st.px[p], s, dx, dy, cutoffs, p_cut) {
                    Blend::Skipped => {}
                    Blend::Blended => {
                        st.last[p] = k as u32 + 1;
                        counts.blended += 1;
                    }
                    Blend::Saturated => {
                        done[p] = true;
                        live -= 1;
                    }
                }
            }
        }
        if live == 0 {
            break;
        }
    }
    st
}

/// Per-band screen-space gradient sums, kept between calls so backward allocates nothing
/// once warm.
#[derive(Debug, Default)]
pub struct BackwardScratch {
    bands: Vec<Vec<SplatGrad>>,
}

/// [`super::backward`]'s gradients, by the footprint-bounded reverse walk. The bands' sums
/// are added in band order, as the reference does.
pub fn backward(
    g: &Gaussians,
    cam: &Camera,
    pass: Pass,
    rendered: &Rendered,
    dl: &PixelGrads,
    scratch: &mut BackwardScratch,
    grads: &mut Grads,
) {
    let (splats, tiles) = (pass.splats, pass.tiles);
    let (w, h) = (rendered.width, rendered.height);
    let rows = band_rows(tiles.tiles_y, super::BANDS);
    let n_bands = h.div_ceil(rows.max(1)) as usize;
    scratch.bands.resize_with(n_bands, Vec::new);
    for band in &mut scratch.bands {
        band.clear();
        band.resize(splats.len(), SplatGrad::default());
    }
    std::thread::scope(|scope| {
        for (b, sg) in scratch.bands.iter_mut().enumerate() {
            let (y_band, y_end) = (b as u32 * rows, ((b as u32 + 1) * rows).min(h));
            scope.spawn(move || {
                for ty in (y_band..y_end).step_by(TILE as usize) {
                    for tx in (0..w).step_by(TILE as usize) {
                        let rect = TileRect::at(tiles, tx, ty, w, y_end);
                        tile_backward(&pass, rendered, dl, rect, sg);
                    }
                }
            });
        }
    });
    sum_bands_and_chain(g, cam, splats, &mut scratch.bands, grads);
}

/// A tile's pixels back to front, each splat over its footprint; its tile sum is added to
/// `sg` once.
fn tile_backward(
    pass: &Pass,
    rendered: &Rendered,
    dl: &PixelGrads,
    rect: TileRect,
    sg: &mut [SplatGrad],
) {
    let (splats, tiles, background, cutoffs) =
        (pass.splats, pass.tiles, pass.background, pass.cutoffs);
    let (tile, x0, y0, tw, th) = (rect.index, rect.x0, rect.y0, rect.w, rect.h);
    let w = rendered.width;
    let mut px = [Unblending::default(); TILE_PX];
    let mut last = [0u32; TILE_PX];
    let mut max_last = 0u32;
    for ly in 0..th {
        for lx in 0..tw {
            let p = (ly * TILE + lx) as usize;
            let i = ((y0 + ly) * w + x0 + lx) as usize;
            px[p] = Unblending::new(rendered.final_t[i], dl.colour[i], dl.depth[i], background);
            last[p] = rendered.last[i];
            max_last = max_last.max(last[p]);
        }
    }
    let (start, _) = tiles.ranges[tile as usize];
    for k in (0..max_last).rev() {
        let j = tiles.lists[(start + k) as usize] as usize;
        let s = &splats[j];
        let Some(([bx0, by0, bx1, by1], p_cut)) = footprint(s, cutoffs, x0, y0, tw, th) else {
            continue;
        };
        let mut sum = SplatGrad::default();
        let mut touched = false;
        for ly in by0..=by1 {
            let dy = (y0 + ly) as f32 - s.uv.y;
            for lx in bx0..=bx1 {
                let p = (ly * TILE + lx) as usize;
                if k < last[p] {
                    let dx = (x0 + lx) as f32 - s.uv.x;
                    touched |= unblend(&mut px[p], s, dx, dy, cutoffs, p_cut, &mut sum);
                }
            }
        }
        if touched {
            sg[j].add(&sum);
        }
    }
}
