//! Self-tuning MIMO disturbance feedforward (Sec. 5): the generalized FIR filter
//! ([`generalized_fir`], eqs. (25), (27)) tuned by filtered-error LMS ([`felms`], eqs. (31),
//! (34), (45)), optional skyhook feedback ([`feedback`], eq. (5)), and the closed-loop
//! simulation with a plant ([`closed_loop`]).
//!
//! [`SelfTuningConfig`] holds every coefficient and is validated once when built;
//! [`SelfTuningState`] holds every filter state, the weights `w` and the scratch vectors,
//! allocated once by [`SelfTuningConfig::new_state`]. [`SelfTuningConfig::step`] neither
//! allocates nor fails. See `docs/kernel.md` for the step order. The guard rails
//! ([`guard`], docs/guard-rails.md) are part of the configuration and on by default.

pub mod closed_loop;
pub mod feedback;
pub mod felms;
pub mod file;
pub mod generalized_fir;
pub mod guard;

use alloc::{vec, vec::Vec};

use crate::{first_non_finite, BlockDiagonal, Cascade, ConfigError, StateSpaceState};
use feedback::SkyhookFeedback;
use felms::FilteredError;
use generalized_fir::GeneralizedFir;
use guard::{flags, Guard, GuardConfig, GuardState};

/// Row-major matrices of a state-space system with `n_states` states; the input and output
/// counts are fixed by where it is used.
#[derive(Debug, Clone, Copy, Default)]
pub struct SsMatrices<'a> {
    /// Number of states `n`.
    pub n_states: usize,
    /// `A` (n, n).
    pub a: &'a [f64],
    /// `B` (n, p).
    pub b: &'a [f64],
    /// `C` (q, n).
    pub c: &'a [f64],
    /// `D` (q, p).
    pub d: &'a [f64],
}

/// Everything [`SelfTuningConfig::new`] validates, as the design code produces it
/// (scipy `sos` rows `[b0, b1, b2, 1, a1, a2]`, row-major matrices). Field names follow the
/// Python keywords, and errors name them.
#[derive(Debug, Clone, Copy)]
pub struct SelfTuningSpec<'a> {
    /// Floor sensors `a0` (6 in the paper).
    pub n_ref: usize,
    /// Platform sensors `a1`.
    pub n_sens: usize,
    /// Actuators `u`.
    pub n_act: usize,
    /// The weak integrator `H(q)`, eqs. (16)-(17).
    pub h_sos: &'a [[f64; 6]],
    /// Scaling (46), `1 / ||H(q)||_2`.
    pub beta: f64,
    /// The noise-shaping filter `N(q)`, eq. (48).
    pub n_sos: &'a [[f64; 6]],
    /// `psi`, `s psi`, `s^2 psi` of the error filter.
    pub deriv_sos: [&'a [[f64; 6]]; 3],
    /// `3 n_sens` inputs (all channels of `deriv_sos[0]`, then `[1]`, then `[2]`) to `n_act`
    /// outputs; `A` block diagonal in 1x1 and 2x2 blocks.
    pub mixing: SsMatrices<'a>,
    /// Skyhook cascade per sensor channel; `None` with `fb_gain` given is a pure gain.
    pub fb_sos: Option<&'a [[f64; 6]]>,
    /// `n_act x n_sens` row-major; `None` with `fb_sos` given is the identity (needs
    /// `n_act == n_sens`). Both `None`: no feedback.
    pub fb_gain: Option<&'a [f64]>,
    /// Normalized step of eq. (45), in (0, 2).
    pub mu_bar: f64,
    /// Regularization of eq. (45), > 0.
    pub eps: f64,
}

/// Validated coefficients of the self-tuning controller. Immutable at run time; one config
/// can drive several [`SelfTuningState`]s.
#[derive(Debug, Clone, PartialEq)]
pub struct SelfTuningConfig {
    n_ref: usize,
    n_sens: usize,
    n_act: usize,
    fir: GeneralizedFir,
    error: FilteredError,
    feedback: Option<SkyhookFeedback>,
    mu_bar: f64,
    eps: f64,
    guard: Guard,
}

