//! Filtered-error LMS: the filtered error (31) and the normalized update (34), (45).

use crate::{block_diagonal::BlockDiagonal, Cascade, StateSpaceState};

/// The filters of the update: `N(q)` for the regressor and `H^-1 N P2hat^-1` for the error.
#[derive(Debug, Clone, PartialEq)]
pub struct FilteredError {
    /// The noise-shaping filter `N(q)`, eq. (48), scalar and applied per channel.
    pub(crate) n_filter: Cascade,
    /// `psi`, `s psi`, `s^2 psi` of the error filter (`psi = H^-1 N / s^2`), each applied to
    /// every `a1` channel.
    pub(crate) derivs: [Cascade; 3],
    /// Combines the `3 n_sens` derivative channels into the `n_act` filtered errors.
    pub(crate) mixing: BlockDiagonal,
}

impl FilteredError {
    /// The noise-shaping filter `N(q)`.
    pub fn n_filter(&self) -> &Cascade {
        &self.n_filter
    }

    /// The three derivative cascades.
    pub fn derivs(&self) -> &[Cascade; 3] {
        &self.derivs
    }

    /// The mixing state space.
    pub fn mixing(&self) -> &BlockDiagonal {
        &self.mixing
    }

    /// The filtered regressor `phi = N(q) psi(k)` of eq. (34).
    #[inline]
    pub(crate) fn filtered_regressor(
        &self,
        n_state: &mut [[f64; 2]],
        psi: &[f64],
        phi: &mut [f64],
    ) {
        self.n_filter.process_lanes(n_state, psi, phi);
    }

    /// Eq. (31): `e = H^-1 N P2hat^-1 a1`, as `mixing([d0 a1; d1 a1; d2 a1])`; `v` is the
    /// `3 n_sens` scratch of derivative channels.
    #[inline]
    pub(crate) fn error(
        &self,
        deriv_states: &mut [alloc::vec::Vec<[f64; 2]>; 3],
        mix_state: &mut StateSpaceState,
        a1: &[f64],
        v: &mut [f64],
        e: &mut [f64],
    ) {
        let p = a1.len();
        for ((d, z), v) in self
            .derivs
            .iter()
            .zip(deriv_states)
            .zip(v.chunks_exact_mut(p))
        {
            d.process_lanes(z, a1, v);
        }
        self.mixing.process(mix_state, v, e);
    }

    /// Multiply-adds of [`Self::filtered_regressor`] and [`Self::error`] per sample.
    pub(crate) fn macs(&self, n_ref: usize, n_sens: usize) -> usize {
        let derivs: usize = self.derivs.iter().map(Cascade::len).sum();
        2 * n_ref * 5 * self.n_filter.len() + n_sens * 5 * derivs + self.mixing.macs_per_sample()
    }
}

/// Eq. (45): `mu = mu_bar / (eps + phi^T phi)`.
#[inline]
pub(crate) fn step_size(phi: &[f64], mu_bar: f64, eps: f64) -> f64 {
    mu_bar / (eps + super::generalized_fir::dot(phi, phi))
}

/// Eq. (34): `W <- W - mu e phi^T`, `W` row-major in `w` (`e.len()` rows of `phi.len()`).
/// Returns `||W||^2` after the update (for the guard).
#[inline]
pub(crate) fn update(w: &mut [f64], e: &[f64], phi: &[f64], mu: f64) -> f64 {
    let n = phi.len();
    debug_assert_eq!(w.len(), n * e.len());
    if n == 0 {
        return 0.0;
    }
    for (row, &e) in w.chunks_exact_mut(n).zip(e) {
        let g = mu * e;
        for (w, &p) in row.iter_mut().zip(phi) {
            *w -= g * p;
        }
    }
    super::generalized_fir::dot(w, w)
}

/// Multiply-adds of [`update`]: `phi^T phi`, one `mu e_i` per row and the rank-one update.
pub(crate) fn update_macs(n_phi: usize, n_act: usize) -> usize {
    n_phi + n_act * (1 + n_phi)
}
