//! Discrete-time state space `x[k+1] = A x[k] + B u[k]`, `y[k] = C x[k] + D u[k]`.

use alloc::{vec, vec::Vec};

use crate::{first_non_finite, FilterError};

/// Coefficients of a discrete state-space system, stored row-major with the shapes of
/// python-control: A (n, n), B (n, p), C (q, n), D (q, p).
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpace {
    n_states: usize,
    n_inputs: usize,
    n_outputs: usize,
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    d: Vec<f64>,
}

/// State of one [`StateSpace`] lane; build it with [`StateSpace::new_state`].
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpaceState {
    pub(crate) x: Vec<f64>,
    /// Holds `A x + B u` while `x` is still needed; swapped with `x` after each step.
    pub(crate) scratch: Vec<f64>,
}

impl StateSpaceState {
    /// Zero state of `n` states (shared with [`crate::BlockDiagonal`]).
    pub(crate) fn zeros(n: usize) -> Self {
        Self {
            x: vec![0.0; n],
            scratch: vec![0.0; n],
        }
    }

    /// Current state vector `x[k]`.
    pub fn x(&self) -> &[f64] {
        &self.x
    }

    /// Mutable state vector, e.g. to set an initial condition.
    pub fn x_mut(&mut self) -> &mut [f64] {
        &mut self.x
    }

    /// Zero the state.
    pub fn reset(&mut self) {
        self.x.fill(0.0);
    }
}

/// Memory layout of multichannel blocks for [`StateSpace::process_block`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// `u[k * n_channels + ch]`: one frame per sample, as a sample-by-sample producer writes.
    TimeMajor,
    /// `u[ch * n_samples + k]`: one row per channel, numpy's C-order `(channels, time)`.
    ChannelMajor,
}

/// Check that `v` is a finite row-major `rows x cols` matrix; errors name it `what`.
pub(crate) fn check(
    what: &'static str,
    rows: usize,
    cols: usize,
    v: &[f64],
) -> Result<(), FilterError> {
    // A slice longer than the product cannot exist if it overflows, so saturate.
    let expected = rows.saturating_mul(cols);
    if rows.checked_mul(cols) != Some(v.len()) {
        return Err(FilterError::DimensionMismatch {
            what,
            expected,
            got: v.len(),
        });
    }
    match first_non_finite(v) {
        Some(index) => Err(FilterError::NonFinite { what, index }),
        None => Ok(()),
    }
}

/// [`check`] `A` (n x n), `B` (n x p), `C` (q x n) and `D` (q x p), in that order.
pub(crate) fn check_abcd(
    (n, p, q): (usize, usize, usize),
    a: &[f64],
    b: &[f64],
    c: &[f64],
    d: &[f64],
) -> Result<(), FilterError> {
    check("a", n, n, a)?;
    check("b", n, p, b)?;
    check("c", q, n, c)?;
    check("d", q, p, d)
}

/// The dimension getters and `new_state` of a system with fields `n_states`, `n_inputs`
/// and `n_outputs`, for an `impl` block of [`StateSpace`] or [`crate::BlockDiagonal`].
macro_rules! dimensions {
    () => {
        /// Number of states `n`.
        pub fn n_states(&self) -> usize {
            self.n_states
        }

        /// Number of inputs `p`.
        pub fn n_inputs(&self) -> usize {
            self.n_inputs
        }

        /// Number of outputs `q`.
        pub fn n_outputs(&self) -> usize {
            self.n_outputs
        }

        /// A zero state sized for this system. Allocates; call it before run time.
        pub fn new_state(&self) -> $crate::StateSpaceState {
            $crate::StateSpaceState::zeros(self.n_states)
        }
    };
}
pub(crate) use dimensions;

impl StateSpace {
    /// Validate and copy row-major coefficients. Any dimension may be zero
    /// (`n_states == 0` is a pure gain `y = D u`).
    pub fn new(
        n_states: usize,
        n_inputs: usize,
        n_outputs: usize,
        a: &[f64],
        b: &[f64],
        c: &[f64],
        d: &[f64],
    ) -> Result<Self, FilterError> {
        check_abcd((n_states, n_inputs, n_outputs), a, b, c, d)?;
        Ok(Self {
            n_states,
            n_inputs,
            n_outputs,
            a: a.to_vec(),
            b: b.to_vec(),
            c: c.to_vec(),
            d: d.to_vec(),
        })
    }

    dimensions!();

    /// `(A, B, C, D)`, row-major.
    pub fn matrices(&self) -> (&[f64], &[f64], &[f64], &[f64]) {
        (&self.a, &self.b, &self.c, &self.d)
    }

