//! Spherical harmonics for view-dependent colour, degrees 0–3, in the real basis 3DGS uses:
//! `colour = max(0, 0.5 + Σ_k c_k · Y_k(d))`, `d` the unit direction from the camera centre to
//! the Gaussian's mean in world axes, `c_0` the DC term and `c_1..` the "rest". The GPU
//! kernels carry the same polynomials (`gpu/common.wgsl`).

use glam::Vec3;
use thiserror::Error;

/// Band-0 constant: colour = 0.5 + C0 · dc.
pub const SH_C0: f32 = 0.282_094_8;
const C1: f32 = 0.488_602_52;
const C2: [f32; 5] = [
    1.092_548_4,
    -1.092_548_4,
    0.315_391_57,
    -1.092_548_4,
    0.546_274_2,
];
const C3: [f32; 7] = [
    -0.590_043_6,
    2.890_611_4,
    -0.457_045_8,
    0.373_176_33,
    -0.457_045_8,
    1.445_305_7,
    -0.590_043_6,
];

/// Coefficients per channel beyond band 0 at the highest degree.
pub const MAX_REST: usize = 15;

/// The highest SH band a map evaluates: 0 (view-independent colour) to 3.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct ShDegree(u8);

#[derive(Debug, Error, PartialEq, Eq)]
#[error("spherical-harmonic degree {0} is not supported: use 0, 1, 2 or 3")]
pub struct ShDegreeError(pub u32);

impl ShDegree {
    pub const ZERO: ShDegree = ShDegree(0);
    pub const MAX: ShDegree = ShDegree(3);

    pub fn new(degree: u32) -> Result<Self, ShDegreeError> {
        if degree <= 3 {
            Ok(ShDegree(degree as u8))
        } else {
            Err(ShDegreeError(degree))
        }
    }

    pub fn get(self) -> u32 {
        self.0 as u32
    }

    /// Coefficients per colour channel beyond band 0: 0, 3, 8 or 15.
    pub fn rest(self) -> usize {
        let b = self.0 as usize + 1;
        b * b - 1
    }

    /// The degree with `rest` coefficients per channel beyond band 0, if there is one.
    pub fn from_rest(rest: usize) -> Option<Self> {
        (0..=3u8).map(ShDegree).find(|d| d.rest() == rest)
    }
}

/// `Y_0..Y_15` at unit direction `d`.
pub fn basis(d: Vec3) -> [f32; 16] {
    let (x, y, z) = (d.x, d.y, d.z);
    let (xx, yy, zz) = (x * x, y * y, z * z);
    [
        SH_C0,
        -C1 * y,
        C1 * z,
        -C1 * x,
        C2[0] * x * y,
        C2[1] * y * z,
        C2[2] * (2.0 * zz - xx - yy),
        C2[3] * x * z,
        C2[4] * (xx - yy),
        C3[0] * y * (3.0 * xx - yy),
        C3[1] * x * y * z,
        C3[2] * y * (4.0 * zz - xx - yy),
        C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
        C3[4] * x * (4.0 * zz - xx - yy),
        C3[5] * z * (xx - yy),
        C3[6] * x * (xx - 3.0 * yy),
    ]
}

/// `∂Y_k/∂(x, y, z)` of the polynomials of [`basis`], with x, y, z independent (the
/// normalisation of the direction is chained separately).
pub fn basis_gradient(d: Vec3) -> [Vec3; 16] {
    let (x, y, z) = (d.x, d.y, d.z);
    let (xx, yy, zz) = (x * x, y * y, z * z);
    [
        Vec3::ZERO,
        Vec3::new(0.0, -C1, 0.0),
        Vec3::new(0.0, 0.0, C1),
        Vec3::new(-C1, 0.0, 0.0),
        C2[0] * Vec3::new(y, x, 0.0),
        C2[1] * Vec3::new(0.0, z, y),
        C2[2] * Vec3::new(-2.0 * x, -2.0 * y, 4.0 * z),
        C2[3] * Vec3::new(z, 0.0, x),
        C2[4] * Vec3::new(2.0 * x, -2.0 * y, 0.0),
        C3[0] * Vec3::new(6.0 * x * y, 3.0 * xx - 3.0 * yy, 0.0),
        C3[1] * Vec3::new(y * z, x * z, x * y),
        C3[2] * Vec3::new(-2.0 * x * y, 4.0 * zz - xx - 3.0 * yy, 8.0 * y * z),
        C3[3] * Vec3::new(-6.0 * x * z, -6.0 * y * z, 6.0 * zz - 3.0 * xx - 3.0 * yy),
        C3[4] * Vec3::new(4.0 * zz - 3.0 * xx - yy, -2.0 * x * y, 8.0 * x * z),
        C3[5] * Vec3::new(2.0 * x * z, -2.0 * y * z, xx - yy),
        C3[6] * Vec3::new(3.0 * xx - 3.0 * yy, -6.0 * x * y, 0.0),
    ]
}

