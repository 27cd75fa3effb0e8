//! Separable Gaussian blur on f32 images with OpenCV's kernel (size `round(8σ + 1) | 1`,
//! normalised in f64) and border (`BORDER_REFLECT_101`), in one pass down the image through
//! a ring of horizontally filtered rows. The sums of a block of outputs are written as
//! plain multiply-adds so the compiler vectorises them; on x86-64 the same code is compiled
//! again for AVX2 with FMA and for AVX-512 and chosen at run time (`simd::dispatch`).

use crate::simd::mul_add;

/// The kernel `cv::getGaussianKernel(round(8σ+1)|1, σ)` gives.
pub fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    let n = (((sigma as f64) * 8.0 + 1.0).round() as usize) | 1;
    let mid = (n - 1) as f64 / 2.0;
    let s2 = 2.0 * sigma as f64 * sigma as f64;
    let raw: Vec<f64> = (0..n)
        .map(|i| (-((i as f64 - mid).powi(2)) / s2).exp())
        .collect();
    let sum: f64 = raw.iter().sum();
    raw.iter().map(|v| (v / sum) as f32).collect()
}

/// `BORDER_REFLECT_101`: …, 2, 1 | 0, 1, 2, …, n−1 | n−2, …, for any offset.
pub fn reflect101(mut i: isize, n: usize) -> usize {
    let n = n as isize;
    if n == 1 {
        return 0;
    }
    loop {
        if i < 0 {
            i = -i;
        } else if i >= n {
            i = 2 * n - 2 - i;
        } else {
            return i as usize;
        }
    }
}

/// Output columns summed at once: eight AVX2 registers of sums, enough independent chains
/// of adds to keep both floating-point ports busy.
const BLOCK: usize = 64;

/// Scratch for [`pump`], sized for the widest image and the largest
/// kernel.
#[derive(Debug, Clone)]
pub struct Blur {
    /// The row being filtered horizontally, reflected `r` samples past each end.
    padded: Vec<f32>,
    /// Per pair of taps, the offsets in a ring of the two rows the vertical pass reads.
    rows: Vec<(usize, usize)>,
    /// The offsets in a ring of the `2r + 2` rows that two output rows read together.
    lines: Vec<usize>,
}

/// How far one image's blur has gone: the source rows filtered into its ring, and the rows
/// of the result written.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Progress {
    pub filtered: usize,
    pub done: usize,
}

/// The ring a blur of `width`-wide images with `taps` taps needs: its last rows filtered
/// horizontally (one more than the kernel has taps, so that two output rows are summed
/// together, or the image rows), row `y` in slot `y % slots`.
pub fn ring_for(width: usize, taps: usize) -> Vec<f32> {
    vec![0.0; width * (taps + 1)]
}

impl Blur {
    pub fn new(max_width: usize, max_taps: usize) -> Self {
        Blur {
            padded: vec![0.0; max_width + max_taps],
            rows: vec![(0, 0); max_taps / 2],
            lines: vec![0; max_taps + 1],
        }
    }

    /// `dst = kernel ⊛ src` over a `w × h` image, in one go (allocates its ring).
    #[cfg(test)]
    pub fn run(&mut self, src: &[f32], dst: &mut [f32], w: usize, h: usize, kernel: &[f32]) {
        let mut ring = ring_for(w, kernel.len());
        let mut at = Progress::default();
        pump(self, &mut ring, &mut at, src, h, h, dst, w, h, kernel);
    }
}

