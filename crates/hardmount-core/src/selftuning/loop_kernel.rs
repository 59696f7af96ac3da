//! The closed-loop sample, written once for one loop ([`super::closed_loop`], values `f64`)
//! and for a group of loops side by side ([`super::lanes`], values of `W` lanes).
//!
//! A sample has two kinds of work. The plant's (its free output and update, `D_u u`, the
//! loop inverse, the feedback gain) is linear algebra on values that every lane has, so it
//! runs on whole values ([`LoopPlant`]): for the lanes one SIMD register holds the same
//! quantity of every plant. The controller's (the basis, the update algorithm, the guard
//! rails, the feedback bank) is each lane's own [`SelfTuningState`] run by the one
//! [`SelfTuningConfig`], so every basis and update runs in both and a lane is its single
//! loop to rounding. A lane whose sample leaves the common path (bad data, a bumpless
//! resume, a clamped actuator, an override) is solved on its own, in the scalar form
//! ([`solve_lane`]), which is also the single loop's for those samples.
//!
//! The order of a sample (docs/kernel.md), guarded (docs/guard-rails.md):
//! 1. `a0m` (override or `a0 + n0`) checked; the controller's feedforward gives `u_FF`;
//! 2. plant free output `y0 = C x + D_a0 a0`, feedback bank free output `f0`;
//! 3. the loop solved for `a1`, `a1m` (override or `a1 + n1`) and `u`; `a1m` checked;
//!    `u` clamped, the loop solved again with the clamped channels fixed;
//! 4. the controller's update with `a1m`, and the feedback bank advanced with `a1m`;
//! 5. plant update with `[a0; taps; u]`, and `[a0; u]` into the delay lines.
//!
//! A bad `a0m` or `a1m` makes `u` the bad-data policy's output and `a1 = y0 + D_u u`.

// The per-lane steps run `for l in 0..W` with `W` a constant, so that one loop's (`W = 1`)
// compile to straight code; an iterator over the controllers' slice did not (3 % slower).
#![allow(clippy::needless_range_loop)]

use alloc::{vec, vec::Vec};

use super::feedback::SkyhookFeedback;
use super::{guard, SelfTuningConfig, SelfTuningState};
use crate::input_lags::{InputLags, InputLagsState};
use crate::linalg;
use crate::simd::Arith;

/// The plant side of `W` closed loops around one controller design: the values of every
/// lane (`Self::V`: `f64` for one loop, a lane vector for several) and the linear algebra
/// on them. The per-lane accessors give the controller its lane's values as `f64` slices.
pub(crate) trait LoopPlant {
    /// One quantity of every lane.
    type V: Copy + Default + core::fmt::Debug + PartialEq;
    /// The plant's state.
    type State;
    /// Lanes per value.
    const W: usize;

    /// Lane `l` of `v`.
    fn get(v: &Self::V, l: usize) -> f64;
    /// Set lane `l` of `v`.
    fn put(v: &mut Self::V, l: usize, x: f64);
    /// Lane `l` of `v` as a slice: `v` itself for one loop, else gathered into `buf`.
    fn view<'a>(v: &'a [Self::V], l: usize, buf: &'a mut [f64]) -> &'a [f64];
    /// Lane `l` of `v` to change: `v` itself for one loop, else gathered into `buf`, which
    /// [`Self::scatter`] then writes back.
    fn view_mut<'a>(v: &'a mut [Self::V], l: usize, buf: &'a mut [f64]) -> &'a mut [f64];
    /// After [`Self::view_mut`]: `buf` into lane `l` of `v` (nothing for one loop, whose
    /// view was `v`).
    fn scatter(v: &mut [Self::V], l: usize, buf: &[f64]);
    /// `src` into lane `l` of `v`, always.
    fn set_lane(v: &mut [Self::V], l: usize, src: &[f64]);
    /// Every lane's `u_FF(k)`: the controller's own for one loop, else `frame`, which the
    /// sample filled lane by lane.
    fn u_ff<'a>(frame: &'a [Self::V], cs: &'a [SelfTuningState]) -> &'a [Self::V];
    /// `acc + c x` on every lane, with the path's multiply-add.
    fn madd<A: Arith>(a: A, c: f64, x: Self::V, acc: Self::V) -> Self::V;
    /// `x + y` on every lane.
    fn add(x: Self::V, y: Self::V) -> Self::V;

