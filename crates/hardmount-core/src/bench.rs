//! Timing loops of `hardmount bench` (feature `std`: they read the clock): the controller's
//! step one sample at a time, and the closed loop's run. They work on copies of the states
//! they are given, so what is timed is unchanged.

use std::{hint::black_box, time::Instant, vec, vec::Vec};

use crate::selftuning::n_snapshots;
use crate::simd::{dispatch, Arith, Kernel};
use crate::{ClosedLoopConfig, ClosedLoopState, ConfigError, SelfTuningConfig, SelfTuningState};

/// Decimation of the weight history in [`closed_loop_seconds`]'s runs.
pub const CLOSED_LOOP_DECIMATE: usize = 64;

/// Nanoseconds of each step of `config` over `inputs`, rows of `n_ref + n_sens` values
/// `[a0(k), a1(k)]`, timed one by one from a copy of `state`. Each step is bracketed by two
/// `Instant::now()` calls; the median cost of an empty pair (measured just before) is
/// subtracted, so single entries may be slightly negative. A last partial row is ignored.
pub fn controller_step_ns(
    config: &SelfTuningConfig,
    state: &SelfTuningState,
    inputs: &[f64],
) -> Vec<f64> {
    let mut state = state.clone();
    let (nr, ns) = (config.n_ref(), config.n_sens());
    let mut u = vec![0.0; config.n_act()];
    let mut empty: Vec<f64> = (0..1001)
        .map(|_| {
            let t = Instant::now();
            black_box(&t);
            t.elapsed().as_nanos() as f64
        })
        .collect();
    empty.sort_by(f64::total_cmp);
    let overhead = empty[empty.len() / 2];
    let mut times = Vec::with_capacity(inputs.len() / (nr + ns));
    for x in inputs.chunks_exact(nr + ns) {
        let (a0, a1) = x.split_at(nr);
        let t = Instant::now();
        black_box(config.step(&mut state, black_box(a0), black_box(a1), &mut u));
        times.push(t.elapsed().as_nanos() as f64 - overhead);
    }
    times
}

/// Best wall-clock seconds of `config.run` on `a0` (`n_floor x n_samples`, channel-major;
/// decimation [`CLOSED_LOOP_DECIMATE`]) over `repeats` runs (at least one), each from a
/// fresh copy of `state`.
pub fn closed_loop_seconds(
    config: &ClosedLoopConfig,
    state: &ClosedLoopState,
    a0: &[f64],
    n_samples: usize,
    repeats: usize,
) -> Result<f64, ConfigError> {
    let decimate = CLOSED_LOOP_DECIMATE;
    let nw = config.controller().n_weights();
    let mut j = vec![0.0; n_samples];
    let mut w = vec![0.0; n_snapshots(n_samples, decimate) * nw];
    let mut best = f64::INFINITY;
    for _ in 0..repeats.max(1) {
        let mut s = state.clone();
        let t = Instant::now();
        config.run(&mut s, a0, None, None, &mut j, &mut w, decimate)?;
        best = best.min(t.elapsed().as_secs_f64());
        black_box(&j);
    }
    Ok(best)
}

/// Best wall-clock seconds over `repeats` runs (at least one) of the work of `config`'s
/// controller that depends on the floor signal alone, sample by sample on the active kernel
/// path as the closed loop runs it: each sample's `a0(k)` gathered from `a0` (`n_ref x
/// n_samples`, channel-major), the basis's regressor and the update's filters on it. The
/// controller's share of what a block form could move out of the per-sample loop (the
/// plant's part, its `a0` columns, is counted, not timed: it is not a kernel of its own).
pub fn floor_driven_seconds(
    config: &ClosedLoopConfig,
    state: &ClosedLoopState,
    a0: &[f64],
    n_samples: usize,
    repeats: usize,
) -> Result<f64, ConfigError> {
    struct Run<'a> {
        c: &'a SelfTuningConfig,
        st: &'a mut SelfTuningState,
        a0: &'a [f64],
        n: usize,
        frame: &'a mut [f64],
    }
    impl Kernel for Run<'_> {
        type Output = ();
        #[inline(always)]
        fn run<A: Arith>(self, a: A) {
            for k in 0..self.n {
                for (ch, x) in self.frame.iter_mut().enumerate() {
                    *x = self.a0[ch * self.n + k];
                }
                self.c.floor_driven_with(a, self.st, self.frame);
            }
            black_box(&self.st);
        }
    }
    let c = config.controller();
    let nr = c.n_ref();
    if a0.len() != nr * n_samples {
        return Err(ConfigError::Size {
            what: "a0",
            expected: nr * n_samples,
            got: a0.len(),
        });
    }
    crate::selftuning::closed_loop::check_floor_signal(a0, n_samples)?;
    let mut frame = vec![0.0; nr];
    let mut best = f64::INFINITY;
    for _ in 0..repeats.max(1) {
        let mut st = state.controller().clone();
        let t = Instant::now();
        dispatch(Run {
            c,
            st: &mut st,
            a0,
            n: n_samples,
            frame: &mut frame,
        });
        best = best.min(t.elapsed().as_secs_f64());
    }
    Ok(best)
}