/// The unit direction from the camera centre to `mean` and the distance (0 → +z).
pub fn view_direction(mean: Vec3, camera_centre: Vec3) -> (Vec3, f32) {
    let v = mean - camera_centre;
    let len = v.length();
    if len > 0.0 {
        (v / len, len)
    } else {
        (Vec3::Z, 0.0)
    }
}

/// Colour before the clamp at zero: `0.5 + Σ_k c_k Y_k(d)`.
pub fn raw_colour(dc: Vec3, rest: &[Vec3; MAX_REST], degree: ShDegree, d: Vec3) -> Vec3 {
    let mut c = Vec3::splat(0.5) + dc * SH_C0;
    if degree.rest() > 0 {
        let y = basis(d);
        for (k, coeff) in rest.iter().enumerate().take(degree.rest()) {
            c += *coeff * y[k + 1];
        }
    }
    c
}

/// Gradients of the colour's inputs given `∂L/∂colour` (after the clamp).
pub struct ColourGrads {
    pub dc: Vec3,
    pub rest: [Vec3; MAX_REST],
    /// With respect to the Gaussian's mean, through the view direction.
    pub mean: Vec3,
}

/// Backward of `max(0, raw_colour(..))` at the mean's view direction.
pub fn colour_backward(
    dc: Vec3,
    rest: &[Vec3; MAX_REST],
    degree: ShDegree,
    mean: Vec3,
    camera_centre: Vec3,
    dl_dcolour: Vec3,
) -> ColourGrads {
    let (d, len) = view_direction(mean, camera_centre);
    let raw = raw_colour(dc, rest, degree, d);
    let g = Vec3::select(raw.cmpgt(Vec3::ZERO), dl_dcolour, Vec3::ZERO);
    let mut out = ColourGrads {
        dc: g * SH_C0,
        rest: [Vec3::ZERO; MAX_REST],
        mean: Vec3::ZERO,
    };
    let n = degree.rest();
    if n == 0 || len == 0.0 {
        return out;
    }
    let y = basis(d);
    let dy = basis_gradient(d);
    let mut g_dir = Vec3::ZERO;
    for k in 0..n {
        out.rest[k] = g * y[k + 1];
        g_dir += dy[k + 1] * rest[k].dot(g);
    }
    // d = v / |v|: ∂d/∂v = (I − d dᵀ) / |v|
    out.mean = (g_dir - d * d.dot(g_dir)) / len;
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn degrees_outside_zero_to_three_are_refused_and_rest_counts_match_3dgs() {
        assert_eq!(ShDegree::new(4), Err(ShDegreeError(4)));
        let rest: Vec<usize> = (0..=3).map(|d| ShDegree::new(d).unwrap().rest()).collect();
        assert_eq!(rest, vec![0, 3, 8, 15]);
        assert_eq!(ShDegree::from_rest(8), Some(ShDegree::new(2).unwrap()));
        assert_eq!(ShDegree::from_rest(7), None);
    }

    #[test]
    fn basis_is_orthonormal_over_the_sphere() {
        // ∫ Y_i Y_j dΩ = δ_ij, by a midpoint rule on (θ, φ)
        let (nt, np) = (200, 400);
        let mut gram = [[0.0f64; 16]; 16];
        for a in 0..nt {
            let theta = (a as f64 + 0.5) / nt as f64 * std::f64::consts::PI;
            for b in 0..np {
                let phi = (b as f64 + 0.5) / np as f64 * std::f64::consts::TAU;
                let d = Vec3::new(
                    (theta.sin() * phi.cos()) as f32,
                    (theta.sin() * phi.sin()) as f32,
                    theta.cos() as f32,
                );
                let y = basis(d);
                let w = theta.sin()
                    * (std::f64::consts::PI / nt as f64)
                    * (std::f64::consts::TAU / np as f64);
                for i in 0..16 {
                    for j in 0..16 {
                        gram[i][j] += y[i] as f64 * y[j] as f64 * w;
                    }
                }
            }
        }
        for (i, row) in gram.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 2e-3, "<Y{i}, Y{j}> = {v}");
            }
        }
    }

    #[test]
    fn basis_gradient_matches_central_differences() {
        let p = Vec3::new(0.3, -0.5, 0.8);
        let g = basis_gradient(p);
        let h = 1e-3;
        for axis in 0..3 {
            let mut e = Vec3::ZERO;
            e[axis] = h;
            let (a, b) = (basis(p + e), basis(p - e));
            for k in 0..16 {
                let fd = (a[k] - b[k]) / (2.0 * h);
                assert!(
                    (fd - g[k][axis]).abs() < 1e-3,
                    "Y{k} axis {axis}: {fd} vs {}",
                    g[k][axis]
                );
            }
        }
    }
}
