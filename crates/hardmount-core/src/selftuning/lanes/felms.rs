//! The lanes' kernel for the paper's controller (the generalized FIR basis, the FeLMS
//! update, no actuator limits): its controller step runs on lane vectors as the plant's
//! does, each step of the per-sample order of docs/kernel.md a run of whole-register
//! operations on `L` independent lanes. The guard rails run per lane with the scalar guard
//! code: a lane whose sample takes a guard path (bad data, a bumpless resume, a non-finite
//! output) has that step undone or redone on its own, so the common sample costs nothing
//! extra. Every other controller runs in the lanes' per-lane form ([`super`]).
//!
//! This is a second form of the controller's step for one basis and one update, kept
//! because its lane vectors run the paper's sweeps 1.8x faster than lanes whose controllers
//! run one by one (docs/kernel.md, "Many plants per call: lanes"); the tests hold each lane
//! to its single loop.

// The per-lane scalar steps (guards, transposes) index lane arrays side by side on purpose;
// the lane-wide arithmetic goes through the `Arith` lane operations.
#![allow(clippy::needless_range_loop)]

use alloc::{vec, vec::Vec};

use super::super::basis::FeedforwardBasis;
use super::super::controller::Controller;
use super::super::felms::DerivTaps;
use super::super::guard::{flags, Guard, GuardState, Weights};
use super::super::update::{UpdateAlgorithm, UpdateSpec};
use super::super::{n_snapshots, SsMatrices};
use super::{add_mul, loop_inverse, madd, LaneModal, V};
use crate::container::{Limit, Limits};
use crate::excitation::LoopExcitation;
use crate::input_lags::{InputLags, InputLagsState};
use crate::simd::Arith;
use crate::{linalg, Cascade, ConfigError};

/// Sections `[b0, b1, b2, -a1, -a2]` of a cascade shared by every lane (the operands of
/// `biquad::section_lanes`).
fn sections(c: &Cascade) -> Vec<[f64; 5]> {
    c.negated().to_vec()
}

/// One DF2T section on `L` lanes: the interleaved bank's section (`biquad::section_lanes`),
/// `c` its `[b0, b1, b2, -a1, -a2]`.
#[inline(always)]
fn biquad<const L: usize, A: Arith>(a: A, c: &[f64; 5], z: &mut [V<L>; 2], x: V<L>) -> V<L> {
    let mut zz = [z[0].0, z[1].0];
    let y = crate::biquad::section_lanes(a, c, &mut zz, x.0);
    *z = [V(zz[0]), V(zz[1])];
    V(y)
}

/// `y[ch] = cascade(x[ch])` for every channel, states `channels x sections`.
#[inline(always)]
fn bank<const L: usize, A: Arith>(
    a: A,
    s: &[[f64; 5]],
    z: &mut [[V<L>; 2]],
    x: &[V<L>],
    y: &mut [V<L>],
) {
    y.copy_from_slice(x);
    bank_in_place(a, s, z, y);
}

/// [`bank`] in place. Section by section across the channels: each channel's cascade is a
/// chain of dependent multiply-adds, and this order puts the channels' independent chains
/// side by side, so the FMA units overlap them (channel by channel, each section waited for
/// the one before). Per channel the operations and their order are the same.
#[inline(always)]
fn bank_in_place<const L: usize, A: Arith>(
    a: A,
    s: &[[f64; 5]],
    z: &mut [[V<L>; 2]],
    xy: &mut [V<L>],
) {
    let ns = s.len();
    if ns == 0 {
        return;
    }
    for (k, ba) in s.iter().enumerate() {
        for (v, z) in xy.iter_mut().zip(z.chunks_exact_mut(ns)) {
            *v = biquad(a, ba, &mut z[k], *v);
        }
    }
}

/// The bank's output for zero input (`Cascade::free_output` per channel), section by
/// section across the channels as [`bank_in_place`].
#[inline(always)]
fn bank_free<const L: usize, A: Arith>(a: A, s: &[[f64; 5]], z: &[[V<L>; 2]], f: &mut [V<L>]) {
    f.fill(V::ZERO);
    let ns = s.len();
    if ns == 0 {
        return;
    }
    for (k, ba) in s.iter().enumerate() {
        for (f, z) in f.iter_mut().zip(z.chunks_exact(ns)) {
            *f = madd(a, ba[0], *f, z[k][0]);
        }
    }
}

/// `y += M x` for one lane's scalars, `M` column-major.
fn scalar_add_mul(m_cols: &[f64], x: &[f64], y: &mut [f64]) {
    let rows = y.len();
    if rows == 0 {
        return;
    }
    for (col, &xi) in m_cols.chunks_exact(rows).zip(x) {
        for (y, &m) in y.iter_mut().zip(col) {
            *y += m * xi;
        }
    }
}

/// Dot product with four partial sums, the order of the core's `dot`.
#[inline(always)]
fn dot<const L: usize, A: Arith>(m: A, a: &[V<L>], b: &[V<L>]) -> V<L> {
    let mut acc = [V::ZERO; 4];
    let (a4, b4) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (a4.remainder(), b4.remainder());
    for (a, b) in a4.zip(b4) {
        for (k, acc) in acc.iter_mut().enumerate() {
            *acc = madd(m, a[k], b[k], *acc);
        }
    }
    let mut tail = V::ZERO;
    for (a, b) in ra.iter().zip(rb) {
        tail = madd(m, *a, *b, tail);
    }
    let mut out = V::ZERO;
    for l in 0..L {
        out[l] = (acc[0][l] + acc[1][l]) + (acc[2][l] + acc[3][l]) + tail[l];
    }
    out
}

