//! Filtered-error LMS: the filtered error (31) and the update (34), the paper's algorithm.
//!
//! The error filter `F = H^-1 N P2hat^-1` (closed-loop form with the feedback, eq. (31)) is
//! realized as banks of second-order sections, each applied to every `a1` channel, whose
//! `K n_sens` outputs a block-diagonal state-space system mixes into the `n_act` filtered
//! errors. For the paper `K = 3`: `psi`, `s psi`, `s^2 psi` with `psi = H^-1 N / s^2`, so
//! that the `s^2` of `P2hat^-1` cancels exactly; any discrete `F` fits with `K = 1`.
//!
//! The paper's filter can also run as one bank instead of three: with the bilinear map
//! `s = c (1 - q^-1) / (1 + q^-1)`, `s^k psi = c^k D^k (2 - D)^(2-k) u` for `D = 1 - q^-1`
//! and `u = psi (1 + q^-1)^-2 a1`, so one cascade gives `u` and the taps ([`DerivTaps`])
//! combine `u`, `D u` and `D^2 u`: the banks' cost falls from `3 x 5` to `5` multiply-adds
//! per section and channel. The differences after the cascade amplify its rounding noise at
//! low frequency (python/hardmount/selftuning/banks.py gives the measurements), so the
//! paper's design keeps three banks unless asked (docs/kernel.md).

use alloc::vec::Vec;

use super::spec::{read_sos, write_sos, Dims, Matrices, SpecField, SpecKind};
use super::update::{norm2_with, Update, UpdateCtx};
use super::value::{newest_entries, shift_in, Modal, Val};
use crate::biquad::LANES;
use crate::container::{Container, FormatError, Limit, Shape, Writer};
use crate::simd::{Arith, Plain};
use crate::{BlockDiagonal, Cascade, ConfigError, StateSpaceState};

/// Largest number of error-filter banks.
pub const MAX_BANKS: usize = 8;
const BANK_NAMES: [&str; MAX_BANKS] = [
    "deriv_sos.0",
    "deriv_sos.1",
    "deriv_sos.2",
    "deriv_sos.3",
    "deriv_sos.4",
    "deriv_sos.5",
    "deriv_sos.6",
    "deriv_sos.7",
];

/// The error filter's outputs from one bank: `v_k = sum_j taps[k, j] D^j u` per channel, `u`
/// the bank's output and `D^j u` its `j`-th backward difference (`D = 1 - q^-1`).
#[derive(Debug, Clone, PartialEq)]
pub struct DerivTaps {
    /// Outputs `K` per channel (the mixing system's inputs are `K n_sens`).
    pub outputs: usize,
    /// Differences used plus one (`D^0 u = u` ... `D^(columns-1) u`).
    pub columns: usize,
    /// `outputs x columns`, row-major.
    pub values: Vec<f64>,
}

impl DerivTaps {
    /// Nonzero taps (the multiply-adds per channel of [`combine_taps_with`]).
    pub fn nonzero(&self) -> usize {
        self.values.iter().filter(|&&t| t != 0.0).count()
    }
}

/// The filters of the update: `N(q)` for the regressor and `F` for the error.
#[derive(Debug, Clone, PartialEq)]
pub struct FeLms {
    /// The noise-shaping filter `N(q)`, eq. (48), scalar and applied per channel.
    pub(crate) n_filter: Cascade,
    /// The error filter's banks, each applied to every `a1` channel.
    pub(crate) banks: Vec<Cascade>,
    /// With one bank: its outputs from the bank's differences.
    pub(crate) taps: Option<DerivTaps>,
    /// Mixes the `K n_sens` bank outputs into the `n_act` filtered errors.
    pub(crate) mixing: BlockDiagonal,
    /// Taps per reference channel when `psi` is a tapped delay line
    /// ([`UpdateCtx::delay_line`]): `N` runs on each channel's newest entry and the older
    /// entries of `phi` move up by one.
    pub(crate) line: Option<usize>,
}

