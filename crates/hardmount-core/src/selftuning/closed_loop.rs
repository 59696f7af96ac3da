//! Closed-loop simulation: the self-tuning controller, skyhook feedback and a plant
//! `[a0; u] -> a1`, with the algebraic loop through `D_u` and `d_fb` solved exactly.

use alloc::{vec, vec::Vec};

use super::feedback::SkyhookFeedback;
use super::loop_kernel::{EachLane, Frames, LaneScratch, Loop, LoopPlant, LoopState};
use super::{copy, gather, guard, n_snapshots, SelfTuningConfig, SelfTuningState, SsMatrices};
use crate::input_lags::{InputLags, InputLagsState};
use crate::simd::{self, Arith, Kernel};
use crate::{block_diagonal::Panels, linalg, BlockDiagonal, ConfigError, StateSpaceState};

/// Validated controller plus plant (P1 and P2 of eq. (7), discretized, inputs
/// `[a0 (n_floor); u (n_act)]`, outputs `a1 (n_sens)`), with the loop inverse built once.
///
/// The plant may read past inputs through delay lines ([`InputLags`]): its state-space
/// inputs are then `[a0 (n_floor); taps (n_taps); u (n_act)]`, tap `m` being input
/// `taps[m].0` of `[a0; u]` delayed by `taps[m].1 >= 1` samples.
#[derive(Debug, Clone, PartialEq)]
pub struct ClosedLoopConfig {
    controller: SelfTuningConfig,
    plant: BlockDiagonal,
    n_floor: usize,
    lags: InputLags,
    /// `n_floor + n_taps`: the plant inputs known before `u(k)` is.
    n_known: usize,
    /// `D_u`, the plant feedthrough from `u`, column-major `n_sens x n_act`.
    d_u: Vec<f64>,
    /// `D_u` in panels, for `y += D_u u`.
    d_u_panels: Panels,
    /// `(I + d_fb D_u fb_gain)^-1` in panels; `None` when the loop has no direct path.
    loop_inv: Option<Panels>,
}

/// Measured-signal faults for [`ClosedLoopConfig::run_with`], each channel-major
/// (channels x N) and optional.
#[derive(Debug, Clone, Copy, Default)]
pub struct Injection<'a> {
    /// Sensor noise added to the measured `a0` (`n_ref x N`); a NaN or infinity in it makes
    /// that measurement non-finite.
    pub n0: Option<&'a [f64]>,
    /// Sensor noise added to the measured `a1` (`n_sens x N`), likewise.
    pub n1: Option<&'a [f64]>,
    /// Replaces the measured `a0` where finite (a stuck or wrong sensor); NaN: no override.
    pub a0_override: Option<&'a [f64]>,
    /// Replaces the measured `a1` where finite; NaN: no override.
    pub a1_override: Option<&'a [f64]>,
}

/// Optional records of [`ClosedLoopConfig::run_with`]; `None` records nothing.
#[derive(Debug, Default)]
pub struct Record<'a> {
    /// `u(k)` given to the plant (`n_act x N`).
    pub u: Option<&'a mut [f64]>,
    /// The measured `a1m(k)` the controller saw (`n_sens x N`).
    pub a1m: Option<&'a mut [f64]>,
    /// The fault bits of every sample (`N`).
    pub faults: Option<&'a mut [u32]>,
    /// Running maximum of `|u_i|` (`n_act`): each entry is raised, never lowered.
    pub u_max_abs: Option<&'a mut [f64]>,
}

/// Statistics of one [`ClosedLoopConfig::run_with`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RunStats {
    /// Samples on which some `u_i` given to the plant was not finite (the guard keeps it 0).
    pub nonfinite_u: u64,
}

/// Everything [`ClosedLoopConfig::run_collected`] returns, allocated at the sizes of its run.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RunOutput {
    /// The normalized cost per sample (`N`).
    pub j: Vec<f64>,
    /// The weight snapshots (`n_snapshots(N, decimate) x n_weights`).
    pub w_hist: Vec<f64>,
    /// The largest `|u_i|` given to the plant, per actuator (`n_act`).
    pub u_max_abs: Vec<f64>,
    /// With `record`: `u` given to the plant (`n_act x N`); else empty.
    pub u: Vec<f64>,
    /// With `record`: the measured `a1` (`n_sens x N`); else empty.
    pub a1m: Vec<f64>,
    /// With `record`: the fault bits of each sample (`N`); else empty.
    pub fault_mask: Vec<u32>,
    /// Samples on which each fault flag was raised in this run.
    pub fault_counts: [u64; guard::flags::COUNT],
    /// What the run counted.
    pub stats: RunStats,
}

