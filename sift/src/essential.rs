//! The essential matrix from matched points on normalised image coordinates: the five-point
//! minimal solver (Stewénius, Engels and Nistér's Gröbner-basis form: the four-dimensional
//! null space of the epipolar constraints, ten cubic constraints, and the 10×10 action
//! matrix of multiplication by x) inside a seeded RANSAC with OpenCV's adaptive iteration
//! count and Sampson error.

use crate::eigen::{self, Mat};
use crate::rng::Rng;

/// Row-major 3×3, `x_bᵀ E x_a = 0` for a point seen at `x_a` in the first view and `x_b` in
/// the second (homogeneous normalised coordinates).
pub type Essential = [f64; 9];

/// Exponents of x, y, z of the 20 monomials up to degree 3: the ten cubics first (the
/// Gröbner basis eliminates them), then the quotient ring's basis.
const EXP: [(u8, u8, u8); 20] = [
    (3, 0, 0),
    (2, 1, 0),
    (2, 0, 1),
    (1, 2, 0),
    (1, 1, 1),
    (1, 0, 2),
    (0, 3, 0),
    (0, 2, 1),
    (0, 1, 2),
    (0, 0, 3),
    (2, 0, 0),
    (1, 1, 0),
    (1, 0, 1),
    (0, 2, 0),
    (0, 1, 1),
    (0, 0, 2),
    (1, 0, 0),
    (0, 1, 0),
    (0, 0, 1),
    (0, 0, 0),
];

const fn index_of(e: (u8, u8, u8)) -> usize {
    let mut i = 0;
    while i < 20 {
        if EXP[i].0 == e.0 && EXP[i].1 == e.1 && EXP[i].2 == e.2 {
            return i;
        }
        i += 1;
    }
    panic!("no such monomial")
}

/// Product of a degree-≤2 monomial (index 10..20) and a degree-≤1 one (16..20).
const MUL: [[usize; 4]; 10] = {
    let mut t = [[0usize; 4]; 10];
    let mut i = 0;
    while i < 10 {
        let mut j = 0;
        while j < 4 {
            let (a, b) = (EXP[10 + i], EXP[16 + j]);
            t[i][j] = index_of((a.0 + b.0, a.1 + b.1, a.2 + b.2));
            j += 1;
        }
        i += 1;
    }
    t
};

/// Coefficients of x, y, z, 1.
type P1 = [f64; 4];
/// Coefficients of x², xy, xz, y², yz, z², x, y, z, 1.
type P2 = [f64; 10];
/// Coefficients in [`EXP`] order.
type P3 = [f64; 20];

fn mul11(a: &P1, b: &P1) -> P2 {
    [
        a[0] * b[0],
        a[0] * b[1] + a[1] * b[0],
        a[0] * b[2] + a[2] * b[0],
        a[1] * b[1],
        a[1] * b[2] + a[2] * b[1],
        a[2] * b[2],
        a[0] * b[3] + a[3] * b[0],
        a[1] * b[3] + a[3] * b[1],
        a[2] * b[3] + a[3] * b[2],
        a[3] * b[3],
    ]
}

fn mul21_into(a: &P2, b: &P1, scale: f64, out: &mut P3) {
    for (i, &ai) in a.iter().enumerate() {
        if ai == 0.0 {
            continue;
        }
        for (j, &bj) in b.iter().enumerate() {
            out[MUL[i][j]] += scale * ai * bj;
        }
    }
}

fn add2(a: &mut P2, b: &P2, s: f64) {
    for (x, y) in a.iter_mut().zip(b) {
        *x += s * y;
    }
}

/// Gauss–Jordan with full pivoting on a `rows × cols` row-major matrix, in place; returns
/// the pivot column of each row, at most `limit` rows, and how many were found.
fn rref<const R: usize, const C: usize>(
    m: &mut [[f64; C]; R],
    pivots: &mut [usize; R],
    limit: usize,
) -> usize {
    let mut used = [false; C];
    let mut rank = 0;
    for row in 0..R.min(limit) {
        let (mut best, mut br, mut bc) = (0.0f64, 0, 0);
        for (r, mr) in m.iter().enumerate().skip(row) {
            for (c, &v) in mr.iter().enumerate() {
                if !used[c] && v.abs() > best {
                    (best, br, bc) = (v.abs(), r, c);
                }
            }
        }
        if best < 1e-12 {
            break;
        }
        m.swap(row, br);
        used[bc] = true;
        pivots[row] = bc;
        let inv = 1.0 / m[row][bc];
        for v in m[row].iter_mut() {
            *v *= inv;
        }
        for r in 0..R {
            if r != row {
                let f = m[r][bc];
                if f != 0.0 {
                    for c in 0..C {
                        m[r][c] -= f * m[row][c];
                    }
                }
            }
        }
        rank += 1;
    }
    rank
}

