//! The dispatched kernel paths (`crate::simd`) against the scalar one: every kernel, a whole
//! controller run and a whole closed loop agree to 1e-12 relative (FMA rounds once where the
//! scalar path rounds twice, so never bitwise across paths), and each path is bitwise
//! deterministic.

use super::*;
use crate::simd::{detected, run_on, Arith, Kernel, KernelPath};

/// `max |a - b| <= tol * max |b|`: relative to the signal's scale, since single entries
/// near a zero crossing have no relative accuracy of their own.
fn assert_rel(a: &[f64], b: &[f64], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}");
    let scale = b.iter().fold(0.0f64, |s, v| s.max(v.abs()));
    let err = a
        .iter()
        .zip(b)
        .fold(0.0f64, |s, (x, y)| s.max((x - y).abs()));
    assert!(
        err <= tol * scale,
        "{what}: max difference {err:e} at scale {scale:e} (relative {:e})",
        err / scale
    );
    assert!(scale > 0.0, "{what}: all zero, nothing compared");
}

/// Both paths of one kernel: the best this CPU has and the scalar one.
fn both<K: Kernel + Clone>(k: K) -> (K::Output, K::Output) {
    (run_on(detected(), k.clone()), run_on(KernelPath::Scalar, k))
}

#[derive(Clone)]
struct Bank<'a> {
    c: &'a Cascade,
    n_ch: usize,
    x: &'a [f64],
}

impl Kernel for Bank<'_> {
    type Output = (Vec<f64>, Vec<f64>, Vec<crate::SectionLanes>);
    fn run<A: Arith>(self, a: A) -> Self::Output {
        let (mut z, mut zi, mut zu) = (
            self.c.new_interleaved_state(self.n_ch),
            self.c.new_interleaved_state(self.n_ch),
            self.c.new_interleaved_state(self.n_ch),
        );
        let mut y = vec![0.0; self.x.len()];
        let mut free = vec![0.0; self.x.len()];
        for ((x, y), f) in self
            .x
            .chunks_exact(self.n_ch)
            .zip(y.chunks_exact_mut(self.n_ch))
            .zip(free.chunks_exact_mut(self.n_ch))
        {
            self.c.free_output_interleaved_with(a, &z, f);
            self.c.process_interleaved_with(a, &mut z, x, y);
            let mut xy = x.to_vec();
            self.c
                .process_interleaved_in_place_with(a, &mut zi, &mut xy);
            assert_eq!(&xy[..], &y[..], "in place is the same");
            self.c.update_interleaved_with(a, &mut zu, x);
        }
        assert_eq!(z, zi);
        assert_eq!(z, zu);
        (y, free, z)
    }
}

#[test]
fn interleaved_bank_is_per_channel_process_and_paths_agree() {
    let c = Cascade::from_sos(&stable_sos(60, 5)).unwrap();
    for n_ch in [1, 4, 6, 12, 18] {
        let n = 400;
        let x = test_noise(61, n * n_ch);
        let k = Bank { c: &c, n_ch, x: &x };
        let ((y, free, _), (ys, frees, zs)) = both(k.clone());
        // The scalar path is Cascade::process channel by channel, bitwise.
        let mut single: Vec<_> = (0..n_ch).map(|_| c.new_state(1)).collect();
        for (k, x) in x.chunks_exact(n_ch).enumerate() {
            for ch in 0..n_ch {
                let f = c.free_output(&single[ch]);
                assert!((frees[k * n_ch + ch] - f).abs() <= 1e-15 * (1.0 + f.abs()));
                assert_eq!(ys[k * n_ch + ch], c.process(&mut single[ch], x[ch]));
            }
        }
        // Idle lanes stay zero.
        let ns = c.len();
        let lanes = crate::biquad::LANES;
        assert_eq!(zs.len(), n_ch.div_ceil(lanes) * ns);
        for (g, z) in zs.chunks_exact(ns).enumerate() {
            for lane in 0..lanes {
                if lanes * g + lane >= n_ch {
                    assert!(z.iter().all(|s| s.0[0][lane] == 0.0 && s.0[1][lane] == 0.0));
                }
            }
        }
        assert_rel(&y, &ys, 1e-12, "bank output");
        assert_rel(&free, &frees, 1e-12, "bank free output");
        // Bitwise within a path.
        assert_eq!(run_on(detected(), k).0, y);
    }
}

#[derive(Clone)]
struct Modal<'a> {
    bd: &'a BlockDiagonal,
    u: &'a [f64],
}

