use super::*;
use crate::{test_noise, BlockDiagonal, ClosedLoopConfig, StateSpace, StateSpaceState};

mod bases;
mod faults;
mod lanes;
mod paths;

/// `n` stable sections with poles of radius 0.3..0.9 and random zeros.
fn stable_sos(seed: u64, n: usize) -> Vec<[f64; 6]> {
    let r = test_noise(seed, 5 * n);
    r.chunks_exact(5)
        .map(|v| {
            let (rad, ang) = (0.6 + 0.3 * v[3], 1.5 + 1.5 * v[4]);
            [
                1.0 + 0.3 * v[0],
                0.5 * v[1],
                0.3 * v[2],
                1.0,
                -2.0 * rad * ang.cos(),
                rad * rad,
            ]
        })
        .collect()
}

/// Row-major `n x n` block-diagonal A of 2x2 rotations scaled by radius 0.5..0.9 (and one
/// 1x1 block when `n` is odd).
fn modal_a(seed: u64, n: usize) -> Vec<f64> {
    let r = test_noise(seed, n);
    let mut a = vec![0.0; n * n];
    let mut i = 0;
    while i + 1 < n {
        let (rad, ang) = (0.7 + 0.2 * r[i], 1.0 + 0.8 * r[i + 1]);
        a[i * n + i] = rad * ang.cos();
        a[i * n + i + 1] = -rad * ang.sin();
        a[(i + 1) * n + i] = rad * ang.sin();
        a[(i + 1) * n + i + 1] = rad * ang.cos();
        i += 2;
    }
    if i < n {
        a[i * n + i] = 0.5;
    }
    a
}

/// The parts of a [`ControllerSpec`] for the paper's structure, so tests can break one field
/// at a time.
#[derive(Clone)]
struct Owned {
    sizes: (usize, usize, usize),
    h: Vec<[f64; 6]>,
    beta: f64,
    n: Vec<[f64; 6]>,
    derivs: Vec<Vec<[f64; 6]>>,
    taps: Option<felms::DerivTaps>,
    mix_n: usize,
    mix: [Vec<f64>; 4],
    fb_sos: Option<Vec<[f64; 6]>>,
    fb_gain: Option<Vec<f64>>,
    mu_bar: f64,
    eps: f64,
}

impl Owned {
    fn spec(&self) -> ControllerSpec {
        let (n_ref, n_sens, n_act) = self.sizes;
        let [a, b, c, d] = self.mix.clone();
        ControllerSpec {
            dims: Dims {
                n_ref,
                n_sens,
                n_act,
            },
            basis: basis::BasisSpec::GeneralizedFir(generalized_fir::GeneralizedFirSpec {
                h_sos: self.h.clone(),
                beta: self.beta,
            }),
            update: update::UpdateSpec::FeLms(felms::FeLmsSpec {
                n_sos: self.n.clone(),
                deriv_sos: self.derivs.clone(),
                deriv_taps: self.taps.clone(),
                mixing: Matrices {
                    n_states: self.mix_n,
                    a,
                    b,
                    c,
                    d,
                },
            }),
            feedback: match (&self.fb_sos, &self.fb_gain) {
                (None, None) => None,
                (sos, gain) => Some(FeedbackSpec {
                    fb_sos: sos.clone().unwrap_or_default(),
                    fb_gain: gain.clone(),
                }),
            },
            mu_bar: self.mu_bar,
            eps: self.eps,
        }
    }

    fn build(&self) -> Result<SelfTuningConfig, ConfigError> {
        SelfTuningConfig::new(&self.spec())
    }
}

/// A MIMO controller with every part present: 3 floor sensors, 2 platform sensors, 2
/// actuators, feedback with a direct term.
fn mimo() -> Owned {
    let (nr, ns, na, nm) = (3, 2, 2, 5);
    Owned {
        sizes: (nr, ns, na),
        h: stable_sos(1, 2),
        beta: 0.7,
        n: stable_sos(2, 2),
        derivs: vec![stable_sos(3, 2), stable_sos(4, 1), stable_sos(5, 3)],
        taps: None,
        mix_n: nm,
        mix: [
            modal_a(6, nm),
            test_noise(7, nm * 3 * ns),
            test_noise(8, na * nm),
            test_noise(9, na * 3 * ns).iter().map(|v| 0.3 * v).collect(),
        ],
        fb_sos: Some(vec![[0.2, 0.2, 0.0, 1.0, -0.8, 0.0]]),
        fb_gain: Some(test_noise(10, na * ns).iter().map(|v| 0.5 * v).collect()),
        mu_bar: 0.01,
        eps: 1e-3,
    }
}

/// A secondary path for [`mimo`]'s sizes: one stable section per sensor and actuator pair.
fn mimo_sec() -> fxlms::FxLmsSpec {
    fxlms::FxLmsSpec {
        n_sections: 1,
        sec_sos: stable_sos(21, 4).into_iter().flatten().collect(),
    }
}

/// [`mimo`]'s sizes tuned by mfxrls (`p0` 10, the plain RLS step) through [`mimo_sec`] on a
/// delay line of `taps` taps per reference channel.
fn mimo_rls(taps: u64, forgetting: f64) -> ControllerSpec {
    ControllerSpec {
        basis: basis::BasisSpec::TappedDelay(tapped_delay::TappedDelaySpec { taps }),
        update: update::UpdateSpec::MfxRls(mfxrls::MfxRlsSpec {
            sec: mimo_sec(),
            forgetting,
            p0: 10.0,
        }),
        mu_bar: 1.0,
        ..mimo().spec()
    }
}

/// A stable plant `[a0 (3); u (2)] -> a1 (2)` with 6 states and nonzero `D_u`.
fn mimo_plant() -> [Vec<f64>; 4] {
    let (n, p, q) = (6, 5, 2);
    [
        modal_a(11, n),
        test_noise(12, n * p),
        test_noise(13, q * n),
        test_noise(14, q * p).iter().map(|v| 0.5 * v).collect(),
    ]
}

fn matrices(m: &[Vec<f64>; 4], n_states: usize) -> SsMatrices<'_> {
    SsMatrices {
        n_states,
        a: &m[0],
        b: &m[1],
        c: &m[2],
        d: &m[3],
    }
}

fn assert_close(a: &[f64], b: &[f64], tol: f64) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= tol * (1.0 + y.abs()), "[{i}]: {x} vs {y}");
    }
}

