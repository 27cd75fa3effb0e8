//! Brute-force nearest-two matching with Lowe's ratio test (OpenCV's `BFMatcher(NORM_L2)`
//! with `knnMatch(k = 2)`).
//!
//! A descriptor's entries are whole numbers in 0–255, so its squared distances are whole
//! numbers below 2²⁴, exact in f32 and in i32 however they are summed. The detector's
//! features are matched as `|a|² + |b|² − 2 a·b` with the dot products on 16-bit integers
//! (AVX-512 VNNI's `vpdpwssd`: 32 products a vector, sixteen of the second frame's features
//! at a time; without VNNI, AVX2's `vpmaddwd`: 16 products a vector, eight at a time), which
//! gives the same distances, matches and order as the direct sum of squared differences —
//! the path for features that were not packed, and the tests' oracle.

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
    if a.packed.holds(&a.descriptors) && b.packed.holds(&b.descriptors) {
        match_packed(&a.packed, &b.packed, ratio, out);
    } else {
        match_descriptors(&a.descriptors, &b.descriptors, ratio, out);
    }
    out.len()
}

/// Pairs of entries in a descriptor.
const PAIRS: usize = 64;
/// The second frame's features are read this many at a time (two vectors of 16 sums).
const COLS: usize = 32;
/// The squared norm of a padding column: far above any distance (< 2²⁴), and no sum with
/// one overflows.
const PAD_NORM: i32 = 1 << 29;

/// One frame's descriptors as 16-bit integers, two to an `i32` (`lo | hi << 16`), in both
/// layouts the dot products read; sized once for the feature cap.
#[derive(Debug, Clone, Default)]
pub(crate) struct Packed {
    /// Per feature, its pairs: the first frame's side, one broadcast at a time.
    rows: Vec<[i32; PAIRS]>,
    /// Pair k of feature j at `k · cols + j`: the second frame's side, read `COLS` features
    /// at a time.
    columns: Vec<i32>,
    /// The features rounded up to whole blocks of `COLS`.
    cols: usize,
    /// Squared norms, `PAD_NORM` past the last feature.
    norms: Vec<i32>,
    /// The features packed; `usize::MAX` when the descriptors are not whole numbers in
    /// 0–255 (then only the direct path matches them).
    len: usize,
}

impl Packed {
    pub(crate) fn with_capacity(n: usize) -> Self {
        let cols = n.div_ceil(COLS) * COLS;
        Packed {
            rows: Vec::with_capacity(n),
            columns: Vec::with_capacity(PAIRS * cols),
            cols: 0,
            norms: Vec::with_capacity(cols),
            len: 0,
        }
    }

    /// Packs `descriptors` if every entry is a whole number in 0–255; otherwise marks the
    /// packing stale, so matching takes the direct path.
    pub(crate) fn pack(&mut self, descriptors: &[Descriptor]) {
        // `as u8` saturates, and NaN becomes 0
        let whole = |v: f32| (v as u8) as f32 == v;
        if descriptors.iter().all(|d| d.iter().all(|&v| whole(v))) {
            self.fill(descriptors);
        } else {
            self.len = usize::MAX;
        }
    }

    /// Packs descriptors known to be whole numbers in 0–255: the detector's, which are
    /// rounded and clamped as they are made.
    pub(crate) fn fill(&mut self, descriptors: &[Descriptor]) {
        debug_assert!(descriptors
            .iter()
            .all(|d| d.iter().all(|&v| (v as u8) as f32 == v)));
        let n = descriptors.len();
        self.cols = n.div_ceil(COLS) * COLS;
        self.rows.clear();
        self.norms.clear();
        for d in descriptors {
            let e: [i32; 128] = std::array::from_fn(|k| d[k] as i32);
            self.rows
                .push(std::array::from_fn(|k| e[2 * k] | e[2 * k + 1] << 16));
            self.norms.push(e.iter().map(|v| v * v).sum());
        }
        self.norms.resize(self.cols, PAD_NORM);
        self.columns.clear();
        self.columns.resize(PAIRS * self.cols, 0);
        for (j, row) in self.rows.iter().enumerate() {
            for (k, &pair) in row.iter().enumerate() {
                self.columns[k * self.cols + j] = pair;
            }
        }
        self.len = n;
    }