crate::simd::dispatch! {
    /// Goes on with a blur of a `w × h` image down the image (`at`, its `ring`:
    /// [`ring_for`]) as far as the source's first `ready` rows allow, writing at most the
    /// result's first `until` rows. A pyramid level is blurred this way while the one
    /// before it is being written, so that each row is read again while it is still in the
    /// cache.
    ///
    /// Each source row is filtered horizontally into the ring as soon as the
    /// next output row needs it, and each output row is summed from the ring's rows, so the
    /// intermediate image never leaves the cache (a whole intermediate image made the vertical
    /// pass wait on memory). `FAST`: a SIMD build (the inner loops fuse their multiply-adds).
    #[allow(clippy::too_many_arguments)]
    pub fn pump(
        b: &mut Blur,
        ring: &mut [f32],
        at: &mut Progress,
        src: &[f32],
        ready: usize,
        until: usize,
        dst: &mut [f32],
        w: usize,
        h: usize,
        k: &[f32],
    ) {
        let r = k.len() / 2;
        // every row two windows need is among the last 2r + 2 filtered (or all of them)
        let slots = (2 * r + 2).min(h);
        let ring = &mut ring[..slots * w];
        let (rows, lines) = (&mut b.rows[..r], &mut b.lines[..2 * r + 2]);
        let end = until.min(h);
        // the two-row vertical pass's block: 64 columns where the AVX-512 build runs (each
        // row's four 16-lane sums and the two rows it carries fit its 32 registers), 16
        // elsewhere (at 64, AVX2 would need 32 of its 16 and spill: 6 % slower at 640×480)
        #[cfg(target_arch = "x86_64")]
        let wide = FAST && crate::simd::avx512_runs();
        #[cfg(not(target_arch = "x86_64"))]
        let wide = false;
        while at.done < end {
            let y = at.done;
            // two rows at once where both windows are ready; one alone only as the last row
            // asked for (a row whose window is ready waits for the next one's otherwise)
            let pair = y + 1 < end;
            let last = (y + r + pair as usize).min(h - 1);
            if last >= ready {
                return;
            }
            while at.filtered <= last {
                let (next, slot) = (at.filtered, at.filtered % slots);
                horizontal::<FAST>(
                    &src[next * w..(next + 1) * w],
                    &mut b.padded,
                    &mut ring[slot * w..(slot + 1) * w],
                    k,
                );
                at.filtered += 1;
            }
            let pos = |row: isize| reflect101(row, h) % slots * w;
            if pair {
                for (j, line) in lines.iter_mut().enumerate() {
                    *line = pos(y as isize + j as isize - r as isize);
                }
                let (top, bottom) = dst[y * w..(y + 2) * w].split_at_mut(w);
                // blocks of 64 outputs (AVX-512), then 16, 4 and 1 for what is left of the row
                let mut x = 0;
                if wide {
                    x = vertical2::<FAST, BLOCK>(ring, lines, k, top, bottom, x);
                }
                x = vertical2::<FAST, 16>(ring, lines, k, top, bottom, x);
                x = vertical2::<FAST, 4>(ring, lines, k, top, bottom, x);
                vertical2::<FAST, 1>(ring, lines, k, top, bottom, x);
                at.done += 2;
                continue;
            }
            for (t, pair) in rows.iter_mut().enumerate() {
                *pair = (
                    pos(y as isize + t as isize - r as isize),
                    pos(y as isize + r as isize - t as isize),
                );
            }
            let centre = &ring[pos(y as isize)..][..w];
            let out = &mut dst[y * w..(y + 1) * w];
            let mut x = vertical::<FAST, BLOCK>(ring, rows, centre, k, out, 0);
            x = vertical::<FAST, 16>(ring, rows, centre, k, out, x);
            x = vertical::<FAST, 4>(ring, rows, centre, k, out, x);
            vertical::<FAST, 1>(ring, rows, centre, k, out, x);
            at.done += 1;
        }
    }
}