/// SISO problem with a known optimum. `H = (1 - 0.5 q^-1) / (1 - 0.9 q^-1)`, `N = 1`, the
/// error filter `H^-1` (derivs[0]; mixing `e = v0`), plant `a1 = P1 a0 + u` with
/// `P1 = H (c0 + c1 beta H)`, i.e. in the span of the controller output `H (W psi)`. Then
/// `e = H^-1 a1 = (W + c) psi` exactly, and `w` must converge to `-c`.
#[test]
fn felms_converges_to_wiener_solution() {
    let (c0, c1, beta) = (0.8, -1.7, 0.4);
    let h = [1.0, -0.5, 0.0, 1.0, -0.9, 0.0];
    let h_inv = [1.0, -0.9, 0.0, 1.0, -0.5, 0.0];
    let owned = Owned {
        sizes: (1, 1, 1),
        h: vec![h],
        beta,
        n: vec![],
        derivs: vec![vec![h_inv], vec![], vec![]],
        taps: None,
        mix_n: 0,
        mix: [vec![], vec![], vec![], vec![1.0, 0.0, 0.0]],
        fb_sos: None,
        fb_gain: None,
        mu_bar: 0.5,
        eps: 1e-3,
    };
    let ctrl = owned.build().unwrap();
    // H = 1 + 0.4 G with G = 1 / (z - 0.9), so P1 = (c0 + c1 b) + (0.4 c0 + 0.8 c1 b) G
    // + 0.16 c1 b G^2: x2 = G a0, x1 = G x2 (a Jordan block, a valid 2x2 block).
    let cb = c1 * beta;
    let plant = [
        vec![0.9, 1.0, 0.0, 0.9],
        vec![0.0, 0.0, 1.0, 0.0],
        vec![0.16 * cb, 0.4 * c0 + 0.8 * cb],
        vec![c0 + cb, 1.0],
    ];
    let cl = ClosedLoopConfig::new(ctrl, matrices(&plant, 2)).unwrap();
    let mut st = cl.new_state();
    let n = 20_010;
    let a0 = test_noise(21, n);
    let mut j = vec![0.0; n];
    // The first 10 samples with a snapshot after each, then the rest with one per 1000.
    let (j_a, j_b) = j.split_at_mut(10);
    let mut w_a = vec![0.0; 10 * 2];
    cl.run(&mut st, &a0[..10], None, None, j_a, &mut w_a, 1)
        .unwrap();
    let mut w_b = vec![0.0; n_snapshots(n - 10, 1000) * 2];
    cl.run(&mut st, &a0[10..], None, None, j_b, &mut w_b, 1000)
        .unwrap();
    let w = st.controller().weights();
    assert!(
        (w[0] + c0).abs() < 1e-9 && (w[1] + c1).abs() < 1e-9,
        "{w:?}"
    );
    let j_start = j[..10].iter().fold(0.0f64, |m, &j| m.max(j));
    assert!(
        j[n - 1] < 1e-18 && j_start > 1e-2,
        "J: {j_start} -> {}",
        j[n - 1]
    );
    // The history starts away from the optimum and ends at the final weights.
    assert!((w_a[0] + c0).abs() > 1e-2, "{w_a:?}");
    assert_eq!(&w_b[w_b.len() - 2..], w);
}

/// Same SISO problem, but with an added disturbance that no weight can cancel (white noise
/// entering a1 directly): the Wiener solution is still `-c`, reached in the mean.
#[test]
fn felms_is_unbiased_with_uncorrelated_disturbance() {
    let (c0, c1, beta) = (0.8, -1.7, 0.4);
    let h = [1.0, -0.5, 0.0, 1.0, -0.9, 0.0];
    let owned = Owned {
        sizes: (1, 1, 1),
        h: vec![h],
        beta,
        n: vec![],
        derivs: vec![vec![[1.0, -0.9, 0.0, 1.0, -0.5, 0.0]], vec![], vec![]],
        taps: None,
        mix_n: 0,
        mix: [vec![], vec![], vec![], vec![1.0, 0.0, 0.0]],
        fb_sos: None,
        fb_gain: None,
        mu_bar: 0.01,
        eps: 1e-3,
    };
    let cb = c1 * beta;
    let plant = [
        vec![0.9, 1.0, 0.0, 0.9],
        vec![0.0, 0.0, 1.0, 0.0],
        vec![0.16 * cb, 0.4 * c0 + 0.8 * cb],
        vec![c0 + cb, 1.0],
    ];
    let cl = ClosedLoopConfig::new(owned.build().unwrap(), matrices(&plant, 2)).unwrap();
    let mut st = cl.new_state();
    let n = 200_000;
    let a0 = test_noise(31, n);
    // Sensor noise n1 on a1 is seen by the error but is uncorrelated with psi.
    let n1: Vec<f64> = test_noise(32, n).iter().map(|v| 0.3 * v).collect();
    let mut j = vec![0.0; n];
    let mut w_hist = vec![0.0; n_snapshots(n, 100) * 2];
    cl.run(&mut st, &a0, None, Some(&n1), &mut j, &mut w_hist, 100)
        .unwrap();
    let tail = &w_hist[w_hist.len() / 2..];
    let mean = |i: usize| tail.iter().skip(i).step_by(2).sum::<f64>() / (tail.len() / 2) as f64;
    assert!((mean(0) + c0).abs() < 5e-3, "{}", mean(0));
    assert!((mean(1) + c1).abs() < 5e-3, "{}", mean(1));
}

