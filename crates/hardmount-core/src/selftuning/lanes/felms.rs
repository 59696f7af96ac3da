//! The lanes' vector form of the paper's controller (the generalized FIR basis, the FeLMS
//! update, no actuator limits): its controller step on lane vectors, inside the one sample
//! of every closed loop ([`super::super::loop_kernel`]). The basis's regressor and output
//! and the update's measurement and weight step are the scalar controller's own code
//! ([`GeneralizedFir::regressor_of`], [`FeLms::measure_of`], ...), run on lane vectors
//! ([`super::super::value::Val`]); what is this form's own is the guard's sequence around
//! them, per lane with the scalar guard code: a lane whose sample takes a guard path (bad
//! data, a non-finite output) has that step undone on its own (its states set aside and put
//! back), so the common sample costs nothing extra. The tests hold each lane to its single
//! loop. The form is kept because it runs the paper's sweeps 1.8x faster than lanes whose
//! controllers run one by one (docs/kernel.md, "Many plants per call: lanes").

// The per-lane scalar steps (guards, transposes) index lane arrays side by side on purpose;
// the lane-wide arithmetic goes through the `Arith` lane operations.
#![allow(clippy::needless_range_loop)]

use alloc::{vec, vec::Vec};

use super::super::basis::FeedforwardBasis;
use super::super::controller::Controller;
use super::super::felms::{FeLms, FeLmsState};
use super::super::generalized_fir::{GeneralizedFir, GeneralizedFirState};
use super::super::guard::{flags, Guard, GuardState, Weights};
use super::super::loop_kernel::{Controllers, Frames, LaneScratch, LoopPlant};
use super::super::update::{UpdateAlgorithm, UpdateSpec};
use super::super::value::Val;
use super::super::{Dims, SelfTuningConfig, SelfTuningState, SsMatrices};
use super::{bank_free, biquad, dot, GroupPlant, LaneModal, LaneStates, V};
use crate::simd::Arith;
use crate::{Cascade, ConfigError};

/// The paper's controller's coefficients, shared by every lane: its basis and update (the
/// scalar controller's own, whose steps run on lane vectors), the mixing system on lane
/// vectors, the feedback cascade.
#[derive(Debug, Clone)]
pub(super) struct VectorFeLms<const L: usize> {
    guard: Guard,
    mu_bar: f64,
    eps: f64,
    dims: Dims,
    basis: GeneralizedFir,
    update: FeLms,
    mixing: LaneModal<L, f64>,
    /// The feedback cascade, when there is feedback.
    fb: Option<Cascade>,
}