/// Controller state, plant state and the per-sample scratch of one closed loop.
#[derive(Debug, Clone, PartialEq)]
pub struct ClosedLoopState {
    controller: SelfTuningState,
    /// The weights it started from: [`ClosedLoopState::reset`] returns to them.
    w0: Vec<f64>,
    plant: StateSpaceState,
    lags: InputLagsState,
    fr: Frames<f64>,
    ls: LaneScratch,
}

impl ClosedLoopState {
    /// The controller's state: weights, adapt flag, filter states.
    pub fn controller(&self) -> &SelfTuningState {
        &self.controller
    }

    /// Mutable controller state, e.g. to set weights or freeze between runs.
    pub fn controller_mut(&mut self) -> &mut SelfTuningState {
        &mut self.controller
    }

    /// The plant state.
    pub fn plant(&self) -> &StateSpaceState {
        &self.plant
    }

    /// True `a1(k)` of the last sample.
    pub fn a1(&self) -> &[f64] {
        &self.fr.a1
    }

    /// Measured `a0m(k)` of the last sample, as the controller saw it.
    pub fn a0m(&self) -> &[f64] {
        &self.fr.a0m
    }

    /// Measured `a1m(k)` of the last sample, as the controller saw it.
    pub fn a1m(&self) -> &[f64] {
        &self.fr.a1m
    }

    /// `u(k)` of the last sample, the actuator input given to the plant.
    pub fn u(&self) -> &[f64] {
        let na = self.fr.t.len();
        &self.fr.plant_in[self.fr.plant_in.len() - na..]
    }

    /// Back to how it started: the plant and every controller filter state zeroed, the
    /// weights back to the initial ones; the adapt flag is kept.
    pub fn reset(&mut self) {
        self.controller.reset();
        // Length and finiteness were checked when the state was made.
        let _ = self.controller.set_weights(&self.w0);
        self.plant.reset();
        self.plant.scratch.fill(0.0);
        self.lags.reset();
        self.fr.reset(f64::INFINITY);
    }
}

impl ClosedLoopConfig {
    /// Combine `controller` with the plant `[a0 (n_ref); u (n_act)] -> a1 (n_sens)` (the
    /// controller measures the floor signals the plant is driven by): a block-diagonal
    /// stable plant `A`, and an invertible loop `I + d_fb D_u fb_gain`.
    pub fn new(controller: SelfTuningConfig, plant: SsMatrices<'_>) -> Result<Self, ConfigError> {
        Self::with_lags(controller, plant, &[])
    }

    /// [`Self::new`] for a plant that also reads past inputs: `lags` are flat pairs
    /// `[input, lag, ...]` ([`InputLags::new`]) and the plant's inputs are
    /// `[a0 (n_floor); taps (lags.len() / 2); u (n_act)]`.
    pub fn with_lags(
        controller: SelfTuningConfig,
        plant: SsMatrices<'_>,
        lags: &[usize],
    ) -> Result<Self, ConfigError> {
        let n_floor = controller.dims.n_ref;
        let (ns, na) = (controller.dims.n_sens, controller.dims.n_act);
        let lags = InputLags::new(n_floor + na, lags)?;
        let n_known = n_floor + lags.n_taps();
        let p = plant;
        let plant = BlockDiagonal::new(p.n_states, n_known + na, ns, p.a, p.b, p.c, p.d).map_err(
            ConfigError::matrices(["plant_a", "plant_b", "plant_c", "plant_d"]),
        )?;
        let d_u: Vec<f64> = (n_known..n_known + na)
            .flat_map(|l| plant.d_column(l).iter().copied())
            .collect();
        let loop_inv = match controller.feedback() {
            Some(fb) if fb.d_fb != 0.0 && d_u.iter().any(|&v| v != 0.0) => {
                // M = I + d_fb D_u G, row-major.
                let mut m = vec![0.0; ns * ns];
                for i in 0..ns {
                    for j in 0..ns {
                        let dg: f64 = (0..na).map(|l| d_u[l * ns + i] * fb.gain[l * ns + j]).sum();
                        m[i * ns + j] = f64::from(i == j) + fb.d_fb * dg;
                    }
                }
                let inv = linalg::invert(ns, &m)
                    .map_err(|(step, pivot)| ConfigError::SingularLoop { step, pivot })?;
                Some(Panels::new(ns, ns, &inv))
            }
            _ => None,
        };
        Ok(Self {
            controller,
            plant,
            n_floor,
            lags,
            n_known,
            d_u_panels: Panels::from_columns(ns, na, &d_u),
            d_u,
            loop_inv,
        })
    }