/// Closed loop, one sample at a time, against its parts: the controller's own `step` fed
/// the measured signals reproduces `u`, `J` and `w`, and a dense plant fed `[a0; u]`
/// reproduces `a1`: the algebraic loop is solved, not approximated.
#[test]
fn closed_loop_matches_controller_step_and_dense_plant() {
    let owned = mimo();
    let ctrl = owned.build().unwrap();
    assert!(ctrl.feedback().unwrap().direct_gain() != 0.0);
    let plant = mimo_plant();
    let cl = ClosedLoopConfig::new(ctrl.clone(), matrices(&plant, 6)).unwrap();
    assert!(cl.has_algebraic_loop());
    let dense = StateSpace::new(6, 5, 2, &plant[0], &plant[1], &plant[2], &plant[3]).unwrap();
    let (mut cst, mut ost, mut dst) = (cl.new_state(), ctrl.new_state(), dense.new_state());
    let w0: Vec<f64> = test_noise(15, ctrl.n_weights())
        .iter()
        .map(|v| 0.1 * v)
        .collect();
    cst.controller_mut().set_weights(&w0).unwrap();
    ost.set_weights(&w0).unwrap();
    let n = 3000;
    let (a0, n0, n1) = (
        test_noise(16, 3 * n),
        test_noise(17, 3 * n),
        test_noise(18, 2 * n),
    );
    let (mut u, mut y) = ([0.0; 2], [0.0; 2]);
    for k in 0..n {
        let (a0k, n0k, n1k) = (
            &a0[3 * k..3 * k + 3],
            &n0[3 * k..3 * k + 3],
            &n1[2 * k..2 * k + 2],
        );
        let j = cl.step(&mut cst, a0k, Some(n0k), Some(n1k));
        let a0m: Vec<f64> = a0k.iter().zip(n0k).map(|(a, n)| a + n).collect();
        let a1m: Vec<f64> = cst.a1().iter().zip(n1k).map(|(a, n)| a + n).collect();
        let j_ref = ctrl.step(&mut ost, &a0m, &a1m, &mut u);
        assert_close(cst.u(), &u, 1e-11);
        assert!(
            (j - j_ref).abs() <= 1e-11 * (1.0 + j_ref),
            "k={k}: {j} vs {j_ref}"
        );
        let input = [a0k, cst.u()].concat();
        dense.process(&mut dst, &input, &mut y);
        assert_close(cst.a1(), &y, 1e-11);
        assert!(j.is_finite() && j < 1e6, "k={k}: J = {j}");
    }
    assert_close(cst.controller().weights(), ost.weights(), 1e-11);
    assert!(cst.controller().weights() != &w0[..]);
}

/// Without any direct path (no feedback) the closed loop is the plain composition: plant
/// output first, then the controller, then the plant update.
#[test]
fn closed_loop_without_feedback_is_plain_composition() {
    let mut owned = mimo();
    (owned.fb_sos, owned.fb_gain) = (None, None);
    let ctrl = owned.build().unwrap();
    let mut plant = mimo_plant();
    for (i, d) in plant[3].iter_mut().enumerate() {
        if i % 5 >= 3 {
            *d = 0.0; // D_u = 0: a1 does not depend on u(k)
        }
    }
    let cl = ClosedLoopConfig::new(ctrl.clone(), matrices(&plant, 6)).unwrap();
    assert!(!cl.has_algebraic_loop());
    let bd = BlockDiagonal::new(6, 5, 2, &plant[0], &plant[1], &plant[2], &plant[3]).unwrap();
    let (mut cst, mut ost, mut pst) = (cl.new_state(), ctrl.new_state(), bd.new_state());
    let n = 500;
    let a0 = test_noise(19, 3 * n);
    let mut j = vec![0.0; n];
    cl.run(&mut cst, &a0, None, None, &mut j, &mut [], 0)
        .unwrap();
    // The composition on the run's path (bitwise within a path).
    struct Compose<'a> {
        bd: &'a BlockDiagonal,
        ctrl: &'a SelfTuningConfig,
        ost: &'a mut SelfTuningState,
        pst: &'a mut StateSpaceState,
        a0: &'a [f64],
        j: &'a [f64],
    }
    impl crate::simd::Kernel for Compose<'_> {
        type Output = ();
        fn run<A: crate::simd::Arith>(self, a: A) {
            let n = self.j.len();
            let (mut u, mut a1) = ([0.0; 2], [0.0; 2]);
            for k in 0..n {
                let a0k: Vec<f64> = (0..3).map(|ch| self.a0[ch * n + k]).collect();
                self.bd.free_output_with(a, self.pst, &a0k, &mut a1);
                let jk = self.ctrl.step_with(a, self.ost, &a0k, &a1, &mut u);
                assert_eq!(jk, self.j[k], "k={k}");
                self.bd.update_with(a, self.pst, &[&a0k[..], &u].concat());
            }
        }
    }
    crate::simd::dispatch(Compose {
        bd: &bd,
        ctrl: &ctrl,
        ost: &mut ost,
        pst: &mut pst,
        a0: &a0,
        j: &j,
    });
    assert_eq!(cst.controller().weights(), ost.weights());
    assert_eq!(cst.plant().x(), pst.x());
}

#[test]
fn run_is_bitwise_per_sample_step() {
    let ctrl = mimo().build().unwrap();
    let n = 700;
    let (a0, a1) = (test_noise(40, 3 * n), test_noise(41, 2 * n));
    let mut s1 = ctrl.new_state();
    let (mut u, mut j) = (vec![0.0; 2 * n], vec![0.0; n]);
    let mut w_hist = vec![0.0; (n / 64) * ctrl.n_weights()];
    ctrl.run(&mut s1, &a0, &a1, &mut u, &mut j, &mut w_hist, 64)
        .unwrap();
    let mut s2 = ctrl.new_state();
    let mut uk = [0.0; 2];
    let nw = ctrl.n_weights();
    for k in 0..n {
        let a0k: Vec<f64> = (0..3).map(|ch| a0[ch * n + k]).collect();
        let a1k: Vec<f64> = (0..2).map(|ch| a1[ch * n + k]).collect();
        assert_eq!(ctrl.step(&mut s2, &a0k, &a1k, &mut uk), j[k]);
        assert_eq!(uk, [u[k], u[n + k]]);
        if (k + 1) % 64 == 0 {
            let s = (k + 1) / 64 - 1;
            assert_eq!(&w_hist[s * nw..(s + 1) * nw], s2.weights(), "snapshot {s}");
        }
    }
    // Scratch frames differ only in what was last gathered.
    assert_eq!(s1.weights(), s2.weights());
    assert_eq!(s1.update, s2.update);
}

