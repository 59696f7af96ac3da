//! Guard rails around the self-tuning controller (docs/guard-rails.md): bad sensor data,
//! actuator limits and divergence of the weights.
//!
//! [`GuardConfig`] is part of the controller configuration and on by default; its state
//! ([`GuardState`]) lives in the controller state. Per sample the guard costs a range check
//! of the inputs, a clamp of the outputs, `||w||^2` (fused with the update) and a running
//! normalized cost; no allocation and no failure.
//!
//! - A non-finite, out-of-range (or, if enabled, stuck) sensor sample skips the sample: no
//!   filter sees it, `W` is kept, and `u` follows [`BadDataPolicy`].
//! - `u` is clamped to `+-u_max`; `W` is not updated on a saturated sample.
//! - Divergence (a non-finite weight, `||w|| > w_norm_max`, the normalized cost growing
//!   past `cost_ratio` times its running reference, or a1 persistently above `off_ratio`
//!   times the update's estimate of a1 without feedforward, or above `off_ratio` times its
//!   level per unit floor power measured before adapting, or driven out of range by the
//!   controller's own output) restores the last good weights and halves the step.
//! - After any of these, adaptation waits for `recover_after` consecutive good samples.

// `!(x <= bound)` is meant: NaN must fail every test, which `x > bound` would let pass.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use alloc::{vec, vec::Vec};

use crate::ConfigError;

/// Fault bits: [`GuardState::faults`] holds those of the last sample, [`GuardState::latched`]
/// every bit raised since the last [`GuardState::clear_latched`].
pub mod flags {
    /// A sensor sample was NaN or infinite.
    pub const NONFINITE_INPUT: u32 = 1 << 0;
    /// A finite sensor sample exceeded `a0_max` or `a1_max`.
    pub const OUT_OF_RANGE: u32 = 1 << 1;
    /// A sensor channel repeated the same value for `stuck_after` samples (off by default).
    pub const STUCK_INPUT: u32 = 1 << 2;
    /// An output was clamped to its actuator limit (no update on this sample).
    pub const SATURATED: u32 = 1 << 3;
    /// The weights diverged: non-finite, above `w_norm_max`, or the cost test tripped.
    pub const DIVERGED: u32 = 1 << 4;
    /// The weights were restored from the last good snapshot.
    pub const ROLLED_BACK: u32 = 1 << 5;
    /// A computed output was not finite (filter states were reset); never reached with
    /// finite weights and bounded inputs, kept as the last line of defence.
    pub const NONFINITE_OUTPUT: u32 = 1 << 6;
    /// `u` is the bad-data policy's output (held or ramping), not the controller's.
    pub const HOLDING: u32 = 1 << 7;
    /// Adaptation is suspended by the guard until `recover_after` good samples have passed.
    pub const RECOVERING: u32 = 1 << 8;
    /// Number of flags.
    pub const COUNT: usize = 9;
    /// Names, indexed by bit.
    pub const NAMES: [&str; COUNT] = [
        "NONFINITE_INPUT",
        "OUT_OF_RANGE",
        "STUCK_INPUT",
        "SATURATED",
        "DIVERGED",
        "ROLLED_BACK",
        "NONFINITE_OUTPUT",
        "HOLDING",
        "RECOVERING",
    ];
}

/// What `u` does while the sensor data is bad.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BadDataPolicy {
    /// Keep the last good `u`.
    Hold,
    /// Ramp the last good `u` linearly to zero over `ramp_samples` bad samples, then hold
    /// zero.
    RampToZero,
}

impl BadDataPolicy {
    /// Every policy, indexed by its code in files and the C ABI.
    pub const ALL: [Self; 2] = [Self::Hold, Self::RampToZero];

    /// The name used by Python and the docs.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Hold => "hold",
            Self::RampToZero => "ramp_to_zero",
        }
    }

    /// The code in controller files and the C ABI (`HM_BAD_DATA_*`).
    pub const fn code(self) -> u32 {
        match self {
            Self::Hold => 0,
            Self::RampToZero => 1,
        }
    }

    /// The policy of a code, if any.
    pub fn from_code(code: u64) -> Option<Self> {
        Self::ALL.into_iter().find(|p| u64::from(p.code()) == code)
    }

    /// The policy of a name, if any.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }
}

/// How a guard parameter is stored, in files and in the bindings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldKind {
    /// A float (`f64` scalar entry; Python float; C `double`).
    F64,
    /// A sample count (`i64` entry in 0..=u32::MAX; Python int; C `uint32_t`).
    U32,
    /// One float per actuator (`f64` array of `n_act`; Python float or list; C pointer).
    PerActuator,
    /// A [`BadDataPolicy`] (`i64` code; Python name; C `HM_BAD_DATA_*`).
    Policy,
}

/// One guard parameter: the single description the file format, both bindings, the stubs
/// and the docs follow (tests check each of them against [`GuardConfig::FIELDS`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GuardField {
    /// Its name (Python key, C field, file entry `guard.<name>`).
    pub name: &'static str,
    /// Its file entry, `guard.<name>`.
    pub key: &'static str,
    /// How it is stored.
    pub kind: FieldKind,
    /// What it does (the doc comment of the field).
    pub doc: &'static str,
    /// Files of format version 1 written before this parameter existed lack it; reading
    /// such a file gives the default.
    pub optional_in_files: bool,
}

/// A guard parameter's value, as [`GuardConfig::get`] gives it and [`GuardConfig::set`]
/// takes it.
#[derive(Debug, Clone, PartialEq)]
pub enum GuardValue {
    /// [`FieldKind::F64`].
    F64(f64),
    /// [`FieldKind::U32`].
    U32(u32),
    /// [`FieldKind::PerActuator`]: one value per actuator, or empty for none.
    PerActuator(Vec<f64>),
    /// [`FieldKind::Policy`].
    Policy(BadDataPolicy),
}

macro_rules! guard_type {
    (F64) => { f64 };
    (U32) => { u32 };
    (PerActuator) => { Vec<f64> };
    (Policy) => { BadDataPolicy };
}

