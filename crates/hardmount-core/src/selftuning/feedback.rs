//! Skyhook feedback (5): `u_FB = fb_gain @ bank(fb_cascade)(a1)`.

use alloc::vec::Vec;

use super::spec::{Dims, FeedbackSpec};
use crate::simd::Arith;
use crate::{block_diagonal::Panels, Cascade, ConfigError, SectionLanes};

/// The feedback path of Fig. 2, subtracted from the feedforward: `u = u_FF - u_FB`.
#[derive(Debug, Clone, PartialEq)]
pub struct SkyhookFeedback {
    /// Applied to every `a1` channel (for the paper `kv wi / (s + wi)`, discretized).
    pub(crate) cascade: Cascade,
    /// `-fb_gain` in panels (`n_act x n_sens`), negated so `u_FF - G f` is one `y += M x`.
    pub(crate) neg_gain: Panels,
    /// `fb_gain` row-major, as given.
    pub(crate) gain: Vec<f64>,
    /// The cascade's direct gain `d_fb` (product of its `b0`).
    pub(crate) d_fb: f64,
}

impl SkyhookFeedback {
    /// Validate `spec` for `dims`: a stable cascade, an `n_act x n_sens` finite gain (the
    /// identity when absent, which needs `n_act == n_sens`).
    pub fn new(spec: &FeedbackSpec, dims: Dims) -> Result<Self, ConfigError> {
        let Dims { n_sens, n_act, .. } = dims;
        let cascade = super::stable_cascade("fb_sos", &spec.fb_sos)?;
        let gain = match &spec.fb_gain {
            Some(g) => {
                crate::state_space::check("fb_gain", n_act, n_sens, g)
                    .map_err(ConfigError::cascade("fb_gain"))?;
                g.clone()
            }
            None if n_act == n_sens => (0..n_act * n_sens)
                .map(|k| f64::from(k % (n_sens + 1) == 0))
                .collect(),
            None => {
                return Err(ConfigError::Size {
                    what: "fb_gain",
                    expected: n_act * n_sens,
                    got: 0,
                })
            }
        };
        let neg: Vec<f64> = gain.iter().map(|g| -g).collect();
        let neg_gain = Panels::new(n_act, n_sens, &neg);
        Ok(Self {
            d_fb: cascade.direct_gain(),
            cascade,
            neg_gain,
            gain,
        })
    }

    /// The cascade applied per sensor channel.
    pub fn cascade(&self) -> &Cascade {
        &self.cascade
    }

    /// `fb_gain`, row-major `n_act x n_sens`.
    pub fn gain(&self) -> &[f64] {
        &self.gain
    }

    /// Direct gain of the cascade.
    pub fn direct_gain(&self) -> f64 {
        self.d_fb
    }

    /// `u -= fb_gain bank(a1)`, advancing the bank (interleaved states,
    /// [`Cascade::new_interleaved_state`]); `f` is `n_sens` scratch.
    #[inline(always)]
    pub(crate) fn subtract<A: Arith>(
        &self,
        a: A,
        states: &mut [SectionLanes],
        a1: &[f64],
        f: &mut [f64],
        u: &mut [f64],
    ) {
        self.cascade.process_interleaved_with(a, states, a1, f);
        self.neg_gain.add_mul(a, f, u);
    }

    /// `f0[ch]`: the bank's output for zero input, state unchanged.
    #[inline(always)]
    pub(crate) fn free_output<A: Arith>(&self, a: A, states: &[SectionLanes], f0: &mut [f64]) {
        self.cascade.free_output_interleaved_with(a, states, f0);
    }

    /// Multiply-adds of [`Self::subtract`] per sample.
    pub(crate) fn macs(&self, n_sens: usize, n_act: usize) -> usize {
        n_sens * 5 * self.cascade.len() + n_act * n_sens
    }
}