/// The coefficients of [`FeLms`] as a file holds them.
#[derive(Debug, Clone, PartialEq)]
pub struct FeLmsSpec {
    /// `N(q)` as sections.
    pub n_sos: Vec<[f64; 6]>,
    /// The `K` error-filter banks (`deriv_sos.0` ... in files).
    pub deriv_sos: Vec<Vec<[f64; 6]>>,
    /// With one bank, the outputs from its differences; `None`: each bank's output is one.
    pub deriv_taps: Option<DerivTaps>,
    /// The mixing system: `K n_sens` inputs (all channels of bank 0, then of bank 1, ...)
    /// to `n_act` outputs, `A` block diagonal in 1x1 and 2x2 blocks.
    pub mixing: Matrices,
}

/// States and scratch of [`FeLms`] (the banks' states interleaved,
/// [`Cascade::new_interleaved_state`]).
#[derive(Debug, Clone, PartialEq)]
#[allow(private_bounds)]
pub struct FeLmsState<T: Val = f64, M = StateSpaceState> {
    /// `N`'s states over the regressor entries, or on a delay line over each channel's
    /// newest entry.
    pub(crate) n: Vec<T::Bank>,
    /// On a delay line: each channel's newest entry and its `N` output (scratch); empty
    /// otherwise.
    pub(crate) newest: Vec<T>,
    pub(crate) newest_phi: Vec<T>,
    pub(crate) banks: Vec<Vec<T::Bank>>,
    pub(crate) mixing: M,
    /// `phi(k) = N psi(k)`.
    pub(crate) phi: Vec<T>,
    /// Bank outputs (`K n_sens`).
    pub(crate) v: Vec<T>,
    /// With taps: `D^j u` of this sample, `j`-major (`columns n_sens`).
    pub(crate) diffs: Vec<T>,
    /// With taps: `D^j u` of the last sample for `j < columns - 1`.
    pub(crate) last: Vec<T>,
    /// `e(k)`, eq. (31) (`n_act`).
    pub(crate) e: Vec<T>,
}

impl FeLms {
    /// The noise-shaping filter `N(q)`.
    pub fn n_filter(&self) -> &Cascade {
        &self.n_filter
    }

    /// The error filter's banks.
    pub fn banks(&self) -> &[Cascade] {
        &self.banks
    }

    /// The mixing state space.
    pub fn mixing(&self) -> &BlockDiagonal {
        &self.mixing
    }

    /// The taps of a one-bank error filter.
    pub fn taps(&self) -> Option<&DerivTaps> {
        self.taps.as_ref()
    }

    /// Error-filter outputs per channel (the mixing system's inputs over `n_sens`).
    pub fn outputs(&self) -> usize {
        self.taps.as_ref().map_or(self.banks.len(), |t| t.outputs)
    }
}

/// `D^j x` for `j = 1 ..` from `D^0 x` (the leading `p` values of `diffs`), `j`-major, and
/// `last` set to this sample's `D^j x` (`j < columns - 1`). Each difference is one
/// subtraction of consecutive samples: exact when they are within a factor of two.
#[inline(always)]
pub(crate) fn differences<T: Val>(diffs: &mut [T], last: &mut [T], p: usize) {
    for (j, last) in last.chunks_exact_mut(p).enumerate() {
        let (done, next) = diffs.split_at_mut((j + 1) * p);
        let cur = &done[j * p..];
        for ((d, &x), old) in next[..p].iter_mut().zip(cur).zip(last.iter_mut()) {
            *d = T::sub(x, *old);
            *old = x;
        }
    }
}

