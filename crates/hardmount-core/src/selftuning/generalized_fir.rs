//! The generalized FIR filter, eqs. (23)-(27): fixed poles in the weak integrator `H(q)`,
//! tuned zeros in `W`. The paper's feedforward basis.

use alloc::vec::Vec;

use super::basis::Basis;
use super::spec::{read_sos, write_sos, Dims, SpecField, SpecKind};
use super::value::Val;
use crate::container::{Container, FormatError, Writer};
use crate::simd::{Arith, Plain};
use crate::{Cascade, ConfigError};

/// `u_FF(k) = H(q) (W(k) psi(k))` with the regressor `psi(k) = [a0(k); beta H(q) a0(k)]`
/// (`2 n_ref` entries).
#[derive(Debug, Clone, PartialEq)]
pub struct GeneralizedFir {
    /// The weak integrator `H(q)`, eqs. (16)-(17), applied per channel.
    pub(crate) h: Cascade,
    /// Scaling of eq. (46), `1 / ||H(q)||_2`, so both halves of `psi` have similar power.
    pub(crate) beta: f64,
}

/// The coefficients of a [`GeneralizedFir`] as a file holds them.
#[derive(Debug, Clone, PartialEq)]
pub struct GeneralizedFirSpec {
    /// `H(q)` as sections `[b0, b1, b2, 1, a1, a2]`.
    pub h_sos: Vec<[f64; 6]>,
    /// `beta` of eq. (46).
    pub beta: f64,
}

/// `H` bank states over the `n_ref` reference channels and over the `n_act` outputs
/// (interleaved, [`Cascade::new_interleaved_state`]); of values `T` (`f64`, or a lane
/// vector of several controllers: `selftuning/value.rs`).
#[derive(Debug, Clone, PartialEq)]
#[allow(private_bounds)]
pub struct GeneralizedFirState<T: Val = f64> {
    pub(crate) h: Vec<T::Bank>,
    pub(crate) uff: Vec<T::Bank>,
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

    /// Zero states on values `T`.
    pub(crate) fn state_of<T: Val>(&self, dims: Dims) -> GeneralizedFirState<T> {
        GeneralizedFirState {
            h: T::bank_state(&self.h, dims.n_ref),
            uff: T::bank_state(&self.h, dims.n_act),
        }
    }

    /// Eq. (25) on values `T`: `psi = [a0; beta H a0]`, advancing the `H` bank over the
    /// `n_ref` channels.
    #[inline(always)]
    pub(crate) fn regressor_of<A: Arith, T: Val>(
        &self,
        a: A,
        state: &mut GeneralizedFirState<T>,
        a0: &[T],
        psi: &mut [T],
    ) {
        debug_assert_eq!(psi.len(), 2 * a0.len());
        let (head, tail) = psi.split_at_mut(psi.len() / 2);
        super::copy(head, a0);
        T::bank(a, &self.h, &mut state.h, a0, tail);
        T::scale(tail, self.beta);
    }

    /// Eq. (27) on values `T`: `u_FF = H (W psi)`, advancing the `H` bank over the `n_act`
    /// channels.
    #[inline(always)]
    pub(crate) fn output_of<A: Arith, T: Val>(
        &self,
        a: A,
        state: &mut GeneralizedFirState<T>,
        w: &[T],
        psi: &[T],
        u_ff: &mut [T],
    ) {
        T::mat_vec(a, w, psi, u_ff);
        T::bank_in_place(a, &self.h, &mut state.uff, u_ff);
    }
}

impl Basis for GeneralizedFir {
    type Spec = GeneralizedFirSpec;
    type State = GeneralizedFirState;
    const NAME: &'static str = "generalized_fir";
    const FIELDS: &'static [SpecField] = &[
        SpecField {
            name: "h_sos",
            kind: SpecKind::Array,
            shape: "(n_sections, 6)",
            optional: None,
            doc: "the weak integrator H(q), eqs. (16)-(17)",
        },
        SpecField {
            name: "beta",
            kind: SpecKind::Scalar,
            shape: "()",
            optional: None,
            doc: "scaling of eq. (46), 1 / ||H(q)||_2",
        },
    ];

    fn read(c: &Container<'_>, _: Dims) -> Result<Self::Spec, FormatError> {
        Ok(GeneralizedFirSpec {
            h_sos: read_sos(c, "h_sos")?,
            beta: c.f64_scalar("beta")?,
        })
    }

    fn write(spec: &Self::Spec, f: &mut Writer, _: Dims) {
        write_sos(f, "h_sos", &spec.h_sos);
        f.f64("beta", &[], &[spec.beta]);
    }

    fn state_values(spec: &Self::Spec, dims: Dims) -> u64 {
        let sections = spec.h_sos.len() as u64;
        let (nr, na) = (dims.n_ref as u64, dims.n_act as u64);
        let lanes = |n: u64| n.div_ceil(crate::biquad::LANES as u64) * crate::biquad::LANES as u64;
        2 * sections * (lanes(nr) + lanes(na)) + 2 * nr + na
    }

    fn regressor_len(_: &Self::Spec, dims: Dims) -> u64 {
        2 * dims.n_ref as u64
    }

    fn build(spec: &Self::Spec, _: Dims) -> Result<Self, ConfigError> {
        if !spec.beta.is_finite() {
            return Err(ConfigError::NonFinite {
                what: "beta",
                index: 0,
            });
        }
        Ok(Self {
            h: super::stable_cascade("h_sos", &spec.h_sos)?,
            beta: spec.beta,
        })
    }

    fn n_regressor(&self, dims: Dims) -> usize {
        2 * dims.n_ref
    }

    fn new_state(&self, dims: Dims) -> Self::State {
        self.state_of(dims)
    }

    fn reset(state: &mut Self::State) {
        state.h.fill(f64::BANK_ZERO);
        state.uff.fill(f64::BANK_ZERO);
    }

    /// Eq. (25): `psi = [a0; beta H a0]`, advancing the `H` bank over the `n_ref` channels.
    #[inline]
    fn regressor(&self, state: &mut Self::State, a0: &[f64], psi: &mut [f64]) {
        self.regressor_with(Plain, state, a0, psi);
    }

    /// Eq. (27): `u_FF = H (W psi)`, advancing the `H` bank over the `n_act` channels.
    #[inline]
    fn output(&self, state: &mut Self::State, w: &[f64], psi: &[f64], u_ff: &mut [f64]) {
        self.output_with(Plain, state, w, psi, u_ff);
    }

    #[inline(always)]
    fn regressor_with<A: Arith>(&self, a: A, state: &mut Self::State, a0: &[f64], psi: &mut [f64]) {
        self.regressor_of(a, state, a0, psi);
    }

    #[inline(always)]
    fn output_with<A: Arith>(
        &self,
        a: A,
        state: &mut Self::State,
        w: &[f64],
        psi: &[f64],
        u_ff: &mut [f64],
    ) {
        self.output_of(a, state, w, psi, u_ff);
    }

    fn macs(&self, dims: Dims) -> usize {
        let bank = 5 * self.h.len();
        dims.n_ref * (bank + 1) + dims.n_act * (2 * dims.n_ref + bank)
    }
}
