//! Second-order sections in direct form II transposed, and cascades of them.

use alloc::{vec, vec::Vec};

use crate::simd::{Arith, Plain};
use crate::{first_non_finite, FilterError};

/// Channels per group of the interleaved bank layout ([`Cascade::new_interleaved_state`]):
/// one AVX-512 register, two AVX2 ones.
pub const LANES: usize = 8;

/// One section's state for a group of `LANES` (8) channels of an interleaved bank
/// ([`Cascade::new_interleaved_state`]): the lanes' `s0`, then their `s1`, aligned to a cache
/// line so that each is one whole AVX-512 load and store (at the allocator's 16 bytes nearly
/// every one split across two lines).
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
pub struct SectionLanes(pub [[f64; LANES]; 2]);

impl SectionLanes {
    /// Zero state.
    pub const ZERO: Self = Self([[0.0; LANES]; 2]);
}

/// One second-order section `H(z) = (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Biquad {
    /// `[b0, b1, b2, a1, a2]`. The denominator is `1 + a1 z^-1 + a2 z^-2` (scipy's sign,
    /// `a0 = 1`): the recursion subtracts `a1 y[k-1] + a2 y[k-2]`.
    ba: [f64; 5],
}

impl Biquad {
    /// Pass-through, `H(z) = 1`.
    pub const IDENTITY: Self = Self {
        ba: [1.0, 0.0, 0.0, 0.0, 0.0],
    };

    /// From `[b0, b1, b2, a1, a2]` with the sign convention of [`Biquad`]; must be finite.
    pub fn new(ba: [f64; 5]) -> Result<Self, FilterError> {
        match first_non_finite(&ba) {
            Some(index) => Err(FilterError::NonFinite {
                what: "biquad",
                index,
            }),
            None => Ok(Self { ba }),
        }
    }

    /// `[b0, b1, b2, a1, a2]`.
    pub fn ba(&self) -> &[f64; 5] {
        &self.ba
    }

    /// Both poles strictly inside the unit circle: `|a2| < 1` and `|a1| < 1 + a2` (Jury).
    pub fn is_stable(&self) -> bool {
        let [_, _, _, a1, a2] = self.ba;
        a2.abs() < 1.0 && a1.abs() < 1.0 + a2
    }

    /// Output for zero input without touching the state: `s[0]`.
    #[inline]
    pub fn free_output(&self, state: &[f64; 2]) -> f64 {
        state[0]
    }

    /// One sample in DF2T. `state` is scipy's `zi` for this section: `s[0]` is added to
    /// the next output, `s[1]` to the next `s[0]`.
    #[inline]
    pub fn process(&self, state: &mut [f64; 2], x: f64) -> f64 {
        self.process_with(Plain, state, x)
    }

    /// [`Self::process`] with the arithmetic of a dispatched path: `s0 <- (b1 x - a1 y) + s1`,
    /// `s1 <- b2 x - a2 y`, the order of scipy's `lfilter` and of the NumPy reference (the
    /// closed loop with clamping amplifies a change of that order to 2e-9 of max |a1|).
    #[inline(always)]
    pub fn process_with<A: Arith>(&self, a: A, state: &mut [f64; 2], x: f64) -> f64 {
        let [b0, b1, b2, a1, a2] = self.ba;
        let y = a.mul_add(b0, x, state[0]);
        state[0] = a.mul_add(-a1, y, b1 * x) + state[1];
        state[1] = a.mul_add(-a2, y, b2 * x);
        y
    }
}

impl Default for Biquad {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// From a scipy `sos` row `[b0, b1, b2, a0, a1, a2]`; requires `a0 == 1` exactly, since
/// silently normalising would change the gain the caller designed.
impl TryFrom<[f64; 6]> for Biquad {
    type Error = FilterError;

