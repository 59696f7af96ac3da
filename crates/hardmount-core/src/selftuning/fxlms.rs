//! Filtered-reference LMS (FxLMS), MIMO: every regressor entry filtered by every element
//! of the secondary path `S` (for the generalized FIR, `S = P2hat H` in closed-loop form
//! with the feedback), and the measured error `a1` itself as the error. The baseline that
//! control engineers know; it needs a model of `S` but no inverse of it, so it also works
//! for a non-minimum-phase plant, at the cost of slower convergence and
//! `n_sens n_act n_regressor` filters per sample.

use alloc::{vec, vec::Vec};

use super::spec::{Dims, SpecField, SpecKind};
use super::update::{norm2_with, Update, UpdateCtx};
use super::value::{newest_entries, shift_in};
use crate::biquad::LANES;
use crate::container::{Container, FormatError, Limit, Shape, Writer};
use crate::simd::{Arith, Plain};
use crate::{Cascade, ConfigError, SectionLanes};

/// The secondary-path model, one cascade per element `S[s, j]` (sensor `s`, actuator `j`).
#[derive(Debug, Clone, PartialEq)]
pub struct FxLms {
    /// `S[s, j]` at index `s n_act + j`.
    pub(crate) sec: Vec<Cascade>,
    /// Taps per reference channel when `psi` is a tapped delay line
    /// ([`UpdateCtx::delay_line`]): `r[s, j, c L + i](k) = r[s, j, c L + i - 1](k - 1)`, so
    /// only each channel's newest entry is filtered and the rest shift by one.
    line: Option<usize>,
}

/// The coefficients of [`FxLms`] as a file holds them.
#[derive(Debug, Clone, PartialEq)]
pub struct FxLmsSpec {
    /// Sections per element (every element has as many; pad with `[1, 0, 0, 1, 0, 0]`).
    pub n_sections: usize,
    /// `(n_sens, n_act, n_sections, 6)` row-major: element `[s, j]`'s sections.
    pub sec_sos: Vec<f64>,
}

/// States and scratch of [`FxLms`].
#[derive(Debug, Clone, PartialEq)]
pub struct FxLmsState {
    /// Per element, its cascade's states over the regressor entries (interleaved,
    /// [`Cascade::new_interleaved_state`]: the entries are the bank's channels), or on a
    /// delay line over each reference channel's newest entry.
    z: Vec<SectionLanes>,
    /// On a delay line: each channel's newest entry and its filtered value (scratch,
    /// `n_ref`); empty otherwise.
    newest: Vec<f64>,
    newest_r: Vec<f64>,
    /// Filtered reference `r[s, j, i] = S[s, j] psi_i` (`n_sens n_act n_regressor`).
    r: Vec<f64>,
    /// The error, `a1(k)`.
    e: Vec<f64>,
    /// `S[s, j]` states on `v_j` (`n_sens n_act` cascades), `v = W psi` (`n_act`) and one
    /// element's output (scratch).
    zv: Vec<[f64; 2]>,
    v: Vec<f64>,
    sv: [f64; 1],
    /// `d = a1 - S v` (`n_sens`): the measurement without the feedforward's modelled part,
    /// an estimate of a1 with feedforward off.
    pub(crate) d: Vec<f64>,
}

impl FxLms {
    /// The secondary-path elements, `S[s, j]` at `s n_act + j`.
    pub fn secondary_path(&self) -> &[Cascade] {
        &self.sec
    }

    /// Regressor entries each element's cascade filters per sample: every entry, or on a
    /// delay line each channel's newest.
    fn filtered_channels(&self, n_regressor: usize) -> usize {
        self.line.map_or(n_regressor, |l| n_regressor / l)
    }

    /// `r[s, j, :] = S[s, j] psi(k)`: every entry through the element's bank, or on a delay
    /// line each channel's newest entry through it and the older ones moved up by one
    /// ([`shift_in`]).
    #[inline(always)]
    fn filter_regressor<A: Arith>(&self, a: A, st: &mut FxLmsState, psi: &[f64]) {
        let nr = psi.len();
        let sections = self.sec.first().map_or(0, Cascade::len);
        let rows = st.r.chunks_exact_mut(nr.max(1));
        let Some(l) = self.line else {
            let per = (nr.div_ceil(LANES) * sections).max(1);
            for ((s, z), r) in self.sec.iter().zip(st.z.chunks_exact_mut(per)).zip(rows) {
                s.process_interleaved_with(a, z, psi, r);
            }
            return;
        };
        newest_entries(psi, l, &mut st.newest);
        let per = (st.newest.len().div_ceil(LANES) * sections).max(1);
        for ((s, z), r) in self.sec.iter().zip(st.z.chunks_exact_mut(per)).zip(rows) {
            s.process_interleaved_with(a, z, &st.newest, &mut st.newest_r);
            shift_in(r, l, &st.newest_r);
        }
    }
}

