//! `cargo bench -p hardmount-core`: the paper-sized controller step (6x6, n = 5) and the
//! closed loop with a 48-state plant, on synthetic stable coefficients, timed by divan
//! (`hardmount bench` gives the same figures on the design's real coefficients, with the
//! ratios the report needs). The multiply-adds per sample are printed first; ns per sample
//! over them is the distance to the machine's multiply-add rate.

use std::hint::black_box;

use hardmount_core::selftuning::{
    basis::BasisSpec, felms::FeLmsSpec, fxlms::FxLmsSpec, generalized_fir::GeneralizedFirSpec,
    tapped_delay::TappedDelaySpec, update::UpdateSpec,
};
use hardmount_core::{
    ClosedLoopConfig, ControllerSpec, Dims, FeedbackSpec, Matrices, SelfTuningConfig, SsMatrices,
};
use rand::{RngExt, SeedableRng};
use rand_xorshift::XorShiftRng;

/// Samples of one closed-loop run.
const N_LOOP: usize = 6400;

struct Rng(XorShiftRng);

impl Rng {
    fn new(seed: u64) -> Self {
        Self(XorShiftRng::seed_from_u64(seed))
    }

    /// Uniform in [-1, 1).
    fn next(&mut self) -> f64 {
        self.0.random_range(-1.0..1.0)
    }

    fn vec(&mut self, n: usize, scale: f64) -> Vec<f64> {
        (0..n).map(|_| scale * self.next()).collect()
    }

    /// `n` stable sections, poles of radius 0.5..0.95.
    fn sos(&mut self, n: usize) -> Vec<[f64; 6]> {
        (0..n)
            .map(|_| {
                let (r, t) = (0.725 + 0.225 * self.next(), 1.5 + 1.4 * self.next());
                let b = [
                    1.0 + 0.2 * self.next(),
                    0.3 * self.next(),
                    0.3 * self.next(),
                ];
                [b[0], b[1], b[2], 1.0, -2.0 * r * t.cos(), r * r]
            })
            .collect()
    }

    /// Row-major `n x n` of 2x2 rotation blocks, radius 0.5..0.99.
    fn modal(&mut self, n: usize) -> Vec<f64> {
        let mut a = vec![0.0; n * n];
        for i in (0..n - 1).step_by(2) {
            let (r, t) = (0.745 + 0.245 * self.next(), 1.5 + 1.4 * self.next());
            a[i * n + i] = r * t.cos();
            a[i * n + i + 1] = -r * t.sin();
            a[(i + 1) * n + i] = r * t.sin();
            a[(i + 1) * n + i + 1] = r * t.cos();
        }
        a
    }
}

/// The paper-sized controller and a 48-state closed loop around it.
fn setup() -> (SelfTuningConfig, ClosedLoopConfig) {
    let mut rng = Rng::new(0x5eed);
    let (nr, ns, na, nm) = (6, 6, 6, 18);
    let (h, n) = (rng.sos(3), rng.sos(4));
    let derivs = vec![rng.sos(6), rng.sos(6), rng.sos(6)];
    let [a, b, c, d] = [
        rng.modal(nm),
        rng.vec(nm * 3 * ns, 0.3),
        rng.vec(na * nm, 0.3),
        rng.vec(na * 3 * ns, 0.1),
    ];
    let fb_sos = vec![[0.05, 0.05, 0.0, 1.0, -0.9, 0.0]];
    let fb_gain = rng.vec(na * ns, 0.2);
    let spec = ControllerSpec {
        dims: Dims {
            n_ref: nr,
            n_sens: ns,
            n_act: na,
        },
        basis: BasisSpec::GeneralizedFir(GeneralizedFirSpec {
            h_sos: h,
            beta: 0.5,
        }),
        update: UpdateSpec::FeLms(FeLmsSpec {
            n_sos: n,
            deriv_sos: derivs,
            deriv_taps: None,
            mixing: Matrices {
                n_states: nm,
                a,
                b,
                c,
                d,
            },
        }),
        feedback: Some(FeedbackSpec {
            fb_sos,
            fb_gain: Some(fb_gain),
        }),
        // The synthetic error filter is no inverse of the synthetic plant, so adaptation
        // does not converge; a small step keeps the closed loop's signals bounded over the
        // run while the update still runs every sample at full cost.
        mu_bar: 1e-5,
        eps: 1e-3,
    };
    let ctrl = SelfTuningConfig::new(&spec).expect("synthetic controller is valid");
    let (np, nin) = (48, nr + na);
    let plant = [
        rng.modal(np),
        rng.vec(np * nin, 0.3),
        rng.vec(ns * np, 0.3),
        rng.vec(ns * nin, 0.1),
    ];
    let cl = ClosedLoopConfig::new(
        ctrl.clone(),
        SsMatrices {
            n_states: np,
            a: &plant[0],
            b: &plant[1],
            c: &plant[2],
            d: &plant[3],
        },
    )
    .expect("synthetic closed loop is valid");
    assert!(cl.has_algebraic_loop());
    (ctrl, cl)
}