/// Filter states, weights and scratch of one controller; see [`SelfTuningConfig::new_state`].
#[derive(Debug, Clone, PartialEq)]
pub struct SelfTuningState {
    h: Vec<[f64; 2]>,
    uff: Vec<[f64; 2]>,
    n: Vec<[f64; 2]>,
    derivs: [Vec<[f64; 2]>; 3],
    mixing: StateSpaceState,
    fb: Vec<[f64; 2]>,
    /// `W` row by row: `w[i * 2 n_ref + j] = W[i, j]`.
    w: Vec<f64>,
    adapting: bool,
    /// `psi(k)`, eq. (25) (`2 n_ref`).
    psi: Vec<f64>,
    /// `phi(k) = N psi(k)` (`2 n_ref`).
    phi: Vec<f64>,
    /// `u_FF(k)` (`n_act`).
    u_ff: Vec<f64>,
    /// Derivative channels `[d0 a1; d1 a1; d2 a1]` (`3 n_sens`).
    v: Vec<f64>,
    /// `e(k)`, eq. (31) (`n_act`).
    e: Vec<f64>,
    /// Feedback bank output (`n_sens`).
    f: Vec<f64>,
    /// Input frames gathered by [`SelfTuningConfig::run`] (`n_ref`, `n_sens`, `n_act`).
    frame_a0: Vec<f64>,
    frame_a1: Vec<f64>,
    frame_u: Vec<f64>,
    /// Fault flags, snapshots and counters of the guard rails.
    guard: GuardState,
}

impl SelfTuningState {
    /// The weights `w` (`n_act * 2 n_ref`), `w[i * 2 n_ref + j] = W[i, j]`.
    pub fn weights(&self) -> &[f64] {
        &self.w
    }

    /// Replace the weights between samples; the filter states are untouched (bumpless).
    /// The new weights are trusted: a rollback of the guard returns to them.
    pub fn set_weights(&mut self, w: &[f64]) -> Result<(), ConfigError> {
        if w.len() != self.w.len() {
            return Err(ConfigError::Size {
                what: "w",
                expected: self.w.len(),
                got: w.len(),
            });
        }
        if let Some(index) = first_non_finite(w) {
            return Err(ConfigError::NonFinite { what: "w", index });
        }
        self.w.copy_from_slice(w);
        self.guard.trust(w);
        Ok(())
    }

    /// The guard's state: fault flags, counters, last good weights.
    pub fn guard(&self) -> &GuardState {
        &self.guard
    }

    /// Fault bits of the last sample ([`guard::flags`]).
    pub fn faults(&self) -> u32 {
        self.guard.faults()
    }

    /// Fault bits raised since the last [`Self::clear_faults`].
    pub fn faults_latched(&self) -> u32 {
        self.guard.latched()
    }

    /// Clear the latched fault bits.
    pub fn clear_faults(&mut self) {
        self.guard.clear_latched();
    }

    /// Stop adapting: `W` is kept bit for bit while every filter keeps running.
    pub fn freeze(&mut self) {
        self.adapting = false;
    }

    /// Adapt again from the current `W`.
    pub fn resume(&mut self) {
        self.adapting = true;
    }

    /// Whether step 5 (the update) runs.
    pub fn is_adapting(&self) -> bool {
        self.adapting
    }

    /// Zero every filter state and scratch value and the guard's flags, counters and
    /// detectors, as in a new state; the weights, the last good weights and the adapt flag
    /// are kept.
    pub fn reset(&mut self) {
        self.reset_filters();
        self.guard.reset();
    }

    /// Zero every filter state and scratch value.
    pub(crate) fn reset_filters(&mut self) {
        let zero = |v: &mut Vec<[f64; 2]>| v.fill([0.0; 2]);
        zero(&mut self.h);
        zero(&mut self.uff);
        zero(&mut self.n);
        self.derivs.iter_mut().for_each(zero);
        zero(&mut self.fb);
        self.mixing.reset();
        self.mixing.scratch.fill(0.0);
        for v in [
            &mut self.psi,
            &mut self.phi,
            &mut self.u_ff,
            &mut self.v,
            &mut self.e,
            &mut self.f,
            &mut self.frame_a0,
            &mut self.frame_a1,
            &mut self.frame_u,
        ] {
            v.fill(0.0);
        }
    }

