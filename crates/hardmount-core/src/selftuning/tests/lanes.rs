//! K lanes against K single closed loops: every lane must be the run of
//! `ClosedLoopConfig` with its plant and the signals of its seed.

use super::*;
use crate::excitation::LoopExcitation;
use crate::selftuning::lanes::{LanesConfig, LanesForm, LANES};
use crate::simd::{detected, KernelPath};
use crate::{ClosedLoopConfig, Controller, GuardConfig};

/// `mimo_plant` with lane `i`'s coefficients moved off nominal (same structure and sizes).
fn perturbed(i: usize) -> [Vec<f64>; 4] {
    let [a, b, c, d] = mimo_plant();
    let f = 1.0 + 0.07 * i as f64;
    let r = test_noise(100 + i as u64, a.len());
    // Scale each 2x2 rotation block's radius a little: still block diagonal and stable.
    let a = a
        .iter()
        .enumerate()
        .map(|(k, v)| v * (1.0 - 0.05 * r[k].abs()).min(1.0) * if k % 7 == 0 { 0.98 } else { 1.0 })
        .collect();
    [
        a,
        b.iter().map(|v| v * f).collect(),
        c.iter().map(|v| v / f.sqrt()).collect(),
        d.iter().map(|v| v * (2.0 - f)).collect(),
    ]
}

/// `perturbed(i)` reading `n_taps` delay-line taps too: lane `i`'s own coefficients for them
/// in the tap columns of `B` and `D` (plant inputs `[a0 (3); taps; u (2)]`).
fn lagged(i: usize, n_taps: usize) -> [Vec<f64>; 4] {
    let [a, b, c, d] = perturbed(i);
    let (nr, p) = (3, 5);
    let widen = |m: &[f64], rows: usize, seed: u64, scale: f64| -> Vec<f64> {
        let r = test_noise(seed, rows * n_taps);
        m.chunks_exact(p)
            .enumerate()
            .flat_map(|(row, v)| {
                let taps = r[row * n_taps..(row + 1) * n_taps]
                    .iter()
                    .map(move |x| scale * x);
                v[..nr]
                    .iter()
                    .copied()
                    .chain(taps)
                    .chain(v[nr..].iter().copied())
            })
            .collect()
    };
    let (b, d) = (
        widen(&b, 6, 300 + i as u64, 0.2),
        widen(&d, 2, 400 + i as u64, 0.1),
    );
    [a, b, c, d]
}

fn controller(guard: GuardConfig, w0: Option<&[f64]>) -> Controller {
    Controller::new(mimo().spec(), guard, w0, None).unwrap()
}

/// The single loop of lane `i`: its plant, the signals of its seed, J and the snapshots.
#[allow(clippy::too_many_arguments)]
fn single(
    ctl: &Controller,
    plant: &[Vec<f64>; 4],
    lags: &[usize],
    seed: u64,
    sigmas: [f64; 3],
    n: usize,
    dec: usize,
    nudge: bool,
) -> (Vec<f64>, Vec<f64>, u32) {
    let cl =
        ClosedLoopConfig::with_lags(ctl.config().clone(), matrices(plant, n_states(plant)), lags)
            .unwrap();
    let mut st = cl.state_from(ctl.state()).unwrap();
    let c = ctl.config();
    let mut ex = LoopExcitation::new(c.n_ref(), c.n_sens(), sigmas, seed, None).unwrap();
    let mut a0 = vec![0.0; c.n_ref() * n];
    ex.a0.fill(&mut a0, n).unwrap();
    if nudge {
        a0.iter_mut().for_each(|v| *v = v.next_up());
    }
    let noise = |e: &mut Option<crate::excitation::Excitation>, ch: usize| {
        e.as_mut().map(|e| {
            let mut x = vec![0.0; ch * n];
            e.fill(&mut x, n).unwrap();
            x
        })
    };
    let n0 = noise(&mut ex.n0, c.n_ref());
    let n1 = noise(&mut ex.n1, c.n_sens());
    let mut j = vec![0.0; n];
    let mut w = vec![0.0; n_snapshots(n, dec) * c.n_weights()];
    cl.run(
        &mut st,
        &a0,
        n0.as_deref(),
        n1.as_deref(),
        &mut j,
        &mut w,
        dec,
    )
    .unwrap();
    (j, w, st.controller().faults_latched())
}