impl Kernel for Modal<'_> {
    type Output = (Vec<f64>, Vec<f64>);
    fn run<A: Arith>(self, a: A) -> Self::Output {
        let (p, q) = (self.bd.n_inputs(), self.bd.n_outputs());
        let mut s = self.bd.new_state();
        let mut y = vec![0.0; self.u.len() / p * q];
        let mut free = vec![0.0; q];
        for (u, y) in self.u.chunks_exact(p).zip(y.chunks_exact_mut(q)) {
            self.bd.free_output_with(a, &s, &u[..1], &mut free);
            self.bd.process_with(a, &mut s, u, y);
        }
        (y, s.x().to_vec())
    }
}

#[test]
fn block_diagonal_paths_agree() {
    // Odd sizes: panel padding and the odd column of `accumulate`.
    for (n, p, q) in [(6, 5, 2), (9, 7, 5), (18, 18, 6)] {
        let m = [
            modal_a(70 + n as u64, n),
            test_noise(71, n * p),
            test_noise(72, q * n),
            test_noise(73, q * p),
        ];
        let bd = BlockDiagonal::new(n, p, q, &m[0], &m[1], &m[2], &m[3]).unwrap();
        let u = test_noise(74, 1000 * p);
        let k = Modal { bd: &bd, u: &u };
        let ((y, x), (ys, xs)) = both(k.clone());
        assert_rel(&y, &ys, 1e-12, "output");
        assert_rel(&x, &xs, 1e-12, "state");
        // The scalar path is the plain `process`.
        let mut s = bd.new_state();
        let mut yp = vec![0.0; ys.len()];
        for (u, y) in u.chunks_exact(p).zip(yp.chunks_exact_mut(q)) {
            bd.process(&mut s, u, y);
        }
        assert_eq!(yp, ys);
        assert_eq!(run_on(detected(), k).0, y);
    }
}

#[derive(Clone)]
struct Dense<'a> {
    m: &'a [f64],
    x: &'a [f64],
    e: &'a [f64],
}

impl Kernel for Dense<'_> {
    type Output = (Vec<f64>, f64, Vec<f64>, f64);
    fn run<A: Arith>(self, a: A) -> Self::Output {
        let mut y = vec![0.0; self.m.len() / self.x.len()];
        mat_vec_with(a, self.m, self.x, &mut y);
        let d = dot_with(a, self.x, self.x);
        let mut w = self.m.to_vec();
        crate::selftuning::felms::rank_one_update_with(a, &mut w, self.e, self.x, 0.37);
        (y, d, w, crate::selftuning::update::norm2_with(a, self.m))
    }
}

#[test]
fn dense_products_agree() {
    // 203 columns: pairs of AVX-512 registers, one more register and a tail of three.
    for (rows, cols) in [(6, 12), (5, 7), (1, 3), (3, 203)] {
        let (m, x, e) = (
            test_noise(80, rows * cols),
            test_noise(81, cols),
            test_noise(82, rows),
        );
        let ((y, d, w, n2), (ys, ds, ws, n2s)) = both(Dense {
            m: &m,
            x: &x,
            e: &e,
        });
        assert_rel(&y, &ys, 1e-12, "W psi");
        assert_rel(&[d, n2], &[ds, n2s], 1e-12, "dot");
        assert_rel(&w, &ws, 1e-12, "update");
        // Against a plain loop.
        for r in 0..rows {
            let v: f64 = (0..cols).map(|c| m[r * cols + c] * x[c]).sum();
            assert!((ys[r] - v).abs() <= 1e-14 * cols as f64);
            for c in 0..cols {
                let want = m[r * cols + c] - 0.37 * e[r] * x[c];
                assert!((ws[r * cols + c] - want).abs() <= 1e-15);
            }
        }
    }
}

#[derive(Clone)]
struct Steps<'a> {
    c: &'a SelfTuningConfig,
    a0: &'a [f64],
    a1: &'a [f64],
}

impl Kernel for Steps<'_> {
    type Output = (Vec<f64>, Vec<f64>, Vec<f64>);
    fn run<A: Arith>(self, a: A) -> Self::Output {
        let (nr, ns, na) = (self.c.n_ref(), self.c.n_sens(), self.c.n_act());
        let mut st = self.c.new_state();
        let (mut u, mut j) = (vec![0.0; na * self.a0.len() / nr], Vec::new());
        for ((a0, a1), u) in self
            .a0
            .chunks_exact(nr)
            .zip(self.a1.chunks_exact(ns))
            .zip(u.chunks_exact_mut(na))
        {
            j.push(self.c.step_with(a, &mut st, a0, a1, u));
        }
        (u, j, st.weights().to_vec())
    }
}

