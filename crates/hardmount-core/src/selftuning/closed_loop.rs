//! Closed-loop simulation: the self-tuning controller, skyhook feedback and a plant
//! `[a0; u] -> a1`, with the algebraic loop through `D_u` and `d_fb` solved exactly.

use alloc::{vec, vec::Vec};

use super::{copy, gather, n_snapshots, SelfTuningConfig, SelfTuningState, SsMatrices};
use crate::{block_diagonal::add_mul, linalg, BlockDiagonal, ConfigError, StateSpaceState};

/// Validated controller plus plant (P1 and P2 of eq. (7), discretized, inputs
/// `[a0 (n_floor); u (n_act)]`, outputs `a1 (n_sens)`), with the loop inverse built once.
#[derive(Debug, Clone, PartialEq)]
pub struct ClosedLoopConfig {
    controller: SelfTuningConfig,
    plant: BlockDiagonal,
    n_floor: usize,
    /// `D_u`, the plant feedthrough from `u`, column-major `n_sens x n_act`.
    d_u: Vec<f64>,
    /// `(I + d_fb D_u fb_gain)^-1` column-major; `None` when the loop has no direct path.
    loop_inv: Option<Vec<f64>>,
}

/// Controller state, plant state and the per-sample scratch of one closed loop.
#[derive(Debug, Clone, PartialEq)]
pub struct ClosedLoopState {
    controller: SelfTuningState,
    plant: StateSpaceState,
    s: Scratch,
}

#[derive(Debug, Clone, PartialEq)]
struct Scratch {
    /// Frames of `a0(k)` (`n_floor`), `n0(k)` (`n_ref`), `n1(k)` (`n_sens`).
    a0: Vec<f64>,
    n0: Vec<f64>,
    n1: Vec<f64>,
    /// `a0m = a0 + n0`.
    a0m: Vec<f64>,
    /// Plant free output `y0`, then `y0 + D_u t` (`n_sens`).
    y0: Vec<f64>,
    /// Feedback bank free output `f0`, then `f0 + d_fb (.)` (`n_sens`).
    f0: Vec<f64>,
    /// `u_FF - fb_gain (f0 + d_fb n1)` (`n_act`).
    t: Vec<f64>,
    /// True and measured platform acceleration (`n_sens`).
    a1: Vec<f64>,
    a1m: Vec<f64>,
    /// Plant input `[a0(k); u(k)]`.
    plant_in: Vec<f64>,
}

impl ClosedLoopState {
    /// The controller's state: weights, adapt flag, filter states.
    pub fn controller(&self) -> &SelfTuningState {
        &self.controller
    }

    /// Mutable controller state, e.g. to set weights or freeze between runs.
    pub fn controller_mut(&mut self) -> &mut SelfTuningState {
        &mut self.controller
    }

    /// The plant state.
    pub fn plant(&self) -> &StateSpaceState {
        &self.plant
    }

    /// True `a1(k)` of the last sample.
    pub fn a1(&self) -> &[f64] {
        &self.s.a1
    }

    /// `u(k)` of the last sample, the actuator input given to the plant.
    pub fn u(&self) -> &[f64] {
        let nf = self.s.a0.len();
        &self.s.plant_in[nf..]
    }

    /// Zero the plant and every controller filter state; weights and adapt flag are kept.
    pub fn reset(&mut self) {
        self.controller.reset();
        self.plant.reset();
        self.plant.scratch.fill(0.0);
        let s = &mut self.s;
        for v in [
            &mut s.a0,
            &mut s.n0,
            &mut s.n1,
            &mut s.a0m,
            &mut s.y0,
            &mut s.f0,
            &mut s.t,
            &mut s.a1,
            &mut s.a1m,
            &mut s.plant_in,
        ] {
            v.fill(0.0);
        }
    }

    #[cfg(test)]
    pub(crate) fn buffers(&self) -> Vec<(usize, usize)> {
        let s = &self.s;
        let mut b = self.controller.buffers();
        b.extend(
            [
                &s.a0,
                &s.n0,
                &s.n1,
                &s.a0m,
                &s.y0,
                &s.f0,
                &s.t,
                &s.a1,
                &s.a1m,
                &s.plant_in,
                &self.plant.x,
                &self.plant.scratch,
            ]
            .into_iter()
            .map(|v| (v.as_ptr() as usize, v.capacity())),
        );
        b.sort_unstable();
        b
    }
}

