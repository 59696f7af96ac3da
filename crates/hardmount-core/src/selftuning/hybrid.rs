//! Hybrid filtered-error / filtered-reference LMS (Fx-Fe-LMS) for a non-minimum-phase
//! secondary path (Remark 1): the closed-loop secondary path is factored as
//! `P2cl = Po Pi`, `Po` outer (minimum phase, stably invertible) and `Pi` inner (all-pass,
//! carrying the non-minimum-phase zeros and the delay). The outer part is inverted in the
//! error filter, `e = N H^-1 Po^-1 a1` (FeLMS's banks and mixing system, eq. (31) with
//! `Po` for `P2cl`), and the inner part filters the regressor, `r[s, j, :] = Pi[s, j] N psi`
//! (FxLMS's secondary-path filter). Then `e = d + sum_(j,i) W[j, i] r[:, j, i]` exactly,
//! and the update `W[j, i] -= mu sum_s e_s r[s, j, i]` is the true gradient of `e^T e`,
//! which for an inner `Pi` is FeLMS's cost `|N H^-1 P2cl^-1 a1|^2` as if `P2cl^-1` existed.
//! `Po` on the left is what makes this hold for MIMO: `Po^-1 P2cl = Pi` needs no commuting.
//! The pieces are those of [`FeLms`] and [`FxLms`], run through their public methods.

use super::felms::{FeLms, FeLmsSpec, FeLmsState};
use super::fxlms::{FxLms, FxLmsSpec, FxLmsState};
use super::spec::{Dims, SpecField, SpecKind};
use super::update::{Update, UpdateCtx};
use crate::container::{Container, FormatError, Writer};
use crate::simd::{Arith, Plain};
use crate::{Cascade, ConfigError};

/// The outer inverse in the error and the inner factor on the regressor.
#[derive(Debug, Clone, PartialEq)]
pub struct Hybrid {
    /// `N(q)` on the regressor and the error filter `N H^-1 Po^-1` (banks and mixing).
    pub(crate) outer: FeLms,
    /// The inner factor `Pi`, one cascade per element, on `N psi`.
    pub(crate) inner: FxLms,
}

/// The coefficients of [`Hybrid`] as a file holds them: FeLMS's entries for the outer
/// inverse, `sec_sos` for the inner factor.
#[derive(Debug, Clone, PartialEq)]
pub struct HybridSpec {
    /// `n_sos`, `deriv_sos.*` (`N H^-1`) and `mix_*` (`Po^-1`).
    pub outer: FeLmsSpec,
    /// `sec_sos`: `Pi`, `(n_sens, n_act, n_sections, 6)`.
    pub inner: FxLmsSpec,
}

/// States and scratch of [`Hybrid`].
#[derive(Debug, Clone, PartialEq)]
pub struct HybridState {
    outer: FeLmsState,
    inner: FxLmsState,
}

impl Hybrid {
    /// `N(q)` and the error filter `N H^-1 Po^-1`.
    pub fn outer(&self) -> &FeLms {
        &self.outer
    }

    /// The inner factor, `Pi[s, j]` at `s n_act + j`.
    pub fn inner(&self) -> &FxLms {
        &self.inner
    }
}

const FE: &[SpecField] = <FeLms as Update>::FIELDS;

/// FeLMS's field `name`, looked up when the crate is built: a field the hybrid shares is
/// named, not indexed, so FeLMS's table may gain or reorder entries (a name it loses fails
/// the build).
const fn fe(name: &str) -> SpecField {
    let mut i = 0;
    while i < FE.len() {
        if same(FE[i].name.as_bytes(), name.as_bytes()) {
            return FE[i];
        }
        i += 1;
    }
    panic!("the hybrid shares a field FeLMS does not have")
}

const fn same(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}

