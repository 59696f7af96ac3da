//! The guard rails: bad data, limits, divergence, and the faulted closed loop against its
//! parts (the guarded controller fed what it measured, and a dense plant fed `u`).

use super::*;
use crate::{flags, BadDataPolicy, ClosedLoopConfig, GuardConfig, Injection, Record, StateSpace};

fn guarded(g: GuardConfig) -> SelfTuningConfig {
    mimo().build().unwrap().with_guard(g).unwrap()
}

fn frame(k: usize) -> ([f64; 3], [f64; 2]) {
    let t = k as f64;
    (
        [(0.3 * t).sin(), (0.17 * t).cos(), 0.5 * (0.05 * t).sin()],
        [0.4 * (0.11 * t).sin(), 0.2 * (0.23 * t).cos()],
    )
}

#[test]
fn guard_parameters_are_validated() {
    let c = mimo().build().unwrap();
    let bad = [
        (
            GuardConfig {
                a0_max: 0.0,
                ..GuardConfig::default()
            },
            "a0_max",
        ),
        (
            GuardConfig {
                a1_max: f64::NAN,
                ..GuardConfig::default()
            },
            "a1_max",
        ),
        (
            GuardConfig {
                u_max: vec![1.0, -1.0],
                ..GuardConfig::default()
            },
            "u_max",
        ),
        (
            GuardConfig {
                u_max: vec![1.0; 3],
                ..GuardConfig::default()
            },
            "u_max",
        ),
        (
            GuardConfig {
                w_norm_max: -1.0,
                ..GuardConfig::default()
            },
            "w_norm_max",
        ),
        (
            GuardConfig {
                cost_ratio: 1.0,
                ..GuardConfig::default()
            },
            "cost_ratio",
        ),
        (
            GuardConfig {
                cost_window: 0,
                ..GuardConfig::default()
            },
            "cost_window",
        ),
        (
            GuardConfig {
                cost_drift: 0,
                ..GuardConfig::default()
            },
            "cost_drift",
        ),
        (
            GuardConfig {
                snapshot_every: 0,
                ..GuardConfig::default()
            },
            "snapshot_every",
        ),
        (
            GuardConfig {
                on_bad_data: BadDataPolicy::RampToZero,
                ramp_samples: 0,
                ..GuardConfig::default()
            },
            "ramp_samples",
        ),
    ];
    for (g, what) in bad {
        let e = c.clone().with_guard(g).unwrap_err();
        assert!(e.to_string().contains(what), "{what}: {e}");
    }
    let ok = c
        .with_guard(GuardConfig {
            a0_max: f64::INFINITY,
            u_max: vec![f64::INFINITY, 2.0],
            cost_ratio: f64::INFINITY,
            ..GuardConfig::default()
        })
        .unwrap();
    assert_eq!(ok.u_max(), &[f64::INFINITY, 2.0]);
}

/// The default guard changes nothing on good data: bit for bit the unguarded kernel
/// (same operations, no flag raised).
#[test]
fn default_guard_is_transparent_on_good_data() {
    let c = mimo().build().unwrap();
    let lax = c
        .clone()
        .with_guard(GuardConfig {
            cost_ratio: f64::INFINITY,
            ..GuardConfig::default()
        })
        .unwrap();
    let (mut s, mut t) = (c.new_state(), lax.new_state());
    let (mut u, mut v) = ([0.0; 2], [0.0; 2]);
    for k in 0..5000 {
        let (a0, a1) = frame(k);
        c.step(&mut s, &a0, &a1, &mut u);
        lax.step(&mut t, &a0, &a1, &mut v);
        assert_eq!(u, v);
    }
    assert_eq!(s.weights(), t.weights());
    assert_eq!(s.faults_latched(), 0);
    assert_eq!(s.guard().samples(), 5000);
}

