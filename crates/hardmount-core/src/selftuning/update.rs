//! Update (gradient) algorithms: how the measurement `a1(k)` and the regressor `psi(k)`
//! move the weights `W`. Each algorithm owns its step ([`Update::step_size`]: by default
//! the normalized step of eq. (45), `mu = mu_bar / (eps + p)` with the power `p` it
//! reports) and runs inside the guard rails, which watch the normalized cost
//! `J mu_bar / (eps + p)` whatever the algorithm. An algorithm is one file implementing [`Update`] plus one line in the
//! `registry!` below.

use super::spec::{Dims, SpecField};
use crate::container::{Container, FormatError, Writer};
use crate::simd::Arith;
use crate::ConfigError;

/// Sizes an update algorithm is built for: the controller's and the basis's regressor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UpdateCtx {
    /// The controller's sizes.
    pub dims: Dims,
    /// Length of `psi` (from the basis).
    pub n_regressor: usize,
    /// `Some(L)` when `psi` is a tapped delay line of `L` taps per reference channel
    /// ([`super::basis::Basis::delay_line`]: `psi[c L + i](k) = psi[c L + i - 1](k - 1)`,
    /// zero before the first sample): an update may then filter each channel's newest
    /// entry alone and shift the older ones, the same numbers for `L` times less work.
    /// `None`: no structure assumed, every entry filtered on its own.
    pub delay_line: Option<usize>,
}

impl UpdateCtx {
    /// Number of weights, `n_act * n_regressor`.
    pub fn n_weights(&self) -> usize {
        self.dims.n_act * self.n_regressor
    }

    /// [`Self::delay_line`]'s taps `L` where they cut the regressor into whole channels
    /// (`n_regressor / L` of them): what an update's short form runs on.
    pub fn line(&self) -> Option<usize> {
        self.delay_line
            .filter(|&l| l > 0 && self.n_regressor.is_multiple_of(l))
    }
}

/// An update algorithm. Coefficients live in `Self`, filter states and scratch in
/// `Self::State` (allocated by `new_state`, never per sample).
pub trait Update: Sized + Clone + core::fmt::Debug + PartialEq {
    /// Its coefficients as a file holds them.
    type Spec: Clone + core::fmt::Debug + PartialEq;
    /// Its filter states and scratch.
    type State: Clone + core::fmt::Debug + PartialEq;
    /// Its name in files and the bindings.
    const NAME: &'static str;
    /// Its file entries (docs/export-format.md).
    const FIELDS: &'static [SpecField];

    /// Its entries from a controller file.
    fn read(c: &Container<'_>, dims: Dims) -> Result<Self::Spec, FormatError>;
    /// Its entries into a controller file.
    fn write(spec: &Self::Spec, f: &mut Writer, dims: Dims);
    /// Run-time state values `spec` calls for with the basis's regressor (an upper bound),
    /// checked before building.
    fn state_values(spec: &Self::Spec, ctx: UpdateCtx) -> u64;
    /// Validate `spec`.
    fn build(spec: &Self::Spec, ctx: UpdateCtx) -> Result<Self, ConfigError>;
    /// Zero states.
    fn new_state(&self, ctx: UpdateCtx) -> Self::State;
    /// Zero the states in place.
    fn reset(state: &mut Self::State);
    /// After the measurement `a1(k)`, with the regressor `psi(k)` and the weights `w` that
    /// gave this sample's output: filter what the gradient needs. Returns `J(k)`, the cost
    /// the algorithm minimizes, and the power `p` of the step normalization (45).
    fn measure(&self, state: &mut Self::State, psi: &[f64], a1: &[f64], w: &[f64]) -> (f64, f64);
    /// The step of this sample from the controller's `mu_bar` and `eps` and the power `p`
    /// of [`Self::measure`]: by default eq. (45), `mu_bar / (eps + p)`.
    #[inline(always)]
    fn step_size(&self, mu_bar: f64, eps: f64, p: f64) -> f64 {
        mu_bar / (eps + p)
    }
    /// The cost the guard watches for growth (its cost test): `J(k)` made independent of the
    /// disturbance's level, by default `J mu_bar / (eps + p)` (eq. (45)'s normalization).
    /// `psi` is this sample's regressor, for an update whose `p` is not a steady measure of
    /// the disturbance's level (docs/guard-rails.md, "The normalized cost").
    #[inline(always)]
    fn normalized_cost(&self, j: f64, mu_bar: f64, eps: f64, p: f64, psi: &[f64]) -> f64 {
        let _ = psi;
        j * (mu_bar / (eps + p))
    }
    /// `W <- W - mu * gradient` (row-major `W`); returns `||W||^2` after the update.
    fn update(&self, state: &mut Self::State, w: &mut [f64], mu: f64) -> f64;
    /// The update's estimate of a1 without feedforward (`n_sens`) after [`Self::measure`],
    /// where it has a model of the feedforward's part of a1 (the filtered-reference
    /// updates: `a1 - S (W psi)`); the guard judges a1 against it. By default none.
    #[inline(always)]
    fn disturbance<'s>(&self, state: &'s Self::State) -> Option<&'s [f64]> {
        let _ = state;
        None
    }
    /// Whether the update's error is formed from its estimate of a1 without feedforward and
    /// its own weights (`d + S W psi`, delay-compensated), so that it learns rightly while
    /// the output is formed with other weights (the guard's measuring phase: the trusted
    /// ones). By default not: an update whose error is the measured a1 learns only from
    /// the weights that made it, and takes a step of zero meanwhile.
    #[inline(always)]
    fn learns_while_held(&self) -> bool {
        false
    }
    /// The guard restored the last good weights: forget what the update learnt with the
    /// bad ones (by default nothing; RLS restarts its `P`, which diverging weights ruin too).
    #[inline(always)]
    fn on_rollback(&self, state: &mut Self::State) {
        let _ = state;
    }
    /// A sample whose `a1(k)` is bad data (the guard holds the output, nothing is
    /// measured) after the basis formed `psi(k)`: an update whose filters run on `psi` keeps
    /// them in step with it (by default nothing), so that what it filtered stays the
    /// filtered `psi` through the gap.
    #[inline(always)]
    fn held<A: Arith>(&self, a: A, state: &mut Self::State, psi: &[f64]) {
        let _ = (a, state, psi);
    }
    /// The error of the last [`Self::measure`].
    fn error<'s>(&self, state: &'s Self::State) -> &'s [f64];
    /// The filtered regressor of the last [`Self::measure`].
    fn filtered_regressor<'s>(&self, state: &'s Self::State) -> &'s [f64];
    /// Multiply-adds of `measure` and `update` per sample.
    fn macs(&self, ctx: UpdateCtx) -> usize;
    /// [`Self::measure`] with the arithmetic `a` of a dispatched path ([`crate::simd`]); by
    /// default the plain one.
    #[inline(always)]
    fn measure_with<A: Arith>(
        &self,
        a: A,
        state: &mut Self::State,
        psi: &[f64],
        a1: &[f64],
        w: &[f64],
    ) -> (f64, f64) {
        let _ = a;
        self.measure(state, psi, a1, w)
    }
    /// [`Self::update`] with the arithmetic of a dispatched path; by default the plain one.
    #[inline(always)]
    fn update_with<A: Arith>(&self, a: A, state: &mut Self::State, w: &mut [f64], mu: f64) -> f64 {
        let _ = a;
        self.update(state, w, mu)
    }
}