    /// `e(k)` of the last step, eq. (31).
    pub fn error(&self) -> &[f64] {
        &self.e
    }

    /// `N psi(k)` of the last step.
    pub fn filtered_regressor(&self) -> &[f64] {
        &self.phi
    }

    /// `u_FF(k)` of the last step.
    pub fn u_ff(&self) -> &[f64] {
        &self.u_ff
    }

    /// `(address, capacity)` of every buffer, to check that running allocates nothing.
    #[cfg(test)]
    pub(crate) fn buffers(&self) -> Vec<(usize, usize)> {
        let pairs = [&self.h, &self.uff, &self.n, &self.fb]
            .into_iter()
            .chain(&self.derivs)
            .map(|v| (v.as_ptr() as usize, v.capacity()));
        let flat = [
            &self.w,
            &self.psi,
            &self.phi,
            &self.u_ff,
            &self.v,
            &self.e,
            &self.f,
            &self.frame_a0,
            &self.frame_a1,
            &self.frame_u,
            &self.mixing.x,
            &self.mixing.scratch,
        ]
        .into_iter()
        .map(|v| (v.as_ptr() as usize, v.capacity()))
        .chain(self.guard.buffers());
        // The state-space swaps x and scratch each step: compare them as a set.
        let mut all: Vec<_> = pairs.chain(flat).collect();
        all.sort_unstable();
        all
    }
}

const DERIV_NAMES: [&str; 3] = ["deriv_sos[0]", "deriv_sos[1]", "deriv_sos[2]"];

/// A cascade from `sos`, validated and stable; errors name it `what`.
fn stable_cascade(what: &'static str, sos: &[[f64; 6]]) -> Result<Cascade, ConfigError> {
    let c = Cascade::from_sos(sos).map_err(ConfigError::cascade(what))?;
    c.check_stable().map_err(ConfigError::cascade(what))?;
    Ok(c)
}

/// Check that a row-major `rows x cols` matrix has the right length and finite entries.
fn check_matrix(
    what: &'static str,
    rows: usize,
    cols: usize,
    m: &[f64],
) -> Result<(), ConfigError> {
    crate::state_space::check(what, rows, cols, m).map_err(ConfigError::cascade(what))
}

/// Number of weight snapshots a run of `n_samples` records: `n_samples / decimate`, none
/// when `decimate == 0`.
pub fn n_snapshots(n_samples: usize, decimate: usize) -> usize {
    n_samples.checked_div(decimate).unwrap_or(0)
}

