//! The value a controller's step runs on: `f64` for one controller, or a lane vector (the
//! same quantity of `L` controllers side by side, [`super::lanes`]). A basis or update that
//! writes its step over [`Val`] is one piece of code for both: for `f64` the operations are
//! the core's channel-interleaved kernels (a bank's channels in SIMD lanes, products in
//! panels), for a lane vector whole-register operations across the controllers.

use alloc::vec::Vec;

use crate::simd::Arith;
use crate::{BlockDiagonal, Cascade, SectionLanes, StateSpaceState};

/// A value of a controller's step and the operations its bases and updates use.
pub(crate) trait Val: Copy + Default + core::fmt::Debug + PartialEq {
    /// One entry of a bank's state (a cascade applied to every channel).
    type Bank: Copy + core::fmt::Debug + PartialEq;
    /// The zero state entry.
    const BANK_ZERO: Self::Bank;
    /// Zero states of `c` over `n` channels.
    fn bank_state(c: &Cascade, n: usize) -> Vec<Self::Bank>;
    /// `y[ch] = c(x[ch])` for every channel, the states advanced.
    fn bank<A: Arith>(a: A, c: &Cascade, z: &mut [Self::Bank], x: &[Self], y: &mut [Self]);
    /// [`Self::bank`] in place.
    fn bank_in_place<A: Arith>(a: A, c: &Cascade, z: &mut [Self::Bank], xy: &mut [Self]);
    /// `v *= k`.
    fn scale(v: &mut [Self], k: f64);
    /// `y = M x`, `M` row-major (`y.len()` rows of `x.len()`), each row a dot product with
    /// four partial sums (the core's `dot`).
    fn mat_vec<A: Arith>(a: A, m: &[Self], x: &[Self], y: &mut [Self]);
    /// `x - y`.
    fn sub(x: Self, y: Self) -> Self;
    /// `acc + c x`, with the path's multiply-add.
    fn madd<A: Arith>(a: A, c: f64, x: Self, acc: Self) -> Self;
    /// `W <- W - mu e phi^T` (`W` row-major, `e.len()` rows of `phi.len()`): one
    /// multiply-add per weight.
    fn rank_one<A: Arith>(a: A, w: &mut [Self], e: &[Self], phi: &[Self], mu: Self);
}

/// A block-diagonal system stepped on values `T` (the FeLMS error filter's mixing).
pub(crate) trait Modal<T: Val> {
    /// Its state.
    type State;
    /// `y = C x + D u`, then `x = A x + B u`.
    fn process<A: Arith>(&self, a: A, st: &mut Self::State, u: &[T], y: &mut [T]);
}

impl Val for f64 {
    type Bank = SectionLanes;
    const BANK_ZERO: SectionLanes = SectionLanes::ZERO;

    fn bank_state(c: &Cascade, n: usize) -> Vec<SectionLanes> {
        c.new_interleaved_state(n)
    }

    #[inline(always)]
    fn bank<A: Arith>(a: A, c: &Cascade, z: &mut [SectionLanes], x: &[f64], y: &mut [f64]) {
        c.process_interleaved_with(a, z, x, y);
    }

    #[inline(always)]
    fn bank_in_place<A: Arith>(a: A, c: &Cascade, z: &mut [SectionLanes], xy: &mut [f64]) {
        c.process_interleaved_in_place_with(a, z, xy);
    }

    #[inline(always)]
    fn scale(v: &mut [f64], k: f64) {
        for v in v {
            *v *= k;
        }
    }

    #[inline(always)]
    fn mat_vec<A: Arith>(a: A, m: &[f64], x: &[f64], y: &mut [f64]) {
        super::mat_vec_with(a, m, x, y);
    }

    #[inline(always)]
    fn sub(x: f64, y: f64) -> f64 {
        x - y
    }

    #[inline(always)]
    fn madd<A: Arith>(a: A, c: f64, x: f64, acc: f64) -> f64 {
        a.mul_add(c, x, acc)
    }

    #[inline(always)]
    fn rank_one<A: Arith>(a: A, w: &mut [f64], e: &[f64], phi: &[f64], mu: f64) {
        super::felms::rank_one_update_with(a, w, e, phi, mu);
    }
}

impl Modal<f64> for BlockDiagonal {
    type State = StateSpaceState;

    #[inline(always)]
    fn process<A: Arith>(&self, a: A, st: &mut StateSpaceState, u: &[f64], y: &mut [f64]) {
        self.process_with(a, st, u, y);
    }
}

/// On a tapped delay line of `l` taps per channel (`x[c l + i](k) = x[c l + i - 1](k - 1)`):
/// each channel's newest entry of `x` into `newest`.
#[inline(always)]
pub(crate) fn newest_entries<T: Copy>(x: &[T], l: usize, newest: &mut [T]) {
    for (n, line) in newest.iter_mut().zip(x.chunks_exact(l)) {
        *n = line[0];
    }
}

/// The filtered delay line's step: each channel's `l` entries of `y` moved up by one and its
/// newest filtered value `new[c]` in front (exactly what filtering the older entries gives:
/// the same inputs one sample later, from zero).
#[inline(always)]
pub(crate) fn shift_in<T: Copy>(y: &mut [T], l: usize, new: &[T]) {
    for (line, &v) in y.chunks_exact_mut(l).zip(new) {
        line.copy_within(..l - 1, 1);
        line[0] = v;
    }
}