/// The guard parameters, described once: the struct, its defaults, the field table and the
/// access by name are all generated from this list.
macro_rules! guard_config {
    ($(
        $(#[doc = $doc:literal])+
        $name:ident: $kind:ident = $default:expr $(, $optional:ident)?;
    )+) => {
        /// Guard parameters; see the module docs. [`Default`] is on, with limits that only
        /// catch what is certainly wrong (non-finite data, `|a| > 1e6`, runaway weights).
        #[derive(Debug, Clone, PartialEq)]
        pub struct GuardConfig {
            $($(#[doc = $doc])+ pub $name: guard_type!($kind),)+
        }

        impl Default for GuardConfig {
            fn default() -> Self {
                Self { $($name: $default,)+ }
            }
        }

        impl GuardConfig {
            /// Every parameter, in documentation order.
            pub const FIELDS: &'static [GuardField] = &[$(GuardField {
                name: stringify!($name),
                key: concat!("guard.", stringify!($name)),
                kind: FieldKind::$kind,
                doc: concat!($($doc, "\n"),+),
                optional_in_files: guard_config!(@optional $($optional)?),
            },)+];

            /// The parameter `name`, or `None` if there is none of that name.
            pub fn get(&self, name: &str) -> Option<GuardValue> {
                match name {
                    $(stringify!($name) => Some(GuardValue::$kind(self.$name.clone())),)+
                    _ => None,
                }
            }

            /// Set the parameter `name` (unvalidated: [`SelfTuningConfig::with_guard`]
            /// validates the whole set). Fails for an unknown name or a value of the wrong
            /// kind.
            ///
            /// [`SelfTuningConfig::with_guard`]: super::SelfTuningConfig::with_guard
            pub fn set(&mut self, name: &str, value: GuardValue) -> Result<(), ConfigError> {
                match (name, value) {
                    $((stringify!($name), GuardValue::$kind(v)) => self.$name = v,)+
                    (name, _) => {
                        return Err(match Self::FIELDS.iter().find(|f| f.name == name) {
                            Some(f) => ConfigError::Guard {
                                what: f.name,
                                got: f64::NAN,
                                need: "a value of its kind (docs/guard-rails.md)",
                            },
                            None => ConfigError::UnknownGuard,
                        })
                    }
                }
                Ok(())
            }
        }
    };
    (@optional) => { false };
    (@optional optional) => { true };
}

guard_config! {
    /// `|a0_i| <= a0_max` for a good sample (> 0; infinity: only finiteness is checked).
    a0_max: F64 = 1e6;
    /// `|a1_i| <= a1_max`, likewise.
    a1_max: F64 = 1e6;
    /// Actuator limits `|u_i| <= u_max[i]` (each > 0, infinity = none); empty: no limits.
    u_max: PerActuator = Vec::new();
    /// The output while the data is bad: `hold` or `ramp_to_zero`.
    on_bad_data: Policy = BadDataPolicy::RampToZero;
    /// Length of the ramp of `ramp_to_zero`, in samples (>= 1).
    ramp_samples: U32 = 1024;
    /// Divergence when `||w||_2 > w_norm_max` (> 0; infinity: off).
    w_norm_max: F64 = f64::INFINITY;
    /// Divergence when the normalized cost `J / (eps + phi^T phi)`, averaged over
    /// `cost_window` samples, exceeds `cost_ratio` times its reference (> 1; infinity: off).
    cost_ratio: F64 = 100.0;
    /// Samples of the running average of the normalized cost (>= 1).
    cost_window: U32 = 256;
    /// The cost test only trips once the weights have also moved from the last good ones
    /// by more than `cost_min_drift * ||w_good||` (>= 0): a high cost with unmoved weights
    /// is a transient of the plant (after a fault, a bump), not a divergence.
    cost_min_drift: F64 = 0.02;
    /// A cost above the bound for this many samples with the weights unmoved is a changed
    /// plant or disturbance: the reference is taken afresh and adaptation resumes.
    cost_settle: U32 = 32768;
    /// The reference follows the average down at once and up at most by a factor 2 per
    /// `cost_drift` samples (>= 1), so slow changes are tracked and growth is caught.
    cost_drift: U32 = 65536;
    /// A snapshot of the weights is promoted to "last good" every `snapshot_every` samples
    /// (>= 1) when the whole window was clean; a rollback restores it.
    snapshot_every: U32 = 4096;
    /// Consecutive good samples before adaptation resumes after a fault.
    recover_after: U32 = 64;
    /// A channel repeating exactly the same value this many samples is stuck (0: off).
    stuck_after: U32 = 0;
    /// Samples over which the output returns from the bad-data policy's value to the
    /// control law when the data is good again (bumpless resume; 0: at once).
    resume_samples: U32 = 512, optional;
    /// Divergence when a1's power, averaged over `cost_window` samples, stays above
    /// `off_ratio` times that of the update's estimate of a1 without feedforward (the
    /// filtered-reference updates: `a1 - S W psi`) for `cost_window / 4` samples (the off
    /// test), or a1's power per unit floor power above `off_ratio` times its level measured
    /// before adapting (the floor test): the feedforward makes a1 worse than off (> 1;
    /// infinity: both off).
    off_ratio: F64 = 4.0, optional;
}

/// Where the guard reads and restores the weights: a plain slice, or one lane of the
/// lane-interleaved weights of [`super::lanes`]. Only the rare paths (drift test,
/// snapshot, rollback) touch them, so a lane's weights need not be contiguous.
pub(crate) trait Weights {
    /// Weight `i`.
    fn at(&self, i: usize) -> f64;
    /// Overwrite every weight with `src`.
    fn load(&mut self, src: &[f64]);
    /// Copy every weight into `dst`.
    fn store(&self, dst: &mut [f64]);
}

impl Weights for [f64] {
    #[inline]
    fn at(&self, i: usize) -> f64 {
        self[i]
    }
    #[inline]
    fn load(&mut self, src: &[f64]) {
        self.copy_from_slice(src);
    }
    #[inline]
    fn store(&self, dst: &mut [f64]) {
        dst.copy_from_slice(self);
    }
}

/// A validated [`GuardConfig`] with the per-sample constants precomputed.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Guard {
    pub(crate) config: GuardConfig,
    /// `a0_max`, `a1_max` with infinity replaced by `f64::MAX` (so infinity fails the test).
    a0_max: f64,
    a1_max: f64,
    /// `u_max` per actuator (infinity where none).
    u_max: Vec<f64>,
    /// Some `u_max` is finite.
    has_limits: bool,
    /// `w_norm_max^2`.
    w_norm2_max: f64,
    /// `cost_min_drift^2`.
    drift2: f64,
    /// `1 / cost_window`.
    alpha: f64,
    /// `2^(1 / cost_drift)`.
    leak: f64,
    /// Samples of cost averaging before the reference is armed.
    warmup: u32,
    /// Samples of a1 above its bound that make a runaway (`cost_window / 4`, at least 1).
    worse_after: u32,
    /// `1 / (FLOOR_WINDOWS_PER_COST * cost_window)`: the floor test's averaging.
    floor_beta: f64,
    /// Samples after which one floor-test strike is forgiven.
    floor_forgive: u32,
    /// Samples of a1 above the floor test's bound that make a runaway (`16 cost_window`): a
    /// transient of the update (a changed plant it is tuning to) passes, a wrong model's
    /// persistent level does not.
    floor_after: u32,
    /// `sqrt(off_ratio)`: the floor test's bound. Its averages are 16 times longer than the
    /// off test's, so it judges at the square root of the same factor (3 dB at 6 dB).
    floor_ratio: f64,
}