/// The controller states of one group of `L` lanes, every lane's side by side.
#[derive(Debug, Clone)]
pub(super) struct VectorState<const L: usize> {
    basis: GeneralizedFirState<V<L>>,
    update: FeLmsState<V<L>, LaneStates<L>>,
    fb_z: Vec<[V<L>; 2]>,
    w: Vec<V<L>>,
    psi: Vec<V<L>>,
    guard: Vec<GuardState>,
    adapting: bool,
    /// The lanes whose `psi` did not move on this sample (bad `a0m`): their `N` does not
    /// either. A lane with a bad `a1m` (held) runs `N` on its `psi` (`Update::held`).
    no_psi: [bool; L],
    /// Per-lane scratch: the saved states of the lanes that skip a step (`N`'s apart, it is
    /// set aside with the update's), a frame.
    saved: Vec<f64>,
    saved_regressor: Vec<f64>,
    frame: Vec<f64>,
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

impl<const L: usize> VectorState<L> {
    /// `f` on every state array of the step `what`, in one order.
    fn visit(&mut self, what: Skip, f: &mut dyn FnMut(&mut [V<L>])) {
        match what {
            Skip::Basis => {
                f(self.basis.h.as_flattened_mut());
                f(self.basis.uff.as_flattened_mut());
                f(&mut self.psi);
            }
            Skip::Regressor => {
                let u = &mut self.update;
                f(u.n.as_flattened_mut());
                f(&mut u.newest);
                f(&mut u.newest_phi);
                f(&mut u.phi);
            }
            Skip::Update => {
                let u = &mut self.update;
                for b in &mut u.banks {
                    f(b.as_flattened_mut());
                }
                f(&mut u.mixing.x);
                f(&mut u.v);
                f(&mut u.diffs);
                f(&mut u.last);
                f(&mut u.e);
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

    /// Where the lanes that skip `what` are set aside: `N`'s states apart from the rest, as
    /// they are set aside together with the update's.
    fn saved_for(&mut self, what: Skip) -> &mut Vec<f64> {
        match what {
            Skip::Regressor => &mut self.saved_regressor,
            _ => &mut self.saved,
        }
    }

    /// `reset_filters` of the scalar controller for lane `l`: every filter state zeroed.
    fn reset_lane(&mut self, l: usize) {
        for what in [Skip::Basis, Skip::Regressor, Skip::Update, Skip::Feedback] {
            self.visit(what, &mut |a| a.iter_mut().for_each(|v| v[l] = 0.0));
        }
    }
}

/// Which step of a sample a lane skips (the scalar loop does not run it for that lane).
#[derive(Clone, Copy, PartialEq)]
enum Skip {
    Basis,
    /// `N psi`: skipped only where `psi` did not move on.
    Regressor,
    Update,
    Feedback,
}

impl<const L: usize> VectorFeLms<L> {
    /// The vector form of `controller`: the paper's controller only ([`super::LanesForm`]).
    pub(super) fn new(controller: &Controller) -> Result<Self, ConfigError> {
        let c = controller.config();
        let FeedforwardBasis::GeneralizedFir(basis) = c.basis() else {
            return Err(ConfigError::UnknownName {
                what: "basis for the lanes' vector form",
                known: &["generalized_fir"],
            });
        };
        let (UpdateAlgorithm::FeLms(felms), UpdateSpec::FeLms(felms_spec)) =
            (c.update(), &controller.spec().update)
        else {
            return Err(ConfigError::UnknownName {
                what: "update for the lanes' vector form",
                known: &["felms"],
            });
        };
        if c.guard.has_limits() {
            return Err(ConfigError::NotInForm {
                form: "vector",
                runs: "the generalized FIR basis with FeLMS and no actuator limits",
                instead: "per_lane",
            });
        }
        let (ns, na) = (c.n_sens(), c.n_act());
        let m = &felms_spec.mixing;
        let mix = SsMatrices {
            n_states: m.n_states,
            a: &m.a,
            b: &m.b,
            c: &m.c,
            d: &m.d,
        };
        let k = felms.outputs();
        let mixing = LaneModal::new(&[mix], k * ns, na, ["mix_a", "mix_b", "mix_c", "mix_d"])?;
        Ok(Self {
            guard: c.guard.clone(),
            mu_bar: c.mu_bar(),
            eps: c.eps(),
            dims: c.dims(),
            basis: basis.clone(),
            update: felms.clone(),
            mixing,
            fb: c.feedback().map(|f| f.cascade().clone()),
        })
    }

    /// A group's states at `start` (its weights and adapt flag, a fresh guard that trusts
    /// them), every filter at zero.
    pub(super) fn new_state(
        &self,
        c: &SelfTuningConfig,
        start: &SelfTuningState,
    ) -> VectorState<L> {
        let d = self.dims;
        let (nr, ns, na) = (d.n_ref, d.n_sens, d.n_act);
        let nreg = c.n_regressor();
        let nw = c.n_weights();
        let mut w = vec![V::ZERO; nw];
        let mut guard = Vec::with_capacity(L);
        for l in 0..L {
            let mut gs = self.guard.new_state(nr, ns, na, nw);
            gs.trust(start.weights());
            guard.push(gs);
            set_lane(&mut w, l, start.weights());
        }
        let mixing = LaneStates {
            x: vec![V::ZERO; self.mixing.n],
            scratch: vec![V::ZERO; self.mixing.n],
        };
        let mut st = VectorState {
            basis: self.basis.state_of(d),
            update: self.update.state_of(nreg, d, mixing),
            fb_z: self
                .fb
                .as_ref()
                .map_or_else(Vec::new, |f| <V<L> as Val>::bank_state(f, ns)),
            w,
            psi: vec![V::ZERO; nreg],
            guard,
            adapting: start.is_adapting(),
            no_psi: [false; L],
            saved: Vec::new(),
            saved_regressor: Vec::new(),
            frame: vec![0.0; nr.max(ns).max(na)],
        };
        let per_lane = [Skip::Basis, Skip::Update, Skip::Feedback]
            .into_iter()
            .map(|w| st.count(w))
            .max()
            .unwrap_or(0);
        st.saved = vec![0.0; L * per_lane];
        st.saved_regressor = vec![0.0; L * st.count(Skip::Regressor)];
        st
    }

    /// The weights of lane `l`.
    pub(super) fn weights(st: &VectorState<L>, l: usize) -> Vec<f64> {
        let mut w = vec![0.0; st.w.len()];
        get_lane(&st.w, l, &mut w);
        w
    }

    /// The guard state of lane `l`.
    pub(super) fn guard_of(st: &VectorState<L>, l: usize) -> &GuardState {
        &st.guard[l]
    }

    /// Before a lane-wide step: the lanes that skip it (`skip[l]`) saved into `saved`; `true`
    /// if there are any, for [`Self::put_back`] after the step. (Two calls around the step
    /// rather than one taking the step as a closure: a closure is compiled with its own
    /// function's target features, not the dispatched ones, so the step inside it would run
    /// without AVX and with a software `mul_add`.)
    #[inline(always)]
    fn set_aside(st: &mut VectorState<L>, skip: &[bool], what: Skip) -> bool {
        if !skip.iter().take(L).any(|s| *s) {
            return false;
        }
        // Rare: a guard path on some lane.
        Self::keep_skipped(st, skip, what, true);
        true
    }

    /// After the step: the lanes [`Self::set_aside`] saved put back as they were.
    #[inline(always)]
    fn put_back(st: &mut VectorState<L>, skip: &[bool], what: Skip, aside: bool) {
        if aside {
            Self::keep_skipped(st, skip, what, false);
        }
    }

    #[inline(never)]
    fn keep_skipped(st: &mut VectorState<L>, skip: &[bool], what: Skip, save: bool) {
        let n = st.count(what);
        let mut saved = core::mem::take(st.saved_for(what));
        for l in (0..L).filter(|&l| skip[l]) {
            st.keep(what, l, &mut saved[l * n..(l + 1) * n], save);
        }
        *st.saved_for(what) = saved;
    }

    /// Eq. (25) and (27) on every lane: the basis's own steps on lane vectors.
    #[inline(always)]
    fn basis<A: Arith>(&self, a: A, st: &mut VectorState<L>, a0m: &[V<L>], u_ff: &mut [V<L>]) {
        self.basis.regressor_of(a, &mut st.basis, a0m, &mut st.psi);
        self.basis.output_of(a, &mut st.basis, &st.w, &st.psi, u_ff);
    }

    /// A non-finite output on lane `l`: filters reset, weights rolled back, the policy's
    /// output held in `u` (lane `l`'s); returns `J`.
    fn fail(&self, st: &mut VectorState<L>, l: usize, u: &mut [f64]) -> f64 {
        st.reset_lane(l);
        let gs = &mut st.guard[l];
        self.guard
            .roll_back(gs, &mut LaneWeights { w: &mut st.w, l });
        self.guard
            .hold(gs, flags::NONFINITE_OUTPUT | flags::ROLLED_BACK, u)
    }
}

/// A group's vector-form controllers, bound for a sample.
pub(super) struct Vector<'a, const L: usize> {
    pub cfg: &'a VectorFeLms<L>,
    pub st: &'a mut VectorState<L>,
}

type P<const L: usize> = GroupPlant<L>;

impl<const L: usize> Vector<'_, L> {
    /// Lane `l`'s weights into `dst`.
    #[inline(always)]
    pub(super) fn weights_into(&self, l: usize, dst: &mut [f64]) {
        get_lane(&self.st.w, l, dst);
    }
}

impl<const L: usize> Controllers<GroupPlant<L>> for Vector<'_, L> {
    #[inline(always)]
    fn states(&self) -> &[SelfTuningState] {
        &[]
    }

