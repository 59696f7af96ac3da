//! The one dense solve the core needs, done once at build time.

use alloc::{vec, vec::Vec};

/// Inverse of the row-major `n x n` matrix `m` by Gauss-Jordan elimination with partial
/// pivoting. `Err((step, pivot))` when at elimination step `step` the largest remaining
/// pivot is no more than `n * EPSILON` times the largest entry of `m` (numerically singular).
pub(crate) fn invert(n: usize, m: &[f64]) -> Result<Vec<f64>, (usize, f64)> {
    debug_assert_eq!(m.len(), n * n);
    let scale = m.iter().fold(0.0f64, |s, v| s.max(v.abs()));
    let tol = n as f64 * f64::EPSILON * scale;
    let mut a = m.to_vec();
    let mut inv = vec![0.0; n * n];
    for i in 0..n {
        inv[i * n + i] = 1.0;
    }
    for col in 0..n {
        let (piv, best) = (col..n)
            .map(|r| (r, a[r * n + col].abs()))
            .fold((col, -1.0), |b, c| if c.1 > b.1 { c } else { b });
        if best <= tol {
            return Err((col, best));
        }
        if piv != col {
            for j in 0..n {
                a.swap(piv * n + j, col * n + j);
                inv.swap(piv * n + j, col * n + j);
            }
        }
        let p = a[col * n + col];
        for j in 0..n {
            a[col * n + j] /= p;
            inv[col * n + j] /= p;
        }
        for r in (0..n).filter(|&r| r != col) {
            let f = a[r * n + col];
            if f != 0.0 {
                for j in 0..n {
                    a[r * n + j] -= f * a[col * n + j];
                    inv[r * n + j] -= f * inv[col * n + j];
                }
            }
        }
    }
    Ok(inv)
}

/// Solve `m x = b` for the row-major `n x n` matrix `m` in place (Gaussian elimination with
/// partial pivoting; `m` is destroyed, `b` becomes `x`). No allocation, for the per-sample
/// loop solve when some signals are fixed. Returns false, with `b` partly eliminated, when a
/// pivot is no more than `n * EPSILON` times the largest entry (or not finite).
pub(crate) fn solve_in_place(n: usize, m: &mut [f64], b: &mut [f64]) -> bool {
    debug_assert!(m.len() >= n * n && b.len() >= n);
    let scale = m[..n * n].iter().fold(0.0f64, |s, v| s.max(v.abs()));
    let tol = n as f64 * f64::EPSILON * scale;
    for col in 0..n {
        let (piv, best) = (col..n)
            .map(|r| (r, m[r * n + col].abs()))
            .fold((col, -1.0), |b, c| if c.1 > b.1 { c } else { b });
        if !(best > tol && best.is_finite()) {
            return false;
        }
        if piv != col {
            for j in 0..n {
                m.swap(piv * n + j, col * n + j);
            }
            b.swap(piv, col);
        }
        let p = m[col * n + col];
        for r in col + 1..n {
            let f = m[r * n + col] / p;
            if f != 0.0 {
                for j in col..n {
                    m[r * n + j] -= f * m[col * n + j];
                }
                b[r] -= f * b[col];
            }
        }
    }
    for col in (0..n).rev() {
        let mut v = b[col];
        for j in col + 1..n {
            v -= m[col * n + j] * b[j];
        }
        b[col] = v / m[col * n + col];
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_noise;

    #[test]
    fn inverse_times_matrix_is_identity() {
        let n = 6;
        // Diagonally weighted so it is well conditioned, with a zero leading entry to force
        // a row swap.
        let mut m = test_noise(3, n * n);
        for i in 0..n {
            m[i * n + i] += 3.0;
        }
        m[0] = 0.0;
        let inv = invert(n, &m).unwrap();
        for i in 0..n {
            for j in 0..n {
                let v: f64 = (0..n).map(|k| m[i * n + k] * inv[k * n + j]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 1e-13, "({i}, {j}): {v}");
            }
        }
    }

    #[test]
    fn solve_matches_inverse() {
        let n = 5;
        let mut m = test_noise(7, n * n);
        for i in 0..n {
            m[i * n + i] += 2.0;
        }
        m[0] = 0.0;
        let b = test_noise(8, n);
        let inv = invert(n, &m).unwrap();
        let (mut mm, mut x) = (m.clone(), b.clone());
        assert!(solve_in_place(n, &mut mm, &mut x));
        for i in 0..n {
            let want: f64 = (0..n).map(|k| inv[i * n + k] * b[k]).sum();
            assert!((x[i] - want).abs() < 1e-12, "{i}: {} vs {want}", x[i]);
        }
        assert!(!solve_in_place(
            2,
            &mut [1.0, 2.0, 2.0, 4.0],
            &mut [1.0, 1.0]
        ));
        assert!(!solve_in_place(1, &mut [f64::NAN], &mut [1.0]));
    }

    #[test]
    fn refuses_singular() {
        // Rank 1.
        let m = [1.0, 2.0, 2.0, 4.0];
        assert_eq!(invert(2, &m).unwrap_err().0, 1);
        assert!(invert(2, &[0.0; 4]).is_err());
        assert_eq!(invert(0, &[]).unwrap(), Vec::<f64>::new());
    }
}