    fn try_from(sos: [f64; 6]) -> Result<Self, FilterError> {
        let [b0, b1, b2, a0, a1, a2] = sos;
        if let Some(index) = first_non_finite(&sos) {
            return Err(FilterError::NonFinite { what: "sos", index });
        }
        if a0 != 1.0 {
            return Err(FilterError::NotNormalized { section: 0 });
        }
        Self::new([b0, b1, b2, a1, a2])
    }
}

/// Back to a scipy `sos` row.
impl From<Biquad> for [f64; 6] {
    fn from(bq: Biquad) -> Self {
        let [b0, b1, b2, a1, a2] = bq.ba;
        [b0, b1, b2, 1.0, a1, a2]
    }
}

/// Series connection of [`Biquad`]s. Its state is one `[f64; 2]` per section; a bank of
/// channels is `n_channels` such states back to back, all driven by the same coefficients.
#[derive(Debug, Clone, PartialEq)]
pub struct Cascade {
    sections: Vec<Biquad>,
    /// `[b0, b1, b2, -a1, -a2]` per section: the interleaved kernels' multiply-add operands.
    negated: Vec<[f64; 5]>,
}

impl Cascade {
    /// Sections applied first to last.
    pub fn new(sections: Vec<Biquad>) -> Self {
        let negated = sections
            .iter()
            .map(|s| {
                let [b0, b1, b2, a1, a2] = s.ba;
                [b0, b1, b2, -a1, -a2]
            })
            .collect();
        Self { sections, negated }
    }

    /// From scipy's `sos` array (n_sections, 6); errors carry the section or flat index.
    pub fn from_sos(sos: &[[f64; 6]]) -> Result<Self, FilterError> {
        let sections = sos
            .iter()
            .enumerate()
            .map(|(i, row)| {
                Biquad::try_from(*row).map_err(|e| match e {
                    FilterError::NonFinite { what, index } => FilterError::NonFinite {
                        what,
                        index: 6 * i + index,
                    },
                    FilterError::NotNormalized { .. } => FilterError::NotNormalized { section: i },
                    e => e,
                })
            })
            .collect::<Result<_, _>>()?;
        Ok(Self::new(sections))
    }

    /// The sections, first to last.
    pub fn sections(&self) -> &[Biquad] {
        &self.sections
    }

    /// Number of sections.
    pub fn len(&self) -> usize {
        self.sections.len()
    }

    /// No sections: the identity.
    pub fn is_empty(&self) -> bool {
        self.sections.is_empty()
    }

    /// `Err(UnstableSection)` for the first section with a pole on or outside the unit
    /// circle. Cascades themselves may be unstable (`sos_filter` runs any); the controller
    /// builder calls this.
    pub fn check_stable(&self) -> Result<(), FilterError> {
        match self.sections.iter().position(|s| !s.is_stable()) {
            Some(section) => {
                let [_, _, _, a1, a2] = self.sections[section].ba;
                Err(FilterError::UnstableSection { section, a1, a2 })
            }
            None => Ok(()),
        }
    }

    /// Direct feedthrough `H(z = inf)`: the product of the sections' `b0` (1 when empty).
    pub fn direct_gain(&self) -> f64 {
        self.sections.iter().map(|s| s.ba[0]).product()
    }

    /// Output of one channel for zero input, state untouched. With
    /// [`Self::direct_gain`] `d`, [`Self::process`] of `x` returns `free_output + d x`
    /// (up to rounding): the split the closed loop needs to solve its algebraic loop.
    #[inline]
    pub fn free_output(&self, state: &[[f64; 2]]) -> f64 {
        debug_assert_eq!(state.len(), self.sections.len());
        self.sections
            .iter()
            .zip(state)
            .fold(0.0, |y, (s, z)| s.ba[0] * y + s.free_output(z))
    }

    /// One sample of a bank: `y[ch]` from `x[ch]` for every channel, `states` as from
    /// [`Self::new_state`] (channel-major). No allocation.
    #[inline]
    pub fn process_lanes(&self, states: &mut [[f64; 2]], x: &[f64], y: &mut [f64]) {
        debug_assert_eq!(x.len(), y.len());
        for (y, x) in y.iter_mut().zip(x) {
            *y = *x;
        }
        self.process_lanes_in_place(states, y);
    }

    /// [`Self::process_lanes`] in place: `xy[ch]` is replaced by the channel's output.
    /// Channels run four at a time, section by section, so that the four independent
    /// recursions overlap in the pipeline (each channel's arithmetic, and so its result,
    /// is exactly that of [`Self::process`]).
    #[inline]
    pub fn process_lanes_in_place(&self, states: &mut [[f64; 2]], xy: &mut [f64]) {
        let ns = self.sections.len();
        debug_assert_eq!(states.len(), ns * xy.len());
        if ns == 0 {
            return;
        }
        let mut z4 = states.chunks_exact_mut(4 * ns);
        let mut v4 = xy.chunks_exact_mut(4);
        for (z, v) in (&mut z4).zip(&mut v4) {
            let y = self.four(z, [v[0], v[1], v[2], v[3]]);
            v.copy_from_slice(&y);
        }
        for (z, v) in z4
            .into_remainder()
            .chunks_exact_mut(ns)
            .zip(v4.into_remainder())
        {
            *v = self.process(z, *v);
        }
    }