    /// The guard's check of every lane's `a0m`; the basis on every lane (a lane with a bad
    /// `a0m` set aside: its basis does not advance); the feedback banks' free output.
    #[inline(always)]
    fn feedforward<A: Arith>(
        &mut self,
        a: A,
        _: &SelfTuningConfig,
        fr: &mut Frames<V<L>>,
        ls: &mut LaneScratch,
    ) {
        let (cfg, st) = (self.cfg, &mut *self.st);
        let nr = cfg.dims.n_ref;
        let mut skip = [false; L];
        for l in 0..L {
            get_lane(&fr.a0m, l, &mut st.frame[..nr]);
            ls.bad[l] = cfg.guard.check_input(&mut st.guard[l], &st.frame[..nr], 0);
            skip[l] = ls.bad[l] != 0;
        }
        st.no_psi = skip;
        let aside = VectorFeLms::set_aside(st, &skip, Skip::Basis);
        cfg.basis(a, st, &fr.a0m, &mut fr.u_ff);
        VectorFeLms::put_back(st, &skip, Skip::Basis, aside);
        match &cfg.fb {
            Some(f) => bank_free(a, f.negated(), &st.fb_z, &mut fr.f0),
            None => fr.f0.fill(V::ZERO),
        }
    }

    #[inline(always)]
    fn resume_scale(&self, _: &SelfTuningConfig, l: usize) -> f64 {
        self.cfg.guard.resume_scale(&self.st.guard[l])
    }