/// The smallest step scale divergences leave (ten halvings).
const MIN_STEP_SCALE: f64 = 1.0 / 1024.0;
/// Runaways without a clean snapshot between them after which adaptation stops at the
/// trusted weights until the user resets or sets weights: the model is wrong (a flipped
/// sign, a large phase error), and no step makes the gradient right.
const LOCK_AFTER: u32 = 8;
/// The floor test's window, in cost windows: long enough that one window's mean of a
/// narrow-band a1 scatters by tens of percent, not by factors.
const FLOOR_WINDOWS_PER_COST: u32 = 16;
/// The floor test measures its level while the model's share of a1 is below `1 /
/// FLOOR_SHARE` of `d` in power: a model error of a factor `g` in the gain (a flipped sign:
/// `g = -1`) then biases the level by at most `(1 + |g - 1| / 4)^2`.
const FLOOR_SHARE: f64 = 16.0;
/// Warm-ups after which the measuring phase counts every sample, the model's share small
/// or not.
const FLOOR_WAIT: u32 = 4;
/// Floor-test runaways without `FLOOR_FORGIVE` quiet windows between them after which
/// adaptation stops at the trusted weights: no step makes the model's gradient right.
const FLOOR_LOCK: u32 = 2;
/// Quiet windows of the floor test after which one of its strikes is forgiven.
const FLOOR_FORGIVE: u32 = 16;

fn positive(what: &'static str, v: f64) -> Result<(), ConfigError> {
    if v > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::Guard {
            what,
            got: v,
            need: "> 0 (infinity for no limit)",
        })
    }
}

fn at_least_one(what: &'static str, v: u32) -> Result<(), ConfigError> {
    if v >= 1 {
        Ok(())
    } else {
        Err(ConfigError::Guard {
            what,
            got: f64::from(v),
            need: ">= 1",
        })
    }
}

impl Guard {
    /// Validate `config` for `n_act` actuators.
    pub(crate) fn new(mut config: GuardConfig, n_act: usize) -> Result<Self, ConfigError> {
        // No finite limit is no limit: one form, so that configs compare equal.
        if config.u_max.iter().all(|u| *u == f64::INFINITY) {
            config.u_max.clear();
        }
        let c = &config;
        positive("a0_max", c.a0_max)?;
        positive("a1_max", c.a1_max)?;
        positive("w_norm_max", c.w_norm_max)?;
        if !(c.cost_ratio > 1.0) {
            return Err(ConfigError::Guard {
                what: "cost_ratio",
                got: c.cost_ratio,
                need: "> 1 (infinity for off)",
            });
        }
        at_least_one("cost_window", c.cost_window)?;
        if !(c.cost_min_drift >= 0.0 && c.cost_min_drift.is_finite()) {
            return Err(ConfigError::Guard {
                what: "cost_min_drift",
                got: c.cost_min_drift,
                need: "finite and >= 0",
            });
        }
        at_least_one("cost_drift", c.cost_drift)?;
        if !(c.off_ratio > 1.0) {
            return Err(ConfigError::Guard {
                what: "off_ratio",
                got: c.off_ratio,
                need: "> 1 (infinity for off)",
            });
        }
        at_least_one("snapshot_every", c.snapshot_every)?;
        if c.on_bad_data == BadDataPolicy::RampToZero {
            at_least_one("ramp_samples", c.ramp_samples)?;
        }
        let u_max = match c.u_max.len() {
            0 => vec![f64::INFINITY; n_act],
            n if n == n_act => {
                for &u in &c.u_max {
                    positive("u_max", u)?;
                }
                c.u_max.clone()
            }
            got => {
                return Err(ConfigError::Size {
                    what: "u_max",
                    expected: n_act,
                    got,
                })
            }
        };
        let finite_max = |v: f64| if v.is_finite() { v } else { f64::MAX };
        Ok(Self {
            a0_max: finite_max(c.a0_max),
            a1_max: finite_max(c.a1_max),
            w_norm2_max: c.w_norm_max * c.w_norm_max,
            drift2: c.cost_min_drift * c.cost_min_drift,
            alpha: 1.0 / f64::from(c.cost_window),
            leak: libm::exp2(1.0 / f64::from(c.cost_drift)),
            warmup: c.cost_window.saturating_mul(4),
            worse_after: (c.cost_window / 4).max(1),
            floor_beta: 1.0 / f64::from(c.cost_window.saturating_mul(FLOOR_WINDOWS_PER_COST)),
            floor_ratio: libm::sqrt(c.off_ratio),
            floor_after: c.cost_window.saturating_mul(4),
            floor_forgive: c
                .cost_window
                .saturating_mul(FLOOR_WINDOWS_PER_COST)
                .saturating_mul(FLOOR_FORGIVE),
            has_limits: u_max.iter().any(|u| u.is_finite()),
            u_max,
            config,
        })
    }

    pub(crate) fn new_state(
        &self,
        n_ref: usize,
        n_sens: usize,
        n_act: usize,
        n_w: usize,
    ) -> GuardState {
        GuardState {
            faults: 0,
            latched: 0,
            counts: [0; flags::COUNT],
            u_good: vec![0.0; n_act],
            u_from: vec![0.0; n_act],
            resume_left: 0,
            bad_run: 0,
            good_run: u32::MAX,
            w_good: vec![0.0; n_w],
            w_cand: vec![0.0; n_w],
            w_trusted: vec![0.0; n_w],
            probation: Probation::None,
            since_snapshot: 0,
            window_clean: true,
            cost_fast: 0.0,
            cost_ref: f64::INFINITY,
            high_run: 0,
            warmup: self.warmup,
            warmup_len: self.warmup,
            last_j: 0.0,
            prev: vec![0.0; n_ref + n_sens],
            stuck: vec![0; n_ref + n_sens],
            samples: 0,
            a1_avg: 0.0,
            off_avg: 0.0,
            off_warmup: self.warmup,
            off_warmup_len: self.warmup,
            worse_run: 0,
            off_strikes: 0,
            off_in_range: false,
            step_scale: 1.0,
            locked: false,
            floor: FloorTest::default(),
            a1_out_run: 0,
        }
    }

