//! The hot path allocates nothing: a counting global allocator around controller steps and
//! closed-loop runs.

use std::{
    alloc::{GlobalAlloc, Layout, System},
    cell::Cell,
};

use hardmount_core::selftuning::{
    basis::BasisSpec, fxlms::FxLmsSpec, guard::flags, kautz::KautzSpec, laguerre::LaguerreSpec,
    lanes::LanesConfig, tapped_delay::TappedDelaySpec, update::UpdateSpec,
};
use hardmount_core::{
    ClosedLoopConfig, Controller, ControllerSpec, Dims, FeedbackSpec, GuardConfig, Injection,
    Matrices, Record, SelfTuningConfig, SsMatrices,
};

thread_local! {
    // Per thread, so the test harness's own threads do not count.
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

struct Counting;

// SAFETY: forwards every call unchanged to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> usize {
    ALLOCS.with(Cell::get)
}

/// Reproducible uniform noise in [-0.5, 0.5).
fn noise(seed: u64, n: usize) -> Vec<f64> {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_xorshift::XorShiftRng::seed_from_u64(seed);
    (0..n).map(|_| rng.random_range(-0.5..0.5)).collect()
}

#[test]
fn steps_and_runs_do_not_allocate() {
    let sec = |p: f64| [0.5, 0.1, 0.0, 1.0, -p, 0.2];
    let (h, n, d) = (vec![sec(0.9); 2], vec![sec(0.5); 3], vec![sec(0.3); 2]);
    let (nr, ns, na, nm) = (2, 2, 2, 4);
    let mut a = vec![0.0; nm * nm];
    for (i, v) in [
        (0, 0.5),
        (nm + 1, 0.5),
        (1, -0.3),
        (nm, 0.3),
        (2 * nm + 2, -0.4),
        (3 * nm + 3, 0.6),
    ] {
        a[i] = v;
    }
    let (b, c, dd) = (
        noise(1, nm * 3 * ns),
        noise(2, na * nm),
        noise(3, na * 3 * ns),
    );
    let fb = [[0.1, 0.1, 0.0, 1.0, -0.9, 0.0]];
    let gain = noise(4, na * ns);
    let spec = ControllerSpec::generalized_fir_felms(
        Dims {
            n_ref: nr,
            n_sens: ns,
            n_act: na,
        },
        h.clone(),
        0.5,
        n.clone(),
        vec![d.clone(), d.clone(), d.clone()],
        Matrices {
            n_states: nm,
            a: a.clone(),
            b: b.clone(),
            c: c.clone(),
            d: dd.clone(),
        },
        Some(FeedbackSpec {
            fb_sos: fb.to_vec(),
            fb_gain: Some(gain.clone()),
        }),
        0.01,
        1e-3,
    );
    // The same structure tuned by FxLMS through a 2-section secondary path per element.
    let fx_spec = ControllerSpec {
        update: UpdateSpec::FxLms(FxLmsSpec {
            n_sections: 2,
            sec_sos: (0..ns * na * 2).flat_map(|_| sec(0.4)).collect(),
        }),
        ..spec.clone()
    };
    let fx = SelfTuningConfig::new(&fx_spec).unwrap();
    let mut fx_st = fx.new_state();
    let mut deployed =
        Controller::new(spec.clone(), GuardConfig::default(), None, Some(6400.0)).unwrap();
    let ctrl = SelfTuningConfig::new(&spec).unwrap();
    let plant_a = vec![0.9, 0.0, 0.0, -0.5];
    let (pb, pc, pd) = (
        noise(5, 2 * (nr + na)),
        noise(6, ns * 2),
        noise(7, ns * (nr + na)),
    );
    let plant = SsMatrices {
        n_states: 2,
        a: &plant_a,
        b: &pb,
        c: &pc,
        d: &pd,
    };
    let cl = ClosedLoopConfig::new(ctrl.clone(), plant).unwrap();
    // The same loop with actuator limits, so that the clamped loop solve runs too.
    let limited = ctrl
        .clone()
        .with_guard(GuardConfig {
            u_max: vec![0.05; na],
            stuck_after: 3,
            ..GuardConfig::default()
        })
        .unwrap();
    let cl_lim = ClosedLoopConfig::new(limited, plant).unwrap();
    // Lanes of an FxLMS controller with actuator limits: the per-lane controllers, clamps
    // and lane solves.
    let fx_limited = Controller::new(
        fx_spec.clone(),
        GuardConfig {
            u_max: vec![0.05; na],
            ..GuardConfig::default()
        },
        None,
        None,
    )
    .unwrap();
    let lanes = LanesConfig::<4>::new(&fx_limited, &[plant; 5]).unwrap();
    let mut lanes_st = lanes
        .new_state(&[1, 2, 3, 4, 5], [1.0, 0.01, 0.01], None)
        .unwrap();
    let (mut lanes_j, mut lanes_w) = (vec![0.0; 5 * 200], vec![0.0; 5 * 20 * lanes.n_weights()]);

    // Every other feedforward basis, tuned by FeLMS and by FxLMS.
    let other_bases = [
        BasisSpec::TappedDelay(TappedDelaySpec { taps: 12 }),
        BasisSpec::Laguerre(LaguerreSpec {
            pole: 0.8,
            order: 5,
        }),
        BasisSpec::Kautz(KautzSpec {
            poles: vec![[0.6, 0.5], [0.3, 0.0]],
        }),
    ];
    let with_basis = |s: &ControllerSpec, b: &BasisSpec| {
        SelfTuningConfig::new(&ControllerSpec {
            basis: b.clone(),
            ..s.clone()
        })
        .unwrap()
    };
    let bases: Vec<_> = other_bases.iter().map(|b| with_basis(&spec, b)).collect();
    let fx_bases: Vec<_> = other_bases
        .iter()
        .map(|b| with_basis(&fx_spec, b))
        .collect();
    let mut basis_states: Vec<_> = bases.iter().map(SelfTuningConfig::new_state).collect();
    let mut fx_basis_states: Vec<_> = fx_bases.iter().map(SelfTuningConfig::new_state).collect();
    let k = 500;
    let (a0, a1) = (noise(8, nr * k), noise(9, ns * k));
    let (mut u, mut j) = (vec![0.0; na * k], vec![0.0; k]);
    let mut w = vec![0.0; (k / 10) * ctrl.n_weights()];
    let mut basis_w: Vec<_> = bases
        .iter()
        .map(|b| vec![0.0; (k / 10) * b.n_weights()])
        .collect();
    let mut st = ctrl.new_state();
    let mut cst = cl.new_state();
    let mut uk = [0.0; 2];
    let mut lst = cl_lim.new_state();
    let mut bad_a1 = a1.clone();
    for v in bad_a1.iter_mut().step_by(7) {
        *v = f64::NAN;
    }
    let overrides: Vec<f64> = (0..nr * k)
        .map(|i| if i % 5 == 0 { 0.3 } else { f64::NAN })
        .collect();
    let (mut u_rec, mut a1m_rec, mut masks, mut peak) = (
        vec![0.0; na * k],
        vec![0.0; ns * k],
        vec![0u32; k],
        vec![0.0; na],
    );

    let before = allocations();
    for i in 0..k {
        ctrl.step(
            &mut st,
            &a0[2 * i..2 * i + 2],
            &a1[2 * i..2 * i + 2],
            &mut uk,
        );
    }
    ctrl.run(&mut st, &a0, &a1, &mut u, &mut j, &mut w, 10)
        .unwrap();
    fx.run(&mut fx_st, &a0, &a1, &mut u, &mut j, &mut w, 10)
        .unwrap();
    for i in 0..k {
        deployed.step(&a0[2 * i..2 * i + 2], &a1[2 * i..2 * i + 2], &mut uk);
    }
    deployed.reset();
    cl.run(&mut cst, &a0, Some(&a0), Some(&a1), &mut j, &mut w, 10)
        .unwrap();
    cl.step(&mut cst, &[0.1, 0.2], None, None);
    let stats = cl_lim
        .run_with(
            &mut lst,
            &a0,
            &Injection {
                n0: None,
                n1: Some(&bad_a1),
                a0_override: None,
                a1_override: Some(&overrides[..ns * k]),
            },
            &mut j,
            &mut w,
            10,
            &mut Record {
                u: Some(&mut u_rec),
                a1m: Some(&mut a1m_rec),
                faults: Some(&mut masks),
                u_max_abs: Some(&mut peak),
            },
        )
        .unwrap();
    for ((b, c), w) in bases.iter().zip(&mut basis_states).zip(&mut basis_w) {
        b.run(c, &a0, &a1, &mut u, &mut j, w, 10).unwrap();
        b.step(c, &[0.3, -0.2], &[0.1, 0.0], &mut uk);
        c.reset();
    }
    for ((b, c), w) in fx_bases.iter().zip(&mut fx_basis_states).zip(&mut basis_w) {
        b.run(c, &a0, &a1, &mut u, &mut j, w, 10).unwrap();
    }
    ctrl.step(&mut st, &[f64::NAN, 0.0], &[0.0, f64::INFINITY], &mut uk);
    st.freeze();
    st.set_weights(&[0.0; 8]).unwrap();
    st.reset();
    lanes
        .run(&mut lanes_st, &mut lanes_j, &mut lanes_w, 200, 10)
        .unwrap();
    assert_eq!(allocations(), before, "the hot path allocated");
    assert!(
        (0..5).any(|l| lanes.guard_state(&lanes_st, l).latched() & flags::SATURATED != 0),
        "the lanes reached their limits"
    );
    assert_eq!(stats.nonfinite_u, 0);
    assert!(masks.iter().any(|&m| m != 0), "faults were injected");
    assert!(j.iter().all(|j| j.is_finite()));
}
