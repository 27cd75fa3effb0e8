//! Separable Gaussian blur on f32 images with OpenCV's kernel (size `round(8σ + 1) | 1`,
//! normalised in f64) and border (`BORDER_REFLECT_101`), in one pass down the image through
//! a ring of horizontally filtered rows. The sums of a block of outputs are written as
//! plain multiply-adds so the compiler vectorises them; on x86-64 the same code is compiled
//! again for AVX-512 and chosen at run time (`simd::dispatch`), and the AVX2 build's passes
//! are written with intrinsics (module `x86`): the same operations in the same order.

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
#[cfg(target_arch = "x86_64")]
const VERTICAL2_V: usize = 2;

/// Scratch for [`pump`], sized for the widest image and the largest
/// kernel.
#[derive(Debug, Clone)]
pub struct Blur {
    /// The row being filtered horizontally, reflected `r` samples past each end.
    padded: Vec<f32>,
    /// The offsets in a ring of the `2r + 2` rows that two output rows read together (the
    /// first `2r + 1` for one row alone), top to bottom.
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
        let lines = &mut b.lines[..2 * r + 2];
        let end = until.min(h);
        // the AVX-512 build sums 64 columns at a time (each row's four 16-lane sums and the
        // two rows the vertical pass carries fit its 32 registers)
        #[cfg(target_arch = "x86_64")]
        let wide = FAST && crate::simd::avx512_runs();
        #[cfg(not(target_arch = "x86_64"))]
        let wide = false;
        // the AVX2 build takes the intrinsics: the portable blocks, compiled for AVX2's 16
        // registers, spilled a sum to the stack and checked bounds at every tap (a blur of
        // the six levels of a 1280×960 octave: 13.5 → 10.1 ms, the same values)
        let avx2 = cfg!(target_arch = "x86_64") && FAST && !wide;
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
                let (row, out) = (&src[next * w..(next + 1) * w], &mut ring[slot * w..][..w]);
                horizontal::<FAST>(row, &mut b.padded, out, k, avx2);
                at.filtered += 1;
            }
            let pos = |row: isize| reflect101(row, h) % slots * w;
            let rows = if pair { 2 * r + 2 } else { 2 * r + 1 };
            for (j, line) in lines[..rows].iter_mut().enumerate() {
                *line = pos(y as isize + j as isize - r as isize);
            }
            if pair {
                let (top, bottom) = dst[y * w..(y + 2) * w].split_at_mut(w);
                two_rows::<FAST>(ring, lines, k, top, bottom, wide, avx2);
                at.done += 2;
                continue;
            }
            one_row::<FAST>(ring, &lines[..rows], k, &mut dst[y * w..(y + 1) * w], avx2);
            at.done += 1;
        }
    }
}

/// Two output rows of the vertical pass (`lines`: the ring offsets of the `2r + 2` rows they
/// read): blocks of 16 (AVX2) or 64 outputs (AVX-512), then 16, 4 and 1 for what is left of
/// the rows.
#[inline(always)]
fn two_rows<const FAST: bool>(
    ring: &[f32],
    lines: &[usize],
    k: &[f32],
    top: &mut [f32],
    bottom: &mut [f32],
    wide: bool,
    avx2: bool,
) {
    let mut x = 0;
    if avx2 {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: `avx2` is set only in the build for AVX2 with FMA, which runs only where
            // the CPU has both; `lines` are rows of `ring`, each `top.len()` long
            x = unsafe { x86::vertical2::<VERTICAL2_V>(ring, lines, k, top, bottom) };
        }
    } else if wide {
        x = vertical2::<FAST, BLOCK>(ring, lines, k, top, bottom, x);
    }
    x = vertical2::<FAST, 16>(ring, lines, k, top, bottom, x);
    x = vertical2::<FAST, 4>(ring, lines, k, top, bottom, x);
    vertical2::<FAST, 1>(ring, lines, k, top, bottom, x);
}