#[test]
fn chunked_closed_loop_runs_continue_the_state() {
    let cl = ClosedLoopConfig::new(mimo().build().unwrap(), matrices(&mimo_plant(), 6)).unwrap();
    let nw = cl.controller().n_weights();
    let (n, d, split) = (640, 32, 320);
    let a0 = test_noise(50, 3 * n);
    let n1 = test_noise(51, 2 * n);
    let mut s1 = cl.new_state();
    let (mut j1, mut w1) = (vec![0.0; n], vec![0.0; (n / d) * nw]);
    cl.run(&mut s1, &a0, None, Some(&n1), &mut j1, &mut w1, d)
        .unwrap();
    // Two chunks along time (channel-major, so split every row).
    let part = |x: &[f64], ch: usize, r: core::ops::Range<usize>| -> Vec<f64> {
        (0..ch)
            .flat_map(|c| x[c * n + r.start..c * n + r.end].to_vec())
            .collect()
    };
    let mut s2 = cl.new_state();
    let (mut j2, mut w2) = (vec![0.0; n], vec![0.0; (n / d) * nw]);
    let (ja, jb) = j2.split_at_mut(split);
    let (wa, wb) = w2.split_at_mut((split / d) * nw);
    cl.run(
        &mut s2,
        &part(&a0, 3, 0..split),
        None,
        Some(&part(&n1, 2, 0..split)),
        ja,
        wa,
        d,
    )
    .unwrap();
    cl.run(
        &mut s2,
        &part(&a0, 3, split..n),
        None,
        Some(&part(&n1, 2, split..n)),
        jb,
        wb,
        d,
    )
    .unwrap();
    assert_eq!(j1, j2);
    assert_eq!(w1, w2);
    assert_eq!(s1, s2);
}

#[test]
fn frozen_weights_stay_bit_identical_while_filters_run() {
    let cl = ClosedLoopConfig::new(mimo().build().unwrap(), matrices(&mimo_plant(), 6)).unwrap();
    let mut st = cl.new_state();
    let n = 400;
    let a0 = test_noise(60, 3 * n);
    let mut j = vec![0.0; n];
    cl.run(&mut st, &a0, None, None, &mut j, &mut [], 0)
        .unwrap();
    let w = st.controller().weights().to_vec();
    assert!(w.iter().any(|&v| v != 0.0));
    st.controller_mut().freeze();
    assert!(!st.controller().is_adapting());
    let x = st.plant().x().to_vec();
    let e = cl.controller().error(st.controller()).to_vec();
    let nw = w.len();
    let mut w_hist = vec![0.0; (n / 50) * nw];
    cl.run(&mut st, &a0, None, None, &mut j, &mut w_hist, 50)
        .unwrap();
    assert_eq!(st.controller().weights(), &w[..]);
    for snap in w_hist.chunks_exact(nw) {
        assert_eq!(snap, &w[..]);
    }
    assert!(st.plant().x() != &x[..] && cl.controller().error(st.controller()) != &e[..]);
    assert!(j.iter().all(|&j| j > 0.0));
    st.controller_mut().resume();
    cl.run(&mut st, &a0, None, None, &mut j, &mut [], 0)
        .unwrap();
    assert!(st.controller().weights() != &w[..]);
}

#[test]
fn reset_and_weights() {
    let ctrl = mimo().build().unwrap();
    let mut s = ctrl.new_state();
    let fresh = s.clone();
    let mut u = [0.0; 2];
    for k in 0..50 {
        ctrl.step(&mut s, &[1.0, -0.5, k as f64 * 0.01], &[0.3, 0.2], &mut u);
    }
    let w = s.weights().to_vec();
    s.reset();
    assert_eq!(s.weights(), &w[..]);
    s.set_weights(&[0.0; 12]).unwrap();
    assert_eq!(s, fresh);
    assert_eq!(
        s.set_weights(&[0.0; 11]).unwrap_err(),
        ConfigError::Size {
            what: "w",
            expected: 12,
            got: 11
        }
    );
    let mut bad = vec![0.0; 12];
    bad[4] = f64::NAN;
    assert_eq!(
        s.set_weights(&bad).unwrap_err(),
        ConfigError::NonFinite {
            what: "w",
            index: 4
        }
    );
    assert_eq!(s, fresh, "a refused set_weights changes nothing");
}

#[test]
fn run_refuses_wrong_buffer_sizes() {
    let ctrl = mimo().build().unwrap();
    let mut s = ctrl.new_state();
    let (a0, a1, mut u, mut j) = (vec![0.0; 30], vec![0.0; 20], vec![0.0; 20], vec![0.0; 10]);
    let e = ctrl
        .run(&mut s, &a0, &a1, &mut u, &mut j, &mut [0.0; 12], 3)
        .unwrap_err();
    assert_eq!(
        e,
        ConfigError::Size {
            what: "w_hist",
            expected: 36,
            got: 12
        }
    );
    let e = ctrl
        .run(&mut s, &a0[..29], &a1, &mut u, &mut j, &mut [], 0)
        .unwrap_err();
    assert!(matches!(e, ConfigError::Size { what: "a0", .. }));
    let cl = ClosedLoopConfig::new(ctrl, matrices(&mimo_plant(), 6)).unwrap();
    let mut st = cl.new_state();
    let e = cl
        .run(&mut st, &a0, None, Some(&a1[..5]), &mut j, &mut [], 0)
        .unwrap_err();
    assert!(matches!(e, ConfigError::Size { what: "n1", .. }));
}