    /// `y = C x + D[:, ..u_head.len()] u_head` (the inputs known before `u`).
    fn free_output<A: Arith>(&self, a: A, st: &Self::State, u_head: &[Self::V], y: &mut [Self::V]);
    /// `x = A x + B u` with every input `[a0; taps; u]`.
    fn update<A: Arith>(&self, a: A, st: &mut Self::State, u: &[Self::V]);
    /// `y += D_u u`.
    fn du_add_mul<A: Arith>(&self, a: A, u: &[Self::V], y: &mut [Self::V]);
    /// `y += D_u u` for lane `l` alone.
    fn du_add_mul_lane<A: Arith>(&self, a: A, l: usize, u: &[f64], y: &mut [f64]);
    /// `D_u[i, j]` of lane `l`.
    fn du(&self, l: usize, i: usize, j: usize) -> f64;
    /// `a1 = (I + d_fb D_u G)^-1 y` where the loop has a direct path (`true`); `false`, `a1`
    /// untouched, without one.
    fn loop_inverse<A: Arith>(&self, a: A, y: &[Self::V], a1: &mut [Self::V]) -> bool;
    /// `t -= G m`, `G` the feedback gain (the same in every lane).
    fn gain_sub<A: Arith>(&self, a: A, fb: &SkyhookFeedback, m: &[Self::V], t: &mut [Self::V]);
}

/// The values of one sample, every lane side by side.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Frames<V> {
    /// Whether `o0` or `o1` may hold an override (a finite value) this run.
    pub overrides: bool,
    /// `a0(k)` (`n_floor`), `n0(k)` (`n_ref`), `n1(k)` (`n_sens`).
    pub a0: Vec<V>,
    pub n0: Vec<V>,
    pub n1: Vec<V>,
    /// Overrides of the measured `a0`, `a1` (non-finite: none) (`n_ref`, `n_sens`).
    pub o0: Vec<V>,
    pub o1: Vec<V>,
    /// Measured `a0m`: the override where finite, else `a0 + n0`.
    pub a0m: Vec<V>,
    /// Plant free output `y0 = C x + D_a0 a0` (`n_sens`).
    pub y0: Vec<V>,
    /// `y0 + D_u u` (`n_sens`).
    pub y: Vec<V>,
    /// Feedback bank free output `f0`, then `f0 + d_fb (.)` (`n_sens`).
    pub f0: Vec<V>,
    /// Each lane's `u_FF(k)` (`n_act`).
    pub u_ff: Vec<V>,
    /// The control law `u_FF - G (.)` (`n_act`).
    pub t: Vec<V>,
    /// True and measured platform acceleration (`n_sens`).
    pub a1: Vec<V>,
    pub a1m: Vec<V>,
    /// Plant input `[a0(k); taps(k); u(k)]`.
    pub plant_in: Vec<V>,
}

impl<V: Copy + Default> Frames<V> {
    /// Zero frames, no override (`inf` is the override that is none).
    pub fn new(
        n_floor: usize,
        n_ref: usize,
        n_sens: usize,
        n_act: usize,
        n_in: usize,
        inf: V,
    ) -> Self {
        let z = |n: usize| vec![V::default(); n];
        Self {
            overrides: false,
            a0: z(n_floor),
            n0: z(n_ref),
            n1: z(n_sens),
            o0: vec![inf; n_ref],
            o1: vec![inf; n_sens],
            a0m: z(n_ref),
            y0: z(n_sens),
            y: z(n_sens),
            f0: z(n_sens),
            u_ff: z(n_act),
            t: z(n_act),
            a1: z(n_sens),
            a1m: z(n_sens),
            plant_in: z(n_in),
        }
    }