impl Update for Hybrid {
    type Spec = HybridSpec;
    type State = HybridState;
    const NAME: &'static str = "hybrid";
    const FIELDS: &'static [SpecField] = &[
        fe("n_sos"),
        SpecField {
            name: "deriv_sos",
            kind: SpecKind::ArrayList,
            shape: "K x (n_sections, 6)",
            optional: None,
            doc: "the error filter's K <= 8 banks (N H^-1 for the hybrid: K = 1), each applied to every a1 channel",
        },
        SpecField {
            name: "mix_a",
            kind: SpecKind::Array,
            shape: "(n_mix, n_mix)",
            optional: None,
            doc: "mixing system A of Po^-1, the inverse of the outer factor of P2cl = Po Pi, block diagonal in 1x1 and 2x2 blocks",
        },
        fe("mix_b"),
        fe("mix_c"),
        fe("mix_d"),
        SpecField {
            name: "sec_sos",
            kind: SpecKind::Array,
            shape: "(n_sens, n_act, n_sections, 6)",
            optional: None,
            doc: "the inner (all-pass) factor Pi of P2cl = Po Pi, one cascade per element, applied to N psi",
        },
    ];

    fn read(c: &Container<'_>, dims: Dims) -> Result<Self::Spec, FormatError> {
        Ok(HybridSpec {
            outer: FeLms::read(c, dims)?,
            inner: FxLms::read(c, dims)?,
        })
    }

    fn write(spec: &Self::Spec, f: &mut Writer, dims: Dims) {
        FeLms::write(&spec.outer, f, dims);
        FxLms::write(&spec.inner, f, dims);
    }

    fn state_values(spec: &Self::Spec, ctx: UpdateCtx) -> u64 {
        FeLms::state_values(&spec.outer, ctx).saturating_add(FxLms::state_values(&spec.inner, ctx))
    }

    fn build(spec: &Self::Spec, ctx: UpdateCtx) -> Result<Self, ConfigError> {
        // The filtered error (n_act entries) is the inner factor's output (n_sens).
        if ctx.dims.n_act != ctx.dims.n_sens {
            return Err(ConfigError::Size {
                what: "n_act (the hybrid update needs as many actuators as sensors)",
                expected: ctx.dims.n_sens,
                got: ctx.dims.n_act,
            });
        }
        Ok(Self {
            outer: FeLms::build(&spec.outer, ctx)?,
            // Its input `N psi` is a delay line when `psi` is one: `N` runs on every sample
            // `psi` moves on (`held` included), from zero.
            inner: FxLms::build(&spec.inner, ctx)?,
        })
    }

    fn new_state(&self, ctx: UpdateCtx) -> Self::State {
        HybridState {
            outer: self.outer.new_state(ctx),
            inner: self.inner.new_state(ctx),
        }
    }

    fn reset(s: &mut Self::State) {
        FeLms::reset(&mut s.outer);
        FxLms::reset(&mut s.inner);
    }

    /// `phi = N psi`, `e = mixing(bank a1)` (`N H^-1 Po^-1 a1`), `r[s, j, :] = Pi[s, j] phi`;
    /// `J = e^T e`, `p = r^T r`.
    #[inline]
    fn measure(&self, s: &mut Self::State, psi: &[f64], a1: &[f64], w: &[f64]) -> (f64, f64) {
        self.measure_with(Plain, s, psi, a1, w)
    }

    /// [`Self::measure`] with the arithmetic of a dispatched path (FeLMS's and FxLMS's own).
    #[inline(always)]
    fn measure_with<A: Arith>(
        &self,
        a: A,
        s: &mut Self::State,
        psi: &[f64],
        a1: &[f64],
        w: &[f64],
    ) -> (f64, f64) {
        let (j, _) = self.outer.measure_with(a, &mut s.outer, psi, a1, w);
        let (phi, e) = (
            self.outer.filtered_regressor(&s.outer),
            self.outer.error(&s.outer),
        );
        let (_, p) = self.inner.measure_with(a, &mut s.inner, phi, e, &[]);
        (j, p)
    }

    /// `phi = N psi(k)` and `r = Pi phi` as on a measured sample.
    #[inline(always)]
    fn held<A: Arith>(&self, a: A, s: &mut Self::State, psi: &[f64]) {
        self.outer.held(a, &mut s.outer, psi);
        self.inner
            .held(a, &mut s.inner, self.outer.filtered_regressor(&s.outer));
    }

    /// `W[j, i] <- W[j, i] - mu sum_s e_s r[s, j, i]`.
    #[inline]
    fn update(&self, s: &mut Self::State, w: &mut [f64], mu: f64) -> f64 {
        self.update_with(Plain, s, w, mu)
    }

    /// [`Self::update`] with the arithmetic of a dispatched path (FxLMS's).
    #[inline(always)]
    fn update_with<A: Arith>(&self, a: A, s: &mut Self::State, w: &mut [f64], mu: f64) -> f64 {
        self.inner.update_with(a, &mut s.inner, w, mu)
    }

    fn error<'s>(&self, s: &'s Self::State) -> &'s [f64] {
        self.outer.error(&s.outer)
    }

    fn filtered_regressor<'s>(&self, s: &'s Self::State) -> &'s [f64] {
        self.inner.filtered_regressor(&s.inner)
    }

    /// FeLMS's filters (without its update) and FxLMS's on the `n_regressor` entries of
    /// `N psi` (with its update).
    fn macs(&self, ctx: UpdateCtx) -> usize {
        let (nr, ns, na) = (ctx.n_regressor, ctx.dims.n_sens, ctx.dims.n_act);
        let banks: usize = self.outer.banks().iter().map(Cascade::len).sum();
        self.outer.filtered_entries(nr) * 5 * self.outer.n_filter().len()
            + ns * 5 * banks
            + self.outer.mixing().macs_per_sample()
            + na
            + nr
            + self.inner.macs(ctx)
    }
}