#[test]
fn builder_refuses_each_bad_input() {
    let good = mimo();
    assert!(good.build().is_ok());
    let err = |f: &dyn Fn(&mut Owned)| {
        let mut o = good.clone();
        f(&mut o);
        o.build().unwrap_err()
    };
    assert_eq!(
        err(&|o| o.sizes.0 = 0),
        ConfigError::Empty { what: "n_ref" }
    );
    assert!(matches!(
        err(&|o| o.mu_bar = 2.0),
        ConfigError::MuBar { got } if got == 2.0
    ));
    assert!(matches!(
        err(&|o| o.mu_bar = 0.0),
        ConfigError::MuBar { .. }
    ));
    assert!(matches!(
        err(&|o| o.mu_bar = f64::NAN),
        ConfigError::MuBar { .. }
    ));
    assert!(matches!(err(&|o| o.eps = 0.0), ConfigError::Eps { .. }));
    assert!(matches!(err(&|o| o.eps = -1.0), ConfigError::Eps { .. }));
    assert_eq!(
        err(&|o| o.beta = f64::INFINITY),
        ConfigError::NonFinite {
            what: "beta",
            index: 0
        }
    );
    // Unstable sections, each cascade named.
    let unstable = [1.0, 0.0, 0.0, 1.0, -1.96, 0.95]; // |a1| = 1.96 > 1 + a2
    assert!(matches!(
        err(&|o| o.h[1] = unstable),
        ConfigError::UnstableSection {
            what: "h_sos",
            section: 1,
            ..
        }
    ));
    assert!(matches!(
        err(&|o| o.n[0] = [1.0, 0.0, 0.0, 1.0, 0.0, -1.0]),
        ConfigError::UnstableSection {
            what: "n_sos",
            section: 0,
            ..
        }
    ));
    assert!(matches!(
        err(&|o| o.derivs[2][2] = unstable),
        ConfigError::UnstableSection {
            what: "deriv_sos.2",
            section: 2,
            ..
        }
    ));
    assert!(matches!(
        err(&|o| o.fb_sos = Some(vec![[1.0, 0.0, 0.0, 1.0, -1.0, 0.0]])),
        ConfigError::UnstableSection {
            what: "fb_sos",
            section: 0,
            ..
        }
    ));
    let e = err(&|o| o.h[1] = unstable);
    assert!(
        e.to_string().contains("h_sos") && e.to_string().contains("-1.96"),
        "{e}"
    );
    // Non-finite and non-normalized coefficients.
    assert_eq!(
        err(&|o| o.derivs[1][0][2] = f64::NAN),
        ConfigError::NonFinite {
            what: "deriv_sos.1",
            index: 2
        }
    );
    assert_eq!(
        err(&|o| o.n[1][3] = 2.0),
        ConfigError::NotNormalized {
            what: "n_sos",
            section: 1
        }
    );
    assert_eq!(
        err(&|o| o.mix[2][3] = f64::NAN),
        ConfigError::NonFinite {
            what: "mix_c",
            index: 3
        }
    );
    assert_eq!(
        err(&|o| o.fb_gain.as_mut().unwrap()[1] = f64::NEG_INFINITY),
        ConfigError::NonFinite {
            what: "fb_gain",
            index: 1
        }
    );
    // Sizes.
    assert_eq!(
        err(&|o| o.mix[1].pop().map(drop).unwrap()),
        ConfigError::Size {
            what: "mix_b",
            expected: 30,
            got: 29
        }
    );
    assert_eq!(
        err(&|o| o.mix[3] = vec![0.0; 2 * 4]),
        ConfigError::Size {
            what: "mix_d",
            expected: 12,
            got: 8
        }
    );
    assert_eq!(
        err(&|o| o.fb_gain = Some(vec![0.0; 3])),
        ConfigError::Size {
            what: "fb_gain",
            expected: 4,
            got: 3
        }
    );
    assert!(matches!(
        err(&|o| {
            o.sizes.2 = 3;
            o.mix[2] = vec![0.0; 15];
            o.mix[3] = vec![0.0; 18];
            o.fb_gain = None;
        }),
        ConfigError::Size {
            what: "fb_gain",
            ..
        }
    ));
    // Mixing A: not block diagonal, and an unstable block.
    assert!(matches!(
        err(&|o| o.mix[0][4] = 0.1),
        ConfigError::NotBlockDiagonal {
            what: "mix_a",
            row: 0,
            col: 4
        }
    ));
    assert!(matches!(
        err(&|o| o.mix[0][24] = 1.0),
        ConfigError::UnstableBlock {
            what: "mix_a",
            state: 4,
            size: 1,
            ..
        }
    ));
    // Feedback: gain without cascade is a pure gain; cascade without gain is identity.
    let mut o = good.clone();
    o.fb_sos = None;
    assert_eq!(o.build().unwrap().feedback().unwrap().direct_gain(), 1.0);
    let mut o = good.clone();
    o.fb_gain = None;
    assert_eq!(
        o.build().unwrap().feedback().unwrap().gain(),
        &[1.0, 0.0, 0.0, 1.0]
    );
}

#[test]
fn closed_loop_builder_errors() {
    let ctrl = mimo().build().unwrap();
    let plant = mimo_plant();
    // A plant with 4 inputs is driven by fewer floor channels than the controller's 3 plus
    // its 2 actuators.
    let narrow = [
        plant[0].clone(),
        plant[1][..6 * 4].to_vec(),
        plant[2].clone(),
        plant[3][..2 * 4].to_vec(),
    ];
    assert!(matches!(
        ClosedLoopConfig::new(ctrl.clone(), matrices(&narrow, 6)).unwrap_err(),
        ConfigError::Size {
            what: "plant_b",
            ..
        }
    ));
    let mut bad = plant.clone();
    bad[0][5] = 0.3; // A[0, 5]
    assert!(matches!(
        ClosedLoopConfig::new(ctrl.clone(), matrices(&bad, 6)).unwrap_err(),
        ConfigError::NotBlockDiagonal {
            what: "plant_a",
            row: 0,
            col: 5
        }
    ));
    let mut bad = plant.clone();
    bad[1].push(0.0);
    assert!(matches!(
        ClosedLoopConfig::new(ctrl.clone(), matrices(&bad, 6)).unwrap_err(),
        ConfigError::Size {
            what: "plant_b",
            ..
        }
    ));
    // A singular loop: fb_gain = I, d_fb = 1, D_u = -I gives I + d_fb D_u G = 0.
    let mut o = mimo();
    o.fb_sos = Some(vec![]);
    o.fb_gain = Some(vec![1.0, 0.0, 0.0, 1.0]);
    let mut sing = plant.clone();
    sing[3] = vec![0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0];
    let e = ClosedLoopConfig::new(o.build().unwrap(), matrices(&sing, 6)).unwrap_err();
    assert!(
        matches!(e, ConfigError::SingularLoop { step: 0, .. }),
        "{e:?}"
    );
    assert!(e.to_string().contains("singular"));
}

#[test]
fn macs_count_the_structure() {
    // SISO without mixing states: H 1 section, N none, derivs 1 + 0 + 0 sections, no fb.
    let o = Owned {
        sizes: (1, 1, 1),
        h: vec![[1.0, 0.0, 0.0, 1.0, -0.5, 0.0]],
        beta: 1.0,
        n: vec![],
        derivs: vec![vec![[1.0, 0.0, 0.0, 1.0, -0.5, 0.0]], vec![], vec![]],
        taps: None,
        mix_n: 0,
        mix: [vec![], vec![], vec![], vec![1.0, 0.0, 0.0]],
        fb_sos: None,
        fb_gain: None,
        mu_bar: 0.5,
        eps: 1.0,
    };
    let c = o.build().unwrap();
    // h bank 5 + beta 1; W psi 2 + u_FF bank 5; derivs 5; mixing D 3; update 2 + 1 * 3; J 1.
    assert_eq!(c.macs_per_sample(), 6 + 7 + 5 + 3 + 5 + 1);
}

