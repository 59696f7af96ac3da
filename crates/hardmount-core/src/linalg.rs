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
    fn refuses_singular() {
        // Rank 1.
        let m = [1.0, 2.0, 2.0, 4.0];
        assert_eq!(invert(2, &m).unwrap_err().0, 1);
        assert!(invert(2, &[0.0; 4]).is_err());
        assert_eq!(invert(0, &[]).unwrap(), Vec::<f64>::new());
    }
}
