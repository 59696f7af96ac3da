//! Delay lines on a system's inputs: past samples of the inputs offered to a plant as
//! inputs of their own (taps), so that a pure delay or an FIR tail of any length costs one
//! read per tap instead of a chain of states at `z = 0`, which the real modal form
//! ([`crate::BlockDiagonal`]) cannot hold. A plant identified as `z^-d b(z^-1)/a(z^-1)` is
//! its modal part driven by the tap `(input, d)`, plus its FIR part as `D` entries on taps.

use alloc::{vec, vec::Vec};

use crate::ConfigError;

/// The longest lag a tap may have, in samples: the history it keeps is `lag x inputs`
/// values, so a larger lag would be an allocation no plant of this kind justifies.
pub const MAX_LAG: usize = 1 << 16;

/// Taps `(input, lag)` on `n_inputs` inputs: tap `m` reads input `taps[m].0` as it was
/// `taps[m].1 >= 1` samples before the current one.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct InputLags {
    n_inputs: usize,
    depth: usize,
    taps: Vec<(usize, usize)>,
}

/// The inputs' last `depth` frames, in a ring. A value is one input's sample: an `f64` for
/// one loop, or one sample of several loops side by side (the lanes kernel's lane vector),
/// whose rings then share one `head` because every loop pushes on every sample.
#[derive(Debug, Clone, PartialEq)]
pub struct InputLagsState<T = f64> {
    /// `depth` frames of `n_inputs` values; frame `head` is the most recent one.
    hist: Vec<T>,
    head: usize,
}

impl<T: Copy + Default> InputLagsState<T> {
    /// Back to zero history.
    pub fn reset(&mut self) {
        self.hist.fill(T::default());
        self.head = 0;
    }
}

impl InputLags {
    /// No taps.
    pub fn none(n_inputs: usize) -> Self {
        Self {
            n_inputs,
            depth: 0,
            taps: Vec::new(),
        }
    }

    /// Validate `taps` as flat pairs `[input, lag, input, lag, ...]` on `n_inputs` inputs.
    pub fn new(n_inputs: usize, taps: &[usize]) -> Result<Self, ConfigError> {
        if !taps.len().is_multiple_of(2) {
            return Err(ConfigError::Size {
                what: "plant_lags",
                expected: taps.len() + 1,
                got: taps.len(),
            });
        }
        let pairs: Vec<(usize, usize)> = taps.chunks_exact(2).map(|p| (p[0], p[1])).collect();
        for (m, &(input, lag)) in pairs.iter().enumerate() {
            if input >= n_inputs {
                return Err(ConfigError::OutOfRange {
                    what: "plant_lags",
                    index: 2 * m,
                    got: input as f64,
                    need: "an input of the plant, [a0; u] counted from 0",
                });
            }
            if !(1..=MAX_LAG).contains(&lag) {
                return Err(ConfigError::OutOfRange {
                    what: "plant_lags",
                    index: 2 * m + 1,
                    got: lag as f64,
                    need: "a lag from 1 to 65536 samples (lag 0 is the input itself)",
                });
            }
        }
        let depth = pairs.iter().map(|p| p.1).max().unwrap_or(0);
        Ok(Self {
            n_inputs,
            depth,
            taps: pairs,
        })
    }

    /// Number of taps.
    pub fn n_taps(&self) -> usize {
        self.taps.len()
    }

    /// The taps `(input, lag)`.
    pub fn taps(&self) -> &[(usize, usize)] {
        &self.taps
    }

    /// Zero history (`T::default()` is zero).
    pub fn new_state<T: Copy + Default>(&self) -> InputLagsState<T> {
        InputLagsState {
            hist: vec![T::default(); self.depth * self.n_inputs],
            head: 0,
        }
    }

    /// `out[m]` = the value tap `m` reads now (`out.len() == n_taps`).
    #[inline(always)]
    pub fn read<T: Copy>(&self, state: &InputLagsState<T>, out: &mut [T]) {
        debug_assert_eq!(out.len(), self.taps.len());
        let (d, n) = (self.depth, self.n_inputs);
        for (o, &(input, lag)) in out.iter_mut().zip(&self.taps) {
            // Frame `head` is lag 1; lag `l` is `l - 1` frames older.
            let back = lag - 1;
            let frame = if state.head >= back {
                state.head - back
            } else {
                state.head + d - back
            };
            *o = state.hist[frame * n + input];
        }
    }

    /// Push the current inputs, given in two parts (`first` then `second`, together
    /// `n_inputs` values), as the most recent frame.
    #[inline(always)]
    pub fn push<T: Copy>(&self, state: &mut InputLagsState<T>, first: &[T], second: &[T]) {
        if self.depth == 0 {
            return;
        }
        debug_assert_eq!(first.len() + second.len(), self.n_inputs);
        state.head = if state.head + 1 == self.depth {
            0
        } else {
            state.head + 1
        };
        let frame = &mut state.hist[state.head * self.n_inputs..][..self.n_inputs];
        let (f, s) = frame.split_at_mut(first.len());
        f.copy_from_slice(first);
        s.copy_from_slice(second);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every tap reads its input `lag` pushes back, against a plain list of past frames,
    /// across several wraps of the ring; the history before the first push reads zero.
    #[test]
    fn taps_read_the_past() {
        let taps = [0, 1, 1, 3, 0, 7, 1, 1];
        let lags = InputLags::new(2, &taps).unwrap();
        let mut st = lags.new_state();
        let mut past: Vec<[f64; 2]> = Vec::new();
        let mut out = [0.0; 4];
        for k in 0..40 {
            lags.read(&st, &mut out);
            for (m, &(input, lag)) in lags.taps().iter().enumerate() {
                let want = if k >= lag { past[k - lag][input] } else { 0.0 };
                assert_eq!(out[m], want, "k = {k}, tap {m}");
            }
            let frame = [k as f64 + 0.5, -(k as f64)];
            lags.push(&mut st, &frame[..1], &frame[1..]);
            past.push(frame);
        }
        st.reset();
        lags.read(&st, &mut out);
        assert_eq!(out, [0.0; 4]);
    }

    #[test]
    fn bad_taps_are_refused() {
        for (taps, index) in [
            (&[2, 1][..], 0),
            (&[0, 0][..], 1),
            (&[1, MAX_LAG + 1][..], 1),
        ] {
            match InputLags::new(2, taps) {
                Err(ConfigError::OutOfRange { index: i, .. }) => assert_eq!(i, index),
                other => panic!("{taps:?}: {other:?}"),
            }
        }
        assert!(matches!(
            InputLags::new(2, &[0]),
            Err(ConfigError::Size { .. })
        ));
        assert_eq!(InputLags::new(3, &[]).unwrap(), InputLags::none(3));
    }
}
