//! Seeded excitation for simulations: white Gaussian noise and white noise shaped by a
//! cascade of second-order sections, reproducible from a seed and independent per lane.
//!
//! One stream is one xoshiro256++ generator (`seed_from_u64(seed)`, then `stream` jumps of
//! 2^128 steps, so the streams of one seed never overlap) drawing standard normals by the
//! ziggurat method of `rand_distr`. The samples of an `n`-channel signal are drawn frame by
//! frame: sample `k` of channel `c` is draw `k n + c` of its stream, so a block drawn in
//! chunks of any length is the same signal. A closed loop's signals ([`LoopExcitation`]:
//! floor motion `a0`, sensor noises `n0`, `n1`) use streams 0, 1 and 2 of one seed; lanes
//! of a sweep differ in the seed. Allocates when built, never per sample. The channels,
//! stream and block lengths a caller asks for are checked against
//! [`Limits`](crate::container::Limits) first.

use alloc::{vec, vec::Vec};

use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::{rand_core::SeedableRng, Xoshiro256PlusPlus};

use crate::container::{Limit, Limits};
use crate::{Cascade, ConfigError};

/// Streams of one seed used by [`LoopExcitation`]: floor motion, then the two sensor noises.
pub const STREAM_A0: u64 = 0;
/// The noise on the measured `a0`.
pub const STREAM_N0: u64 = 1;
/// The noise on the measured `a1`.
pub const STREAM_N1: u64 = 2;

/// An `n_channels` signal: `sigma` times white standard normal noise, optionally through
/// `shape` (the same cascade on every channel, one state per channel).
#[derive(Debug, Clone, PartialEq)]
pub struct Excitation {
    rng: Xoshiro256PlusPlus,
    n_channels: usize,
    sigma: f64,
    shape: Option<Cascade>,
    /// Cascade states, `n_channels x n_sections`.
    z: Vec<[f64; 2]>,
}

impl Excitation {
    /// White noise of standard deviation `sigma` (finite, >= 0) on `n_channels` channels
    /// (1 to [`Limits::max_channels`]) from stream `stream` (at most
    /// [`Limits::max_stream`]) of `seed`; `shape` filters each channel (a stable cascade).
    pub fn new(
        n_channels: usize,
        sigma: f64,
        seed: u64,
        stream: u64,
        shape: Option<Cascade>,
    ) -> Result<Self, ConfigError> {
        if n_channels == 0 {
            return Err(ConfigError::Empty { what: "n_channels" });
        }
        let limits = Limits::DEFAULT;
        limits.check_arg(Limit::Channels, "n_channels", n_channels as u64)?;
        limits.check_arg(Limit::Stream, "stream", stream)?;
        if !(sigma >= 0.0 && sigma.is_finite()) {
            return Err(ConfigError::OutOfRange {
                what: "sigma",
                index: 0,
                got: sigma,
                need: "finite and >= 0",
            });
        }
        if let Some(c) = &shape {
            c.check_stable()
                .map_err(ConfigError::cascade("shape_sos"))?;
        }
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        for _ in 0..stream {
            rng.jump();
        }
        let z = shape
            .as_ref()
            .map_or_else(Vec::new, |c| c.new_state(n_channels));
        Ok(Self {
            rng,
            n_channels,
            sigma,
            shape,
            z,
        })
    }

    /// Channels.
    pub fn n_channels(&self) -> usize {
        self.n_channels
    }

    /// The shaping cascade, if any.
    pub fn shape(&self) -> Option<&Cascade> {
        self.shape.as_ref()
    }

    /// `sigma` times the next standard normal draw (unshaped).
    #[inline(always)]
    fn white(&mut self) -> f64 {
        let z: f64 = StandardNormal.sample(&mut self.rng);
        self.sigma * z
    }

    /// The next sample of every channel into `frame` (`n_channels`).
    #[inline]
    pub fn frame(&mut self, frame: &mut [f64]) {
        debug_assert_eq!(frame.len(), self.n_channels);
        for v in frame.iter_mut() {
            *v = self.white();
        }
        if let Some(c) = &self.shape {
            let ns = c.len();
            if ns > 0 {
                for (v, z) in frame.iter_mut().zip(self.z.chunks_exact_mut(ns)) {
                    *v = c.process(z, *v);
                }
            }
        }
    }

    /// The length of a block of `n_samples` (`n_channels x n_samples`), if `n_samples` is
    /// within [`Limits::max_samples`] and the block within [`Limits::max_values`]: what to
    /// allocate for [`Self::fill`], checked before it is allocated.
    pub fn block_len(&self, n_samples: u64) -> Result<usize, ConfigError> {
        let limits = Limits::DEFAULT;
        limits.check_arg(Limit::Samples, "n_samples", n_samples)?;
        limits.check_values(
            "n_channels x n_samples",
            &[&[self.n_channels as u64, n_samples]],
        )
    }

