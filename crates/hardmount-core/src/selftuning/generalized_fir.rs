//! The generalized FIR filter, eqs. (23)-(27): fixed poles in the weak integrator `H(q)`,
//! tuned zeros in `W`.

use crate::Cascade;

/// `u_FF(k) = H(q) (W(k) psi(k))` with the regressor `psi(k) = [a0(k); beta H(q) a0(k)]`.
#[derive(Debug, Clone, PartialEq)]
pub struct GeneralizedFir {
    /// The weak integrator `H(q)`, eqs. (16)-(17), applied per channel.
    pub(crate) h: Cascade,
    /// Scaling of eq. (46), `1 / ||H(q)||_2`, so both halves of `psi` have similar power.
    pub(crate) beta: f64,
}

impl GeneralizedFir {
    /// The weak integrator.
    pub fn h(&self) -> &Cascade {
        &self.h
    }

    /// The scaling `beta` of eq. (46).
    pub fn beta(&self) -> f64 {
        self.beta
    }

    /// Eq. (25): `psi = [a0; beta H a0]`, advancing the `H` bank over the `n_ref` channels.
    #[inline]
    pub(crate) fn regressor(&self, h_state: &mut [[f64; 2]], a0: &[f64], psi: &mut [f64]) {
        debug_assert_eq!(psi.len(), 2 * a0.len());
        let (head, tail) = psi.split_at_mut(psi.len() / 2);
        super::copy(head, a0);
        self.h.process_lanes(h_state, a0, tail);
        for v in tail {
            *v *= self.beta;
        }
    }

    /// Eq. (27): `u_FF = H (W psi)`, `W` row-major in `w` (`u_ff.len()` rows of
    /// `psi.len()`), advancing the `H` bank over the `n_act` channels.
    #[inline]
    pub(crate) fn output(
        &self,
        uff_state: &mut [[f64; 2]],
        w: &[f64],
        psi: &[f64],
        u_ff: &mut [f64],
    ) {
        let n = psi.len();
        debug_assert_eq!(w.len(), n * u_ff.len());
        if n > 0 {
            for (r, row) in u_ff.iter_mut().zip(w.chunks_exact(n)) {
                *r = dot(row, psi);
            }
        }
        self.h.process_lanes_in_place(uff_state, u_ff);
    }

    /// Multiply-adds of [`Self::regressor`] and [`Self::output`] per sample.
    pub(crate) fn macs(&self, n_ref: usize, n_act: usize) -> usize {
        let bank = 5 * self.h.len();
        n_ref * (bank + 1) + n_act * (2 * n_ref + bank)
    }
}

/// Dot product with four partial sums, so that the compiler can keep several lanes busy
/// (a single running sum fixes the order of the additions and cannot be vectorized).
#[inline(always)]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let (a4, b4) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (a4.remainder(), b4.remainder());
    for (a, b) in a4.zip(b4) {
        for l in 0..4 {
            acc[l] += a[l] * b[l];
        }
    }
    let mut tail = 0.0;
    for (a, b) in ra.iter().zip(rb) {
        tail += a * b;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}