#[test]
fn bad_samples_hold_or_ramp_and_recover() {
    for policy in [BadDataPolicy::Hold, BadDataPolicy::RampToZero] {
        let samples = 4;
        let c = guarded(GuardConfig {
            on_bad_data: policy,
            ramp_samples: samples,
            recover_after: 10,
            ..GuardConfig::default()
        });
        let mut s = c.new_state();
        let mut u = [0.0; 2];
        for k in 0..100 {
            let (a0, a1) = frame(k);
            c.step(&mut s, &a0, &a1, &mut u);
        }
        let (good, w) = (u, s.weights().to_vec());
        let (_, a1) = frame(100);
        for i in 1..=6 {
            let bad = [f64::NAN, 0.0, 0.0];
            c.step(&mut s, &bad, &a1, &mut u);
            let scale = match policy {
                BadDataPolicy::Hold => 1.0,
                BadDataPolicy::RampToZero => (1.0 - i as f64 / samples as f64).max(0.0),
            };
            assert_eq!(u, [good[0] * scale, good[1] * scale]);
            assert_eq!(
                s.faults(),
                flags::NONFINITE_INPUT | flags::HOLDING | flags::RECOVERING
            );
        }
        let (a0, _) = frame(107);
        c.step(&mut s, &a0, &[1e7, 0.0], &mut u);
        assert_eq!(s.faults() & flags::OUT_OF_RANGE, flags::OUT_OF_RANGE);
        c.step(&mut s, &a0, &[f64::NEG_INFINITY, 0.0], &mut u);
        assert_eq!(s.faults() & flags::NONFINITE_INPUT, flags::NONFINITE_INPUT);
        assert_eq!(s.weights(), &w[..], "no update on bad samples");
        for k in 0..20 {
            let (a0, a1) = frame(110 + k);
            c.step(&mut s, &a0, &a1, &mut u);
            assert!(u.iter().all(|v| v.is_finite()));
            assert_eq!(s.faults() == flags::RECOVERING, k < 9, "k = {k}");
            if k < 9 {
                assert_eq!(s.weights(), &w[..], "no update while recovering");
            }
        }
        assert_eq!(s.faults(), 0);
        assert_ne!(s.weights(), &w[..], "adapting again");
        let latched = s.faults_latched();
        assert_eq!(
            latched,
            flags::NONFINITE_INPUT | flags::OUT_OF_RANGE | flags::HOLDING | flags::RECOVERING
        );
        assert_eq!(s.guard().counts()[7], 8, "HOLDING on 8 samples");
        s.clear_faults();
        assert_eq!(s.faults_latched(), 0);
        s.reset();
        assert_eq!(s.guard().counts()[7], 0);
    }
}

#[test]
fn stuck_channels_are_detected_when_enabled() {
    let c = guarded(GuardConfig {
        stuck_after: 5,
        ..GuardConfig::default()
    });
    let mut s = c.new_state();
    let mut u = [0.0; 2];
    for k in 0..20 {
        let (mut a0, a1) = frame(k);
        a0[1] = 0.25;
        c.step(&mut s, &a0, &a1, &mut u);
        // The first sample differs from the initial 0; then 4 repeats make 5 equal samples.
        assert_eq!(s.faults() & flags::STUCK_INPUT != 0, k >= 5, "k = {k}");
    }
    let off = guarded(GuardConfig::default());
    let mut s = off.new_state();
    for _ in 0..20 {
        off.step(&mut s, &[0.0; 3], &[0.0; 2], &mut u);
    }
    assert_eq!(s.faults_latched(), 0, "off by default");
}

#[test]
fn outputs_are_clamped_and_saturated_samples_do_not_adapt() {
    let lim = 0.05;
    let c = guarded(GuardConfig {
        u_max: vec![lim, f64::INFINITY],
        ..GuardConfig::default()
    });
    let mut s = c.new_state();
    s.set_weights(&test_noise(3, 12)).unwrap();
    let mut u = [0.0; 2];
    let mut saturated = 0;
    for k in 0..2000 {
        let (a0, a1) = frame(k);
        let w = s.weights().to_vec();
        c.step(&mut s, &a0, &a1, &mut u);
        assert!(u[0].abs() <= lim);
        if s.faults() & flags::SATURATED != 0 {
            saturated += 1;
            assert_eq!(u[0].abs(), lim);
            assert_eq!(s.weights(), &w[..]);
        }
    }
    assert!(saturated > 100, "{saturated}");
}