/// `v_k = sum_j taps[k, j] D^j x` per channel (`v` output-major), zero taps skipped.
#[inline(always)]
pub(crate) fn combine_taps_with<A: Arith, T: Val>(a: A, t: &DerivTaps, diffs: &[T], v: &mut [T]) {
    let p = v.len() / t.outputs.max(1);
    for (row, v) in t.values.chunks_exact(t.columns).zip(v.chunks_exact_mut(p)) {
        v.fill(T::default());
        for (&c, d) in row.iter().zip(diffs.chunks_exact(p)) {
            if c != 0.0 {
                for (v, &d) in v.iter_mut().zip(d) {
                    *v = T::madd(a, c, d, *v);
                }
            }
        }
    }
}

impl FeLms {
    /// Zero states on values `T` for a regressor of `n_regressor` and `dims`, the mixing
    /// system's state `mixing`.
    pub(crate) fn state_of<T: Val, M>(
        &self,
        n_regressor: usize,
        dims: Dims,
        mixing: M,
    ) -> FeLmsState<T, M> {
        let ns = dims.n_sens;
        let z = |n: usize| alloc::vec![T::default(); n];
        let newest = self.line.map_or(0, |l| n_regressor / l);
        FeLmsState {
            n: T::bank_state(&self.n_filter, self.line.map_or(n_regressor, |_| newest)),
            newest: z(newest),
            newest_phi: z(newest),
            banks: self.banks.iter().map(|b| T::bank_state(b, ns)).collect(),
            mixing,
            phi: z(n_regressor),
            v: z(self.outputs() * ns),
            diffs: z(self.taps.as_ref().map_or(0, |t| t.columns * ns)),
            last: z(self.taps.as_ref().map_or(0, |t| (t.columns - 1) * ns)),
            e: z(dims.n_act),
        }
    }

    /// `phi = N psi` and eq. (31), `e = mixing([bank_0 a1; ...; bank_{K-1} a1])`, on values
    /// `T`, the mixing system `mixing` stepped on them.
    #[inline(always)]
    pub(crate) fn measure_of<A: Arith, T: Val, M: Modal<T>>(
        &self,
        a: A,
        mixing: &M,
        s: &mut FeLmsState<T, M::State>,
        psi: &[T],
        a1: &[T],
    ) {
        self.filter_regressor_of(a, s, psi);
        let p = a1.len();
        if let Some(t) = &self.taps {
            T::bank(a, &self.banks[0], &mut s.banks[0], a1, &mut s.diffs[..p]);
            differences(&mut s.diffs, &mut s.last, p);
            combine_taps_with(a, t, &s.diffs, &mut s.v);
        } else {
            for ((bank, z), v) in self
                .banks
                .iter()
                .zip(&mut s.banks)
                .zip(s.v.chunks_exact_mut(p))
            {
                T::bank(a, bank, z, a1, v);
            }
        }
        mixing.process(a, &mut s.mixing, &s.v, &mut s.e);
    }

    /// Regressor entries `N` filters per sample: every entry, or on a delay line each
    /// channel's newest.
    pub(crate) fn filtered_entries(&self, n_regressor: usize) -> usize {
        self.line.map_or(n_regressor, |l| n_regressor / l)
    }

    /// `phi = N psi` on values `T`: every entry through `N`, or on a delay line each
    /// channel's newest entry through it and the older ones moved up by one ([`shift_in`]).
    #[inline(always)]
    pub(crate) fn filter_regressor_of<A: Arith, T: Val, M>(
        &self,
        a: A,
        s: &mut FeLmsState<T, M>,
        psi: &[T],
    ) {
        let Some(l) = self.line else {
            T::bank(a, &self.n_filter, &mut s.n, psi, &mut s.phi);
            return;
        };
        newest_entries(psi, l, &mut s.newest);
        T::bank(a, &self.n_filter, &mut s.n, &s.newest, &mut s.newest_phi);
        shift_in(&mut s.phi, l, &s.newest_phi);
    }

    /// Eq. (34) on values `T`: `W <- W - mu e phi^T`.
    #[inline(always)]
    pub(crate) fn update_of<A: Arith, T: Val, S>(
        &self,
        a: A,
        s: &FeLmsState<T, S>,
        w: &mut [T],
        mu: T,
    ) {
        T::rank_one(a, w, &s.e, &s.phi, mu);
    }
}