    /// One sample: writes `y[k]` from `x[k]` and `u[k]`, then advances `x` to `x[k+1]`.
    pub fn process(&self, state: &mut StateSpaceState, u: &[f64], y: &mut [f64]) {
        debug_assert_eq!(u.len(), self.n_inputs);
        debug_assert_eq!(y.len(), self.n_outputs);
        self.step(state, |l| u[l], |j, v| y[j] = v);
    }

    /// [`Self::process`] for a sample from outside, which may be bad: a NaN or infinite
    /// `u[i]` is refused ([`FilterError::NonFinite`] naming `"u"`) and leaves the state and
    /// `y` as they were, so that one bad sample cannot poison the state.
    pub fn process_checked(
        &self,
        state: &mut StateSpaceState,
        u: &[f64],
        y: &mut [f64],
    ) -> Result<(), FilterError> {
        if let Some(index) = first_non_finite(u) {
            return Err(FilterError::NonFinite { what: "u", index });
        }
        self.process(state, u, y);
        Ok(())
    }

    /// `n_samples` samples of `n_inputs` channels in, `n_outputs` channels out, in `layout`.
    /// Bit-identical to calling [`Self::process`] once per sample.
    pub fn process_block(
        &self,
        state: &mut StateSpaceState,
        u: &[f64],
        y: &mut [f64],
        n_samples: usize,
        layout: Layout,
    ) {
        let (p, q) = (self.n_inputs, self.n_outputs);
        debug_assert_eq!(u.len(), p * n_samples);
        debug_assert_eq!(y.len(), q * n_samples);
        match layout {
            Layout::TimeMajor => {
                for k in 0..n_samples {
                    self.step(state, |l| u[k * p + l], |j, v| y[k * q + j] = v);
                }
            }
            Layout::ChannelMajor => {
                for k in 0..n_samples {
                    self.step(
                        state,
                        |l| u[l * n_samples + k],
                        |j, v| y[j * n_samples + k] = v,
                    );
                }
            }
        }
    }

