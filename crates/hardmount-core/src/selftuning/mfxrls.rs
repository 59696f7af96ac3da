//! Delay-compensated (modified) filtered-reference RLS, MIMO (Bjarnason 1992 for the
//! error; the RLS update of Kuo and Morgan 1996, Sec. 3.5, on the filtered reference).
//!
//! FxLMS updates on `a1(k)`, which answers to weights of several samples ago through the
//! secondary path's delay: that delay bounds its step. Here the controller's own model
//! `S = P2cl Hout` (the same `sec_sos` as FxLMS) removes the feedforward's contribution
//! from the measurement, `d(k) = a1(k) - S (W psi)(k)` (the disturbance alone, an estimate
//! of a1 without feedforward), and adds back what the current weights would give,
//! `e'(k) = d(k) + sum_(j,i) W[j, i] r[:, j, i](k)`, `r = S psi`. With `W` constant
//! `e' = a1`, so the fixed point of `E[e' r] = 0` is the causal Wiener optimum of `a1`
//! within the basis (for `S` the true secondary path), and `e'` answers to a weight change
//! at once: the update can take the full RLS step. Its convergence depends neither on the
//! delay nor on the eigenvalue spread of `r`, only on the length `N` (about `2 N` samples).
//!
//! The update, per sensor `s` (a rank-one RLS step each, the forgetting once per sample):
//! `k = P r_s`, `alpha = lambda + r_s^T k`, `W <- W - mu_bar e'_s k / alpha`,
//! `P <- (P - k k^T / alpha) / lambda`; `P` stays symmetric by construction and its trace
//! is held at most `N p0` (what it starts from), so that directions the reference does not
//! excite cannot wind `P` up. Cost per sample: FxLMS's filters, `n_sens n_act` more
//! sections on `W psi`, and `n_sens (2 N^2 + 3 N)` for the update.

use alloc::{vec, vec::Vec};

use super::fxlms::{FxLms, FxLmsSpec, FxLmsState};
use super::spec::{Dims, SpecField, SpecKind};
use super::update::{Update, UpdateCtx};
use crate::container::{Container, FormatError, Writer};
use crate::simd::{Arith, Plain};
use crate::{Cascade, ConfigError};

/// The secondary-path model and the RLS constants.
#[derive(Debug, Clone, PartialEq)]
pub struct MfxRls {
    /// `S[s, j]`, the filtered reference and the model of the feedforward's contribution.
    pub(crate) sec: FxLms,
    forgetting: f64,
    p0: f64,
}

/// The coefficients of [`MfxRls`] as a file holds them.
#[derive(Debug, Clone, PartialEq)]
pub struct MfxRlsSpec {
    /// `sec_sos`: `S`, as FxLMS holds it.
    pub sec: FxLmsSpec,
    /// `lambda` in (0, 1]: the memory is about `1 / (1 - lambda)` samples.
    pub forgetting: f64,
    /// `P(0) = p0 I`, > 0, and the bound `trace P <= N p0`.
    pub p0: f64,
}

/// States and scratch of [`MfxRls`].
#[derive(Debug, Clone, PartialEq)]
pub struct MfxRlsState {
    /// FxLMS's filters: `r = S psi`, its error `a1`, and `d = a1 - S (W psi)`, the
    /// measurement without the feedforward's part.
    fx: FxLmsState,
    /// `e'` of the last update (`n_sens`).
    e: Vec<f64>,
    /// `P` (`N x N`, row-major) and `k = P r_s` (`N`).
    p: Vec<f64>,
    k: Vec<f64>,
    p0: f64,
}

const FX: &[SpecField] = <FxLms as Update>::FIELDS;

impl MfxRls {
    /// The secondary-path model, `S[s, j]` at `s n_act + j`.
    pub fn secondary_path(&self) -> &[Cascade] {
        self.sec.secondary_path()
    }
}

fn start_p(p: &mut [f64], n: usize, p0: f64) {
    p.fill(0.0);
    for i in 0..n {
        p[i * n + i] = p0;
    }
}

