//! Gradients per pyramid level and the 4×4×8 descriptor (OpenCV's `calcSIFTDescriptor`).
//!
//! OpenCV computes each sample's gradient inside every keypoint's window; the windows of a
//! frame's keypoints overlap many times over, so here a level's gradients (the same central
//! differences, magnitude and angle in degrees) are computed once per tile, the first time a
//! keypoint's window reaches it.

use crate::pyramid::Pyramid;
use crate::{Descriptor, Keypoint};

const D: usize = 4;
const N: usize = 8;
const DESCR_SCL_FCTR: f32 = 3.0;
const DESCR_MAG_THR: f32 = 0.2;
const INT_DESCR_FCTR: f32 = 512.0;
/// Largest descriptor window radius kept (a keypoint of σ 3.6 octave pixels needs 38).
const MAX_RADIUS: usize = 63;
/// Spatial cells of the histogram: the 4×4 of the descriptor and a border of one that the
/// interpolation spills into (dropped).
const CELLS: usize = (D + 2) * (D + 2);
/// One histogram: per cell, its orientation bins, one vector (the wrap from bin N − 1 to 0
/// made as a vote is cast, not after).
#[derive(Clone, Copy)]
#[repr(align(32))]
struct Hist([[f32; N]; CELLS]);

/// Row o: 1 in bin o. With [`TO_NEXT`], `ONE_HOT[o] + of · TO_NEXT[o]` is a sample's
/// orientation vote: 1 − of in bin o, of in bin o + 1 (mod N).
const ONE_HOT: [[f32; N]; N] = {
    let mut t = [[0f32; N]; N];
    let mut o = 0;
    while o < N {
        t[o][o] = 1.0;
        o += 1;
    }
    t
};
/// Row o: −1 in bin o, +1 in bin o + 1 (mod N).
const TO_NEXT: [[f32; N]; N] = {
    let mut t = [[0f32; N]; N];
    let mut o = 0;
    while o < N {
        t[o][o] = -1.0;
        t[o][(o + 1) % N] = 1.0;
        o += 1;
    }
    t
};

/// Partial histograms the samples vote into in turn, so that neighbouring samples (which
/// mostly vote into the same cells) do not wait on each other's adds through memory.
const PARTS: usize = 8;

/// The sum of the partial histograms, pairwise (adjacent pairs, then pairs of those, …),
/// reduced in place.
#[inline(always)]
fn sum_parts(parts: &mut [Hist; PARTS]) -> [[f32; N]; CELLS] {
    const { assert!(PARTS.is_power_of_two()) };
    let mut n = PARTS;
    while n > 1 {
        n /= 2;
        for k in 0..n {
            for c in 0..CELLS {
                for l in 0..N {
                    parts[k].0[c][l] = parts[2 * k].0[c][l] + parts[2 * k + 1].0[c][l];
                }
            }
        }
    }
    parts[0].0
}
/// A window row's samples are computed in whole vectors of this many.
const LANES: usize = 8;
/// Samples a window row can hold, rounded up to whole vectors.
const ROW: usize = 2 * MAX_RADIUS + 1 + LANES;
/// 0, 1, 2, …: a sample's offset along its row as a float, read rather than converted (an
/// integer-to-float conversion per lane does not vectorise).
const STEPS: [f32; ROW] = {
    let mut s = [0f32; ROW];
    let mut i = 0;
    while i < ROW {
        s[i] = i as f32;
        i += 1;
    }
    s
};

/// Magnitude and angle (degrees, [0, 360)) of one level; zero on the one-pixel border.
#[derive(Debug, Clone)]
pub struct LevelGradients {
    pub mag: Vec<f32>,
    pub ori: Vec<f32>,
}

/// One slot per octave and layer 1..=layers, filled lazily each frame in tiles of
/// [`TILE_H`] rows: only the tiles some keypoint's window reaches are computed. A level wider
/// than [`WHOLE_ROWS`] is cut into tiles [`TILE_W`] wide (at 640×480 the windows cover a
/// small part of the upsampled octave); a narrower one's tiles are whole rows, which its
/// windows mostly cover anyway and which cost one call each instead of several.
#[derive(Debug, Clone)]
pub struct Gradients {
    layers: usize,
    slots: Vec<LevelGradients>,
    /// Per slot: its tile width, its tiles across and its first flag in `done`.
    tiling: Vec<(usize, usize, usize)>,
    /// Per tile of every slot: computed this frame.
    done: Vec<bool>,
}