/// One output row of the vertical pass alone (`lines`: the ring offsets of the `2r + 1`
/// rows it reads), in blocks as [`two_rows`].
#[inline(always)]
fn one_row<const FAST: bool>(
    ring: &[f32],
    lines: &[usize],
    k: &[f32],
    out: &mut [f32],
    avx2: bool,
) {
    let mut x = 0;
    if avx2 {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: as in [`two_rows`]
            x = unsafe { x86::vertical(ring, lines, k, out) };
        }
    } else {
        x = vertical::<FAST, BLOCK>(ring, lines, k, out, x);
    }
    x = vertical::<FAST, 16>(ring, lines, k, out, x);
    x = vertical::<FAST, 4>(ring, lines, k, out, x);
    vertical::<FAST, 1>(ring, lines, k, out, x);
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
/// is left; returns where it stopped. `lines`: the ring offsets of the `2r + 1` rows it
/// reads. Per block, one multiply-add per pair of taps (the kernel is symmetric: rows `t`
/// and `2r − t`), the block's sums in registers.
#[inline(always)]
fn vertical<const FAST: bool, const B: usize>(
    ring: &[f32],
    lines: &[usize],
    k: &[f32],
    out: &mut [f32],
    mut x: usize,
) -> usize {
    let (w, r) = (out.len(), k.len() / 2);
    while x + B <= w {
        let row = |j: usize| &ring[lines[j] + x..lines[j] + x + B];
        let mut acc = [0f32; B];
        let c = row(r);
        for l in 0..B {
            acc[l] = k[r] * c[l];
        }
        for (t, &kt) in k[..r].iter().enumerate() {
            let (a, c) = (row(t), row(2 * r - t));
            for l in 0..B {
                acc[l] = mul_add::<FAST>(kt, a[l] + c[l], acc[l]);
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
fn horizontal<const FAST: bool>(
    row: &[f32],
    padded: &mut [f32],
    out: &mut [f32],
    k: &[f32],
    avx2: bool,
) {
    let p = pad(row, padded, k.len() / 2);
    let mut x = 0;
    if avx2 {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: as in [`two_rows`]
            x = unsafe { x86::horizontal(p, out, k) };
        }
    } else {
        x = horizontal_blocks::<FAST, BLOCK>(p, out, k, x);
        x = horizontal_blocks::<FAST, 16>(p, out, k, x);
    }
    x = horizontal_blocks::<FAST, 4>(p, out, k, x);
    horizontal_blocks::<FAST, 1>(p, out, k, x);
}

/// `row` copied into `padded` with `r` reflected samples past each end.
#[inline(always)]
fn pad<'a>(row: &[f32], padded: &'a mut [f32], r: usize) -> &'a [f32] {
    let w = row.len();
    let p = &mut padded[..w + 2 * r];
    p[r..r + w].copy_from_slice(row);
    for i in 0..r {
        p[r - 1 - i] = row[reflect101(-1 - i as isize, w)];
        p[r + w + i] = row[reflect101((w + i) as isize, w)];
    }
    p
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

/// The two passes for AVX2 with FMA: the portable blocks' operations in the same order (so
/// the same values), 48 outputs at a time in six registers of sums (enough independent
/// chains to cover the multiply-add's latency, none spilled), then 8.
#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// `out[x..]` of [`super::horizontal_blocks`] for as many whole blocks as fit; returns
    /// where it stopped. `p`: the padded row, `out.len() + 2r` long.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn horizontal(p: &[f32], out: &mut [f32], k: &[f32]) -> usize {
        assert!(p.len() >= out.len() + 2 * (k.len() / 2));
        let p = p.as_ptr();
        // SAFETY: output x reads p[x + j] for j ≤ 2r, inside `p` (asserted) while x < w
        let row = |j: usize| unsafe { p.add(j) };
        // SAFETY: as above
        unsafe {
            let x = symmetric::<6>(row, k, out, 0);
            symmetric::<1>(row, k, out, x)
        }
    }

    /// `out[x..] = Σ_j k[j] · row(j)[x..]` over the `2r + 1` rows, a symmetric kernel's pairs
    /// added first (the portable blocks' operations in their order), `8V` outputs at a time
    /// while a whole block is left; returns where it stopped.
    ///
    /// # Safety
    /// `row(j) + x` must be readable for every output `x` of `out` and `j ≤ 2r`.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn symmetric<const V: usize>(
        row: impl Fn(usize) -> *const f32,
        k: &[f32],
        out: &mut [f32],
        mut x: usize,
    ) -> usize {
        let (w, r) = (out.len(), k.len() / 2);
        let o = out.as_mut_ptr();
        // SAFETY: the caller's rows cover [x, x + 8V) for x + 8V ≤ w, and so does `out`
        unsafe {
            while x + 8 * V <= w {
                let (kc, c) = (_mm256_set1_ps(k[r]), row(r).add(x));
                let mut acc: [__m256; V] =
                    std::array::from_fn(|i| _mm256_mul_ps(kc, _mm256_loadu_ps(c.add(8 * i))));
                for (t, &kt) in k[..r].iter().enumerate() {
                    let kt = _mm256_set1_ps(kt);
                    let (a, b) = (row(t).add(x), row(2 * r - t).add(x));
                    for (i, s) in acc.iter_mut().enumerate() {
                        let v = _mm256_add_ps(
                            _mm256_loadu_ps(a.add(8 * i)),
                            _mm256_loadu_ps(b.add(8 * i)),
                        );
                        *s = _mm256_fmadd_ps(kt, v, *s);
                    }
                }
                for (i, s) in acc.iter().enumerate() {
                    _mm256_storeu_ps(o.add(x + 8 * i), *s);
                }
                x += 8 * V;
            }
        }
        x
    }

    /// Two output rows of the vertical pass as [`super::vertical2`] sums them, `B`
    /// columns at a time (`B / 8` registers a row) while a whole block is left; returns
    /// where it stopped. `lines`: the ring offsets of the `2r + 2` rows they read, each
    /// `top.len()` long. The rows each tap loads serve both outputs.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn vertical2<const V: usize>(
        ring: &[f32],
        lines: &[usize],
        k: &[f32],
        top: &mut [f32],
        bottom: &mut [f32],
    ) -> usize {
        let (w, r) = (top.len(), k.len() / 2);
        assert!(bottom.len() == w && lines.len() == 2 * r + 2);
        assert!(lines.iter().all(|&l| l + w <= ring.len()));
        let (base, o0, o1) = (ring.as_ptr(), top.as_mut_ptr(), bottom.as_mut_ptr());
        // SAFETY: every offset is inside `ring` (asserted)
        let row = |j: usize| unsafe { base.add(lines[j]) };
        let load = |p: *const f32| -> [__m256; V] {
            // SAFETY: the callers' blocks lie inside their rows
            std::array::from_fn(|i| unsafe { _mm256_loadu_ps(p.add(8 * i)) })
        };
        let mut x = 0;
        // SAFETY (loads, stores): each row is w long and a block covers [x, x + 8V) ⊂ [0, w)
        unsafe {
            while x + 8 * V <= w {
                let kc = _mm256_set1_ps(k[r]);
                let (c0, c1) = (load(row(r).add(x)), load(row(r + 1).add(x)));
                let mut acc0: [__m256; V] = std::array::from_fn(|i| _mm256_mul_ps(kc, c0[i]));
                let mut acc1: [__m256; V] = std::array::from_fn(|i| _mm256_mul_ps(kc, c1[i]));
                let (mut lo, mut hi) = (load(row(0).add(x)), load(row(2 * r + 1).add(x)));
                for (t, &kt) in k[..r].iter().enumerate() {
                    let kt = _mm256_set1_ps(kt);
                    let (lo_next, hi_next) = (load(row(t + 1).add(x)), load(row(2 * r - t).add(x)));
                    for i in 0..V {
                        acc0[i] = _mm256_fmadd_ps(kt, _mm256_add_ps(lo[i], hi_next[i]), acc0[i]);
                        acc1[i] = _mm256_fmadd_ps(kt, _mm256_add_ps(lo_next[i], hi[i]), acc1[i]);
                    }
                    (lo, hi) = (lo_next, hi_next);
                }
                for i in 0..V {
                    _mm256_storeu_ps(o0.add(x + 8 * i), acc0[i]);
                    _mm256_storeu_ps(o1.add(x + 8 * i), acc1[i]);
                }
                x += 8 * V;
            }
        }
        x
    }

    /// One output row of the vertical pass as [`super::vertical`] sums it, for as many whole
    /// blocks as fit; returns where it stopped. `lines`: the ring offsets of the `2r + 1`
    /// rows it reads, top to bottom, each `out.len()` long.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn vertical(
        ring: &[f32],
        lines: &[usize],
        k: &[f32],
        out: &mut [f32],
    ) -> usize {
        let w = out.len();
        assert!(lines.len() == 2 * (k.len() / 2) + 1 && lines.iter().all(|&l| l + w <= ring.len()));
        let base = ring.as_ptr();
        // SAFETY: every row is `w` long inside `ring` (asserted)
        let row = |j: usize| unsafe { base.add(lines[j]) };
        // SAFETY: as above
        unsafe {
            let x = symmetric::<6>(row, k, out, 0);
            symmetric::<1>(row, k, out, x)
        }
    }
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

    /// Against a direct 2-D sum with the same border: the separable passes agree, in every
    /// build the CPU runs (the AVX2 intrinsics, the AVX-512 and the portable blocks).
    #[test]
    fn separable_equals_direct_convolution() {
        use crate::simd::{with_tier, Tier};
        for tier in [Tier::Avx512, Tier::Avx2, Tier::Portable] {
            // a frame narrower than a block; one of blocks and a remainder (of 48, 16, 8, 4
            // and 1); one shorter than the kernel (the ring holds every row); an odd height
            // (its last row alone)
            for (w, h, sigma) in [
                (9, 6, 1.2),
                (3 * BLOCK + 5, 37, 3.1),
                (70, 9, 2.5),
                (48 + 16 + 8 + 7, 13, 1.6),
            ] {
                with_tier(tier, || separable_equals_direct(w, h, sigma));
            }
        }
    }

    /// The AVX2 intrinsics and the portable blocks compiled for AVX2 with FMA do the same
    /// operations in the same order: the same bits (checked where the CPU has AVX2 and FMA;
    /// the portable build, without FMA, rounds each product apart and differs by an ulp).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_intrinsics_equal_the_portable_blocks() {
        if !(std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma"))
        {
            return;
        }
        #[target_feature(enable = "avx2,fma")]
        unsafe fn portable_fma(
            p: &[f32],
            out: &mut [f32],
            k: &[f32],
            ring: &[f32],
            lines: &[usize],
            top: &mut [f32],
            bottom: &mut [f32],
        ) {
            horizontal_blocks::<true, 1>(p, out, k, 0);
            vertical2::<true, 1>(ring, lines, k, top, bottom, 0);
        }
        let w = 48 * 2 + 16 + 8 + 3;
        for sigma in [1.226f32, 3.09] {
            let k = gaussian_kernel(sigma);
            let r = k.len() / 2;
            let rows = 2 * r + 2;
            let ring: Vec<f32> = (0..w * rows)
                .map(|i| ((i * 7919) % 1009) as f32 / 7.0)
                .collect();
            let lines: Vec<usize> = (0..rows).map(|j| (rows - 1 - j) * w).collect();
            let mut padded = vec![0.0; w + 2 * r];
            let p = pad(&ring[..w], &mut padded, r);
            let (mut want, mut want_top, mut want_bottom) =
                (vec![0.0; w], vec![0.0; w], vec![0.0; w]);
            // SAFETY: the CPU has AVX2 and FMA (checked above)
            unsafe {
                portable_fma(
                    p,
                    &mut want,
                    &k,
                    &ring,
                    &lines,
                    &mut want_top,
                    &mut want_bottom,
                )
            };
            let (mut got, mut top, mut bottom, mut one) =
                (vec![0.0; w], vec![0.0; w], vec![0.0; w], vec![0.0; w]);
            // SAFETY: as above
            let (a, b, c) = unsafe {
                (
                    x86::horizontal(p, &mut got, &k),
                    x86::vertical2::<VERTICAL2_V>(&ring, &lines, &k, &mut top, &mut bottom),
                    x86::vertical(&ring, &lines[1..], &k, &mut one),
                )
            };
            assert_eq!((a, b, c), (w - 3, w - 3 - 8, w - 3));
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got[..a]), bits(&want[..a]), "horizontal, σ {sigma}");
            assert_eq!(bits(&top[..b]), bits(&want_top[..b]), "vertical, top row");
            assert_eq!(
                bits(&bottom[..b]),
                bits(&want_bottom[..b]),
                "vertical, bottom row"
            );
            assert_eq!(bits(&one[..c]), bits(&want_bottom[..c]), "one row alone");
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
