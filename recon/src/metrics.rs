//! Image metrics: PSNR and SSIM, on plain slices, allocation-free (the novelty reward calls
//! SSIM every tick).

/// Peak signal-to-noise ratio of two 8-bit images of equal length, dB. Identical images give
/// `f32::INFINITY`.
pub fn psnr_u8(a: &[u8], b: &[u8]) -> f32 {
    assert_eq!(a.len(), b.len(), "PSNR of images of different sizes");
    if a.is_empty() {
        return f32::INFINITY;
    }
    let sse: f64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| {
            let d = x as f64 - y as f64;
            d * d
        })
        .sum();
    if sse == 0.0 {
        return f32::INFINITY;
    }
    let mse = sse / a.len() as f64;
    (10.0 * (255.0f64 * 255.0 / mse).log10()) as f32
}

/// Side of the square SSIM window, pixels.
pub const SSIM_WINDOW: usize = 8;
/// Step between SSIM windows, pixels.
pub const SSIM_STRIDE: usize = 4;

/// Mean structural similarity of two grey images (`width × height`, values 0–255), over
/// 8×8 windows every 4 pixels with uniform weights and the usual constants
/// (C1 = (0.01·255)², C2 = (0.03·255)²). Images smaller than a window are one window.
pub fn ssim_grey(a: &[u8], b: &[u8], width: usize, height: usize) -> f32 {
    assert_eq!(a.len(), width * height, "SSIM: first image size");
    assert_eq!(b.len(), width * height, "SSIM: second image size");
    let (c1, c2) = ((0.01f64 * 255.0).powi(2), (0.03f64 * 255.0).powi(2));
    let (wx, wy) = (SSIM_WINDOW.min(width), SSIM_WINDOW.min(height));
    let (mut total, mut windows) = (0.0f64, 0u32);
    let mut y0 = 0;
    while y0 + wy <= height {
        let mut x0 = 0;
        while x0 + wx <= width {
            let (mut sa, mut sb, mut saa, mut sbb, mut sab) = (0.0f64, 0.0, 0.0, 0.0, 0.0);
            for y in y0..y0 + wy {
                for x in x0..x0 + wx {
                    let (p, q) = (a[y * width + x] as f64, b[y * width + x] as f64);
                    sa += p;
                    sb += q;
                    saa += p * p;
                    sbb += q * q;
                    sab += p * q;
                }
            }
            let n = (wx * wy) as f64;
            let (ma, mb) = (sa / n, sb / n);
            let va = (saa / n - ma * ma).max(0.0);
            let vb = (sbb / n - mb * mb).max(0.0);
            let cov = sab / n - ma * mb;
            total += ((2.0 * ma * mb + c1) * (2.0 * cov + c2))
                / ((ma * ma + mb * mb + c1) * (va + vb + c2));
            windows += 1;
            x0 += SSIM_STRIDE;
        }
        y0 += SSIM_STRIDE;
    }
    (total / windows.max(1) as f64) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pattern(w: usize, h: usize, shift: usize) -> Vec<u8> {
        (0..w * h)
            .map(|i| {
                let (x, y) = (i % w + shift, i / w);
                ((x * 37 + y * 11) % 97 * 2 + ((x / 3 + y / 5) % 2) * 50) as u8
            })
            .collect()
    }

    #[test]
    fn ssim_is_one_for_identical_images_and_lower_for_shifted_ones() {
        let a = pattern(32, 32, 0);
        assert!((ssim_grey(&a, &a, 32, 32) - 1.0).abs() < 1e-6);
        let b = pattern(32, 32, 3);
        let s = ssim_grey(&a, &b, 32, 32);
        assert!(s < 0.9, "{s}");
        // symmetric
        assert!((s - ssim_grey(&b, &a, 32, 32)).abs() < 1e-6);
        // a constant image against a textured one is dissimilar
        let flat = vec![128u8; 32 * 32];
        assert!(ssim_grey(&a, &flat, 32, 32) < 0.1);
    }

    #[test]
    fn psnr_matches_the_formula() {
        let a = vec![100u8; 1000];
        assert_eq!(psnr_u8(&a, &a), f32::INFINITY);
        let b = vec![110u8; 1000]; // MSE 100
        let expect = 10.0 * (255.0f32 * 255.0 / 100.0).log10();
        assert!((psnr_u8(&a, &b) - expect).abs() < 1e-4);
    }
}
