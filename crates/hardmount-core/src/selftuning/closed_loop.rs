//! Closed-loop simulation: the self-tuning controller, skyhook feedback and a plant
//! `[a0; u] -> a1`, with the algebraic loop through `D_u` and `d_fb` solved exactly.

use alloc::{vec, vec::Vec};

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
    s: Scratch,
}

#[derive(Debug, Clone, PartialEq)]
struct Scratch {
    /// Frames of `a0(k)` (`n_floor`), `n0(k)` (`n_ref`), `n1(k)` (`n_sens`).
    a0: Vec<f64>,
    n0: Vec<f64>,
    n1: Vec<f64>,
    /// Overrides of the measured `a0`, `a1` (non-finite: none; infinity when unset) (`n_ref`, `n_sens`).
    o0: Vec<f64>,
    o1: Vec<f64>,
    /// Measured `a0m`: the override where finite, else `a0 + n0`.
    a0m: Vec<f64>,
    /// Plant free output `y0 = C x + D_a0 a0` (`n_sens`).
    y0: Vec<f64>,
    /// `y0 + D_u t` (`n_sens`).
    y: Vec<f64>,
    /// Feedback bank free output `f0`, then `f0 + d_fb (.)` (`n_sens`).
    f0: Vec<f64>,
    /// `u_FF - fb_gain (f0 + d_fb n1)`, after a general solve the control law
    /// `u_FF - fb_gain (f0 + d_fb a1m)` (`n_act`).
    t: Vec<f64>,
    /// True and measured platform acceleration (`n_sens`).
    a1: Vec<f64>,
    a1m: Vec<f64>,
    /// Plant input `[a0(k); taps(k); u(k)]`.
    plant_in: Vec<f64>,
    /// The general loop solve: which `u` are fixed (clamped) and to what, the matrix and
    /// right-hand side.
    fixed: Vec<bool>,
    uc: Vec<f64>,
    mat: Vec<f64>,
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
        &self.s.a1
    }

    /// Measured `a0m(k)` of the last sample, as the controller saw it.
    pub fn a0m(&self) -> &[f64] {
        &self.s.a0m
    }

    /// Measured `a1m(k)` of the last sample, as the controller saw it.
    pub fn a1m(&self) -> &[f64] {
        &self.s.a1m
    }

    /// `u(k)` of the last sample, the actuator input given to the plant.
    pub fn u(&self) -> &[f64] {
        let na = self.s.t.len();
        &self.s.plant_in[self.s.plant_in.len() - na..]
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
        let s = &mut self.s;
        for v in [
            &mut s.a0,
            &mut s.n0,
            &mut s.n1,
            &mut s.a0m,
            &mut s.y0,
            &mut s.y,
            &mut s.f0,
            &mut s.t,
            &mut s.a1,
            &mut s.a1m,
            &mut s.plant_in,
            &mut s.uc,
            &mut s.mat,
        ] {
            v.fill(0.0);
        }
        s.o0.fill(f64::INFINITY);
        s.o1.fill(f64::INFINITY);
        s.fixed.fill(false);
    }
}