/// Tile width and height: a whole number of vectors across, a few rows down.
pub const TILE_W: usize = 64;
pub const TILE_H: usize = 16;
/// Levels up to this wide are tiled in whole rows (`vantage bench sift`: 64-wide tiles cost
/// 128² frames, whose widest level is 256, about 5 %).
pub const WHOLE_ROWS: usize = 256;

impl Gradients {
    pub fn new(p: &Pyramid, layers: usize) -> Self {
        let (mut slots, mut tiling) = (Vec::new(), Vec::new());
        let mut tiles = 0;
        for &(w, h) in &p.dims {
            for _ in 0..layers {
                slots.push(LevelGradients {
                    // a row's samples are read in whole vectors: LANES of slack at the end
                    mag: vec![0.0; w * h + LANES],
                    ori: vec![0.0; w * h + LANES],
                });
                let tile_w = if w <= WHOLE_ROWS { w.max(1) } else { TILE_W };
                let across = w.div_ceil(tile_w);
                tiling.push((tile_w, across, tiles));
                tiles += across * h.div_ceil(TILE_H);
            }
        }
        Gradients {
            layers,
            slots,
            tiling,
            done: vec![false; tiles],
        }
    }

    pub fn reset(&mut self) {
        self.done.fill(false);
    }

    /// The gradients of octave `o`, layer `layer` (1..=layers), computed this frame over at
    /// least the square of `radius` round `(r, c)` (the border pixels stay zero; a window
    /// row's vector slack past the square may hold another frame's values, which its
    /// reader weights by zero).
    pub fn window(
        &mut self,
        img: &[f32],
        o: usize,
        layer: usize,
        (w, h): (usize, usize),
        (r, c): (usize, usize),
        radius: usize,
    ) -> &LevelGradients {
        let slot = o * self.layers + layer - 1;
        let (tile_w, across, first) = self.tiling[slot];
        let g = &mut self.slots[slot];
        let (ty0, ty1) = (
            r.saturating_sub(radius) / TILE_H,
            (r + radius).min(h - 1) / TILE_H,
        );
        let (tx0, tx1) = (
            c.saturating_sub(radius) / tile_w,
            (c + radius).min(w - 1) / tile_w,
        );
        for ty in ty0..=ty1 {
            for tx in tx0..=tx1 {
                let done = &mut self.done[first + ty * across + tx];
                if *done {
                    continue;
                }
                *done = true;
                // the tile's columns, one more each side for the differences (the function
                // leaves its slice's first and last alone: the level's border, or a
                // neighbour tile's)
                let (a, b) = (
                    (tx * tile_w).saturating_sub(1),
                    ((tx + 1) * tile_w + 1).min(w),
                );
                for y in (ty * TILE_H).max(1)..((ty + 1) * TILE_H).min(h - 1) {
                    let row = |y: usize| &img[y * w + a..y * w + b];
                    let k = y * w;
                    gradient_row(
                        row(y - 1),
                        row(y),
                        row(y + 1),
                        &mut g.mag[k + a..k + b],
                        &mut g.ori[k + a..k + b],
                    );
                }
            }
        }
        &self.slots[slot]
    }
}

crate::simd::dispatch! {
    /// Central differences of one row (`dy` up minus down, OpenCV's sign), as magnitude and
    /// angle; the row's first and last pixels are left alone.
    fn gradient_row(up: &[f32], mid: &[f32], down: &[f32], mag: &mut [f32], ori: &mut [f32]) {
        let w = mid.len();
        if w < 3 {
            return;
        }
        let (mag, ori) = (&mut mag[1..w - 1], &mut ori[1..w - 1]);
        let (right, left) = (&mid[2..], &mid[..w - 2]);
        let (up, down) = (&up[1..w - 1], &down[1..w - 1]);
        for i in 0..w - 2 {
            let dx = right[i] - left[i];
            let dy = up[i] - down[i];
            mag[i] = (dx * dx + dy * dy).sqrt();
            ori[i] = atan2_deg(dy, dx);
        }
    }
}

