//! K closed loops per call: one controller design around K plants of the same structure
//! and sizes but their own coefficients (a sweep's perturbed plants), each driven by its
//! own seeded excitation ([`crate::excitation`]).
//!
//! A lane is a closed loop of [`super::closed_loop::ClosedLoopConfig`]: the sample is the
//! one of `selftuning/loop_kernel.rs`, and each lane runs its own controller state through the
//! one controller configuration, so every basis, update, feedback and guard rail (actuator
//! limits included) runs in lanes, and a lane is its single loop to rounding. What the lanes
//! add is the plant side on lane vectors: the lanes are run in groups of `L` (the
//! bindings' [`LANES`], 8: one AVX-512 register of `f64`, two AVX2 ones), the lane index
//! innermost in every plant state and coefficient (a cache-line aligned `V<L>` per value),
//! so that the plant's free output and update, `D_u u`, the loop inverse and the feedback
//! gain are runs of whole-register operations on `L` independent lanes
//! ([`crate::simd::Arith::mul_add_lanes`]). K need not be a multiple of `L`: the last group
//! is padded with copies of its last lane, whose results are dropped.
//!
//! The paper's controller (the generalized FIR basis and FeLMS, without actuator limits)
//! runs its controller step on lane vectors too (`lanes/felms.rs`: the basis's and the update's own
//! steps on lane vectors, `Val`), 1.8x faster per lane than its controllers one by one;
//! [`LanesForm`] says which form a [`LanesConfig`] runs.
//!
//! Plants may read past inputs on delay lines ([`LanesConfig::with_lags`], one tap
//! structure for all lanes). Allocates in [`LanesConfig::new`] and
//! [`LanesConfig::new_state`], never in [`LanesConfig::run`]. The lanes, samples and
//! decimation a caller asks for are checked against [`Limits`] before anything is built,
//! and [`LanesConfig::output_lens`] sizes a run's outputs within them.

// The per-lane steps index lane arrays side by side on purpose; the lane-wide arithmetic
// goes through the `Arith` lane operations.
#![allow(clippy::needless_range_loop)]

use alloc::{vec, vec::Vec};

use super::controller::Controller;
use super::feedback::SkyhookFeedback;
use super::guard::GuardState;
use super::loop_kernel::{Controllers, EachLane, Frames, LaneScratch, Loop, LoopPlant, LoopState};
use super::{n_snapshots, SelfTuningState, SsMatrices};
use crate::container::{Limit, Limits};
use crate::excitation::LoopExcitation;
use crate::input_lags::{InputLags, InputLagsState};
use crate::simd::Arith;
use crate::{linalg, BlockDiagonal, Cascade, ConfigError};

mod felms;

use super::basis::FeedforwardBasis;
use super::update::UpdateAlgorithm;
use super::value::{Modal, Val};

/// Lanes per group of the bindings: 8 `f64`, one AVX-512 register, two AVX2 ones. Measured
/// on the paper's plant against groups of 4: 14-16 % faster per lane on AVX-512, about 10 %
/// on AVX2, the same on the scalar path; a lane's numbers do not depend on the width.
pub const LANES: usize = 8;

/// `L` lanes of one value (a state, a signal, a plant's coefficient), aligned to a cache
/// line. At the 8 bytes of a plain `[f64; 8]`, nearly every AVX-512 load and store of a value
/// split across two cache lines (the allocator aligns to 16), and a split store is not
/// forwarded to the next step's load. Aligned, the lanes ran 1.19x faster on AVX-512 (332 →
/// 280 ns per lane-sample, the paper's plant) and 1.07x on AVX2.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
struct V<const L: usize>([f64; L]);
impl<const L: usize> core::ops::Deref for V<L> {
    type Target = [f64; L];
    #[inline(always)]
    fn deref(&self) -> &[f64; L] {
        &self.0
    }
}
impl<const L: usize> core::ops::DerefMut for V<L> {
    #[inline(always)]
    fn deref_mut(&mut self) -> &mut [f64; L] {
        &mut self.0
    }
}

impl<const L: usize> V<L> {
    const ZERO: Self = Self([0.0; L]);
}

/// Zero, the delay lines' empty history.
impl<const L: usize> Default for V<L> {
    fn default() -> Self {
        Self::ZERO
    }
}

/// A coefficient of a lane kernel: one per lane (`V<L>`, a plant's) or shared by every
/// lane (`f64`, the controller's, broadcast; stored once so the group's working set stays
/// in L1).
trait Coef<const L: usize>: Copy {
    fn at(self, l: usize) -> f64;
    fn set(&mut self, l: usize, v: f64);
    const ZERO: Self;
}

impl<const L: usize> Coef<L> for f64 {
    #[inline(always)]
    fn at(self, _: usize) -> f64 {
        self
    }
    #[inline(always)]
    fn set(&mut self, _: usize, v: f64) {
        *self = v;
    }
    const ZERO: Self = 0.0;
}