    /// Four channels (`z`: their states, channel after channel) one sample on, section by
    /// section: the four recursions are independent and overlap in the pipeline.
    #[inline(always)]
    fn four(&self, z: &mut [[f64; 2]], v: [f64; 4]) -> [f64; 4] {
        let ns = self.sections.len();
        let (z0, rest) = z.split_at_mut(ns);
        let (z1, rest) = rest.split_at_mut(ns);
        let (z2, z3) = rest.split_at_mut(ns);
        let [mut a, mut b, mut c, mut d] = v;
        for ((((s, s0), s1), s2), s3) in self.sections.iter().zip(z0).zip(z1).zip(z2).zip(z3) {
            a = s.process(s0, a);
            b = s.process(s1, b);
            c = s.process(s2, c);
            d = s.process(s3, d);
        }
        [a, b, c, d]
    }

    /// Advance a bank's states by one sample of `x` without producing outputs (four
    /// channels at a time, as [`Self::process_lanes_in_place`]).
    #[inline]
    pub fn update_lanes(&self, states: &mut [[f64; 2]], x: &[f64]) {
        let ns = self.sections.len();
        debug_assert_eq!(states.len(), ns * x.len());
        if ns == 0 {
            return;
        }
        let mut z4 = states.chunks_exact_mut(4 * ns);
        let mut x4 = x.chunks_exact(4);
        for (z, v) in (&mut z4).zip(&mut x4) {
            self.four(z, [v[0], v[1], v[2], v[3]]);
        }
        for (z, x) in z4.into_remainder().chunks_exact_mut(ns).zip(x4.remainder()) {
            self.process(z, *x);
        }
    }

    /// Zero state of a bank of `n_channels` in the interleaved layout, for the `*_interleaved`
    /// methods: channels in groups of [`LANES`] (the last padded with idle lanes), one
    /// [`SectionLanes`] per group and section, group `g`, section `i` at `[g * n_sections +
    /// i]`. Each lane's arithmetic is that of [`Self::process`] on one channel, so a group's
    /// lanes are SIMD registers on a dispatched path.
    pub fn new_interleaved_state(&self, n_channels: usize) -> Vec<SectionLanes> {
        vec![SectionLanes::ZERO; n_channels.div_ceil(LANES) * self.sections.len()]
    }

    /// One sample of an interleaved bank (`states` from [`Self::new_interleaved_state`]):
    /// `y[ch]` from `x[ch]`. [`Plain`] gives exactly [`Self::process`] per channel.
    #[inline(always)]
    pub fn process_interleaved_with<A: Arith>(
        &self,
        a: A,
        states: &mut [SectionLanes],
        x: &[f64],
        y: &mut [f64],
    ) {
        debug_assert_eq!(x.len(), y.len());
        let ns = self.sections.len();
        if ns == 0 {
            y.copy_from_slice(x);
            return;
        }
        debug_assert_eq!(states.len(), x.len().div_ceil(LANES) * ns);
        let z = states.chunks_exact_mut(ns);
        for ((z, x), y) in z.zip(x.chunks(LANES)).zip(y.chunks_mut(LANES)) {
            store(y, self.group_with(a, z, load(x)));
        }
    }

    /// [`Self::process_interleaved_with`] in place.
    #[inline(always)]
    pub fn process_interleaved_in_place_with<A: Arith>(
        &self,
        a: A,
        states: &mut [SectionLanes],
        xy: &mut [f64],
    ) {
        let ns = self.sections.len();
        if ns == 0 {
            return;
        }
        debug_assert_eq!(states.len(), xy.len().div_ceil(LANES) * ns);
        let z = states.chunks_exact_mut(ns);
        for (z, v) in z.zip(xy.chunks_mut(LANES)) {
            let y = self.group_with(a, z, load(v));
            store(v, y);
        }
    }