    /// The controller.
    pub fn controller(&self) -> &SelfTuningConfig {
        &self.controller
    }

    /// The plant.
    pub fn plant(&self) -> &BlockDiagonal {
        &self.plant
    }

    /// Whether `u` feeds through to `a1` in the same sample (`d_fb D_u != 0`), so that each
    /// sample solves the loop with the inverse built here.
    pub fn has_algebraic_loop(&self) -> bool {
        self.loop_inv.is_some()
    }

    /// Floor channels driving the plant: the controller's `n_ref`.
    pub fn n_floor(&self) -> usize {
        self.n_floor
    }

    /// The plant's delay lines.
    pub fn lags(&self) -> &InputLags {
        &self.lags
    }

    /// The same loop around another plant with as many states and the same delay lines
    /// (e.g. a step change of the plant's parameters mid-run): a [`ClosedLoopState`] of
    /// `self` runs on the result as it is, the plant state carried over in the new plant's
    /// coordinates.
    pub fn with_plant(&self, plant: SsMatrices<'_>) -> Result<Self, ConfigError> {
        if plant.n_states != self.plant.n_states() {
            return Err(ConfigError::Size {
                what: "plant_a",
                expected: self.plant.n_states() * self.plant.n_states(),
                got: plant.a.len(),
            });
        }
        let flat: Vec<usize> = self.lags.taps().iter().flat_map(|&(i, l)| [i, l]).collect();
        Self::with_lags(self.controller.clone(), plant, &flat)
    }

    /// Zero states, `w = 0`, adapting.
    pub fn new_state(&self) -> ClosedLoopState {
        let c = &self.controller;
        let (nf, ns, na) = (self.n_floor, c.dims.n_sens, c.dims.n_act);
        ClosedLoopState {
            controller: c.new_state(),
            w0: vec![0.0; c.n_weights()],
            plant: self.plant.new_state(),
            lags: self.lags.new_state(),
            fr: Frames::new(nf, c.dims.n_ref, ns, na, self.n_known + na, f64::INFINITY),
            ls: LaneScratch::new(c.dims.n_ref, ns, na, 1),
        }
    }

    /// Zero states starting from a controller's weights and adapt flag (`controller` must
    /// be a state of this loop's controller configuration); they are the initial weights.
    pub fn state_from(&self, controller: &SelfTuningState) -> Result<ClosedLoopState, ConfigError> {
        let mut st = self.new_state();
        st.controller.set_weights(controller.weights())?;
        st.w0.copy_from_slice(controller.weights());
        if !controller.is_adapting() {
            st.controller.freeze();
        }
        Ok(st)
    }