/// The plant of one group: its system, `D_u` (column-major `n_sens x n_act`) and the loop
/// inverse `(I + d_fb D_u G)^-1` (column-major) when the loop has a direct path.
#[derive(Debug, Clone, PartialEq)]
struct GroupPlant<const L: usize> {
    ss: LaneModal<L, V<L>>,
    d_u: Vec<V<L>>,
    loop_inv: Option<Vec<V<L>>>,
}

/// The skyhook feedback's coefficients.
#[derive(Debug, Clone, PartialEq)]
struct Feedback {
    sections: Vec<[f64; 5]>,
    /// `-fb_gain` column-major (`n_act x n_sens`).
    neg_gain: Vec<f64>,
    /// `fb_gain` row-major.
    gain: Vec<f64>,
    d_fb: f64,
}

/// The controller design shared by every lane and the K plants, validated.
#[derive(Debug, Clone)]
pub(super) struct FeLmsLanes<const L: usize> {
    controller: Controller,
    guard: Guard,
    n_lanes: usize,
    nr: usize,
    ns: usize,
    na: usize,
    /// The delay lines on `[a0; u]`, one structure for every lane.
    lags: InputLags,
    /// `nr + n_taps`: the plant inputs known before `u(k)` is.
    nk: usize,
    h: Vec<[f64; 5]>,
    beta: f64,
    n_filter: Vec<[f64; 5]>,
    banks: Vec<Vec<[f64; 5]>>,
    /// The one bank's taps (`FeLms::taps`).
    taps: Option<DerivTaps>,
    mixing: LaneModal<L, f64>,
    fb: Option<Feedback>,
    groups: Vec<GroupPlant<L>>,
}

/// The states of one group of `L` lanes.
#[derive(Debug, Clone)]
struct GroupState<const L: usize> {
    x: Vec<V<L>>,
    x_scratch: Vec<V<L>>,
    h_z: Vec<[V<L>; 2]>,
    uff_z: Vec<[V<L>; 2]>,
    n_z: Vec<[V<L>; 2]>,
    bank_z: Vec<Vec<[V<L>; 2]>>,
    mix_x: Vec<V<L>>,
    mix_scratch: Vec<V<L>>,
    phi: Vec<V<L>>,
    v: Vec<V<L>>,
    diffs: Vec<V<L>>,
    last: Vec<V<L>>,
    e: Vec<V<L>>,
    fb_z: Vec<[V<L>; 2]>,
    w: Vec<V<L>>,
    psi: Vec<V<L>>,
    u_ff: Vec<V<L>>,
    a0: Vec<V<L>>,
    n0: Vec<V<L>>,
    n1: Vec<V<L>>,
    a0m: Vec<V<L>>,
    y0: Vec<V<L>>,
    y: Vec<V<L>>,
    f0: Vec<V<L>>,
    t: Vec<V<L>>,
    a1: Vec<V<L>>,
    a1m: Vec<V<L>>,
    /// `[a0; taps; u]`.
    plant_in: Vec<V<L>>,
    /// The delay lines' history, every lane's side by side.
    lags: InputLagsState<V<L>>,
    guard: Vec<GuardState>,
    exc: Vec<LoopExcitation>,
}

/// The states of every lane, the excitation generators included; made by
/// [`FeLmsLanes::new_state`].
#[derive(Debug, Clone)]
pub(super) struct FeLmsLanesState<const L: usize> {
    groups: Vec<GroupState<L>>,
    adapting: bool,
    /// Per-lane scalar scratch: a frame, the saved states of a lane, the general solve.
    frame: Vec<f64>,
    saved: Vec<f64>,
    lane: LaneScratch,
}

#[derive(Debug, Clone, Default)]
struct LaneScratch {
    u: Vec<f64>,
    y: Vec<f64>,
    a1: Vec<f64>,
    a1m: Vec<f64>,
    f0: Vec<f64>,
    t: Vec<f64>,
    mat: Vec<f64>,
}

/// One lane of lane-interleaved weights, as the guard reads and restores them.
struct LaneWeights<'a, const L: usize> {
    w: &'a mut [V<L>],
    l: usize,
}

impl<const L: usize> Weights for LaneWeights<'_, L> {
    #[inline]
    fn at(&self, i: usize) -> f64 {
        self.w[i][self.l]
    }
    #[inline]
    fn load(&mut self, src: &[f64]) {
        for (w, s) in self.w.iter_mut().zip(src) {
            w[self.l] = *s;
        }
    }
    #[inline]
    fn store(&self, dst: &mut [f64]) {
        for (d, w) in dst.iter_mut().zip(self.w.iter()) {
            *d = w[self.l];
        }
    }
}

#[inline(always)]
fn get_lane<const L: usize>(src: &[V<L>], l: usize, dst: &mut [f64]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = s[l];
    }
}

#[inline(always)]
fn set_lane<const L: usize>(dst: &mut [V<L>], l: usize, src: &[f64]) {
    for (d, s) in dst.iter_mut().zip(src) {
        d[l] = *s;
    }
}

