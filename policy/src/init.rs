//! Seeded orthogonal initialisation (as CleanRL's `layer_init`): hidden layers with gain √2,
//! the policy head with 0.01 (near-uniform first actions), the value head with 1; biases 0.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// A `rows × cols` matrix (row-major) with orthonormal rows (rows ≤ cols) or columns
/// (rows > cols), times `gain`: modified Gram–Schmidt on a Gaussian matrix.
pub fn orthogonal(rows: usize, cols: usize, gain: f32, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let transpose = rows > cols;
    let (r, c) = if transpose {
        (cols, rows)
    } else {
        (rows, cols)
    };
    let mut m: Vec<f64> = (0..r * c)
        .map(|_| StandardNormal.sample(rng))
        .collect::<Vec<f64>>();
    for i in 0..r {
        for j in 0..i {
            let dot: f64 = (0..c).map(|k| m[i * c + k] * m[j * c + k]).sum();
            for k in 0..c {
                m[i * c + k] -= dot * m[j * c + k];
            }
        }
        let norm = (0..c).map(|k| m[i * c + k].powi(2)).sum::<f64>().sqrt();
        let norm = if norm > 1e-12 { norm } else { 1.0 };
        for k in 0..c {
            m[i * c + k] /= norm;
        }
    }
    let mut out = vec![0f32; rows * cols];
    for i in 0..r {
        for k in 0..c {
            let v = (m[i * c + k] * gain as f64) as f32;
            if transpose {
                out[k * cols + i] = v;
            } else {
                out[i * cols + k] = v;
            }
        }
    }
    out
}

/// The gain for a parameter by name.
pub fn gain_for(name: &str) -> f32 {
    if name.starts_with("policy.") {
        0.01
    } else if name.starts_with("value.") {
        1.0
    } else {
        std::f32::consts::SQRT_2
    }
}

/// Values for every parameter of `arch`, seeded.
pub fn initial_values(arch: &crate::Arch, seed: u64) -> Vec<Vec<f32>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0a11_ce5e_ed00_0001);
    arch.params()
        .iter()
        .map(|p| {
            if p.name.ends_with(".bias") {
                vec![0.0; p.shape.iter().product()]
            } else {
                let rows = p.shape[0];
                let cols = p.shape[1..].iter().product();
                orthogonal(rows, cols, gain_for(&p.name), &mut rng)
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_are_orthonormal_times_gain() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for (r, c) in [(4, 9), (9, 4), (5, 5)] {
            let m = orthogonal(r, c, 2.0, &mut rng);
            // the smaller side is orthonormal: check MᵀM or MMᵀ = 4 I
            let (n, stride, along) = if r <= c { (r, c, c) } else { (c, 1, r) };
            for i in 0..n {
                for j in 0..n {
                    let dot: f32 = (0..along)
                        .map(|k| {
                            let (a, b) = if r <= c {
                                (m[i * stride + k], m[j * stride + k])
                            } else {
                                (m[k * c + i], m[k * c + j])
                            };
                            a * b
                        })
                        .sum();
                    let want = if i == j { 4.0 } else { 0.0 };
                    assert!((dot - want).abs() < 1e-4, "{r}x{c} [{i},{j}] = {dot}");
                }
            }
        }
    }
}