    /// One closed-loop sample from the true floor motion `a0(k)` and optional sensor noises
    /// `n0(k)` (`n_ref`) and `n1(k)` (`n_sens`), zero when `None`; returns `J(k)`.
    pub fn step(
        &self,
        state: &mut ClosedLoopState,
        a0: &[f64],
        n0: Option<&[f64]>,
        n1: Option<&[f64]>,
    ) -> f64 {
        debug_assert_eq!(a0.len(), self.n_floor);
        let s = &mut state.fr;
        copy(&mut s.a0, a0);
        match n0 {
            Some(n0) => copy(&mut s.n0, n0),
            None => s.n0.fill(0.0),
        }
        match n1 {
            Some(n1) => copy(&mut s.n1, n1),
            None => s.n1.fill(0.0),
        }
        s.o0.fill(f64::INFINITY);
        s.o1.fill(f64::INFINITY);
        s.overrides = false;
        struct Sample<'a>(&'a ClosedLoopConfig, &'a mut ClosedLoopState);
        impl Kernel for Sample<'_> {
            type Output = f64;
            #[inline(always)]
            fn run<A: Arith>(self, a: A) -> f64 {
                self.0.sample(a, self.1)
            }
        }
        simd::dispatch(Sample(self, state))
    }

    /// One sample from the frames in `state.fr`: the order of docs/kernel.md, guarded
    /// (docs/guard-rails.md), as [`super::loop_kernel`] runs it for one loop and for lanes.
    #[inline(always)]
    fn sample<A: Arith>(&self, a: A, state: &mut ClosedLoopState) -> f64 {
        let lp = Loop {
            plant: self,
            controller: &self.controller,
            lags: &self.lags,
            n_known: self.n_known,
        };
        let mut st = LoopState::<Self> {
            plant: &mut state.plant,
            lags: &mut state.lags,
            fr: &mut state.fr,
            ls: &mut state.ls,
        };
        let mut j = [0.0];
        let mut ctrl = EachLane(core::slice::from_mut(&mut state.controller));
        lp.sample(a, &mut ctrl, &mut st, &mut j);
        j[0]
    }

    /// [`Self::run_with`] with its outputs allocated here, for `a0` (`n_floor x N`): the
    /// record (`u`, `a1m`, the fault bits) only when `record`, `u_max_abs` always.
    pub fn run_collected(
        &self,
        state: &mut ClosedLoopState,
        a0: &[f64],
        inj: &Injection<'_>,
        decimate: usize,
        record: bool,
    ) -> Result<RunOutput, ConfigError> {
        let c = &self.controller;
        let n = a0.len() / self.n_floor.max(1);
        let (ns, na) = (c.dims.n_sens, c.dims.n_act);
        let rec_n = if record { n } else { 0 };
        let before = *state.controller.guard().counts();
        let mut out = RunOutput {
            j: vec![0.0; n],
            w_hist: vec![0.0; n_snapshots(n, decimate) * c.n_weights()],
            u_max_abs: vec![0.0; na],
            u: vec![0.0; na * rec_n],
            a1m: vec![0.0; ns * rec_n],
            fault_mask: vec![0; rec_n],
            ..RunOutput::default()
        };
        let mut rec = Record {
            u: record.then_some(&mut out.u[..]),
            a1m: record.then_some(&mut out.a1m[..]),
            faults: record.then_some(&mut out.fault_mask[..]),
            u_max_abs: Some(&mut out.u_max_abs),
        };
        out.stats = self.run_with(
            state,
            a0,
            inj,
            &mut out.j,
            &mut out.w_hist,
            decimate,
            &mut rec,
        )?;
        for ((d, a), b) in out
            .fault_counts
            .iter_mut()
            .zip(state.controller.guard().counts())
            .zip(&before)
        {
            *d = a - b;
        }
        Ok(out)
    }

    /// [`Self::step`] over a block: `a0` (`n_floor x N`), `n0` (`n_ref x N`), `n1`
    /// (`n_sens x N`) channel-major, `j_out` (`N`). When `decimate > 0`, `w` is copied into
    /// row `s` of `w_out` (`n_snapshots(N, decimate) x n_weights`) after the update of sample
    /// `k` whenever `(k + 1) % decimate == 0`, `k` counted from the start of this call, so
    /// chunks whose lengths are multiples of `decimate` concatenate to the history of one
    /// long run. The state carries over between calls. Sizes are checked before the loop.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &self,
        state: &mut ClosedLoopState,
        a0: &[f64],
        n0: Option<&[f64]>,
        n1: Option<&[f64]>,
        j_out: &mut [f64],
        w_out: &mut [f64],
        decimate: usize,
    ) -> Result<(), ConfigError> {
        let inj = Injection {
            n0,
            n1,
            ..Injection::default()
        };
        self.run_with(
            state,
            a0,
            &inj,
            j_out,
            w_out,
            decimate,
            &mut Record::default(),
        )
        .map(|_| ())
    }

    /// [`Self::run`] with measured-signal faults injected (`inj`) and optional per-sample
    /// records (`rec`); returns the run's statistics. Every array is channel-major
    /// (channels x N) like `a0`; sizes are checked before the loop.
    #[allow(clippy::too_many_arguments)]
    pub fn run_with(
        &self,
        state: &mut ClosedLoopState,
        a0: &[f64],
        inj: &Injection<'_>,
        j_out: &mut [f64],
        w_out: &mut [f64],
        decimate: usize,
        rec: &mut Record<'_>,
    ) -> Result<RunStats, ConfigError> {
        let n_samples = j_out.len();
        let c = &self.controller;
        let (nr, ns, na) = (c.dims.n_ref, c.dims.n_sens, c.dims.n_act);
        let nw = c.n_weights();
        let opt = |x: Option<&[f64]>, rows: usize| x.map_or(rows * n_samples, <[f64]>::len);
        let opt_mut =
            |x: &Option<&mut [f64]>, rows: usize| x.as_ref().map_or(rows * n_samples, |v| v.len());
        for (what, expected, got) in [
            ("a0", self.n_floor * n_samples, a0.len()),
            ("n0", nr * n_samples, opt(inj.n0, nr)),
            ("n1", ns * n_samples, opt(inj.n1, ns)),
            ("a0_override", nr * n_samples, opt(inj.a0_override, nr)),
            ("a1_override", ns * n_samples, opt(inj.a1_override, ns)),
            ("w_hist", n_snapshots(n_samples, decimate) * nw, w_out.len()),
            ("u", na * n_samples, opt_mut(&rec.u, na)),
            ("a1m", ns * n_samples, opt_mut(&rec.a1m, ns)),
            (
                "faults",
                n_samples,
                rec.faults.as_ref().map_or(n_samples, |v| v.len()),
            ),
            (
                "u_max_abs",
                na,
                rec.u_max_abs.as_ref().map_or(na, |v| v.len()),
            ),
        ] {
            if expected != got {
                return Err(ConfigError::Size {
                    what,
                    expected,
                    got,
                });
            }
        }
        check_floor_signal(a0, n_samples)?;
        if n_samples == 0 {
            return Ok(RunStats::default());
        }
        let s = &mut state.fr;
        s.n0.fill(0.0);
        s.n1.fill(0.0);
        s.o0.fill(f64::INFINITY);
        s.o1.fill(f64::INFINITY);
        s.overrides = inj.a0_override.is_some() || inj.a1_override.is_some();
        struct Loop<'a, 'b, 'c> {
            c: &'a ClosedLoopConfig,
            state: &'a mut ClosedLoopState,
            a0: &'a [f64],
            inj: &'a Injection<'b>,
            j_out: &'a mut [f64],
            w_out: &'a mut [f64],
            decimate: usize,
            rec: &'a mut Record<'c>,
        }
        impl Kernel for Loop<'_, '_, '_> {
            type Output = RunStats;
            #[inline(always)]
            fn run<A: Arith>(self, a: A) -> RunStats {
                let Loop {
                    c,
                    state,
                    a0,
                    inj,
                    j_out,
                    w_out,
                    decimate,
                    rec,
                } = self;
                c.run_loop(a, state, a0, inj, j_out, w_out, decimate, rec)
            }
        }
        // One dispatch for the whole run.
        Ok(simd::dispatch(Loop {
            c: self,
            state,
            a0,
            inj,
            j_out,
            w_out,
            decimate,
            rec,
        }))
    }

    /// The sample loop of [`Self::run_with`], sizes checked.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    pub(crate) fn run_loop<A: Arith>(
        &self,
        a: A,
        state: &mut ClosedLoopState,
        a0: &[f64],
        inj: &Injection<'_>,
        j_out: &mut [f64],
        w_out: &mut [f64],
        decimate: usize,
        rec: &mut Record<'_>,
    ) -> RunStats {
        let n_samples = j_out.len();
        let mut stats = RunStats::default();
        let mut snaps = w_out.chunks_exact_mut(self.controller.n_weights());
        for (k, j) in j_out.iter_mut().enumerate() {
            let s = &mut state.fr;
            gather(a0, n_samples, k, &mut s.a0);
            for (src, dst) in [
                (inj.n0, &mut s.n0),
                (inj.n1, &mut s.n1),
                (inj.a0_override, &mut s.o0),
                (inj.a1_override, &mut s.o1),
            ] {
                if let Some(src) = src {
                    gather(src, n_samples, k, dst);
                }
            }
            *j = self.sample(a, state);
            let u = state.u();
            if u.iter().any(|v| !v.is_finite()) {
                stats.nonfinite_u += 1;
            }
            if let Some(peak) = rec.u_max_abs.as_deref_mut() {
                for (p, u) in peak.iter_mut().zip(u) {
                    *p = p.max(u.abs());
                }
            }
            if let Some(out) = rec.u.as_deref_mut() {
                for (v, row) in u.iter().zip(out.chunks_exact_mut(n_samples)) {
                    row[k] = *v;
                }
            }
            if let Some(out) = rec.a1m.as_deref_mut() {
                for (v, row) in state.fr.a1m.iter().zip(out.chunks_exact_mut(n_samples)) {
                    row[k] = *v;
                }
            }
            if let Some(out) = rec.faults.as_deref_mut() {
                out[k] = state.controller.faults();
            }
            if decimate != 0 && (k + 1) % decimate == 0 {
                if let Some(s) = snaps.next() {
                    s.copy_from_slice(&state.controller.w);
                }
            }
        }
        stats
    }

    /// Multiply-adds per closed-loop sample as implemented: the controller without its
    /// feedback output, the plant, the feedback free output and the loop solve.
    pub fn macs_per_sample(&self) -> usize {
        let c = &self.controller;
        let (nr, ns, na) = (c.dims.n_ref, c.dims.n_sens, c.dims.n_act);
        let ctrl = c.macs_per_sample() - c.feedback().map_or(0, |f| f.macs(ns, na));
        let loop_ = match c.feedback() {
            Some(fb) => {
                let bank = 5 * fb.cascade.len() * ns;
                // free output + bank update, f0 + d n1, G (two), D_u, inverse, f0 + d a1m.
                bank + bank
                    + ns
                    + 2 * na * ns
                    + ns * na
                    + self.loop_inv.as_ref().map_or(0, |_| ns * ns)
                    + ns
            }
            None => ns * na,
        };
        ctrl + self.plant.macs_per_sample() + loop_ + nr
    }
}