    /// The one update both entry points share, so their arithmetic is the same by construction.
    #[inline(always)]
    fn step(
        &self,
        state: &mut StateSpaceState,
        u: impl Fn(usize) -> f64,
        mut y: impl FnMut(usize, f64),
    ) {
        let (n, p) = (self.n_states, self.n_inputs);
        debug_assert_eq!(state.x.len(), n);
        let row = |m: &[f64], i: usize, x: &[f64]| {
            let mut acc = 0.0;
            for (m, x) in m[i * n..(i + 1) * n].iter().zip(x) {
                acc += m * x;
            }
            acc
        };
        let feed = |m: &[f64], i: usize, mut acc: f64| {
            for (l, m) in m[i * p..(i + 1) * p].iter().enumerate() {
                acc += m * u(l);
            }
            acc
        };
        for j in 0..self.n_outputs {
            y(j, feed(&self.d, j, row(&self.c, j, &state.x)));
        }
        for i in 0..n {
            state.scratch[i] = feed(&self.b, i, row(&self.a, i, &state.x));
        }
        core::mem::swap(&mut state.x, &mut state.scratch);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{test_noise, Biquad};

    /// Two inputs, two outputs, three states; lightly damped so errors would show.
    fn ss_3x2x2() -> StateSpace {
        let a = [0.9, 0.1, 0.0, -0.2, 0.8, 0.3, 0.0, -0.3, 0.7];
        let b = [1.0, 0.0, 0.5, -1.0, 0.0, 2.0];
        let c = [1.0, 0.0, 1.0, 0.0, -1.0, 0.5];
        let d = [0.1, 0.0, 0.0, -0.2];
        StateSpace::new(3, 2, 2, &a, &b, &c, &d).unwrap()
    }

    #[test]
    fn first_order_impulse_response() {
        // h[0] = d, h[k] = c a^(k-1) b.
        let (a, b, c, d) = (0.8, 0.5, 2.0, 0.25);
        let ss = StateSpace::new(1, 1, 1, &[a], &[b], &[c], &[d]).unwrap();
        let mut s = ss.new_state();
        let mut y = [0.0];
        for k in 0..50 {
            ss.process(&mut s, &[if k == 0 { 1.0 } else { 0.0 }], &mut y);
            let h = if k == 0 { d } else { c * a.powi(k - 1) * b };
            assert!((y[0] - h).abs() < 1e-15, "k={k}: {} vs {h}", y[0]);
        }
    }

    #[test]
    fn matches_biquad_with_same_transfer_function() {
        let ba = [0.2, -0.3, 0.15, -1.6, 0.81];
        let [b0, b1, b2, a1, a2] = ba;
        // Controllable canonical form of (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2).
        let ss = StateSpace::new(
            2,
            1,
            1,
            &[-a1, -a2, 1.0, 0.0],
            &[1.0, 0.0],
            &[b1 - a1 * b0, b2 - a2 * b0],
            &[b0],
        )
        .unwrap();
        let bq = Biquad::new(ba).unwrap();
        let (mut s, mut z) = (ss.new_state(), [0.0; 2]);
        let mut y = [0.0];
        for u in test_noise(7, 2000) {
            ss.process(&mut s, &[u], &mut y);
            let e = (y[0] - bq.process(&mut z, u)).abs();
            assert!(e < 1e-12, "{e}");
        }
    }

    #[test]
    fn block_is_bitwise_per_sample() {
        let ss = ss_3x2x2();
        let n = 257;
        let u_cm = test_noise(3, 2 * n); // channel-major (2, n)
        let u_tm: Vec<f64> = (0..2 * n).map(|i| u_cm[(i % 2) * n + i / 2]).collect();

        let mut s = ss.new_state();
        let mut y_ref = vec![0.0; 2 * n]; // time-major (n, 2)
        for k in 0..n {
            ss.process(
                &mut s,
                &u_tm[2 * k..2 * k + 2],
                &mut y_ref[2 * k..2 * k + 2],
            );
        }
        let x_ref = s.x().to_vec();

        let mut s = ss.new_state();
        let mut y = vec![0.0; 2 * n];
        ss.process_block(&mut s, &u_tm, &mut y, n, Layout::TimeMajor);
        assert_eq!(y, y_ref);
        assert_eq!(s.x(), &x_ref[..]);

        let mut s = ss.new_state();
        ss.process_block(&mut s, &u_cm, &mut y, n, Layout::ChannelMajor);
        let y_tm: Vec<f64> = (0..2 * n).map(|i| y[(i % 2) * n + i / 2]).collect();
        assert_eq!(y_tm, y_ref);
        assert_eq!(s.x(), &x_ref[..]);
    }

    #[test]
    fn split_blocks_continue_the_state() {
        let ss = ss_3x2x2();
        let u = test_noise(11, 2 * 100);
        let mut s = ss.new_state();
        let mut y = vec![0.0; 2 * 100];
        ss.process_block(&mut s, &u, &mut y, 100, Layout::TimeMajor);
        let mut s2 = ss.new_state();
        let mut y2 = vec![0.0; 2 * 100];
        let (u1, u2) = u.split_at(2 * 40);
        let (y1, y2b) = y2.split_at_mut(2 * 40);
        ss.process_block(&mut s2, u1, y1, 40, Layout::TimeMajor);
        ss.process_block(&mut s2, u2, y2b, 60, Layout::TimeMajor);
        assert_eq!(y, y2);
        assert_eq!(s, s2);
    }

    #[test]
    fn zero_states_is_a_gain() {
        let ss = StateSpace::new(0, 2, 1, &[], &[], &[], &[2.0, -1.0]).unwrap();
        let mut s = ss.new_state();
        let mut y = [0.0];
        ss.process(&mut s, &[3.0, 1.0], &mut y);
        assert_eq!(y, [5.0]);
        assert!(s.x().is_empty());
    }

    #[test]
    fn reset_zeroes_state() {
        let ss = ss_3x2x2();
        let mut s = ss.new_state();
        ss.process(&mut s, &[1.0, 1.0], &mut [0.0; 2]);
        assert!(s.x().iter().any(|&x| x != 0.0));
        s.reset();
        assert_eq!(s, ss.new_state());
    }

    #[test]
    fn validation_errors() {
        let e = StateSpace::new(2, 1, 1, &[0.0; 4], &[0.0; 3], &[0.0; 2], &[0.0]).unwrap_err();
        assert_eq!(
            e,
            FilterError::DimensionMismatch {
                what: "b",
                expected: 2,
                got: 3
            }
        );
        let e = StateSpace::new(
            2,
            1,
            1,
            &[0.0, 0.0, f64::NAN, 0.0],
            &[0.0; 2],
            &[0.0; 2],
            &[0.0],
        )
        .unwrap_err();
        assert_eq!(
            e,
            FilterError::NonFinite {
                what: "a",
                index: 2
            }
        );
        let e = StateSpace::new(1, 1, 1, &[0.0], &[0.0], &[0.0], &[f64::INFINITY]).unwrap_err();
        assert_eq!(
            e,
            FilterError::NonFinite {
                what: "d",
                index: 0
            }
        );
        let e = StateSpace::new(usize::MAX, 0, 0, &[], &[], &[], &[]).unwrap_err();
        assert_eq!(
            e,
            FilterError::DimensionMismatch {
                what: "a",
                expected: usize::MAX,
                got: 0
            }
        );
        assert_eq!(
            e.to_string(),
            format!("a: expected {} values, got 0", usize::MAX)
        );
    }
}