    /// Back to zero, no override.
    pub fn reset(&mut self, inf: V) {
        for v in [
            &mut self.a0,
            &mut self.n0,
            &mut self.n1,
            &mut self.a0m,
            &mut self.y0,
            &mut self.y,
            &mut self.f0,
            &mut self.u_ff,
            &mut self.t,
            &mut self.a1,
            &mut self.a1m,
            &mut self.plant_in,
        ] {
            v.fill(V::default());
        }
        self.o0.fill(inf);
        self.o1.fill(inf);
        self.overrides = false;
    }
}

/// One lane's values as `f64` (the lanes' gathers), the general solve's and the clamp's.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct LaneScratch {
    pub a0m: Vec<f64>,
    n1: Vec<f64>,
    o1: Vec<f64>,
    y0: Vec<f64>,
    y: Vec<f64>,
    pub f0: Vec<f64>,
    a1: Vec<f64>,
    pub a1m: Vec<f64>,
    t: Vec<f64>,
    pub u: Vec<f64>,
    /// The general solve: which `u` are fixed (clamped) and to what, the matrix.
    fixed: Vec<bool>,
    uc: Vec<f64>,
    mat: Vec<f64>,
    /// Lane `l`'s `u_FF`, gathered.
    u_ff: Vec<f64>,
    /// Per lane: the fault bits of the sample (0: good data), whether it is solved on its
    /// own, whether its output was clamped, whether the guard replaced its output.
    pub bad: Vec<u32>,
    general: Vec<bool>,
    pub saturated: Vec<bool>,
    pub failed: Vec<bool>,
}

impl LaneScratch {
    /// Scratch for `w` lanes of a loop of these sizes.
    pub fn new(n_ref: usize, n_sens: usize, n_act: usize, w: usize) -> Self {
        let z = |n: usize| vec![0.0; n];
        Self {
            a0m: z(n_ref),
            n1: z(n_sens),
            o1: z(n_sens),
            y0: z(n_sens),
            y: z(n_sens),
            f0: z(n_sens),
            a1: z(n_sens),
            a1m: z(n_sens),
            t: z(n_act),
            u: z(n_act),
            fixed: vec![false; n_act],
            uc: z(n_act),
            mat: z(n_sens * n_sens),
            u_ff: z(n_act),
            bad: vec![0; w],
            general: vec![false; w],
            saturated: vec![false; w],
            failed: vec![false; w],
        }
    }
}

/// The sizes and structure a sample needs besides the plant.
pub(crate) struct Loop<'a, P> {
    pub plant: &'a P,
    pub controller: &'a SelfTuningConfig,
    pub lags: &'a InputLags,
    /// `n_floor + n_taps`: the plant inputs known before `u(k)` is.
    pub n_known: usize,
}

/// The mutable side of a sample besides the controllers.
pub(crate) struct LoopState<'a, P: LoopPlant> {
    pub plant: &'a mut P::State,
    pub lags: &'a mut InputLagsState<P::V>,
    pub fr: &'a mut Frames<P::V>,
    pub ls: &'a mut LaneScratch,
}