/// The essential matrices (up to 10, each of unit Frobenius norm) consistent with five
/// correspondences; returns how many were written to `out`.
pub fn five_point(a: &[[f64; 2]; 5], b: &[[f64; 2]; 5], out: &mut [Essential; 10]) -> usize {
    // x_bᵀ E x_a = Σ_rc b[r] a[c] E[rc]
    let mut q = [[0f64; 9]; 5];
    for i in 0..5 {
        let xa = [a[i][0], a[i][1], 1.0];
        let xb = [b[i][0], b[i][1], 1.0];
        for r in 0..3 {
            for c in 0..3 {
                q[i][3 * r + c] = xb[r] * xa[c];
            }
        }
    }
    let mut piv = [0usize; 5];
    if rref(&mut q, &mut piv, 5) < 5 {
        return 0;
    }
    // the four null vectors: one per free column
    let mut basis = [[0f64; 9]; 4];
    let mut k = 0;
    for free in 0..9 {
        if piv.contains(&free) {
            continue;
        }
        basis[k][free] = 1.0;
        for (row, &p) in piv.iter().enumerate() {
            basis[k][p] = -q[row][free];
        }
        k += 1;
    }
    // E(x, y, z) = x·X + y·Y + z·Z + W, entry by entry
    let e: [P1; 9] = std::array::from_fn(|i| [basis[0][i], basis[1][i], basis[2][i], basis[3][i]]);
    let at = |r: usize, c: usize| &e[3 * r + c];
    // E·Eᵀ (symmetric) and its trace
    let mut eet = [[0f64; 10]; 9];
    for i in 0..3 {
        for j in i..3 {
            let mut s = [0f64; 10];
            for k in 0..3 {
                add2(&mut s, &mul11(at(i, k), at(j, k)), 1.0);
            }
            eet[3 * i + j] = s;
            eet[3 * j + i] = s;
        }
    }
    let mut trace = [0f64; 10];
    for i in 0..3 {
        add2(&mut trace, &eet[4 * i], 1.0);
    }
    // ten cubic constraints: 2·E·Eᵀ·E − tr(E·Eᵀ)·E = 0 (nine) and det E = 0
    let mut m = [[0f64; 20]; 10];
    for i in 0..3 {
        for j in 0..3 {
            let row = &mut m[3 * i + j];
            for k in 0..3 {
                mul21_into(&eet[3 * i + k], at(k, j), 2.0, row);
            }
            mul21_into(&trace, at(i, j), -1.0, row);
        }
    }
    let minor = |r0: usize, r1: usize, c0: usize, c1: usize| {
        let mut s = mul11(at(r0, c0), at(r1, c1));
        add2(&mut s, &mul11(at(r0, c1), at(r1, c0)), -1.0);
        s
    };
    mul21_into(&minor(1, 2, 1, 2), at(0, 0), 1.0, &mut m[9]);
    mul21_into(&minor(1, 2, 0, 2), at(0, 1), -1.0, &mut m[9]);
    mul21_into(&minor(1, 2, 0, 1), at(0, 2), 1.0, &mut m[9]);
    // eliminate the cubics: Gauss–Jordan on their ten columns (partial pivoting)
    for col in 0..10 {
        let p = (col..10)
            .max_by(|&x, &y| m[x][col].abs().total_cmp(&m[y][col].abs()))
            .unwrap_or(col);
        if m[p][col].abs() < 1e-14 {
            return 0;
        }
        m.swap(col, p);
        let inv = 1.0 / m[col][col];
        for v in m[col].iter_mut() {
            *v *= inv;
        }
        for r in 0..10 {
            if r != col {
                let f = m[r][col];
                if f != 0.0 {
                    for c in col..20 {
                        m[r][c] -= f * m[col][c];
                    }
                }
            }
        }
    }
    // action of ×x on the basis [x², xy, xz, y², yz, z², x, y, z, 1]: the first six land on
    // the cubics x³, x²y, x²z, xy², xyz, xz² (= −their reduced rows), the rest on the basis
    let mut action: Mat = [[0.0; 10]; 10];
    for i in 0..6 {
        for j in 0..10 {
            action[i][j] = -m[i][10 + j];
        }
    }
    action[6][0] = 1.0;
    action[7][1] = 1.0;
    action[8][2] = 1.0;
    action[9][6] = 1.0;
    let Some(values) = eigen::eigenvalues(action) else {
        return 0;
    };
    let mut n = 0;
    for &(re, im) in values.iter() {
        if im != 0.0 {
            continue;
        }
        let mut shifted = action;
        for (i, row) in shifted.iter_mut().enumerate() {
            row[i] -= re;
        }
        let Some(v) = null_vector(shifted) else {
            continue;
        };
        if v[9].abs() < 1e-12 {
            continue;
        }
        let (x, y, z) = (v[6] / v[9], v[7] / v[9], v[8] / v[9]);
        let mut em = [0f64; 9];
        for (i, c) in e.iter().enumerate() {
            em[i] = x * c[0] + y * c[1] + z * c[2] + c[3];
        }
        let norm = em.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !(norm > 0.0 && norm.is_finite()) {
            continue;
        }
        for v in em.iter_mut() {
            *v /= norm;
        }
        out[n] = em;
        n += 1;
    }
    n
}