    /// Whether this is `descriptors`' packing (by count: the detector packs what it writes,
    /// and [`Features::pack`] says to pack again after a change by hand).
    fn holds(&self, descriptors: &[Descriptor]) -> bool {
        self.len == descriptors.len()
    }

    /// Features `i0 .. i0 + T` as the SIMD kernels take them, their pairs and squared norms;
    /// past the last feature the last again (the kernels drop its results).
    #[cfg(target_arch = "x86_64")]
    fn tile<const T: usize>(&self, i0: usize) -> ([&[i32; PAIRS]; T], [i32; T]) {
        let n = self.rows.len();
        (
            std::array::from_fn(|t| &self.rows[(i0 + t).min(n - 1)]),
            std::array::from_fn(|t| self.norms[(i0 + t).min(n - 1)]),
        )
    }

    /// Whether the column layout holds every block of [`COLS`] the kernels read (the bound
    /// their unchecked loads rest on).
    #[cfg(target_arch = "x86_64")]
    fn columns_whole(&self) -> bool {
        self.columns.len() >= PAIRS * self.cols && self.norms.len() >= self.cols
    }
}

/// The nearest two of one feature of the first frame, as the direct loop finds them: the
/// first of equal nearest, and the second counted with repeats.
#[derive(Clone, Copy)]
struct Nearest {
    best: i32,
    second: i32,
    at: u32,
}

impl Nearest {
    const NONE: Nearest = Nearest {
        best: i32::MAX,
        second: i32::MAX,
        at: 0,
    };

    #[inline(always)]
    fn add(&mut self, d: i32, j: u32) {
        if d < self.best {
            self.second = self.best;
            self.best = d;
            self.at = j;
        } else if d < self.second {
            self.second = d;
        }
    }

    /// The ratio test on distances: best < ratio · second ⇔ best² < ratio² · second².
    fn keep(&self, r2: f32) -> bool {
        (self.best as f32) < r2 * self.second as f32
    }

    /// Feature `a`'s match to its nearest into `out`, if it passes the ratio test (`r2`:
    /// the ratio squared).
    fn push_if_kept(&self, r2: f32, a: usize, out: &mut Vec<Match>) {
        if self.keep(r2) {
            out.push(Match {
                a: a as u32,
                b: self.at,
            });
        }
    }
}

fn match_packed(a: &Packed, b: &Packed, ratio: f32, out: &mut Vec<Match>) {
    #[cfg(target_arch = "x86_64")]
    if crate::simd::allowed(crate::simd::Tier::Avx512) && vnni::available() {
        // SAFETY: the CPU has AVX-512 F, BW and VNNI (checked above)
        return unsafe { vnni::match_packed(a, b, ratio, out) };
    }
    #[cfg(target_arch = "x86_64")]
    if crate::simd::allowed(crate::simd::Tier::Avx2) && std::arch::is_x86_feature_detected!("avx2")
    {
        // SAFETY: the CPU has AVX2 (checked above)
        return unsafe { madd::match_packed(a, b, ratio, out) };
    }
    match_packed_plain(a, b, ratio, out)
}

/// The lanes' nearest two as one: the smallest best (the first column among equals), and as
/// second the smallest of the other lanes' bests and every lane's second.
#[cfg(target_arch = "x86_64")]
fn merge<const L: usize>(best: &[i32; L], second: &[i32; L], at: &[i32; L]) -> Nearest {
    let mut win = 0;
    for l in 1..L {
        if (best[l], at[l]) < (best[win], at[win]) {
            win = l;
        }
    }
    let mut s = second[win];
    for l in 0..L {
        if l != win {
            s = s.min(best[l]).min(second[l]);
        }
    }
    Nearest {
        best: best[win],
        second: s,
        at: at[win] as u32,
    }
}