/// The controllers of the `W` lanes: each lane's own [`SelfTuningState`] ([`EachLane`]), or
/// one controller step on lane vectors (the lanes' vector form). The loop calls them in the
/// order of the module doc; the guard rails run per lane in both.
pub(crate) trait Controllers<P: LoopPlant> {
    /// Each lane's controller state where each lane has one (else none): the one loop's
    /// `u_FF` is read from it ([`LoopPlant::u_ff`]).
    fn states(&self) -> &[SelfTuningState];
    /// Step 1: check each lane's `a0m` (`fr.a0m`) and run the feedforward of the good ones:
    /// `ls.bad[l]` the fault bits of a bad `a0m`, else 0 and lane `l` of `fr.u_ff` its
    /// `u_FF`; `fr.f0` gets each good lane's feedback bank's free output (0 without one).
    fn feedforward<A: Arith>(
        &mut self,
        a: A,
        c: &SelfTuningConfig,
        fr: &mut Frames<P::V>,
        ls: &mut LaneScratch,
    );
    /// Lane `l`'s weight of the control law in a bumpless resume (1 otherwise).
    fn resume_scale(&self, c: &SelfTuningConfig, l: usize) -> f64;
    /// Lane `l`'s `u_FF` (from `u_ff`, the frame, gathered into `buf` where need be).
    fn u_ff_lane<'a>(&'a self, u_ff: &'a [P::V], l: usize, buf: &'a mut [f64]) -> &'a [f64];
    /// Where lane `l`'s resume started.
    fn u_from(&self, l: usize) -> &[f64];
    /// Lane `l`'s feedback bank's free output into `f0`.
    fn fb_free<A: Arith>(&self, a: A, c: &SelfTuningConfig, l: usize, f0: &mut [f64]);
    /// Whether lane `l`'s `a1m` is good data; the fault bits if not.
    fn check_measurement<A: Arith>(
        &mut self,
        a: A,
        c: &SelfTuningConfig,
        l: usize,
        a1m: &[f64],
    ) -> u32;
    /// Lane `l`'s output `u` of a bad sample; returns its `J`.
    fn hold(&mut self, c: &SelfTuningConfig, l: usize, bits: u32, u: &mut [f64]) -> f64;
    /// Lane `l` had good data (after its clamps): a resume goes on.
    fn resumed(&mut self, c: &SelfTuningConfig, l: usize);
    /// Step 4: the update of every lane with good data (`ls.bad[l] == 0`, clamped if
    /// `ls.saturated[l]`) from its `a1m` and its `u` in `fr`: `j[l]`; `ls.failed[l]` where the
    /// guard replaced the output (a non-finite one: the plant then answers to the held
    /// output); the other good lanes' feedback banks advance with `a1m`.
    fn adapt<A: Arith>(
        &mut self,
        a: A,
        c: &SelfTuningConfig,
        fr: &mut Frames<P::V>,
        ls: &mut LaneScratch,
        n_known: usize,
        j: &mut [f64],
    );
}

/// Each lane's own controller state, run by the one [`SelfTuningConfig`]: the single loop's
/// controller (`W = 1`) and the lanes' per-lane form.
pub(crate) struct EachLane<'a>(pub &'a mut [SelfTuningState]);

impl<P: LoopPlant> Controllers<P> for EachLane<'_> {
    #[inline(always)]
    fn states(&self) -> &[SelfTuningState] {
        self.0
    }

    #[inline(always)]
    fn feedforward<A: Arith>(
        &mut self,
        a: A,
        c: &SelfTuningConfig,
        fr: &mut Frames<P::V>,
        ls: &mut LaneScratch,
    ) {
        debug_assert_eq!(self.0.len(), P::W);
        for l in 0..P::W {
            let cs = &mut self.0[l];
            let a0m = P::view(&fr.a0m, l, &mut ls.a0m);
            let bad = c.feedforward_with(a, cs, a0m);
            ls.bad[l] = bad;
            if bad != 0 {
                continue;
            }
            if P::W > 1 {
                P::set_lane(&mut fr.u_ff, l, cs.u_ff());
            }
            let f0 = P::view_mut(&mut fr.f0, l, &mut ls.f0);
            match c.feedback() {
                Some(fb) => fb.free_output(a, &cs.fb, f0),
                None => f0.fill(0.0),
            }
            P::scatter(&mut fr.f0, l, &ls.f0);
        }
    }

    #[inline(always)]
    fn resume_scale(&self, c: &SelfTuningConfig, l: usize) -> f64 {
        c.guard.resume_scale(&self.0[l].guard)
    }

    #[inline(always)]
    fn u_ff_lane<'a>(&'a self, _: &'a [P::V], l: usize, _: &'a mut [f64]) -> &'a [f64] {
        self.0[l].u_ff()
    }

    #[inline(always)]
    fn u_from(&self, l: usize) -> &[f64] {
        &self.0[l].guard.u_from
    }

    #[inline(always)]
    fn fb_free<A: Arith>(&self, a: A, c: &SelfTuningConfig, l: usize, f0: &mut [f64]) {
        match c.feedback() {
            Some(fb) => fb.free_output(a, &self.0[l].fb, f0),
            None => f0.fill(0.0),
        }
    }

    #[inline(always)]
    fn check_measurement<A: Arith>(
        &mut self,
        a: A,
        c: &SelfTuningConfig,
        l: usize,
        a1m: &[f64],
    ) -> u32 {
        c.check_measurement_with(a, &mut self.0[l], a1m)
    }

    #[inline(always)]
    fn hold(&mut self, c: &SelfTuningConfig, l: usize, bits: u32, u: &mut [f64]) -> f64 {
        c.hold(&mut self.0[l], bits, u)
    }

    #[inline(always)]
    fn resumed(&mut self, c: &SelfTuningConfig, l: usize) {
        c.guard.resumed(&mut self.0[l].guard);
    }

    #[inline(always)]
    fn adapt<A: Arith>(
        &mut self,
        a: A,
        c: &SelfTuningConfig,
        fr: &mut Frames<P::V>,
        ls: &mut LaneScratch,
        nk: usize,
        j: &mut [f64],
    ) {
        for l in 0..P::W {
            if ls.bad[l] != 0 {
                continue;
            }
            let cs = &mut self.0[l];
            j[l] = {
                let a1m = P::view(&fr.a1m, l, &mut ls.a1m);
                let u = P::view_mut(&mut fr.plant_in[nk..], l, &mut ls.u);
                c.adapt_with(a, cs, a1m, u, ls.saturated[l])
            };
            P::scatter(&mut fr.plant_in[nk..], l, &ls.u);
            ls.failed[l] = cs.guard.faults() & guard::flags::NONFINITE_OUTPUT != 0;
            if !ls.failed[l] {
                if let Some(fb) = c.feedback() {
                    let a1m = P::view(&fr.a1m, l, &mut ls.a1m);
                    fb.cascade.update_interleaved_with(a, &mut cs.fb, a1m);
                }
            }
        }
    }
}