/// A controller whose error filter has the wrong sign (the SPR condition fails badly)
/// diverges without a guard; with the cost test the weights are rolled back again and
/// again and stay bounded, and so do the outputs.
#[test]
fn divergence_rolls_back_to_the_last_good_weights() {
    let mut owned = mimo();
    owned.mu_bar = 0.02;
    owned.mix[2].iter_mut().for_each(|v| *v = -*v);
    owned.mix[3].iter_mut().for_each(|v| *v = -*v);
    let base = owned.build().unwrap();
    let off = base
        .clone()
        .with_guard(GuardConfig {
            cost_ratio: f64::INFINITY,
            ..GuardConfig::default()
        })
        .unwrap();
    let on = base
        .with_guard(GuardConfig {
            snapshot_every: 256,
            cost_window: 32,
            ..GuardConfig::default()
        })
        .unwrap();
    let plant = mimo_plant();
    let run = |ctrl: SelfTuningConfig| {
        let cl = ClosedLoopConfig::new(ctrl, matrices(&plant, 6)).unwrap();
        let mut st = cl.new_state();
        let n = 20_000;
        let a0 = test_noise(21, 3 * n);
        let mut peak = 0.0f64;
        let mut w_peak = 0.0f64;
        for k in 0..n {
            cl.step(&mut st, &a0[3 * k..3 * k + 3], None, None);
            peak = peak.max(st.u().iter().fold(0.0, |m, v| m.max(v.abs())));
            let w2: f64 = st.controller().weights().iter().map(|w| w * w).sum();
            w_peak = w_peak.max(w2.sqrt());
            assert!(st.u().iter().all(|v| v.is_finite()), "k = {k}");
        }
        (peak, w_peak, st)
    };
    let (_, w_off, _) = run(off);
    let (peak, w_on, st) = run(on);
    let counts = st.controller().guard().counts();
    assert!(counts[5] > 0, "rolled back: {counts:?}");
    assert!(
        w_off > 1e3 * w_on.max(1e-3) || !w_off.is_finite(),
        "{w_off} vs {w_on}"
    );
    assert!(peak < 1e3, "{peak}");
    assert_eq!(
        st.controller().faults_latched() & (flags::DIVERGED | flags::ROLLED_BACK),
        flags::DIVERGED | flags::ROLLED_BACK
    );
}

#[test]
fn weight_norm_bound_rolls_back() {
    let c = guarded(GuardConfig {
        w_norm_max: 0.5,
        snapshot_every: 16,
        ..GuardConfig::default()
    });
    let mut s = c.new_state();
    let w0: Vec<f64> = test_noise(4, 12).iter().map(|v| 0.1 * v).collect();
    s.set_weights(&w0).unwrap();
    let mut u = [0.0; 2];
    let mut rolled = false;
    for k in 0..20_000 {
        // Large, correlated inputs drive the weights far.
        let (a0, a1) = frame(k);
        c.step(
            &mut s,
            &a0,
            &[a1[0] + 5.0 * a0[0], a1[1] - 5.0 * a0[1]],
            &mut u,
        );
        let norm: f64 = s.weights().iter().map(|w| w * w).sum::<f64>().sqrt();
        assert!(norm <= 0.5, "k = {k}: {norm}");
        if s.faults() & flags::ROLLED_BACK != 0 {
            rolled = true;
            assert_eq!(s.weights(), s.guard().last_good_weights());
        }
    }
    assert!(rolled);
}