/// A unit vector in the null space of a rank-9 10×10 matrix.
fn null_vector(mut m: Mat) -> Option<[f64; 10]> {
    let mut piv = [0usize; 10];
    // nine pivots, the largest first: the column left over is the free one
    let rank = rref(&mut m, &mut piv, 9);
    if rank < 9 {
        return None;
    }
    let pivots = &piv[..9];
    let free = (0..10).find(|c| !pivots.contains(c))?;
    let mut v = [0f64; 10];
    v[free] = 1.0;
    for (row, &p) in pivots.iter().enumerate() {
        v[p] = -m[row][free];
    }
    Some(v)
}

/// Sampson's first-order distance², normalised units (OpenCV's `EMEstimatorCallback`).
pub fn sampson_error(e: &Essential, a: [f64; 2], b: [f64; 2]) -> f64 {
    let xa = [a[0], a[1], 1.0];
    let xb = [b[0], b[1], 1.0];
    let ex = [
        e[0] * xa[0] + e[1] * xa[1] + e[2],
        e[3] * xa[0] + e[4] * xa[1] + e[5],
        e[6] * xa[0] + e[7] * xa[1] + e[8],
    ];
    let etx = [
        e[0] * xb[0] + e[3] * xb[1] + e[6],
        e[1] * xb[0] + e[4] * xb[1] + e[7],
    ];
    let d = xb[0] * ex[0] + xb[1] * ex[1] + ex[2];
    d * d / (ex[0] * ex[0] + ex[1] * ex[1] + etx[0] * etx[0] + etx[1] * etx[1])
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacParams {
    /// Inlier threshold on the Sampson distance, normalised units (pixels ÷ focal length).
    pub threshold: f64,
    pub confidence: f64,
    pub max_iterations: usize,
    pub seed: u64,
}

impl Default for RansacParams {
    fn default() -> Self {
        RansacParams {
            threshold: 1e-3,
            confidence: 0.999,
            max_iterations: 1000,
            seed: 0x5eed,
        }
    }
}

/// The best model and its inlier count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub e: Essential,
    pub inliers: usize,
}

/// RANSAC over [`five_point`], reseeded on every call so one input gives one answer.
#[derive(Debug, Clone)]
pub struct EssentialRansac {
    pub params: RansacParams,
    mask: Vec<bool>,
    best: Vec<bool>,
}

/// OpenCV's `RANSACUpdateNumIters`.
fn update_iterations(confidence: f64, outlier_share: f64, max: usize) -> usize {
    let num = (1.0 - confidence).max(f64::MIN_POSITIVE).ln();
    let denom = 1.0 - (1.0 - outlier_share).powi(5);
    if denom < f64::MIN_POSITIVE {
        return 0;
    }
    let denom = denom.ln();
    if denom >= 0.0 || -num >= max as f64 * -denom {
        max
    } else {
        (num / denom).round() as usize
    }
}

impl EssentialRansac {
    /// Buffers for up to `capacity` correspondences.
    pub fn new(params: RansacParams, capacity: usize) -> Self {
        EssentialRansac {
            params,
            mask: Vec::with_capacity(capacity),
            best: Vec::with_capacity(capacity),
        }
    }

    /// The inlier mask of the last [`Self::estimate`].
    pub fn inliers(&self) -> &[bool] {
        &self.best
    }

