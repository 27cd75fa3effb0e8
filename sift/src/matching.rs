//! Brute-force nearest-two matching with Lowe's ratio test (OpenCV's `BFMatcher(NORM_L2)`
//! with `knnMatch(k = 2)`), compiled a second time for AVX2 and chosen at run time.

use crate::{Descriptor, Features};

/// A ratio-test match: index into the first frame's and the second frame's keypoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Match {
    pub a: u32,
    pub b: u32,
}

/// For each feature of `a`, its nearest and second-nearest in `b` (L2); kept when
/// `nearest < ratio · second`. `out` is cleared and refilled (give it capacity once).
pub fn ratio_matches(a: &Features, b: &Features, ratio: f32, out: &mut Vec<Match>) -> usize {
    out.clear();
    if a.is_empty() || b.len() < 2 {
        return 0;
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked above)
        unsafe { match_avx2(&a.descriptors, &b.descriptors, ratio, out) };
        return out.len();
    }
    match_portable(&a.descriptors, &b.descriptors, ratio, out);
    out.len()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn match_avx2(a: &[Descriptor], b: &[Descriptor], ratio: f32, out: &mut Vec<Match>) {
    match_portable(a, b, ratio, out)
}

#[inline(always)]
fn squared_distance(x: &Descriptor, y: &Descriptor) -> f32 {
    // eight independent lanes, so the sum vectorises without reassociating floats
    let mut acc = [0f32; 8];
    for (xs, ys) in x.chunks_exact(8).zip(y.chunks_exact(8)) {
        for l in 0..8 {
            let d = xs[l] - ys[l];
            acc[l] += d * d;
        }
    }
    acc.iter().sum()
}

#[inline(always)]
fn match_portable(a: &[Descriptor], b: &[Descriptor], ratio: f32, out: &mut Vec<Match>) {
    let r2 = ratio * ratio;
    for (i, da) in a.iter().enumerate() {
        let (mut best, mut second, mut best_j) = (f32::INFINITY, f32::INFINITY, 0usize);
        for (j, db) in b.iter().enumerate() {
            let d = squared_distance(da, db);
            if d < best {
                second = best;
                best = d;
                best_j = j;
            } else if d < second {
                second = d;
            }
        }
        // on distances: best < ratio · second ⇔ best² < ratio² · second²
        if best < r2 * second {
            out.push(Match {
                a: i as u32,
                b: best_j as u32,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feature(v: &[(usize, f32)]) -> Descriptor {
        let mut d = [0f32; 128];
        for &(i, x) in v {
            d[i] = x;
        }
        d
    }

    #[test]
    fn the_ratio_test_keeps_distinct_matches_only() {
        let mut a = Features::default();
        let mut b = Features::default();
        a.descriptors = vec![feature(&[(0, 100.0)]), feature(&[(5, 100.0)])];
        a.keypoints = vec![Default::default(); 2];
        // b: one close to a[0]; two equally close to a[1] (ambiguous)
        b.descriptors = vec![
            feature(&[(0, 98.0)]),
            feature(&[(5, 90.0), (6, 10.0)]),
            feature(&[(5, 90.0), (7, 10.0)]),
        ];
        b.keypoints = vec![Default::default(); 3];
        let mut out = Vec::new();
        assert_eq!(ratio_matches(&a, &b, 0.75, &mut out), 1);
        assert_eq!(out[0], Match { a: 0, b: 0 });
    }
}