impl<const L: usize> Coef<L> for V<L> {
    #[inline(always)]
    fn at(self, l: usize) -> f64 {
        self[l]
    }
    #[inline(always)]
    fn set(&mut self, l: usize, v: f64) {
        self[l] = v;
    }
    const ZERO: Self = V::ZERO;
}

/// `acc + c x` on `L` lanes, with the path's multiply-add (whole SIMD registers on the
/// dispatched paths, [`Arith::mul_add_lanes`]).
#[inline(always)]
fn madd<const L: usize, A: Arith, C: Coef<L>>(a: A, c: C, x: V<L>, acc: V<L>) -> V<L> {
    V(a.mul_add_lanes(core::array::from_fn(|l| c.at(l)), x.0, acc.0))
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

/// Lane vectors as the values of a controller's step ([`super::value`]): a bank's state is
/// `[s0, s1]` per channel and section (`channels x sections`), its sections advance across
/// the channels, and every product is the scalar one on each lane.
impl<const L: usize> Val for V<L> {
    type Bank = [V<L>; 2];
    const BANK_ZERO: [V<L>; 2] = [V::ZERO; 2];

    fn bank_state(c: &Cascade, n: usize) -> Vec<[V<L>; 2]> {
        vec![[V::ZERO; 2]; n * c.len()]
    }

    #[inline(always)]
    fn bank<A: Arith>(a: A, c: &Cascade, z: &mut [[V<L>; 2]], x: &[V<L>], y: &mut [V<L>]) {
        bank(a, c.negated(), z, x, y);
    }

    #[inline(always)]
    fn bank_in_place<A: Arith>(a: A, c: &Cascade, z: &mut [[V<L>; 2]], xy: &mut [V<L>]) {
        bank_in_place(a, c.negated(), z, xy);
    }

    #[inline(always)]
    fn scale(v: &mut [V<L>], k: f64) {
        for v in v {
            for l in 0..L {
                v[l] *= k;
            }
        }
    }

    #[inline(always)]
    fn mat_vec<A: Arith>(a: A, m: &[V<L>], x: &[V<L>], y: &mut [V<L>]) {
        let n = x.len();
        if n == 0 {
            y.fill(V::ZERO);
            return;
        }
        for (y, row) in y.iter_mut().zip(m.chunks_exact(n)) {
            *y = dot(a, row, x);
        }
    }

    #[inline(always)]
    fn sub(x: V<L>, y: V<L>) -> V<L> {
        let mut out = x;
        for l in 0..L {
            out[l] = x[l] - y[l];
        }
        out
    }

    #[inline(always)]
    fn madd<A: Arith>(a: A, c: f64, x: V<L>, acc: V<L>) -> V<L> {
        madd(a, c, x, acc)
    }

    /// A lane whose `mu` is 0 gets the step `w + (-0) phi`, which is `w` for a finite `phi`
    /// but for the sign of a zero weight; a select per weight instead compiled to a branch
    /// per lane and weight.
    #[inline(always)]
    fn rank_one<A: Arith>(a: A, w: &mut [V<L>], e: &[V<L>], phi: &[V<L>], mu: V<L>) {
        let n = phi.len();
        if n == 0 {
            return;
        }
        for (row, e) in w.chunks_exact_mut(n).zip(e) {
            let mut g = V::ZERO;
            for l in 0..L {
                g[l] = -(mu[l] * e[l]);
            }
            for (w, p) in row.iter_mut().zip(phi) {
                *w = madd(a, g, *p, *w);
            }
        }
    }
}

/// Rows of a row-major matrix processed together by [`row_products`]: four rows' two
/// partial sums are eight independent multiply-add chains.
const ROWS: usize = 4;

/// `acc[r] += rows[r] . x` for `R` rows at once, in the order of the core's panel product:
/// even columns into `acc[r][0]`, odd into `acc[r][1]`, an odd last column into `acc[r][0]`.
#[inline(always)]
fn accumulate<const L: usize, const R: usize, A: Arith, C: Coef<L>>(
    a: A,
    acc: &mut [[V<L>; 2]; R],
    rows: [&[C]; R],
    x: &[V<L>],
) {
    let pairs = x.len() / 2;
    for j in 0..pairs {
        let (x0, x1) = (x[2 * j], x[2 * j + 1]);
        for r in 0..R {
            acc[r][0] = madd(a, rows[r][2 * j], x0, acc[r][0]);
            acc[r][1] = madd(a, rows[r][2 * j + 1], x1, acc[r][1]);
        }
    }
    if x.len() % 2 == 1 {
        let j = x.len() - 1;
        for r in 0..R {
            acc[r][0] = madd(a, rows[r][j], x[j], acc[r][0]);
        }
    }
}

/// `y[r] = sum over parts (offset, x) of m[r, offset..offset + x.len()] . x`, `m` row-major
/// with `cols` columns, [`ROWS`] rows at a time (then one by one).
#[inline(always)]
fn row_products<const L: usize, A: Arith, C: Coef<L>>(
    a: A,
    m: &[C],
    cols: usize,
    parts: &[(usize, &[V<L>])],
    y: &mut [V<L>],
) {
    let blocks = y.len() / ROWS;
    for (b, yb) in y.chunks_exact_mut(ROWS).enumerate() {
        let mut acc = [[V::ZERO; 2]; ROWS];
        for &(off, x) in parts {
            let start = b * ROWS * cols + off;
            let rows: [&[C]; ROWS] =
                core::array::from_fn(|r| &m[start + r * cols..start + r * cols + x.len()]);
            accumulate(a, &mut acc, rows, x);
        }
        for (y, acc) in yb.iter_mut().zip(&acc) {
            for l in 0..L {
                y[l] = acc[0][l] + acc[1][l];
            }
        }
    }
    for (i, y) in y.iter_mut().enumerate().skip(blocks * ROWS) {
        let mut acc = [[V::ZERO; 2]; 1];
        for &(off, x) in parts {
            let start = i * cols + off;
            accumulate(a, &mut acc, [&m[start..start + x.len()]], x);
        }
        for l in 0..L {
            y[l] = acc[0][0][l] + acc[0][1][l];
        }
    }
}

/// `y += M x`, `M` column-major.
#[inline(always)]
fn add_mul<const L: usize, A: Arith, C: Coef<L>>(a: A, m_cols: &[C], x: &[V<L>], y: &mut [V<L>]) {
    let rows = y.len();
    if rows == 0 {
        return;
    }
    for (col, xi) in m_cols.chunks_exact(rows).zip(x) {
        for (y, m) in y.iter_mut().zip(col) {
            *y = madd(a, *m, *xi, *y);
        }
    }
}

/// A block-diagonal (real modal) system with per-lane coefficients, the operations of
/// [`BlockDiagonal`]: `A` as diagonal, upper and lower couplings, `B` and `[C D]` by rows.
#[derive(Debug, Clone, PartialEq)]
struct LaneModal<const L: usize, C> {
    n: usize,
    p: usize,
    q: usize,
    diag: Vec<C>,
    upper: Vec<C>,
    lower: Vec<C>,
    /// `B` row-major (`n x p`).
    b: Vec<C>,
    /// The columns of `B` that are nonzero in some lane ([`BlockDiagonal`] skips the same).
    b_inputs: core::ops::Range<usize>,
    /// `[C D]` row-major (`q x (n + p)`).
    cd: Vec<C>,
}

impl<const L: usize, C: Coef<L>> LaneModal<L, C> {
    /// Lane `l` from `lanes[l]`, each checked as [`BlockDiagonal::new`] checks it.
    fn new(
        lanes: &[SsMatrices<'_>],
        p: usize,
        q: usize,
        names: [&'static str; 4],
    ) -> Result<Self, ConfigError> {
        let n = lanes[0].n_states;
        let zeros = |k: usize| vec![C::ZERO; k];
        let mut s = Self {
            n,
            p,
            q,
            diag: zeros(n),
            upper: zeros(n.saturating_sub(1)),
            lower: zeros(n.saturating_sub(1)),
            b: zeros(n * p),
            b_inputs: 0..0,
            cd: zeros(q * (n + p)),
        };
        let used = |j: usize| {
            lanes
                .iter()
                .any(|m| (0..n).any(|r| m.b.get(r * p + j).is_some_and(|&v| v != 0.0)))
        };
        if let Some(first) = (0..p).find(|&j| used(j)) {
            s.b_inputs = first..(first..p).rfind(|&j| used(j)).map_or(first, |j| j + 1);
        }
        for (l, m) in lanes.iter().enumerate() {
            if m.n_states != n {
                return Err(ConfigError::Size {
                    what: names[0],
                    expected: n * n,
                    got: m.n_states * m.n_states,
                });
            }
            BlockDiagonal::new(n, p, q, m.a, m.b, m.c, m.d)
                .map_err(ConfigError::matrices(names))?;
            // Outside the blocks A is zero, so the couplings are the off-diagonals.
            for i in 0..n {
                s.diag[i].set(l, m.a[i * n + i]);
                if i + 1 < n {
                    s.upper[i].set(l, m.a[i * n + i + 1]);
                    s.lower[i].set(l, m.a[(i + 1) * n + i]);
                }
            }
            for (k, v) in m.b.iter().enumerate() {
                s.b[k].set(l, *v);
            }
            for r in 0..q {
                for j in 0..n {
                    s.cd[r * (n + p) + j].set(l, m.c[r * n + j]);
                }
                for j in 0..p {
                    s.cd[r * (n + p) + n + j].set(l, m.d[r * p + j]);
                }
            }
        }
        Ok(s)
    }

    /// `y = C x + D[:, ..u_head.len()] u_head`.
    #[inline(always)]
    fn free_output<A: Arith>(&self, a: A, x: &[V<L>], u_head: &[V<L>], y: &mut [V<L>]) {
        let cols = self.n + self.p;
        if cols == 0 {
            y.fill(V::ZERO);
            return;
        }
        row_products(a, &self.cd, cols, &[(0, x), (self.n, u_head)], y);
    }

    /// `x = A x + B u` (`scratch`: `n`).
    #[inline(always)]
    fn update<A: Arith>(&self, a: A, x: &mut [V<L>], scratch: &mut [V<L>], u: &[V<L>]) {
        let n = self.n;
        if n == 0 {
            return;
        }
        if self.p == 0 {
            scratch.fill(V::ZERO);
        } else {
            let used = self.b_inputs.clone();
            row_products(a, &self.b, self.p, &[(used.start, &u[used])], scratch);
        }
        for i in 0..n {
            scratch[i] = madd(a, self.diag[i], x[i], scratch[i]);
        }
        for i in 0..n - 1 {
            scratch[i] = madd(a, self.upper[i], x[i + 1], scratch[i]);
        }
        for i in 0..n - 1 {
            scratch[i + 1] = madd(a, self.lower[i], x[i], scratch[i + 1]);
        }
        x.copy_from_slice(scratch);
    }
}

/// The FeLMS error filter's mixing on lane vectors: one system, every lane's state.
impl<const L: usize> Modal<V<L>> for LaneModal<L, f64> {
    type State = LaneStates<L>;

    #[inline(always)]
    fn process<A: Arith>(&self, a: A, st: &mut LaneStates<L>, u: &[V<L>], y: &mut [V<L>]) {
        self.free_output(a, &st.x, u, y);
        self.update(a, &mut st.x, &mut st.scratch, u);
    }
}

/// The plant of one group: its system, `D_u` (column-major `n_sens x n_act`), the loop
/// inverse `(I + d_fb D_u G)^-1` (column-major) when the loop has a direct path, and the
/// feedback gain `-G` (column-major `n_act x n_sens`, the same in every lane).
#[derive(Debug, Clone, PartialEq)]
struct GroupPlant<const L: usize> {
    ss: LaneModal<L, V<L>>,
    d_u: Vec<V<L>>,
    loop_inv: Option<Vec<V<L>>>,
    neg_gain: Vec<f64>,
    ns: usize,
}

/// The plant states of a group.
#[derive(Debug, Clone)]
struct LaneStates<const L: usize> {
    x: Vec<V<L>>,
    scratch: Vec<V<L>>,
}

impl<const L: usize> LoopPlant for GroupPlant<L> {
    type V = V<L>;
    type State = LaneStates<L>;
    const W: usize = L;

    #[inline(always)]
    fn get(v: &V<L>, l: usize) -> f64 {
        v[l]
    }
    #[inline(always)]
    fn put(v: &mut V<L>, l: usize, x: f64) {
        v[l] = x;
    }
    #[inline(always)]
    fn view<'a>(v: &'a [V<L>], l: usize, buf: &'a mut [f64]) -> &'a [f64] {
        for (b, v) in buf.iter_mut().zip(v) {
            *b = v[l];
        }
        &buf[..v.len()]
    }
    #[inline(always)]
    fn view_mut<'a>(v: &'a mut [V<L>], l: usize, buf: &'a mut [f64]) -> &'a mut [f64] {
        for (b, v) in buf.iter_mut().zip(v.iter()) {
            *b = v[l];
        }
        &mut buf[..v.len()]
    }
    #[inline(always)]
    fn scatter(v: &mut [V<L>], l: usize, buf: &[f64]) {
        Self::set_lane(v, l, buf);
    }
    #[inline(always)]
    fn set_lane(v: &mut [V<L>], l: usize, src: &[f64]) {
        for (d, s) in v.iter_mut().zip(src) {
            d[l] = *s;
        }
    }
    #[inline(always)]
    fn u_ff<'a>(frame: &'a [V<L>], _: &'a [SelfTuningState]) -> &'a [V<L>] {
        frame
    }
    #[inline(always)]
    fn madd<A: Arith>(a: A, c: f64, x: V<L>, acc: V<L>) -> V<L> {
        madd(a, c, x, acc)
    }
    #[inline(always)]
    fn add(x: V<L>, y: V<L>) -> V<L> {
        let mut out = x;
        for l in 0..L {
            out[l] = x[l] + y[l];
        }
        out
    }
    #[inline(always)]
    fn free_output<A: Arith>(&self, a: A, st: &LaneStates<L>, u_head: &[V<L>], y: &mut [V<L>]) {
        self.ss.free_output(a, &st.x, u_head, y);
    }
    #[inline(always)]
    fn update<A: Arith>(&self, a: A, st: &mut LaneStates<L>, u: &[V<L>]) {
        self.ss.update(a, &mut st.x, &mut st.scratch, u);
    }
    #[inline(always)]
    fn du_add_mul<A: Arith>(&self, a: A, u: &[V<L>], y: &mut [V<L>]) {
        add_mul(a, &self.d_u, u, y);
    }
    #[inline(always)]
    fn du_add_mul_lane<A: Arith>(&self, a: A, l: usize, u: &[f64], y: &mut [f64]) {
        for (col, &u) in self.d_u.chunks_exact(self.ns.max(1)).zip(u) {
            for (y, m) in y.iter_mut().zip(col) {
                *y = a.mul_add(m[l], u, *y);
            }
        }
    }
    #[inline(always)]
    fn du(&self, l: usize, i: usize, j: usize) -> f64 {
        self.d_u[j * self.ns + i][l]
    }
    #[inline(always)]
    fn loop_inverse<A: Arith>(&self, a: A, y: &[V<L>], a1: &mut [V<L>]) -> bool {
        match &self.loop_inv {
            Some(inv) => {
                a1.fill(V::ZERO);
                add_mul(a, inv, y, a1);
                true
            }
            None => false,
        }
    }
    #[inline(always)]
    fn gain_sub<A: Arith>(&self, a: A, _: &SkyhookFeedback, m: &[V<L>], t: &mut [V<L>]) {
        add_mul(a, &self.neg_gain, m, t);
    }
}

/// The controller design shared by every lane and the K plants, validated: the plant side
/// of each group of `L` lanes on lane vectors, and the controllers in one of the two forms
/// ([`LanesForm`]).
#[derive(Debug, Clone)]
pub struct LanesConfig<const L: usize = LANES> {
    controller: Controller,
    /// The vector form's controller; `None`: each lane's own.
    vector: Option<felms::VectorFeLms<L>>,
    n_lanes: usize,
    nr: usize,
    ns: usize,
    na: usize,
    /// The delay lines on `[a0; u]`, one structure for every lane.
    lags: InputLags,
    /// `nr + n_taps`: the plant inputs known before `u(k)` is.
    nk: usize,
    groups: Vec<GroupPlant<L>>,
}

/// The controllers of one group.
// One per group of `L` lanes: boxing the larger one would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum GroupControllers<const L: usize> {
    /// Each lane's own.
    EachLane(Vec<SelfTuningState>),
    /// The vector form's.
    Vector(felms::VectorState<L>),
}

/// The states of one group of `L` lanes.
#[derive(Debug, Clone)]
struct GroupState<const L: usize> {
    ctrl: GroupControllers<L>,
    plant: LaneStates<L>,
    /// The delay lines' history, every lane's side by side.
    lags: InputLagsState<V<L>>,
    fr: Frames<V<L>>,
    exc: Vec<LoopExcitation>,
}

/// The states of every lane, the excitation generators included; made by
/// [`LanesConfig::new_state`].
#[derive(Debug, Clone)]
pub struct LanesState<const L: usize = LANES> {
    groups: Vec<GroupState<L>>,
    /// A frame of one lane's signals, and the per-lane scratch of a sample.
    frame: Vec<f64>,
    ls: LaneScratch,
}

/// Which form of the lanes' kernel runs a controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LanesForm {
    /// The controller's step on lane vectors: the paper's controller (the generalized FIR
    /// basis, FeLMS, no actuator limits) only.
    Vector,
    /// Each lane's controller on its own, the plant side on lane vectors: any controller.
    PerLane,
}

impl LanesForm {
    /// The names of the forms, in the order of the variants.
    pub const NAMES: &'static [&'static str] = &["vector", "per_lane"];

    /// Its name in the bindings and the bench.
    pub fn name(self) -> &'static str {
        match self {
            Self::Vector => Self::NAMES[0],
            Self::PerLane => Self::NAMES[1],
        }
    }

    /// The form named `name`.
    pub fn from_name(name: &str) -> Result<Self, ConfigError> {
        match name {
            "vector" => Ok(Self::Vector),
            "per_lane" => Ok(Self::PerLane),
            _ => Err(ConfigError::UnknownName {
                what: "lanes form",
                known: Self::NAMES,
            }),
        }
    }

    /// The fastest form that runs `controller`.
    pub fn best(controller: &Controller) -> Self {
        let c = controller.config();
        let paper = matches!(c.basis(), FeedforwardBasis::GeneralizedFir(_))
            && matches!(c.update(), UpdateAlgorithm::FeLms(_))
            && !c.guard.has_limits();
        if paper {
            Self::Vector
        } else {
            Self::PerLane
        }
    }
}