/// One bank with taps against its independent form: three banks, each the same cascade
/// followed by the FIR section `sum_j taps[k, j] (1 - q^-1)^j` written out. The controllers
/// agree to rounding on `u`, `J` and the weights over a run with the weights adapting, and the
/// taps' form counts one cascade instead of three.
#[test]
fn one_bank_with_taps_is_three_banks() {
    let mut three = mimo();
    let q = stable_sos(3, 2);
    let c = 7.5; // as the paper's taps [[4, -4, 1], [0, 2c, -c], [0, 0, c^2]]
    let taps = [4.0, -4.0, 1.0, 0.0, 2.0 * c, -c, 0.0, 0.0, c * c];
    // (1 - q^-1)^j as coefficients of q^0, q^-1, q^-2
    let powers = [[1.0, 0.0, 0.0], [1.0, -1.0, 0.0], [1.0, -2.0, 1.0]];
    three.derivs = (0..3)
        .map(|k| {
            let mut fir = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0];
            for (j, pw) in powers.iter().enumerate() {
                for i in 0..3 {
                    fir[i] += taps[3 * k + j] * pw[i];
                }
            }
            let mut b = q.clone();
            b.push(fir);
            b
        })
        .collect();
    let mut one = three.clone();
    one.derivs = vec![q];
    one.taps = Some(felms::DerivTaps {
        outputs: 3,
        columns: 3,
        values: taps.to_vec(),
    });
    let (c3, c1) = (three.build().unwrap(), one.build().unwrap());
    let (mut s3, mut s1) = (c3.new_state(), c1.new_state());
    let n = 4000;
    let x = test_noise(30, 5 * n);
    let (mut u3, mut u1) = ([0.0; 2], [0.0; 2]);
    for k in 0..n {
        let (a0, a1) = x[5 * k..5 * k + 5].split_at(3);
        let j3 = c3.step(&mut s3, a0, a1, &mut u3);
        let j1 = c1.step(&mut s1, a0, a1, &mut u1);
        assert!(
            (j3 - j1).abs() <= 1e-11 * (1.0 + j3.abs()),
            "J at {k}: {j3} vs {j1}"
        );
        assert_close(&u1, &u3, 1e-11);
    }
    assert_close(s1.weights(), s3.weights(), 1e-11);
    assert!(s1.weights().iter().any(|&w| w != 0.0));
    // 3 x (5 + 5 sections per channel) against 5 x 2 sections plus 6 taps and 2 differences
    let per_sample = |cfg: &SelfTuningConfig| cfg.macs_per_sample();
    assert_eq!(
        per_sample(&c3) - per_sample(&c1),
        2 * (3 * 15 - (10 + 6 + 2))
    );
}

/// Taps are refused with more than one bank, out of their size limits, or not finite.
#[test]
fn taps_are_checked() {
    let mut o = mimo();
    o.taps = Some(felms::DerivTaps {
        outputs: 3,
        columns: 3,
        values: vec![1.0; 9],
    });
    assert!(matches!(
        o.build().unwrap_err(),
        ConfigError::OutOfRange {
            what: "deriv_sos",
            ..
        }
    ));
    o.derivs.truncate(1);
    o.build().unwrap();
    let mut empty = o.clone();
    empty.taps = Some(felms::DerivTaps {
        outputs: 3,
        columns: 0,
        values: vec![],
    });
    assert!(matches!(
        empty.build().unwrap_err(),
        ConfigError::OutOfRange {
            what: "deriv_taps shape",
            index: 1,
            ..
        }
    ));
    empty.taps.as_mut().unwrap().columns = 3;
    assert_eq!(
        empty.build().unwrap_err(),
        ConfigError::Size {
            what: "deriv_taps",
            expected: 9,
            got: 0
        }
    );
    // a file keeps them, and a file with taps and two banks is refused when read
    let c =
        controller::Controller::new(o.spec(), guard::GuardConfig::default(), None, None).unwrap();
    let back = controller::Controller::from_bytes(&c.to_bytes()).unwrap();
    assert_eq!(back.spec(), c.spec());
    let mut two = o.clone();
    two.derivs.push(stable_sos(9, 1));
    let bytes = controller::Controller::new(two.spec(), guard::GuardConfig::default(), None, None)
        .map(|c| c.to_bytes());
    assert!(bytes.is_err());
    o.taps.as_mut().unwrap().values[4] = f64::NAN;
    assert_eq!(
        o.build().unwrap_err(),
        ConfigError::NonFinite {
            what: "deriv_taps",
            index: 4
        }
    );
}