impl FeLmsSpec {
    /// Error-filter outputs per channel: the taps' rows, or one per bank.
    pub fn outputs(&self) -> usize {
        self.deriv_taps
            .as_ref()
            .map_or(self.deriv_sos.len(), |t| t.outputs)
    }
}

impl Update for FeLms {
    type Spec = FeLmsSpec;
    type State = FeLmsState;
    const NAME: &'static str = "felms";
    const FIELDS: &'static [SpecField] = &[
        SpecField {
            name: "n_sos",
            kind: SpecKind::Array,
            shape: "(n_sections, 6)",
            optional: None,
            doc: "the noise-shaping filter N(q), eq. (48), applied to every regressor entry",
        },
        SpecField {
            name: "deriv_sos",
            kind: SpecKind::ArrayList,
            shape: "K x (n_sections, 6)",
            optional: None,
            doc: "the error filter's K <= 8 banks (the paper: psi, s psi, s^2 psi), each applied to every a1 channel",
        },
        SpecField {
            name: "deriv_taps",
            kind: SpecKind::Array,
            shape: "(K, m)",
            optional: Some("each of the K banks gives one output"),
            doc: "with one bank u = deriv_sos.0 a1: K <= 8 outputs v_k = sum_j deriv_taps[k, j] (1 - q^-1)^j u per channel, m <= 8 (psi, s psi, s^2 psi from one cascade, design_self_tuning(banks=\"one\"))",
        },
        SpecField {
            name: "mix_a",
            kind: SpecKind::Array,
            shape: "(n_mix, n_mix)",
            optional: None,
            doc: "mixing system A, block diagonal in 1x1 and 2x2 blocks",
        },
        SpecField {
            name: "mix_b",
            kind: SpecKind::Array,
            shape: "(n_mix, K n_sens)",
            optional: None,
            doc: "mixing system B (inputs: every channel of bank 0, then bank 1, ...)",
        },
        SpecField {
            name: "mix_c",
            kind: SpecKind::Array,
            shape: "(n_act, n_mix)",
            optional: None,
            doc: "mixing system C",
        },
        SpecField {
            name: "mix_d",
            kind: SpecKind::Array,
            shape: "(n_act, K n_sens)",
            optional: None,
            doc: "mixing system D",
        },
    ];

    fn read(c: &Container<'_>, dims: Dims) -> Result<Self::Spec, FormatError> {
        let mut deriv_sos = Vec::new();
        for name in BANK_NAMES {
            if c.get(name).is_none() {
                break;
            }
            deriv_sos.push(read_sos(c, name)?);
        }
        // A gap (bank k missing, a later one present) is a missing bank k.
        let k = deriv_sos.len();
        if k == 0 || BANK_NAMES[k..].iter().any(|n| c.get(n).is_some()) {
            return Err(FormatError::Missing {
                name: BANK_NAMES[k.min(MAX_BANKS - 1)],
            });
        }
        let deriv_taps = match c.get("deriv_taps") {
            None => None,
            Some(_) => {
                let (values, st) = c.f64_array("deriv_taps", &[Shape::ANY, Shape::ANY])?;
                let (outputs, columns) = (st.dims()[0], st.dims()[1]);
                let max = MAX_BANKS as u64;
                if !(1..=max).contains(&outputs) || !(1..=max).contains(&columns) {
                    return Err(FormatError::Value {
                        name: "deriv_taps",
                        need: "a (K, m) array with 1 <= K <= 8 outputs and 1 <= m <= 8 differences",
                    });
                }
                if k != 1 {
                    return Err(FormatError::Value {
                        name: "deriv_taps",
                        need: "given with exactly one bank deriv_sos.0 (the taps combine that bank's differences)",
                    });
                }
                Some(DerivTaps {
                    outputs: outputs as usize,
                    columns: columns as usize,
                    values,
                })
            }
        };
        let outputs = deriv_taps.as_ref().map_or(k, |t| t.outputs);
        let inputs = (outputs * dims.n_sens) as u64;
        let (a, sa) = c.f64_array("mix_a", &[Shape::ANY, Shape::ANY])?;
        let nm = sa.dims()[0];
        c.limits().check(Limit::States, "mix_a", nm)?;
        if sa.dims()[1] != nm {
            return Err(FormatError::WrongShape {
                name: "mix_a",
                expected: Shape::new(&[nm, nm]),
                got: sa,
            });
        }
        let na = dims.n_act as u64;
        Ok(FeLmsSpec {
            n_sos: read_sos(c, "n_sos")?,
            deriv_sos,
            deriv_taps,
            mixing: Matrices {
                n_states: nm as usize,
                a,
                b: c.f64_array("mix_b", &[nm, inputs])?.0,
                c: c.f64_array("mix_c", &[na, nm])?.0,
                d: c.f64_array("mix_d", &[na, inputs])?.0,
            },
        })
    }

    fn write(spec: &Self::Spec, f: &mut Writer, dims: Dims) {
        write_sos(f, "n_sos", &spec.n_sos);
        for (sos, name) in spec.deriv_sos.iter().zip(BANK_NAMES) {
            write_sos(f, name, sos);
        }
        if let Some(t) = &spec.deriv_taps {
            f.f64(
                "deriv_taps",
                &[t.outputs as u64, t.columns as u64],
                &t.values,
            );
        }
        let m = &spec.mixing;
        let (nm, na) = (m.n_states as u64, dims.n_act as u64);
        let inputs = (spec.outputs() * dims.n_sens) as u64;
        f.f64("mix_a", &[nm, nm], &m.a)
            .f64("mix_b", &[nm, inputs], &m.b)
            .f64("mix_c", &[na, nm], &m.c)
            .f64("mix_d", &[na, inputs], &m.d);
    }

    fn state_values(spec: &Self::Spec, ctx: UpdateCtx) -> u64 {
        let dims = ctx.dims;
        let (nr, ns, na) = (
            ctx.n_regressor as u64,
            dims.n_sens as u64,
            dims.n_act as u64,
        );
        let banks: u64 = spec.deriv_sos.iter().map(|b| b.len() as u64).sum();
        let k = spec.outputs() as u64;
        let diffs = spec
            .deriv_taps
            .as_ref()
            .map_or(0, |t| 2 * t.columns as u64 - 1);
        let lanes = |n: u64| n.div_ceil(LANES as u64) * LANES as u64;
        2 * spec.n_sos.len() as u64 * lanes(nr)
            + 2 * banks * lanes(ns)
            + 2 * spec.mixing.n_states as u64
            + nr
            + (k + diffs) * ns
            + na
    }

    fn build(spec: &Self::Spec, ctx: UpdateCtx) -> Result<Self, ConfigError> {
        let k = spec.deriv_sos.len();
        if k == 0 || k > MAX_BANKS {
            return Err(ConfigError::Size {
                what: "deriv_sos",
                expected: MAX_BANKS,
                got: k,
            });
        }
        let banks = spec
            .deriv_sos
            .iter()
            .zip(BANK_NAMES)
            .map(|(sos, name)| super::stable_cascade(name, sos))
            .collect::<Result<Vec<_>, _>>()?;
        if let Some(t) = &spec.deriv_taps {
            if k != 1 {
                return Err(ConfigError::OutOfRange {
                    what: "deriv_sos",
                    index: 0,
                    got: k as f64,
                    need: "a single bank when deriv_taps is given",
                });
            }
            for (index, n) in [t.outputs, t.columns].into_iter().enumerate() {
                if !(1..=MAX_BANKS).contains(&n) {
                    return Err(ConfigError::OutOfRange {
                        what: "deriv_taps shape",
                        index,
                        got: n as f64,
                        need: "1..=8 (outputs, differences + 1)",
                    });
                }
            }
            if t.values.len() != t.outputs * t.columns {
                return Err(ConfigError::Size {
                    what: "deriv_taps",
                    expected: t.outputs * t.columns,
                    got: t.values.len(),
                });
            }
            if let Some(index) = t.values.iter().position(|v| !v.is_finite()) {
                return Err(ConfigError::NonFinite {
                    what: "deriv_taps",
                    index,
                });
            }
        }
        let m = &spec.mixing;
        let (ns, na) = (ctx.dims.n_sens, ctx.dims.n_act);
        let mixing =
            BlockDiagonal::new(m.n_states, spec.outputs() * ns, na, &m.a, &m.b, &m.c, &m.d)
                .map_err(ConfigError::matrices(["mix_a", "mix_b", "mix_c", "mix_d"]))?;
        Ok(Self {
            n_filter: super::stable_cascade("n_sos", &spec.n_sos)?,
            banks,
            taps: spec.deriv_taps.clone(),
            mixing,
            line: ctx.line(),
        })
    }

    fn new_state(&self, ctx: UpdateCtx) -> Self::State {
        self.state_of(ctx.n_regressor, ctx.dims, self.mixing.new_state())
    }

    fn reset(s: &mut Self::State) {
        s.n.fill(f64::BANK_ZERO);
        s.newest.fill(0.0);
        s.newest_phi.fill(0.0);
        s.banks.iter_mut().for_each(|b| b.fill(f64::BANK_ZERO));
        s.mixing.reset();
        s.mixing.scratch.fill(0.0);
        s.phi.fill(0.0);
        s.v.fill(0.0);
        s.diffs.fill(0.0);
        s.last.fill(0.0);
        s.e.fill(0.0);
    }

    /// `phi = N psi` and eq. (31): `e = mixing([bank_0 a1; ...; bank_{K-1} a1])`;
    /// `J = e^T e`, `p = phi^T phi`.
    #[inline]
    fn measure(&self, s: &mut Self::State, psi: &[f64], a1: &[f64], w: &[f64]) -> (f64, f64) {
        self.measure_with(Plain, s, psi, a1, w)
    }

    /// Eq. (34): `W <- W - mu e phi^T`.
    #[inline]
    fn update(&self, s: &mut Self::State, w: &mut [f64], mu: f64) -> f64 {
        self.update_with(Plain, s, w, mu)
    }

    #[inline(always)]
    fn measure_with<A: Arith>(
        &self,
        a: A,
        s: &mut Self::State,
        psi: &[f64],
        a1: &[f64],
        _w: &[f64],
    ) -> (f64, f64) {
        self.measure_of(a, &self.mixing, s, psi, a1);
        (
            super::dot_with(a, &s.e, &s.e),
            super::dot_with(a, &s.phi, &s.phi),
        )
    }

    #[inline(always)]
    fn update_with<A: Arith>(&self, a: A, s: &mut Self::State, w: &mut [f64], mu: f64) -> f64 {
        self.update_of(a, s, w, mu);
        norm2_with(a, w)
    }

    /// `phi = N psi(k)` as on a measured sample (the error filter waits for good data).
    #[inline(always)]
    fn held<A: Arith>(&self, a: A, s: &mut Self::State, psi: &[f64]) {
        self.filter_regressor_of(a, s, psi);
    }

    fn error<'s>(&self, s: &'s Self::State) -> &'s [f64] {
        &s.e
    }

    fn filtered_regressor<'s>(&self, s: &'s Self::State) -> &'s [f64] {
        &s.phi
    }

    fn macs(&self, ctx: UpdateCtx) -> usize {
        let (nr, ns, na) = (ctx.n_regressor, ctx.dims.n_sens, ctx.dims.n_act);
        let banks: usize = self.banks.iter().map(Cascade::len).sum();
        let taps = self
            .taps
            .as_ref()
            .map_or(0, |t| t.nonzero() + t.columns - 1);
        self.filtered_entries(nr) * 5 * self.n_filter.len()
            + ns * (5 * banks + taps)
            + self.mixing.macs_per_sample()
            + na
            + nr
            + na * (1 + nr)
    }
}