/// Two rows of the vertical pass from `x` on, as [`vertical`] sums each (the same operations
/// in the same order, so the same values), `B` outputs of each at a time. `lines`: the ring
/// offsets of the `2r + 2` rows they read, from `y − r` to `y + 1 + r`. A row loaded once
/// serves both sums — row `y`'s pair `t` is `(t, 2r − t)` and row `y + 1`'s is
/// `(t + 1, 2r + 1 − t)` — so each output costs about half the loads, the pass's limit.
#[inline(always)]
fn vertical2<const FAST: bool, const B: usize>(
    ring: &[f32],
    lines: &[usize],
    k: &[f32],
    top: &mut [f32],
    bottom: &mut [f32],
    mut x: usize,
) -> usize {
    let (w, r) = (top.len(), k.len() / 2);
    while x + B <= w {
        let row = |j: usize| -> [f32; B] { ring[lines[j] + x..][..B].try_into().unwrap() };
        let (c0, c1) = (row(r), row(r + 1));
        let mut acc0: [f32; B] = std::array::from_fn(|l| k[r] * c0[l]);
        let mut acc1: [f32; B] = std::array::from_fn(|l| k[r] * c1[l]);
        // lo: row t (row y's first of pair t); hi: row 2r + 1 − t (row y + 1's second)
        let (mut lo, mut hi) = (row(0), row(2 * r + 1));
        for (t, &kt) in k[..r].iter().enumerate() {
            let (lo_next, hi_next) = (row(t + 1), row(2 * r - t));
            for l in 0..B {
                acc0[l] = mul_add::<FAST>(kt, lo[l] + hi_next[l], acc0[l]);
                acc1[l] = mul_add::<FAST>(kt, lo_next[l] + hi[l], acc1[l]);
            }
            (lo, hi) = (lo_next, hi_next);
        }
        top[x..x + B].copy_from_slice(&acc0);
        bottom[x..x + B].copy_from_slice(&acc1);
        x += B;
    }
    x
}

/// The outputs from `x` on of one row of the vertical pass, `B` at a time while a whole block
/// is left; returns where it stopped. Per block, one multiply-add per pair of taps (the
/// kernel is symmetric), the block's sums in registers.
#[inline(always)]
fn vertical<const FAST: bool, const B: usize>(
    ring: &[f32],
    rows: &[(usize, usize)],
    centre: &[f32],
    k: &[f32],
    out: &mut [f32],
    mut x: usize,
) -> usize {
    let (w, r) = (out.len(), k.len() / 2);
    while x + B <= w {
        let mut acc = [0f32; B];
        let c = &centre[x..x + B];
        for l in 0..B {
            acc[l] = k[r] * c[l];
        }
        for (t, &(ya, yb)) in rows.iter().enumerate() {
            let (a, c) = (&ring[ya + x..ya + x + B], &ring[yb + x..yb + x + B]);
            for l in 0..B {
                acc[l] = mul_add::<FAST>(k[t], a[l] + c[l], acc[l]);
            }
        }
        out[x..x + B].copy_from_slice(&acc);
        x += B;
    }
    x
}

/// One row filtered horizontally: copied once with its reflected ends into `padded`, then
/// summed in blocks as [`vertical`] does, every block reading `padded` where it lies.
#[inline(always)]
fn horizontal<const FAST: bool>(row: &[f32], padded: &mut [f32], out: &mut [f32], k: &[f32]) {
    let (w, r) = (row.len(), k.len() / 2);
    let p = &mut padded[..w + 2 * r];
    p[r..r + w].copy_from_slice(row);
    for i in 0..r {
        p[r - 1 - i] = row[reflect101(-1 - i as isize, w)];
        p[r + w + i] = row[reflect101((w + i) as isize, w)];
    }
    let p = &*p;
    let mut x = horizontal_blocks::<FAST, BLOCK>(p, out, k, 0);
    x = horizontal_blocks::<FAST, 16>(p, out, k, x);
    x = horizontal_blocks::<FAST, 4>(p, out, k, x);
    horizontal_blocks::<FAST, 1>(p, out, k, x);
}

