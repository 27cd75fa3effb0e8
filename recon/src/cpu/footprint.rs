//! The fast CPU path: rasterize and backward bounded by each splat's footprint in the tile.
//!
//! The reference ([`super::rasterize`], [`super::backward`]) walks a tile's whole
//! depth-ordered list for every pixel, although each splat covers a few pixels of it: in the
//! benchmark case only ~4.5 % of those pair evaluations blend. Here a tile keeps its 256
//! pixels' blending state and walks its list once, front to back; each splat visits only the
//! pixels of its opacity-aware box — where `opacity · exp(power)` can reach the alpha
//! cut-off — and the walk ends when every pixel of the tile is saturated. Backward walks the
//! same list once in reverse with the pixels' state, and each splat's screen-space gradient
//! is summed over the tile before it is written, once. Tiles go to the [`Pipeline`]'s
//! threads through a work queue ([`Threads::each`]); nothing a tile computes depends on which
//! thread computed it or when.
//!
//! Per pixel the same steps run in the same order as the reference — the one `blend` and
//! `unblend` both call; outside a box no pixel could pass the cut-off, and the box has a pixel
//! of margin — so the forward output is the reference's to the bit; backward differs only in
//! the order its sums are added.

use super::backward::{chain_all, unblend, PixelGrads, SplatGrad, Unblending};
use super::rasterize::{blend, Blend, Blending, Rendered, Tiles, TILE};
use super::threads::Threads;
use super::{Cutoffs, Pass, Projected};
use crate::gaussians::{Camera, Gaussians, Grads};
use std::sync::atomic::{AtomicU64, Ordering};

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

/// The fast path's buffers and thread count, kept between calls so that neither pass
/// allocates once warm: each tile's blending state (written by whichever thread shaded it,
/// copied into the image afterwards) and each tile-list entry's gradient sum (added per splat
/// in tile order afterwards). No result depends on the thread count.
#[derive(Debug)]
pub struct Pipeline {
    threads: Threads,
    tiles: Vec<TileState>,
    entries: Vec<SplatGrad>,
    totals: Vec<SplatGrad>,
}

impl Pipeline {
    pub fn new(threads: Threads) -> Self {
        Pipeline {
            threads,
            tiles: Vec::new(),
            entries: Vec::new(),
            totals: Vec::new(),
        }
    }

    /// [`super::rasterize`]'s output, by the footprint-bounded walk, a tile at a time.
    pub fn rasterize(
        &mut self,
        pass: Pass,
        width: u32,
        height: u32,
        out: &mut Rendered,
    ) -> PairCounts {
        let (tiles, background) = (pass.tiles, pass.background);
        out.reset(width, height);
        if width * height == 0 {
            return PairCounts::default();
        }
        let n = (tiles.tiles_x * tiles.tiles_y) as usize;
        self.tiles.resize_with(n, TileState::default);
        let (evaluated, blended) = (AtomicU64::new(0), AtomicU64::new(0));
        let shade = |(t, st): (usize, &mut TileState)| {
            let mut counts = PairCounts::default();
            shade_tile(
                &pass,
                TileRect::of(tiles, t as u32, width, height),
                st,
                &mut counts,
            );
            evaluated.fetch_add(counts.evaluated, Ordering::Relaxed);
            blended.fetch_add(counts.blended, Ordering::Relaxed);
        };
        self.threads
            .each(self.tiles[..n].iter_mut().enumerate(), shade);
        for (t, st) in self.tiles[..n].iter().enumerate() {
            let rect = TileRect::of(tiles, t as u32, width, height);
            for ly in 0..rect.h {
                for lx in 0..rect.w {
                    let (p, o) = (
                        (ly * TILE + lx) as usize,
                        ((rect.y0 + ly) * width + rect.x0 + lx) as usize,
                    );
                    let px = &st.px[p];
                    out.colour[o] = px.c + background * px.t;
                    out.depth[o] = px.d;
                    out.alpha[o] = 1.0 - px.t;
                    out.final_t[o] = px.t;
                    out.last[o] = st.last[p];
                }
            }
        }
        PairCounts {
            evaluated: evaluated.into_inner(),
            blended: blended.into_inner(),
        }
    }

    /// [`super::backward`]'s gradients, by the footprint-bounded reverse walk, a tile at a
    /// time. Each tile writes its splats' sums into its own entries of the tile lists; the
    /// entries are then added per splat in list order (tile order), whatever thread made them.
    pub fn backward(
        &mut self,
        g: &Gaussians,
        cam: &Camera,
        pass: Pass,
        rendered: &Rendered,
        dl: &PixelGrads,
        grads: &mut Grads,
    ) {
        let (splats, tiles) = (pass.splats, pass.tiles);
        let (w, h) = (rendered.width, rendered.height);
        self.entries.clear();
        self.entries.resize(tiles.lists.len(), SplatGrad::default());
        // each non-empty tile's entries, in tile order (a tile's range is where binning put
        // its list; the ranges do not overlap)
        let mut rest = &mut self.entries[..];
        let mut at = 0usize;
        let items = tiles
            .ranges
            .iter()
            .enumerate()
            .filter(|(_, &(a, b))| b > a)
            .map(move |(t, &(a, b))| {
                let (a, b) = (a as usize, b as usize);
                let (_, tail) = std::mem::take(&mut rest).split_at_mut(a - at);
                let (mine, tail) = tail.split_at_mut(b - a);
                (rest, at) = (tail, b);
                (t, mine)
            });
        let walk = |(t, entries): (usize, &mut [SplatGrad])| {
            tile_backward(
                &pass,
                rendered,
                dl,
                TileRect::of(tiles, t as u32, w, h),
                entries,
            );
        };
        self.threads.each(items, walk);
        self.totals.clear();
        self.totals.resize(splats.len(), SplatGrad::default());
        for (&j, e) in tiles.lists.iter().zip(&self.entries) {
            self.totals[j as usize].add(e);
        }
        chain_all(g, cam, splats, &self.totals, grads);
    }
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
    /// Tile `index` of a `width × height` image, cut at its edges.
    fn of(tiles: &Tiles, index: u32, width: u32, height: u32) -> TileRect {
        let (x0, y0) = (
            (index % tiles.tiles_x) * TILE,
            (index / tiles.tiles_x) * TILE,
        );
        TileRect {
            index,
            x0,
            y0,
            w: TILE.min(width - x0),
            h: TILE.min(height - y0),
        }
    }
}

/// A tile's blending state, pixel `ly · TILE + lx`.
#[derive(Debug, Clone)]
struct TileState {
    px: [Blending; TILE_PX],
    last: [u32; TILE_PX],
}

impl Default for TileState {
    fn default() -> Self {
        TileState {
            px: [Blending::EMPTY; TILE_PX],
            last: [0; TILE_PX],
        }
    }
}

fn shade_tile(pass: &Pass, rect: TileRect, st: &mut TileState, counts: &mut PairCounts) {
    let (splats, tiles, cutoffs) = (pass.splats, pass.tiles, pass.cutoffs);
    let (tile, x0, y0, tw, th) = (rect.index, rect.x0, rect.y0, rect.w, rect.h);
    st.px.fill(Blending::EMPTY);
    st.last.fill(0);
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
}

/// A tile's pixels back to front, each splat over its footprint; the splat's sum over the
/// tile is written to its entry (`entries[k]` for list entry k), once.
fn tile_backward(
    pass: &Pass,
    rendered: &Rendered,
    dl: &PixelGrads,
    rect: TileRect,
    entries: &mut [SplatGrad],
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
            entries[k as usize] = sum;
        }
    }
}
