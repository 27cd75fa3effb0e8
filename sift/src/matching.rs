//! Brute-force nearest-two matching with Lowe's ratio test (OpenCV's `BFMatcher(NORM_L2)`
//! with `knnMatch(k = 2)`), compiled a second time for AVX2 and chosen at run time.

use crate::simd::mul_add;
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
    match_descriptors(&a.descriptors, &b.descriptors, ratio, out);
    out.len()
}

crate::simd::dispatch! {
    fn match_descriptors(a: &[Descriptor], b: &[Descriptor], ratio: f32, out: &mut Vec<Match>)
        = match_portable::<FAST>;
}

/// Squared L2 distance. The entries are whole numbers in 0–255, so every partial sum
/// (at most 128 · 255² < 2²⁴) is exact in f32: fused multiply-adds and any order of the
/// sum give the same distance bit for bit. `FMA`: the CPU has it.
#[inline(always)]
fn squared_distance<const FMA: bool>(x: &Descriptor, y: &Descriptor) -> f32 {
    // four independent sums of eight lanes (one chain of dependent adds would wait on
    // each), reduced as a tree
    let mut acc = [[0f32; 8]; 4];
    for (c, (xs, ys)) in x.chunks_exact(8).zip(y.chunks_exact(8)).enumerate() {
        let acc = &mut acc[c % 4];
        for l in 0..8 {
            let d = xs[l] - ys[l];
            acc[l] = mul_add::<FMA>(d, d, acc[l]);
        }
    }
    let mut s = [0f32; 8];
    for l in 0..8 {
        s[l] = (acc[0][l] + acc[1][l]) + (acc[2][l] + acc[3][l]);
    }
    let s = [s[0] + s[4], s[1] + s[5], s[2] + s[6], s[3] + s[7]];
    (s[0] + s[2]) + (s[1] + s[3])
}

#[inline(always)]
fn match_portable<const FAST: bool>(
    a: &[Descriptor],
    b: &[Descriptor],
    ratio: f32,
    out: &mut Vec<Match>,
) {
    let r2 = ratio * ratio;
    for (i, da) in a.iter().enumerate() {
        let (mut best, mut second, mut best_j) = (f32::INFINITY, f32::INFINITY, 0usize);
        for (j, db) in b.iter().enumerate() {
            let d = squared_distance::<FAST>(da, db);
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

    /// Whole-number entries make every partial sum exact: fused and plain sums agree to the
    /// bit, so the matches do not depend on the CPU.
    #[test]
    fn fused_and_plain_distances_are_equal() {
        let mut rng = crate::rng::Rng::new(3);
        let mut desc = || {
            let mut d = [0f32; 128];
            for v in d.iter_mut() {
                *v = (rng.next_u64() % 256) as f32;
            }
            d
        };
        for _ in 0..200 {
            let (x, y) = (desc(), desc());
            let plain: f32 = x.iter().zip(&y).map(|(a, b)| (a - b) * (a - b)).sum();
            assert_eq!(squared_distance::<true>(&x, &y), plain);
            assert_eq!(squared_distance::<false>(&x, &y), plain);
        }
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