    /// Fault bits of one sensor frame `x` of signal `which` (0: a0, 1: a1). `offset` locates
    /// its channels in the stuck counters.
    #[inline]
    pub(crate) fn check_input(&self, gs: &mut GuardState, x: &[f64], which: usize) -> u32 {
        let max = if which == 0 { self.a0_max } else { self.a1_max };
        let (mut nonfinite, mut out, mut p) = (false, false, 0.0);
        for &v in x {
            nonfinite |= !v.is_finite();
            out |= v.abs() > max;
            p += v * v;
        }
        if which == 0 {
            gs.floor.a0_power = p;
        }
        let mut bits = (u32::from(nonfinite) * flags::NONFINITE_INPUT)
            | (u32::from(out && !nonfinite) * flags::OUT_OF_RANGE);
        let after = self.config.stuck_after;
        if after > 0 {
            let offset = if which == 0 {
                0
            } else {
                gs.prev.len() - x.len()
            };
            let mut stuck = false;
            let prev = &mut gs.prev[offset..offset + x.len()];
            let counts = &mut gs.stuck[offset..offset + x.len()];
            for ((&v, p), c) in x.iter().zip(prev).zip(counts) {
                *c = if v == *p { c.saturating_add(1) } else { 0 };
                *p = v;
                stuck |= *c >= after;
            }
            bits |= u32::from(stuck) * flags::STUCK_INPUT;
        }
        bits
    }

    /// The output of a bad sample (`bits` say why): the bad-data policy applied to the last
    /// good `u`. Adaptation is suspended; returns the last good `J`.
    #[cold]
    pub(crate) fn hold(&self, gs: &mut GuardState, bits: u32, u: &mut [f64]) -> f64 {
        gs.bad_run = gs.bad_run.saturating_add(1);
        gs.good_run = 0;
        gs.window_clean = false;
        let scale = match self.config.on_bad_data {
            BadDataPolicy::Hold => 1.0,
            BadDataPolicy::RampToZero => {
                (1.0 - f64::from(gs.bad_run) / f64::from(self.config.ramp_samples)).max(0.0)
            }
        };
        for ((u, g), f) in u.iter_mut().zip(&gs.u_good).zip(&mut gs.u_from) {
            *u = scale * g;
            *f = *u;
        }
        gs.resume_left = self.config.resume_samples;
        gs.record(bits | flags::HOLDING | flags::RECOVERING);
        gs.last_j
    }

    /// Clamp `u` to the actuator limits; returns (saturated, any non-finite).
    #[inline]
    pub(crate) fn limit(&self, u: &mut [f64]) -> (bool, bool) {
        let (mut sat, mut nonfinite) = (false, false);
        for (u, &m) in u.iter_mut().zip(&self.u_max) {
            nonfinite |= !u.is_finite();
            let c = u.clamp(-m, m);
            sat |= c != *u;
            *u = c;
        }
        (sat, nonfinite)
    }

    /// Add this sample's normalized cost `jn` to the running average.
    #[inline]
    pub(crate) fn observe(&self, gs: &mut GuardState, jn: f64) {
        gs.cost_fast += self.alpha * (jn - gs.cost_fast);
    }

    /// Whether `W` may be updated on this good sample (after [`Self::limit`] and
    /// [`Self::observe`]). With the averaged cost far above its reference, `e` is not to be
    /// trusted (a transient after a fault or a bump, or a changed plant) and `W` is kept.
    #[inline]
    pub(crate) fn may_adapt(&self, gs: &GuardState, saturated: bool) -> bool {
        !saturated
            && !gs.locked
            && gs.good_run.saturating_add(1) >= self.config.recover_after
            && gs.probation == Probation::None
            && !(gs.cost_fast > self.config.cost_ratio * gs.cost_ref)
    }