/// Within what one rounding unit does, against the series' own scale. The lanes run the
/// single loop's algorithm, but not the order of additions of its plant's kernels (panel sums
/// in two accumulators), so they differ from it as a loop whose input moved by rounding
/// does: the tolerance is 100 times what one unit in a0 does to the single loop itself
/// (`moved`: that run; `b` itself for the fixed 1e-12 of a plain loop across kernel paths),
/// measured, or 1e-12 of the scale where that is larger; and it must
/// stay at rounding level, 1e-6 of the scale (a clamp or an RLS recursion amplifies one unit
/// far more than a plain loop, 1e-14 or so). A weight crossing zero is compared against the
/// size of the weights, not its own.
fn close(a: &[f64], b: &[f64], moved: &[f64], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}");
    let scale = a.iter().chain(b).fold(1e-300_f64, |m, x| m.max(x.abs()));
    let ulp_effect = b
        .iter()
        .zip(moved)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    assert!(
        ulp_effect <= 1e-6 * scale,
        "{what}: one unit in a0 moves it by {ulp_effect:e}"
    );
    let tol = (100.0 * ulp_effect).max(1e-12 * scale);
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol,
            "{what}[{i}]: {x} vs {y} (scale {scale}, tolerance {tol:e})"
        );
    }
}

/// Run K lanes in `chunks` calls and compare each with its single loop.
fn check<const L: usize>(
    ctl: &Controller,
    k: usize,
    sigmas: [f64; 3],
    n: usize,
    chunks: usize,
) -> Vec<u32> {
    check_lagged::<L>(ctl, k, sigmas, n, chunks, &[])
}

/// [`check`] with the plants of [`lagged`] on the delay lines `lags` (flat `[input, lag]`).
fn check_lagged<const L: usize>(
    ctl: &Controller,
    k: usize,
    sigmas: [f64; 3],
    n: usize,
    chunks: usize,
    lags: &[usize],
) -> Vec<u32> {
    let plants: Vec<_> = (0..k).map(|i| lagged(i, lags.len() / 2)).collect();
    check_plants::<L>(ctl, &plants, sigmas, n, chunks, lags)
}

/// The states of a plant from its `A` (`n x n`).
fn n_states(plant: &[Vec<f64>; 4]) -> usize {
    (0..=plant[0].len())
        .find(|n| n * n == plant[0].len())
        .unwrap()
}

/// [`check`] for the given plants, one per lane, on the delay lines `lags`.
fn check_plants<const L: usize>(
    ctl: &Controller,
    plants: &[[Vec<f64>; 4]],
    sigmas: [f64; 3],
    n: usize,
    chunks: usize,
    lags: &[usize],
) -> Vec<u32> {
    let k = plants.len();
    let views: Vec<_> = plants.iter().map(|p| matrices(p, n_states(p))).collect();
    let seeds: Vec<u64> = (0..k as u64).map(|i| 1000 + 17 * i).collect();
    let dec = 8;
    let run = |nudge: bool| -> Vec<_> {
        (0..k)
            .map(|i| single(ctl, &plants[i], lags, seeds[i], sigmas, n, dec, nudge))
            .collect()
    };
    let (singles, nudged) = (run(false), run(true));
    // Every form that runs this controller: the paper's also runs per lane.
    let forms: &[LanesForm] = match LanesForm::best(ctl) {
        LanesForm::Vector => &[LanesForm::Vector, LanesForm::PerLane],
        LanesForm::PerLane => &[LanesForm::PerLane],
    };
    for &form in forms {
        let lanes = LanesConfig::<L>::with_form(ctl, &views, lags, form).unwrap();
        assert_eq!(lanes.form(), form);
        let mut st = lanes.new_state(&seeds, sigmas, None).unwrap();
        let nw = lanes.n_weights();
        let m = n / chunks;
        let mut j = vec![vec![]; k];
        let mut w = vec![vec![]; k];
        for _ in 0..chunks {
            let mut jc = vec![0.0; k * m];
            let mut wc = vec![0.0; k * n_snapshots(m, dec) * nw];
            lanes.run(&mut st, &mut jc, &mut wc, m, dec).unwrap();
            for i in 0..k {
                j[i].extend_from_slice(&jc[i * m..(i + 1) * m]);
                let s = n_snapshots(m, dec) * nw;
                w[i].extend_from_slice(&wc[i * s..(i + 1) * s]);
            }
        }
        let name = form.name();
        for (i, ((js, ws, faults), (jm, wm, _))) in singles.iter().zip(&nudged).enumerate() {
            close(&j[i], js, jm, &format!("{name} lane {i} J"));
            close(&w[i], ws, wm, &format!("{name} lane {i} w_hist"));
            close(
                &lanes.weights(&st, i),
                &ws[ws.len() - nw..],
                &wm[wm.len() - nw..],
                &format!("{name} lane {i} w"),
            );
            assert_eq!(
                lanes.guard_state(&st, i).latched(),
                *faults,
                "{name} lane {i} faults"
            );
        }
    }
    singles.into_iter().map(|(_, _, f)| f).collect()
}

