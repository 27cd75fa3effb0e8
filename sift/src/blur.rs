//! Separable Gaussian blur on f32 images with OpenCV's kernel (size `round(8σ + 1) | 1`,
//! normalised in f64) and border (`BORDER_REFLECT_101`). Both passes are written as
//! row-wide multiply-adds so the compiler vectorises them; on x86-64 with AVX2 the same code
//! is compiled a second time for it and chosen at run time.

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
/// Columns of one vertical strip (1 KiB a row: a 27-tap window's rows take 27 KiB).
const STRIP: usize = 4 * BLOCK;

/// Scratch for [`Blur::run`], sized for the largest image and kernel.
#[derive(Debug, Clone)]
pub struct Blur {
    padded: Vec<f32>,
    tmp: Vec<f32>,
    /// Per pair of taps, the offsets of the two rows the vertical pass reads.
    rows: Vec<(usize, usize)>,
}

impl Blur {
    pub fn new(max_width: usize, max_pixels: usize, max_taps: usize) -> Self {
        Blur {
            padded: vec![0.0; max_width + max_taps + BLOCK],
            tmp: vec![0.0; max_pixels],
            rows: vec![(0, 0); max_taps / 2],
        }
    }

    /// `dst = kernel ⊛ src` over a `w × h` image.
    pub fn run(&mut self, src: &[f32], dst: &mut [f32], w: usize, h: usize, kernel: &[f32]) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked above)
            return unsafe { run_avx2(self, src, dst, w, h, kernel) };
        }
        run_portable::<false>(self, src, dst, w, h, kernel)
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn run_avx2(b: &mut Blur, src: &[f32], dst: &mut [f32], w: usize, h: usize, k: &[f32]) {
    run_portable::<true>(b, src, dst, w, h, k)
}

/// `AVX2`: the caller has checked that the CPU has AVX2 (the inner loop then uses it).
#[inline(always)]
fn run_portable<const AVX2: bool>(
    b: &mut Blur,
    src: &[f32],
    dst: &mut [f32],
    w: usize,
    h: usize,
    k: &[f32],
) {
    let r = k.len() / 2;
    let padded = &mut b.padded[..w + 2 * r + BLOCK];
    let tmp = &mut b.tmp[..w * h];
    // horizontal: each row padded by reflection, then per block of outputs one multiply-add
    // per pair of taps (the kernel is symmetric), the block's sums kept in registers
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        padded[r..r + w].copy_from_slice(row);
        for i in 0..r {
            padded[r - 1 - i] = row[reflect101(-(i as isize) - 1, w)];
            padded[r + w + i] = row[reflect101((w + i) as isize, w)];
        }
        let out = &mut tmp[y * w..(y + 1) * w];
        let mut x = 0;
        while x + BLOCK <= w {
            let mut acc = [0f32; BLOCK];
            let centre = &padded[r + x..r + x + BLOCK];
            for l in 0..BLOCK {
                acc[l] = k[r] * centre[l];
            }
            for t in 0..r {
                let (a, c) = (
                    &padded[x + t..x + t + BLOCK],
                    &padded[x + 2 * r - t..][..BLOCK],
                );
                for l in 0..BLOCK {
                    acc[l] += k[t] * (a[l] + c[l]);
                }
            }
            out[x..x + BLOCK].copy_from_slice(&acc);
            x += BLOCK;
        }
        for (o, &v) in out[x..].iter_mut().zip(&padded[r + x..r + w]) {
            *o = k[r] * v;
        }
        for t in 0..r {
            axpy2::<AVX2>(
                &mut out[x..],
                &padded[t + x..t + w],
                &padded[2 * r - t + x..2 * r - t + w],
                k[t],
            );
        }
    }
    // vertical: each output row a weighted sum of input rows, in strips of columns narrow
    // enough that the rows a tap window spans stay in the L1 cache from one output row to
    // the next, a block of columns at a time
    let rows = &mut b.rows[..r];
    let mut x0 = 0;
    while x0 < w {
        let x1 = (x0 + STRIP).min(w);
        for y in 0..h {
            let out = &mut dst[y * w..(y + 1) * w];
            // the offsets of the rows each pair of taps reads
            for (t, at) in rows.iter_mut().enumerate() {
                let ya = reflect101(y as isize + t as isize - r as isize, h);
                let yb = reflect101(y as isize + r as isize - t as isize, h);
                *at = (ya * w, yb * w);
            }
            let mut x = x0;
            while x + BLOCK <= x1 {
                let mut acc = [0f32; BLOCK];
                let centre = &tmp[y * w + x..y * w + x + BLOCK];
                for l in 0..BLOCK {
                    acc[l] = k[r] * centre[l];
                }
                for (t, &(ya, yb)) in rows.iter().enumerate() {
                    let (a, c) = (&tmp[ya + x..ya + x + BLOCK], &tmp[yb + x..yb + x + BLOCK]);
                    for l in 0..BLOCK {
                        acc[l] += k[t] * (a[l] + c[l]);
                    }
                }
                out[x..x + BLOCK].copy_from_slice(&acc);
                x += BLOCK;
            }
            for (o, &v) in out[x..x1].iter_mut().zip(&tmp[y * w + x..y * w + x1]) {
                *o = k[r] * v;
            }
            for (t, &(ya, yb)) in rows.iter().enumerate() {
                axpy2::<AVX2>(
                    &mut out[x..x1],
                    &tmp[ya + x..ya + x1],
                    &tmp[yb + x..yb + x1],
                    k[t],
                );
            }
        }
        x0 = x1;
    }
}

/// `out += k · (a + b)`, eight lanes at a time with `AVX2` (which [`Blur::run`] has checked
/// once, rather than every row and tap).
#[inline(always)]
fn axpy2<const AVX2: bool>(out: &mut [f32], a: &[f32], b: &[f32], k: f32) {
    let n = out.len().min(a.len()).min(b.len());
    let mut x = 0;
    #[cfg(target_arch = "x86_64")]
    if AVX2 {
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
        // a frame narrower than a block, and one of several strips, blocks and a remainder
        for (w, h, sigma) in [(9, 6, 1.2), (3 * STRIP / 2 + BLOCK + 5, 37, 3.1)] {
            separable_equals_direct(w, h, sigma);
        }
    }

    fn separable_equals_direct(w: usize, h: usize, sigma: f32) {
        let src: Vec<f32> = (0..w * h).map(|i| ((i * 37) % 23) as f32).collect();
        let k = gaussian_kernel(sigma);
        let r = k.len() as isize / 2;
        let mut dst = vec![0.0; w * h];
        Blur::new(w, w * h, k.len()).run(&src, &mut dst, w, h, &k);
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