const RAD: f32 = 180.0 / std::f32::consts::PI;

/// `atan2(y, x)` in degrees in [0, 360), within 1e-3° (a minimax polynomial on [0, 1] and
/// octant reduction, branch-free so a row of them vectorises; OpenCV's `fastAtan2` is within
/// 0.3°). `atan2_deg(0, 0)` is 0.
#[inline(always)]
pub fn atan2_deg(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let (lo, hi) = (ax.min(ay), ax.max(ay));
    let t = lo / hi.max(f32::MIN_POSITIVE);
    let t2 = t * t;
    let p = t
        * (0.999_977_26
            + t2 * (-0.332_623_47
                + t2 * (0.193_543_46
                    + t2 * (-0.116_432_87 + t2 * (0.052_653_32 + t2 * -0.011_721_2)))));
    let mut a = if ay > ax { 90.0 - p * RAD } else { p * RAD };
    a = if x < 0.0 { 180.0 - a } else { a };
    a = if y < 0.0 { 360.0 - a } else { a };
    if a >= 360.0 {
        a - 360.0
    } else {
        a
    }
}

/// `floor` for |v| < 2³¹ without a libm call (x86-64's baseline has no `roundps`).
#[inline(always)]
pub fn floor_i(v: f32) -> i32 {
    let t = v as i32;
    t - ((t as f32) > v) as i32
}

