//! `cargo bench -p hardmount-core`: the paper-sized controller step (6x6, n = 5) and the
//! closed loop with a 48-state plant, on synthetic stable coefficients.
//!
//! Per-step times are measured one step at a time with `Instant` and the median cost of an
//! empty `Instant` pair is subtracted; the closed loop is timed as whole runs (best of 5).

use std::{hint::black_box, time::Instant};

use hardmount_core::selftuning::{
    basis::BasisSpec, felms::FeLmsSpec, generalized_fir::GeneralizedFirSpec, update::UpdateSpec,
};
use hardmount_core::{
    ClosedLoopConfig, ControllerSpec, Dims, FeedbackSpec, Matrices, SelfTuningConfig, SsMatrices,
};

const FS: f64 = 6400.0;

struct Rng(u64);

impl Rng {
    /// Uniform in [-1, 1).
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 52) as f64 - 1.0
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

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let mut rng = Rng(0x5eed);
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

    // Controller step, one sample at a time.
    let steps = 200_000;
    let inputs = rng.vec((nr + ns) * steps, 1.0);
    let mut st = ctrl.new_state();
    let mut u = [0.0; 6];
    let mut empty: Vec<f64> = (0..10_001)
        .map(|_| {
            let t = Instant::now();
            black_box(&t);
            t.elapsed().as_nanos() as f64
        })
        .collect();
    let overhead = median(&mut empty);
    let mut ns_step = Vec::with_capacity(steps);
    let t_all = Instant::now();
    for x in inputs.chunks_exact(nr + ns) {
        let (a0, a1) = x.split_at(nr);
        let t = Instant::now();
        black_box(ctrl.step(&mut st, black_box(a0), black_box(a1), &mut u));
        ns_step.push(t.elapsed().as_nanos() as f64 - overhead);
    }
    let wall = t_all.elapsed().as_secs_f64();
    let med = median(&mut ns_step);
    let p99 = ns_step[ns_step.len() * 99 / 100];
    println!(
        "controller step (6x6, n=5, {} MACs): median {med:.0} ns, p99 {p99:.0} ns \
         (timer pair {overhead:.0} ns subtracted; {:.0} ns/step with timing, wall)",
        ctrl.macs_per_sample(),
        wall * 1e9 / steps as f64
    );
    // Amortized, without a timer per step.
    let mut st = ctrl.new_state();
    let t = Instant::now();
    for x in inputs.chunks_exact(nr + ns) {
        let (a0, a1) = x.split_at(nr);
        black_box(ctrl.step(&mut st, black_box(a0), black_box(a1), &mut u));
    }
    println!(
        "controller step, amortized over {steps} steps: {:.0} ns",
        t.elapsed().as_secs_f64() * 1e9 / steps as f64
    );

    // Closed loop with a 48-state plant [a0 (6); u (6)] -> a1 (6).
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
    let n = 64_000;
    let a0 = rng.vec(nr * n, 1.0);
    let mut j = vec![0.0; n];
    let mut w = vec![0.0; (n / 64) * ctrl.n_weights()];
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let mut st = cl.new_state();
        let t = Instant::now();
        cl.run(&mut st, black_box(&a0), None, None, &mut j, &mut w, 64)
            .expect("sizes match");
        best = best.min(t.elapsed().as_secs_f64());
        assert!(j.iter().all(|j| j.is_finite()));
    }
    let per = best / n as f64;
    println!(
        "closed loop (48-state plant, {} MACs): {:.3} us/sample, {:.0}x real time at {FS} Hz \
         (best of 5 runs of {n} samples; J[end] = {:.3e})",
        cl.macs_per_sample(),
        per * 1e6,
        1.0 / (per * FS),
        j[n - 1]
    );
}