    /// The next `n_samples` samples into `out`, channel-major (`n_channels x n_samples`,
    /// [`Self::block_len`]): the same values as `n_samples` calls of [`Self::frame`].
    pub fn fill(&mut self, out: &mut [f64], n_samples: usize) -> Result<(), ConfigError> {
        let n = self.n_channels;
        let len = self.block_len(n_samples as u64)?;
        if out.len() != len {
            return Err(ConfigError::Size {
                what: "out",
                expected: len,
                got: out.len(),
            });
        }
        let mut frame = vec![0.0; n];
        for k in 0..n_samples {
            self.frame(&mut frame);
            for (c, v) in frame.iter().enumerate() {
                out[c * n_samples + k] = *v;
            }
        }
        Ok(())
    }
}

/// The signals of one closed loop (Sec. 5.4) from one seed: floor motion `a0` (`n_ref`
/// channels, stream 0, optionally shaped) and the white sensor noises `n0` (`n_ref`,
/// stream 1) and `n1` (`n_sens`, stream 2), each absent when its `sigma` is 0.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopExcitation {
    /// Floor motion.
    pub a0: Excitation,
    /// Noise on the measured `a0`.
    pub n0: Option<Excitation>,
    /// Noise on the measured `a1`.
    pub n1: Option<Excitation>,
}