/// The closed loop with every kind of injected fault against its parts: the guarded
/// controller fed the measured signals reproduces `u` and `w`, a dense plant fed `[a0; u]`
/// reproduces `a1`, for NaN bursts, a stuck `a1` sensor (override), a stuck `a0` sensor and
/// actuator saturation (where the loop is solved with the clamped channels fixed).
#[test]
fn faulted_closed_loop_matches_controller_step_and_dense_plant() {
    let n = 3000;
    let (a0, n0, n1) = (
        test_noise(31, 3 * n),
        test_noise(32, 3 * n)
            .iter()
            .map(|v| 0.1 * v)
            .collect::<Vec<_>>(),
        test_noise(33, 2 * n)
            .iter()
            .map(|v| 0.1 * v)
            .collect::<Vec<_>>(),
    );
    // Channel-major copies for `run_with`.
    let cm = |x: &[f64], ch: usize| -> Vec<f64> {
        (0..ch * n).map(|i| x[(i % n) * ch + i / n]).collect()
    };
    #[derive(Debug, Clone, Copy)]
    enum Case {
        NanBursts,
        StuckA1,
        StuckA0,
        Saturation,
    }
    for case in [
        Case::NanBursts,
        Case::StuckA1,
        Case::StuckA0,
        Case::Saturation,
    ] {
        let mut g = GuardConfig {
            recover_after: 16,
            ..GuardConfig::default()
        };
        if let Case::Saturation = case {
            g.u_max = vec![0.4, 0.3];
        }
        let ctrl = guarded(g);
        let plant = mimo_plant();
        let cl = ClosedLoopConfig::new(ctrl.clone(), matrices(&plant, 6)).unwrap();
        let dense = StateSpace::new(6, 5, 2, &plant[0], &plant[1], &plant[2], &plant[3]).unwrap();
        let (mut cst, mut ost, mut dst) = (cl.new_state(), ctrl.new_state(), dense.new_state());
        let w0: Vec<f64> = test_noise(15, 12).iter().map(|v| 0.3 * v).collect();
        cst.controller_mut().set_weights(&w0).unwrap();
        ost.set_weights(&w0).unwrap();
        let (mut n0i, mut n1i) = (cm(&n0, 3), cm(&n1, 2));
        let (mut o0, mut o1) = (vec![f64::NAN; 3 * n], vec![f64::NAN; 2 * n]);
        for k in 0..n {
            let burst = (500..520).contains(&k) || (1500..1503).contains(&k);
            match case {
                Case::NanBursts if burst && k % 2 == 0 => n1i[n + k] = f64::NAN,
                Case::NanBursts if burst => n0i[k] = f64::INFINITY,
                Case::StuckA1 if (1000..1600).contains(&k) => o1[k] = 0.123,
                Case::StuckA0 if (1000..1600).contains(&k) => o0[2 * n + k] = -0.2,
                _ => {}
            }
        }
        let (mut j, mut w_hist, mut u_rec, mut a1m_rec, mut masks) = (
            vec![0.0; n],
            vec![],
            vec![0.0; 2 * n],
            vec![0.0; 2 * n],
            vec![0u32; n],
        );
        let mut peak = [0.0; 2];
        let stats = cl
            .run_with(
                &mut cst,
                &cm(&a0, 3),
                &Injection {
                    n0: Some(&n0i),
                    n1: Some(&n1i),
                    a0_override: Some(&o0),
                    a1_override: Some(&o1),
                },
                &mut j,
                &mut w_hist,
                0,
                &mut Record {
                    u: Some(&mut u_rec),
                    a1m: Some(&mut a1m_rec),
                    faults: Some(&mut masks),
                    u_max_abs: Some(&mut peak),
                },
            )
            .unwrap();
        assert_eq!(stats.nonfinite_u, 0);
        // Replay sample by sample through the parts.
        let (mut u, mut y) = ([0.0; 2], [0.0; 2]);
        let mut a1_prev_true = [0.0; 2];
        let _ = &mut a1_prev_true;
        for k in 0..n {
            let a0k = &a0[3 * k..3 * k + 3];
            let a0m: Vec<f64> = (0..3)
                .map(|c| {
                    let o = o0[c * n + k];
                    if o.is_finite() {
                        o
                    } else {
                        a0k[c] + n0i[c * n + k]
                    }
                })
                .collect();
            let a1m = [a1m_rec[k], a1m_rec[n + k]];
            let uk = [u_rec[k], u_rec[n + k]];
            ctrl.step(&mut ost, &a0m, &a1m, &mut u);
            assert_close(&uk, &u, 1e-10);
            assert_eq!(masks[k], ost.faults(), "{case:?} k = {k} u {uk:?} {u:?}");
            let input = [a0k, &uk[..]].concat();
            dense.process(&mut dst, &input, &mut y);
            // The measured a1 is the true one plus noise, unless overridden or non-finite.
            for c in 0..2 {
                let (o, nn) = (o1[c * n + k], n1i[c * n + k]);
                if o.is_finite() {
                    assert_eq!(a1m[c], o);
                } else if nn.is_finite() {
                    assert!(
                        (a1m[c] - (y[c] + nn)).abs() <= 1e-10 * (1.0 + y[c].abs()),
                        "{case:?} k = {k}"
                    );
                }
            }
            assert!(uk.iter().all(|v| v.is_finite()));
        }
        assert_close(cst.controller().weights(), ost.weights(), 1e-10);
        let latched = cst.controller().faults_latched();
        match case {
            Case::NanBursts => {
                assert_eq!(latched & flags::NONFINITE_INPUT, flags::NONFINITE_INPUT);
                assert_eq!(cst.controller().guard().counts()[7], 23);
            }
            Case::Saturation => {
                assert_ne!(latched & flags::SATURATED, 0);
                assert!(peak[0] <= 0.4 && peak[1] <= 0.3, "{peak:?}");
                assert!(peak[0] == 0.4 || peak[1] == 0.3, "{peak:?}");
            }
            Case::StuckA1 | Case::StuckA0 => assert_eq!(latched & !flags::RECOVERING, 0),
        }
    }
}