/// `W <- W - mu e phi^T`, `W` row-major (`e.len()` rows of `phi.len()`).
/// With the arithmetic of a dispatched path: one multiply-add per weight.
#[inline(always)]
pub(crate) fn rank_one_update_with<A: Arith>(a: A, w: &mut [f64], e: &[f64], phi: &[f64], mu: f64) {
    let n = phi.len();
    debug_assert_eq!(w.len(), n * e.len());
    if n == 0 {
        return;
    }
    // Eight weights at a time as whole-register multiply-adds (a plain loop was vectorized
    // with a run-time alias check and a remainder loop per row).
    let (p4, p_tail) = phi.as_chunks::<8>();
    for (row, &e) in w.chunks_exact_mut(n).zip(e) {
        let g = -(mu * e);
        let (w4, w_tail) = row.as_chunks_mut::<8>();
        for (w, p) in w4.iter_mut().zip(p4) {
            *w = a.mul_add_lanes([g; 8], *p, *w);
        }
        for (w, &p) in w_tail.iter_mut().zip(p_tail) {
            *w = a.mul_add(g, p, *w);
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::test_noise;

    /// `n` stable sections `[b0, b1, b2, 1, a1, a2]` with `b0 != 0`.
    pub(crate) fn sections(seed: u64, n: usize) -> Vec<[f64; 6]> {
        test_noise(seed, 5 * n)
            .chunks_exact(5)
            .map(|v| {
                let (rad, ang) = (0.5 + 0.3 * v[3], 1.0 + v[4]);
                [
                    1.0 + 0.3 * v[0],
                    0.6 * v[1],
                    0.4 * v[2],
                    1.0,
                    -2.0 * rad * ang.cos(),
                    rad * rad,
                ]
            })
            .collect()
    }

    /// A cascade of DF2T sections on `x`, states `z` (one pair per section).
    pub(crate) fn cascade(sos: &[[f64; 6]], z: &mut [[f64; 2]], x: f64) -> f64 {
        let mut y = x;
        for (c, z) in sos.iter().zip(z) {
            let x = y;
            y = c[0] * x + z[0];
            z[0] = c[1] * x - c[4] * y + z[1];
            z[1] = c[2] * x - c[5] * y;
        }
        y
    }

    /// A mixing system of 3 states (one 2x2 rotation block, one 1x1) from `inputs` inputs
    /// to `outputs` outputs.
    pub(crate) fn mixing(seed: u64, inputs: usize, outputs: usize) -> Matrices {
        let (r, t) = (0.8f64, 0.7f64);
        Matrices {
            n_states: 3,
            a: vec![
                r * t.cos(),
                -r * t.sin(),
                0.0,
                r * t.sin(),
                r * t.cos(),
                0.0,
                0.0,
                0.0,
                -0.4,
            ],
            b: test_noise(seed, 3 * inputs),
            c: test_noise(seed + 1, outputs * 3),
            d: test_noise(seed + 2, outputs * inputs),
        }
    }

    /// `y = C x + D v`, then `x <- A x + B v`, by plain loops.
    pub(crate) fn state_space(m: &Matrices, x: &mut Vec<f64>, v: &[f64]) -> Vec<f64> {
        let (n, p) = (m.n_states, v.len());
        let q = m.c.len() / n;
        let y = (0..q)
            .map(|o| {
                (0..n).map(|i| m.c[o * n + i] * x[i]).sum::<f64>()
                    + (0..p).map(|i| m.d[o * p + i] * v[i]).sum::<f64>()
            })
            .collect();
        *x = (0..n)
            .map(|o| {
                (0..n).map(|i| m.a[o * n + i] * x[i]).sum::<f64>()
                    + (0..p).map(|i| m.b[o * p + i] * v[i]).sum::<f64>()
            })
            .collect();
        y
    }

    /// 2 sensors, 3 actuators, 4 regressor entries, two banks of unequal length and a
    /// 3-state mixing system: over several samples `phi = N psi` and the filtered error
    /// `e = mixing([bank_0 a1; bank_1 a1])` are what DF2T recursions and the state space
    /// written here give, `J = e^T e`, `p = phi^T phi`, and one update is
    /// `W -= mu e phi^T` exactly (a halved or mis-signed step fails).
    #[test]
    fn one_step_is_the_lms_formula_with_a_direct_filtered_error() {
        let (ns, na, nr) = (2, 3, 4);
        let ctx = UpdateCtx {
            dims: Dims {
                n_ref: nr,
                n_sens: ns,
                n_act: na,
            },
            n_regressor: nr,
            delay_line: None,
        };
        let spec = FeLmsSpec {
            n_sos: sections(1, 2),
            deriv_sos: vec![sections(2, 2), sections(3, 1)],
            deriv_taps: None,
            mixing: mixing(4, 2 * ns, na),
        };
        let alg = FeLms::build(&spec, ctx).unwrap();
        let mut st = alg.new_state(ctx);
        let mut w = test_noise(7, na * nr);
        let mut zn = vec![vec![[0.0f64; 2]; 2]; nr];
        let mut zb = [
            vec![vec![[0.0f64; 2]; 2]; ns],
            vec![vec![[0.0f64; 2]; 1]; ns],
        ];
        let mut x = vec![0.0; 3];
        let mu = 0.05;
        for k in 0..8 {
            let psi = test_noise(100 + k, nr);
            let a1 = test_noise(200 + k, ns);
            let (j, p) = alg.measure(&mut st, &psi, &a1, &w);
            let phi: Vec<f64> = (0..nr)
                .map(|i| cascade(&spec.n_sos, &mut zn[i], psi[i]))
                .collect();
            let mut v = Vec::new();
            for (b, z) in spec.deriv_sos.iter().zip(&mut zb) {
                for s in 0..ns {
                    v.push(cascade(b, &mut z[s], a1[s]));
                }
            }
            let e = state_space(&spec.mixing, &mut x, &v);
            for (i, (a, b)) in alg.filtered_regressor(&st).iter().zip(&phi).enumerate() {
                assert!((a - b).abs() < 1e-12, "phi[{i}] at {k}: {a} vs {b}");
            }
            for (i, (a, b)) in alg.error(&st).iter().zip(&e).enumerate() {
                assert!(
                    (a - b).abs() < 1e-12 * (1.0 + b.abs()),
                    "e[{i}] at {k}: {a} vs {b}"
                );
            }
            let pp: f64 = phi.iter().map(|x| x * x).sum();
            let ee: f64 = e.iter().map(|x| x * x).sum();
            assert!((p - pp).abs() < 1e-12 * (1.0 + pp), "p at {k}");
            assert!((j - ee).abs() < 1e-12 * (1.0 + ee), "J at {k}");
            let mut want = w.clone();
            for a in 0..na {
                for i in 0..nr {
                    want[a * nr + i] -= mu * e[a] * phi[i];
                }
            }
            let norm2 = alg.update(&mut st, &mut w, mu);
            for i in 0..na * nr {
                assert!(
                    (w[i] - want[i]).abs() < 1e-12 * (1.0 + want[i].abs()),
                    "w[{i}] at {k}"
                );
            }
            let n2: f64 = want.iter().map(|x| x * x).sum();
            assert!((norm2 - n2).abs() < 1e-12 * n2);
            assert_eq!(alg.step_size(0.3, 1e-3, pp), 0.3 / (1e-3 + pp));
        }
    }
}
