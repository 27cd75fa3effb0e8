//! Real eigenvalues of a small dense matrix: reduction to Hessenberg form by stabilised
//! elimination, then Francis double-shift QR (the classic `elmhes` + `hqr`). Used on the
//! five-point solver's 10×10 action matrix; fixed size, no allocation.

pub const N: usize = 10;
pub type Mat = [[f64; N]; N];

/// Eigenvalues `(re, im)` of `a`, or `None` if QR did not converge in 30 sweeps per value.
pub fn eigenvalues(mut a: Mat) -> Option<[(f64, f64); N]> {
    hessenberg(&mut a);
    hqr(&mut a)
}

fn hessenberg(a: &mut Mat) {
    let n = N;
    for m in 1..n - 1 {
        let mut x = 0.0f64;
        let mut i = m;
        for (j, row) in a.iter().enumerate().skip(m) {
            if row[m - 1].abs() > x.abs() {
                x = row[m - 1];
                i = j;
            }
        }
        if i != m {
            a.swap(i, m);
            for row in a.iter_mut() {
                row.swap(i, m);
            }
        }
        if x != 0.0 {
            for i in m + 1..n {
                let mut y = a[i][m - 1];
                if y != 0.0 {
                    y /= x;
                    a[i][m - 1] = y;
                    for j in m..n {
                        a[i][j] -= y * a[m][j];
                    }
                    for row in a.iter_mut() {
                        row[m] += y * row[i];
                    }
                }
            }
        }
    }
    for (i, row) in a.iter_mut().enumerate() {
        for v in row.iter_mut().take(i.saturating_sub(1)) {
            *v = 0.0;
        }
    }
}

fn sign(a: f64, b: f64) -> f64 {
    if b >= 0.0 {
        a.abs()
    } else {
        -a.abs()
    }
}