crate::simd::dispatch! {
    fn match_packed_plain(a: &Packed, b: &Packed, ratio: f32, out: &mut Vec<Match>) {
        let r2 = ratio * ratio;
        for (i, row) in a.rows.iter().enumerate() {
            let mut near = Nearest::NONE;
            for jb in (0..b.cols).step_by(COLS) {
                let mut dot = [0i32; COLS];
                for (k, &pa) in row.iter().enumerate() {
                    let (a0, a1) = (pa as i16 as i32, pa >> 16);
                    let col = &b.columns[k * b.cols + jb..k * b.cols + jb + COLS];
                    for l in 0..COLS {
                        dot[l] += a0 * (col[l] as i16 as i32) + a1 * (col[l] >> 16);
                    }
                }
                for l in 0..COLS {
                    let d = a.norms[i] + b.norms[jb + l] - 2 * dot[l];
                    near.add(d, (jb + l) as u32);
                }
            }
            near.push_if_kept(r2, i, out);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod vnni {
    use super::{merge, Match, Packed, COLS, PAIRS};
    use std::arch::x86_64::*;

    pub fn available() -> bool {
        use std::arch::is_x86_feature_detected as has;
        has!("avx512f") && has!("avx512bw") && has!("avx512vnni")
    }

    /// First-frame features taken together: each pair of the second frame's entries loaded
    /// is multiplied into this many.
    const TILE: usize = 4;

    /// [`super::match_packed_plain`] four features of `a` and 32 of `b` at a time, the
    /// nearest two kept per lane (a lane sees its columns in order) and merged at the end.
    ///
    /// # Safety
    /// The CPU must have AVX-512 F, BW and VNNI.
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub unsafe fn match_packed(a: &Packed, b: &Packed, ratio: f32, out: &mut Vec<Match>) {
        assert!(b.columns_whole());
        let r2 = ratio * ratio;
        let lanes = _mm512_set_epi32(15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0);
        let n = a.rows.len();
        for i0 in (0..n).step_by(TILE) {
            let (rows, norms) = a.tile::<TILE>(i0);
            let na = norms.map(|v| _mm512_set1_epi32(v));
            let mut best = [_mm512_set1_epi32(i32::MAX); TILE];
            let mut second = best;
            let mut at = [_mm512_setzero_si512(); TILE];
            for jb in (0..b.cols).step_by(COLS) {
                let mut acc = [[_mm512_setzero_si512(); 2]; TILE];
                for k in 0..PAIRS {
                    // SAFETY: k · cols + jb + 32 ≤ PAIRS · cols (asserted above)
                    let col = b.columns.as_ptr().add(k * b.cols + jb);
                    let (c0, c1) = (
                        _mm512_loadu_si512(col.cast()),
                        _mm512_loadu_si512(col.add(16).cast()),
                    );
                    for t in 0..TILE {
                        let pa = _mm512_set1_epi32(rows[t][k]);
                        acc[t][0] = _mm512_dpwssd_epi32(acc[t][0], pa, c0);
                        acc[t][1] = _mm512_dpwssd_epi32(acc[t][1], pa, c1);
                    }
                }
                for h in 0..2 {
                    // SAFETY: jb + 32 ≤ cols ≤ norms.len() (asserted above)
                    let nb = _mm512_loadu_si512(b.norms.as_ptr().add(jb + 16 * h).cast());
                    let j = _mm512_add_epi32(lanes, _mm512_set1_epi32((jb + 16 * h) as i32));
                    for t in 0..TILE {
                        let d = _mm512_sub_epi32(
                            _mm512_add_epi32(na[t], nb),
                            _mm512_slli_epi32::<1>(acc[t][h]),
                        );
                        // per lane, Nearest::add
                        let lt = _mm512_cmplt_epi32_mask(d, best[t]);
                        second[t] =
                            _mm512_mask_blend_epi32(lt, _mm512_min_epi32(second[t], d), best[t]);
                        best[t] = _mm512_mask_blend_epi32(lt, best[t], d);
                        at[t] = _mm512_mask_blend_epi32(lt, at[t], j);
                    }
                }
            }
            for t in 0..TILE.min(n - i0) {
                let (mut bl, mut sl, mut al) = ([0i32; 16], [0i32; 16], [0i32; 16]);
                _mm512_storeu_si512(bl.as_mut_ptr().cast(), best[t]);
                _mm512_storeu_si512(sl.as_mut_ptr().cast(), second[t]);
                _mm512_storeu_si512(al.as_mut_ptr().cast(), at[t]);
                merge(&bl, &sl, &al).push_if_kept(r2, i0 + t, out);
            }
        }
    }
}

/// The AVX2 build of the packed dot products (`vpmaddwd`: 16 products a vector, eight of the
/// second frame's features at a time): the plain kernel's sums as the compiler leaves them do
/// not become `vpmaddwd`, and ran at a quarter of this speed on an AVX2-only core.
#[cfg(target_arch = "x86_64")]
mod madd {
    use super::{merge, Match, Packed, COLS, PAIRS};
    use std::arch::x86_64::*;

    /// First-frame features taken together: two, so that their eight sums, the four column
    /// vectors and a broadcast stay in the 16 registers.
    const TILE: usize = 2;
    /// Vectors of eight sums across a block of [`COLS`] columns.
    const V: usize = COLS / 8;

    /// [`super::match_packed_plain`] two features of `a` and 32 of `b` at a time, the
    /// nearest two kept per lane (a lane sees its columns in order) and merged at the end.
    ///
    /// # Safety
    /// The CPU must have AVX2.
    #[target_feature(enable = "avx2")]
    pub unsafe fn match_packed(a: &Packed, b: &Packed, ratio: f32, out: &mut Vec<Match>) {
        assert!(b.columns_whole());
        let r2 = ratio * ratio;
        let lanes = _mm256_set_epi32(7, 6, 5, 4, 3, 2, 1, 0);
        let n = a.rows.len();
        for i0 in (0..n).step_by(TILE) {
            let (rows, norms) = a.tile::<TILE>(i0);
            let na = norms.map(|v| _mm256_set1_epi32(v));
            let mut best = [[_mm256_set1_epi32(i32::MAX); V]; TILE];
            let mut second = best;
            let mut at = [[_mm256_setzero_si256(); V]; TILE];
            for jb in (0..b.cols).step_by(COLS) {
                let mut acc = [[_mm256_setzero_si256(); V]; TILE];
                for k in 0..PAIRS {
                    // SAFETY: k · cols + jb + 32 ≤ PAIRS · cols (asserted above)
                    let col = b.columns.as_ptr().add(k * b.cols + jb);
                    let c: [__m256i; V] =
                        std::array::from_fn(|v| _mm256_loadu_si256(col.add(8 * v).cast()));
                    for t in 0..TILE {
                        let pa = _mm256_set1_epi32(rows[t][k]);
                        for v in 0..V {
                            acc[t][v] = _mm256_add_epi32(acc[t][v], _mm256_madd_epi16(pa, c[v]));
                        }
                    }
                }
                for v in 0..V {
                    // SAFETY: jb + 32 ≤ cols ≤ norms.len() (asserted above)
                    let nb = _mm256_loadu_si256(b.norms.as_ptr().add(jb + 8 * v).cast());
                    let j = _mm256_add_epi32(lanes, _mm256_set1_epi32((jb + 8 * v) as i32));
                    for t in 0..TILE {
                        let d = _mm256_sub_epi32(
                            _mm256_add_epi32(na[t], nb),
                            _mm256_slli_epi32::<1>(acc[t][v]),
                        );
                        // per lane, Nearest::add (lanes where d < best take the new best)
                        let lt = _mm256_cmpgt_epi32(best[t][v], d);
                        second[t][v] =
                            _mm256_blendv_epi8(_mm256_min_epi32(second[t][v], d), best[t][v], lt);
                        best[t][v] = _mm256_blendv_epi8(best[t][v], d, lt);
                        at[t][v] = _mm256_blendv_epi8(at[t][v], j, lt);
                    }
                }
            }
            for t in 0..TILE.min(n - i0) {
                // lane l of vector v holds columns ≡ 8v + l: the same merge over 32 lanes
                let (mut bl, mut sl, mut al) = ([0i32; COLS], [0i32; COLS], [0i32; COLS]);
                for v in 0..V {
                    _mm256_storeu_si256(bl.as_mut_ptr().add(8 * v).cast(), best[t][v]);
                    _mm256_storeu_si256(sl.as_mut_ptr().add(8 * v).cast(), second[t][v]);
                    _mm256_storeu_si256(al.as_mut_ptr().add(8 * v).cast(), at[t][v]);
                }
                merge(&bl, &sl, &al).push_if_kept(r2, i0 + t, out);
            }
        }
    }
}

crate::simd::dispatch! {
    fn match_descriptors(a: &[Descriptor], b: &[Descriptor], ratio: f32, out: &mut Vec<Match>) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simd::{with_tier, Tier};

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

    /// The packed path (its VNNI build where the CPU has it, and every build of the plain
    /// kernel) against the direct sums,
    /// on features that share many distances (entries from a few values; copies in the
    /// second frame, some altered a little): the same matches in the same order, with ties
    /// and the padding columns of a partial block.
    #[test]
    fn packed_matching_is_the_direct_loop() {
        let mut rng = crate::rng::Rng::new(9);
        for (na, nb, values) in [
            (37usize, 45usize, 3u64),
            (64, 33, 256),
            (5, 2, 2),
            (130, 97, 40),
        ] {
            let step = 255 / (values - 1).max(1);
            let mut random = |_| -> Descriptor {
                std::array::from_fn(|_| ((rng.next_u64() % values) * step) as f32)
            };
            let mut a = Features {
                descriptors: (0..na).map(&mut random).collect(),
                keypoints: vec![Default::default(); na],
                ..Default::default()
            };
            let descriptors = (0..nb)
                .map(|j| match j % 3 {
                    0 => a.descriptors[(j * 7) % na],
                    1 => {
                        let mut d = a.descriptors[(j * 5) % na];
                        d[j % 128] = (d[j % 128] + 1.0).min(255.0);
                        d
                    }
                    _ => random(j),
                })
                .collect();
            let mut b = Features {
                descriptors,
                keypoints: vec![Default::default(); nb],
                ..Default::default()
            };
            let (mut direct, mut packed, mut plain) = (Vec::new(), Vec::new(), Vec::new());
            ratio_matches(&a, &b, 0.9, &mut direct);
            a.pack();
            b.pack();
            assert!(a.packed.holds(&a.descriptors) && b.packed.holds(&b.descriptors));
            ratio_matches(&a, &b, 0.9, &mut packed);
            assert_eq!(packed, direct, "{na} × {nb}");
            // every build of the plain kernel, and the direct loop's
            for tier in [Tier::Avx512, Tier::Avx2, Tier::Portable] {
                with_tier(tier, || {
                    plain.clear();
                    match_packed_plain(&a.packed, &b.packed, 0.9, &mut plain);
                    let mut again = Vec::new();
                    match_descriptors(&a.descriptors, &b.descriptors, 0.9, &mut again);
                    assert_eq!(plain, direct, "{na} × {nb}, {tier:?}");
                    // the intrinsics' builds (VNNI, AVX2's vpmaddwd) where the CPU has them
                    let mut chosen = Vec::new();
                    match_packed(&a.packed, &b.packed, 0.9, &mut chosen);
                    assert_eq!(chosen, direct, "{na} × {nb}, {tier:?}");
                    assert_eq!(again, direct, "{na} × {nb}, {tier:?}");
                });
            }
            // entries of 0 or 255 only: the copy altered by one is often the copy itself, and
            // ties are not matches
            assert!(
                values == 2 || !direct.is_empty(),
                "{na} × {nb}: the case has matches"
            );
        }
    }

    /// A descriptor that is not whole numbers in 0–255 is matched by the direct path.
    #[test]
    fn unpackable_descriptors_take_the_direct_path() {
        let mut f = Features {
            descriptors: vec![feature(&[(0, 0.5)]), feature(&[(1, 300.0)])],
            keypoints: vec![Default::default(); 2],
            ..Default::default()
        };
        f.pack();
        assert!(!f.packed.holds(&f.descriptors));
        let mut out = Vec::new();
        assert_eq!(ratio_matches(&f, &f, 0.75, &mut out), 2);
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