#[cfg(test)]
mod tests {
    use super::super::felms::tests::{cascade, mixing, sections, state_space};
    use super::*;
    use crate::test_noise;

    /// 2 sensors, 2 actuators, 3 regressor entries: over several samples the hybrid's
    /// error is `mixing(bank a1)` and its filtered regressor `Pi[s, j] (N psi)` of this
    /// sample, both by recursions written here, and one update is
    /// `W[j, i] -= mu sum_s e_s r[s, j, i]` exactly.
    #[test]
    fn one_step_is_the_gradient_of_the_filtered_error() {
        let (ns, na, nr, nsec) = (2, 2, 3, 2);
        let ctx = UpdateCtx {
            dims: Dims {
                n_ref: nr,
                n_sens: ns,
                n_act: na,
            },
            n_regressor: nr,
            delay_line: None,
        };
        let pi = sections(5, ns * na * nsec);
        let spec = HybridSpec {
            outer: FeLmsSpec {
                n_sos: sections(1, 1),
                deriv_sos: vec![sections(2, 2)],
                deriv_taps: None,
                mixing: mixing(3, ns, na),
            },
            inner: FxLmsSpec {
                n_sections: nsec,
                sec_sos: pi.iter().flatten().copied().collect(),
            },
        };
        let alg = Hybrid::build(&spec, ctx).unwrap();
        let mut st = alg.new_state(ctx);
        let mut w = test_noise(6, na * nr);
        let mut zn = vec![vec![[0.0f64; 2]; 1]; nr];
        let mut zb = vec![vec![[0.0f64; 2]; 2]; ns];
        let mut zr = vec![vec![[0.0f64; 2]; nsec]; ns * na * nr];
        let mut x = vec![0.0; 3];
        let mu = 0.04;
        for k in 0..8 {
            let psi = test_noise(100 + k, nr);
            let a1 = test_noise(200 + k, ns);
            let (j, p) = alg.measure(&mut st, &psi, &a1, &w);
            let phi: Vec<f64> = (0..nr)
                .map(|i| cascade(&spec.outer.n_sos, &mut zn[i], psi[i]))
                .collect();
            let v: Vec<f64> = (0..ns)
                .map(|s| cascade(&spec.outer.deriv_sos[0], &mut zb[s], a1[s]))
                .collect();
            let e = state_space(&spec.outer.mixing, &mut x, &v);
            let mut r = vec![0.0; ns * na * nr];
            for el in 0..ns * na {
                for i in 0..nr {
                    let sos = &pi[el * nsec..(el + 1) * nsec];
                    r[el * nr + i] = cascade(sos, &mut zr[el * nr + i], phi[i]);
                }
            }
            for (i, (a, b)) in alg.error(&st).iter().zip(&e).enumerate() {
                assert!(
                    (a - b).abs() < 1e-12 * (1.0 + b.abs()),
                    "e[{i}] at {k}: {a} vs {b}"
                );
            }
            for (i, (a, b)) in alg.filtered_regressor(&st).iter().zip(&r).enumerate() {
                assert!((a - b).abs() < 1e-12, "r[{i}] at {k}: {a} vs {b}");
            }
            let rr: f64 = r.iter().map(|x| x * x).sum();
            let ee: f64 = e.iter().map(|x| x * x).sum();
            assert!((p - rr).abs() < 1e-12 * (1.0 + rr), "p at {k}");
            assert!((j - ee).abs() < 1e-12 * (1.0 + ee), "J at {k}");
            let mut want = w.clone();
            for a in 0..na {
                for i in 0..nr {
                    for s in 0..ns {
                        want[a * nr + i] -= mu * e[s] * r[(s * na + a) * nr + i];
                    }
                }
            }
            alg.update(&mut st, &mut w, mu);
            for i in 0..na * nr {
                assert!(
                    (w[i] - want[i]).abs() < 1e-12 * (1.0 + want[i].abs()),
                    "w[{i}] at {k}"
                );
            }
        }
    }
}