#[test]
fn swapped_plant_keeps_the_states() {
    let ctrl = mimo().build().unwrap();
    let plant = mimo_plant();
    let cl = ClosedLoopConfig::new(ctrl, matrices(&plant, 6)).unwrap();
    let mut other = plant.clone();
    other[3].iter_mut().for_each(|v| *v *= 1.3);
    let cl2 = cl.with_plant(matrices(&other, 6)).unwrap();
    let mut st = cl.new_state();
    for k in 0..100 {
        let (a0, _) = frame(k);
        cl.step(&mut st, &a0, None, None);
    }
    let w = st.controller().weights().to_vec();
    let (a0, _) = frame(100);
    cl2.step(&mut st, &a0, None, None);
    assert_ne!(st.controller().weights(), &w[..]);
    let short = [
        modal_a(11, 4),
        test_noise(12, 20),
        test_noise(13, 8),
        test_noise(14, 10),
    ];
    assert!(cl.with_plant(matrices(&short, 4)).is_err());
}

/// Coefficients so large that the filtered error overflows: J would be infinite. That is a
/// non-finite output of the update: flagged, the filters reset, the weights rolled back, and
/// `u` stays finite.
#[test]
fn overflowing_cost_is_a_fault_not_an_infinity() {
    let mut o = mimo();
    for v in &mut o.mix[3] {
        *v *= 1e300;
    }
    let c = o.build().unwrap();
    let mut s = c.new_state();
    let mut u = [0.0; 2];
    let mut flagged = 0;
    for k in 0..200 {
        let (a0, a1) = frame(k);
        let j = c.step(&mut s, &a0, &a1, &mut u);
        assert!(j.is_finite(), "k = {k}: J = {j}");
        assert!(u.iter().all(|v| v.is_finite()), "k = {k}");
        if s.faults() & flags::NONFINITE_OUTPUT != 0 {
            flagged += 1;
            assert_ne!(s.faults() & flags::ROLLED_BACK, 0);
        }
    }
    assert!(flagged > 0, "the overflow was flagged");
    assert!(s.weights().iter().all(|w| w.is_finite()));
}

/// Fault bits of a fresh controller guarded by `g` over `frames` (OR of every sample's),
/// with the outputs of the last sample.
fn run_frames(g: GuardConfig, w: &[f64], frames: &[([f64; 3], [f64; 2])]) -> (u32, [f64; 2]) {
    let c = guarded(g);
    let mut s = c.new_state();
    s.set_weights(w).unwrap();
    let (mut bits, mut u) = (0, [0.0; 2]);
    for (a0, a1) in frames {
        c.step(&mut s, a0, a1, &mut u);
        bits |= s.faults();
    }
    (bits, u)
}

/// `a0_max` and `a1_max` bound `|a|` inclusively: a sample of either sign exactly at the
/// limit is good, the next float above it is out of range.
#[test]
fn input_limits_hold_at_the_boundary() {
    let (l0, l1) = (2.5, 0.75);
    let g = GuardConfig {
        a0_max: l0,
        a1_max: l1,
        ..GuardConfig::default()
    };
    let w = test_noise(3, 12);
    let at = [([l0, -l0, 0.1], [0.1, 0.2]), ([0.3, 0.1, -0.2], [-l1, l1])];
    let (bits, _) = run_frames(g.clone(), &w, &at);
    assert_eq!(bits & flags::OUT_OF_RANGE, 0, "{bits:#x}");
    for (a0, a1) in [
        ([l0.next_up(), 0.0, 0.1], [0.1, 0.2]),
        ([0.0, -l0.next_up(), 0.1], [0.1, 0.2]),
        ([0.3, 0.1, -0.2], [l1.next_up(), 0.0]),
        ([0.3, 0.1, -0.2], [0.0, -l1.next_up()]),
    ] {
        let (bits, _) = run_frames(g.clone(), &w, &[(a0, a1)]);
        assert_ne!(bits & flags::OUT_OF_RANGE, 0, "{a0:?} {a1:?}: {bits:#x}");
    }
}