/// Delay lines against the same delays as states: the MIMO plant plus an FIR of lags 1 and
/// 2 on each of its five inputs, once on a chain of two states per input (`[[0, 0], [1, 0]]`
/// blocks, which the modal form holds) and once as ten taps with those coefficients in
/// `D`. With feedback, its direct term and adaptation on, the two loops are the same
/// system, computed with other sums: J, the weights and a1 agree to rounding.
#[test]
fn lagged_plant_is_the_plant_with_delay_states() {
    let ctrl = mimo().build().unwrap();
    let [a6, b6, c6, d6] = mimo_plant();
    let (n6, p, q) = (6, 5, 2);
    let fir = test_noise(60, q * p * 2); // fir[(i * p + j) * 2 + l - 1]: output i, input j, lag l
                                         // (a) states: 6 modal, then per input j the chain (x_j1, x_j2) at 6 + 2 j.
    let n = n6 + 2 * p;
    let mut a = vec![0.0; n * n];
    let mut b = vec![0.0; n * p];
    let mut c = vec![0.0; q * n];
    for i in 0..n6 {
        a[i * n..i * n + n6].copy_from_slice(&a6[i * n6..(i + 1) * n6]);
        b[i * p..(i + 1) * p].copy_from_slice(&b6[i * p..(i + 1) * p]);
    }
    for j in 0..p {
        let s = n6 + 2 * j;
        a[(s + 1) * n + s] = 1.0;
        b[s * p + j] = 1.0;
        for i in 0..q {
            c[i * n + s] = fir[(i * p + j) * 2];
            c[i * n + s + 1] = fir[(i * p + j) * 2 + 1];
        }
    }
    for i in 0..q {
        c[i * n..i * n + n6].copy_from_slice(&c6[i * n6..(i + 1) * n6]);
    }
    let states = [a, b, c, d6.clone()];
    // (b) taps: inputs [a0 (3); taps (10); u (2)], tap 2 j + l - 1 = (input j, lag l).
    let taps: Vec<usize> = (0..p).flat_map(|j| [j, 1, j, 2]).collect();
    let pe = p + 2 * p;
    let mut bt = vec![0.0; n6 * pe];
    let mut dt = vec![0.0; q * pe];
    let col = |j: usize| if j < 3 { j } else { j + 2 * p }; // [a0; u] input j in the taps' layout
    for r in 0..n6 {
        for j in 0..p {
            bt[r * pe + col(j)] = b6[r * p + j];
        }
    }
    for i in 0..q {
        for j in 0..p {
            dt[i * pe + col(j)] = d6[i * p + j];
            for l in 0..2 {
                dt[i * pe + 3 + 2 * j + l] = fir[(i * p + j) * 2 + l];
            }
        }
    }
    let lagged = [a6, bt, c6, dt];
    let cs = ClosedLoopConfig::new(ctrl.clone(), matrices(&states, n)).unwrap();
    let cl = ClosedLoopConfig::with_lags(ctrl, matrices(&lagged, n6), &taps).unwrap();
    assert_eq!(cl.lags().n_taps(), 10);
    let (mut ss, mut sl) = (cs.new_state(), cl.new_state());
    let a0 = test_noise(61, 3 * 400);
    let n1 = test_noise(62, 2 * 400);
    for k in 0..400 {
        let frame = [a0[k], a0[400 + k], a0[800 + k]];
        let noise = [0.1 * n1[k], 0.1 * n1[400 + k]];
        let js = cs.step(&mut ss, &frame, None, Some(&noise));
        let jl = cl.step(&mut sl, &frame, None, Some(&noise));
        assert_close(&[jl], &[js], 1e-11);
        assert_close(sl.a1(), ss.a1(), 1e-11);
        assert_close(sl.u(), ss.u(), 1e-11);
    }
    assert_close(sl.controller().weights(), ss.controller().weights(), 1e-11);
    // reset clears the delay lines too: the first sample again equals a fresh state's.
    sl.reset();
    let mut fresh = cl.new_state();
    let f = [a0[0], a0[400], a0[800]];
    assert_eq!(
        cl.step(&mut sl, &f, None, None),
        cl.step(&mut fresh, &f, None, None)
    );
    assert_eq!(sl, fresh);
}

/// The delay-compensated RLS on a loop whose optimum is known: a tapped-delay basis of 8
/// taps, the secondary path `P2 = 0.8 z^-4` (known to the controller), the disturbance path
/// `P1 = -P2 C` with `C = sum c_i z^-i` in the basis, and a strongly coloured reference
/// (a0 = white through 1 / (1 - 0.95 z^-1), eigenvalue spread of its 8-tap correlation
/// about 1500). The a1 optimum is `w = c` (a1 = 0); RLS is within 1e-4 of it after 200
/// samples of adaptation (what is left is `P(0)`'s regularization, 1 / p0 against the data's weight).
#[test]
fn mfxrls_reaches_the_a1_optimum_at_once() {
    use super::mfxrls::MfxRlsSpec;
    use super::tapped_delay::TappedDelaySpec;
    use super::update::UpdateSpec;
    let (taps, lag) = (8usize, 4usize);
    let c: Vec<f64> = (0..taps)
        .map(|i| (0.7f64).powi(i as i32) * if i % 3 == 1 { -1.0 } else { 1.0 })
        .collect();
    let sec = vec![0.0, 0.0, 0.8, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0]; // 0.8 z^-2 z^-2
    let dims = Dims {
        n_ref: 1,
        n_sens: 1,
        n_act: 1,
    };
    let spec = |update| ControllerSpec {
        dims,
        basis: super::basis::BasisSpec::TappedDelay(TappedDelaySpec { taps: taps as u64 }),
        update,
        feedback: None,
        mu_bar: 1.0,
        eps: 1e-6,
    };
    let fx = super::fxlms::FxLmsSpec {
        n_sections: 2,
        sec_sos: sec.clone(),
    };
    // The plant [a0; taps; u]: no states; a0 at lags 4..11 (-0.8 c_i), u at lag 4 (0.8).
    let mut lags: Vec<usize> = (0..taps).flat_map(|i| [0, lag + i]).collect();
    lags.extend([1, lag]);
    let mut d = vec![0.0];
    d.extend(c.iter().map(|ci| -0.8 * ci));
    d.extend([0.8, 0.0]);
    let none: [Vec<f64>; 4] = [vec![], vec![], vec![], d];
    let n = 4000;
    let white = test_noise(70, n);
    let mut a0 = vec![0.0; n];
    for k in 0..n {
        a0[k] = white[k] + if k > 0 { 0.95 * a0[k - 1] } else { 0.0 };
    }
    let run = |update, mu_bar: f64, samples: usize| {
        let mut s = spec(update);
        s.mu_bar = mu_bar;
        // The guard's floor test off: its measuring phase would hold the update for the
        // first 4 cost windows, and this counts the update's own samples.
        let no_floor = GuardConfig {
            off_ratio: f64::INFINITY,
            ..GuardConfig::default()
        };
        let cl = ClosedLoopConfig::with_lags(
            SelfTuningConfig::new(&s)
                .unwrap()
                .with_guard(no_floor)
                .unwrap(),
            matrices(&none, 0),
            &lags,
        )
        .unwrap();
        let mut st = cl.new_state();
        let mut j = vec![0.0; samples];
        cl.run(&mut st, &a0[..samples], None, None, &mut j, &mut [], 0)
            .unwrap();
        let w = st.controller().weights().to_vec();
        let err = w
            .iter()
            .zip(&c)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        (err, st.controller().faults_latched())
    };
    let rls = UpdateSpec::MfxRls(MfxRlsSpec {
        sec: fx.clone(),
        forgetting: 0.999,
        p0: 1e3,
    });
    let (err, faults) = run(rls, 1.0, 200);
    assert!(err < 1e-3, "RLS: max |w - c| = {err}");
    assert_eq!(faults, 0);
    // FxLMS over a sweep of steps (0.5 diverges here): none is within 1e-2 after five
    // times the samples (the best, 0.2, is 0.06 off after 1000 and 6e-6 after 4000).
    for mu in [0.2, 0.1, 0.05, 0.02] {
        let (err, f) = run(UpdateSpec::FxLms(fx.clone()), mu, 1000);
        assert!(
            err > 1e-2 && f == 0,
            "FxLMS mu_bar {mu}: max |w - c| = {err}, faults {f:#x}"
        );
    }
}