/// The outputs from `x` on, `B` at a time while a whole block is left (`p`: the padded row).
#[inline(always)]
fn horizontal_blocks<const FAST: bool, const B: usize>(
    p: &[f32],
    out: &mut [f32],
    k: &[f32],
    mut x: usize,
) -> usize {
    let (w, r) = (out.len(), k.len() / 2);
    while x + B <= w {
        let q = &p[x..x + B + 2 * r];
        let mut acc = [0f32; B];
        let centre = &q[r..r + B];
        for l in 0..B {
            acc[l] = k[r] * centre[l];
        }
        for t in 0..r {
            let (a, c) = (&q[t..t + B], &q[2 * r - t..2 * r - t + B]);
            for l in 0..B {
                acc[l] = mul_add::<FAST>(k[t], a[l] + c[l], acc[l]);
            }
        }
        out[x..x + B].copy_from_slice(&acc);
        x += B;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernel_is_opencvs_size_and_sums_to_one() {
        // round(8·1.6 + 1) = 14, made odd
        let k = gaussian_kernel(1.6);
        assert_eq!(k.len(), 15);
        assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(k[7] > k[6] && (k[0] - k[14]).abs() < 1e-9);
        assert_eq!(gaussian_kernel(1.249).len(), 11);
    }

    #[test]
    fn reflect101_mirrors_without_repeating_the_edge() {
        let got: Vec<usize> = (-3..7).map(|i| reflect101(i, 4)).collect();
        assert_eq!(got, [3, 2, 1, 0, 1, 2, 3, 2, 1, 0]);
        assert_eq!(reflect101(-9, 3), 1);
    }

    /// Against a direct 2-D sum with the same border: the separable passes agree.
    #[test]
    fn separable_equals_direct_convolution() {
        // a frame narrower than a block; one of blocks and a remainder; one shorter than
        // the kernel (the ring holds every row)
        for (w, h, sigma) in [(9, 6, 1.2), (3 * BLOCK + 5, 37, 3.1), (70, 9, 2.5)] {
            separable_equals_direct(w, h, sigma);
        }
    }

    /// A blur pumped a few source rows at a time, as a pyramid level follows the one before
    /// it, writes the image [`Blur::run`] does.
    #[test]
    fn pumped_row_by_row_equals_a_whole_run() {
        for (w, h, sigma) in [(70usize, 41usize, 2.5f32), (9, 4, 1.6), (130, 30, 3.1)] {
            let src: Vec<f32> = (0..w * h).map(|i| ((i * 53) % 31) as f32).collect();
            let k = gaussian_kernel(sigma);
            let mut blur = Blur::new(w, k.len());
            let mut whole = vec![0.0; w * h];
            blur.run(&src, &mut whole, w, h, &k);
            let (mut ring, mut at) = (ring_for(w, k.len()), Progress::default());
            let mut pumped = vec![0.0; w * h];
            for ready in (1..=h).step_by(3).chain([h]) {
                pump(
                    &mut blur,
                    &mut ring,
                    &mut at,
                    &src,
                    ready,
                    h,
                    &mut pumped,
                    w,
                    h,
                    &k,
                );
                // rows are written two at a time, once every source row their windows
                // read is there (the last one alone)
                let r = k.len() / 2;
                assert_eq!(
                    at.done,
                    if ready == h {
                        h
                    } else {
                        ready.saturating_sub(r) & !1
                    }
                );
            }
            assert_eq!(pumped, whole);
        }
    }

    fn separable_equals_direct(w: usize, h: usize, sigma: f32) {
        let src: Vec<f32> = (0..w * h).map(|i| ((i * 37) % 23) as f32).collect();
        let k = gaussian_kernel(sigma);
        let r = k.len() as isize / 2;
        let mut dst = vec![0.0; w * h];
        Blur::new(w, k.len()).run(&src, &mut dst, w, h, &k);
        for y in 0..h {
            for x in 0..w {
                let mut s = 0.0f64;
                for (i, ki) in k.iter().enumerate() {
                    for (j, kj) in k.iter().enumerate() {
                        let sy = reflect101(y as isize + i as isize - r, h);
                        let sx = reflect101(x as isize + j as isize - r, w);
                        s += (*ki as f64) * (*kj as f64) * src[sy * w + sx] as f64;
                    }
                }
                assert!((dst[y * w + x] as f64 - s).abs() < 1e-3, "({x},{y})");
            }
        }
    }
}