    #[inline(always)]
    fn u_ff_lane<'a>(&'a self, u_ff: &'a [V<L>], l: usize, buf: &'a mut [f64]) -> &'a [f64] {
        P::<L>::view(u_ff, l, buf)
    }

    #[inline(always)]
    fn u_from(&self, l: usize) -> &[f64] {
        &self.st.guard[l].u_from
    }

    fn fb_free<A: Arith>(&self, a: A, _: &SelfTuningConfig, l: usize, f0: &mut [f64]) {
        match &self.cfg.fb {
            Some(c) => {
                let (s, n) = (c.negated(), c.len());
                let mut f = [V::ZERO; 1];
                for (i, f0) in f0.iter_mut().enumerate() {
                    bank_free(a, s, &self.st.fb_z[i * n..(i + 1) * n], &mut f);
                    *f0 = f[0][l];
                }
            }
            None => f0.fill(0.0),
        }
    }

    #[inline(always)]
    fn check_measurement<A: Arith>(
        &mut self,
        _: A,
        _: &SelfTuningConfig,
        l: usize,
        a1m: &[f64],
    ) -> u32 {
        let (g, st) = (&self.cfg.guard, &mut *self.st);
        let bits = g.check_input(&mut st.guard[l], a1m, 1);
        bits | g.out_of_range_test(
            &mut st.guard[l],
            &mut LaneWeights { w: &mut st.w, l },
            bits,
            st.adapting,
        )
    }

    #[inline(always)]
    fn hold(&mut self, _: &SelfTuningConfig, l: usize, bits: u32, u: &mut [f64]) -> f64 {
        self.cfg.guard.hold(&mut self.st.guard[l], bits, u)
    }

    #[inline(always)]
    fn resumed(&mut self, _: &SelfTuningConfig, l: usize) {
        self.cfg.guard.resumed(&mut self.st.guard[l]);
    }

    /// FeLMS on every lane with good data: the measurement (31) and the rank-one update (34)
    /// lane-wide, the step and the guard's book-keeping per lane; the feedback banks advance
    /// with `a1m` on the lanes whose output stands.
    #[inline(always)]
    fn adapt<A: Arith>(
        &mut self,
        a: A,
        _: &SelfTuningConfig,
        fr: &mut Frames<V<L>>,
        ls: &mut LaneScratch,
        nk: usize,
        j: &mut [f64],
    ) {
        let (cfg, st) = (self.cfg, &mut *self.st);
        let guard = &cfg.guard;
        let mut skip = [false; L];
        // `N` runs on every lane whose psi moved on, held ones included.
        let mut skip_n = st.no_psi;
        for l in 0..L {
            skip[l] = ls.bad[l] != 0;
            if skip[l] {
                continue;
            }
            get_lane(&fr.plant_in[nk..], l, &mut ls.u);
            let (_, nonfinite) = guard.limit(&mut ls.u);
            if nonfinite {
                j[l] = cfg.fail(st, l, &mut ls.u);
                set_lane(&mut fr.plant_in[nk..], l, &ls.u);
                ls.failed[l] = true;
                skip[l] = true;
                skip_n[l] = true;
            }
        }
        let aside_n = VectorFeLms::set_aside(st, &skip_n, Skip::Regressor);
        let aside = VectorFeLms::set_aside(st, &skip, Skip::Update);
        cfg.update
            .measure_of(a, &cfg.mixing, &mut st.update, &st.psi, &fr.a1m);
        VectorFeLms::put_back(st, &skip, Skip::Update, aside);
        VectorFeLms::put_back(st, &skip_n, Skip::Regressor, aside_n);
        let jj = dot(a, &st.update.e, &st.update.e);
        let power = dot(a, &st.update.phi, &st.update.phi);
        let mut mu = V::ZERO;
        let mut adapt = [false; L];
        for l in 0..L {
            if skip[l] {
                continue;
            }
            let m = cfg.mu_bar / (cfg.eps + power[l]);
            if !(jj[l].is_finite() && m.is_finite() && m > 0.0) {
                get_lane(&fr.plant_in[nk..], l, &mut ls.u);
                j[l] = cfg.fail(st, l, &mut ls.u);
                set_lane(&mut fr.plant_in[nk..], l, &ls.u);
                ls.failed[l] = true;
                skip[l] = true;
                continue;
            }
            guard.observe(&mut st.guard[l], jj[l] * m);
            adapt[l] = st.adapting && guard.may_adapt(&st.guard[l], false);
            // the guard's factor on the step, halved at every divergence (as the single loop)
            if adapt[l] {
                mu[l] = m * st.guard[l].step_scale();
            }
            j[l] = jj[l];
        }
        // The rank-one update (34) on the adapting lanes (the others step by 0), ||w||^2 for
        // the guard.
        if adapt.iter().any(|a| *a) {
            cfg.update.update_of(a, &st.update, &mut st.w, mu);
        }
        let norm2 = dot(a, &st.w, &st.w);
        for l in 0..L {
            if skip[l] {
                continue;
            }
            get_lane(&fr.plant_in[nk..], l, &mut ls.u);
            let mut w = LaneWeights { w: &mut st.w, l };
            guard.good(
                &mut st.guard[l],
                &mut w,
                &ls.u,
                jj[l],
                norm2[l],
                st.adapting,
                adapt[l],
                false,
            );
        }
        // The feedback banks advanced with a1m on the lanes whose output stands.
        if let Some(c) = &cfg.fb {
            let aside = VectorFeLms::set_aside(st, &skip, Skip::Feedback);
            let (s, n) = (c.negated(), c.len());
            if n > 0 {
                for (z, x) in st.fb_z.chunks_exact_mut(n).zip(&fr.a1m) {
                    let mut v = *x;
                    for (ba, z) in s.iter().zip(z) {
                        v = biquad(a, ba, z, v);
                    }
                }
            }
            VectorFeLms::put_back(st, &skip, Skip::Feedback, aside);
        }
    }
}