impl LoopExcitation {
    /// The signals of `seed` with standard deviations `sigma_a0`, `sigma_n0`, `sigma_n1`;
    /// `shape` filters `a0`.
    pub fn new(
        n_ref: usize,
        n_sens: usize,
        [sigma_a0, sigma_n0, sigma_n1]: [f64; 3],
        seed: u64,
        shape: Option<Cascade>,
    ) -> Result<Self, ConfigError> {
        let noise = |n, sigma: f64, stream| {
            if sigma == 0.0 {
                Ok(None)
            } else {
                Excitation::new(n, sigma, seed, stream, None).map(Some)
            }
        };
        Ok(Self {
            a0: Excitation::new(n_ref, sigma_a0, seed, STREAM_A0, shape)?,
            n0: noise(n_ref, sigma_n0, STREAM_N0)?,
            n1: noise(n_sens, sigma_n1, STREAM_N1)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Biquad;

    fn draw(seed: u64, stream: u64, n: usize) -> Vec<f64> {
        let mut e = Excitation::new(1, 1.0, seed, stream, None).unwrap();
        let mut out = vec![0.0; n];
        e.fill(&mut out, n).unwrap();
        out
    }

    fn mean(x: &[f64]) -> f64 {
        x.iter().sum::<f64>() / x.len() as f64
    }

    /// Normalized correlation of `x[k]` with `y[k + lag]`.
    fn corr(x: &[f64], y: &[f64], lag: usize) -> f64 {
        let n = x.len() - lag;
        let (mx, my) = (mean(x), mean(y));
        let c: f64 = (0..n).map(|k| (x[k] - mx) * (y[k + lag] - my)).sum();
        let vx: f64 = x.iter().map(|v| (v - mx) * (v - mx)).sum();
        let vy: f64 = y.iter().map(|v| (v - my) * (v - my)).sum();
        c / (vx * vy).sqrt()
    }

    const N: usize = 200_000;

    #[test]
    fn white_has_zero_mean_unit_variance_and_no_memory() {
        let x = draw(7, 0, N);
        // Five standard errors: a sound generator fails this about once in 10^6 seeds.
        let se = 1.0 / (N as f64).sqrt();
        assert!(mean(&x).abs() < 5.0 * se, "mean {}", mean(&x));
        let var = x.iter().map(|v| v * v).sum::<f64>() / N as f64;
        // Var of the sample variance of a normal: 2 / N.
        assert!(
            (var - 1.0).abs() < 5.0 * (2.0f64).sqrt() * se,
            "variance {var}"
        );
        for lag in 1..=16 {
            let r = corr(&x, &x, lag);
            assert!(r.abs() < 5.0 * se, "lag {lag}: {r}");
        }
        // Gaussian, not just white: the fourth moment of N(0, 1) is 3.
        let m4 = x.iter().map(|v| v.powi(4)).sum::<f64>() / N as f64;
        assert!((m4 - 3.0).abs() < 0.1, "fourth moment {m4}");
    }

    #[test]
    fn seeds_and_streams_are_independent_and_reproducible() {
        let se = 1.0 / (N as f64).sqrt();
        let (a, b, c) = (draw(1, 0, N), draw(2, 0, N), draw(1, 1, N));
        for (x, y, what) in [(&a, &b, "seeds 1, 2"), (&a, &c, "streams 0, 1")] {
            for lag in [0, 1, 5] {
                let r = corr(x, y, lag);
                assert!(r.abs() < 5.0 * se, "{what}, lag {lag}: {r}");
            }
        }
        assert_eq!(a, draw(1, 0, N));
        assert_ne!(a[..8], b[..8]);
    }

    #[test]
    fn channels_chunks_and_sigma() {
        // Channel c, sample k is draw k n + c of the stream; chunks concatenate.
        let (n, m) = (3, 1000);
        let flat = draw(11, 2, n * m);
        let mut e = Excitation::new(n, 2.5, 11, 2, None).unwrap();
        let mut first = vec![0.0; n * 400];
        let mut rest = vec![0.0; n * 600];
        e.fill(&mut first, 400).unwrap();
        e.fill(&mut rest, 600).unwrap();
        for c in 0..n {
            for k in 0..m {
                let got = if k < 400 {
                    first[c * 400 + k]
                } else {
                    rest[c * 600 + k - 400]
                };
                assert_eq!(got, 2.5 * flat[k * n + c], "channel {c}, sample {k}");
            }
        }
        assert!(Excitation::new(2, f64::NAN, 0, 0, None).is_err());
        assert!(Excitation::new(0, 1.0, 0, 0, None).is_err());
        assert!(e.fill(&mut [0.0; 5], 2).is_err());
    }

    #[test]
    fn shaped_is_the_white_sequence_through_the_cascade() {
        // Against the direct-form-I difference equation of each section.
        let sections = [[0.2, 0.3, 0.1, -0.9, 0.2], [1.0, -0.5, 0.25, 0.1, 0.05]];
        let cascade = Cascade::new(sections.iter().map(|s| Biquad::new(*s).unwrap()).collect());
        let (n, m) = (2, 500);
        let mut e = Excitation::new(n, 1.5, 3, 0, Some(cascade)).unwrap();
        let mut out = vec![0.0; n * m];
        e.fill(&mut out, m).unwrap();
        let white = draw(3, 0, n * m);
        for c in 0..n {
            let mut x: Vec<f64> = (0..m).map(|k| 1.5 * white[k * n + c]).collect();
            for [b0, b1, b2, a1, a2] in sections {
                let mut y = vec![0.0; m];
                for k in 0..m {
                    let at = |v: &[f64], d: usize| if k >= d { v[k - d] } else { 0.0 };
                    y[k] = b0 * x[k] + b1 * at(&x, 1) + b2 * at(&x, 2)
                        - a1 * at(&y, 1)
                        - a2 * at(&y, 2);
                }
                x = y;
            }
            for k in 0..m {
                assert!((out[c * m + k] - x[k]).abs() < 1e-12 * (1.0 + x[k].abs()));
            }
        }
        let unstable = Cascade::new(vec![Biquad::new([1.0, 0.0, 0.0, 0.0, 1.5]).unwrap()]);
        assert!(Excitation::new(1, 1.0, 0, 0, Some(unstable)).is_err());
    }

    #[test]
    fn sizes_beyond_the_limits_are_refused_before_allocating() {
        let l = Limits::DEFAULT;
        let too_large = |r: Result<usize, ConfigError>, name: &str, field: Limit| match r {
            Err(ConfigError::TooLarge { what, limit, .. }) => {
                assert_eq!((what, limit), (name, field))
            }
            other => panic!("{name}: {other:?}"),
        };
        let channels = Excitation::new(l.max_channels as usize + 1, 1.0, 0, 0, None).map(|_| 0);
        too_large(channels, "n_channels", Limit::Channels);
        let stream = Excitation::new(1, 1.0, 0, l.max_stream + 1, None).map(|_| 0);
        too_large(stream, "stream", Limit::Stream);
        // The last stream allowed is built (and is not stream 0).
        let mut last = Excitation::new(1, 1.0, 0, l.max_stream, None).unwrap();
        let mut x = [0.0; 4];
        last.fill(&mut x, 4).unwrap();
        assert_ne!(x[..], draw(0, 0, 4)[..]);
        let e = Excitation::new(l.max_channels as usize, 1.0, 0, 0, None).unwrap();
        for n in [1 << 61, 10_000_000_000, u64::MAX, l.max_samples + 1] {
            too_large(e.block_len(n), "n_samples", Limit::Samples);
        }
        // Within the samples, beyond the values: channels x samples is checked, not wrapped.
        let err = e.block_len(l.max_samples).unwrap_err();
        too_large(Err(err), "n_channels x n_samples", Limit::Values);
        assert!(err.to_string().contains("Limits::max_values"), "{err}");
        assert_eq!(e.block_len(1000), Ok(l.max_channels as usize * 1000));
        // fill refuses a size that would have wrapped instead of indexing out of bounds.
        let mut e = Excitation::new(4, 1.0, 0, 0, None).unwrap();
        assert!(e.fill(&mut [], 1 << 62).is_err());
    }
}