crate::simd::dispatch! {
    /// The descriptor of `kp` on its level's gradients `g` (`w × h`, the level's octave).
    pub fn describe(kp: &Keypoint, g: &LevelGradients, w: usize, h: usize) -> Descriptor {
        let Window {
            pt_x,
            pt_y,
            radius,
            hist_width,
            ori,
        } = Window::of(kp, w, h);
        let (sin_t, cos_t) = ori.to_radians().sin_cos();
        let bins_per_deg = N as f32 / 360.0;
        let exp_scale = -1.0 / (D as f32 * D as f32 * 0.5);
        let (cos_t, sin_t) = (cos_t / hist_width, sin_t / hist_width);
        // the window weight is radial, so it factors: exp(-(i²+j²)·s/hw²) = e(i)·e(j)
        let mut e = [0f32; ROW];
        let inv_hw2 = 1.0 / (hist_width * hist_width);
        // symmetric about the centre: half the exponentials
        for d in 0..=radius {
            let v = ((d * d) as f32 * inv_hw2 * exp_scale).exp();
            (e[radius + d], e[radius - d]) = (v, v);
        }
        let mut hists = [Hist([[0f32; N]; CELLS]); PARTS];
        // per sample: its four cells' weights (magnitude × window × spatial interpolation),
        // its orientation bin's fraction, and first cell × N + orientation bin
        let mut weights = [[0f32; ROW]; 4];
        let mut fracs = [0f32; ROW];
        let mut cells = [0u32; ROW];
        let r = radius as isize;
        let half = (D / 2) as f32 - 0.5;
        let (inv_cos, inv_sin) = (1.0 / cos_t, 1.0 / sin_t);
        for i in -r..=r {
            let y = pt_y + i;
            if y <= 0 || y >= h as isize - 1 {
                continue;
            }
            // the j for which both bins are inside (−1, D): four linear bounds on j
            // (a bound one ulp off is harmless: the range keeps a sample of margin at each end
            // and the exact test below decides)
            let (mut lo, mut hi) = (-r as f32, r as f32);
            for (slope, inv, offset) in [
                (cos_t, inv_cos, -(i as f32) * sin_t),
                (sin_t, inv_sin, i as f32 * cos_t),
            ] {
                // −1 < slope·j + offset + half < D
                let (a, b) = (-1.0 - half - offset, D as f32 - half - offset);
                if slope.abs() < 1e-12 {
                    if !(a < 0.0 && 0.0 < b) {
                        lo = 1.0;
                        hi = 0.0;
                    }
                } else {
                    let (p, q) = (a * inv, b * inv);
                    lo = lo.max(p.min(q));
                    hi = hi.min(p.max(q));
                }
            }
            let j0 = (floor_i(lo) as isize).max(-r).max(1 - pt_x);
            let j1 = ((floor_i(hi) + 1) as isize)
                .min(r)
                .min(w as isize - 2 - pt_x);
            if j1 < j0 {
                continue;
            }
            // per sample (vectorised, branch-free): its first cell and orientation bin, the four
            // cells' weights and the orientation fraction; then the votes, a whole cell's
            // orientation vector at a time, into one of the partial histograms in turn
            let n = (j1 - j0 + 1) as usize;
            // whole vectors: the samples past n (the gradients' slack or the next pixels) vote 0
            let nv = n.div_ceil(LANES) * LANES;
            let k0 = y as usize * w + (pt_x + j0) as usize;
            let (mags, oris) = (&g.mag[k0..k0 + nv], &g.ori[k0..k0 + nv]);
            let ew = &e[(j0 + r) as usize..(j0 + r) as usize + nv];
            let ei = e[(i + r) as usize];
            let (jf0, fi) = (j0 as f32, i as f32);
            let cells = &mut cells[..nv];
            for t in 0..nv {
                let j = jf0 + STEPS[t];
                let rbin = j * sin_t + fi * cos_t + half;
                let cbin = j * cos_t - fi * sin_t + half;
                let o = (oris[t] - ori) * bins_per_deg;
                let obin = if o < 0.0 { o + N as f32 } else { o };
                // the interval is computed in floats: the exact test for its ends zeroes the votes
                let inside = rbin > -1.0 && rbin < D as f32 && cbin > -1.0 && cbin < D as f32 && t < n;
                let m = mags[t] * ei * ew[t];
                let mag = if inside { m } else { 0.0 };
                let (rbin, cbin) = if inside { (rbin, cbin) } else { (0.0, 0.0) };
                // floors in floats (one rounding instruction each in the SIMD builds) and one
                // conversion, of the cell index
                let (r0, c0, o0) = (rbin.floor(), cbin.floor(), obin.floor());
                let (rf, cf, of) = (rbin - r0, cbin - c0, obin - o0);
                let o0 = if o0 >= N as f32 { o0 - N as f32 } else { o0 };
                let v_r1 = mag * rf;
                let v_r0 = mag - v_r1;
                let v_rc11 = v_r1 * cf;
                let v_rc01 = v_r0 * cf;
                weights[0][t] = v_r0 - v_rc01;
                weights[1][t] = v_rc01;
                weights[2][t] = v_r1 - v_rc11;
                weights[3][t] = v_rc11;
                fracs[t] = of;
                let cell = ((r0 + 1.0) * (D + 2) as f32 + c0 + 1.0) * N as f32 + o0;
                // SAFETY: a small whole number: r0 and c0 are in [−1, D − 1], o0 in [0, N − 1]
                cells[t] = unsafe { cell.to_int_unchecked::<i32>() } as u32;
            }
            // whole runs of PARTS samples, one into each partial histogram (a run's part is a
            // constant offset), then what is left of the row, each into its part of a run:
            // the same votes in the same order; the samples past n (which vote 0) are skipped
            const { assert!(LANES.is_multiple_of(PARTS)) };
            let [w0, w1, w2, w3] = &weights;
            let whole = n / PARTS * PARTS;
            let runs = cells[..whole]
                .chunks_exact(PARTS)
                .zip(fracs[..whole].chunks_exact(PARTS))
                .zip(w0[..whole].chunks_exact(PARTS).zip(w1[..whole].chunks_exact(PARTS)))
                .zip(w2[..whole].chunks_exact(PARTS).zip(w3[..whole].chunks_exact(PARTS)));
            for (((cells, fracs), (w0, w1)), (w2, w3)) in runs {
                for (t, hist) in hists.iter_mut().enumerate() {
                    vote(hist, cells[t], fracs[t], [w0[t], w1[t], w2[t], w3[t]]);
                }
            }
            for (t, hist) in (whole..n).zip(hists.iter_mut()) {
                vote(hist, cells[t], fracs[t], [w0[t], w1[t], w2[t], w3[t]]);
            }
        }
        finish(sum_parts(&mut hists))
    }
}