    /// Book-keeping of a good sample after the update: `u` (clamped, finite) becomes the
    /// last good output; the cost test, the weight test and the snapshots run. `norm2` is
    /// `||w||^2` after the update (only looked at when `adapted`), `adapting` the user's adapt flag, `adapted` whether `W` was updated on this sample.
    /// Returns true when the weights were rolled back.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn good<W: Weights + ?Sized>(
        &self,
        gs: &mut GuardState,
        w: &mut W,
        u: &[f64],
        j: f64,
        norm2: f64,
        adapting: bool,
        adapted: bool,
        saturated: bool,
    ) -> bool {
        gs.bad_run = 0;
        gs.good_run = gs.good_run.saturating_add(1);
        gs.last_j = j;
        gs.u_good.copy_from_slice(u);
        let mut bits = u32::from(saturated) * flags::SATURATED;
        let mut diverged = adapted && !(norm2 <= self.w_norm2_max);
        if gs.warmup > 0 {
            gs.warmup -= 1;
            if gs.warmup == 0 && gs.probation != Probation::None {
                bits |= self.end_probation(gs, w);
            }
        } else {
            gs.cost_ref = (gs.cost_ref * self.leak).min(gs.cost_fast);
            let high = gs.cost_fast > self.config.cost_ratio * gs.cost_ref;
            gs.high_run = if high {
                gs.high_run.saturating_add(1)
            } else {
                0
            };
            if high && adapting {
                if self.moved(gs, w) {
                    diverged = true;
                } else if gs.high_run >= self.config.cost_settle {
                    // High for long with the weights where they were: the plant or the
                    // disturbance changed. Take the reference afresh.
                    gs.cost_ref = f64::INFINITY;
                    gs.warmup = self.warmup;
                    gs.high_run = 0;
                }
            }
        }
        if diverged {
            self.roll_back(gs, w);
            gs.strike();
            bits |= flags::DIVERGED | flags::ROLLED_BACK;
        }
        if !adapted && adapting && !saturated {
            bits |= flags::RECOVERING;
        }
        gs.since_snapshot += 1;
        if gs.since_snapshot >= self.config.snapshot_every {
            gs.snapshot(w);
        }
        gs.record(bits);
        diverged
    }

    /// The off test, after [`Self::good`] on a good sample whose update estimates a1 without
    /// feedforward (`d`): a1 averaged (over `cost_window`) above `off_ratio` times d
    /// averaged, for `cost_window / 4` samples in a row while adapting, is a runaway
    /// ([`Self::runaway`]). While a1 is above, no snapshot is promoted. The estimate is the
    /// model's: a wrong model of the secondary path (a flipped sign) makes d as wrong as the
    /// gradient, and that is left to the cost test. Returns the bits raised (recorded).
    #[inline]
    pub(crate) fn off_test<W: Weights + ?Sized>(
        &self,
        gs: &mut GuardState,
        w: &mut W,
        a1: &[f64],
        d: &[f64],
        adapting: bool,
    ) -> u32 {
        let (a2, d2): (f64, f64) = (
            a1.iter().map(|v| v * v).sum(),
            d.iter().map(|v| v * v).sum(),
        );
        gs.off_in_range = d.iter().all(|v| v.abs() <= self.a1_max);
        gs.a1_avg += self.alpha * (a2 - gs.a1_avg);
        gs.off_avg += self.alpha * (d2 - gs.off_avg);
        let y2: f64 = a1.iter().zip(d).map(|(a, d)| (a - d) * (a - d)).sum();
        let bits = self.floor_test(gs, w, a2, d2, y2, adapting);
        if bits != 0 {
            gs.raise(bits);
            return bits;
        }
        if gs.off_warmup > 0 {
            gs.off_warmup -= 1;
            return 0;
        }
        let worse = gs.a1_avg > self.config.off_ratio * gs.off_avg;
        if worse {
            gs.window_clean = false;
        }
        gs.worse_run = if worse && adapting {
            gs.worse_run.saturating_add(1)
        } else {
            0
        };
        if gs.worse_run < self.worse_after {
            return 0;
        }
        let bits = self.runaway(gs, w);
        gs.raise(bits);
        bits
    }

    /// The floor test, on every good sample of an update that estimates `d` (see
    /// [`FloorTest`]): a1's power over `floor_window` samples, per unit power of the floor
    /// signals `a0`, above `sqrt(off_ratio)` times the level without feedforward for
    /// `4 cost_window` samples in a row is a runaway that the off test cannot see (the
    /// model's gradient and its estimate `d` are wrong together: a flipped sign, a large
    /// phase error, a plant whose gain changed). The level is `d`'s power per unit `a0`,
    /// measured first over `4 cost_window` samples with the trusted weights (the off test's
    /// warm-up, so that no update runs unwatched), before the
    /// update adapts ([`Self::measuring`]), then followed on the samples where the model's
    /// share of a1 (`a1 - d`) is below a sixteenth of `d` in power, where no model error
    /// can bias it by more than a small factor. The trusted
    /// weights return, the step is halved, the level is measured afresh (the floor may
    /// have changed) and at the second such runaway within `FLOOR_FORGIVE` windows
    /// adaptation stops. Returns the bits (not yet recorded).
    #[inline]
    fn floor_test<W: Weights + ?Sized>(
        &self,
        gs: &mut GuardState,
        w: &mut W,
        a2: f64,
        d2: f64,
        y2: f64,
        adapting: bool,
    ) -> u32 {
        let f = &mut gs.floor;
        let beta = self.floor_beta;
        f.a1 += beta * (a2 - f.a1);
        f.a0 += beta * (f.a0_power - f.a0);
        f.y += self.alpha * (y2 - f.y);
        f.d += self.alpha * (d2 - f.d);
        let small = FLOOR_SHARE * f.y <= f.d;
        if f.measured < self.warmup {
            // The measuring phase: adaptation waits (see `Self::measuring`) with the trusted
            // weights, and d is the level without feedforward the user had before (d = a1
            // exactly when they are zero). A sample counts once the model's share is small
            // (the plant's ring-down after a rollback is over), or after `FLOOR_WAIT`
            // warm-ups (trusted weights that are not zero keep the share large).
            f.waited = f.waited.saturating_add(1);
            if !small && f.waited < FLOOR_WAIT.saturating_mul(self.warmup) {
                return 0;
            }
            f.level_d += d2;
            f.level_a0 += f.a0_power;
            f.measured += 1;
            if f.measured == self.warmup {
                f.level_d /= f64::from(self.warmup);
                f.level_a0 /= f64::from(self.warmup);
            }
        } else if small {
            f.level_d += beta * (d2 - f.level_d);
            f.level_a0 += beta * (f.a0_power - f.level_a0);
        }
        f.quiet = f.quiet.saturating_add(1);
        if f.quiet >= self.floor_forgive {
            f.quiet = 0;
            f.strikes = f.strikes.saturating_sub(1);
        }
        // Where a1 is also above the model's estimate, the off test acts (its rollbacks keep
        // the step that a right model's runaway needs halved, not the adaptation stopped).
        let seen = gs.a1_avg > self.config.off_ratio * gs.off_avg;
        let f = &mut gs.floor;
        let worse = adapting
            && !seen
            && f.measured >= self.warmup
            && f.a1 * f.level_a0 > self.floor_ratio * f.level_d * f.a0;
        f.worse_run = if worse {
            f.worse_run.saturating_add(1)
        } else {
            0
        };
        if f.worse_run < self.floor_after {
            return 0;
        }
        self.floor_runaway(gs, w)
    }

    /// Whether the floor test is still measuring its level (the first `4 cost_window` good
    /// samples after a start, a reset, new trusted weights or a floor-test runaway; never
    /// with `off_ratio` infinite, which turns the test off): an update that estimates a1
    /// without feedforward does not adapt meanwhile.
    #[inline]
    pub(crate) fn measuring(&self, gs: &GuardState) -> bool {
        gs.floor.measured < self.warmup && self.config.off_ratio.is_finite()
    }

    /// A runaway seen by the floor test: the trusted weights, the step halved, the level
    /// measured afresh, adaptation stopped at the second within `FLOOR_FORGIVE` windows.
    #[cold]
    fn floor_runaway<W: Weights + ?Sized>(&self, gs: &mut GuardState, w: &mut W) -> u32 {
        let strikes = gs.floor.strikes.saturating_add(1);
        gs.floor = FloorTest {
            a0_power: gs.floor.a0_power,
            strikes,
            ..FloorTest::default()
        };
        gs.w_good.copy_from_slice(&gs.w_trusted);
        self.roll_back(gs, w);
        gs.strike();
        gs.locked |= strikes >= FLOOR_LOCK;
        self.restart_off_test(gs)
    }

    /// After a runaway: the off test's averages and run start again after a warm-up.
    /// Returns the bits of a runaway.
    #[cold]
    fn restart_off_test(&self, gs: &mut GuardState) -> u32 {
        gs.worse_run = 0;
        gs.a1_avg = 0.0;
        gs.off_avg = 0.0;
        gs.off_warmup = self.warmup;
        flags::DIVERGED | flags::ROLLED_BACK
    }

    /// After the range check of `a1` (`bits`): `a1` out of range for `cost_window / 4`
    /// frames in a row while adapting (`a0` was in range: it is checked first) is a runaway
    /// for every update ([`Self::runaway`]), and the output the bad-data policy holds is
    /// zeroed: it was the runaway's, and holding it would keep a1 out of range. Returns the
    /// bits raised (the rollback's, or 0).
    #[inline]
    pub(crate) fn out_of_range_test<W: Weights + ?Sized>(
        &self,
        gs: &mut GuardState,
        w: &mut W,
        bits: u32,
        adapting: bool,
    ) -> u32 {
        if bits & flags::OUT_OF_RANGE == 0 {
            gs.a1_out_run = 0;
            return 0;
        }
        if !adapting {
            return 0;
        }
        gs.a1_out_run = gs.a1_out_run.saturating_add(1);
        if gs.a1_out_run < self.worse_after {
            return 0;
        }
        gs.a1_out_run = 0;
        let raised = self.runaway(gs, w);
        gs.u_good.fill(0.0);
        raised
    }

    /// The controller made a1 worse than feedforward off, or drove it out of range: the
    /// last good weights (the trusted ones at a second strike before a clean snapshot),
    /// the step halved, the off averages started again. Returns the bits to record.
    #[cold]
    pub(crate) fn runaway<W: Weights + ?Sized>(&self, gs: &mut GuardState, w: &mut W) -> u32 {
        self.roll_back(gs, w);
        gs.strike();
        if gs.off_strikes >= 2 {
            // The last good weights failed too: back to the trusted ones, whose a1 level
            // is taken afresh (the disturbance may have changed meanwhile).
            w.load(&gs.w_trusted);
            gs.w_good.copy_from_slice(&gs.w_trusted);
            gs.w_cand.copy_from_slice(&gs.w_trusted);
        }
        if gs.off_strikes >= LOCK_AFTER {
            gs.locked = true;
        }
        self.restart_off_test(gs)
    }

    /// Whether `w` lies farther than `cost_min_drift ||w_good||` from the last good weights.
    #[cold]
    fn moved<W: Weights + ?Sized>(&self, gs: &GuardState, w: &W) -> bool {
        let (mut d2, mut g2) = (0.0, 0.0);
        for (i, g) in gs.w_good.iter().enumerate() {
            let w = w.at(i);
            d2 += (w - g) * (w - g);
            g2 += g * g;
        }
        !(d2 <= self.drift2 * g2)
    }

    /// Restore the last good weights and suspend adaptation for a probation of one warm-up,
    /// with the cost reference kept: see [`Self::end_probation`].
    #[cold]
    pub(crate) fn roll_back<W: Weights + ?Sized>(&self, gs: &mut GuardState, w: &mut W) {
        w.load(&gs.w_good);
        gs.w_cand.copy_from_slice(&gs.w_good);
        gs.good_run = 0;
        gs.window_clean = false;
        gs.since_snapshot = 0;
        gs.warmup = self.warmup;
        gs.probation = Probation::LastGood;
        // The floor test's averages start again with the restored weights (a runaway caught
        // is not counted twice: during the ring-down of a right model's runaway the off test
        // sees a1 above d, and the floor test leaves it to the off test).
        gs.floor.a1 = 0.0;
        gs.floor.a0 = 0.0;
    }

    /// After a rollback the cost is watched with the restored weights for one warm-up.
    /// Back below the bound: the weights were at fault, adaptation resumes. Still above
    /// with the last good weights: try the trusted ones (last set by the user). Above with
    /// those too: the plant or the disturbance changed, not the weights; the last good
    /// weights return and the reference is taken afresh. Returns the bits to raise.
    #[cold]
    fn end_probation<W: Weights + ?Sized>(&self, gs: &mut GuardState, w: &mut W) -> u32 {
        let high = !(gs.cost_fast <= self.config.cost_ratio * gs.cost_ref);
        match (gs.probation, high) {
            (_, false) => {
                gs.probation = Probation::None;
                0
            }
            (Probation::LastGood, true) => {
                w.load(&gs.w_trusted);
                gs.warmup = self.warmup;
                gs.probation = Probation::Trusted;
                flags::ROLLED_BACK
            }
            (_, true) => {
                w.load(&gs.w_good);
                gs.cost_ref = f64::INFINITY;
                gs.warmup = self.warmup;
                gs.probation = Probation::None;
                flags::ROLLED_BACK
            }
        }
    }

    /// The weight of the control law in the output on this good sample: below 1 while the
    /// output returns from the bad-data policy's value (bumpless resume), else 1.
    #[inline]
    pub(crate) fn resume_scale(&self, gs: &GuardState) -> f64 {
        if gs.resume_left == 0 {
            return 1.0;
        }
        let r = f64::from(self.config.resume_samples);
        (r - f64::from(gs.resume_left) + 1.0) / r
    }

    /// `u = u_from + s (u - u_from)` with `s` of [`Self::resume_scale`], and one step of
    /// the resume counted. Nothing while no resume runs.
    #[inline]
    pub(crate) fn blend(&self, gs: &mut GuardState, u: &mut [f64]) {
        if gs.resume_left == 0 {
            return;
        }
        let s = self.resume_scale(gs);
        for (u, f) in u.iter_mut().zip(&gs.u_from) {
            *u = f + s * (*u - f);
        }
        gs.resume_left -= 1;
    }

    /// One step of the resume counted (the closed loop blends inside its loop solve).
    #[inline]
    pub(crate) fn resumed(&self, gs: &mut GuardState) {
        gs.resume_left = gs.resume_left.saturating_sub(1);
    }

    /// Whether any actuator has a finite limit.
    #[inline]
    pub(crate) fn has_limits(&self) -> bool {
        self.has_limits
    }

    /// Actuator limits, one per actuator (infinity where none).
    pub(crate) fn u_max(&self) -> &[f64] {
        &self.u_max
    }
}

