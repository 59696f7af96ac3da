//! Feedforward bases: how the reference `a0` becomes the regressor `psi` and how the
//! weights `W` and `psi` become `u_FF`. A basis is one file implementing [`Basis`] plus
//! one line in the `registry!` below.

use super::spec::{Dims, SpecField};
use crate::container::{Container, FormatError, Writer};
use crate::simd::Arith;
use crate::ConfigError;

/// A feedforward basis: `psi(k)` from `a0(k)` and `u_FF(k)` from `W(k)` and `psi(k)`.
/// Coefficients live in `Self`, filter states in `Self::State` (allocated by `new_state`,
/// never per sample).
pub trait Basis: Sized + Clone + core::fmt::Debug + PartialEq {
    /// Its coefficients as a file holds them.
    type Spec: Clone + core::fmt::Debug + PartialEq;
    /// Its filter states.
    type State: Clone + core::fmt::Debug + PartialEq;
    /// Its name in files and the bindings.
    const NAME: &'static str;
    /// Its file entries (docs/export-format.md).
    const FIELDS: &'static [SpecField];

    /// Its entries from a controller file.
    fn read(c: &Container<'_>, dims: Dims) -> Result<Self::Spec, FormatError>;
    /// Its entries into a controller file.
    fn write(spec: &Self::Spec, f: &mut Writer, dims: Dims);
    /// Run-time state values `spec` calls for (an upper bound), checked before building.
    fn state_values(spec: &Self::Spec, dims: Dims) -> u64;
    /// Length of `psi` that `spec` calls for, from its declared sizes (saturating: checked
    /// against the limits before anything of that length is allocated).
    fn regressor_len(spec: &Self::Spec, dims: Dims) -> u64;
    /// Validate `spec` for `dims`.
    fn build(spec: &Self::Spec, dims: Dims) -> Result<Self, ConfigError>;
    /// Length of `psi`.
    fn n_regressor(&self, dims: Dims) -> usize;
    /// Zero states.
    fn new_state(&self, dims: Dims) -> Self::State;
    /// Zero the states in place.
    fn reset(state: &mut Self::State);
    /// `psi(k)` from `a0(k)`, advancing the states.
    fn regressor(&self, state: &mut Self::State, a0: &[f64], psi: &mut [f64]);
    /// `u_FF(k)` from `W` (row-major, `n_act` rows of `n_regressor`) and `psi(k)`.
    fn output(&self, state: &mut Self::State, w: &[f64], psi: &[f64], u_ff: &mut [f64]);
    /// Multiply-adds of `regressor` and `output` per sample.
    fn macs(&self, dims: Dims) -> usize;
    /// `Some(L)` when `psi` is a tapped delay line of `L` taps per reference channel:
    /// `psi[c L + i](k) = psi[c L + i - 1](k - 1)` for `i >= 1`, and zero before the first
    /// sample and after a reset ([`super::update::UpdateCtx::delay_line`]). By default none.
    #[inline(always)]
    fn delay_line(&self) -> Option<usize> {
        None
    }
    /// [`Self::regressor`] with the arithmetic `a` of a dispatched path ([`crate::simd`]);
    /// by default the plain one.
    #[inline(always)]
    fn regressor_with<A: Arith>(&self, a: A, state: &mut Self::State, a0: &[f64], psi: &mut [f64]) {
        let _ = a;
        self.regressor(state, a0, psi);
    }
    /// [`Self::output`] with the arithmetic of a dispatched path; by default the plain one.
    #[inline(always)]
    fn output_with<A: Arith>(
        &self,
        a: A,
        state: &mut Self::State,
        w: &[f64],
        psi: &[f64],
        u_ff: &mut [f64],
    ) {
        let _ = a;
        self.output(state, w, psi, u_ff);
    }
}

registry! {
    $ Basis(Dims, "basis");
    /// The feedforward basis of a controller, by name.
    BasisSpec, FeedforwardBasis, BasisState, each_basis;
    /// The paper's generalized FIR filter with weak integrators, eqs. (23)-(27).
    GeneralizedFir => super::generalized_fir::GeneralizedFir,
    /// A tapped-delay FIR filter of `fir_taps` taps per reference channel.
    TappedDelay => super::tapped_delay::TappedDelay,
    /// Laguerre functions of one real pole, `laguerre_order` per reference channel.
    Laguerre => super::laguerre::Laguerre,
    /// Kautz functions, two per complex pole pair of `kautz_poles`, per reference channel.
    Kautz => super::kautz::Kautz,
}

impl BasisSpec {
    /// Length of `psi` the spec calls for (saturating), before it is built.
    pub fn n_regressor(&self, dims: Dims) -> u64 {
        each_basis!(spec self, s: T => <T as Basis>::regressor_len(s, dims))
    }
}

impl FeedforwardBasis {
    /// Length of `psi`.
    pub fn n_regressor(&self, dims: Dims) -> usize {
        each_basis!(self, b => b.n_regressor(dims))
    }

    /// Taps per channel if `psi` is a tapped delay line ([`Basis::delay_line`]).
    pub fn delay_line(&self) -> Option<usize> {
        each_basis!(self, b => b.delay_line())
    }

    #[inline(always)]
    pub(crate) fn regressor<A: Arith>(
        &self,
        a: A,
        st: &mut BasisState,
        a0: &[f64],
        psi: &mut [f64],
    ) {
        each_basis!(self, st, (b, s) => b.regressor_with(a, s, a0, psi), ())
    }

    #[inline(always)]
    pub(crate) fn output<A: Arith>(
        &self,
        a: A,
        st: &mut BasisState,
        w: &[f64],
        psi: &[f64],
        u_ff: &mut [f64],
    ) {
        each_basis!(self, st, (b, s) => b.output_with(a, s, w, psi, u_ff), ())
    }
}