impl<const L: usize> GroupState<L> {
    /// `f` on every state array of the step `what`, in one order.
    fn visit(&mut self, what: Skip, f: &mut dyn FnMut(&mut [V<L>])) {
        match what {
            Skip::Basis => {
                f(self.h_z.as_flattened_mut());
                f(self.uff_z.as_flattened_mut());
                f(&mut self.psi);
                f(&mut self.u_ff);
            }
            Skip::Update => {
                f(self.n_z.as_flattened_mut());
                for b in &mut self.bank_z {
                    f(b.as_flattened_mut());
                }
                f(&mut self.mix_x);
                f(&mut self.phi);
                f(&mut self.v);
                f(&mut self.diffs);
                f(&mut self.last);
                f(&mut self.e);
            }
            Skip::Feedback => f(self.fb_z.as_flattened_mut()),
        }
    }

    /// Values of one lane in the arrays of `what`.
    fn count(&mut self, what: Skip) -> usize {
        let mut n = 0;
        self.visit(what, &mut |a| n += a.len());
        n
    }

    /// Save (`true`) or restore lane `l` of the arrays of `what` into/from `buf`.
    fn keep(&mut self, what: Skip, l: usize, buf: &mut [f64], save: bool) {
        let mut k = 0;
        self.visit(what, &mut |a| {
            for v in a.iter_mut() {
                if save {
                    buf[k] = v[l];
                } else {
                    v[l] = buf[k];
                }
                k += 1;
            }
        });
    }

    /// `reset_filters` of the scalar controller for lane `l`: every filter state zeroed.
    fn reset_lane(&mut self, l: usize) {
        for what in [Skip::Basis, Skip::Update, Skip::Feedback] {
            self.visit(what, &mut |a| a.iter_mut().for_each(|v| v[l] = 0.0));
        }
    }
}

/// Which step of a sample a lane skips (the scalar loop does not run it for that lane).
#[derive(Clone, Copy, PartialEq)]
enum Skip {
    Basis,
    Update,
    Feedback,
}