#[test]
fn every_lane_is_its_single_loop() {
    let ctl = controller(GuardConfig::default(), None);
    // K = 6: one full group of 4 and a padded one; noises on both measurements.
    let faults = check::<4>(&ctl, 6, [1.0, 0.05, 0.02], 3000, 3);
    assert!(faults.iter().all(|&f| f == 0), "{faults:?}");
    // Eight lanes per group, K = 3 (one padded group), white floor motion only.
    check::<8>(&ctl, 3, [1.0, 0.0, 0.0], 2000, 1);
}

/// Lane `i`'s plant with a triple pole at `0.8 + 0.03 i` on three more states: a Jordan
/// chain below the diagonal fed by the last 2x2 block (`A[6, 5]`) in even lanes; in odd
/// ones the states in reverse order, the chain above the diagonal, feeding that block
/// (`A[5, 6]`).
fn chained(i: usize) -> [Vec<f64>; 4] {
    let [a6, b6, c6, d] = perturbed(i);
    let (n6, p, q) = (6, 5, 2);
    let n = n6 + 3;
    let (bj, cj) = (
        test_noise(200 + i as u64, 3 * p),
        test_noise(300 + i as u64, q * 3),
    );
    let mut a = vec![0.0; n * n];
    let (mut b, mut c) = (vec![0.0; n * p], vec![0.0; q * n]);
    for r in 0..n6 {
        a[r * n..r * n + n6].copy_from_slice(&a6[r * n6..(r + 1) * n6]);
        b[r * p..(r + 1) * p].copy_from_slice(&b6[r * p..(r + 1) * p]);
    }
    let pole = 0.8 + 0.03 * i as f64;
    // chain position m (0 first, fed by the input) on state st(m)
    let st = |m: usize| {
        if i.is_multiple_of(2) {
            n6 + m
        } else {
            n - 1 - m
        }
    };
    for m in 0..3 {
        a[st(m) * n + st(m)] = pole;
        if m > 0 {
            a[st(m) * n + st(m - 1)] = 1.0;
        }
        b[st(m) * p..(st(m) + 1) * p].copy_from_slice(&bj[m * p..(m + 1) * p]);
    }
    if i.is_multiple_of(2) {
        a[n6 * n + n6 - 1] = 0.3;
    } else {
        a[(n6 - 1) * n + n6] = 0.003; // the chain's end is large: a weak feed
    }
    for r in 0..q {
        c[r * n..r * n + n6].copy_from_slice(&c6[r * n6..(r + 1) * n6]);
        for m in 0..3 {
            // scaled so that the triple pole (a gain near 1 / (1 - pole)^3) leaves the loop
            // unfaulted and adapting
            c[r * n + n6 + m] = 0.005 * cj[r * 3 + m];
        }
    }
    [a, b, c, d]
}

