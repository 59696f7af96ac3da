//! Self-tuning MIMO disturbance feedforward (Sec. 5): a feedforward basis ([`basis`]; the
//! paper's generalized FIR filter, [`generalized_fir`], eqs. (25), (27)) whose weights an
//! update algorithm tunes ([`update`]; the paper's filtered-error LMS, [`felms`], eqs. (31),
//! (34), and filtered-reference LMS, [`fxlms`]), with the normalized step (45), optional
//! skyhook feedback ([`feedback`], eq. (5)), guard rails ([`guard`], docs/guard-rails.md),
//! the deployable controller with its file and checkpoints ([`controller`], [`mod@file`]) and
//! the closed-loop simulation with a plant ([`closed_loop`]).
//!
//! [`SelfTuningConfig`] holds every coefficient and is validated once when built from a
//! [`ControllerSpec`]; [`SelfTuningState`] holds every filter state, the weights `w` and the
//! scratch vectors, allocated once by [`SelfTuningConfig::new_state`]. A sample is split at
//! the plant: [`SelfTuningConfig::feedforward`] before it, [`SelfTuningConfig::adapt`]
//! after the measurement; [`SelfTuningConfig::step`] runs both for a controller that reads
//! `a1` at the same instant. None of them allocates or fails. See `docs/kernel.md`.