/// Where the guard stands after a rollback.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Probation {
    /// Normal operation.
    None,
    /// Running on the last good weights, adaptation suspended.
    LastGood,
    /// Running on the trusted weights, adaptation suspended.
    Trusted,
}

/// Run-time state of the guard, inside the controller state.
#[derive(Debug, Clone, PartialEq)]
pub struct GuardState {
    faults: u32,
    latched: u32,
    counts: [u64; flags::COUNT],
    /// Last output of a good sample.
    pub(crate) u_good: Vec<f64>,
    /// Last output of the bad-data policy: where a bumpless resume starts.
    pub(crate) u_from: Vec<f64>,
    /// Good samples left in the resume.
    resume_left: u32,
    /// Consecutive bad samples (for the ramp).
    bad_run: u32,
    /// Consecutive good samples since the last fault.
    good_run: u32,
    /// The last good weights, and the candidate promoted at the next clean snapshot.
    pub(crate) w_good: Vec<f64>,
    pub(crate) w_cand: Vec<f64>,
    /// The weights last set by the user (the fallback when the last good ones fail).
    w_trusted: Vec<f64>,
    probation: Probation,
    since_snapshot: u32,
    window_clean: bool,
    cost_fast: f64,
    cost_ref: f64,
    /// Consecutive samples with the averaged cost above the bound.
    high_run: u32,
    warmup: u32,
    warmup_len: u32,
    last_j: f64,
    /// Previous value and repeat count of every sensor channel (`a0` then `a1`).
    prev: Vec<f64>,
    stuck: Vec<u32>,
    samples: u64,
    /// The off test: a1's and the estimate without feedforward's averaged powers, samples
    /// before it is armed, consecutive samples with a1 above, rollbacks since the last
    /// clean snapshot, whether the last estimate was within `a1_max`.
    a1_avg: f64,
    off_avg: f64,
    off_warmup: u32,
    off_warmup_len: u32,
    worse_run: u32,
    off_strikes: u32,
    off_in_range: bool,
    /// The factor on the update's step: halved at each divergence, down to 1/1024.
    step_scale: f64,
    /// Adaptation stopped after `LOCK_AFTER` runaways, until [`Self::reset`] or new
    /// trusted weights.
    locked: bool,
    floor: FloorTest,
    /// Consecutive `a1` frames out of range while adapting.
    a1_out_run: u32,
}