/// The step the controller takes, for each gradient algorithm: after `measure`, `W` moves by
/// `mu_bar / (eps + p)` times the gradient of the update's own error and filtered regressor
/// (`p = ||filtered regressor||^2`), the step computed here from `mu_bar` and `eps` of the
/// spec (a halved or otherwise rescaled step in the controller or the algorithm fails).
#[test]
fn controller_takes_the_normalized_step_of_each_algorithm() {
    let base = mimo().spec();
    let felms_spec = match &base.update {
        update::UpdateSpec::FeLms(s) => s.clone(),
        _ => unreachable!(),
    };
    let sec = fxlms::FxLmsSpec {
        n_sections: 1,
        sec_sos: stable_sos(21, 4).into_iter().flatten().collect(),
    };
    let updates = [
        update::UpdateSpec::FeLms(felms_spec.clone()),
        update::UpdateSpec::FxLms(sec.clone()),
        update::UpdateSpec::Hybrid(hybrid::HybridSpec {
            outer: felms_spec,
            inner: sec,
        }),
    ];
    for up in updates {
        let spec = ControllerSpec {
            update: up,
            ..base.clone()
        };
        let (mu_bar, eps) = (spec.mu_bar, spec.eps);
        // The floor test off (its measuring phase holds the filtered-reference updates).
        let no_floor = GuardConfig {
            off_ratio: f64::INFINITY,
            ..GuardConfig::default()
        };
        let ctrl = SelfTuningConfig::new(&spec)
            .unwrap()
            .with_guard(no_floor)
            .unwrap();
        let mut s = ctrl.new_state();
        let mut u = [0.0; 2];
        let (nr, na) = (ctrl.n_weights() / 2, 2);
        let mut moved = 0;
        for k in 0..40 {
            let a0 = test_noise(300 + k, 3);
            let a1 = test_noise(400 + k, 2);
            let w0 = s.w.clone();
            ctrl.step(&mut s, &a0, &a1, &mut u);
            let e = ctrl.update.error(&s.update).to_vec();
            let r = ctrl.update.filtered_regressor(&s.update).to_vec();
            let p: f64 = r.iter().map(|x| x * x).sum();
            let mu = mu_bar / (eps + p);
            let mut want = w0.clone();
            if r.len() == nr {
                // FeLMS: W -= mu e phi^T.
                for a in 0..na {
                    for i in 0..nr {
                        want[a * nr + i] -= mu * e[a] * r[i];
                    }
                }
            } else {
                // Filtered reference: W[a, i] -= mu sum_s e_s r[s, a, i].
                for a in 0..na {
                    for i in 0..nr {
                        for (sn, es) in e.iter().enumerate() {
                            want[a * nr + i] -= mu * es * r[(sn * na + a) * nr + i];
                        }
                    }
                }
            }
            assert_eq!(s.guard.faults(), 0, "{spec:?} at {k}");
            moved += usize::from(s.w != w0);
            assert_close(&s.w, &want, 1e-12);
        }
        assert!(moved > 30, "the weights moved on {moved} samples of 40");
    }
}

/// The bench's timing loops run on copies: what they time is unchanged.
#[test]
fn bench_timers_leave_the_states_alone() {
    let cl = ClosedLoopConfig::new(mimo().build().unwrap(), matrices(&mimo_plant(), 6)).unwrap();
    let state = cl.new_state();
    let c = cl.controller();
    let inputs = vec![0.1; 50 * (c.n_ref() + c.n_sens())];
    let times = crate::bench::controller_step_ns(c, state.controller(), &inputs);
    assert_eq!(times.len(), 50);
    assert!(times.iter().all(|t| t.is_finite()));
    let a0 = test_noise(3, cl.n_floor() * 200);
    let before = state.clone();
    let s = crate::bench::closed_loop_seconds(&cl, &state, &a0, 200, 2).unwrap();
    assert!(s.is_finite() && s >= 0.0);
    assert_eq!(state, before);
}

/// `run_collected` is `run_with` with its outputs allocated, and counts this run's faults.
#[test]
fn a_collected_run_is_the_run_with_its_outputs() {
    use crate::{Injection, Record};
    let cl = ClosedLoopConfig::new(mimo().build().unwrap(), matrices(&mimo_plant(), 6)).unwrap();
    let c = cl.controller();
    let (n, d) = (300, 64);
    let a0 = test_noise(5, cl.n_floor() * n);
    let mut n1 = test_noise(6, c.n_sens() * n);
    n1[7] = f64::NAN; // a fault in the second run
    let (mut s1, mut s2) = (cl.new_state(), cl.new_state());
    for inj in [
        Injection::default(),
        Injection {
            n1: Some(&n1),
            ..Injection::default()
        },
    ] {
        let before = *s1.controller().guard().counts();
        let got = cl.run_collected(&mut s1, &a0, &inj, d, true).unwrap();
        let (mut j, mut w) = (vec![0.0; n], vec![0.0; n_snapshots(n, d) * c.n_weights()]);
        let (mut u, mut a1m, mut f, mut peak) = (
            vec![0.0; c.n_act() * n],
            vec![0.0; c.n_sens() * n],
            vec![0; n],
            vec![0.0; c.n_act()],
        );
        let mut rec = Record {
            u: Some(&mut u),
            a1m: Some(&mut a1m),
            faults: Some(&mut f),
            u_max_abs: Some(&mut peak),
        };
        let stats = cl
            .run_with(&mut s2, &a0, &inj, &mut j, &mut w, d, &mut rec)
            .unwrap();
        assert_eq!((got.j, got.w_hist, got.stats), (j, w, stats));
        assert_eq!((got.u, got.fault_mask, got.u_max_abs), (u, f, peak));
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&got.a1m), bits(&a1m), "a1m, its NaN included");
        assert_eq!(s1, s2);
        let after = s1.controller().guard().counts();
        for (i, delta) in got.fault_counts.iter().enumerate() {
            assert_eq!(*delta, after[i] - before[i]);
        }
    }
    assert!(
        s1.controller().guard().counts().iter().any(|&k| k > 0),
        "the NaN was a fault"
    );
    let quiet = cl
        .run_collected(&mut s1, &a0, &Injection::default(), 0, false)
        .unwrap();
    assert!(quiet.u.is_empty() && quiet.a1m.is_empty() && quiet.fault_mask.is_empty());
    assert!(quiet.w_hist.is_empty() && quiet.j.len() == n && quiet.u_max_abs.len() == c.n_act());
}
