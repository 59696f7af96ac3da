//! A tapped-delay FIR filter: `u_FF(k) = sum_i W_i a0(k - i)` over `L` taps, no output
//! filter. The basis control engineers know; it needs many taps for low frequencies, where
//! the generalized FIR's weak integrators or the orthonormal bases need few.

use alloc::{vec, vec::Vec};

use super::basis::Basis;
use super::spec::{Dims, SpecField, SpecKind};
use crate::container::{Container, FormatError, Limit, Writer};
use crate::ConfigError;

/// `psi(k)` per reference channel `r`: `psi[r L + i] = a0_r(k - i)`, `i = 0..L`, and
/// `u_FF(k) = W psi(k)` (`n_ref L` entries).
#[derive(Debug, Clone, PartialEq)]
pub struct TappedDelay {
    taps: usize,
}

/// The coefficients of a [`TappedDelay`] as a file holds them.
#[derive(Debug, Clone, PartialEq)]
pub struct TappedDelaySpec {
    /// Taps `L` per reference channel (`fir_taps`), at least 1.
    pub taps: u64,
}

/// The last `L` samples of each reference channel in a ring: channel `r`'s `a0_r(k - i)`
/// at `buf[r L + (pos + i) % L]`.
#[derive(Debug, Clone, PartialEq)]
pub struct TappedDelayState {
    buf: Vec<f64>,
    pos: usize,
}

impl TappedDelay {
    /// Taps per reference channel.
    pub fn taps(&self) -> usize {
        self.taps
    }
}

impl Basis for TappedDelay {
    type Spec = TappedDelaySpec;
    type State = TappedDelayState;
    const NAME: &'static str = "tapped_delay";
    const FIELDS: &'static [SpecField] = &[SpecField {
        name: "fir_taps",
        kind: SpecKind::Count,
        shape: "()",
        optional: None,
        doc: "taps L per reference channel, >= 1: psi[r L + i] = a0_r(k - i)",
    }];

    fn read(c: &Container<'_>, _: Dims) -> Result<Self::Spec, FormatError> {
        let taps = c.count("fir_taps", u64::MAX)?;
        // Each tap is n_act weights in the file: more than its elements bound is refused.
        c.limits().check(Limit::Elements, "fir_taps", taps)?;
        Ok(TappedDelaySpec { taps })
    }

    fn write(spec: &Self::Spec, f: &mut Writer, _: Dims) {
        f.i64("fir_taps", i64::try_from(spec.taps).unwrap_or(i64::MAX));
    }

    fn state_values(spec: &Self::Spec, dims: Dims) -> u64 {
        spec.taps.saturating_mul(dims.n_ref as u64)
    }

    fn regressor_len(spec: &Self::Spec, dims: Dims) -> u64 {
        spec.taps.saturating_mul(dims.n_ref as u64)
    }

    fn build(spec: &Self::Spec, dims: Dims) -> Result<Self, ConfigError> {
        if spec.taps == 0 {
            return Err(ConfigError::Empty { what: "fir_taps" });
        }
        let taps = usize::try_from(spec.taps)
            .ok()
            .filter(|t| t.checked_mul(dims.n_ref).is_some())
            .ok_or(ConfigError::OutOfRange {
                what: "fir_taps",
                index: 0,
                got: spec.taps as f64,
                need: "small enough that n_ref * fir_taps values fit in memory",
            })?;
        Ok(Self { taps })
    }

    fn n_regressor(&self, dims: Dims) -> usize {
        self.taps * dims.n_ref
    }

    fn new_state(&self, dims: Dims) -> Self::State {
        TappedDelayState {
            buf: vec![0.0; self.taps * dims.n_ref],
            pos: 0,
        }
    }

    fn reset(state: &mut Self::State) {
        state.buf.fill(0.0);
        state.pos = 0;
    }

    /// The ring moves back one place, `a0(k)` goes in front, and each channel's ring is
    /// copied out oldest-last in two pieces.
    #[inline]
    fn regressor(&self, state: &mut Self::State, a0: &[f64], psi: &mut [f64]) {
        let l = self.taps;
        debug_assert_eq!(psi.len(), l * a0.len());
        let pos = if state.pos == 0 { l - 1 } else { state.pos - 1 };
        state.pos = pos;
        for ((ring, out), &x) in state
            .buf
            .chunks_exact_mut(l)
            .zip(psi.chunks_exact_mut(l))
            .zip(a0)
        {
            ring[pos] = x;
            let (older, newer) = ring.split_at(pos);
            let (head, tail) = out.split_at_mut(l - pos);
            super::copy(head, newer);
            super::copy(tail, older);
        }
    }

    /// `u_FF = W psi`.
    #[inline]
    fn output(&self, _: &mut Self::State, w: &[f64], psi: &[f64], u_ff: &mut [f64]) {
        super::mat_vec(w, psi, u_ff);
    }

    fn macs(&self, dims: Dims) -> usize {
        dims.n_act * self.taps * dims.n_ref
    }

    /// Entry `i` of a channel is its entry `i - 1` of the sample before: the ring moves
    /// by one place per sample and starts (and resets) at zero.
    #[inline(always)]
    fn delay_line(&self) -> Option<usize> {
        Some(self.taps)
    }
}