#[test]
fn chained_lanes_are_their_single_loops() {
    // The lanes' own tridiagonal sweep on chains coupled below and above the diagonal.
    let ctl = controller(GuardConfig::default(), None);
    let plants: Vec<_> = (0..5).map(chained).collect();
    let faults = check_plants::<4>(&ctl, &plants, [1.0, 0.05, 0.02], 2000, 2, &[]);
    assert!(faults.iter().all(|&f| f == 0), "{faults:?}");
    // and on the scalar path against the dispatched one
    let views: Vec<_> = plants.iter().map(|p| matrices(p, n_states(p))).collect();
    let lanes = LanesConfig::<4>::new(&ctl, &views).unwrap();
    let (n, dec) = (1000, 50);
    let run = |path| {
        let mut st = lanes
            .new_state(&[3, 4, 5, 6, 7], [1.0, 0.05, 0.02], None)
            .unwrap();
        let mut j = vec![0.0; 5 * n];
        let mut w = vec![0.0; 5 * n_snapshots(n, dec) * lanes.n_weights()];
        lanes.run_on(path, &mut st, &mut j, &mut w, n, dec).unwrap();
        (j, w)
    };
    let ((js, ws), (jd, wd)) = (run(KernelPath::Scalar), run(detected()));
    close(&jd, &js, &js, "J across paths");
    close(&wd, &ws, &ws, "w across paths");
}

#[test]
fn lanes_with_delay_lines_are_their_single_loops() {
    // Taps on a0 and on u (lags 1 to 9, one input tapped twice), the ring wrapping many times
    // over and across chunk boundaries; K = 6 pads the second group of 4. The lags change
    // the run: the same plants with their tap columns and no delay lines are other loops.
    let lags = [0, 2, 4, 1, 2, 9, 3, 1, 0, 5];
    let ctl = controller(GuardConfig::default(), None);
    let faults = check_lagged::<4>(&ctl, 6, [1.0, 0.05, 0.02], 3000, 3, &lags);
    assert!(faults.iter().all(|&f| f == 0), "{faults:?}");
    check_lagged::<LANES>(&ctl, 3, [1.0, 0.0, 0.0], 2000, 1, &lags);
    let plant = lagged(0, lags.len() / 2);
    let with = single(&ctl, &plant, &lags, 1000, [1.0, 0.0, 0.0], 500, 8, false).0;
    let shifted = single(
        &ctl,
        &plant,
        &[0, 1, 4, 1, 2, 9, 3, 1, 0, 5],
        1000,
        [1.0, 0.0, 0.0],
        500,
        8,
        false,
    )
    .0;
    assert!(with
        .iter()
        .zip(&shifted)
        .any(|(a, b)| (a - b).abs() > 1e-6 * a.abs().max(1e-300)));
}

#[test]
fn lanes_agree_across_kernel_paths() {
    // The dispatched path fuses its multiply-adds, the scalar path does not: the same run
    // on both agrees to rounding, and within a path it is bitwise reproducible.
    let ctl = controller(GuardConfig::default(), None);
    let plants: Vec<_> = (0..5).map(perturbed).collect();
    let views: Vec<_> = plants.iter().map(|p| matrices(p, 6)).collect();
    let lanes = LanesConfig::<4>::new(&ctl, &views).unwrap();
    let (n, dec) = (2000, 50);
    let nw = lanes.n_weights();
    let run = |path| {
        let mut st = lanes
            .new_state(&[3, 4, 5, 6, 7], [1.0, 0.05, 0.02], None)
            .unwrap();
        let mut j = vec![0.0; 5 * n];
        let mut w = vec![0.0; 5 * n_snapshots(n, dec) * nw];
        lanes.run_on(path, &mut st, &mut j, &mut w, n, dec).unwrap();
        (j, w)
    };
    let (js, ws) = run(KernelPath::Scalar);
    let (jd, wd) = run(detected());
    close(&jd, &js, &js, "J across paths");
    close(&wd, &ws, &ws, "w across paths");
    assert_eq!(run(detected()), (jd, wd), "bitwise within a path");
    if detected() != KernelPath::Scalar {
        assert_ne!(js, run(detected()).0, "the dispatched path is not fused");
    }
}