/// The common active-noise controller: SISO on a 200-tap delay line, FxLMS with a
/// 5-section secondary path or FeLMS with a 2-section `N` and a 2-section error filter, in
/// the short form (each channel's newest entry filtered, the rest shifted: what
/// `SelfTuningConfig::new` builds) or filtering every entry.
fn anc(felms: bool, per_entry: bool) -> SelfTuningConfig {
    let mut rng = Rng::new(0xa2c);
    let update = if felms {
        UpdateSpec::FeLms(FeLmsSpec {
            n_sos: rng.sos(2),
            deriv_sos: vec![rng.sos(2)],
            deriv_taps: None,
            mixing: Matrices {
                n_states: 1,
                a: vec![0.5],
                b: vec![1.0],
                c: vec![0.2],
                d: vec![1.0],
            },
        })
    } else {
        UpdateSpec::FxLms(FxLmsSpec {
            n_sections: 5,
            sec_sos: rng.sos(5).into_iter().flatten().collect(),
        })
    };
    let spec = ControllerSpec {
        dims: Dims {
            n_ref: 1,
            n_sens: 1,
            n_act: 1,
        },
        basis: BasisSpec::TappedDelay(TappedDelaySpec { taps: 200 }),
        update,
        feedback: None,
        mu_bar: 1e-3,
        eps: 1e-3,
    };
    let build = if per_entry {
        SelfTuningConfig::new_per_entry
    } else {
        SelfTuningConfig::new
    };
    build(&spec).expect("synthetic controller is valid")
}

fn main() {
    let (ctrl, cl) = setup();
    println!(
        "multiply-adds per sample: controller step {}, closed loop {} (48-state plant); \
         200-tap SISO FxLMS step {} (every entry filtered: {}), FeLMS {} ({})",
        ctrl.macs_per_sample(),
        cl.macs_per_sample(),
        anc(false, false).macs_per_sample(),
        anc(false, true).macs_per_sample(),
        anc(true, false).macs_per_sample(),
        anc(true, true).macs_per_sample()
    );
    divan::main();
}

/// The 200-tap SISO FxLMS step, the delay line's short form (`false`) and every entry
/// filtered (`true`) side by side.
#[divan::bench(args = [false, true])]
fn anc_fxlms_200_taps_step(bencher: divan::Bencher, per_entry: bool) {
    anc_step(bencher, anc(false, per_entry));
}

/// [`anc_fxlms_200_taps_step`] with FeLMS.
#[divan::bench(args = [false, true])]
fn anc_felms_200_taps_step(bencher: divan::Bencher, per_entry: bool) {
    anc_step(bencher, anc(true, per_entry));
}

fn anc_step(bencher: divan::Bencher, ctrl: SelfTuningConfig) {
    let mut st = ctrl.new_state();
    let mut rng = Rng::new(9);
    let inputs = rng.vec(2 * 4096, 1e-3);
    let mut u = [0.0; 1];
    let mut k = 0;
    bencher.bench_local(|| {
        let x = &inputs[2 * (k % 4096)..][..2];
        k += 1;
        black_box(ctrl.step(&mut st, black_box(&x[..1]), black_box(&x[1..]), &mut u))
    });
}

/// One controller step (6x6, n = 5) on fresh noise inputs.
#[divan::bench]
fn controller_step(bencher: divan::Bencher) {
    let (ctrl, _) = setup();
    let mut st = ctrl.new_state();
    let mut rng = Rng::new(7);
    let inputs = rng.vec(12 * 4096, 1.0);
    let mut u = [0.0; 6];
    let mut k = 0;
    bencher.bench_local(|| {
        let x = &inputs[12 * (k % 4096)..][..12];
        k += 1;
        let (a0, a1) = x.split_at(6);
        black_box(ctrl.step(&mut st, black_box(a0), black_box(a1), &mut u))
    });
}

/// The closed loop over 6400 samples (one second at the paper's rate): divide by 6400 for
/// ns per sample, 1e9 / that / 6400 is the real-time factor.
#[divan::bench(sample_count = 20)]
fn closed_loop_one_second(bencher: divan::Bencher) {
    let (ctrl, cl) = setup();
    let mut rng = Rng::new(11);
    let a0 = rng.vec(6 * N_LOOP, 1.0);
    let mut j = vec![0.0; N_LOOP];
    let mut w = vec![0.0; (N_LOOP / 64) * ctrl.n_weights()];
    let mut st = cl.new_state();
    bencher.bench_local(|| {
        cl.run(&mut st, black_box(&a0), None, None, &mut j, &mut w, 64)
            .expect("sizes match");
        black_box(j[N_LOOP - 1])
    });
}