    pub fn estimate(&mut self, a: &[[f64; 2]], b: &[[f64; 2]]) -> Option<Estimate> {
        let n = a.len().min(b.len());
        self.best.clear();
        self.best.resize(n, false);
        self.mask.clear();
        self.mask.resize(n, false);
        if n < 5 {
            return None;
        }
        let t2 = self.params.threshold * self.params.threshold;
        let mut rng = Rng::new(self.params.seed);
        let mut models = [[0f64; 9]; 10];
        let mut best: Option<Estimate> = None;
        let mut iterations = self.params.max_iterations;
        let mut it = 0;
        while it < iterations {
            it += 1;
            let mut idx = [0usize; 5];
            if n == 5 {
                idx = [0, 1, 2, 3, 4];
            } else {
                let mut k = 0;
                while k < 5 {
                    let c = rng.below(n);
                    if !idx[..k].contains(&c) {
                        idx[k] = c;
                        k += 1;
                    }
                }
            }
            let sa: [[f64; 2]; 5] = std::array::from_fn(|i| a[idx[i]]);
            let sb: [[f64; 2]; 5] = std::array::from_fn(|i| b[idx[i]]);
            let count = five_point(&sa, &sb, &mut models);
            for e in &models[..count] {
                let mut good = 0;
                for (i, m) in self.mask.iter_mut().enumerate() {
                    *m = sampson_error(e, a[i], b[i]) <= t2;
                    good += *m as usize;
                }
                if good > best.map_or(4, |b| b.inliers.max(4)) {
                    std::mem::swap(&mut self.mask, &mut self.best);
                    best = Some(Estimate {
                        e: *e,
                        inliers: good,
                    });
                    iterations = update_iterations(
                        self.params.confidence,
                        (n - good) as f64 / n as f64,
                        iterations,
                    );
                }
            }
            if n == 5 {
                break;
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rotation about an axis (Rodrigues), row-major.
    fn rotation(axis: [f64; 3], angle: f64) -> [[f64; 3]; 3] {
        let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
        let (x, y, z) = (axis[0] / n, axis[1] / n, axis[2] / n);
        let (s, c) = angle.sin_cos();
        let t = 1.0 - c;
        [
            [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
            [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
            [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
        ]
    }

    /// A second camera at `x_b = R x_a + t`: points in front of both, their projections, and
    /// the true E = [t]× R (unit norm).
    fn scene(seed: u64, n: usize, outliers: usize) -> (Vec<[f64; 2]>, Vec<[f64; 2]>, Essential) {
        let mut rng = Rng::new(seed);
        let mut u = || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let r = rotation([u() - 0.5, u() - 0.5, u() - 0.5], 0.3 * u() + 0.05);
        let t = [u() - 0.5, u() * 0.2 - 0.1, u() * 0.2 - 0.1];
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for i in 0..n {
            let p = [u() * 4.0 - 2.0, u() * 3.0 - 1.5, u() * 4.0 + 3.0];
            let q = [
                r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + t[0],
                r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + t[1],
                r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + t[2],
            ];
            a.push([p[0] / p[2], p[1] / p[2]]);
            if i < outliers {
                b.push([u() - 0.5, u() - 0.5]);
            } else {
                b.push([q[0] / q[2], q[1] / q[2]]);
            }
        }
        let tx = [[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]];
        let mut e = [0f64; 9];
        for i in 0..3 {
            for j in 0..3 {
                e[3 * i + j] = (0..3).map(|k| tx[i][k] * r[k][j]).sum();
            }
        }
        let norm = e.iter().map(|v| v * v).sum::<f64>().sqrt();
        e.iter_mut().for_each(|v| *v /= norm);
        (a, b, e)
    }

    fn distance(a: &Essential, b: &Essential) -> f64 {
        let plus: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
        let minus: f64 = a.iter().zip(b).map(|(x, y)| (x + y).powi(2)).sum();
        plus.min(minus).sqrt()
    }

    #[test]
    fn five_points_give_the_true_essential_matrix_among_their_solutions() {
        let mut models = [[0f64; 9]; 10];
        for seed in 0..200 {
            let (a, b, truth) = scene(seed, 5, 0);
            let n = five_point(
                &std::array::from_fn(|i| a[i]),
                &std::array::from_fn(|i| b[i]),
                &mut models,
            );
            assert!(n > 0 && n <= 10, "seed {seed}: {n} solutions");
            let best = models[..n]
                .iter()
                .map(|m| distance(m, &truth))
                .fold(f64::INFINITY, f64::min);
            assert!(best < 1e-6, "seed {seed}: nearest solution {best:e} away");
            for m in &models[..n] {
                for i in 0..5 {
                    assert!(sampson_error(m, a[i], b[i]) < 1e-16, "seed {seed}");
                }
            }
        }
    }

    #[test]
    fn ransac_finds_the_motion_among_40_percent_outliers_and_flags_them() {
        for seed in 0..10 {
            let (a, b, truth) = scene(1000 + seed, 200, 80);
            let mut ransac = EssentialRansac::new(
                RansacParams {
                    threshold: 1e-4,
                    ..RansacParams::default()
                },
                200,
            );
            let est = ransac.estimate(&a, &b).expect("a model");
            // the best minimal model, unrefined (as OpenCV returns it): close, not exact
            let d = distance(&est.e, &truth);
            assert!(
                d < 1e-2,
                "seed {seed}: {d:e} from the truth, {} inliers",
                est.inliers
            );
            assert!(est.inliers >= 120, "seed {seed}: {} inliers", est.inliers);
            // the planted outliers are (nearly all) rejected
            let flagged = ransac.inliers()[..80].iter().filter(|&&m| m).count();
            assert!(flagged <= 2, "seed {seed}: {flagged} outliers kept");
            // one input, one answer
            assert_eq!(ransac.estimate(&a, &b), Some(est));
        }
    }
}