impl Update for MfxRls {
    type Spec = MfxRlsSpec;
    type State = MfxRlsState;
    const NAME: &'static str = "mfxrls";
    const FIELDS: &'static [SpecField] = &[
        FX[0],
        SpecField {
            name: "rls_forgetting",
            kind: SpecKind::Scalar,
            shape: "scalar",
            optional: None,
            doc:
                "the RLS forgetting factor lambda in (0, 1]; memory about 1 / (1 - lambda) samples",
        },
        SpecField {
            name: "rls_p0",
            kind: SpecKind::Scalar,
            shape: "scalar",
            optional: None,
            doc: "P(0) = rls_p0 I (> 0), and the bound trace(P) <= N rls_p0",
        },
    ];

    fn read(c: &Container<'_>, dims: Dims) -> Result<Self::Spec, FormatError> {
        Ok(MfxRlsSpec {
            sec: FxLms::read(c, dims)?,
            forgetting: c.f64_scalar("rls_forgetting")?,
            p0: c.f64_scalar("rls_p0")?,
        })
    }

    fn write(spec: &Self::Spec, f: &mut Writer, dims: Dims) {
        FxLms::write(&spec.sec, f, dims);
        f.f64("rls_forgetting", &[], &[spec.forgetting]);
        f.f64("rls_p0", &[], &[spec.p0]);
    }

    fn state_values(spec: &Self::Spec, ctx: UpdateCtx) -> u64 {
        let n = ctx.n_weights() as u64;
        FxLms::state_values(&spec.sec, ctx)
            .saturating_add(n.saturating_mul(n).saturating_add(n))
            .saturating_add(ctx.dims.n_sens as u64)
    }

    fn build(spec: &Self::Spec, ctx: UpdateCtx) -> Result<Self, ConfigError> {
        if !(spec.forgetting > 0.0 && spec.forgetting <= 1.0) {
            return Err(ConfigError::OutOfRange {
                what: "rls_forgetting",
                index: 0,
                got: spec.forgetting,
                need: "in (0, 1] (1 - 1 / memory in samples)",
            });
        }
        if !(spec.p0 > 0.0 && spec.p0.is_finite()) {
            return Err(ConfigError::OutOfRange {
                what: "rls_p0",
                index: 0,
                got: spec.p0,
                need: "finite and > 0 (about 1 / (N times the filtered reference's power))",
            });
        }
        Ok(Self {
            sec: FxLms::build(&spec.sec, ctx)?,
            forgetting: spec.forgetting,
            p0: spec.p0,
        })
    }

    fn new_state(&self, ctx: UpdateCtx) -> Self::State {
        let (ns, n) = (ctx.dims.n_sens, ctx.n_weights());
        let mut p = vec![0.0; n * n];
        start_p(&mut p, n, self.p0);
        MfxRlsState {
            fx: self.sec.new_state(ctx),
            e: vec![0.0; ns],
            p,
            k: vec![0.0; n],
            p0: self.p0,
        }
    }

    fn reset(s: &mut Self::State) {
        FxLms::reset(&mut s.fx);
        s.e.fill(0.0);
        let n = s.k.len();
        start_p(&mut s.p, n, s.p0);
        s.k.fill(0.0);
    }

    /// FxLMS's: `r = S psi`, `d = a1 - S (W psi)`; `J = a1^T a1`, `p = r^T r`.
    #[inline]
    fn measure(&self, st: &mut Self::State, psi: &[f64], a1: &[f64], w: &[f64]) -> (f64, f64) {
        self.sec.measure(&mut st.fx, psi, a1, w)
    }

    /// [`Self::measure`] with the arithmetic of a dispatched path (FxLMS's).
    #[inline(always)]
    fn measure_with<A: Arith>(
        &self,
        a: A,
        st: &mut Self::State,
        psi: &[f64],
        a1: &[f64],
        w: &[f64],
    ) -> (f64, f64) {
        self.sec.measure_with(a, &mut st.fx, psi, a1, w)
    }

    /// `J` over the reference's power `psi^T psi`, not over `p = r^T r` (which RLS's step
    /// does not use): a lightly damped `S` gives `r` the slowly fading envelope of its mode
    /// (seconds at 20 kHz for a 0.2 % mode), whose dips made `J / r^T r` rise a hundredfold
    /// over its running minimum on a loop tuning well, a false cost-test runaway.
    #[inline(always)]
    fn normalized_cost(&self, j: f64, mu_bar: f64, eps: f64, _p: f64, psi: &[f64]) -> f64 {
        j * (mu_bar / (eps + super::dot(psi, psi)))
    }

    /// FxLMS's: the filtered reference takes `psi(k)`.
    #[inline(always)]
    fn held<A: Arith>(&self, a: A, st: &mut Self::State, psi: &[f64]) {
        self.sec.held(a, &mut st.fx, psi);
    }

    #[inline(always)]
    fn disturbance<'s>(&self, st: &'s Self::State) -> Option<&'s [f64]> {
        Some(&st.fx.d)
    }

    /// Its error `d + r^T w` needs only the estimate d (made with the weights that gave the
    /// output) and its own weights: it learns while the guard holds the output.
    #[inline(always)]
    fn learns_while_held(&self) -> bool {
        true
    }

    /// RLS takes its own gain: `mu_bar` scales the RLS correction (1: the plain RLS step).
    #[inline(always)]
    fn step_size(&self, mu_bar: f64, _eps: f64, _p: f64) -> f64 {
        mu_bar
    }

    /// The sequential rank-one RLS steps of the module docs, one per sensor.
    #[inline]
    fn update(&self, st: &mut Self::State, w: &mut [f64], mu: f64) -> f64 {
        self.update_with(Plain, st, w, mu)
    }

    /// [`Self::update`] with the arithmetic of a dispatched path: `P r` four rows at a time
    /// (each row's dot product in the order of `dot`, four rows' chains side by side) and
    /// `P`'s rank-one step four entries at a time, both as whole-register multiply-adds. On
    /// the plain path the same operations as one row and one entry at a time.
    #[inline(always)]
    fn update_with<A: Arith>(&self, a: A, st: &mut Self::State, w: &mut [f64], mu: f64) -> f64 {
        let n = w.len();
        if n == 0 {
            return 0.0;
        }
        let MfxRlsState { fx, e, p, k, .. } = st;
        let (r_all, d) = (self.sec.filtered_regressor(fx), &fx.d);
        for (s, (&ds, es)) in d.iter().zip(e.iter_mut()).enumerate() {
            let r = &r_all[s * n..(s + 1) * n];
            let lambda = if s == 0 { self.forgetting } else { 1.0 };
            *es = ds + super::dot_with(a, r, w);
            mat_vec_rows(a, p, r, k);
            let alpha = lambda + super::dot_with(a, r, k);
            if !(alpha > 0.0 && alpha.is_finite()) {
                continue;
            }
            let g = mu * *es / alpha;
            for (wi, &ki) in w.iter_mut().zip(k.iter()) {
                *wi -= g * ki;
            }
            let (inv_a, inv_l) = (1.0 / alpha, 1.0 / lambda);
            let (k4, k_tail) = k.as_chunks::<8>();
            for (row, &ki) in p.chunks_exact_mut(n).zip(k.iter()) {
                let c = -(ki * inv_a);
                let (p4, p_tail) = row.as_chunks_mut::<8>();
                if lambda == 1.0 {
                    // (p - c k) * 1 is p - c k
                    for (p, k) in p4.iter_mut().zip(k4) {
                        *p = a.mul_add_lanes([c; 8], *k, *p);
                    }
                } else {
                    for (p, k) in p4.iter_mut().zip(k4) {
                        *p = a.mul_lanes(a.mul_add_lanes([c; 8], *k, *p), [inv_l; 8]);
                    }
                }
                for (pij, &kj) in p_tail.iter_mut().zip(k_tail) {
                    *pij = a.mul_add(c, kj, *pij) * inv_l;
                }
            }
        }
        let trace: f64 = (0..n).map(|i| p[i * n + i]).sum();
        let bound = n as f64 * self.p0;
        if trace > bound {
            let scale = bound / trace;
            p.iter_mut().for_each(|v| *v *= scale);
        }
        super::update::norm2_with(a, w)
    }

    /// `P` back to `p0 I`: after the weights diverged, `P` is no measure of them.
    fn on_rollback(&self, st: &mut Self::State) {
        let n = st.k.len();
        start_p(&mut st.p, n, st.p0);
    }

    /// `e'` of the last update: the error the step was taken on.
    fn error<'s>(&self, st: &'s Self::State) -> &'s [f64] {
        &st.e
    }

    fn filtered_regressor<'s>(&self, st: &'s Self::State) -> &'s [f64] {
        self.sec.filtered_regressor(&st.fx)
    }

    fn macs(&self, ctx: UpdateCtx) -> usize {
        let (ns, n) = (ctx.dims.n_sens, ctx.n_weights());
        // FxLMS's filters, e and d, without its update; the RLS steps and the trace.
        self.sec.macs(ctx) - ns * (1 + n) + ns * (2 * n * n + 3 * n) + n
    }
}