/// One loop: values `f64`, the plant in its block-diagonal form, `D_u` and the loop inverse
/// in panels.
impl LoopPlant for ClosedLoopConfig {
    type V = f64;
    type State = StateSpaceState;
    const W: usize = 1;

    #[inline(always)]
    fn get(v: &f64, _: usize) -> f64 {
        *v
    }
    #[inline(always)]
    fn put(v: &mut f64, _: usize, x: f64) {
        *v = x;
    }
    #[inline(always)]
    fn view<'a>(v: &'a [f64], _: usize, _: &'a mut [f64]) -> &'a [f64] {
        v
    }
    #[inline(always)]
    fn view_mut<'a>(v: &'a mut [f64], _: usize, _: &'a mut [f64]) -> &'a mut [f64] {
        v
    }
    #[inline(always)]
    fn scatter(_: &mut [f64], _: usize, _: &[f64]) {}
    #[inline(always)]
    fn set_lane(v: &mut [f64], _: usize, src: &[f64]) {
        v.copy_from_slice(src);
    }
    #[inline(always)]
    fn u_ff<'a>(_: &'a [f64], cs: &'a [SelfTuningState]) -> &'a [f64] {
        cs[0].u_ff()
    }
    #[inline(always)]
    fn madd<A: Arith>(a: A, c: f64, x: f64, acc: f64) -> f64 {
        a.mul_add(c, x, acc)
    }
    #[inline(always)]
    fn add(x: f64, y: f64) -> f64 {
        x + y
    }
    #[inline(always)]
    fn free_output<A: Arith>(&self, a: A, st: &StateSpaceState, u_head: &[f64], y: &mut [f64]) {
        self.plant.free_output_with(a, st, u_head, y);
    }
    #[inline(always)]
    fn update<A: Arith>(&self, a: A, st: &mut StateSpaceState, u: &[f64]) {
        self.plant.update_with(a, st, u);
    }
    #[inline(always)]
    fn du_add_mul<A: Arith>(&self, a: A, u: &[f64], y: &mut [f64]) {
        self.d_u_panels.add_mul(a, u, y);
    }
    #[inline(always)]
    fn du_add_mul_lane<A: Arith>(&self, a: A, _: usize, u: &[f64], y: &mut [f64]) {
        self.d_u_panels.add_mul(a, u, y);
    }
    #[inline(always)]
    fn du(&self, _: usize, i: usize, j: usize) -> f64 {
        self.d_u[j * self.controller.dims.n_sens + i]
    }
    #[inline(always)]
    fn loop_inverse<A: Arith>(&self, a: A, y: &[f64], a1: &mut [f64]) -> bool {
        match &self.loop_inv {
            Some(inv) => {
                a1.fill(0.0);
                inv.add_mul(a, y, a1);
                true
            }
            None => false,
        }
    }
    #[inline(always)]
    fn gain_sub<A: Arith>(&self, a: A, fb: &SkyhookFeedback, m: &[f64], t: &mut [f64]) {
        fb.neg_gain.add_mul(a, m, t);
    }
}

/// Refuse a non-finite sample of the true floor motion `a0` (channels x `n_samples`,
/// channel-major): it would poison the plant's state, which no guard protects.
pub(crate) fn check_floor_signal(a0: &[f64], n_samples: usize) -> Result<(), ConfigError> {
    match crate::first_non_finite(a0) {
        Some(i) => Err(ConfigError::NonFiniteSample {
            what: "a0",
            channel: i / n_samples.max(1),
            sample: i % n_samples.max(1),
        }),
        None => Ok(()),
    }
}