/// The registry of one kind of algorithm (feedforward bases, update algorithms): the enums
/// of their specs, validated configurations and states, dispatch by name, and a local
/// macro `$each` to call a method on whichever is present. Adding an algorithm is one line
/// in the invocation.
macro_rules! registry {
    ($d:tt $Trait:ident($Ctx:ty, $entry:literal); $(#[doc = $doc:literal])* $Spec:ident, $Algo:ident, $State:ident, $each:ident;
     $($(#[doc = $vdoc:literal])* $Variant:ident => $ty:ty),+ $(,)?) => {
        $(#[doc = $doc])*
        /// (The spec, as a file holds it.)
        #[derive(Debug, Clone, PartialEq)]
        pub enum $Spec { $($(#[doc = $vdoc])* $Variant(<$ty as $Trait>::Spec),)+ }

        $(#[doc = $doc])*
        /// (Validated.)
        // One per controller, built once: the size of the largest variant does not matter.
        #[allow(clippy::large_enum_variant)]
        #[derive(Debug, Clone, PartialEq)]
        pub enum $Algo { $($(#[doc = $vdoc])* $Variant($ty),)+ }

        /// The states of whichever algorithm is configured.
        #[derive(Debug, Clone, PartialEq)]
        pub enum $State { $($(#[doc = $vdoc])* $Variant(<$ty as $Trait>::State),)+ }

        impl $Spec {
            /// Every registered name; the first is the default.
            pub const NAMES: &'static [&'static str] = &[$(<$ty as $Trait>::NAME,)+];
            /// The file entries of each registered algorithm, in the order of `NAMES`.
            pub const FIELDS: &'static [&'static [$crate::selftuning::spec::SpecField]] =
                &[$(<$ty as $Trait>::FIELDS,)+];

            /// Its name.
            pub fn name(&self) -> &'static str {
                match self { $(Self::$Variant(_) => <$ty as $Trait>::NAME,)+ }
            }

            /// Read the entries of the algorithm `name` (`None`: the default).
            pub fn read(
                name: Option<&str>,
                c: &$crate::container::Container<'_>,
                dims: $crate::selftuning::spec::Dims,
            ) -> Result<Self, $crate::container::FormatError> {
                let name = name.unwrap_or(Self::NAMES[0]);
                $(if name == <$ty as $Trait>::NAME {
                    return Ok(Self::$Variant(<$ty as $Trait>::read(c, dims)?));
                })+
                Err($crate::ConfigError::UnknownName { what: $entry, known: Self::NAMES }.into())
            }

            /// Write its entries.
            pub fn write(&self, f: &mut $crate::container::Writer, dims: $crate::selftuning::spec::Dims) {
                match self { $(Self::$Variant(s) => <$ty as $Trait>::write(s, f, dims),)+ }
            }

            /// Run-time state and scratch values it calls for (an upper bound, checked
            /// against the limits before anything is built).
            pub fn state_values(&self, ctx: $Ctx) -> u64 {
                match self { $(Self::$Variant(s) => <$ty as $Trait>::state_values(s, ctx),)+ }
            }
        }

        impl $Algo {
            /// Its name.
            pub fn name(&self) -> &'static str {
                match self { $(Self::$Variant(_) => <$ty as $Trait>::NAME,)+ }
            }

            /// Validate `spec`.
            pub fn build(spec: &$Spec, ctx: $Ctx) -> Result<Self, $crate::ConfigError> {
                Ok(match spec { $($Spec::$Variant(s) => Self::$Variant(<$ty as $Trait>::build(s, ctx)?),)+ })
            }

            /// Zero states.
            pub fn new_state(&self, ctx: $Ctx) -> $State {
                match self { $(Self::$Variant(a) => $State::$Variant(a.new_state(ctx)),)+ }
            }

            /// Multiply-adds per sample.
            pub fn macs(&self, ctx: $Ctx) -> usize {
                match self { $(Self::$Variant(a) => a.macs(ctx),)+ }
            }
        }

        impl $State {
            /// Zero every state in place.
            pub fn reset(&mut self) {
                match self { $(Self::$Variant(s) => <$ty as $Trait>::reset(s),)+ }
            }
        }

        /// `$each!(algo, a => expr)`, `$each!(algo, state, (a, s) => expr, default)`, or
        /// `$each!(spec spec, s: T => expr)` with `T` the spec's algorithm type.
        macro_rules! $each {
            (spec $d x:expr, $d s:ident : $d t:ident => $d e:expr) => {
                match $d x { $($Spec::$Variant($d s) => { type $d t = $ty; $d e })+ }
            };
            ($d x:expr, $d a:ident => $d e:expr) => {
                match $d x { $($Algo::$Variant($d a) => $d e,)+ }
            };
            ($d x:expr, $d st:expr, ($d a:ident, $d s:ident) => $d e:expr, $d default:expr) => {
                #[allow(unreachable_patterns)]
                match ($d x, $d st) {
                    $(($Algo::$Variant($d a), $State::$Variant($d s)) => $d e,)+
                    // A state of another algorithm: never built by `new_state`.
                    _ => $d default,
                }
            };
        }
    };
}

pub mod basis;
pub mod closed_loop;
pub mod controller;
pub mod feedback;
pub mod felms;
pub mod file;
pub mod fxlms;
pub mod generalized_fir;
pub mod guard;
pub mod hybrid;
pub mod kautz;
pub mod laguerre;
pub mod lanes;
mod loop_kernel;
pub mod mfxrls;
pub mod spec;
pub mod tapped_delay;
pub mod update;
mod value;

use alloc::{vec, vec::Vec};

use crate::simd::{self, Arith, Kernel, Plain};
use crate::{first_non_finite, Cascade, ConfigError, SectionLanes};
use basis::{BasisState, FeedforwardBasis};
use feedback::SkyhookFeedback;
use guard::{flags, Guard, GuardConfig, GuardState};
pub use spec::{ControllerSpec, Dims, FeedbackSpec, Matrices};
use update::{UpdateAlgorithm, UpdateCtx, UpdateState};

/// Row-major matrices of a state-space system with `n_states` states, borrowed; the input
/// and output counts are fixed by where it is used.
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

impl Matrices {
    /// Borrowed.
    pub fn view(&self) -> SsMatrices<'_> {
        SsMatrices {
            n_states: self.n_states,
            a: &self.a,
            b: &self.b,
            c: &self.c,
            d: &self.d,
        }
    }
}

/// Validated coefficients of the self-tuning controller. Immutable at run time; one config
/// can drive several [`SelfTuningState`]s.
#[derive(Debug, Clone, PartialEq)]
pub struct SelfTuningConfig {
    dims: Dims,
    n_regressor: usize,
    /// The basis's delay line as the update was built for it ([`UpdateCtx::delay_line`]).
    delay_line: Option<usize>,
    basis: FeedforwardBasis,
    update: UpdateAlgorithm,
    feedback: Option<SkyhookFeedback>,
    mu_bar: f64,
    eps: f64,
    pub(crate) guard: Guard,
}

/// Filter states, weights and scratch of one controller; see [`SelfTuningConfig::new_state`].
#[derive(Debug, Clone, PartialEq)]
pub struct SelfTuningState {
    basis: BasisState,
    update: UpdateState,
    fb: Vec<SectionLanes>,
    /// `W` row by row: `w[i * n_regressor + j] = W[i, j]`.
    pub(crate) w: Vec<f64>,
    adapting: bool,
    /// `psi(k)` (`n_regressor`).
    psi: Vec<f64>,
    /// `u_FF(k)` (`n_act`).
    u_ff: Vec<f64>,
    /// Feedback bank output (`n_sens`).
    f: Vec<f64>,
    /// Input frames gathered by [`SelfTuningConfig::run`] (`n_ref`, `n_sens`, `n_act`).
    frame_a0: Vec<f64>,
    frame_a1: Vec<f64>,
    frame_u: Vec<f64>,
    /// Fault flags, snapshots and counters of the guard rails.
    pub(crate) guard: GuardState,
}

impl SelfTuningState {
    /// The weights `w` (`n_act * n_regressor`), `w[i * n_regressor + j] = W[i, j]`.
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

    /// [`Self::set_weights`] for weights a user gives: checked as loaded weights are
    /// ([`crate::container::Limits::check_weights`]: finite, `||w||` within the guard's
    /// `w_norm_max` (the configuration's) and `Limits::max_w_norm`), nothing changed if not.
    pub fn set_weights_within(&mut self, w: &[f64], w_norm_max: f64) -> Result<(), ConfigError> {
        if w.len() == self.w.len() {
            crate::container::Limits::DEFAULT.check_weights("w", w, w_norm_max)?;
        }
        self.set_weights(w)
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

    /// Whether the update runs.
    pub fn is_adapting(&self) -> bool {
        self.adapting
    }

    /// Zero every filter state and scratch value and the guard's flags, counters and
    /// detectors, as in a new state; the weights, the last good weights and the adapt flag
    /// are kept. ([`controller::Controller::reset`] also restores the initial weights.)
    pub fn reset(&mut self) {
        self.reset_filters();
        self.guard.reset();
    }

    /// Zero every filter state and scratch value.
    pub(crate) fn reset_filters(&mut self) {
        self.basis.reset();
        self.update.reset();
        self.fb.fill(SectionLanes::ZERO);
        for v in [
            &mut self.psi,
            &mut self.u_ff,
            &mut self.f,
            &mut self.frame_a0,
            &mut self.frame_a1,
            &mut self.frame_u,
        ] {
            v.fill(0.0);
        }
    }

    /// `psi(k)` of the last sample.
    pub fn regressor(&self) -> &[f64] {
        &self.psi
    }

    /// `u_FF(k)` of the last sample.
    pub fn u_ff(&self) -> &[f64] {
        &self.u_ff
    }

    /// The update algorithm's state (its error and filtered regressor through
    /// [`SelfTuningConfig::error`] and [`SelfTuningConfig::filtered_regressor`]).
    pub fn update_state(&self) -> &UpdateState {
        &self.update
    }
}

/// A cascade from `sos`, validated and stable; errors name it `what`.
pub(crate) fn stable_cascade(what: &'static str, sos: &[[f64; 6]]) -> Result<Cascade, ConfigError> {
    let c = Cascade::from_sos(sos).map_err(ConfigError::cascade(what))?;
    c.check_stable().map_err(ConfigError::cascade(what))?;
    Ok(c)
}

/// Number of weight snapshots a run of `n_samples` records: `n_samples / decimate`, none
/// when `decimate == 0`.
pub fn n_snapshots(n_samples: usize, decimate: usize) -> usize {
    n_samples.checked_div(decimate).unwrap_or(0)
}

impl SelfTuningConfig {
    /// Validate `spec` and build the filters: every size consistent and at least 1, every
    /// coefficient finite, every cascade section and every block of a block-diagonal system
    /// stable, `mu_bar` in (0, 2), `eps > 0`. The guard rails are the defaults
    /// ([`Self::with_guard`] sets others).
    pub fn new(spec: &ControllerSpec) -> Result<Self, ConfigError> {
        Self::build(spec, true)
    }

    /// [`Self::new`] with every regressor entry filtered on its own by the update, whatever
    /// the basis's structure ([`UpdateCtx::delay_line`] off): the same controller to
    /// rounding with more work per sample, the comparison for tests and benchmarks.
    pub fn new_per_entry(spec: &ControllerSpec) -> Result<Self, ConfigError> {
        Self::build(spec, false)
    }

    fn build(spec: &ControllerSpec, structure: bool) -> Result<Self, ConfigError> {
        let dims = spec.dims;
        let Dims {
            n_ref,
            n_sens,
            n_act,
        } = dims;
        for (what, n) in [("n_ref", n_ref), ("n_sens", n_sens), ("n_act", n_act)] {
            if n == 0 {
                return Err(ConfigError::Empty { what });
            }
        }
        let basis = FeedforwardBasis::build(&spec.basis, dims)?;
        let n_regressor = basis.n_regressor(dims);
        let delay_line = basis.delay_line().filter(|_| structure);
        let ctx = UpdateCtx {
            dims,
            n_regressor,
            delay_line,
        };
        let update = UpdateAlgorithm::build(&spec.update, ctx)?;
        let feedback = spec
            .feedback
            .as_ref()
            .map(|fb| SkyhookFeedback::new(fb, dims))
            .transpose()?;
        if !(spec.mu_bar > 0.0 && spec.mu_bar < 2.0) {
            return Err(ConfigError::MuBar { got: spec.mu_bar });
        }
        if !(spec.eps > 0.0 && spec.eps.is_finite()) {
            return Err(ConfigError::Eps { got: spec.eps });
        }
        Ok(Self {
            dims,
            n_regressor,
            delay_line,
            basis,
            update,
            feedback,
            mu_bar: spec.mu_bar,
            eps: spec.eps,
            guard: Guard::new(GuardConfig::default(), n_act)?,
        })
    }

    /// The same controller with the guard rails `guard` (docs/guard-rails.md), validated.
    pub fn with_guard(mut self, guard: GuardConfig) -> Result<Self, ConfigError> {
        self.guard = Guard::new(guard, self.dims.n_act)?;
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

    /// Sizes.
    pub fn dims(&self) -> Dims {
        self.dims
    }

    /// Reference sensors `a0`.
    pub fn n_ref(&self) -> usize {
        self.dims.n_ref
    }

    /// Error sensors `a1`.
    pub fn n_sens(&self) -> usize {
        self.dims.n_sens
    }

    /// Actuators.
    pub fn n_act(&self) -> usize {
        self.dims.n_act
    }

    /// Length of the regressor `psi`.
    pub fn n_regressor(&self) -> usize {
        self.n_regressor
    }

    /// Number of weights, `n_act * n_regressor`.
    pub fn n_weights(&self) -> usize {
        self.dims.n_act * self.n_regressor
    }

    /// `mu_bar` of eq. (45).
    pub fn mu_bar(&self) -> f64 {
        self.mu_bar
    }

    /// `eps` of eq. (45).
    pub fn eps(&self) -> f64 {
        self.eps
    }

    /// The feedforward basis.
    pub fn basis(&self) -> &FeedforwardBasis {
        &self.basis
    }

    /// The update algorithm.
    pub fn update(&self) -> &UpdateAlgorithm {
        &self.update
    }

    /// The skyhook feedback, if any.
    pub fn feedback(&self) -> Option<&SkyhookFeedback> {
        self.feedback.as_ref()
    }

    /// The update algorithm's error of the last sample (FeLMS: `e(k)` of eq. (31)).
    pub fn error<'s>(&self, state: &'s SelfTuningState) -> &'s [f64] {
        self.update.error(&state.update)
    }

    /// The filtered regressor of the last sample (FeLMS: `N psi(k)`).
    pub fn filtered_regressor<'s>(&self, state: &'s SelfTuningState) -> &'s [f64] {
        self.update.filtered_regressor(&state.update)
    }

    fn update_ctx(&self) -> UpdateCtx {
        UpdateCtx {
            dims: self.dims,
            n_regressor: self.n_regressor,
            delay_line: self.delay_line,
        }
    }

    /// Zero filter states, `w = 0`, adapting. Allocates every buffer the steps use.
    pub fn new_state(&self) -> SelfTuningState {
        let Dims {
            n_ref,
            n_sens,
            n_act,
        } = self.dims;
        SelfTuningState {
            basis: self.basis.new_state(self.dims),
            update: self.update.new_state(self.update_ctx()),
            fb: self
                .feedback
                .as_ref()
                .map_or_else(Vec::new, |f| f.cascade.new_interleaved_state(n_sens)),
            w: vec![0.0; self.n_weights()],
            adapting: true,
            psi: vec![0.0; self.n_regressor],
            u_ff: vec![0.0; n_act],
            f: vec![0.0; n_sens],
            frame_a0: vec![0.0; n_ref],
            frame_a1: vec![0.0; n_sens],
            frame_u: vec![0.0; n_act],
            guard: self.guard.new_state(n_ref, n_sens, n_act, self.n_weights()),
        }
    }

    /// One controller sample `k` (docs/kernel.md): from the measured `a0(k)` (`n_ref`) and
    /// `a1(k)` (`n_sens`) write `u(k)` (`n_act`) and return `J(k)`:
    /// [`Self::feedforward`], then `u = u_FF - u_FB(a1)` (feedback bank advanced), then
    /// [`Self::adapt`]. `u` is always finite.
    /// Runs on the dispatched path ([`crate::simd`]), chosen once for the whole step.
    #[inline]
    pub fn step(&self, state: &mut SelfTuningState, a0: &[f64], a1: &[f64], u: &mut [f64]) -> f64 {
        struct Step<'a> {
            c: &'a SelfTuningConfig,
            state: &'a mut SelfTuningState,
            a0: &'a [f64],
            a1: &'a [f64],
            u: &'a mut [f64],
        }
        impl Kernel for Step<'_> {
            type Output = f64;
            #[inline(always)]
            fn run<A: Arith>(self, a: A) -> f64 {
                self.c.step_with(a, self.state, self.a0, self.a1, self.u)
            }
        }
        simd::dispatch(Step {
            c: self,
            state,
            a0,
            a1,
            u,
        })
    }

    /// [`Self::step`] with the arithmetic `a` of the path it runs on.
    #[inline(always)]
    pub(crate) fn step_with<A: Arith>(
        &self,
        a: A,
        state: &mut SelfTuningState,
        a0: &[f64],
        a1: &[f64],
        u: &mut [f64],
    ) -> f64 {
        debug_assert_eq!(u.len(), self.dims.n_act);
        let g = &self.guard;
        let bad = self.feedforward_with(a, state, a0);
        if bad != 0 {
            return g.hold(&mut state.guard, bad, u);
        }
        let bad = self.check_measurement_with(a, state, a1);
        if bad != 0 {
            return g.hold(&mut state.guard, bad, u);
        }
        copy(u, &state.u_ff);
        if let Some(fb) = &self.feedback {
            fb.subtract(a, &mut state.fb, a1, &mut state.f, u);
        }
        g.blend(&mut state.guard, u);
        self.adapt_with(a, state, a1, u, false)
    }

    /// The part of a sample before the plant: the guard's check of `a0(k)`, then the
    /// basis's regressor `psi(k)` and `u_FF(k)` with `W(k)` ([`SelfTuningState::u_ff`]).
    /// Returns the fault bits of a bad `a0` (nothing else is done then: the sample's output
    /// is the bad-data policy's, see [`Self::hold`]), or 0.
    #[inline]
    pub fn feedforward(&self, st: &mut SelfTuningState, a0: &[f64]) -> u32 {
        self.feedforward_with(Plain, st, a0)
    }

    /// [`Self::feedforward`] with the arithmetic of a dispatched path.
    /// Whether this sample's output is formed with the trusted weights rather than `W`: while
    /// the guard's floor test measures the level without feedforward, for an update that
    /// learns meanwhile ([`update::Update::learns_while_held`]); its weights take over when
    /// the measuring ends.
    #[inline(always)]
    fn output_held(&self, st: &SelfTuningState) -> bool {
        self.update.learns_while_held() && st.adapting && self.guard.measuring(&st.guard)
    }

    #[inline(always)]
    pub(crate) fn feedforward_with<A: Arith>(
        &self,
        a: A,
        st: &mut SelfTuningState,
        a0: &[f64],
    ) -> u32 {
        debug_assert_eq!(a0.len(), self.dims.n_ref);
        let bad = self.guard.check_input(&mut st.guard, a0, 0);
        if bad != 0 {
            return bad;
        }
        self.basis.regressor(a, &mut st.basis, a0, &mut st.psi);
        let w = if self.output_held(st) {
            st.guard.trusted_weights()
        } else {
            &st.w
        };
        self.basis
            .output(a, &mut st.basis, w, &st.psi, &mut st.u_ff);
        0
    }

    /// The part of a sample that depends on the floor signal alone: the basis's `psi(k)` from
    /// `a0(k)` and the update's filters on it (what a held sample runs, [`update::Update::held`]),
    /// nothing else (no output, no guard). The work a block form could take out of the
    /// per-sample loop on the controller's side, timed by [`crate::bench`].
    #[inline(always)]
    pub(crate) fn floor_driven_with<A: Arith>(&self, a: A, st: &mut SelfTuningState, a0: &[f64]) {
        self.basis.regressor(a, &mut st.basis, a0, &mut st.psi);
        self.update.held(a, &mut st.update, &st.psi);
    }

    /// Whether `a1(k)` is good data for [`Self::adapt`]; the fault bits if not (then
    /// [`Self::hold`] gives the output).
    #[inline]
    ///
    /// An `a1` out of range while the update's estimate of a1 without feedforward was within
    /// it is the controller's doing, not bad data: the weights roll back and the step is
    /// halved as well (docs/guard-rails.md, the off test).
    ///
    /// An `a1` out of range for `cost_window / 4` samples in a row while adapting (with `a0`
    /// in range: this runs after it was checked) is a runaway too, for every update, with
    /// or without an estimate of a1 without feedforward: the held output was the runaway's
    /// (it is zeroed), and holding it would keep a1 out of range.
    ///
    /// It runs after [`Self::feedforward`] formed `psi(k)`: for bad data the update's filters
    /// on `psi` still take this sample ([`update::Update::held`]).
    pub fn check_measurement(&self, st: &mut SelfTuningState, a1: &[f64]) -> u32 {
        self.check_measurement_with(Plain, st, a1)
    }

    /// [`Self::check_measurement`] with the arithmetic of a dispatched path.
    #[inline(always)]
    pub(crate) fn check_measurement_with<A: Arith>(
        &self,
        a: A,
        st: &mut SelfTuningState,
        a1: &[f64],
    ) -> u32 {
        let mut bits = self.guard.check_input(&mut st.guard, a1, 1);
        if bits != 0 {
            self.update.held(a, &mut st.update, &st.psi);
        }
        let raised = if bits & flags::OUT_OF_RANGE != 0 && st.adapting && st.guard.off_in_range() {
            self.guard.runaway(&mut st.guard, st.w.as_mut_slice())
        } else {
            self.guard
                .out_of_range_test(&mut st.guard, st.w.as_mut_slice(), bits, st.adapting)
        };
        if raised != 0 {
            bits |= raised;
            self.update.on_rollback(&mut st.update);
        }
        bits
    }

    /// The output of a bad sample (`bits` from [`Self::feedforward`] or
    /// [`Self::check_measurement`]): the bad-data policy applied to the last good `u`;
    /// returns the last good `J`.
    #[inline]
    pub fn hold(&self, st: &mut SelfTuningState, bits: u32, u: &mut [f64]) -> f64 {
        self.guard.hold(&mut st.guard, bits, u)
    }

    /// The part of a sample after the measurement `a1(k)` (good data), with `u` the output
    /// given to the actuators (`saturated` if a caller clamped it): `u` is clamped to the
    /// limits, the update algorithm measures, `W` is updated unless frozen, saturated or
    /// recovering, and the guard's divergence test and snapshots run. A non-finite `u`, or a
    /// non-finite `J` or step (an overflowing error filter), resets the filters, rolls back
    /// and holds (`NONFINITE_OUTPUT`). Returns `J(k)`.
    #[inline]
    pub fn adapt(
        &self,
        st: &mut SelfTuningState,
        a1: &[f64],
        u: &mut [f64],
        saturated: bool,
    ) -> f64 {
        self.adapt_with(Plain, st, a1, u, saturated)
    }

    /// [`Self::adapt`] with the arithmetic of a dispatched path.
    #[inline(always)]
    pub(crate) fn adapt_with<A: Arith>(
        &self,
        a: A,
        st: &mut SelfTuningState,
        a1: &[f64],
        u: &mut [f64],
        saturated: bool,
    ) -> f64 {
        debug_assert_eq!(a1.len(), self.dims.n_sens);
        let g = &self.guard;
        let (clamped, nonfinite) = g.limit(u);
        if nonfinite {
            st.reset_filters();
            g.roll_back(&mut st.guard, st.w.as_mut_slice());
            return g.hold(
                &mut st.guard,
                flags::NONFINITE_OUTPUT | flags::ROLLED_BACK,
                u,
            );
        }
        // While the guard measures, an update that learns meanwhile learns on `st.w` while
        // the output was formed with the trusted weights (`Self::output_held`).
        let held = self.output_held(st);
        let w_out = if held {
            st.guard.trusted_weights()
        } else {
            &st.w
        };
        let (j, power) = self.update.measure(a, &mut st.update, &st.psi, a1, w_out);
        let mu = self.update.step_size(self.mu_bar, self.eps, power) * st.guard.step_scale();
        if !(j.is_finite() && mu.is_finite() && mu > 0.0) {
            // The error filter or the regressor overflowed: as a non-finite output.
            st.reset_filters();
            g.roll_back(&mut st.guard, st.w.as_mut_slice());
            return g.hold(
                &mut st.guard,
                flags::NONFINITE_OUTPUT | flags::ROLLED_BACK,
                u,
            );
        }
        let sat = saturated || clamped;
        // Normalized cost: the same for any disturbance level (the update says how).
        g.observe(
            &mut st.guard,
            self.update
                .normalized_cost(j, self.mu_bar, self.eps, power, &st.psi),
        );
        // An update that estimates a1 without feedforward waits while the guard measures
        // that level with the trusted weights (the floor test, docs/guard-rails.md).
        // An update that learns while held does (on weights the output does not use yet);
        // any other takes a step of zero, so that W stays exactly as it is.
        let measuring = self.update.disturbance(&st.update).is_some() && g.measuring(&st.guard);
        let adapt = st.adapting && g.may_adapt(&st.guard, sat);
        let norm2 = if adapt {
            let mu = if measuring && !held { 0.0 } else { mu };
            self.update.update(a, &mut st.update, &mut st.w, mu)
        } else {
            0.0
        };
        g.good(
            &mut st.guard,
            st.w.as_mut_slice(),
            u,
            j,
            norm2,
            st.adapting,
            adapt && !measuring,
            sat,
        );
        if let Some(d) = self.update.disturbance(&st.update) {
            g.off_test(&mut st.guard, st.w.as_mut_slice(), a1, d, st.adapting);
        }
        if st.guard.faults() & flags::ROLLED_BACK != 0 {
            self.update.on_rollback(&mut st.update);
        }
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
        let n_samples = j_out.len();
        let nw = self.n_weights();
        for (what, expected, got) in [
            ("a0", self.dims.n_ref * n_samples, a0.len()),
            ("a1", self.dims.n_sens * n_samples, a1.len()),
            ("u", self.dims.n_act * n_samples, u_out.len()),
            ("w_hist", n_snapshots(n_samples, decimate) * nw, w_out.len()),
        ] {
            if expected != got {
                return Err(ConfigError::Size {
                    what,
                    expected,
                    got,
                });
            }
        }
        if n_samples == 0 {
            return Ok(());
        }
        struct Run<'a> {
            c: &'a SelfTuningConfig,
            state: &'a mut SelfTuningState,
            a0: &'a [f64],
            a1: &'a [f64],
            u_out: &'a mut [f64],
            j_out: &'a mut [f64],
            w_out: &'a mut [f64],
            decimate: usize,
        }
        impl Kernel for Run<'_> {
            type Output = ();
            #[inline(always)]
            fn run<A: Arith>(self, a: A) {
                let Run {
                    c,
                    state,
                    a0,
                    a1,
                    u_out,
                    j_out,
                    w_out,
                    decimate,
                } = self;
                let n_samples = j_out.len();
                let mut snaps = w_out.chunks_exact_mut(c.n_weights());
                let (mut fa0, mut fa1, mut fu) = (
                    core::mem::take(&mut state.frame_a0),
                    core::mem::take(&mut state.frame_a1),
                    core::mem::take(&mut state.frame_u),
                );
                for (k, j) in j_out.iter_mut().enumerate() {
                    gather(a0, n_samples, k, &mut fa0);
                    gather(a1, n_samples, k, &mut fa1);
                    *j = c.step_with(a, state, &fa0, &fa1, &mut fu);
                    for (u, row) in fu.iter().zip(u_out.chunks_exact_mut(n_samples)) {
                        row[k] = *u;
                    }
                    if decimate != 0 && (k + 1) % decimate == 0 {
                        if let Some(s) = snaps.next() {
                            s.copy_from_slice(&state.w);
                        }
                    }
                }
                (state.frame_a0, state.frame_a1, state.frame_u) = (fa0, fa1, fu);
            }
        }
        // One dispatch for the whole block.
        simd::dispatch(Run {
            c: self,
            state,
            a0,
            a1,
            u_out,
            j_out,
            w_out,
            decimate,
        });
        Ok(())
    }

    /// Multiply-adds per [`Self::step`] of the implemented structure (a biquad counts 5).
    pub fn macs_per_sample(&self) -> usize {
        let Dims { n_sens, n_act, .. } = self.dims;
        self.basis.macs(self.dims)
            + self.update.macs(self.update_ctx())
            + self.feedback.as_ref().map_or(0, |f| f.macs(n_sens, n_act))
    }
}

/// `dst = src` over the common length: no panic on a caller's wrong length (debug builds
/// assert the lengths where the caller's slices come in).
#[inline(always)]
pub(crate) fn copy<T: Copy>(dst: &mut [T], src: &[T]) {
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

/// `y = M x` with `M` row-major (`y.len()` rows of `x.len()`).
#[inline(always)]
pub(crate) fn mat_vec(m: &[f64], x: &[f64], y: &mut [f64]) {
    mat_vec_with(Plain, m, x, y);
}

/// [`mat_vec`] with the arithmetic of a dispatched path.
#[inline(always)]
pub(crate) fn mat_vec_with<A: Arith>(a: A, m: &[f64], x: &[f64], y: &mut [f64]) {
    let n = x.len();
    debug_assert_eq!(m.len(), n * y.len());
    if n > 0 {
        for (r, row) in y.iter_mut().zip(m.chunks_exact(n)) {
            *r = dot_with(a, row, x);
        }
    }
}

/// Dot product with four partial sums, so that the compiler can keep several lanes busy
/// (a single running sum fixes the order of the additions and cannot be vectorized).
#[inline(always)]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    dot_with(Plain, a, b)
}

/// [`dot`] with the arithmetic and the order of a dispatched path ([`Arith::dot`]).
#[inline(always)]
pub(crate) fn dot_with<A: Arith>(m: A, a: &[f64], b: &[f64]) -> f64 {
    m.dot(a, b)
}

#[cfg(test)]
mod tests;