/// One sample's votes: `ws` (its four cells' weights) times its orientation vector (1 − `of`
/// in bin `o0` and `of` in the next, wrapped), added to the 2 × 2 cells from `idx` (first
/// cell × N + o0) on.
#[inline(always)]
fn vote(hist: &mut Hist, idx: u32, of: f32, ws: [f32; 4]) {
    let idx = idx as usize;
    // the min (a no-op: cells are at most (D + 1) · (D + 2) − 2) lets the compiler see that
    // the sample's cells lie inside the histogram, and check nothing per vote
    let (cell, o0) = ((idx / N).min(CELLS - (D + 4)), idx % N);
    // two table rows and one multiply-add
    let (first, step) = (&ONE_HOT[o0], &TO_NEXT[o0]);
    let ov: [f32; N] = std::array::from_fn(|l| step[l] * of + first[l]);
    let block = &mut hist.0[cell..cell + D + 4];
    for (wk, at) in ws.into_iter().zip([0, 1, D + 2, D + 3]) {
        let bins = &mut block[at];
        for l in 0..N {
            bins[l] += ov[l] * wk;
        }
    }
}

/// Where a keypoint's descriptor window lies on its level.
struct Window {
    /// The keypoint's pixel on the level.
    pt_x: isize,
    pt_y: isize,
    radius: usize,
    hist_width: f32,
    /// The keypoint's angle as OpenCV's descriptor uses it, degrees.
    ori: f32,
}

impl Window {
    fn of(kp: &Keypoint, w: usize, h: usize) -> Self {
        // back into the octave's pixels
        let scale = 2f32.powi(-kp.octave);
        let scl = kp.size * scale * 0.5;
        let mut ori = 360.0 - kp.angle;
        if (ori - 360.0).abs() < f32::EPSILON {
            ori = 0.0;
        }
        let hist_width = DESCR_SCL_FCTR * scl;
        let radius = ((hist_width * std::f32::consts::SQRT_2 * (D as f32 + 1.0) * 0.5).round()
            as usize)
            .min(MAX_RADIUS)
            .min(((w * w + h * h) as f64).sqrt() as usize);
        Window {
            pt_x: (kp.x * scale).round() as isize,
            pt_y: (kp.y * scale).round() as isize,
            radius,
            hist_width,
            ori,
        }
    }
}

/// The square on its level that `kp`'s descriptor reads: centre `(row, column)` and radius.
pub fn window_of(kp: &Keypoint, w: usize, h: usize) -> ((usize, usize), usize) {
    let win = Window::of(kp, w, h);
    let clamp = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    ((clamp(win.pt_y, h), clamp(win.pt_x, w)), win.radius)
}