/// `k = P r` (`P` row-major, `k.len()` rows of `r.len()`): each row's dot product in the
/// order of [`crate::simd::dot4`] (four partial sums over chunks of four, then the tail), four rows at
/// a time so that their chains of multiply-adds overlap (one row's chain alone waits on the
/// multiply-add's latency at every chunk).
#[inline(always)]
fn mat_vec_rows<A: Arith>(a: A, p: &[f64], r: &[f64], k: &mut [f64]) {
    let n = r.len();
    let (r4, r_tail) = r.as_chunks::<4>();
    let len = r4.len();
    let mut rows = p.chunks_exact(n);
    let mut ks = k.chunks_exact_mut(4);
    for k4 in &mut ks {
        let m: [&[f64]; 4] = core::array::from_fn(|_| rows.next().unwrap_or(&[]));
        // Each row's chunks, cut to the regressor's: no bounds check in the loop below.
        let m4: [&[[f64; 4]]; 4] = core::array::from_fn(|i| &m[i].as_chunks::<4>().0[..len]);
        let mut acc = [[0.0; 4]; 4];
        for (j, rj) in r4.iter().enumerate() {
            for (acc, row) in acc.iter_mut().zip(&m4) {
                *acc = a.mul_add_lanes(row[j], *rj, *acc);
            }
        }
        for ((k, acc), row) in k4.iter_mut().zip(&acc).zip(&m) {
            let mut tail = 0.0;
            for (x, y) in row[4 * len..].iter().zip(r_tail) {
                tail = a.mul_add(*x, *y, tail);
            }
            *k = (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail;
        }
    }
    for (k, row) in ks.into_remainder().iter_mut().zip(rows) {
        *k = crate::simd::dot4(a, row, r);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_noise;

    /// A 2-sensor, 2-actuator, 3-entry regressor update with S = 0.5 z^-1 + ... random
    /// stable sections: after `measure`, one `update` equals the RLS step computed here
    /// directly (P r by plain loops, Sherman-Morrison on P, the errors d + r^T w one sensor
    /// after the other), and `d` is `a1` less the elements' direct response to `W psi`.
    #[test]
    fn one_step_is_the_rls_formula() {
        let dims = Dims {
            n_ref: 3,
            n_sens: 2,
            n_act: 2,
        };
        let ctx = UpdateCtx {
            dims,
            n_regressor: 3,
            delay_line: None,
        };
        let sec: Vec<f64> = (0..4)
            .flat_map(|k| {
                let c = 0.3 + 0.1 * k as f64;
                [0.0, c, 0.2, 1.0, -0.5, 0.1]
            })
            .collect();
        let spec = MfxRlsSpec {
            sec: FxLmsSpec {
                n_sections: 1,
                sec_sos: sec.clone(),
            },
            forgetting: 0.9,
            p0: 2.0,
        };
        let alg = MfxRls::build(&spec, ctx).unwrap();
        let mut st = alg.new_state(ctx);
        let n = ctx.n_weights();
        let mut w = test_noise(1, n);
        // Direct filters of S[s, j] on v_j, for d.
        let mut zd = [[0.0f64; 2]; 4];
        for k in 0..5 {
            let psi = test_noise(10 + k, 3);
            let a1 = test_noise(20 + k, 2);
            alg.measure(&mut st, &psi, &a1, &w);
            let v: Vec<f64> = (0..2)
                .map(|j| (0..3).map(|i| w[j * 3 + i] * psi[i]).sum())
                .collect();
            for s in 0..2 {
                let mut y = 0.0;
                for j in 0..2 {
                    // DF2T of [b0, b1, b2, 1, a1, a2].
                    let c = &sec[(s * 2 + j) * 6..][..6];
                    let z = &mut zd[s * 2 + j];
                    let out = c[0] * v[j] + z[0];
                    z[0] = c[1] * v[j] - c[4] * out + z[1];
                    z[1] = c[2] * v[j] - c[5] * out;
                    y += out;
                }
                assert!((st.fx.d[s] - (a1[s] - y)).abs() < 1e-12, "d[{s}] at {k}");
            }
            // The step, directly.
            let r = alg.filtered_regressor(&st).to_vec();
            let (mut p, mut w_want) = (st.p.clone(), w.clone());
            for s in 0..2 {
                let rs = &r[s * n..(s + 1) * n];
                let lambda = if s == 0 { 0.9 } else { 1.0 };
                let e: f64 = st.fx.d[s] + (0..n).map(|i| rs[i] * w_want[i]).sum::<f64>();
                let pr: Vec<f64> = (0..n)
                    .map(|i| (0..n).map(|j| p[i * n + j] * rs[j]).sum())
                    .collect();
                let alpha = lambda + (0..n).map(|i| rs[i] * pr[i]).sum::<f64>();
                for i in 0..n {
                    w_want[i] -= e * pr[i] / alpha;
                }
                for i in 0..n {
                    for j in 0..n {
                        p[i * n + j] = (p[i * n + j] - pr[i] * pr[j] / alpha) / lambda;
                    }
                }
            }
            let trace: f64 = (0..n).map(|i| p[i * n + i]).sum();
            if trace > n as f64 * 2.0 {
                p.iter_mut().for_each(|x| *x *= n as f64 * 2.0 / trace);
            }
            alg.update(&mut st, &mut w, 1.0);
            for i in 0..n {
                assert!(
                    (w[i] - w_want[i]).abs() < 1e-12 * (1.0 + w_want[i].abs()),
                    "w[{i}] at {k}"
                );
            }
            for (a, b) in st.p.iter().zip(&p) {
                assert!((a - b).abs() < 1e-12 * (1.0 + b.abs()), "P at {k}");
            }
        }
        MfxRls::reset(&mut st);
        assert_eq!(st, alg.new_state(ctx));
    }
}