fn hqr(a: &mut Mat) -> Option<[(f64, f64); N]> {
    let n = N;
    let mut w_out = [(0.0, 0.0); N];
    let mut anorm = 0.0;
    for i in 0..n {
        for j in i.saturating_sub(1)..n {
            anorm += a[i][j].abs();
        }
    }
    let mut nn = n as isize - 1;
    let mut t = 0.0;
    while nn >= 0 {
        let mut its = 0;
        loop {
            let nu = nn as usize;
            let mut l = nu;
            while l >= 1 {
                let mut s = a[l - 1][l - 1].abs() + a[l][l].abs();
                if s == 0.0 {
                    s = anorm;
                }
                if a[l][l - 1].abs() + s == s {
                    a[l][l - 1] = 0.0;
                    break;
                }
                l -= 1;
            }
            let mut x = a[nu][nu];
            if l == nu {
                w_out[nu] = (x + t, 0.0);
                nn -= 1;
                break;
            }
            let mut y = a[nu - 1][nu - 1];
            let mut w = a[nu][nu - 1] * a[nu - 1][nu];
            if l == nu - 1 {
                let p = 0.5 * (y - x);
                let q = p * p + w;
                let mut z = q.abs().sqrt();
                x += t;
                if q >= 0.0 {
                    z = p + sign(z, p);
                    let hi = x + z;
                    let lo = if z != 0.0 { x - w / z } else { hi };
                    w_out[nu - 1] = (hi, 0.0);
                    w_out[nu] = (lo, 0.0);
                } else {
                    w_out[nu - 1] = (x + p, -z);
                    w_out[nu] = (x + p, z);
                }
                nn -= 2;
                break;
            }
            if its == 30 {
                return None;
            }
            if its == 10 || its == 20 {
                t += x;
                for i in 0..=nu {
                    a[i][i] -= x;
                }
                let s = a[nu][nu - 1].abs() + a[nu - 1][nu - 2].abs();
                x = 0.75 * s;
                y = x;
                w = -0.4375 * s * s;
            }
            its += 1;
            let mut m = nu - 2;
            let (mut p, mut q, mut r);
            loop {
                let z = a[m][m];
                let r1 = x - z;
                let s1 = y - z;
                p = (r1 * s1 - w) / a[m + 1][m] + a[m][m + 1];
                q = a[m + 1][m + 1] - z - r1 - s1;
                r = a[m + 2][m + 1];
                let s = p.abs() + q.abs() + r.abs();
                p /= s;
                q /= s;
                r /= s;
                if m == l {
                    break;
                }
                let u = a[m][m - 1].abs() * (q.abs() + r.abs());
                let v = p.abs() * (a[m - 1][m - 1].abs() + z.abs() + a[m + 1][m + 1].abs());
                if u + v == v {
                    break;
                }
                m -= 1;
            }
            for i in m + 2..=nu {
                a[i][i - 2] = 0.0;
                if i != m + 2 {
                    a[i][i - 3] = 0.0;
                }
            }
            let mut k = m;
            while k < nu {
                if k != m {
                    p = a[k][k - 1];
                    q = a[k + 1][k - 1];
                    r = 0.0;
                    if k != nu - 1 {
                        r = a[k + 2][k - 1];
                    }
                    x = p.abs() + q.abs() + r.abs();
                    if x != 0.0 {
                        p /= x;
                        q /= x;
                        r /= x;
                    }
                }
                let s = sign((p * p + q * q + r * r).sqrt(), p);
                if s != 0.0 {
                    if k == m {
                        if l != m {
                            a[k][k - 1] = -a[k][k - 1];
                        }
                    } else {
                        a[k][k - 1] = -s * x;
                    }
                    p += s;
                    x = p / s;
                    y = q / s;
                    let z = r / s;
                    q /= p;
                    r /= p;
                    for j in k..=nu {
                        let mut pp = a[k][j] + q * a[k + 1][j];
                        if k != nu - 1 {
                            pp += r * a[k + 2][j];
                            a[k + 2][j] -= pp * z;
                        }
                        a[k + 1][j] -= pp * y;
                        a[k][j] -= pp * x;
                    }
                    let mmin = if nu < k + 3 { nu } else { k + 3 };
                    for i in l..=mmin {
                        let mut pp = x * a[i][k] + y * a[i][k + 1];
                        if k != nu - 1 {
                            pp += z * a[i][k + 2];
                            a[i][k + 2] -= pp * r;
                        }
                        a[i][k + 1] -= pp * q;
                        a[i][k] -= pp;
                    }
                }
                k += 1;
            }
        }
    }
    Some(w_out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A = P·D·P⁻¹ with known real values and one complex pair (a 2×2 rotation block).
    #[test]
    fn eigenvalues_of_a_similarity_transform_are_recovered() {
        let vals = [-3.0, -1.5, -0.2, 0.0, 0.7, 1.0, 2.5, 4.0];
        let mut d = [[0.0; N]; N];
        for (i, v) in vals.iter().enumerate() {
            d[i][i] = *v;
        }
        // complex pair 0.5 ± 2i
        d[8][8] = 0.5;
        d[9][9] = 0.5;
        d[8][9] = 2.0;
        d[9][8] = -2.0;
        // P: unit lower triangular (inverse easy) times a permutation-free mix
        let mut p = [[0.0; N]; N];
        let mut pinv = [[0.0; N]; N];
        for i in 0..N {
            p[i][i] = 1.0;
            pinv[i][i] = 1.0;
        }
        for i in 1..N {
            p[i][i - 1] = 0.3 + 0.1 * i as f64;
        }
        // inverse of a bidiagonal unit-lower matrix by forward substitution
        for col in 0..N {
            for i in col + 1..N {
                pinv[i][col] = -p[i][i - 1] * pinv[i - 1][col];
            }
        }
        let mul = |a: &Mat, b: &Mat| {
            let mut c = [[0.0; N]; N];
            for i in 0..N {
                for j in 0..N {
                    c[i][j] = (0..N).map(|k| a[i][k] * b[k][j]).sum();
                }
            }
            c
        };
        let a = mul(&mul(&p, &d), &pinv);
        let got = eigenvalues(a).unwrap();
        let mut real: Vec<f64> = got.iter().filter(|v| v.1 == 0.0).map(|v| v.0).collect();
        real.sort_by(f64::total_cmp);
        assert_eq!(real.len(), 8, "{got:?}");
        for (g, w) in real.iter().zip(vals) {
            assert!((g - w).abs() < 1e-8, "{g} vs {w}");
        }
        let complex: Vec<_> = got.iter().filter(|v| v.1 != 0.0).collect();
        assert_eq!(complex.len(), 2);
        for c in complex {
            assert!(
                (c.0 - 0.5).abs() < 1e-8 && (c.1.abs() - 2.0).abs() < 1e-8,
                "{c:?}"
            );
        }
    }
}