impl<const L: usize> FeLmsLanes<L> {
    /// As [`super::LanesConfig::with_lags`].
    pub(super) fn with_lags(
        controller: &Controller,
        plants: &[SsMatrices<'_>],
        lags: &[usize],
    ) -> Result<Self, ConfigError> {
        Limits::DEFAULT.check_arg(Limit::Lanes, "plants", plants.len() as u64)?;
        let c = controller.config();
        let (nr, ns, na) = (c.n_ref(), c.n_sens(), c.n_act());
        let lags = InputLags::new(nr + na, lags)?;
        let nk = nr + lags.n_taps();
        if plants.is_empty() {
            return Err(ConfigError::Empty { what: "plants" });
        }
        let FeedforwardBasis::GeneralizedFir(basis) = c.basis() else {
            return Err(ConfigError::UnknownName {
                what: "basis for lanes",
                known: &["generalized_fir"],
            });
        };
        let (UpdateAlgorithm::FeLms(felms), UpdateSpec::FeLms(felms_spec)) =
            (c.update(), &controller.spec().update)
        else {
            return Err(ConfigError::UnknownName {
                what: "update for lanes",
                known: &["felms"],
            });
        };
        if c.guard.has_limits() {
            return Err(ConfigError::OutOfRange {
                what: "u_max",
                index: 0,
                got: c
                    .guard
                    .u_max()
                    .iter()
                    .copied()
                    .fold(f64::INFINITY, f64::min),
                need: "no actuator limits in lanes (a limited loop runs in ClosedLoop)",
            });
        }
        let m = &felms_spec.mixing;
        let k = felms.outputs();
        let mix = SsMatrices {
            n_states: m.n_states,
            a: &m.a,
            b: &m.b,
            c: &m.c,
            d: &m.d,
        };
        let mixing = LaneModal::new(&[mix], k * ns, na, ["mix_a", "mix_b", "mix_c", "mix_d"])?;
        let fb = c.feedback().map(|f| Feedback {
            sections: sections(f.cascade()),
            // column-major, from the row-major n_act x n_sens gain
            neg_gain: (0..na * ns)
                .map(|k| -f.gain[(k % na) * ns + k / na])
                .collect(),
            gain: f.gain.clone(),
            d_fb: f.d_fb,
        });
        let names = ["plant_a", "plant_b", "plant_c", "plant_d"];
        let mut groups = Vec::new();
        let mut direct = None;
        for chunk in plants.chunks(L) {
            let lanes: Vec<SsMatrices<'_>> =
                (0..L).map(|l| chunk[l.min(chunk.len() - 1)]).collect();
            if lanes.iter().any(|p| p.n_states != plants[0].n_states) {
                return Err(ConfigError::Size {
                    what: "plant_a",
                    expected: plants[0].n_states * plants[0].n_states,
                    got: lanes
                        .iter()
                        .map(|p| p.n_states)
                        .find(|&n| n != plants[0].n_states)
                        .unwrap_or(0)
                        .pow(2),
                });
            }
            let ss = LaneModal::new(&lanes, nk + na, ns, names)?;
            let mut d_u = vec![V::ZERO; ns * na];
            let mut invs: Vec<Option<Vec<f64>>> = Vec::with_capacity(L);
            for (l, p) in lanes.iter().enumerate() {
                // D_u column-major, as ClosedLoopConfig builds it.
                let du: Vec<f64> = (nk..nk + na)
                    .flat_map(|j| (0..ns).map(move |i| p.d[i * (nk + na) + j]))
                    .collect();
                set_lane(&mut d_u, l, &du);
                invs.push(loop_inverse(
                    c.feedback().map(|f| (f.d_fb, &f.gain[..])),
                    &du,
                    ns,
                    na,
                )?);
            }
            let has = invs[0].is_some();
            if invs.iter().any(|i| i.is_some() != has) || direct.is_some_and(|d| d != has) {
                return Err(ConfigError::OutOfRange {
                    what: "plant_d",
                    index: 0,
                    got: 0.0,
                    need: "the same direct path from u to a1 in every plant (all D_u zero or all nonzero)",
                });
            }
            direct = Some(has);
            let loop_inv = has.then(|| {
                let mut inv = vec![V::ZERO; ns * ns];
                for (l, i) in invs.iter().enumerate() {
                    set_lane(&mut inv, l, i.as_deref().unwrap_or(&[]));
                }
                inv
            });
            groups.push(GroupPlant { ss, d_u, loop_inv });
        }
        Ok(Self {
            guard: c.guard.clone(),
            n_lanes: plants.len(),
            nr,
            ns,
            na,
            lags,
            nk,
            h: sections(basis.h()),
            beta: basis.beta(),
            n_filter: sections(felms.n_filter()),
            banks: felms.banks().iter().map(sections).collect(),
            taps: felms.taps().cloned(),
            mixing,
            fb,
            groups,
            controller: controller.clone(),
        })
    }

    /// Number of lanes K.
    pub(super) fn n_lanes(&self) -> usize {
        self.n_lanes
    }

    /// Number of weights per lane.
    pub(super) fn n_weights(&self) -> usize {
        self.na * 2 * self.nr
    }

    /// The controller all lanes share.
    pub(super) fn controller(&self) -> &Controller {
        &self.controller
    }

    /// Every lane at the controller's state (weights, adapt flag), plant and filters at
    /// zero, lane `i` driven by [`LoopExcitation::new`] of `seeds[i]` with standard
    /// deviations `sigmas = [a0, n0, n1]` and `a0` optionally shaped by `shape`.
    pub(super) fn new_state(
        &self,
        seeds: &[u64],
        sigmas: [f64; 3],
        shape: Option<&Cascade>,
    ) -> Result<FeLmsLanesState<L>, ConfigError> {
        if seeds.len() != self.n_lanes {
            return Err(ConfigError::Size {
                what: "seeds",
                expected: self.n_lanes,
                got: seeds.len(),
            });
        }
        let (nr, ns, na) = (self.nr, self.ns, self.na);
        let nreg = 2 * nr;
        let nw = self.n_weights();
        let k = self.taps.as_ref().map_or(self.banks.len(), |t| t.outputs);
        let cs = self.controller.state();
        let zeros = |n: usize| vec![V::ZERO; n];
        let zz = |n: usize| vec![[V::ZERO; 2]; n];
        let mut groups = Vec::with_capacity(self.groups.len());
        for (g, chunk) in self.groups.iter().zip(seeds.chunks(L)) {
            let mut guard = Vec::with_capacity(L);
            let mut exc = Vec::with_capacity(L);
            let mut w = zeros(nw);
            for l in 0..L {
                let mut gs = self.guard.new_state(nr, ns, na, nw);
                gs.trust(cs.weights());
                guard.push(gs);
                set_lane(&mut w, l, cs.weights());
                let seed = chunk[l.min(chunk.len() - 1)];
                exc.push(LoopExcitation::new(nr, ns, sigmas, seed, shape.cloned())?);
            }
            groups.push(GroupState {
                x: zeros(g.ss.n),
                x_scratch: zeros(g.ss.n),
                h_z: zz(nr * self.h.len()),
                uff_z: zz(na * self.h.len()),
                n_z: zz(nreg * self.n_filter.len()),
                bank_z: self.banks.iter().map(|b| zz(ns * b.len())).collect(),
                mix_x: zeros(self.mixing.n),
                mix_scratch: zeros(self.mixing.n),
                phi: zeros(nreg),
                v: zeros(k * ns),
                diffs: zeros(self.taps.as_ref().map_or(0, |t| t.columns * ns)),
                last: zeros(self.taps.as_ref().map_or(0, |t| (t.columns - 1) * ns)),
                e: zeros(na),
                fb_z: zz(ns * self.fb.as_ref().map_or(0, |f| f.sections.len())),
                w,
                psi: zeros(nreg),
                u_ff: zeros(na),
                a0: zeros(nr),
                n0: zeros(nr),
                n1: zeros(ns),
                a0m: zeros(nr),
                y0: zeros(ns),
                y: zeros(ns),
                f0: zeros(ns),
                t: zeros(na),
                a1: zeros(ns),
                a1m: zeros(ns),
                plant_in: zeros(self.nk + na),
                lags: self.lags.new_state(),
                guard,
                exc,
            });
        }
        let saved = groups.first_mut().map_or(0, |g: &mut GroupState<L>| {
            let per_lane = [Skip::Basis, Skip::Update, Skip::Feedback]
                .into_iter()
                .map(|w| g.count(w))
                .max()
                .unwrap_or(0);
            L * per_lane
        });
        let big = nr.max(ns).max(na);
        Ok(FeLmsLanesState {
            groups,
            adapting: cs.is_adapting(),
            frame: vec![0.0; big],
            saved: vec![0.0; saved],
            lane: LaneScratch {
                u: vec![0.0; na],
                y: vec![0.0; ns],
                a1: vec![0.0; ns],
                a1m: vec![0.0; ns],
                f0: vec![0.0; ns],
                t: vec![0.0; na],
                mat: vec![0.0; ns * ns],
            },
        })
    }

    /// As [`super::LanesConfig::output_lens`].
    pub(super) fn output_lens(
        &self,
        n_samples: u64,
        decimate: u64,
    ) -> Result<(usize, usize), ConfigError> {
        let limits = Limits::DEFAULT;
        let n = limits.check_arg(Limit::Samples, "n_samples", n_samples)?;
        let d = limits.check_arg(Limit::Samples, "decimate", decimate)?;
        let (k, nw) = (self.n_lanes as u64, self.n_weights() as u64);
        let snaps = n_snapshots(n, d) as u64;
        limits.check_values("J and w_hist", &[&[k, n_samples], &[k, snaps, nw]])?;
        // Within max_values, so neither product overflows.
        Ok(((k * n_samples) as usize, (k * snaps * nw) as usize))
    }

    /// [`LanesConfig::run`] on a given kernel path.
    pub(super) fn run_on(
        &self,
        path: crate::simd::KernelPath,
        state: &mut FeLmsLanesState<L>,
        j_out: &mut [f64],
        w_out: &mut [f64],
        n_samples: usize,
        decimate: usize,
    ) -> Result<(), ConfigError> {
        let (j_len, w_len) = self.output_lens(n_samples as u64, decimate as u64)?;
        for (what, expected, got) in [
            ("j_out", j_len, j_out.len()),
            ("w_out", w_len, w_out.len()),
            ("state", self.groups.len(), state.groups.len()),
        ] {
            if expected != got {
                return Err(ConfigError::Size {
                    what,
                    expected,
                    got,
                });
            }
        }
        // One dispatch for the whole run: the lane loops are compiled for the CPU's widest
        // SIMD registers, with its fused multiply-add (`a`) on the dispatched paths.
        struct Run<'r, const L: usize> {
            cfg: &'r FeLmsLanes<L>,
            state: &'r mut FeLmsLanesState<L>,
            j_out: &'r mut [f64],
            w_out: &'r mut [f64],
            n_samples: usize,
            decimate: usize,
        }
        impl<const L: usize> crate::simd::Kernel for Run<'_, L> {
            type Output = ();
            #[inline(always)]
            fn run<A: Arith>(self, a: A) {
                let Run {
                    cfg,
                    state,
                    j_out,
                    w_out,
                    n_samples,
                    decimate,
                } = self;
                let FeLmsLanesState {
                    groups,
                    adapting,
                    frame,
                    saved,
                    lane,
                } = state;
                let (k, nw) = (cfg.n_lanes, cfg.n_weights());
                let n_snap = n_snapshots(n_samples, decimate);
                for (gi, (g, st)) in cfg.groups.iter().zip(groups.iter_mut()).enumerate() {
                    let real = (k - gi * L).min(L);
                    let mut snap = 0;
                    for s in 0..n_samples {
                        let j = cfg.sample(a, g, st, *adapting, frame, saved, lane);
                        for (l, j) in j.iter().take(real).enumerate() {
                            j_out[(gi * L + l) * n_samples + s] = *j;
                        }
                        if decimate != 0 && (s + 1) % decimate == 0 && snap < n_snap {
                            for l in 0..real {
                                let row = ((gi * L + l) * n_snap + snap) * nw;
                                get_lane(&st.w, l, &mut w_out[row..row + nw]);
                            }
                            snap += 1;
                        }
                    }
                }
            }
        }
        crate::simd::run_on(
            path,
            Run {
                cfg: self,
                state,
                j_out,
                w_out,
                n_samples,
                decimate,
            },
        );
        Ok(())
    }

    /// The weights of lane `lane` now.
    pub(super) fn weights(&self, state: &FeLmsLanesState<L>, lane: usize) -> Vec<f64> {
        let mut w = vec![0.0; self.n_weights()];
        get_lane(&state.groups[lane / L].w, lane % L, &mut w);
        w
    }

    /// The guard state of lane `lane` (fault counts, latched bits).
    pub(super) fn guard_of(state: &FeLmsLanesState<L>, lane: usize) -> &GuardState {
        &state.groups[lane / L].guard[lane % L]
    }

    /// Before a lane-wide step: the lanes that skip it (`what`) saved into `saved`; `true` if
    /// there are any, for [`Self::put_back`] after the step. The basis is skipped by lanes
    /// with a bad `a0`, the update and the feedback bank by every lane on a guard path.
    /// (Two calls around the step rather than one taking the step as a closure: a closure is
    /// compiled with its own function's target features, not the dispatched ones, so the
    /// step inside it would run without AVX and with a software `mul_add`.)
    #[inline(always)]
    fn set_aside(
        st: &mut GroupState<L>,
        skips: &[Option<Skip>; L],
        what: Skip,
        saved: &mut [f64],
    ) -> bool {
        if !skips.iter().any(|s| Self::skips(*s, what)) {
            return false;
        }
        // Rare: a guard path on some lane.
        Self::keep_skipped(st, skips, what, saved, true);
        true
    }

    /// After the step: the lanes [`Self::set_aside`] saved put back as they were.
    #[inline(always)]
    fn put_back(
        st: &mut GroupState<L>,
        skips: &[Option<Skip>; L],
        what: Skip,
        saved: &mut [f64],
        aside: bool,
    ) {
        if aside {
            Self::keep_skipped(st, skips, what, saved, false);
        }
    }

    /// Whether a lane marked `s` skips the step `what`.
    #[inline(always)]
    fn skips(s: Option<Skip>, what: Skip) -> bool {
        match what {
            Skip::Basis => s == Some(Skip::Basis),
            _ => s.is_some(),
        }
    }

    #[inline(never)]
    fn keep_skipped(
        st: &mut GroupState<L>,
        skips: &[Option<Skip>; L],
        what: Skip,
        saved: &mut [f64],
        save: bool,
    ) {
        let n = st.count(what);
        for l in (0..L).filter(|&l| Self::skips(skips[l], what)) {
            st.keep(what, l, &mut saved[l * n..(l + 1) * n], save);
        }
    }

    /// One sample of a group: the order of `ClosedLoopConfig::sample` on every lane.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn sample<A: Arith>(
        &self,
        a: A,
        g: &GroupPlant<L>,
        st: &mut GroupState<L>,
        adapting: bool,
        frame: &mut [f64],
        saved: &mut [f64],
        ls: &mut LaneScratch,
    ) -> [f64; L] {
        let (nr, ns) = (self.nr, self.ns);
        let guard = &self.guard;
        // The signals of this sample.
        for l in 0..L {
            let e = &mut st.exc[l];
            e.a0.frame(&mut frame[..nr]);
            set_lane(&mut st.a0, l, &frame[..nr]);
            if let Some(n0) = &mut e.n0 {
                n0.frame(&mut frame[..nr]);
                set_lane(&mut st.n0, l, &frame[..nr]);
            }
            if let Some(n1) = &mut e.n1 {
                n1.frame(&mut frame[..ns]);
                set_lane(&mut st.n1, l, &frame[..ns]);
            }
        }
        for ((m, a), n) in st.a0m.iter_mut().zip(&st.a0).zip(&st.n0) {
            for l in 0..L {
                m[l] = a[l] + n[l];
            }
        }
        st.plant_in[..nr].copy_from_slice(&st.a0);
        self.lags.read(&st.lags, &mut st.plant_in[nr..self.nk]);
        g.ss.free_output(a, &st.x, &st.plant_in[..self.nk], &mut st.y0);
        // 1. a0m checked; the basis gives u_FF where it is good.
        let mut skip = [None; L];
        let mut bits = [0u32; L];
        for l in 0..L {
            get_lane(&st.a0m, l, &mut frame[..nr]);
            bits[l] = guard.check_input(&mut st.guard[l], &frame[..nr], 0);
            if bits[l] != 0 {
                skip[l] = Some(Skip::Basis);
            }
        }
        let aside = Self::set_aside(st, &skip, Skip::Basis, saved);
        self.basis(a, st);
        Self::put_back(st, &skip, Skip::Basis, saved, aside);
        // 2-3. The loop solved on every lane; a resuming lane solves it on its own.
        self.solve(a, g, st);
        for l in 0..L {
            if bits[l] != 0 {
                continue;
            }
            let scale = guard.resume_scale(&st.guard[l]);
            if scale != 1.0 {
                self.solve_general(a, g, st, l, scale, ls);
            }
            get_lane(&st.a1m, l, &mut frame[..ns]);
            bits[l] = guard.check_input(&mut st.guard[l], &frame[..ns], 1);
            bits[l] |= guard.out_of_range_test(
                &mut st.guard[l],
                &mut LaneWeights { w: &mut st.w, l },
                bits[l],
                adapting,
            );
        }
        // Bad data: the policy's output, the plant's answer to it.
        let mut j = [0.0; L];
        for l in 0..L {
            if bits[l] != 0 {
                skip[l] = Some(skip[l].unwrap_or(Skip::Update));
                get_lane(&st.plant_in[self.nk..], l, &mut ls.u);
                j[l] = guard.hold(&mut st.guard[l], bits[l], &mut ls.u);
                set_lane(&mut st.plant_in[self.nk..], l, &ls.u);
                self.open_response(g, st, l, ls);
                continue;
            }
            guard.resumed(&mut st.guard[l]);
            get_lane(&st.plant_in[self.nk..], l, &mut ls.u);
            let (_, nonfinite) = guard.limit(&mut ls.u);
            if nonfinite {
                j[l] = self.fail(g, st, l, ls);
                skip[l] = Some(Skip::Update);
            }
        }
        // 4. The update algorithm measures on the good lanes.
        let aside = Self::set_aside(st, &skip, Skip::Update, saved);
        self.measure(a, st);
        Self::put_back(st, &skip, Skip::Update, saved, aside);
        let jj = dot(a, &st.e, &st.e);
        let power = dot(a, &st.phi, &st.phi);
        let mut mu = [0.0; L];
        let mut adapt = [false; L];
        let c = self.controller.config();
        for l in 0..L {
            if skip[l].is_some() {
                continue;
            }
            let m = c.mu_bar() / (c.eps() + power[l]);
            if !(jj[l].is_finite() && m.is_finite() && m > 0.0) {
                j[l] = self.fail(g, st, l, ls);
                skip[l] = Some(Skip::Feedback);
                continue;
            }
            guard.observe(&mut st.guard[l], jj[l] * m);
            adapt[l] = adapting && guard.may_adapt(&st.guard[l], false);
            // the guard's factor on the step, halved at every divergence (as the single loop)
            mu[l] = m * st.guard[l].step_scale();
            j[l] = jj[l];
        }
        // The rank-one update (34) on the adapting lanes, ||w||^2 for the guard.
        if adapt.iter().any(|a| *a) {
            let nreg = 2 * nr;
            // A lane that does not adapt gets the step 0: `w + (-0) p` is `w` for the finite
            // `phi` every lane has here (a non-finite one took the `fail` path, which zeroes
            // it), but for the sign of a zero weight. A select per weight instead compiles to
            // a branch per lane and weight.
            for (row, e) in st.w.chunks_exact_mut(nreg).zip(&st.e) {
                let mut g = V::ZERO;
                for l in 0..L {
                    g[l] = if adapt[l] { -(mu[l] * e[l]) } else { -0.0 };
                }
                for (w, p) in row.iter_mut().zip(&st.phi) {
                    *w = madd(a, g, *p, *w);
                }
            }
        }
        let norm2 = dot(a, &st.w, &st.w);
        for l in 0..L {
            if skip[l].is_some() {
                continue;
            }
            get_lane(&st.plant_in[self.nk..], l, &mut ls.u);
            let mut w = LaneWeights { w: &mut st.w, l };
            guard.good(
                &mut st.guard[l],
                &mut w,
                &ls.u,
                jj[l],
                norm2[l],
                adapting,
                adapt[l],
                false,
            );
        }
        // 5. The feedback bank advanced with a1m on the good lanes.
        if let Some(fb) = &self.fb {
            let aside = Self::set_aside(st, &skip, Skip::Feedback, saved);
            let n = fb.sections.len();
            if n > 0 {
                for (z, x) in st.fb_z.chunks_exact_mut(n).zip(&st.a1m) {
                    let mut v = *x;
                    for (ba, z) in fb.sections.iter().zip(z) {
                        v = biquad(a, ba, z, v);
                    }
                }
            }
            Self::put_back(st, &skip, Skip::Feedback, saved, aside);
        }
        // 6. The plant with [a0; taps; u], then [a0; u] into the delay lines.
        g.ss.update(a, &mut st.x, &mut st.x_scratch, &st.plant_in);
        self.lags
            .push(&mut st.lags, &st.a0, &st.plant_in[self.nk..]);
        j
    }

    /// Eq. (25) and (27) on every lane: `psi = [a0m; beta H a0m]`, `u_FF = H (W psi)`.
    #[inline(always)]
    fn basis<A: Arith>(&self, a: A, st: &mut GroupState<L>) {
        let nr = self.nr;
        let (head, tail) = st.psi.split_at_mut(nr);
        head.copy_from_slice(&st.a0m);
        bank(a, &self.h, &mut st.h_z, &st.a0m, tail);
        for v in tail.iter_mut() {
            for l in 0..L {
                v[l] *= self.beta;
            }
        }
        let nreg = 2 * nr;
        for (u, row) in st.u_ff.iter_mut().zip(st.w.chunks_exact(nreg)) {
            *u = dot(a, row, &st.psi);
        }
        bank_in_place(a, &self.h, &mut st.uff_z, &mut st.u_ff);
    }

    /// The FeLMS measurement (31) on every lane: `phi = N psi`, `e = F a1m`.
    #[inline(always)]
    fn measure<A: Arith>(&self, a: A, st: &mut GroupState<L>) {
        bank(a, &self.n_filter, &mut st.n_z, &st.psi, &mut st.phi);
        let ns = self.ns;
        if let Some(t) = &self.taps {
            bank(
                a,
                &self.banks[0],
                &mut st.bank_z[0],
                &st.a1m,
                &mut st.diffs[..ns],
            );
            // As felms::differences and felms::combine_taps_with, lane by lane.
            for (j, last) in st.last.chunks_exact_mut(ns).enumerate() {
                let (done, next) = st.diffs.split_at_mut((j + 1) * ns);
                for ((d, x), old) in next[..ns]
                    .iter_mut()
                    .zip(&done[j * ns..])
                    .zip(last.iter_mut())
                {
                    for l in 0..L {
                        d[l] = x[l] - old[l];
                    }
                    *old = *x;
                }
            }
            for (row, v) in t
                .values
                .chunks_exact(t.columns)
                .zip(st.v.chunks_exact_mut(ns))
            {
                v.fill(V::ZERO);
                for (&c, d) in row.iter().zip(st.diffs.chunks_exact(ns)) {
                    if c != 0.0 {
                        for (v, d) in v.iter_mut().zip(d) {
                            *v = madd(a, c, *d, *v);
                        }
                    }
                }
            }
        } else {
            for ((b, z), v) in self
                .banks
                .iter()
                .zip(&mut st.bank_z)
                .zip(st.v.chunks_exact_mut(ns))
            {
                bank(a, b, z, &st.a1m, v);
            }
        }
        self.mixing.free_output(a, &st.mix_x, &st.v, &mut st.e);
        self.mixing
            .update(a, &mut st.mix_x, &mut st.mix_scratch, &st.v);
    }

    /// The control law `t = u_FF - G m` into `u` (no clamp, no resume).
    #[inline(always)]
    fn law<A: Arith>(&self, a: A, st: &mut GroupState<L>, from_f0: bool) {
        let nk = self.nk;
        st.t.copy_from_slice(&st.u_ff);
        if let Some(fb) = &self.fb {
            add_mul(
                a,
                &fb.neg_gain,
                if from_f0 { &st.f0 } else { &st.a1m },
                &mut st.t,
            );
        }
        st.plant_in[nk..].copy_from_slice(&st.t);
    }

    /// The loop of `ClosedLoopConfig::solve` with every actuator free, no override, `s = 1`.
    #[inline(always)]
    fn solve<A: Arith>(&self, a: A, g: &GroupPlant<L>, st: &mut GroupState<L>) {
        let nk = self.nk;
        let d = self.fb.as_ref().map_or(0.0, |f| f.d_fb);
        match &self.fb {
            Some(fb) => bank_free(a, &fb.sections, &st.fb_z, &mut st.f0),
            None => st.f0.fill(V::ZERO),
        }
        for ((m, f), n) in st.a1m.iter_mut().zip(&st.f0).zip(&st.n1) {
            *m = madd(a, d, *n, *f);
        }
        self.law(a, st, false);
        st.y.copy_from_slice(&st.y0);
        add_mul(a, &g.d_u, &st.plant_in[nk..], &mut st.y);
        match &g.loop_inv {
            Some(inv) => {
                st.a1.fill(V::ZERO);
                add_mul(a, inv, &st.y, &mut st.a1);
            }
            None => st.a1.copy_from_slice(&st.y),
        }
        for ((m, a), n) in st.a1m.iter_mut().zip(&st.a1).zip(&st.n1) {
            for l in 0..L {
                m[l] = a[l] + n[l];
            }
        }
        for (f, m) in st.f0.iter_mut().zip(&st.a1m) {
            *f = madd(a, d, *m, *f);
        }
        self.law(a, st, true);
    }

    /// `ClosedLoopConfig::solve` for lane `l` alone with the resume weight `scale < 1`
    /// (every actuator free, no override): elimination in place.
    fn solve_general<A: Arith>(
        &self,
        a: A,
        g: &GroupPlant<L>,
        st: &mut GroupState<L>,
        l: usize,
        scale: f64,
        ls: &mut LaneScratch,
    ) {
        let (nk, ns, na) = (self.nk, self.ns, self.na);
        let fb = self.fb.as_ref();
        let d = fb.map_or(0.0, |f| f.d_fb);
        let at = |v: &[V<L>], i: usize| v[i][l];
        match fb {
            Some(fb) => {
                let n = fb.sections.len();
                let mut f = [V::ZERO; 1];
                for i in 0..ns {
                    bank_free(a, &fb.sections, &st.fb_z[i * n..(i + 1) * n], &mut f);
                    ls.f0[i] = f[0][l];
                }
            }
            None => ls.f0.fill(0.0),
        }
        for i in 0..ns {
            ls.a1m[i] = ls.f0[i] + d * at(&st.n1, i);
        }
        let u_from = &st.guard[l].u_from;
        let law = |m: &[f64], t: &mut [f64], u: &mut [f64]| {
            for i in 0..na {
                t[i] = at(&st.u_ff, i);
            }
            if let Some(fb) = fb {
                scalar_add_mul(&fb.neg_gain, m, t);
            }
            for (t, &from) in t.iter_mut().zip(u_from) {
                *t = from + scale * (*t - from);
            }
            u.copy_from_slice(t);
        };
        law(&ls.a1m, &mut ls.t, &mut ls.u);
        for i in 0..ns {
            ls.y[i] = at(&st.y0, i);
        }
        for (j, &u) in ls.u.iter().enumerate() {
            for i in 0..ns {
                ls.y[i] += g.d_u[j * ns + i][l] * u;
            }
        }
        let m = &mut ls.mat;
        for i in 0..ns {
            for j in 0..ns {
                let mut v = f64::from(i == j);
                if let Some(fb) = fb {
                    let dg: f64 = (0..na)
                        .map(|k| g.d_u[k * ns + i][l] * fb.gain[k * ns + j])
                        .sum();
                    v += scale * d * dg;
                }
                m[i * ns + j] = v;
            }
        }
        ls.a1.copy_from_slice(&ls.y);
        if !linalg::solve_in_place(ns, m, &mut ls.a1) {
            ls.a1.copy_from_slice(&ls.y);
        }
        for i in 0..ns {
            ls.a1m[i] = ls.a1[i] + at(&st.n1, i);
            ls.f0[i] += d * ls.a1m[i];
        }
        law(&ls.f0, &mut ls.t, &mut ls.u);
        set_lane(&mut st.a1, l, &ls.a1);
        set_lane(&mut st.a1m, l, &ls.a1m);
        set_lane(&mut st.f0, l, &ls.f0);
        set_lane(&mut st.t, l, &ls.t);
        set_lane(&mut st.plant_in[nk..], l, &ls.u);
    }

    /// With `u` given: `a1 = y0 + D_u u`, `a1m = a1 + n1` for lane `l`.
    fn open_response(
        &self,
        g: &GroupPlant<L>,
        st: &mut GroupState<L>,
        l: usize,
        ls: &mut LaneScratch,
    ) {
        let (nk, ns) = (self.nk, self.ns);
        get_lane(&st.y0, l, &mut ls.a1);
        get_lane(&st.plant_in[nk..], l, &mut ls.u);
        for (j, &u) in ls.u.iter().enumerate() {
            for i in 0..ns {
                ls.a1[i] += g.d_u[j * ns + i][l] * u;
            }
        }
        for i in 0..ns {
            ls.a1m[i] = ls.a1[i] + st.n1[i][l];
        }
        set_lane(&mut st.a1, l, &ls.a1);
        set_lane(&mut st.a1m, l, &ls.a1m);
    }

    /// A non-finite output on lane `l`: filters reset, weights rolled back, the policy's
    /// output held and the plant's answer to it; returns `J`.
    fn fail(
        &self,
        g: &GroupPlant<L>,
        st: &mut GroupState<L>,
        l: usize,
        ls: &mut LaneScratch,
    ) -> f64 {
        let nk = self.nk;
        st.reset_lane(l);
        let gs = &mut st.guard[l];
        self.guard
            .roll_back(gs, &mut LaneWeights { w: &mut st.w, l });
        get_lane(&st.plant_in[nk..], l, &mut ls.u);
        let j = self
            .guard
            .hold(gs, flags::NONFINITE_OUTPUT | flags::ROLLED_BACK, &mut ls.u);
        set_lane(&mut st.plant_in[nk..], l, &ls.u);
        self.open_response(g, st, l, ls);
        j
    }
}