impl<const L: usize> LanesConfig<L> {
    /// `controller` (its design, guard rails, initial weights and adapt flag) around each of
    /// `plants` (`[a0 (n_ref); u (n_act)] -> a1 (n_sens)`, block-diagonal stable `A`, the
    /// same number of states for all), without delay lines, in the best form for it.
    pub fn new(controller: &Controller, plants: &[SsMatrices<'_>]) -> Result<Self, ConfigError> {
        Self::with_lags(controller, plants, &[])
    }

    /// [`Self::new`] for plants that also read past inputs, as
    /// [`super::closed_loop::ClosedLoopConfig::with_lags`]: `lags` are flat pairs `[input,
    /// lag, ...]` ([`InputLags::new`]) and every plant's inputs are `[a0 (n_ref); taps
    /// (lags.len() / 2); u (n_act)]`.
    ///
    /// One tap structure for all lanes, each lane with its own history: a tap is then the
    /// same input column of every plant, so `B` and `D` keep lining up lane by lane, and as
    /// every lane pushes on every sample the lanes' rings share one head, so reading a tap
    /// is one copy of a lane vector. What a tap is weighted by, the FIR coefficients and the
    /// delayed modes' input gains, sits in the plants' `B` and `D` columns of that tap and
    /// so is per lane already. Plants whose delays differ in structure run in lanes of their
    /// own (or with the union of the taps, zero columns where a plant lacks one).
    pub fn with_lags(
        controller: &Controller,
        plants: &[SsMatrices<'_>],
        lags: &[usize],
    ) -> Result<Self, ConfigError> {
        Self::with_form(controller, plants, lags, LanesForm::best(controller))
    }

    /// [`Self::with_lags`] in the form `form` ([`LanesForm::Vector`] only for a controller
    /// it runs: [`LanesForm::best`] says which).
    pub fn with_form(
        controller: &Controller,
        plants: &[SsMatrices<'_>],
        lags: &[usize],
        form: LanesForm,
    ) -> Result<Self, ConfigError> {
        let vector = match form {
            LanesForm::Vector if LanesForm::best(controller) != LanesForm::Vector => {
                return Err(ConfigError::NotInForm {
                    form: "vector",
                    runs: "the generalized FIR basis with FeLMS and no actuator limits",
                    instead: LanesForm::PerLane.name(),
                })
            }
            LanesForm::Vector => Some(felms::VectorFeLms::new(controller)?),
            LanesForm::PerLane => None,
        };
        let limits = Limits::DEFAULT;
        limits.check_arg(Limit::Lanes, "plants", plants.len() as u64)?;
        // Every lane holds a controller's state: all of them within max_values, before any
        // is made (a large RLS controller's is N^2 per lane).
        let per_lane =
            controller
                .spec()
                .state_values(&limits)
                .map_err(|_| ConfigError::TooLarge {
                    what: "the controller's state",
                    got: u64::MAX,
                    limit: Limit::StateValues,
                    max: limits.max_state_values,
                })?;
        let padded = (plants.len() as u64).div_ceil(L as u64) * L as u64;
        limits.check_values("the lanes' controller states", &[&[padded, per_lane]])?;
        let c = controller.config();
        let (nr, ns, na) = (c.n_ref(), c.n_sens(), c.n_act());
        let lags = InputLags::new(nr + na, lags)?;
        let nk = nr + lags.n_taps();
        if plants.is_empty() {
            return Err(ConfigError::Empty { what: "plants" });
        }
        // -G column-major, from the row-major n_act x n_sens gain.
        let neg_gain: Vec<f64> = c.feedback().map_or_else(Vec::new, |f| {
            (0..na * ns)
                .map(|k| -f.gain[(k % na) * ns + k / na])
                .collect()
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
                GroupPlant::<L>::set_lane(&mut d_u, l, &du);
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
                    GroupPlant::<L>::set_lane(&mut inv, l, i.as_deref().unwrap_or(&[]));
                }
                inv
            });
            groups.push(GroupPlant {
                ss,
                d_u,
                loop_inv,
                neg_gain: neg_gain.clone(),
                ns,
            });
        }
        Ok(Self {
            vector,
            n_lanes: plants.len(),
            nr,
            ns,
            na,
            lags,
            nk,
            groups,
            controller: controller.clone(),
        })
    }

    /// The form this runs.
    pub fn form(&self) -> LanesForm {
        if self.vector.is_some() {
            LanesForm::Vector
        } else {
            LanesForm::PerLane
        }
    }

    /// Number of lanes K.
    pub fn n_lanes(&self) -> usize {
        self.n_lanes
    }

    /// Number of weights per lane.
    pub fn n_weights(&self) -> usize {
        self.controller.config().n_weights()
    }

    /// The controller all lanes share.
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// Every lane at the controller's state (weights, adapt flag), plant and filters at
    /// zero, lane `i` driven by [`LoopExcitation::new`] of `seeds[i]` with standard
    /// deviations `sigmas = [a0, n0, n1]` and `a0` optionally shaped by `shape`.
    pub fn new_state(
        &self,
        seeds: &[u64],
        sigmas: [f64; 3],
        shape: Option<&Cascade>,
    ) -> Result<LanesState<L>, ConfigError> {
        if seeds.len() != self.n_lanes {
            return Err(ConfigError::Size {
                what: "seeds",
                expected: self.n_lanes,
                got: seeds.len(),
            });
        }
        let (nr, ns, na) = (self.nr, self.ns, self.na);
        let c = self.controller.config();
        let from = self.controller.state();
        // As `ClosedLoopConfig::state_from`: zero filters, the controller's weights trusted
        // and its adapt flag.
        let mut start = c.new_state();
        start.set_weights(from.weights())?;
        if !from.is_adapting() {
            start.freeze();
        }
        let inf = V([f64::INFINITY; L]);
        let mut groups = Vec::with_capacity(self.groups.len());
        for (g, chunk) in self.groups.iter().zip(seeds.chunks(L)) {
            let mut exc = Vec::with_capacity(L);
            for l in 0..L {
                let seed = chunk[l.min(chunk.len() - 1)];
                exc.push(LoopExcitation::new(nr, ns, sigmas, seed, shape.cloned())?);
            }
            let ctrl = match &self.vector {
                Some(v) => GroupControllers::Vector(v.new_state(c, &start)),
                None => GroupControllers::EachLane(vec![start.clone(); L]),
            };
            groups.push(GroupState {
                ctrl,
                plant: LaneStates {
                    x: vec![V::ZERO; g.ss.n],
                    scratch: vec![V::ZERO; g.ss.n],
                },
                lags: self.lags.new_state(),
                fr: Frames::new(nr, nr, ns, na, self.nk + na, inf),
                exc,
            });
        }
        Ok(LanesState {
            groups,
            frame: vec![0.0; nr.max(ns)],
            ls: LaneScratch::new(nr, ns, na, L),
        })
    }

    /// The lengths of `j_out` and `w_out` of a run of `n_samples` with `decimate`
    /// ([`Self::run`]), if `n_samples` and `decimate` are within [`Limits::max_samples`]
    /// and both outputs together within [`Limits::max_values`]: what to allocate, checked
    /// before it is allocated (no size of a caller's can wrap).
    pub fn output_lens(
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

    /// Run every lane `n_samples` samples on: `j_out` (`K x N`) gets `J(k)` of each lane,
    /// `w_out` (`K x n_snapshots(N, decimate) x n_weights`) the weights after sample `k`
    /// whenever `(k + 1) % decimate == 0` (as [`super::closed_loop::ClosedLoopConfig::run`]);
    /// the lengths are [`Self::output_lens`]. The states and the excitation carry over
    /// between calls.
    pub fn run(
        &self,
        state: &mut LanesState<L>,
        j_out: &mut [f64],
        w_out: &mut [f64],
        n_samples: usize,
        decimate: usize,
    ) -> Result<(), ConfigError> {
        self.run_on(
            crate::simd::active(),
            state,
            j_out,
            w_out,
            n_samples,
            decimate,
        )
    }

    /// [`Self::run`] on a given kernel path (the tests compare paths).
    pub(crate) fn run_on(
        &self,
        path: crate::simd::KernelPath,
        state: &mut LanesState<L>,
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
            cfg: &'r LanesConfig<L>,
            state: &'r mut LanesState<L>,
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
                let LanesState { groups, frame, ls } = state;
                let (k, nw) = (cfg.n_lanes, cfg.n_weights());
                let n_snap = n_snapshots(n_samples, decimate);
                for (gi, (g, st)) in cfg.groups.iter().zip(groups.iter_mut()).enumerate() {
                    let out = GroupOut {
                        first: gi * L,
                        real: (k - gi * L).min(L),
                        n_samples,
                        decimate,
                        n_snap,
                        nw,
                    };
                    let GroupState {
                        ctrl,
                        plant,
                        lags,
                        fr,
                        exc,
                    } = st;
                    let mut lst = LoopState::<GroupPlant<L>> {
                        plant,
                        lags,
                        fr,
                        ls,
                    };
                    match (ctrl, &cfg.vector) {
                        (GroupControllers::Vector(v), Some(vc)) => cfg.run_group(
                            a,
                            g,
                            &mut felms::Vector { cfg: vc, st: v },
                            &mut lst,
                            exc,
                            frame,
                            &out,
                            j_out,
                            w_out,
                        ),
                        (GroupControllers::EachLane(cs), _) => cfg.run_group(
                            a,
                            g,
                            &mut EachLane(cs),
                            &mut lst,
                            exc,
                            frame,
                            &out,
                            j_out,
                            w_out,
                        ),
                        // A vector state is made only with the vector form's controller.
                        (GroupControllers::Vector(_), None) => {}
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

    /// Every sample of one group's run, its controllers `ctrl`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn run_group<A: Arith, C: GroupCtrl<L>>(
        &self,
        a: A,
        g: &GroupPlant<L>,
        ctrl: &mut C,
        st: &mut LoopState<'_, GroupPlant<L>>,
        exc: &mut [LoopExcitation],
        frame: &mut [f64],
        out: &GroupOut,
        j_out: &mut [f64],
        w_out: &mut [f64],
    ) {
        let (nr, ns) = (self.nr, self.ns);
        let lp = Loop {
            plant: g,
            controller: self.controller.config(),
            lags: &self.lags,
            n_known: self.nk,
        };
        let (n, nw) = (out.n_samples, out.nw);
        let mut snap = 0;
        let mut j = [0.0; L];
        for s in 0..n {
            let fr = &mut *st.fr;
            for (l, e) in exc.iter_mut().enumerate() {
                e.a0.frame(&mut frame[..nr]);
                GroupPlant::<L>::set_lane(&mut fr.a0, l, &frame[..nr]);
                if let Some(n0) = &mut e.n0 {
                    n0.frame(&mut frame[..nr]);
                    GroupPlant::<L>::set_lane(&mut fr.n0, l, &frame[..nr]);
                }
                if let Some(n1) = &mut e.n1 {
                    n1.frame(&mut frame[..ns]);
                    GroupPlant::<L>::set_lane(&mut fr.n1, l, &frame[..ns]);
                }
            }
            lp.sample(a, ctrl, st, &mut j);
            for (l, j) in j.iter().take(out.real).enumerate() {
                j_out[(out.first + l) * n + s] = *j;
            }
            if out.decimate != 0 && (s + 1) % out.decimate == 0 && snap < out.n_snap {
                for l in 0..out.real {
                    let row = ((out.first + l) * out.n_snap + snap) * nw;
                    ctrl.weights_into(l, &mut w_out[row..row + nw]);
                }
                snap += 1;
            }
        }
    }

    /// The weights of lane `lane` now.
    pub fn weights(&self, state: &LanesState<L>, lane: usize) -> Vec<f64> {
        match &state.groups[lane / L].ctrl {
            GroupControllers::EachLane(cs) => cs[lane % L].weights().to_vec(),
            GroupControllers::Vector(v) => felms::VectorFeLms::weights(v, lane % L),
        }
    }

    /// The guard state of lane `lane` (fault counts, latched bits).
    pub fn guard_state<'s>(&self, state: &'s LanesState<L>, lane: usize) -> &'s GuardState {
        match &state.groups[lane / L].ctrl {
            GroupControllers::EachLane(cs) => cs[lane % L].guard(),
            GroupControllers::Vector(v) => felms::VectorFeLms::guard_of(v, lane % L),
        }
    }
}

/// Where a group's outputs go in a run's.
struct GroupOut {
    /// Its first lane, and its lanes that are real (not padding).
    first: usize,
    real: usize,
    n_samples: usize,
    decimate: usize,
    n_snap: usize,
    nw: usize,
}

/// A group's controllers as the run reads their weights.
trait GroupCtrl<const L: usize>: Controllers<GroupPlant<L>> {
    /// Lane `l`'s weights into `dst`.
    fn weights_into(&self, l: usize, dst: &mut [f64]);
}

impl<const L: usize> GroupCtrl<L> for EachLane<'_> {
    #[inline(always)]
    fn weights_into(&self, l: usize, dst: &mut [f64]) {
        dst.copy_from_slice(self.0[l].weights());
    }
}

impl<const L: usize> GroupCtrl<L> for felms::Vector<'_, L> {
    #[inline(always)]
    fn weights_into(&self, l: usize, dst: &mut [f64]) {
        self.weights_into(l, dst);
    }
}

/// `(I + d_fb D_u G)^-1` column-major, as `ClosedLoopConfig::new` builds it; `None` without
/// a direct path.
fn loop_inverse(
    fb: Option<(f64, &[f64])>,
    d_u: &[f64],
    ns: usize,
    na: usize,
) -> Result<Option<Vec<f64>>, ConfigError> {
    match fb {
        Some((d_fb, gain)) if d_fb != 0.0 && d_u.iter().any(|&v| v != 0.0) => {
            let mut m = vec![0.0; ns * ns];
            for i in 0..ns {
                for j in 0..ns {
                    let dg: f64 = (0..na).map(|l| d_u[l * ns + i] * gain[l * ns + j]).sum();
                    m[i * ns + j] = f64::from(i == j) + d_fb * dg;
                }
            }
            let inv = linalg::invert(ns, &m)
                .map_err(|(step, pivot)| ConfigError::SingularLoop { step, pivot })?;
            Ok(Some(
                (0..ns * ns).map(|k| inv[(k % ns) * ns + k / ns]).collect(),
            ))
        }
        _ => Ok(None),
    }
}
