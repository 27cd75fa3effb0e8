//! Separable Gaussian blur on f32 images with OpenCV's kernel (size `round(8σ + 1) | 1`,
//! normalised in f64) and border (`BORDER_REFLECT_101`), in one pass down the image through
//! a ring of horizontally filtered rows. The sums of a block of outputs are written as
//! plain multiply-adds so the compiler vectorises them; on x86-64 with AVX2 and FMA the same
//! code is compiled a second time for them and chosen at run time.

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

/// Scratch for [`Blur::run`], sized for the widest image and the largest kernel.
#[derive(Debug, Clone)]
pub struct Blur {
    /// A block's samples where they reach past a row's end.
    edge: Vec<f32>,
    /// The last rows filtered horizontally (as many as the kernel has taps, or the image
    /// rows), row `y` in slot `y % slots`.
    ring: Vec<f32>,
    /// Per pair of taps, the offsets in `ring` of the two rows the vertical pass reads.
    rows: Vec<(usize, usize)>,
}

impl Blur {
    pub fn new(max_width: usize, max_taps: usize) -> Self {
        Blur {
            edge: vec![0.0; max_taps + BLOCK],
            ring: vec![0.0; max_width * max_taps],
            rows: vec![(0, 0); max_taps / 2],
        }
    }

    /// `dst = kernel ⊛ src` over a `w × h` image.
    pub fn run(&mut self, src: &[f32], dst: &mut [f32], w: usize, h: usize, kernel: &[f32]) {
        blur(self, src, dst, w, h, kernel)
    }
}

crate::simd::dispatch! {
    fn blur(b: &mut Blur, src: &[f32], dst: &mut [f32], w: usize, h: usize, k: &[f32])
        = blur_portable::<FAST>;
}

/// One pass down the image: each input row is filtered horizontally into the ring as soon as
/// the first output row needs it, and each output row is summed from the ring's rows, so
/// the intermediate image never leaves the cache (a whole intermediate image made the
/// vertical pass wait on memory). `FAST`: the CPU has AVX2 and FMA (the inner loops use
/// them).
#[inline(always)]
fn blur_portable<const FAST: bool>(
    b: &mut Blur,
    src: &[f32],
    dst: &mut [f32],
    w: usize,
    h: usize,
    k: &[f32],
) {
    let r = k.len() / 2;
    // every row a window needs is among the last 2r + 1 filtered (or all of them)
    let slots = (2 * r + 1).min(h);
    let ring = &mut b.ring[..slots * w];
    let rows = &mut b.rows[..r];
    let mut next = 0;
    for y in 0..h {
        while next <= (y + r).min(h - 1) {
            let slot = next % slots;
            horizontal::<FAST>(
                &src[next * w..(next + 1) * w],
                &mut b.edge,
                &mut ring[slot * w..(slot + 1) * w],
                k,
            );
            next += 1;
        }
        let at = |row: isize| reflect101(row, h) % slots * w;
        for (t, pair) in rows.iter_mut().enumerate() {
            *pair = (
                at(y as isize + t as isize - r as isize),
                at(y as isize + r as isize - t as isize),
            );
        }
        let centre = at(y as isize);
        let out = &mut dst[y * w..(y + 1) * w];
        let mut x = 0;
        while x + BLOCK <= w {
            let mut acc = [0f32; BLOCK];
            let c = &ring[centre + x..centre + x + BLOCK];
            for l in 0..BLOCK {
                acc[l] = k[r] * c[l];
            }
            for (t, &(ya, yb)) in rows.iter().enumerate() {
                let (a, c) = (&ring[ya + x..ya + x + BLOCK], &ring[yb + x..yb + x + BLOCK]);
                for l in 0..BLOCK {
                    acc[l] = mul_add::<FAST>(k[t], a[l] + c[l], acc[l]);
                }
            }
            out[x..x + BLOCK].copy_from_slice(&acc);
            x += BLOCK;
        }
        for (o, &v) in out[x..].iter_mut().zip(&ring[centre + x..centre + w]) {
            *o = k[r] * v;
        }
        for (t, &(ya, yb)) in rows.iter().enumerate() {
            axpy2::<FAST>(
                &mut out[x..],
                &ring[ya + x..ya + w],
                &ring[yb + x..yb + w],
                k[t],
            );
        }
    }
}