impl SelfTuningConfig {
    /// Validate `spec` and build the filters: every size consistent, every coefficient
    /// finite, every cascade section and every mixing block stable, `mu_bar` in (0, 2),
    /// `eps > 0`.
    pub fn new(spec: &SelfTuningSpec<'_>) -> Result<Self, ConfigError> {
        let SelfTuningSpec {
            n_ref,
            n_sens,
            n_act,
            ..
        } = *spec;
        for (what, n) in [("n_ref", n_ref), ("n_sens", n_sens), ("n_act", n_act)] {
            if n == 0 {
                return Err(ConfigError::Empty { what });
            }
        }
        let h = stable_cascade("h_sos", spec.h_sos)?;
        if !spec.beta.is_finite() {
            return Err(ConfigError::NonFinite {
                what: "beta",
                index: 0,
            });
        }
        let n_filter = stable_cascade("n_sos", spec.n_sos)?;
        let mut derivs = [
            Cascade::new(Vec::new()),
            Cascade::new(Vec::new()),
            Cascade::new(Vec::new()),
        ];
        for ((d, sos), what) in derivs.iter_mut().zip(spec.deriv_sos).zip(DERIV_NAMES) {
            *d = stable_cascade(what, sos)?;
        }
        let m = spec.mixing;
        let mixing = BlockDiagonal::new(m.n_states, 3 * n_sens, n_act, m.a, m.b, m.c, m.d)
            .map_err(ConfigError::matrices(["mix_a", "mix_b", "mix_c", "mix_d"]))?;
        let feedback = match (spec.fb_sos, spec.fb_gain) {
            (None, None) => None,
            (sos, gain) => {
                let cascade = stable_cascade("fb_sos", sos.unwrap_or(&[]))?;
                let gain = match gain {
                    Some(g) => {
                        check_matrix("fb_gain", n_act, n_sens, g)?;
                        g.to_vec()
                    }
                    None if n_act == n_sens => (0..n_act * n_sens)
                        .map(|k| f64::from(k % (n_sens + 1) == 0))
                        .collect(),
                    None => {
                        return Err(ConfigError::Size {
                            what: "fb_gain",
                            expected: n_act * n_sens,
                            got: 0,
                        })
                    }
                };
                let neg_gain = (0..n_act * n_sens)
                    .map(|i| -gain[(i % n_act) * n_sens + i / n_act])
                    .collect();
                Some(SkyhookFeedback {
                    d_fb: cascade.direct_gain(),
                    cascade,
                    neg_gain,
                    gain,
                })
            }
        };
        if !(spec.mu_bar > 0.0 && spec.mu_bar < 2.0) {
            return Err(ConfigError::MuBar { got: spec.mu_bar });
        }
        if !(spec.eps > 0.0 && spec.eps.is_finite()) {
            return Err(ConfigError::Eps { got: spec.eps });
        }
        Ok(Self {
            n_ref,
            n_sens,
            n_act,
            fir: GeneralizedFir { h, beta: spec.beta },
            error: FilteredError {
                n_filter,
                derivs,
                mixing,
            },
            feedback,
            mu_bar: spec.mu_bar,
            eps: spec.eps,
            guard: Guard::new(GuardConfig::default(), n_act)?,
        })
    }

    /// The same controller with the guard rails `guard` (docs/guard-rails.md), validated.
    pub fn with_guard(mut self, guard: GuardConfig) -> Result<Self, ConfigError> {
        self.guard = Guard::new(guard, self.n_act)?;
        Ok(self)
    }

    /// The guard rails as configured.
    pub fn guard(&self) -> &GuardConfig {
        &self.guard.config
    }

    /// Actuator limits, one per actuator (infinity where none).
    pub fn u_max(&self) -> &[f64] {
        self.guard.u_max()
    }

    /// Floor sensors.
    pub fn n_ref(&self) -> usize {
        self.n_ref
    }

    /// Platform sensors.
    pub fn n_sens(&self) -> usize {
        self.n_sens
    }

    /// Actuators.
    pub fn n_act(&self) -> usize {
        self.n_act
    }

    /// Number of weights, `n_act * 2 n_ref`.
    pub fn n_weights(&self) -> usize {
        2 * self.n_ref * self.n_act
    }

    /// `mu_bar` of eq. (45).
    pub fn mu_bar(&self) -> f64 {
        self.mu_bar
    }

    /// `eps` of eq. (45).
    pub fn eps(&self) -> f64 {
        self.eps
    }

    /// The generalized FIR filter (`H`, `beta`).
    pub fn generalized_fir(&self) -> &GeneralizedFir {
        &self.fir
    }

    /// The filters of the FeLMS update (`N`, derivatives, mixing).
    pub fn filtered_error(&self) -> &FilteredError {
        &self.error
    }

    /// The skyhook feedback, if any.
    pub fn feedback(&self) -> Option<&SkyhookFeedback> {
        self.feedback.as_ref()
    }

    /// Zero filter states, `w = 0`, adapting. Allocates every buffer the steps use.
    pub fn new_state(&self) -> SelfTuningState {
        let (nr, ns, na) = (self.n_ref, self.n_sens, self.n_act);
        let e = &self.error;
        let nfb = self.feedback.as_ref().map_or(0, |f| f.cascade.len());
        SelfTuningState {
            h: self.fir.h.new_state(nr),
            uff: self.fir.h.new_state(na),
            n: e.n_filter.new_state(2 * nr),
            derivs: [0, 1, 2].map(|i| e.derivs[i].new_state(ns)),
            mixing: e.mixing.new_state(),
            fb: vec![[0.0; 2]; nfb * ns],
            w: vec![0.0; self.n_weights()],
            adapting: true,
            psi: vec![0.0; 2 * nr],
            phi: vec![0.0; 2 * nr],
            u_ff: vec![0.0; na],
            v: vec![0.0; 3 * ns],
            e: vec![0.0; na],
            f: vec![0.0; ns],
            frame_a0: vec![0.0; nr],
            frame_a1: vec![0.0; ns],
            frame_u: vec![0.0; na],
            guard: self.guard.new_state(nr, ns, na, self.n_weights()),
        }
    }