#[test]
fn group_width_does_not_change_a_lane() {
    // Groups of 4 and of 8 (the bindings' width): per lane the same operations, so the same
    // numbers bitwise on one path; K = 5 pads the last group of either.
    fn run<const L: usize>(
        ctl: &Controller,
        views: &[SsMatrices<'_>],
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let (n, dec) = (1500, 30);
        let lanes = LanesConfig::<L>::new(ctl, views).unwrap();
        let mut st = lanes
            .new_state(&[11, 12, 13, 14, 15], [1.0, 0.05, 0.02], None)
            .unwrap();
        let nw = lanes.n_weights();
        let mut j = vec![0.0; 5 * n];
        let mut w = vec![0.0; 5 * n_snapshots(n, dec) * nw];
        lanes.run(&mut st, &mut j, &mut w, n, dec).unwrap();
        let last = (0..5).flat_map(|i| lanes.weights(&st, i)).collect();
        (j, w, last)
    }
    let ctl = controller(GuardConfig::default(), None);
    let plants: Vec<_> = (0..5).map(perturbed).collect();
    let views: Vec<_> = plants.iter().map(|p| matrices(p, 6)).collect();
    assert_eq!(run::<4>(&ctl, &views), run::<LANES>(&ctl, &views));
}

#[test]
fn lanes_start_from_the_controllers_weights_and_adapt_flag() {
    let w0: Vec<f64> = test_noise(5, 2 * 2 * 3).iter().map(|v| 0.1 * v).collect();
    let mut ctl = controller(GuardConfig::default(), Some(&w0));
    check::<4>(&ctl, 5, [1.0, 0.0, 0.01], 1504, 1);
    ctl.state_mut().freeze();
    let plants: Vec<_> = (0..2).map(perturbed).collect();
    let views: Vec<_> = plants.iter().map(|p| matrices(p, 6)).collect();
    let lanes = LanesConfig::<4>::new(&ctl, &views).unwrap();
    let mut st = lanes.new_state(&[1, 2], [1.0, 0.0, 0.0], None).unwrap();
    let mut j = vec![0.0; 2 * 500];
    lanes.run(&mut st, &mut j, &mut [], 500, 0).unwrap();
    assert_eq!(lanes.weights(&st, 1), w0, "frozen weights move");
    check::<4>(&ctl, 2, [1.0, 0.0, 0.0], 800, 1);
}

#[test]
fn guard_paths_per_lane_match() {
    // Tight sensor ranges: some samples of some lanes are bad (a0 or a1 out of range), so
    // lanes hold, ramp and resume on their own while the others adapt; a1 out of range for
    // cost_window / 4 frames in a row is a runaway, rolled back and the step halved, on a
    // lane as in its single loop.
    let guard = GuardConfig {
        a0_max: 2.6,
        a1_max: 3.0,
        resume_samples: 24,
        recover_after: 16,
        ramp_samples: 50,
        snapshot_every: 256,
        cost_window: 32,
        ..GuardConfig::default()
    };
    let ctl = controller(guard, None);
    let faults = check::<4>(&ctl, 7, [1.0, 0.0, 0.3], 4000, 2);
    let out = flags::OUT_OF_RANGE | flags::HOLDING;
    assert!(faults.iter().all(|f| f & out == out), "{faults:?}");
    assert!(
        faults.iter().any(|f| f & flags::ROLLED_BACK != 0),
        "{faults:?}"
    );
}

/// Every basis with every update algorithm, and actuator limits: the lanes run the single
/// loop's controller, so each lane is its single loop whatever the controller is.
#[test]
fn every_basis_and_update_runs_in_lanes_as_its_single_loop() {
    use super::basis::BasisSpec;
    use super::hybrid::HybridSpec;
    use super::kautz::KautzSpec;
    use super::laguerre::LaguerreSpec;
    use super::tapped_delay::TappedDelaySpec;
    use super::update::UpdateSpec;
    let base = mimo().spec();
    let UpdateSpec::FeLms(felms) = &base.update else {
        unreachable!()
    };
    let sec = mimo_sec();
    let bases = [
        base.basis.clone(),
        BasisSpec::TappedDelay(TappedDelaySpec { taps: 6 }),
        BasisSpec::Laguerre(LaguerreSpec {
            pole: 0.8,
            order: 3,
        }),
        BasisSpec::Kautz(KautzSpec {
            poles: vec![[0.9 * 0.3f64.cos(), 0.9 * 0.3f64.sin()]],
        }),
    ];
    let updates = [
        base.update.clone(),
        UpdateSpec::FxLms(sec.clone()),
        UpdateSpec::Hybrid(HybridSpec {
            outer: felms.clone(),
            inner: sec.clone(),
        }),
        mimo_rls(6, 0.999).update,
    ];
    let mut ran = 0;
    for (bi, basis) in bases.iter().enumerate() {
        for (ui, update) in updates.iter().enumerate() {
            let spec = ControllerSpec {
                basis: basis.clone(),
                update: update.clone(),
                mu_bar: if ui == 3 { 1.0 } else { base.mu_bar },
                ..base.clone()
            };
            // Actuator limits on every other pair: lanes clamp and re-solve as the loop does.
            let limited = (bi + ui) % 2 == 1;
            let guard = GuardConfig {
                u_max: if limited { vec![0.4, 0.3] } else { vec![] },
                ..GuardConfig::default()
            };
            let ctl = Controller::new(spec, guard, None, None).unwrap();
            let faults = check::<4>(&ctl, 5, [1.0, 0.05, 0.05], 640, 2);
            if limited {
                assert!(
                    faults.iter().any(|f| f & flags::SATURATED != 0),
                    "basis {bi}, update {ui}: no lane reached its limits ({faults:?})"
                );
            }
            ran += 1;
        }
    }
    assert_eq!(ran, 16);
}

#[test]
fn builder_refuses_what_lanes_cannot_run() {
    let ctl = controller(GuardConfig::default(), None);
    assert!(matches!(
        LanesConfig::<4>::new(&ctl, &[]).unwrap_err(),
        ConfigError::Empty { what: "plants" }
    ));
    let p = perturbed(0);
    // The vector form runs the paper's controller only; any controller runs per lane.
    let limited = controller(
        GuardConfig {
            u_max: vec![1.0, 2.0],
            ..GuardConfig::default()
        },
        None,
    );
    assert_eq!(LanesForm::best(&limited), LanesForm::PerLane);
    assert!(matches!(
        LanesConfig::<4>::with_form(&limited, &[matrices(&p, 6)], &[], LanesForm::Vector)
            .unwrap_err(),
        ConfigError::NotInForm { form: "vector", .. }
    ));
    let lanes = LanesConfig::<4>::new(&limited, &[matrices(&p, 6)]).unwrap();
    assert_eq!(lanes.form(), LanesForm::PerLane);
    let mut bad = perturbed(1);
    bad[0][2] = 0.3; // outside the 2x2 blocks
    assert!(matches!(
        LanesConfig::<4>::new(&ctl, &[matrices(&p, 6), matrices(&bad, 6)]).unwrap_err(),
        ConfigError::NotBlockDiagonal {
            what: "plant_a",
            ..
        }
    ));
    let wide = lagged(0, 2);
    for (lags, index) in [(&[0, 2, 5, 1][..], 2), (&[0, 0, 1, 3][..], 1)] {
        match LanesConfig::<4>::with_lags(&ctl, &[matrices(&wide, 6)], lags).unwrap_err() {
            ConfigError::OutOfRange {
                what: "plant_lags",
                index: i,
                ..
            } => assert_eq!(i, index, "{lags:?}"),
            other => panic!("{lags:?}: {other:?}"),
        }
    }
    // Two taps in plant_b's columns, one in plant_lags: the plant's sizes are refused.
    assert!(matches!(
        LanesConfig::<4>::with_lags(&ctl, &[matrices(&wide, 6)], &[0, 2]).unwrap_err(),
        ConfigError::Size {
            what: "plant_b",
            ..
        }
    ));
    let lanes = LanesConfig::<4>::new(&ctl, &[matrices(&p, 6)]).unwrap();
    assert!(lanes.new_state(&[1, 2], [1.0, 0.0, 0.0], None).is_err());
    let mut st = lanes.new_state(&[1], [1.0, 0.0, 0.0], None).unwrap();
    assert!(lanes.run(&mut st, &mut [0.0; 3], &mut [], 4, 0).is_err());
}

/// Every size a caller gives the lanes is checked against `Limits` before it is allocated
/// or run: a count that would overflow, wrap or exhaust memory is an error naming it.
#[test]
fn sizes_beyond_the_limits_are_refused() {
    use crate::container::{Limit, Limits};
    let l = Limits::DEFAULT;
    let ctl = controller(GuardConfig::default(), None);
    let p = perturbed(0);
    let too_large = |e: ConfigError, name: &str, field: Limit| match e {
        ConfigError::TooLarge { what, limit, .. } => assert_eq!((what, limit), (name, field)),
        other => panic!("{name}: {other:?}"),
    };
    // One lane too many: refused before any lane is built (the views are borrowed).
    let many = vec![matrices(&p, 6); l.max_lanes as usize + 1];
    match LanesConfig::<4>::new(&ctl, &many) {
        Err(e) => too_large(e, "plants", Limit::Lanes),
        Ok(_) => panic!("{} lanes built", many.len()),
    }
    // Lanes of a large RLS controller (about 1.05 Mi state values each, its P): every lane's
    // state together beyond max_values, refused before any lane's is made.
    let rls = Controller::new(mimo_rls(170, 0.999), GuardConfig::default(), None, None).unwrap();
    let per_lane = rls.spec().state_values(&l).unwrap();
    assert!(
        per_lane > 1 << 20 && per_lane < l.max_state_values,
        "{per_lane}"
    );
    let fits = (l.max_values / per_lane) as usize / 4 * 4;
    match LanesConfig::<4>::new(&rls, &many[..fits + 1]) {
        Err(e) => too_large(e, "the lanes' controller states", Limit::Values),
        Ok(_) => panic!("{} lanes of {per_lane} state values built", fits + 1),
    }
    let k = 3;
    let lanes = LanesConfig::<4>::new(&ctl, &many[..k]).unwrap();
    let nw = lanes.n_weights();
    assert_eq!(lanes.output_lens(100, 8), Ok((k * 100, k * 12 * nw)));
    assert_eq!(lanes.output_lens(100, 0), Ok((k * 100, 0)));
    for n in [1 << 61, 1 << 62, u64::MAX, l.max_samples + 1] {
        too_large(
            lanes.output_lens(n, 1).unwrap_err(),
            "n_samples",
            Limit::Samples,
        );
    }
    too_large(
        lanes.output_lens(10, l.max_samples + 1).unwrap_err(),
        "decimate",
        Limit::Samples,
    );
    // Within the samples, the weight snapshots of every sample are beyond the values.
    too_large(
        lanes.output_lens(l.max_samples, 1).unwrap_err(),
        "J and w_hist",
        Limit::Values,
    );
    // A run asked for a size that would have wrapped refuses it, it does not index past
    // its outputs.
    let mut st = lanes.new_state(&[1, 2, 3], [1.0, 0.0, 0.0], None).unwrap();
    let n = usize::MAX / k + 2; // k * n wraps to a small number
    assert!(lanes.run(&mut st, &mut [0.0; 8], &mut [], n, 0).is_err());
    let msg = lanes.output_lens(1 << 61, 64).unwrap_err().to_string();
    assert!(
        msg.contains("n_samples is 2305843009213693952")
            && msg.contains(&format!("limit of {}", l.max_samples))
            && msg.contains("Limits::max_samples")
            && !msg.contains('\n'),
        "{msg}"
    );
}