impl ClosedLoopConfig {
    /// Combine `controller` with the plant; requires `n_floor == n_ref` (the controller
    /// measures the same floor signals the plant is driven by), a block-diagonal stable
    /// plant `A`, and an invertible loop `I + d_fb D_u fb_gain`.
    pub fn new(
        controller: SelfTuningConfig,
        n_floor: usize,
        plant: SsMatrices<'_>,
    ) -> Result<Self, ConfigError> {
        if n_floor != controller.n_ref {
            return Err(ConfigError::Size {
                what: "n_floor",
                expected: controller.n_ref,
                got: n_floor,
            });
        }
        let (ns, na) = (controller.n_sens, controller.n_act);
        let p = plant;
        let plant = BlockDiagonal::new(p.n_states, n_floor + na, ns, p.a, p.b, p.c, p.d).map_err(
            ConfigError::matrices(["plant_a", "plant_b", "plant_c", "plant_d"]),
        )?;
        let d_u: Vec<f64> = (n_floor..n_floor + na)
            .flat_map(|l| plant.d_column(l).iter().copied())
            .collect();
        let loop_inv = match controller.feedback() {
            Some(fb) if fb.d_fb != 0.0 && d_u.iter().any(|&v| v != 0.0) => {
                // M = I + d_fb D_u G, row-major.
                let mut m = vec![0.0; ns * ns];
                for i in 0..ns {
                    for j in 0..ns {
                        let dg: f64 = (0..na).map(|l| d_u[l * ns + i] * fb.gain[l * ns + j]).sum();
                        m[i * ns + j] = f64::from(i == j) + fb.d_fb * dg;
                    }
                }
                let inv = linalg::invert(ns, &m)
                    .map_err(|(step, pivot)| ConfigError::SingularLoop { step, pivot })?;
                Some((0..ns * ns).map(|k| inv[(k % ns) * ns + k / ns]).collect())
            }
            _ => None,
        };
        Ok(Self {
            controller,
            plant,
            n_floor,
            d_u,
            loop_inv,
        })
    }

    /// The controller.
    pub fn controller(&self) -> &SelfTuningConfig {
        &self.controller
    }

    /// The plant.
    pub fn plant(&self) -> &BlockDiagonal {
        &self.plant
    }

    /// Whether `u` feeds through to `a1` in the same sample (`d_fb D_u != 0`), so that each
    /// sample solves the loop with the inverse built here.
    pub fn has_algebraic_loop(&self) -> bool {
        self.loop_inv.is_some()
    }

    /// Floor channels driving the plant.
    pub fn n_floor(&self) -> usize {
        self.n_floor
    }

    /// Zero states, `w = 0`, adapting.
    pub fn new_state(&self) -> ClosedLoopState {
        let c = &self.controller;
        let (nf, ns, na) = (self.n_floor, c.n_sens, c.n_act);
        ClosedLoopState {
            controller: c.new_state(),
            plant: self.plant.new_state(),
            s: Scratch {
                a0: vec![0.0; nf],
                n0: vec![0.0; c.n_ref],
                n1: vec![0.0; ns],
                a0m: vec![0.0; c.n_ref],
                y0: vec![0.0; ns],
                f0: vec![0.0; ns],
                t: vec![0.0; na],
                a1: vec![0.0; ns],
                a1m: vec![0.0; ns],
                plant_in: vec![0.0; nf + na],
            },
        }
    }

    /// One closed-loop sample from the true floor motion `a0(k)` and optional sensor noises
    /// `n0(k)` (`n_ref`) and `n1(k)` (`n_sens`), zero when `None`; returns `J(k)`.
    pub fn step(
        &self,
        state: &mut ClosedLoopState,
        a0: &[f64],
        n0: Option<&[f64]>,
        n1: Option<&[f64]>,
    ) -> f64 {
        debug_assert_eq!(a0.len(), self.n_floor);
        let s = &mut state.s;
        copy(&mut s.a0, a0);
        match n0 {
            Some(n0) => copy(&mut s.n0, n0),
            None => s.n0.fill(0.0),
        }
        match n1 {
            Some(n1) => copy(&mut s.n1, n1),
            None => s.n1.fill(0.0),
        }
        self.sample(state)
    }