/// The floor test's state (see [`Guard::floor_test`]): a1 judged against the level without
/// feedforward per unit power of the floor signals, a level that a wrong model cannot
/// raise, where the off test compares a1 with the model's own estimate.
#[derive(Debug, Clone, Default, PartialEq)]
struct FloorTest {
    /// `|a0|^2` of the last floor frame (set by the range check).
    a0_power: f64,
    /// `|a1|^2` and `|a0|^2` averaged over `floor_window` samples.
    a1: f64,
    a0: f64,
    /// `|a1 - d|^2` and `|d|^2` averaged over `cost_window` samples.
    y: f64,
    d: f64,
    /// `|d|^2` and `|a0|^2`: summed over the measuring phase (its first `4 cost_window`
    /// samples, counted by `measured`), then averaged over `floor_window` samples on which
    /// the model's share was small.
    level_d: f64,
    level_a0: f64,
    measured: u32,
    /// Samples since the measuring phase began.
    waited: u32,
    /// Consecutive samples above the level, samples since the last strike was forgiven,
    /// strikes.
    worse_run: u32,
    quiet: u32,
    strikes: u32,
}

impl GuardState {
    /// The factor the guard puts on the update's step (1 until the weights diverged).
    pub fn step_scale(&self) -> f64 {
        self.step_scale
    }

    /// Whether adaptation is stopped after repeated runaways (until a reset or new weights).
    pub fn locked(&self) -> bool {
        self.locked
    }

    /// Whether the last estimate of a1 without feedforward lay within `a1_max`: an a1 out
    /// of range is then the controller's doing.
    pub(crate) fn off_in_range(&self) -> bool {
        self.off_in_range
    }

    /// End of a snapshot window: after a clean window (and an armed cost test) the
    /// candidate becomes the last good weights and `w` the next candidate.
    #[cold]
    fn snapshot<W: Weights + ?Sized>(&mut self, w: &W) {
        self.since_snapshot = 0;
        if self.window_clean && self.warmup == 0 && self.probation == Probation::None {
            self.w_good.copy_from_slice(&self.w_cand);
            w.store(&mut self.w_cand);
            self.off_strikes = 0;
        }
        self.window_clean = true;
    }

    /// A divergence: the step halved (down to 1/1024), one more strike since the last
    /// clean snapshot.
    #[cold]
    fn strike(&mut self) {
        self.off_strikes = self.off_strikes.saturating_add(1);
        self.step_scale = (self.step_scale * 0.5).max(MIN_STEP_SCALE);
    }

    /// Raise `bits` on the sample already recorded (counted once per sample).
    #[cold]
    fn raise(&mut self, bits: u32) {
        let new = bits & !self.faults;
        self.faults |= bits;
        self.latched |= bits;
        for (b, c) in self.counts.iter_mut().enumerate() {
            *c += u64::from((new >> b) & 1);
        }
    }

    #[inline]
    fn record(&mut self, bits: u32) {
        self.faults = bits;
        self.latched |= bits;
        self.samples += 1;
        if bits != 0 {
            for (b, c) in self.counts.iter_mut().enumerate() {
                *c += u64::from((bits >> b) & 1);
            }
        }
    }

    /// Fault bits of the last sample ([`flags`]).
    pub fn faults(&self) -> u32 {
        self.faults
    }

    /// Every fault bit raised since the last [`Self::clear_latched`].
    pub fn latched(&self) -> u32 {
        self.latched
    }

    /// Clear the latched bits (the current ones are recomputed every sample).
    pub fn clear_latched(&mut self) {
        self.latched = 0;
    }

    /// Samples on which each flag was raised, indexed by bit, since the state was made.
    pub fn counts(&self) -> &[u64; flags::COUNT] {
        &self.counts
    }

    /// Samples the guard has seen.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// The weights a rollback would restore.
    pub fn last_good_weights(&self) -> &[f64] {
        &self.w_good
    }

    /// The weights last set by the user (what the output is formed with while the floor
    /// test measures, for an update that learns meanwhile).
    pub(crate) fn trusted_weights(&self) -> &[f64] {
        &self.w_trusted
    }

    /// Whether adaptation is suspended by the guard (waiting for good samples).
    pub fn recovering(&self, recover_after: u32) -> bool {
        self.good_run < recover_after || self.probation != Probation::None || self.locked
    }

    /// New trusted weights (set by the user): both snapshots take them.
    pub(crate) fn trust(&mut self, w: &[f64]) {
        self.w_good.copy_from_slice(w);
        self.w_cand.copy_from_slice(w);
        self.w_trusted.copy_from_slice(w);
        self.probation = Probation::None;
        self.locked = false;
        self.off_strikes = 0;
        self.floor = FloorTest::default();
    }