    /// Advance an interleaved bank by one sample of `x` without producing outputs.
    #[inline(always)]
    pub fn update_interleaved_with<A: Arith>(&self, a: A, states: &mut [SectionLanes], x: &[f64]) {
        let ns = self.sections.len();
        if ns == 0 {
            return;
        }
        debug_assert_eq!(states.len(), x.len().div_ceil(LANES) * ns);
        let z = states.chunks_exact_mut(ns);
        for (z, x) in z.zip(x.chunks(LANES)) {
            self.group_with(a, z, load(x));
        }
    }

    /// Every channel's output for zero input ([`Self::free_output`]) of an interleaved bank,
    /// state unchanged.
    #[inline(always)]
    pub fn free_output_interleaved_with<A: Arith>(
        &self,
        a: A,
        states: &[SectionLanes],
        f0: &mut [f64],
    ) {
        let ns = self.sections.len();
        if ns == 0 {
            f0.fill(0.0);
            return;
        }
        let z = states.chunks_exact(ns);
        for (z, f) in z.zip(f0.chunks_mut(LANES)) {
            let mut y = [0.0; LANES];
            for (s, z) in self.sections.iter().zip(z) {
                y = a.mul_add_lanes([s.ba[0]; LANES], y, z.0[0]);
            }
            store(f, y);
        }
    }

    /// One group of [`LANES`] channels (`z`: its `ns` sections' `[s0; LANES], [s1; LANES]`) one
    /// sample on, section by section.
    #[inline(always)]
    fn group_with<A: Arith>(
        &self,
        a: A,
        z: &mut [SectionLanes],
        mut v: [f64; LANES],
    ) -> [f64; LANES] {
        for (c, z) in self.negated.iter().zip(z) {
            v = section_lanes(a, c, &mut z.0, v);
        }
        v
    }

    /// `[b0, b1, b2, -a1, -a2]` per section, the operands of [`section_lanes`].
    pub(crate) fn negated(&self) -> &[[f64; 5]] {
        &self.negated
    }

    /// Zero state for `n_channels` channels, channel `ch` at `[ch * n_sections..][..n_sections]`.
    pub fn new_state(&self, n_channels: usize) -> Vec<[f64; 2]> {
        vec![[0.0; 2]; n_channels * self.sections.len()]
    }

    /// One sample of one channel; `state` has one entry per section.
    #[inline]
    pub fn process(&self, state: &mut [[f64; 2]], x: f64) -> f64 {
        debug_assert_eq!(state.len(), self.sections.len());
        self.sections
            .iter()
            .zip(state)
            .fold(x, |x, (s, z)| s.process(z, x))
    }

    /// A block of one channel: `y[k]` from `x[k]`.
    pub fn process_block(&self, state: &mut [[f64; 2]], x: &[f64], y: &mut [f64]) {
        debug_assert_eq!(x.len(), y.len());
        for (x, y) in x.iter().zip(y) {
            *y = self.process(state, *x);
        }
    }