#[test]
fn controller_step_paths_agree() {
    let ctrl = mimo().build().unwrap();
    let n = 3000;
    let (a0, a1) = (test_noise(90, 3 * n), test_noise(91, 2 * n));
    let k = Steps {
        c: &ctrl,
        a0: &a0,
        a1: &a1,
    };
    let ((u, j, w), (us, js, ws)) = both(k.clone());
    assert_rel(&u, &us, 1e-12, "u");
    assert_rel(&j, &js, 1e-12, "J");
    assert_rel(&w, &ws, 1e-12, "W");
    assert!(ws.iter().any(|&v| v != 0.0), "the weights moved");
    assert_eq!(run_on(detected(), k).1, j, "bitwise within a path");
    // The public step runs the active path: with nothing forced, the detected one.
    let mut st = ctrl.new_state();
    let mut uk = [0.0; 2];
    for k in 0..50 {
        let jk = ctrl.step(
            &mut st,
            &a0[3 * k..3 * k + 3],
            &a1[2 * k..2 * k + 2],
            &mut uk,
        );
        assert_eq!(jk, j[k]);
    }
}

/// mfxrls's RLS step (`P r` four rows at a time, `P`'s rank-one step four entries at a
/// time) on the dispatched path agrees with the plain one to rounding, with a regressor of
/// 2 x 7 = 14 weights (rows and entries beyond the multiples of four included), and is
/// bitwise the same on one path run twice. "To rounding" for a recursion that amplifies it:
/// the RLS gain divides by `lambda + r^T P r`, so one rounding unit moves this run by far
/// more than one unit; the tolerance is what one unit in `a0` does to the plain run itself,
/// measured here, times 100, and that must stay small (1e-6 of the signal's size).
#[test]
fn rls_step_paths_agree() {
    let mut spec = mimo_rls(7, 0.995);
    spec.dims.n_ref = 1;
    let ctrl = SelfTuningConfig::new(&spec).unwrap();
    assert_eq!(ctrl.n_weights(), 14);
    let n = 3000;
    let (a0, a1) = (test_noise(92, n), test_noise(93, 2 * n));
    let nudged: Vec<f64> = a0.iter().map(|v| v.next_up()).collect();
    let k = Steps {
        c: &ctrl,
        a0: &a0,
        a1: &a1,
    };
    let ((u, j, w), (us, js, ws)) = both(k.clone());
    let (un, jn, wn) = run_on(
        KernelPath::Scalar,
        Steps {
            a0: &nudged,
            ..k.clone()
        },
    );
    for (what, got, plain, moved) in [
        ("u", &u, &us, &un),
        ("J", &j, &js, &jn),
        ("W", &w, &ws, &wn),
    ] {
        let scale = plain.iter().fold(0.0f64, |s, v| s.max(v.abs()));
        let ulp_effect = plain
            .iter()
            .zip(moved)
            .fold(0.0f64, |s, (x, y)| s.max((x - y).abs()));
        assert!(
            ulp_effect <= 1e-6 * scale,
            "{what}: {ulp_effect:e} at {scale:e}"
        );
        assert_rel(got, plain, (100.0 * ulp_effect / scale).max(1e-12), what);
    }
    assert!(ws.iter().any(|&v| v.abs() > 1e-3), "the weights moved");
    assert_eq!(run_on(detected(), k).1, j, "bitwise within a path");
}