/// `m = override where finite, else x + n`, every lane; without overrides `x + n`.
#[inline(always)]
fn measured<P: LoopPlant>(m: &mut [P::V], o: &[P::V], x: &[P::V], n: &[P::V], overrides: bool) {
    if !overrides {
        for ((m, x), n) in m.iter_mut().zip(x).zip(n) {
            *m = P::add(*x, *n);
        }
        return;
    }
    for (((m, o), x), n) in m.iter_mut().zip(o).zip(x).zip(n) {
        for l in 0..P::W {
            let o = P::get(o, l);
            P::put(
                m,
                l,
                if o.is_finite() {
                    o
                } else {
                    P::get(x, l) + P::get(n, l)
                },
            );
        }
    }
}

/// The scalar `measured` of one lane.
#[inline(always)]
fn measured_lane(m: &mut [f64], o: &[f64], x: &[f64], n: &[f64]) {
    for (((m, o), x), n) in m.iter_mut().zip(o).zip(x).zip(n) {
        *m = if o.is_finite() { *o } else { x + n };
    }
}

impl<P: LoopPlant> Loop<'_, P> {
    /// One sample of every lane (the order of the module doc), the controllers `ctrl`;
    /// `j[l]` gets lane `l`'s `J(k)`.
    #[inline(always)]
    pub fn sample<A: Arith, C: Controllers<P>>(
        &self,
        a: A,
        ctrl: &mut C,
        st: &mut LoopState<'_, P>,
        j: &mut [f64],
    ) {
        let c = self.controller;
        let (nf, nk) = (st.fr.a0.len(), self.n_known);
        let fr = &mut *st.fr;
        let ls = &mut *st.ls;
        let overrides = fr.overrides;
        measured::<P>(&mut fr.a0m, &fr.o0, &fr.a0, &fr.n0, overrides);
        fr.plant_in[..nf].copy_from_slice(&fr.a0);
        self.lags.read(st.lags, &mut fr.plant_in[nf..nk]);
        self.plant
            .free_output(a, st.plant, &fr.plant_in[..nk], &mut fr.y0);
        // 1. The feedforward of each lane, and its feedback bank's free output.
        ctrl.feedforward(a, c, fr, ls);
        let mut any_fast = false;
        for l in 0..P::W {
            ls.general[l] = false;
            ls.saturated[l] = false;
            ls.failed[l] = false;
            if ls.bad[l] != 0 {
                continue;
            }
            let overridden =
                overrides && (0..fr.o1.len()).any(|i| P::get(&fr.o1[i], l).is_finite());
            ls.general[l] = overridden || ctrl.resume_scale(c, l) != 1.0;
            any_fast |= !ls.general[l];
        }
        // 2-3. The loop solved on every lane at once; a lane off the common path on its own.
        if any_fast {
            self.solve_all(a, fr, ctrl.states(), overrides);
        }
        for l in 0..P::W {
            if ls.bad[l] != 0 {
                continue;
            }
            if ls.general[l] {
                ls.fixed.fill(false);
                let scale = ctrl.resume_scale(c, l);
                self.solve_lane(a, ctrl, fr, ls, l, scale);
            }
            let a1m = P::view(&fr.a1m, l, &mut ls.a1m);
            ls.bad[l] = ctrl.check_measurement(a, c, l, a1m);
        }
        // 4. The bad-data policy's output and the plant's answer to it; the clamps, then the
        // update of the lanes with good data.
        for l in 0..P::W {
            if ls.bad[l] != 0 {
                let u = P::view_mut(&mut fr.plant_in[nk..], l, &mut ls.u);
                j[l] = ctrl.hold(c, l, ls.bad[l], u);
                P::scatter(&mut fr.plant_in[nk..], l, &ls.u);
                self.open_response(a, fr, ls, l);
            } else {
                ls.saturated[l] = self.clamp_lane(a, ctrl, fr, ls, l);
                ctrl.resumed(c, l);
            }
        }
        ctrl.adapt(a, c, fr, ls, nk, j);
        for l in 0..P::W {
            if ls.bad[l] == 0 && ls.failed[l] {
                // `u` is the policy's output now: the plant answers to it.
                self.open_response(a, fr, ls, l);
            }
        }
        // 5. The plant with [a0; taps; u], then [a0; u] into the delay lines.
        self.plant.update(a, st.plant, &fr.plant_in);
        self.lags.push(st.lags, &fr.a0, &fr.plant_in[nk..]);
    }

    /// Step 3's clamps of a lane with good data: fix the channels whose output exceeds its
    /// limit at the limit, solve the loop again, and repeat until the set of fixed channels
    /// and their values settle (the output `t` is then within limits on every free
    /// channel). Bounded, as a pathological loop could cycle; the last solve stands.
    /// Returns whether some channel is clamped.
    #[inline(always)]
    fn clamp_lane<A: Arith, C: Controllers<P>>(
        &self,
        a: A,
        ctrl: &C,
        fr: &mut Frames<P::V>,
        ls: &mut LaneScratch,
        l: usize,
    ) -> bool {
        let c = self.controller;
        let g = &c.guard;
        let mut saturated = false;
        if g.has_limits() {
            let scale = ctrl.resume_scale(c, l);
            ls.fixed.fill(false);
            for _ in 0..2 * c.dims.n_act + 2 {
                let mut changed = false;
                let t = P::view(&fr.t, l, &mut ls.t);
                for (((&v, &m), f), uc) in t
                    .iter()
                    .zip(g.u_max())
                    .zip(ls.fixed.iter_mut())
                    .zip(ls.uc.iter_mut())
                {
                    let fix = v.abs() > m;
                    let val = if fix { v.clamp(-m, m) } else { 0.0 };
                    changed |= fix != *f || (fix && val != *uc);
                    (*f, *uc) = (fix, val);
                }
                if !changed {
                    break;
                }
                saturated = ls.fixed.iter().any(|&f| f);
                self.solve_lane(a, ctrl, fr, ls, l, scale);
            }
        }
        saturated
    }

    /// The loop of every lane with every actuator free, no override in effect and the
    /// control law's full weight (`f0` holds each lane's bank free output):
    /// `u = u_FF - G (f0 + d a1m)` and `(I + d D_u G) a1 = y0 + D_u (u_FF - G (f0 + d n1))`,
    /// with the inverse built once.
    #[inline(always)]
    fn solve_all<A: Arith>(
        &self,
        a: A,
        fr: &mut Frames<P::V>,
        cs: &[SelfTuningState],
        overrides: bool,
    ) {
        let c = self.controller;
        let nk = self.n_known;
        let fb = c.feedback();
        let d = fb.map_or(0.0, |f| f.d_fb);
        // f0 + d m0 (m0 = override or n1) into a1m (scratch); u = the law with it.
        if overrides {
            for (((m, f), n), o) in fr.a1m.iter_mut().zip(&fr.f0).zip(&fr.n1).zip(&fr.o1) {
                for l in 0..P::W {
                    let o = P::get(o, l);
                    let m0 = if o.is_finite() { o } else { P::get(n, l) };
                    P::put(m, l, a.mul_add(d, m0, P::get(f, l)));
                }
            }
        } else {
            for ((m, f), n) in fr.a1m.iter_mut().zip(&fr.f0).zip(&fr.n1) {
                *m = P::madd(a, d, *n, *f);
            }
        }
        self.law(a, fr, cs, false);
        fr.y.copy_from_slice(&fr.y0);
        self.plant.du_add_mul(a, &fr.plant_in[nk..], &mut fr.y);
        if !self.plant.loop_inverse(a, &fr.y, &mut fr.a1) {
            fr.a1.copy_from_slice(&fr.y);
        }
        measured::<P>(&mut fr.a1m, &fr.o1, &fr.a1, &fr.n1, overrides);
        for (f, m) in fr.f0.iter_mut().zip(&fr.a1m) {
            *f = P::madd(a, d, *m, *f);
        }
        self.law(a, fr, cs, true);
    }

    /// `t = u_FF - G m` (`m = f0` when `final_`, else `a1m`) into `t` and `u`, every lane.
    #[inline(always)]
    fn law<A: Arith>(&self, a: A, fr: &mut Frames<P::V>, cs: &[SelfTuningState], final_: bool) {
        fr.t.copy_from_slice(P::u_ff(&fr.u_ff, cs));
        if let Some(fb) = self.controller.feedback() {
            let m = if final_ { &fr.f0 } else { &fr.a1m };
            self.plant.gain_sub(a, fb, m, &mut fr.t);
        }
        fr.plant_in[self.n_known..].copy_from_slice(&fr.t);
    }

    /// The loop of lane `l` on its own: with `F` the free actuators (not in `ls.fixed`,
    /// which are held at `ls.uc`), `P` the sensors without an override, `s` the weight of
    /// the control law in a bumpless resume (1 otherwise) and `u_from` where the resume
    /// started, `u = F (s (u_FF - G (f0 + d a1m)) + (1 - s) u_from) + (I - F) uc` and
    /// `(I + s d D_u F G P) a1 = y0 + D_u (F (s (u_FF - G (f0 + d m0)) + (1 - s) u_from)
    /// + (I - F) uc)`, `m0` the override where given, else `n1`, solved by elimination in
    /// place (a numerically singular system falls back to `a1 = ` the right-hand side).
    #[inline(never)]
    fn solve_lane<A: Arith, C: Controllers<P>>(
        &self,
        a: A,
        ctrl: &C,
        fr: &mut Frames<P::V>,
        ls: &mut LaneScratch,
        l: usize,
        scale: f64,
    ) {
        let c = self.controller;
        let (ns, na, nk) = (c.dims.n_sens, c.dims.n_act, self.n_known);
        let fb = c.feedback();
        let d = fb.map_or(0.0, |f| f.d_fb);
        let LaneScratch {
            n1: n1_buf,
            o1: o1_buf,
            y0: y0_buf,
            y: y_buf,
            f0: f0_buf,
            a1: a1_buf,
            a1m: a1m_buf,
            t: t_buf,
            u: u_buf,
            fixed,
            uc,
            mat,
            u_ff: u_ff_buf,
            ..
        } = ls;
        let u_ff = ctrl.u_ff_lane(&fr.u_ff, l, u_ff_buf);
        let u_from = ctrl.u_from(l);
        let n1 = P::view(&fr.n1, l, n1_buf);
        let o1 = P::view(&fr.o1, l, o1_buf);
        let y0 = P::view(&fr.y0, l, y0_buf);
        let y = P::view_mut(&mut fr.y, l, y_buf);
        let f0 = P::view_mut(&mut fr.f0, l, f0_buf);
        let a1 = P::view_mut(&mut fr.a1, l, a1_buf);
        let a1m = P::view_mut(&mut fr.a1m, l, a1m_buf);
        let t = P::view_mut(&mut fr.t, l, t_buf);
        let u = P::view_mut(&mut fr.plant_in[nk..], l, u_buf);
        ctrl.fb_free(a, c, l, f0);
        for (((m, f), n), o) in a1m.iter_mut().zip(f0.iter()).zip(n1).zip(o1) {
            *m = a.mul_add(d, if o.is_finite() { *o } else { *n }, *f);
        }
        let law = |a: A, m: &[f64], t: &mut [f64], u: &mut [f64]| {
            t.copy_from_slice(u_ff);
            if let Some(fb) = fb {
                fb.neg_gain.add_mul(a, m, t);
            }
            if scale != 1.0 {
                for (t, &from) in t.iter_mut().zip(u_from) {
                    *t = from + scale * (*t - from);
                }
            }
            for (((u, &t), &f), &uc) in u.iter_mut().zip(t.iter()).zip(fixed.iter()).zip(uc.iter())
            {
                *u = if f { uc } else { t };
            }
        };
        law(a, a1m, t, u);
        y.copy_from_slice(y0);
        self.plant.du_add_mul_lane(a, l, u, y);
        // M = I + s d D_u F G P, row-major.
        for i in 0..ns {
            for k in 0..ns {
                let mut v = f64::from(i == k);
                if let (Some(fb), false) = (fb, o1[k].is_finite()) {
                    let dg: f64 = (0..na)
                        .filter(|&m| !fixed[m])
                        .map(|m| self.plant.du(l, i, m) * fb.gain[m * ns + k])
                        .sum();
                    v += scale * d * dg;
                }
                mat[i * ns + k] = v;
            }
        }
        a1.copy_from_slice(y);
        if !linalg::solve_in_place(ns, mat, a1) {
            a1.copy_from_slice(y);
        }
        measured_lane(a1m, o1, a1, n1);
        // The output with f0 + d a1m.
        for (f, m) in f0.iter_mut().zip(a1m.iter()) {
            *f = a.mul_add(d, *m, *f);
        }
        law(a, f0, t, u);
        P::scatter(&mut fr.y, l, y_buf);
        P::scatter(&mut fr.f0, l, f0_buf);
        P::scatter(&mut fr.a1, l, a1_buf);
        P::scatter(&mut fr.a1m, l, a1m_buf);
        P::scatter(&mut fr.t, l, t_buf);
        P::scatter(&mut fr.plant_in[nk..], l, u_buf);
    }

    /// With `u` of lane `l` given (the controller is not looking at `a1`): `a1 = y0 + D_u u`
    /// and the measured `a1m` (override or `a1 + n1`), for the record.
    #[inline(never)]
    fn open_response<A: Arith>(&self, a: A, fr: &mut Frames<P::V>, ls: &mut LaneScratch, l: usize) {
        let nk = self.n_known;
        let LaneScratch {
            n1: n1_buf,
            o1: o1_buf,
            y0: y0_buf,
            a1: a1_buf,
            a1m: a1m_buf,
            u: u_buf,
            ..
        } = ls;
        let n1 = P::view(&fr.n1, l, n1_buf);
        let o1 = P::view(&fr.o1, l, o1_buf);
        let y0 = P::view(&fr.y0, l, y0_buf);
        let u = P::view(&fr.plant_in[nk..], l, u_buf);
        let a1 = P::view_mut(&mut fr.a1, l, a1_buf);
        let a1m = P::view_mut(&mut fr.a1m, l, a1m_buf);
        a1.copy_from_slice(y0);
        self.plant.du_add_mul_lane(a, l, u, a1);
        measured_lane(a1m, o1, a1, n1);
        P::scatter(&mut fr.a1, l, a1_buf);
        P::scatter(&mut fr.a1m, l, a1m_buf);
    }
}