    /// One controller sample `k` (docs/kernel.md): from the measured `a0(k)` (`n_ref`) and
    /// `a1(k)` (`n_sens`) write `u(k)` (`n_act`) and return `J(k) = e(k)^T e(k)`.
    ///
    /// 1. `psi = [a0; beta H a0]`, eq. (25);
    /// 2. `u_FF = H (W(k) psi)`, eq. (27), with `W(k)` before the update;
    /// 3. `phi = N psi`;
    /// 4. `e = mixing([d0 a1; d1 a1; d2 a1])`, eq. (31);
    /// 5. `u = u_FF - fb_gain bank(fb)(a1)`, clamped to `u_max`;
    /// 6. if adapting, `W(k+1) = W(k) - mu e phi^T` (34), `mu = mu_bar / (eps + phi^T phi)` (45).
    ///
    /// The guard (docs/guard-rails.md) checks `a0` before step 1 and `a1` before step 3; a bad
    /// frame skips the rest of the sample and `u` follows the bad-data policy (`J` is then
    /// the last good one). `u` is always finite.
    #[inline]
    pub fn step(&self, state: &mut SelfTuningState, a0: &[f64], a1: &[f64], u: &mut [f64]) -> f64 {
        debug_assert_eq!(u.len(), self.n_act);
        let g = &self.guard;
        let bad = g.check_input(&mut state.guard, a0, 0);
        if bad != 0 {
            return g.hold(&mut state.guard, bad, u);
        }
        self.feedforward(state, a0);
        let bad = g.check_input(&mut state.guard, a1, 1);
        if bad != 0 {
            return g.hold(&mut state.guard, bad, u);
        }
        let (j, mu) = self.filter_error(state, a1);
        copy(u, &state.u_ff);
        if let Some(fb) = &self.feedback {
            fb.subtract(&mut state.fb, a1, &mut state.f, u);
        }
        self.finish(state, u, j, mu, false)
    }

    /// Steps 1-2: the regressor and `u_FF` (kept in the state).
    #[inline]
    pub(crate) fn feedforward(&self, st: &mut SelfTuningState, a0: &[f64]) {
        debug_assert_eq!(a0.len(), self.n_ref);
        self.fir.regressor(&mut st.h, a0, &mut st.psi);
        self.fir.output(&mut st.uff, &st.w, &st.psi, &mut st.u_ff);
    }

    /// Steps 3-4 with the measured `a1`; returns `J` and the step size `mu` of (45).
    #[inline]
    pub(crate) fn filter_error(&self, st: &mut SelfTuningState, a1: &[f64]) -> (f64, f64) {
        debug_assert_eq!(a1.len(), self.n_sens);
        let e = &self.error;
        e.filtered_regressor(&mut st.n, &st.psi, &mut st.phi);
        e.error(&mut st.derivs, &mut st.mixing, a1, &mut st.v, &mut st.e);
        let mu = felms::step_size(&st.phi, self.mu_bar, self.eps);
        (generalized_fir::dot(&st.e, &st.e), mu)
    }