/// The descriptor from its `(D+2)×(D+2)` cells of `N` bins: the inner 4×4, the 0.2 clamp
/// and the scale to 0–255.
#[inline(always)]
fn finish(hist: [[f32; N]; CELLS]) -> Descriptor {
    let mut dst = [0f32; D * D * N];
    for i in 0..D {
        for j in 0..D {
            let cell = (i + 1) * (D + 2) + (j + 1);
            dst[(i * D + j) * N..(i * D + j + 1) * N].copy_from_slice(&hist[cell]);
        }
    }
    let nrm2: f32 = dst.iter().map(|v| v * v).sum();
    let thr = nrm2.sqrt() * DESCR_MAG_THR;
    let mut nrm2 = 0.0;
    for v in dst.iter_mut() {
        *v = v.min(thr);
        nrm2 += *v * *v;
    }
    let k = INT_DESCR_FCTR / nrm2.sqrt().max(f32::EPSILON);
    for v in dst.iter_mut() {
        *v = (*v * k).round().clamp(0.0, 255.0);
    }
    dst
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A window's tiles hold the level's gradients over the whole square asked for (edges
    /// and corners included), as full rows give them, on a level tiled in whole rows and on
    /// one cut into narrower tiles; a second frame recomputes them.
    #[test]
    fn tiles_give_the_whole_levels_gradients_over_each_window() {
        for w in [150usize, WHOLE_ROWS + 2 * TILE_W + 6] {
            tiles_match_full_rows(w, 70);
        }
    }

    fn tiles_match_full_rows(w: usize, h: usize) {
        let mut rng = crate::rng::Rng::new(3);
        let mut p = Pyramid::new(&crate::Params::default(), w / 2, h / 2);
        let mut grads = Gradients::new(&p, 3);
        for frame in 0..2 {
            let img: Vec<f32> = (0..w * h).map(|_| (rng.next_u64() % 256) as f32).collect();
            p.gauss[1].copy_from_slice(&img);
            grads.reset();
            // the whole level in full rows, one call each
            let (mut mag, mut ori) = (vec![0f32; w * h], vec![0f32; w * h]);
            for y in 1..h - 1 {
                let row = |y: usize| &img[y * w..(y + 1) * w];
                let k = y * w..(y + 1) * w;
                gradient_row(
                    row(y - 1),
                    row(y),
                    row(y + 1),
                    &mut mag[k.clone()],
                    &mut ori[k],
                );
            }
            for (r, c, radius) in [
                (0, 0, 5),
                (h - 1, w - 1, 9),
                (h / 2, w / 2, 20),
                (3, w - 10, 40),
            ] {
                let g = grads.window(&p.gauss[1], 0, 1, (w, h), (r, c), radius);
                for y in r.saturating_sub(radius)..(r + radius + 1).min(h) {
                    for x in c.saturating_sub(radius)..(c + radius + 1).min(w) {
                        let k = y * w + x;
                        assert_eq!(
                            (g.mag[k], g.ori[k]),
                            (mag[k], ori[k]),
                            "frame {frame}, pixel ({x}, {y}) of the window round ({c}, {r})"
                        );
                    }
                }
            }
        }
    }

    /// The gradients of a whole `w × h` level holding `img` (octave 0, layer 1).
    fn level_gradients(img: &[f32], w: usize, h: usize) -> LevelGradients {
        let mut p = Pyramid::new(&crate::Params::default(), w / 2, h / 2);
        p.gauss[1].copy_from_slice(img);
        let mut grads = Gradients::new(&p, 3);
        let g = grads.window(&p.gauss[1], 0, 1, (w, h), (h / 2, w / 2), w.max(h));
        g.clone()
    }

    /// Generated keypoints anywhere on a level (edges, every angle, small and large sizes):
    /// never out of bounds, values in 0–255.
    #[test]
    fn any_keypoint_on_a_level_describes_without_panicking() {
        let (w, h) = (48usize, 40usize);
        let mut rng = crate::rng::Rng::new(7);
        let mut unit = || (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
        let img: Vec<f32> = (0..w * h).map(|_| unit() * 255.0).collect();
        let g = level_gradients(&img, w, h);
        for i in 0..20_000 {
            let kp = Keypoint {
                x: unit() * (w as f32 - 1.0) / 2.0,
                y: unit() * (h as f32 - 1.0) / 2.0,
                size: 0.5 + unit() * 12.0,
                angle: if i % 7 == 0 {
                    (i % 4) as f32 * 90.0
                } else {
                    unit() * 360.0
                },
                response: 1.0,
                octave: -1,
                layer: 1,
            };
            let d = describe(&kp, &g, w, h);
            assert!(d.iter().all(|v| (0.0..=255.0).contains(v)), "{kp:?}");
        }
    }

    /// OpenCV's loop as it is written: every sample of the square window, one histogram,
    /// the window weight as one `exp`.
    fn plain_descriptor(kp: &Keypoint, g: &LevelGradients, w: usize, h: usize) -> Descriptor {
        let scale = 2f32.powi(-kp.octave);
        let scl = kp.size * scale * 0.5;
        let ori = if (360.0 - kp.angle - 360.0).abs() < f32::EPSILON {
            0.0
        } else {
            360.0 - kp.angle
        };
        let (cx, cy) = (
            (kp.x * scale).round() as isize,
            (kp.y * scale).round() as isize,
        );
        let hw = DESCR_SCL_FCTR * scl;
        let radius = ((hw * std::f32::consts::SQRT_2 * (D as f32 + 1.0) * 0.5).round() as isize)
            .min(MAX_RADIUS as isize);
        let (sin_t, cos_t) = ori.to_radians().sin_cos();
        let (sin_t, cos_t) = (sin_t / hw, cos_t / hw);
        let mut hist = [[0f32; N]; CELLS];
        for i in -radius..=radius {
            for j in -radius..=radius {
                let r_rot = j as f32 * sin_t + i as f32 * cos_t;
                let c_rot = j as f32 * cos_t - i as f32 * sin_t;
                let (rbin, cbin) = (r_rot + D as f32 / 2.0 - 0.5, c_rot + D as f32 / 2.0 - 0.5);
                let (y, x) = (cy + i, cx + j);
                let inside = rbin > -1.0 && rbin < D as f32 && cbin > -1.0 && cbin < D as f32;
                if !inside || y <= 0 || y >= h as isize - 1 || x <= 0 || x >= w as isize - 1 {
                    continue;
                }
                let k = y as usize * w + x as usize;
                let weight = ((i * i + j * j) as f32 / (hw * hw) * -(2.0 / 16.0)).exp();
                let mag = g.mag[k] * weight;
                let obin = ((g.ori[k] - ori) * (N as f32 / 360.0)).rem_euclid(N as f32);
                let (r0, c0, o0) = (rbin.floor(), cbin.floor(), obin.floor());
                let (rf, cf, of) = (rbin - r0, cbin - c0, obin - o0);
                for (dr, wr) in [(0, 1.0 - rf), (1, rf)] {
                    for (dc, wc) in [(0, 1.0 - cf), (1, cf)] {
                        for (dk, wo) in [(0, 1.0 - of), (1, of)] {
                            let cell = (r0 as i32 + 1 + dr) as usize * (D + 2)
                                + (c0 as i32 + 1 + dc) as usize;
                            hist[cell][(o0 as usize + dk) % N] += mag * wr * wc * wo;
                        }
                    }
                }
            }
        }
        finish(hist)
    }

    /// The vectorised descriptor against the plain loop, on generated keypoints of a noisy
    /// level: the same to within one unit of 0–255 (the sums run in another order and the
    /// window weight is factored).
    #[test]
    fn the_fast_descriptor_is_the_plain_loop() {
        let (w, h) = (96usize, 80usize);
        let mut rng = crate::rng::Rng::new(11);
        let mut unit = || (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
        let img: Vec<f32> = (0..w * h)
            .map(|i| 128.0 + 60.0 * ((i % w) as f32 * 0.3).sin() + unit() * 60.0)
            .collect();
        let g = level_gradients(&img, w, h);
        let (mut entries, mut equal, mut worst) = (0usize, 0usize, 0f32);
        for _ in 0..500 {
            let kp = Keypoint {
                x: (4.0 + unit() * (w as f32 - 8.0)) / 2.0,
                y: (4.0 + unit() * (h as f32 - 8.0)) / 2.0,
                size: 1.5 + unit() * 6.0,
                angle: unit() * 360.0,
                response: 1.0,
                octave: -1,
                layer: 1,
            };
            let (fast, plain) = (describe(&kp, &g, w, h), plain_descriptor(&kp, &g, w, h));
            for (a, b) in fast.iter().zip(&plain) {
                entries += 1;
                equal += (a == b) as usize;
                worst = worst.max((a - b).abs());
            }
        }
        assert!(worst <= 1.0, "an entry differs by {worst}");
        assert!(
            equal as f32 >= 0.99 * entries as f32,
            "{equal} of {entries} equal"
        );
    }

    #[test]
    fn atan2_deg_is_within_a_thousandth_of_a_degree() {
        for i in 0..3600 {
            let a = (i as f32 * 0.1).to_radians();
            for r in [0.01f32, 1.0, 300.0] {
                let (y, x) = (r * a.sin(), r * a.cos());
                let want = y.atan2(x).to_degrees().rem_euclid(360.0);
                let got = atan2_deg(y, x);
                let diff = (got - want).abs().min(360.0 - (got - want).abs());
                assert!(diff < 1e-3, "{i}: {got} vs {want}");
            }
        }
    }
}