/// `u_max` clamps to `|u_i| <= u_max[i]`: with the limit at the largest `|u_i|` of an
/// unlimited run, every output passes unchanged and none is saturated; with the limit one
/// float below it, the run is the same up to that sample, where the output is clamped to
/// the limit and saturated (either actuator).
#[test]
fn output_limit_holds_at_the_boundary() {
    let w = test_noise(3, 12);
    let frames: Vec<_> = (0..8).map(frame).collect();
    let run = |g: GuardConfig| {
        let c = guarded(g);
        let mut s = c.new_state();
        s.set_weights(&w).unwrap();
        let mut u = [0.0; 2];
        frames
            .iter()
            .map(|(a0, a1)| {
                c.step(&mut s, a0, a1, &mut u);
                (u, s.faults())
            })
            .collect::<Vec<_>>()
    };
    let free = run(GuardConfig::default());
    let limit = |m: [f64; 2]| GuardConfig {
        u_max: m.to_vec(),
        ..GuardConfig::default()
    };
    let peak = |i: usize| {
        (0..free.len())
            .max_by(|&a, &b| free[a].0[i].abs().total_cmp(&free[b].0[i].abs()))
            .unwrap()
    };
    let m = [free[peak(0)].0[0].abs(), free[peak(1)].0[1].abs()];
    assert!(m.iter().all(|&v| v > 1e-3), "{m:?}");
    let at = run(limit(m));
    for (k, ((u, bits), (u_free, _))) in at.iter().zip(&free).enumerate() {
        assert_eq!(u, u_free, "at {k}");
        assert_eq!(bits & flags::SATURATED, 0, "at {k}: {bits:#x}");
    }
    for i in 0..2 {
        let mut lim = [f64::INFINITY; 2];
        lim[i] = m[i].next_down();
        let k = peak(i);
        let below = run(limit(lim));
        for q in 0..k {
            assert_eq!(below[q], free[q], "actuator {i} at {q}");
        }
        assert_ne!(below[k].1 & flags::SATURATED, 0, "actuator {i} at {k}");
        assert_eq!(below[k].0[i], lim[i].copysign(free[k].0[i]), "actuator {i}");
    }
}

/// `w_norm_max` bounds `||w||` inclusively: weights of norm exactly 0.625 (dyadic, so the
/// norm is exact in any arithmetic; `a0 = 0` keeps the regressor zero and the weights where
/// they are while the update runs) do not trip it at 0.625, and do one float below.
#[test]
fn weight_norm_limit_holds_at_the_boundary() {
    let mut w = vec![0.0; 12];
    w[1] = 0.375;
    w[7] = -0.5;
    let frames: Vec<_> = (0..16).map(|k| ([0.0; 3], frame(k).1)).collect();
    let g = |m: f64| GuardConfig {
        w_norm_max: m,
        ..GuardConfig::default()
    };
    let (bits, _) = run_frames(g(0.625), &w, &frames);
    assert_eq!(
        bits & (flags::DIVERGED | flags::ROLLED_BACK),
        0,
        "{bits:#x}"
    );
    let (bits, _) = run_frames(g(0.625f64.next_down()), &w, &frames);
    assert_ne!(bits & flags::DIVERGED, 0, "{bits:#x}");
}

/// A NaN in the true floor motion is refused before the run, naming its channel and sample:
/// it would poison the plant, which no guard protects. The state is left as it was.
#[test]
fn non_finite_floor_motion_is_refused_before_the_run() {
    let cl = ClosedLoopConfig::new(mimo().build().unwrap(), matrices(&mimo_plant(), 6)).unwrap();
    let n = 50;
    let mut a0 = test_noise(21, cl.n_floor() * n);
    a0[n + 7] = f64::NAN;
    let mut st = cl.new_state();
    let before = st.clone();
    let (mut j, mut w) = (vec![0.0; n], Vec::new());
    let e = cl
        .run(&mut st, &a0, None, None, &mut j, &mut w, 0)
        .unwrap_err();
    assert_eq!(
        e,
        ConfigError::NonFiniteSample {
            what: "a0",
            channel: 1,
            sample: 7
        }
    );
    assert!(e.to_string().starts_with("a0[1, 7] is not finite"), "{e}");
    assert_eq!(st.controller().weights(), before.controller().weights());
    assert_eq!(st.controller().guard().samples(), 0);
}