    /// Back to the state after construction, except the snapshots (the last good weights).
    pub(crate) fn reset(&mut self) {
        self.faults = 0;
        self.latched = 0;
        self.counts = [0; flags::COUNT];
        self.u_good.fill(0.0);
        self.u_from.fill(0.0);
        self.resume_left = 0;
        self.bad_run = 0;
        self.good_run = u32::MAX;
        self.since_snapshot = 0;
        self.window_clean = true;
        self.cost_fast = 0.0;
        self.cost_ref = f64::INFINITY;
        self.high_run = 0;
        self.warmup = self.warmup_len;
        self.probation = Probation::None;
        self.last_j = 0.0;
        self.prev.fill(0.0);
        self.stuck.fill(0);
        self.samples = 0;
        self.a1_avg = 0.0;
        self.off_avg = 0.0;
        self.off_warmup = self.off_warmup_len;
        self.worse_run = 0;
        self.off_strikes = 0;
        self.off_in_range = false;
        self.step_scale = 1.0;
        self.locked = false;
        self.floor = FloorTest::default();
        self.a1_out_run = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The off test at its boundary: a1's power exactly `off_ratio` times d's (4: the
    /// averages then stay exactly 4 apart, as scaling by 4 is exact) never trips it; a1 a
    /// little above trips it `cost_window / 4` samples after the warm-up, rolls the weights
    /// back, halves the step, and the eighth runaway without a clean snapshot stops
    /// adaptation until new weights are trusted.
    #[test]
    fn off_test_boundary_rollback_and_lock() {
        let config = GuardConfig {
            cost_window: 8,
            ..GuardConfig::default()
        };
        let g = Guard::new(config, 1).unwrap();
        let mut gs = g.new_state(1, 1, 1, 2);
        gs.trust(&[0.0, 0.0]);
        let mut w = [0.3, -0.2];
        for _ in 0..200 {
            assert_eq!(g.off_test(&mut gs, &mut w[..], &[2.0], &[1.0], true), 0);
        }
        assert_eq!(w, [0.3, -0.2]);
        let (warmup, after) = (g.warmup as usize, g.worse_after as usize);
        let mut tripped = None;
        for k in 0..400 {
            if g.off_test(&mut gs, &mut w[..], &[2.0 * (1.0 + 1e-9)], &[1.0], true) != 0 {
                tripped = Some(k);
                break;
            }
        }
        // armed already: the average crosses at once, so worse_after samples of it
        assert_eq!(tripped, Some(after - 1));
        assert_eq!(w, [0.0, 0.0]); // the last good weights: the trusted zeros
        assert_eq!(gs.step_scale(), 0.5);
        assert!(!gs.locked());
        for strike in 2..=LOCK_AFTER {
            let mut k = 0;
            while g.off_test(&mut gs, &mut w[..], &[3.0], &[1.0], true) == 0 {
                k += 1;
                assert!(k <= warmup + after, "strike {strike} not called");
            }
        }
        assert!(gs.locked() && !g.may_adapt(&gs, false));
        assert_eq!(gs.step_scale(), 0.5f64.powi(LOCK_AFTER as i32));
        gs.trust(&[0.0, 0.0]);
        assert!(!gs.locked());
        // not adapting (frozen by the user): a1 above off is the user's business
        let mut gs = g.new_state(1, 1, 1, 2);
        for _ in 0..400 {
            assert_eq!(g.off_test(&mut gs, &mut w[..], &[3.0], &[1.0], false), 0);
        }
    }

    /// The floor test: the first `4 cost_window` samples measure the level (the update held),
    /// counting only samples where the model's share is small; a1 at `sqrt(off_ratio)` times
    /// that level per unit a0 never trips it, a little above it does once the averages cross,
    /// with a1 and d alike (the off test blind), restoring the trusted weights, halving the
    /// step and measuring again; the second such runaway stops adaptation. Where the off
    /// test sees a1 above d, the floor test leaves it to the off test.
    #[test]
    fn floor_test_measures_first_then_catches_what_the_off_test_cannot() {
        // off_ratio 16: the floor test's bound is its square root, 4, exactly
        let config = GuardConfig {
            cost_window: 8,
            off_ratio: 16.0,
            ..GuardConfig::default()
        };
        let g = Guard::new(config, 1).unwrap();
        let warmup = g.warmup as usize;
        let mut gs = g.new_state(1, 1, 1, 2);
        gs.trust(&[0.0, 0.0]);
        let mut w = [0.3, -0.2];
        let sample = |gs: &mut GuardState, w: &mut [f64; 2], a1: f64, d: f64| {
            assert_eq!(g.check_input(gs, &[2.0], 0), 0); // |a0|^2 = 4
            g.off_test(gs, &mut w[..], &[a1], &[d], true)
        };
        // a large share of the model (a1 - d = -1, d = 2): not counted, held
        for _ in 0..warmup {
            assert_eq!(sample(&mut gs, &mut w, 1.0, 2.0), 0);
        }
        assert!(g.measuring(&gs) && gs.floor.measured == 0);
        // the share gone once its average decays below a sixteenth: counted from then on
        let mut k = 0;
        while g.measuring(&gs) {
            assert_eq!(sample(&mut gs, &mut w, 1.0, 1.0), 0);
            k += 1;
            assert!(k < 4 * warmup);
        }
        assert_eq!(gs.floor.measured as usize, warmup);
        assert_eq!(gs.floor.level_d / gs.floor.level_a0, 0.25);
        // a1 at off_ratio times the level, d twice a1 (a flipped model: d = a1 + S W psi),
        // so that the model's share is large and the level stays: no trip, however long
        for _ in 0..20 * warmup {
            assert_eq!(sample(&mut gs, &mut w, 2.0, 4.0), 0);
        }
        assert_eq!(gs.floor.level_d / gs.floor.level_a0, 0.25);
        assert_eq!(w, [0.3, -0.2]);
        // above: trips once the window's average crosses, the off test blind (a1 < d)
        let mut tripped = None;
        for k in 0..20 * warmup {
            if sample(&mut gs, &mut w, 2.2, 4.4) != 0 {
                tripped = Some(k);
                break;
            }
        }
        assert!(tripped.is_some());
        assert_eq!(w, [0.0, 0.0]); // the trusted weights
        assert_eq!(gs.step_scale(), 0.5);
        assert!(g.measuring(&gs) && !gs.locked() && gs.floor.strikes == 1);
        // measured afresh (the plant rung down: a1 = d = 1 again), then the second runaway
        // stops adaptation
        while g.measuring(&gs) {
            assert_eq!(sample(&mut gs, &mut w, 1.0, 1.0), 0);
        }
        let mut k = 0;
        while sample(&mut gs, &mut w, 4.0, 8.0) == 0 {
            k += 1;
            assert!(k < 20 * warmup, "second floor runaway not called");
        }
        assert!(gs.locked() && !g.may_adapt(&gs, false));
        // a1 and d rising together with no share of the model (the floor got louder): the
        // level follows, nothing trips
        let mut gs = g.new_state(1, 1, 1, 2);
        while g.measuring(&gs) {
            assert_eq!(sample(&mut gs, &mut w, 1.0, 1.0), 0);
        }
        for _ in 0..40 * warmup {
            assert_eq!(sample(&mut gs, &mut w, 3.0, 3.0), 0);
        }
        assert!((gs.floor.level_d / gs.floor.level_a0 - 2.25).abs() < 0.01);
        // where the off test sees a1 above d, it acts, not the floor test
        let mut gs = g.new_state(1, 1, 1, 2);
        while g.measuring(&gs) {
            sample(&mut gs, &mut w, 1.0, 1.0);
        }
        let mut k = 0;
        while sample(&mut gs, &mut w, 5.0, 1.0) == 0 {
            k += 1;
            assert!(k < 20 * warmup);
        }
        assert_eq!(gs.floor.strikes, 0);
        assert_eq!(gs.step_scale(), 0.5);
    }
}