    /// The sample order of docs/kernel.md, from the frames in `state.s`:
    /// 1. controller steps 1-2 with `a0m = a0 + n0` give `u_FF`;
    /// 2. plant free output `y0 = C x + D_a0 a0`, feedback bank free output `f0`;
    /// 3. `a1 = (I + d_fb D_u G)^-1 (y0 + D_u (u_FF - G (f0 + d_fb n1)))`, `a1m = a1 + n1`,
    ///    `u = u_FF - G (f0 + d_fb a1m)`;
    /// 4. controller steps 3-5 with `a1m`, and the feedback bank advanced with `a1m`;
    /// 5. plant update with `[a0; u]`.
    #[inline]
    fn sample(&self, state: &mut ClosedLoopState) -> f64 {
        let c = &self.controller;
        let ClosedLoopState {
            controller: cs,
            plant: ps,
            s,
        } = state;
        for ((m, a), n) in s.a0m.iter_mut().zip(&s.a0).zip(&s.n0) {
            *m = a + n;
        }
        c.feedforward(cs, &s.a0m);
        self.plant.free_output(ps, &s.a0, &mut s.y0);
        let (_, u) = s.plant_in.split_at_mut(self.n_floor);
        match c.feedback() {
            Some(fb) => {
                fb.free_output(&cs.fb, &mut s.f0);
                let d = fb.d_fb;
                // t = u_FF - G (f0 + d n1), with a1m as scratch for f0 + d n1.
                for ((g, f), n) in s.a1m.iter_mut().zip(&s.f0).zip(&s.n1) {
                    *g = f + d * n;
                }
                s.t.copy_from_slice(&cs.u_ff);
                add_mul(&fb.neg_gain, &s.a1m, &mut s.t);
                add_mul(&self.d_u, &s.t, &mut s.y0);
                match &self.loop_inv {
                    Some(inv) => {
                        s.a1.fill(0.0);
                        add_mul(inv, &s.y0, &mut s.a1);
                    }
                    None => s.a1.copy_from_slice(&s.y0),
                }
                for ((m, a), n) in s.a1m.iter_mut().zip(&s.a1).zip(&s.n1) {
                    *m = a + n;
                }
                // u = u_FF - G (f0 + d a1m).
                for (f, m) in s.f0.iter_mut().zip(&s.a1m) {
                    *f += d * m;
                }
                u.copy_from_slice(&cs.u_ff);
                add_mul(&fb.neg_gain, &s.f0, u);
            }
            None => {
                add_mul(&self.d_u, &cs.u_ff, &mut s.y0);
                s.a1.copy_from_slice(&s.y0);
                for ((m, a), n) in s.a1m.iter_mut().zip(&s.a1).zip(&s.n1) {
                    *m = a + n;
                }
                u.copy_from_slice(&cs.u_ff);
            }
        }
        let j = c.adapt(cs, &s.a1m);
        if let Some(fb) = c.feedback() {
            fb.cascade.update_lanes(&mut cs.fb, &s.a1m);
        }
        s.plant_in[..self.n_floor].copy_from_slice(&s.a0);
        self.plant.update(ps, &s.plant_in);
        j
    }

    /// [`Self::step`] over a block: `a0` (`n_floor x N`), `n0` (`n_ref x N`), `n1`
    /// (`n_sens x N`) channel-major, `j_out` (`N`). When `decimate > 0`, `w` is copied into
    /// row `s` of `w_out` (`n_snapshots(N, decimate) x n_weights`) after the update of sample
    /// `k` whenever `(k + 1) % decimate == 0`, `k` counted from the start of this call, so
    /// chunks whose lengths are multiples of `decimate` concatenate to the history of one
    /// long run. The state carries over between calls. Sizes are checked before the loop.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &self,
        state: &mut ClosedLoopState,
        a0: &[f64],
        n0: Option<&[f64]>,
        n1: Option<&[f64]>,
        j_out: &mut [f64],
        w_out: &mut [f64],
        decimate: usize,
    ) -> Result<(), ConfigError> {
        let n = j_out.len();
        let c = &self.controller;
        let nw = c.n_weights();
        for (what, expected, got) in [
            ("a0", self.n_floor * n, a0.len()),
            ("n0", c.n_ref * n, n0.map_or(c.n_ref * n, <[f64]>::len)),
            ("n1", c.n_sens * n, n1.map_or(c.n_sens * n, <[f64]>::len)),
            ("w_hist", n_snapshots(n, decimate) * nw, w_out.len()),
        ] {
            if expected != got {
                return Err(ConfigError::Size {
                    what,
                    expected,
                    got,
                });
            }
        }
        if n == 0 {
            return Ok(());
        }
        state.s.n0.fill(0.0);
        state.s.n1.fill(0.0);
        let mut snaps = w_out.chunks_exact_mut(nw);
        for (k, j) in j_out.iter_mut().enumerate() {
            gather(a0, n, k, &mut state.s.a0);
            if let Some(n0) = n0 {
                gather(n0, n, k, &mut state.s.n0);
            }
            if let Some(n1) = n1 {
                gather(n1, n, k, &mut state.s.n1);
            }
            *j = self.sample(state);
            if decimate != 0 && (k + 1) % decimate == 0 {
                if let Some(s) = snaps.next() {
                    s.copy_from_slice(&state.controller.w);
                }
            }
        }
        Ok(())
    }

    /// Multiply-adds per closed-loop sample as implemented: the controller without its
    /// feedback output, the plant, the feedback free output and the loop solve.
    pub fn macs_per_sample(&self) -> usize {
        let c = &self.controller;
        let (nr, ns, na) = (c.n_ref, c.n_sens, c.n_act);
        let ctrl = c.macs_per_sample() - c.feedback().map_or(0, |f| f.macs(ns, na));
        let loop_ = match c.feedback() {
            Some(fb) => {
                let bank = 5 * fb.cascade.len() * ns;
                // free output + bank update, f0 + d n1, G (two), D_u, inverse, f0 + d a1m.
                bank + bank
                    + ns
                    + 2 * na * ns
                    + ns * na
                    + self.loop_inv.as_ref().map_or(0, |_| ns * ns)
                    + ns
            }
            None => ns * na,
        };
        ctrl + self.plant.macs_per_sample() + loop_ + nr
    }
}