    /// A bank of independent channels sharing these coefficients. `x` and `y` are
    /// channel-major, `x[ch * n_samples + k]`; `states` as from [`Self::new_state`].
    pub fn process_bank(
        &self,
        states: &mut [[f64; 2]],
        x: &[f64],
        y: &mut [f64],
        n_samples: usize,
    ) {
        let ns = self.sections.len();
        debug_assert_eq!(x.len(), y.len());
        debug_assert_eq!(x.len() * ns, states.len() * n_samples);
        // From `x`, not `states`: an empty cascade has no state but still passes channels through.
        let n_channels = x.len().checked_div(n_samples).unwrap_or(0);
        for ch in 0..n_channels {
            let lane = ch * n_samples..(ch + 1) * n_samples;
            self.process_block(
                &mut states[ch * ns..(ch + 1) * ns],
                &x[lane.clone()],
                &mut y[lane],
            );
        }
    }
}

/// One DF2T section on `N` lanes (`c`: `[b0, b1, b2, -a1, -a2]`, `z`: the lanes' `s0` and
/// `s1`): `y = b0 x + s0`, `s0 <- (b1 x - a1 y) + s1`, `s1 <- b2 x - a2 y`, the order of
/// [`Biquad::process`] and of scipy's `lfilter`. The interleaved banks and the lanes of
/// `selftuning::lanes` both run it.
#[inline(always)]
pub(crate) fn section_lanes<A: Arith, const N: usize>(
    a: A,
    c: &[f64; 5],
    z: &mut [[f64; N]; 2],
    x: [f64; N],
) -> [f64; N] {
    let &[b0, b1, b2, na1, na2] = c;
    let [s0, s1] = *z;
    let y = a.mul_add_lanes([b0; N], x, s0);
    let n0 = a.mul_add_lanes([na1; N], y, a.mul_lanes([b1; N], x));
    *z = [
        a.add_lanes(n0, s1),
        a.mul_add_lanes([na2; N], y, a.mul_lanes([b2; N], x)),
    ];
    y
}

/// Up to [`LANES`] channels of `x`, idle lanes zero: each lane chosen on its own, since a
/// copy of a variable length (a loop over `x` included, which LLVM recognizes) is a call to
/// `memcpy`, seven per closed-loop sample of the paper's 6-channel plant.
#[inline(always)]
fn load(x: &[f64]) -> [f64; LANES] {
    if x.len() == LANES {
        let mut v = [0.0; LANES];
        v.copy_from_slice(x);
        v
    } else {
        core::array::from_fn(|l| x.get(l).copied().unwrap_or(0.0))
    }
}

/// The first `y.len()` (at most [`LANES`]) lanes of `v` into `y`.
#[inline(always)]
fn store(y: &mut [f64], v: [f64; LANES]) {
    if y.len() == LANES {
        y.copy_from_slice(&v);
    } else {
        for (y, v) in y.iter_mut().zip(v) {
            *y = v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_noise;

    const LOWPASS: [f64; 5] = [0.0201, 0.0402, 0.0201, -1.561, 0.6414];
    const NOTCH: [f64; 5] = [0.97, -1.85, 0.97, -1.85, 0.94];

    #[test]
    fn identity_passes_through() {
        let mut z = [0.0; 2];
        for x in test_noise(1, 100) {
            assert_eq!(Biquad::IDENTITY.process(&mut z, x), x);
        }
    }

    #[test]
    fn impulse_response_matches_difference_equation() {
        // DF2T vs direct form I: y[k] = sum b_i x[k-i] - a1 y[k-1] - a2 y[k-2].
        let bq = Biquad::new(NOTCH).unwrap();
        let [b0, b1, b2, a1, a2] = NOTCH;
        let (mut z, mut y1, mut y2) = ([0.0; 2], 0.0, 0.0);
        for k in 0..200 {
            let xk = |i: usize| if k == i { 1.0 } else { 0.0 };
            let df1 = b0 * xk(0) + b1 * xk(1) + b2 * xk(2) - a1 * y1 - a2 * y2;
            let y = bq.process(&mut z, xk(0));
            assert!((y - df1).abs() < 1e-12, "k={k}");
            (y2, y1) = (y1, df1);
        }
    }

    #[test]
    fn sos_row_round_trip_and_validation() {
        let row = [0.0201, 0.0402, 0.0201, 1.0, -1.561, 0.6414];
        let bq = Biquad::try_from(row).unwrap();
        assert_eq!(bq.ba(), &LOWPASS);
        assert_eq!(<[f64; 6]>::from(bq), row);
        let mut bad = row;
        bad[3] = 2.0;
        assert_eq!(
            Cascade::from_sos(&[row, bad]).unwrap_err(),
            FilterError::NotNormalized { section: 1 }
        );
        bad[3] = 1.0;
        bad[5] = f64::NAN;
        assert_eq!(
            Cascade::from_sos(&[row, bad]).unwrap_err(),
            FilterError::NonFinite {
                what: "sos",
                index: 11
            }
        );
        assert!(Biquad::new([0.0, 0.0, f64::INFINITY, 0.0, 0.0]).is_err());
    }

    #[test]
    fn cascade_is_repeated_stage() {
        let (lp, notch) = (Biquad::new(LOWPASS).unwrap(), Biquad::new(NOTCH).unwrap());
        let cascade = Cascade::new(vec![lp, notch]);
        let mut s = cascade.new_state(1);
        let (mut z1, mut z2) = ([0.0; 2], [0.0; 2]);
        for x in test_noise(5, 500) {
            let expected = notch.process(&mut z2, lp.process(&mut z1, x));
            assert_eq!(cascade.process(&mut s, x), expected);
        }
        assert_eq!(s, [z1, z2]);
    }

    #[test]
    fn bank_is_bitwise_per_channel() {
        let cascade = Cascade::new(vec![
            Biquad::new(LOWPASS).unwrap(),
            Biquad::new(NOTCH).unwrap(),
        ]);
        let (n_ch, n) = (3, 300);
        let x = test_noise(9, n_ch * n);
        let mut states = cascade.new_state(n_ch);
        let mut y = vec![0.0; n_ch * n];
        cascade.process_bank(&mut states, &x, &mut y, n);
        for ch in 0..n_ch {
            let mut s = cascade.new_state(1);
            for k in 0..n {
                assert_eq!(y[ch * n + k], cascade.process(&mut s, x[ch * n + k]));
            }
            assert_eq!(&states[2 * ch..2 * ch + 2], &s[..]);
        }
    }

    #[test]
    fn lanes_are_per_channel_process() {
        let cascade = Cascade::new(vec![
            Biquad::new(LOWPASS).unwrap(),
            Biquad::new(NOTCH).unwrap(),
        ]);
        let n_ch = 4;
        let (mut lanes, mut inplace, mut upd) = (
            cascade.new_state(n_ch),
            cascade.new_state(n_ch),
            cascade.new_state(n_ch),
        );
        let mut single: Vec<_> = (0..n_ch).map(|_| cascade.new_state(1)).collect();
        let mut y = [0.0; 4];
        for x in test_noise(13, 200 * n_ch).chunks_exact(n_ch) {
            cascade.process_lanes(&mut lanes, x, &mut y);
            let mut xy = [x[0], x[1], x[2], x[3]];
            cascade.process_lanes_in_place(&mut inplace, &mut xy);
            cascade.update_lanes(&mut upd, x);
            for ch in 0..n_ch {
                assert_eq!(y[ch], cascade.process(&mut single[ch], x[ch]));
            }
            assert_eq!(xy, y);
        }
        assert_eq!(lanes, single.concat());
        assert_eq!(lanes, inplace);
        assert_eq!(lanes, upd);
    }

    #[test]
    fn free_output_plus_direct_gain_is_process() {
        let cascade = Cascade::new(vec![
            Biquad::new(LOWPASS).unwrap(),
            Biquad::new(NOTCH).unwrap(),
            Biquad::new([0.5, 0.1, 0.0, -0.3, 0.0]).unwrap(),
        ]);
        let d = cascade.direct_gain();
        assert_eq!(d, 0.0201 * 0.97 * 0.5);
        let mut s = cascade.new_state(1);
        for x in test_noise(17, 300) {
            let (before, free) = (s.clone(), cascade.free_output(&s));
            assert_eq!(s, before, "free_output leaves the state alone");
            let y = cascade.process(&mut s, x);
            assert!(
                (y - (free + d * x)).abs() < 1e-14,
                "{y} vs {}",
                free + d * x
            );
        }
        assert_eq!(Cascade::new(Vec::new()).direct_gain(), 1.0);
        assert_eq!(Cascade::new(Vec::new()).free_output(&[]), 0.0);
    }

    #[test]
    fn stability_is_jury() {
        let stable = |a1: f64, a2: f64| Biquad::new([1.0, 0.0, 0.0, a1, a2]).unwrap().is_stable();
        assert!(stable(-1.561, 0.6414) && stable(0.0, 0.0) && stable(-1.99, 0.995));
        // Pole at z = 1, at z = -1, on |z| = 1, real pole outside.
        assert!(!stable(-1.0, 0.0) && !stable(1.0, 0.0) && !stable(0.0, 1.0));
        assert!(!stable(-1.96, 0.95));
        let c = Cascade::new(vec![
            Biquad::new(LOWPASS).unwrap(),
            Biquad::new([1.0, 0.0, 0.0, -1.96, 0.95]).unwrap(),
        ]);
        assert_eq!(
            c.check_stable(),
            Err(FilterError::UnstableSection {
                section: 1,
                a1: -1.96,
                a2: 0.95
            })
        );
        assert!(Cascade::new(vec![Biquad::new(NOTCH).unwrap()])
            .check_stable()
            .is_ok());
    }

    #[test]
    fn empty_cascade_passes_through() {
        let cascade = Cascade::new(Vec::new());
        let x = test_noise(2, 20);
        let mut y = vec![0.0; 20];
        cascade.process_bank(&mut [], &x, &mut y, 10);
        assert_eq!(x, y);
    }
}