registry! {
    $ Update(UpdateCtx, "update");
    /// The update algorithm of a controller, by name.
    UpdateSpec, UpdateAlgorithm, UpdateState, each_update;
    /// Filtered-error LMS, eqs. (31), (34): the paper's.
    FeLms => super::felms::FeLms,
    /// Filtered-reference LMS: the reference filtered by every secondary-path element.
    FxLms => super::fxlms::FxLms,
    /// Hybrid Fx-Fe-LMS: the outer factor of P2cl inverted in the error, the inner factor
    /// filtering the regressor (Remark 1, non-minimum-phase P2hat).
    Hybrid => super::hybrid::Hybrid,
    /// Delay-compensated filtered-reference RLS: the a1 optimum at the RLS rate.
    MfxRls => super::mfxrls::MfxRls,
}

impl UpdateAlgorithm {
    #[inline(always)]
    pub(crate) fn measure<A: Arith>(
        &self,
        m: A,
        st: &mut UpdateState,
        psi: &[f64],
        a1: &[f64],
        w: &[f64],
    ) -> (f64, f64) {
        each_update!(self, st, (a, s) => a.measure_with(m, s, psi, a1, w), (0.0, 0.0))
    }

    /// The estimate of a1 without feedforward ([`Update::disturbance`]).
    #[inline(always)]
    pub(crate) fn disturbance<'s>(&self, st: &'s UpdateState) -> Option<&'s [f64]> {
        each_update!(self, st, (a, s) => a.disturbance(s), None)
    }

    /// [`Update::learns_while_held`].
    #[inline(always)]
    pub(crate) fn learns_while_held(&self) -> bool {
        each_update!(self, a => a.learns_while_held())
    }

    /// After a rollback ([`Update::on_rollback`]).
    #[inline(always)]
    pub(crate) fn on_rollback(&self, st: &mut UpdateState) {
        each_update!(self, st, (a, s) => a.on_rollback(s), ())
    }

    /// A held sample ([`Update::held`]).
    #[inline(always)]
    pub(crate) fn held<A: Arith>(&self, m: A, st: &mut UpdateState, psi: &[f64]) {
        each_update!(self, st, (a, s) => a.held(m, s, psi), ())
    }

    /// The algorithm's step ([`Update::step_size`]).
    #[inline(always)]
    pub(crate) fn step_size(&self, mu_bar: f64, eps: f64, p: f64) -> f64 {
        each_update!(self, a => a.step_size(mu_bar, eps, p))
    }

    /// The cost the guard watches ([`Update::normalized_cost`]).
    #[inline(always)]
    pub(crate) fn normalized_cost(
        &self,
        j: f64,
        mu_bar: f64,
        eps: f64,
        p: f64,
        psi: &[f64],
    ) -> f64 {
        each_update!(self, a => a.normalized_cost(j, mu_bar, eps, p, psi))
    }

    #[inline(always)]
    pub(crate) fn update<A: Arith>(
        &self,
        m: A,
        st: &mut UpdateState,
        w: &mut [f64],
        mu: f64,
    ) -> f64 {
        each_update!(self, st, (a, s) => a.update_with(m, s, w, mu), 0.0)
    }

    /// The error of the last measurement.
    pub fn error<'s>(&self, st: &'s UpdateState) -> &'s [f64] {
        each_update!(self, st, (a, s) => a.error(s), &[])
    }

    /// The filtered regressor of the last measurement.
    pub fn filtered_regressor<'s>(&self, st: &'s UpdateState) -> &'s [f64] {
        each_update!(self, st, (a, s) => a.filtered_regressor(s), &[])
    }
}

/// `||w||^2` with four partial sums, with the arithmetic of a dispatched path.
#[inline(always)]
pub(crate) fn norm2_with<A: Arith>(a: A, w: &[f64]) -> f64 {
    super::dot_with(a, w, w)
}