impl Update for FxLms {
    type Spec = FxLmsSpec;
    type State = FxLmsState;
    const NAME: &'static str = "fxlms";
    const FIELDS: &'static [SpecField] = &[SpecField {
        name: "sec_sos",
        kind: SpecKind::Array,
        shape: "(n_sens, n_act, n_sections, 6)",
        optional: None,
        doc: "the secondary path S = P2hat H (closed loop) as one cascade per element",
    }];

    fn read(c: &Container<'_>, dims: Dims) -> Result<Self::Spec, FormatError> {
        let (ns, na) = (dims.n_sens as u64, dims.n_act as u64);
        let declared = c
            .get("sec_sos")
            .map_or(0, |e| e.shape().dims().get(2).copied().unwrap_or(0));
        c.limits().check(Limit::Sections, "sec_sos", declared)?;
        let (sec_sos, shape) = c.f64_array("sec_sos", &[ns, na, Shape::ANY, 6])?;
        Ok(FxLmsSpec {
            n_sections: shape.dims()[2] as usize,
            sec_sos,
        })
    }

    fn write(spec: &Self::Spec, f: &mut Writer, dims: Dims) {
        let shape = [
            dims.n_sens as u64,
            dims.n_act as u64,
            spec.n_sections as u64,
            6,
        ];
        f.f64("sec_sos", &shape, &spec.sec_sos);
    }

    fn state_values(spec: &Self::Spec, ctx: UpdateCtx) -> u64 {
        let ns = ctx.dims.n_sens as u64;
        // Declared sizes may be huge: saturate, the limit check refuses the result.
        let elements = ns * ctx.dims.n_act as u64;
        let n = elements.saturating_mul(ctx.n_regressor as u64);
        // the interleaved states pad the entries to whole groups of lanes
        let padded =
            elements.saturating_mul((ctx.n_regressor as u64).div_ceil(LANES as u64) * LANES as u64);
        padded
            .saturating_mul(2 * spec.n_sections as u64)
            .saturating_add(n)
            .saturating_add(ns)
            .saturating_add(
                ns.saturating_mul(ctx.dims.n_act as u64)
                    .saturating_mul(2 * spec.n_sections as u64),
            )
            .saturating_add(ctx.dims.n_act as u64 + ns + 1)
    }

    fn build(spec: &Self::Spec, ctx: UpdateCtx) -> Result<Self, ConfigError> {
        let (ns, na) = (ctx.dims.n_sens, ctx.dims.n_act);
        let per = 6 * spec.n_sections;
        if spec.sec_sos.len() != ns * na * per {
            return Err(ConfigError::Size {
                what: "sec_sos",
                expected: ns * na * per,
                got: spec.sec_sos.len(),
            });
        }
        let rows = spec.sec_sos.as_chunks::<6>().0;
        let sec = (0..ns * na)
            .map(|k| {
                super::stable_cascade("sec_sos", &rows[k * spec.n_sections..][..spec.n_sections])
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            sec,
            line: ctx.line(),
        })
    }

    fn new_state(&self, ctx: UpdateCtx) -> Self::State {
        let n = self.sec.len() * ctx.n_regressor;
        let sections = self.sec.first().map_or(0, Cascade::len);
        let channels = self.filtered_channels(ctx.n_regressor);
        let newest = if self.line.is_some() { channels } else { 0 };
        FxLmsState {
            z: self
                .sec
                .iter()
                .flat_map(|c| c.new_interleaved_state(channels))
                .collect(),
            newest: vec![0.0; newest],
            newest_r: vec![0.0; newest],
            r: vec![0.0; n],
            e: vec![0.0; ctx.dims.n_sens],
            zv: vec![[0.0; 2]; self.sec.len() * sections],
            v: vec![0.0; ctx.dims.n_act],
            sv: [0.0],
            d: vec![0.0; ctx.dims.n_sens],
        }
    }

    fn reset(s: &mut Self::State) {
        s.z.fill(SectionLanes::ZERO);
        s.newest.fill(0.0);
        s.newest_r.fill(0.0);
        s.r.fill(0.0);
        s.e.fill(0.0);
        s.zv.fill([0.0; 2]);
        s.v.fill(0.0);
        s.sv = [0.0];
        s.d.fill(0.0);
    }

    /// `r[s, j, :] = S[s, j] psi`, `e = a1`, and `d = a1 - S (W psi)` (left as it was when
    /// `w` is empty: the hybrid's inner factor, whose `d` would mean nothing); `J = e^T e`,
    /// `p = r^T r`.
    #[inline]
    fn measure(&self, st: &mut Self::State, psi: &[f64], a1: &[f64], w: &[f64]) -> (f64, f64) {
        self.measure_with(Plain, st, psi, a1, w)
    }

    /// [`Self::measure`] with the arithmetic of a dispatched path: each element's bank runs
    /// over the regressor entries as SIMD lanes ([`Cascade::process_interleaved_with`],
    /// exactly [`Cascade::process`] per entry on the plain path).
    #[inline(always)]
    fn measure_with<A: Arith>(
        &self,
        a: A,
        st: &mut Self::State,
        psi: &[f64],
        a1: &[f64],
        w: &[f64],
    ) -> (f64, f64) {
        self.filter_regressor(a, st, psi);
        let nr = psi.len();
        let sections = self.sec.first().map_or(0, Cascade::len);
        super::copy(&mut st.e, a1);
        if w.is_empty() {
            return (
                super::dot_with(a, &st.e, &st.e),
                super::dot_with(a, &st.r, &st.r),
            );
        }
        let na = st.v.len();
        for (v, row) in st.v.iter_mut().zip(w.chunks_exact(nr.max(1))) {
            *v = super::dot_with(a, row, psi);
        }
        for (s, d) in st.d.iter_mut().enumerate() {
            let mut y = 0.0;
            for j in 0..na {
                let k = s * na + j;
                let z = &mut st.zv[k * sections..(k + 1) * sections];
                self.sec[k].process_lanes(z, &st.v[j..j + 1], &mut st.sv);
                y += st.sv[0];
            }
            *d = a1[s] - y;
        }
        (
            super::dot_with(a, &st.e, &st.e),
            super::dot_with(a, &st.r, &st.r),
        )
    }

    #[inline(always)]
    fn disturbance<'s>(&self, st: &'s Self::State) -> Option<&'s [f64]> {
        Some(&st.d)
    }

    /// The filtered reference takes `psi(k)` as on a measured sample (the error, `d` and
    /// `S v` wait for good data).
    #[inline(always)]
    fn held<A: Arith>(&self, a: A, st: &mut Self::State, psi: &[f64]) {
        self.filter_regressor(a, st, psi);
    }

    /// `W[j, i] <- W[j, i] - mu sum_s e_s r[s, j, i]`.
    #[inline]
    fn update(&self, st: &mut Self::State, w: &mut [f64], mu: f64) -> f64 {
        self.update_with(Plain, st, w, mu)
    }

    /// [`Self::update`] with the arithmetic of a dispatched path: one multiply-add per weight
    /// and sensor, eight weights at a time (one AVX-512 register, two AVX2 ones).
    #[inline(always)]
    fn update_with<A: Arith>(&self, a: A, st: &mut Self::State, w: &mut [f64], mu: f64) -> f64 {
        let na = self.sec.len() / st.e.len().max(1);
        let nr = w.len() / na.max(1);
        if nr == 0 {
            return 0.0;
        }
        for (s, &e) in st.e.iter().enumerate() {
            let g = -(mu * e);
            let rows = st.r[s * na * nr..(s + 1) * na * nr].chunks_exact(nr);
            for (wrow, rrow) in w.chunks_exact_mut(nr).zip(rows) {
                let (w4, w_tail) = wrow.as_chunks_mut::<8>();
                let (r4, r_tail) = rrow.as_chunks::<8>();
                for (w, r) in w4.iter_mut().zip(r4) {
                    *w = a.mul_add_lanes([g; 8], *r, *w);
                }
                for (w, &r) in w_tail.iter_mut().zip(r_tail) {
                    *w = a.mul_add(g, r, *w);
                }
            }
        }
        norm2_with(a, w)
    }

    fn error<'s>(&self, st: &'s Self::State) -> &'s [f64] {
        &st.e
    }

    fn filtered_regressor<'s>(&self, st: &'s Self::State) -> &'s [f64] {
        &st.r
    }

    fn macs(&self, ctx: UpdateCtx) -> usize {
        let n = self.sec.len() * ctx.n_regressor;
        let sections = self.sec.first().map_or(0, Cascade::len);
        let filtered = self.sec.len() * self.filtered_channels(ctx.n_regressor);
        // the filtered reference, e, J and p, W psi and S (W psi), the update
        filtered * 5 * sections
            + ctx.dims.n_sens
            + n
            + ctx.n_weights()
            + self.sec.len() * 5 * sections
            + ctx.dims.n_sens * (1 + ctx.n_weights())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_noise;

    /// FeLMS's test sections, flat (two per element where used).
    fn sections(seed: u64, n: usize) -> Vec<f64> {
        super::super::felms::tests::sections(seed, n)
            .into_iter()
            .flatten()
            .collect()
    }

    /// Sizes `n_ref`, `n_sens`, `n_act` with a regressor of `nr` entries, no delay line.
    fn ctx(n_ref: usize, n_sens: usize, n_act: usize, nr: usize) -> UpdateCtx {
        UpdateCtx {
            dims: Dims {
                n_ref,
                n_sens,
                n_act,
            },
            n_regressor: nr,
            delay_line: None,
        }
    }

    /// DF2T of one section on `x`, state `z`.
    fn df2t(c: &[f64], z: &mut [f64; 2], x: f64) -> f64 {
        let y = c[0] * x + z[0];
        z[0] = c[1] * x - c[4] * y + z[1];
        z[1] = c[2] * x - c[5] * y;
        y
    }

    /// 2 sensors, 3 actuators, 4 regressor entries, two sections per element: over several
    /// samples, `r[s, j, i]` is `S[s, j]` run on `psi_i` of this very sample by a DF2T
    /// recursion written here (a reference one sample late fails), `e = a1`, `d = a1 - S (W
    /// psi)`, and one update is `W -= mu sum_s e_s r[s]` exactly.
    #[test]
    fn one_step_is_the_lms_formula_with_a_direct_filtered_reference() {
        let (ns, na, nr, nsec) = (2, 3, 4, 2);
        let ctx = ctx(nr, ns, na, nr);
        let sos = sections(3, ns * na * nsec);
        let spec = FxLmsSpec {
            n_sections: nsec,
            sec_sos: sos.clone(),
        };
        let alg = FxLms::build(&spec, ctx).unwrap();
        let mut st = alg.new_state(ctx);
        let mut w = test_noise(4, na * nr);
        // Direct states: per element, per regressor entry, per section.
        let mut zr = vec![[[0.0f64; 2]; 2]; ns * na * nr];
        let mut zv = vec![[[0.0f64; 2]; 2]; ns * na];
        let run = |k: usize, z: &mut [[f64; 2]; 2], x: f64| {
            let c = &sos[k * nsec * 6..][..nsec * 6];
            let y = df2t(&c[..6], &mut z[0], x);
            df2t(&c[6..], &mut z[1], y)
        };
        let mu = 0.07;
        for k in 0..8 {
            let psi = test_noise(100 + k, nr);
            let a1 = test_noise(200 + k, ns);
            let (j, p) = alg.measure(&mut st, &psi, &a1, &w);
            let mut r = vec![0.0; ns * na * nr];
            for e in 0..ns * na {
                for i in 0..nr {
                    r[e * nr + i] = run(e, &mut zr[e * nr + i], psi[i]);
                }
            }
            let got = alg.filtered_regressor(&st);
            for (i, (a, b)) in got.iter().zip(&r).enumerate() {
                assert!((a - b).abs() < 1e-12, "r[{i}] at {k}: {a} vs {b}");
            }
            assert_eq!(alg.error(&st), &a1[..]);
            let rr: f64 = r.iter().map(|x| x * x).sum();
            assert!((p - rr).abs() < 1e-12 * (1.0 + rr), "p at {k}");
            let ee: f64 = a1.iter().map(|x| x * x).sum();
            assert!((j - ee).abs() < 1e-12, "J at {k}");
            // d = a1 - S (W psi).
            let v: Vec<f64> = (0..na)
                .map(|a| (0..nr).map(|i| w[a * nr + i] * psi[i]).sum())
                .collect();
            for s in 0..ns {
                let y: f64 = (0..na)
                    .map(|a| run(s * na + a, &mut zv[s * na + a], v[a]))
                    .sum();
                assert!((st.d[s] - (a1[s] - y)).abs() < 1e-12, "d[{s}] at {k}");
            }
            // The step, directly.
            let mut want = w.clone();
            for a in 0..na {
                for i in 0..nr {
                    for s in 0..ns {
                        want[a * nr + i] -= mu * a1[s] * r[(s * na + a) * nr + i];
                    }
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
            assert_eq!(alg.step_size(0.3, 1e-3, rr), 0.3 / (1e-3 + rr));
        }
    }

    /// A delay line of 5 taps on 2 reference channels, 2 sensors and 3 actuators: the form
    /// that filters each channel's newest entry and shifts the rest gives, bit for bit, what
    /// filtering every entry gives (the same operations on the same numbers, one sample
    /// later), and both are `S[s, j] psi_i` by a direct recursion on every sample, held ones
    /// (no measurement, `a1` bad) included; the first does a fifth of the filtering.
    #[test]
    fn a_delay_line_filters_its_newest_entries_and_shifts_the_rest() {
        let (nref, ns, na, l, nsec) = (2, 2, 3, 5, 2);
        let nr = nref * l;
        let ctx = ctx(nref, ns, na, nr);
        let line = UpdateCtx {
            delay_line: Some(l),
            ..ctx
        };
        let sos = sections(7, ns * na * nsec);
        let spec = FxLmsSpec {
            n_sections: nsec,
            sec_sos: sos.clone(),
        };
        let (full, short) = (
            FxLms::build(&spec, ctx).unwrap(),
            FxLms::build(&spec, line).unwrap(),
        );
        let sec_macs = |c: UpdateCtx| full.sec.len() * 5 * nsec * c.n_regressor;
        assert_eq!(
            full.macs(ctx) - FxLms::build(&spec, line).unwrap().macs(line),
            sec_macs(ctx) - sec_macs(ctx) / l,
            "the filtering of the older entries is saved"
        );
        let (mut sf, mut ss) = (full.new_state(ctx), short.new_state(line));
        let (mut wf, mut ws) = (test_noise(8, na * nr), test_noise(8, na * nr));
        let mut zr = vec![[[0.0f64; 2]; 2]; ns * na * nr];
        let run = |k: usize, z: &mut [[f64; 2]; 2], x: f64| {
            let c = &sos[k * nsec * 6..][..nsec * 6];
            let y = df2t(&c[..6], &mut z[0], x);
            df2t(&c[6..], &mut z[1], y)
        };
        let a0: Vec<Vec<f64>> = (0..nref).map(|c| test_noise(30 + c as u64, 40)).collect();
        for k in 0..40 {
            // psi[c L + i] = a0_c(k - i), zero before the start.
            let psi: Vec<f64> = (0..nr)
                .map(|e| {
                    let (c, i) = (e / l, e % l);
                    if i <= k {
                        a0[c][k - i]
                    } else {
                        0.0
                    }
                })
                .collect();
            if k % 7 == 3 {
                full.held(Plain, &mut sf, &psi);
                short.held(Plain, &mut ss, &psi);
            } else {
                let a1 = test_noise(300 + k as u64, ns);
                assert_eq!(
                    full.measure(&mut sf, &psi, &a1, &wf),
                    short.measure(&mut ss, &psi, &a1, &ws),
                    "J and p at {k}"
                );
                assert_eq!(sf.d, ss.d, "d at {k}");
                assert_eq!(
                    full.update(&mut sf, &mut wf, 0.05),
                    short.update(&mut ss, &mut ws, 0.05)
                );
                assert_eq!(wf, ws, "W at {k}");
            }
            assert_eq!(sf.r, ss.r, "r at {k}");
            for e in 0..ns * na {
                for i in 0..nr {
                    let want = run(e, &mut zr[e * nr + i], psi[i]);
                    let got = ss.r[e * nr + i];
                    assert!(
                        (got - want).abs() < 1e-12,
                        "r[{e}, {i}] at {k}: {got} vs {want}"
                    );
                }
            }
        }
        assert!(ss.r.iter().all(|v| v.is_finite()) && ss.r.iter().any(|&v| v != 0.0));
    }
}