/// The measured signal: the override where it is finite, else the true value plus noise.
#[inline(always)]
fn measured(m: &mut [f64], over: &[f64], truth: &[f64], noise: &[f64]) {
    for (((m, o), a), n) in m.iter_mut().zip(over).zip(truth).zip(noise) {
        *m = if o.is_finite() { *o } else { a + n };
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
            s: Scratch {
                a0: vec![0.0; nf],
                n0: vec![0.0; c.dims.n_ref],
                n1: vec![0.0; ns],
                o0: vec![f64::INFINITY; c.dims.n_ref],
                o1: vec![f64::INFINITY; ns],
                a0m: vec![0.0; c.dims.n_ref],
                y0: vec![0.0; ns],
                y: vec![0.0; ns],
                f0: vec![0.0; ns],
                t: vec![0.0; na],
                a1: vec![0.0; ns],
                a1m: vec![0.0; ns],
                plant_in: vec![0.0; self.n_known + na],
                fixed: vec![false; na],
                uc: vec![0.0; na],
                mat: vec![0.0; ns * ns],
            },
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
        let s = &mut state.s;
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

    /// The sample order of docs/kernel.md, guarded (docs/guard-rails.md), from the frames in
    /// `state.s`:
    /// 1. `a0m` (override or `a0 + n0`) checked; the controller's feedforward gives `u_FF`;
    /// 2. plant free output `y0 = C x + D_a0 a0`, feedback bank free output `f0`;
    /// 3. the loop solved for `a1`, `a1m` (override or `a1 + n1`) and `u`; `a1m` checked;
    ///    `u` clamped, the loop solved again with the clamped channels fixed;
    /// 4. the controller's update with `a1m`, and the feedback bank advanced with `a1m`;
    /// 5. plant update with `[a0; taps; u]`, and `[a0; u]` into the delay lines.
    ///
    /// A bad `a0m` or `a1m` makes `u` the bad-data policy's output and `a1 = y0 + D_u u`.
    #[inline(always)]
    fn sample<A: Arith>(&self, a: A, state: &mut ClosedLoopState) -> f64 {
        let c = &self.controller;
        let ClosedLoopState {
            controller: cs,
            plant: ps,
            lags,
            s,
            ..
        } = state;
        let (nf, nk) = (self.n_floor, self.n_known);
        measured(&mut s.a0m, &s.o0, &s.a0, &s.n0);
        s.plant_in[..nf].copy_from_slice(&s.a0);
        self.lags.read(lags, &mut s.plant_in[nf..nk]);
        self.plant
            .free_output_with(a, ps, &s.plant_in[..nk], &mut s.y0);
        let mut bad = c.feedforward_with(a, cs, &s.a0m);
        let overridden = s.o1.iter().any(|o| o.is_finite());
        if bad == 0 {
            s.fixed.fill(false);
            let scale = c.guard.resume_scale(&cs.guard);
            self.solve(a, cs, s, scale, overridden || scale != 1.0);
            bad = c.check_measurement(cs, &s.a1m);
        }
        let j = if bad != 0 {
            let j = c.hold(cs, bad, &mut s.plant_in[nk..]);
            self.open_response(a, s);
            j
        } else {
            self.good_sample(a, cs, s, overridden)
        };
        self.plant.update_with(a, ps, &s.plant_in);
        self.lags.push(lags, &s.a0, &s.plant_in[nk..]);
        j
    }

    /// Steps 3-4 of [`Self::sample`] after a good `a1m`: limits, update, feedback bank.
    #[inline(always)]
    fn good_sample<A: Arith>(
        &self,
        a: A,
        cs: &mut SelfTuningState,
        s: &mut Scratch,
        overridden: bool,
    ) -> f64 {
        let c = &self.controller;
        let g = &c.guard;
        let nk = self.n_known;
        let scale = g.resume_scale(&cs.guard);
        // Clamp: fix the channels whose output exceeds its limit at the limit, solve the
        // loop again, and repeat until the set of fixed channels and their values settle
        // (the output `s.t` is then within limits on every free channel). Bounded, as a
        // pathological loop could cycle; the last solve stands.
        let mut saturated = false;
        let passes = if g.has_limits() {
            2 * c.dims.n_act + 2
        } else {
            0
        };
        for _ in 0..passes {
            let mut changed = false;
            for (((&v, &m), f), uc) in
                s.t.iter()
                    .zip(g.u_max())
                    .zip(s.fixed.iter_mut())
                    .zip(s.uc.iter_mut())
            {
                let fix = v.abs() > m;
                let val = if fix { v.clamp(-m, m) } else { 0.0 };
                changed |= fix != *f || (fix && val != *uc);
                (*f, *uc) = (fix, val);
            }
            if !changed {
                break;
            }
            saturated = s.fixed.iter().any(|&f| f);
            self.solve(a, cs, s, scale, overridden || saturated || scale != 1.0);
        }
        g.resumed(&mut cs.guard);
        let u = &mut s.plant_in[nk..];
        let j = c.adapt_with(a, cs, &s.a1m, u, saturated);
        if cs.guard.faults() & guard::flags::NONFINITE_OUTPUT != 0 {
            // `u` is the policy's output now: the plant answers to it.
            self.open_response(a, s);
            return j;
        }
        if let Some(fb) = c.feedback() {
            fb.cascade.update_interleaved_with(a, &mut cs.fb, &s.a1m);
        }
        j
    }

    /// The loop of docs/kernel.md: with `F` the free actuators (not in `s.fixed`, which are
    /// held at `s.uc`), `P` the sensors without an override in `s.o1`, `s` the weight of the
    /// control law in a bumpless resume (1 otherwise) and `u_from` where the resume started,
    /// `u = F (s (u_FF - G (f0 + d a1m)) + (1 - s) u_from) + (I - F) uc` and
    /// `(I + s d D_u F G P) a1 = y0 + D_u (F (s (u_FF - G (f0 + d m0)) + (1 - s) u_from)
    /// + (I - F) uc)`, `m0` the override where given, else `n1`. With everything free, no
    /// override and `s = 1` the inverse built once solves it; otherwise elimination in place
    /// (a numerically singular system falls back to `a1 = ` the right-hand side). `general`
    /// says which: some actuator fixed, some sensor overridden or `s < 1`.
    #[inline(always)]
    fn solve<A: Arith>(
        &self,
        a: A,
        cs: &SelfTuningState,
        s: &mut Scratch,
        scale: f64,
        general: bool,
    ) {
        let c = &self.controller;
        let (ns, na) = (c.dims.n_sens, c.dims.n_act);
        let fb = c.feedback();
        let d = fb.map_or(0.0, |f| f.d_fb);
        match fb {
            Some(fb) => fb.free_output(a, &cs.fb, &mut s.f0),
            None => s.f0.fill(0.0),
        }
        // f0 + d m0 (m0 = override or n1) into a1m (scratch); t = the output with it.
        for (((m, f), n), o) in s.a1m.iter_mut().zip(&s.f0).zip(&s.n1).zip(&s.o1) {
            *m = a.mul_add(d, if o.is_finite() { *o } else { *n }, *f);
        }
        self.output(a, cs, s, scale, false, general);
        s.y.copy_from_slice(&s.y0);
        self.d_u_panels
            .add_mul(a, &s.plant_in[self.n_known..], &mut s.y);
        if general {
            // M = I + s d D_u F G P, row-major.
            let m = &mut s.mat;
            for i in 0..ns {
                for j in 0..ns {
                    let mut v = f64::from(i == j);
                    if let (Some(fb), false) = (fb, s.o1[j].is_finite()) {
                        let dg: f64 = (0..na)
                            .filter(|&l| !s.fixed[l])
                            .map(|l| self.d_u[l * ns + i] * fb.gain[l * ns + j])
                            .sum();
                        v += scale * d * dg;
                    }
                    m[i * ns + j] = v;
                }
            }
            s.a1.copy_from_slice(&s.y);
            if !linalg::solve_in_place(ns, m, &mut s.a1) {
                s.a1.copy_from_slice(&s.y);
            }
        } else {
            match &self.loop_inv {
                Some(inv) => {
                    s.a1.fill(0.0);
                    inv.add_mul(a, &s.y, &mut s.a1);
                }
                None => s.a1.copy_from_slice(&s.y),
            }
        }
        measured(&mut s.a1m, &s.o1, &s.a1, &s.n1);
        // The output with f0 + d a1m.
        for (f, m) in s.f0.iter_mut().zip(&s.a1m) {
            *f = a.mul_add(d, *m, *f);
        }
        self.output(a, cs, s, scale, true, general);
    }

    /// The control law `t = s (u_FF - G m) + (1 - s) u_from` with `m = s.f0` (`final`) or
    /// `m = s.a1m`, and the output `u = F t + (I - F) uc` into the plant input.
    #[inline(always)]
    fn output<A: Arith>(
        &self,
        a: A,
        cs: &SelfTuningState,
        s: &mut Scratch,
        scale: f64,
        final_: bool,
        shaped: bool,
    ) {
        s.t.copy_from_slice(&cs.u_ff);
        if let Some(fb) = self.controller.feedback() {
            fb.neg_gain
                .add_mul(a, if final_ { &s.f0 } else { &s.a1m }, &mut s.t);
        }
        let u = &mut s.plant_in[self.n_known..];
        if !shaped {
            // Nothing clamped, no resume: the output is the law.
            u.copy_from_slice(&s.t);
            return;
        }
        if scale != 1.0 {
            for (t, &from) in s.t.iter_mut().zip(&cs.guard.u_from) {
                *t = from + scale * (*t - from);
            }
        }
        for (((u, &t), &f), &uc) in u.iter_mut().zip(&s.t).zip(&s.fixed).zip(&s.uc) {
            *u = if f { uc } else { t };
        }
    }

    /// With `u` given (the controller is not looking at `a1`): `a1 = y0 + D_u u` and the
    /// measured `a1m` (override or `a1 + n1`), for the record.
    #[inline(always)]
    fn open_response<A: Arith>(&self, a: A, s: &mut Scratch) {
        s.a1.copy_from_slice(&s.y0);
        self.d_u_panels
            .add_mul(a, &s.plant_in[self.n_known..], &mut s.a1);
        measured(&mut s.a1m, &s.o1, &s.a1, &s.n1);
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
        if n_samples == 0 {
            return Ok(RunStats::default());
        }
        let s = &mut state.s;
        s.n0.fill(0.0);
        s.n1.fill(0.0);
        s.o0.fill(f64::INFINITY);
        s.o1.fill(f64::INFINITY);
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
            let s = &mut state.s;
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
                for (v, row) in state.s.a1m.iter().zip(out.chunks_exact_mut(n_samples)) {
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