/// One row filtered horizontally, per block of outputs one multiply-add per pair of taps (the
/// kernel is symmetric), the block's sums in registers. Blocks inside the row read it where
/// it lies; only those at its ends copy their samples, reflected, into `edge`.
#[inline(always)]
fn horizontal<const FAST: bool>(row: &[f32], edge: &mut [f32], out: &mut [f32], k: &[f32]) {
    let (w, r) = (row.len(), k.len() / 2);
    let mut x = 0;
    while x + BLOCK <= w {
        let p = samples(row, edge, x as isize - r as isize, BLOCK + 2 * r);
        let mut acc = [0f32; BLOCK];
        let centre = &p[r..r + BLOCK];
        for l in 0..BLOCK {
            acc[l] = k[r] * centre[l];
        }
        for t in 0..r {
            let (a, c) = (&p[t..t + BLOCK], &p[2 * r - t..2 * r - t + BLOCK]);
            for l in 0..BLOCK {
                acc[l] = mul_add::<FAST>(k[t], a[l] + c[l], acc[l]);
            }
        }
        out[x..x + BLOCK].copy_from_slice(&acc);
        x += BLOCK;
    }
    if x == w {
        return;
    }
    let n = w - x;
    let p = samples(row, edge, x as isize - r as isize, n + 2 * r);
    for (o, &v) in out[x..].iter_mut().zip(&p[r..r + n]) {
        *o = k[r] * v;
    }
    for t in 0..r {
        axpy2::<FAST>(
            &mut out[x..],
            &p[t..t + n],
            &p[2 * r - t..2 * r - t + n],
            k[t],
        );
    }
}

/// Samples `x0 .. x0 + len` of `row`, reflected past its ends (`BORDER_REFLECT_101`): the
/// row itself where they lie inside it, else a copy in `edge`.
#[inline(always)]
fn samples<'a>(row: &'a [f32], edge: &'a mut [f32], x0: isize, len: usize) -> &'a [f32] {
    let w = row.len();
    if x0 >= 0 && x0 as usize + len <= w {
        return &row[x0 as usize..x0 as usize + len];
    }
    // the part inside the row copied whole; only the samples past its ends reflected
    let (lo, hi) = (
        x0.max(0) as usize,
        (x0 + len as isize).clamp(0, w as isize) as usize,
    );
    let edge = &mut edge[..len];
    if lo < hi {
        let at = (lo as isize - x0) as usize;
        edge[at..at + hi - lo].copy_from_slice(&row[lo..hi]);
    }
    for (i, e) in edge.iter_mut().enumerate() {
        let x = x0 + i as isize;
        if x < 0 || x >= w as isize {
            *e = row[reflect101(x, w)];
        }
    }
    edge
}

/// `out += k · (a + b)`, eight lanes at a time with `FAST` (AVX2, which [`Blur::run`] has
/// checked once, rather than every row and tap).
#[inline(always)]
fn axpy2<const FAST: bool>(out: &mut [f32], a: &[f32], b: &[f32], k: f32) {
    let n = out.len().min(a.len()).min(b.len());
    let mut x = 0;
    #[cfg(target_arch = "x86_64")]
    if FAST {
        use std::arch::x86_64::*;
        // SAFETY: AVX2 is present (the caller checked); every access is below n, within all
        // three slices
        unsafe {
            let kv = _mm256_set1_ps(k);
            while x + 8 <= n {
                let s = _mm256_add_ps(
                    _mm256_loadu_ps(a.as_ptr().add(x)),
                    _mm256_loadu_ps(b.as_ptr().add(x)),
                );
                let o = _mm256_loadu_ps(out.as_ptr().add(x));
                _mm256_storeu_ps(
                    out.as_mut_ptr().add(x),
                    _mm256_add_ps(o, _mm256_mul_ps(kv, s)),
                );
                x += 8;
            }
        }
    }
    while x < n {
        out[x] += k * (a[x] + b[x]);
        x += 1;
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

    /// Against a direct 2-D sum with the same border: the separable passes agree.
    #[test]
    fn separable_equals_direct_convolution() {
        // a frame narrower than a block; one of blocks and a remainder; one shorter than
        // the kernel (the ring holds every row)
        for (w, h, sigma) in [(9, 6, 1.2), (3 * BLOCK + 5, 37, 3.1), (70, 9, 2.5)] {
            separable_equals_direct(w, h, sigma);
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