/// A controller on a tapped-delay basis whose update filters only each reference channel's
/// newest entry ([`SelfTuningConfig::new`]) against the same controller filtering every
/// entry ([`SelfTuningConfig::new_per_entry`]): FxLMS, mfxrls, FeLMS (`N psi`) and the
/// hybrid (`N psi`, then `Pi N psi`), 3 channels of 7 taps (groups of lanes part filled),
/// with bad `a1` samples (held, the filters run on) and a bad `a0` sample (nothing runs)
/// among them. On each path the two do the same operations on the same numbers (every
/// group of an interleaved bank, a part-filled one too, runs the same vector code, so which
/// lane a channel is in does not matter), so they agree bit for bit; the short form
/// filters a seventh.
#[test]
fn delay_line_form_is_the_per_entry_form_on_every_path() {
    let fx = ControllerSpec {
        update: update::UpdateSpec::FxLms(mimo_sec()),
        mu_bar: 0.2,
        ..mimo_rls(7, 0.995)
    };
    let fe = ControllerSpec {
        mu_bar: 0.02,
        ..mimo_rls(7, 0.995)
    };
    let fe = ControllerSpec {
        update: mimo().spec().update,
        ..fe
    };
    let update::UpdateSpec::FeLms(outer) = fe.update.clone() else {
        unreachable!("mimo is FeLMS")
    };
    let hybrid = ControllerSpec {
        update: update::UpdateSpec::Hybrid(hybrid::HybridSpec {
            outer,
            inner: mimo_sec(),
        }),
        ..fe.clone()
    };
    let n = 1500;
    let mut a0 = test_noise(94, 3 * n);
    let mut a1 = test_noise(95, 2 * n);
    for k in [40, 41, 300, 777] {
        a1[2 * k] = f64::NAN;
    }
    a0[3 * 500 + 1] = f64::INFINITY;
    for (name, spec) in [
        ("fxlms", fx),
        ("mfxrls", mimo_rls(7, 0.995)),
        ("felms", fe),
        ("hybrid", hybrid),
    ] {
        let (short, full) = (
            SelfTuningConfig::new(&spec).unwrap(),
            SelfTuningConfig::new_per_entry(&spec).unwrap(),
        );
        assert!(short.macs_per_sample() < full.macs_per_sample());
        let run = |c, path| {
            run_on(
                path,
                Steps {
                    c,
                    a0: &a0,
                    a1: &a1,
                },
            )
        };
        // AVX2 as well where the CPU has more: the path an AVX2-only machine detects.
        for path in [detected(), KernelPath::Avx2, KernelPath::Scalar] {
            let (u, j, w) = run(&short, path);
            let (uf, jf, wf) = run(&full, path);
            let first = |a: &[f64], b: &[f64]| a.iter().zip(b).position(|(x, y)| x != y);
            assert!(
                u == uf && j == jf && w == wf,
                "{name} on {path:?}: the forms differ, first at sample {:?} of J",
                first(&j, &jf)
            );
            assert!(w.iter().any(|&v| v != 0.0), "the weights moved");
            assert!(j.iter().all(|v| v.is_finite()));
        }
    }
}

#[derive(Clone)]
struct Loop<'a> {
    cl: &'a ClosedLoopConfig,
    a0: &'a [f64],
    n1: &'a [f64],
}

impl Kernel for Loop<'_> {
    type Output = (Vec<f64>, Vec<f64>, Vec<f64>);
    fn run<A: Arith>(self, a: A) -> Self::Output {
        let n = self.a0.len() / 3;
        let mut st = self.cl.new_state();
        let mut j = vec![0.0; n];
        let mut u = vec![0.0; 2 * n];
        let inj = crate::Injection {
            n1: Some(self.n1),
            ..Default::default()
        };
        let mut rec = crate::Record {
            u: Some(&mut u),
            ..Default::default()
        };
        self.cl
            .run_loop(a, &mut st, self.a0, &inj, &mut j, &mut [], 0, &mut rec);
        (j, u, st.controller().weights().to_vec())
    }
}

#[test]
fn closed_loop_paths_agree() {
    let cl = ClosedLoopConfig::new(mimo().build().unwrap(), matrices(&mimo_plant(), 6)).unwrap();
    assert!(cl.has_algebraic_loop());
    let n = 3000;
    let (a0, n1) = (test_noise(95, 3 * n), test_noise(96, 2 * n));
    let n1: Vec<f64> = n1.iter().map(|v| 1e-3 * v).collect();
    let k = Loop {
        cl: &cl,
        a0: &a0,
        n1: &n1,
    };
    let ((j, u, w), (js, us, ws)) = both(k.clone());
    assert_rel(&j, &js, 1e-12, "J");
    assert_rel(&u, &us, 1e-12, "u");
    assert_rel(&w, &ws, 1e-12, "W");
    assert_eq!(run_on(detected(), k).0, j, "bitwise within a path");
    // `run` dispatches to the active path.
    let mut st = cl.new_state();
    let mut jr = vec![0.0; n];
    cl.run(&mut st, &a0, None, Some(&n1), &mut jr, &mut [], 0)
        .unwrap();
    assert_eq!(jr, j);
}

