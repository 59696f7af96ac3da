//! Real-time core of hardmount: the filters that run once per sample.
//!
//! Configuration (coefficients) is split from state, as in `idsp`: every filter has
//! `process(&self, state: &mut S, ..)`, so one coefficient set can drive many channels and
//! coefficients can be swapped between samples without touching the state. Constructors
//! validate and allocate; `process*` methods do neither.
//!
//! - [`Biquad`], [`Cascade`]: second-order sections (DF2T) and banks of channels.
//! - [`StateSpace`] (dense) and [`BlockDiagonal`] (`A` in 1x1/2x2 blocks, the real modal form).
//! - [`selftuning`]: the self-tuning feedforward of Beijen et al. (2018), Sec. 5: feedforward
//!   bases (`selftuning/basis.rs`; the generalized FIR filter), update algorithms
//!   (`selftuning/update.rs`; the filtered-error LMS update in `selftuning/felms.rs`, FxLMS),
//!   skyhook feedback and the closed-loop simulation (docs/kernel.md gives the per-sample
//!   order), with guard rails on by default (`selftuning/guard.rs`, docs/guard-rails.md).
//! - [`Controller`]: the deployable controller that both bindings wrap; [`container`] and
//!   [`selftuning::file`]: the versioned controller file and weight checkpoint
//!   (docs/export-format.md), parsed without panics.
//! - [`simd`]: runtime CPU dispatch (feature `simd`): the step and the closed loop run with
//!   AVX-512 or AVX2 + FMA where the CPU has them, else on the portable scalar path.
//! - `fsio` (feature `std`): the atomic writer and the bounded reader of those files.
//! - `bench` (feature `std`): the timing loops of `hardmount bench`.
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![forbid(unsafe_code)]

extern crate alloc;

#[cfg(any(test, feature = "std"))]
pub mod bench;
mod biquad;
mod block_diagonal;
pub mod container;
mod error;
pub mod excitation;
#[cfg(any(test, feature = "std"))]
pub mod fsio;
pub mod input_lags;
mod linalg;
pub mod selftuning;
pub mod simd;
mod state_space;

pub use biquad::{Biquad, Cascade, SectionLanes};
pub use block_diagonal::BlockDiagonal;
pub use container::FormatError;
pub use error::{ConfigError, FilterError, SpecError};
pub use input_lags::InputLags;
pub use selftuning::{
    closed_loop::{ClosedLoopConfig, ClosedLoopState, Injection, Record, RunOutput, RunStats},
    controller::Controller,
    guard::{flags, BadDataPolicy, GuardConfig, GuardState},
    ControllerSpec, Dims, FeedbackSpec, Matrices, SelfTuningConfig, SelfTuningState, SsMatrices,
};
pub use state_space::{Layout, StateSpace, StateSpaceState};

/// Index of the first non-finite value in `v`, for validation.
fn first_non_finite(v: &[f64]) -> Option<usize> {
    v.iter().position(|x| !x.is_finite())
}

/// Reproducible uniform noise in [-1, 1) from `seed`, for tests.
#[cfg(test)]
pub(crate) fn test_noise(seed: u64, n: usize) -> alloc::vec::Vec<f64> {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_xorshift::XorShiftRng::seed_from_u64(seed);
    (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
}