    /// After `u` is formed: clamp it, update `W` (step 6) unless frozen, saturated
    /// (`saturated` or clamped here) or recovering, then the guard's divergence test and
    /// snapshots. A non-finite `u` resets the filters, rolls back and holds. Returns `J`.
    #[inline]
    pub(crate) fn finish(
        &self,
        st: &mut SelfTuningState,
        u: &mut [f64],
        j: f64,
        mu: f64,
        saturated: bool,
    ) -> f64 {
        let g = &self.guard;
        let (clamped, nonfinite) = g.limit(u);
        if nonfinite {
            st.reset_filters();
            g.roll_back(&mut st.guard, &mut st.w);
            return g.hold(
                &mut st.guard,
                flags::NONFINITE_OUTPUT | flags::ROLLED_BACK,
                u,
            );
        }
        let sat = saturated || clamped;
        // Normalized cost: the same for any disturbance level.
        g.observe(&mut st.guard, j * mu);
        let adapt = st.adapting && g.may_adapt(&st.guard, sat);
        let norm2 = if adapt {
            felms::update(&mut st.w, &st.e, &st.phi, mu)
        } else {
            0.0
        };
        g.good(
            &mut st.guard,
            &mut st.w,
            u,
            j,
            norm2,
            st.adapting,
            adapt,
            sat,
        );
        j
    }

    /// [`Self::step`] over a recorded block: `a0` (`n_ref x N`), `a1` (`n_sens x N`) and
    /// `u_out` (`n_act x N`) channel-major, `j_out` (`N`). When `decimate > 0`, `w` is
    /// copied into row `s` of `w_out` (`n_snapshots(N, decimate) x n_weights`) after the
    /// update of sample `k = (s + 1) decimate - 1`, i.e. whenever `(k + 1) % decimate == 0`
    /// with `k` counted from the start of this call. Sizes are checked before the loop.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &self,
        state: &mut SelfTuningState,
        a0: &[f64],
        a1: &[f64],
        u_out: &mut [f64],
        j_out: &mut [f64],
        w_out: &mut [f64],
        decimate: usize,
    ) -> Result<(), ConfigError> {
        let n = j_out.len();
        let nw = self.n_weights();
        for (what, expected, got) in [
            ("a0", self.n_ref * n, a0.len()),
            ("a1", self.n_sens * n, a1.len()),
            ("u", self.n_act * n, u_out.len()),
            ("w_hist", n_snapshots(n, decimate) * nw, w_out.len()),
        ] {
            if expected != got {
                return Err(ConfigError::Size {
                    what,
                    expected,
                    got,
                });
            }
        }
        if n == 0 {
            return Ok(());
        }
        let mut snaps = w_out.chunks_exact_mut(nw);
        let (mut fa0, mut fa1, mut fu) = (
            core::mem::take(&mut state.frame_a0),
            core::mem::take(&mut state.frame_a1),
            core::mem::take(&mut state.frame_u),
        );
        for (k, j) in j_out.iter_mut().enumerate() {
            gather(a0, n, k, &mut fa0);
            gather(a1, n, k, &mut fa1);
            *j = self.step(state, &fa0, &fa1, &mut fu);
            for (u, row) in fu.iter().zip(u_out.chunks_exact_mut(n)) {
                row[k] = *u;
            }
            if decimate != 0 && (k + 1) % decimate == 0 {
                if let Some(s) = snaps.next() {
                    s.copy_from_slice(&state.w);
                }
            }
        }
        (state.frame_a0, state.frame_a1, state.frame_u) = (fa0, fa1, fu);
        Ok(())
    }

    /// Multiply-adds per [`Self::step`] of the implemented structure (a biquad counts 5).
    pub fn macs_per_sample(&self) -> usize {
        let (nr, ns, na) = (self.n_ref, self.n_sens, self.n_act);
        self.fir.macs(nr, na)
            + self.error.macs(nr, ns)
            + felms::update_macs(2 * nr, na)
            + na
            + self.feedback.as_ref().map_or(0, |f| f.macs(ns, na))
    }
}

/// `dst = src` over the common length: no panic on a caller's wrong length (debug builds
/// assert the lengths where the caller's slices come in).
#[inline(always)]
pub(crate) fn copy(dst: &mut [f64], src: &[f64]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = *s;
    }
}

/// `dst[ch] = src[ch * n + k]`: sample `k` of every channel of a channel-major block.
#[inline(always)]
fn gather(src: &[f64], n: usize, k: usize, dst: &mut [f64]) {
    for (d, row) in dst.iter_mut().zip(src.chunks_exact(n)) {
        *d = row[k];
    }
}

#[cfg(test)]
mod tests;