/// A plant whose `A` is a chain (one-way couplings between consecutive blocks) in the
/// closed loop, on every path: the MIMO plant's 2x2 blocks feed a triple pole at 0.85 (a
/// Jordan chain below the diagonal), and each of the five inputs drives an FIR of lags 1 to
/// 3 on a chain of three states at z = 0, chained below the diagonal for even inputs and
/// above it (states in reverse order) for odd ones. The same loop with those FIRs on taps
/// instead (fifteen delay-line taps, their coefficients in `D`) is the same system computed
/// with other sums: J, u and the weights agree to rounding on each path.
#[test]
fn chain_plant_states_are_its_taps_on_every_path() {
    let [a6, b6, c6, d6] = mimo_plant();
    let (n6, p, q, lags) = (6, 5, 2, 3);
    let nm = n6 + 3; // the modal part: the MIMO plant and the triple pole
    let n = nm + lags * p;
    // The chains small beside the MIMO plant the controller is designed for: with them at
    // full size its FeLMS runs away, a1 leaves its range and the guard rolls W back to zero,
    // leaving nothing of W to compare.
    let small = |v: Vec<f64>| v.into_iter().map(|x| 1e-2 * x).collect::<Vec<f64>>();
    let fir = small(test_noise(70, q * p * lags)); // fir[(i * p + j) * lags + l - 1]
    let (bj, cj) = (small(test_noise(71, 3 * p)), small(test_noise(72, q * 3)));
    let mut a = vec![0.0; n * n];
    let (mut b, mut c) = (vec![0.0; n * p], vec![0.0; q * n]);
    for i in 0..n6 {
        a[i * n..i * n + n6].copy_from_slice(&a6[i * n6..(i + 1) * n6]);
        b[i * p..(i + 1) * p].copy_from_slice(&b6[i * p..(i + 1) * p]);
    }
    a[n6 * n + n6 - 1] = 0.3; // the last 2x2 block feeds the triple pole
    for s in n6..nm {
        a[s * n + s] = 0.85;
        if s > n6 {
            a[s * n + s - 1] = 1.0;
        }
        b[s * p..(s + 1) * p].copy_from_slice(&bj[(s - n6) * p..(s - n6 + 1) * p]);
    }
    for i in 0..q {
        c[i * n..i * n + n6].copy_from_slice(&c6[i * n6..(i + 1) * n6]);
        c[i * n + n6..i * n + nm].copy_from_slice(&cj[i * 3..(i + 1) * 3]);
    }
    for j in 0..p {
        // state of lag l (1..=lags) of input j
        let st = |l: usize| nm + lags * j + if j % 2 == 0 { l - 1 } else { lags - l };
        b[st(1) * p + j] = 1.0;
        for l in 2..=lags {
            a[st(l) * n + st(l - 1)] = 1.0;
        }
        for i in 0..q {
            for l in 1..=lags {
                c[i * n + st(l)] = fir[(i * p + j) * lags + l - 1];
            }
        }
    }
    let states = [a.clone(), b.clone(), c.clone(), d6.clone()];
    // Taps: inputs [a0 (3); taps (15); u (2)], tap lags j + l - 1 = (input j, lag l).
    let taps: Vec<usize> = (0..p)
        .flat_map(|j| (1..=lags).flat_map(move |l| [j, l]))
        .collect();
    let pe = p + lags * p;
    let col = |j: usize| if j < 3 { j } else { j + lags * p };
    let (mut at, mut bt, mut ct, mut dt) = (
        vec![0.0; nm * nm],
        vec![0.0; nm * pe],
        vec![0.0; q * nm],
        vec![0.0; q * pe],
    );
    for r in 0..nm {
        at[r * nm..(r + 1) * nm].copy_from_slice(&a[r * n..r * n + nm]);
        for j in 0..p {
            bt[r * pe + col(j)] = b[r * p + j];
        }
    }
    for i in 0..q {
        ct[i * nm..(i + 1) * nm].copy_from_slice(&c[i * n..i * n + nm]);
        for j in 0..p {
            dt[i * pe + col(j)] = d6[i * p + j];
            for l in 0..lags {
                dt[i * pe + 3 + lags * j + l] = fir[(i * p + j) * lags + l];
            }
        }
    }
    let lagged = [at, bt, ct, dt];
    let cs = ClosedLoopConfig::new(mimo().build().unwrap(), matrices(&states, n)).unwrap();
    let cl =
        ClosedLoopConfig::with_lags(mimo().build().unwrap(), matrices(&lagged, nm), &taps).unwrap();
    assert_eq!(cs.plant().pairs(), &[0, 2, 4]);
    let steps = 2000;
    let (a0, n1) = (test_noise(73, 3 * steps), test_noise(74, 2 * steps));
    let n1: Vec<f64> = n1.iter().map(|v| 1e-3 * v).collect();
    for path in [KernelPath::Scalar, detected()] {
        let run = |cl| {
            run_on(
                path,
                Loop {
                    cl,
                    a0: &a0,
                    n1: &n1,
                },
            )
        };
        let ((j, u, w), (jt, ut, wt)) = (run(&cs), run(&cl));
        assert_rel(&j, &jt, 1e-12, &format!("J, {path:?}"));
        assert_rel(&u, &ut, 1e-12, &format!("u, {path:?}"));
        assert_rel(&w, &wt, 1e-12, &format!("W, {path:?}"));
    }
}
