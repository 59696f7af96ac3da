//! The deployable controller: configuration, state, initial weights, sample rate and the
//! identity of its file, with reset, checkpoint and restore, and its file's bytes. Both
//! bindings wrap this type and add only conversion and error mapping.

use alloc::vec::Vec;

use super::file::{self, Checkpoint};
use super::guard::GuardConfig;
use super::{ControllerSpec, SelfTuningConfig, SelfTuningState};
use crate::container::{crc32, Container, FormatError, Limits, Writer, KIND_CONTROLLER};
use crate::ConfigError;

/// A self-tuning controller ready to run: what a controller file holds, built and with its
/// state. `reset` means one thing everywhere: back to how it was built (every filter state
/// and the guard zeroed, the weights back to the initial weights), only the adapt flag is
/// kept.
#[derive(Debug, Clone, PartialEq)]
pub struct Controller {
    spec: ControllerSpec,
    config: SelfTuningConfig,
    state: SelfTuningState,
    w0: Vec<f64>,
    fs: Option<f64>,
    identity: u32,
}

/// Checks of a sample rate: finite and > 0.
fn check_fs(fs: Option<f64>) -> Result<(), FormatError> {
    match fs {
        Some(fs) if !(fs.is_finite() && fs > 0.0) => Err(FormatError::Value {
            name: "fs",
            need: "a finite sample rate > 0",
        }),
        _ => Ok(()),
    }
}

impl Controller {
    /// Build from a spec, guard rails, initial weights (`None`: zeros; else finite and
    /// within [`Limits::check_weights`]) and the sample rate the filters were designed for.
    /// Its identity is the CRC-32 of [`Self::to_bytes`].
    pub fn new(
        spec: ControllerSpec,
        guard: GuardConfig,
        w0: Option<&[f64]>,
        fs: Option<f64>,
    ) -> Result<Self, FormatError> {
        check_fs(fs)?;
        let config = SelfTuningConfig::new(&spec)?.with_guard(guard)?;
        let mut state = config.new_state();
        let w0 = match w0 {
            Some(w) => {
                Limits::DEFAULT.check_weights("w0", w, config.guard().w_norm_max)?;
                state.set_weights(w).map_err(|e| match e {
                    ConfigError::NonFinite { index, .. } => {
                        ConfigError::NonFinite { what: "w0", index }
                    }
                    ConfigError::Size { expected, got, .. } => ConfigError::Size {
                        what: "w0",
                        expected,
                        got,
                    },
                    e => e,
                })?;
                w.to_vec()
            }
            None => alloc::vec![0.0; config.n_weights()],
        };
        let mut c = Self {
            spec,
            config,
            state,
            w0,
            fs,
            identity: 0,
        };
        c.identity = file_crc(&c.to_bytes());
        Ok(c)
    }

    /// Read a controller file (kind 1): the spec, the guard parameters, the weights `w`
    /// (the initial weights) and, when present, the sample rate `fs`; other entries
    /// (`meta.*`, `w_star`) are ignored. Its identity is the file's CRC-32.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, FormatError> {
        Self::from_bytes_with(bytes, &Limits::DEFAULT)
    }

    /// [`Self::from_bytes`] within `limits` (docs/export-format.md): every size the file
    /// declares, and the run-time state they call for, is checked before it is allocated;
    /// the weights must pass [`Limits::check_weights`] with the file's `w_norm_max`.
    pub fn from_bytes_with(bytes: &[u8], limits: &Limits) -> Result<Self, FormatError> {
        let c = Container::parse_kind_with(bytes, KIND_CONTROLLER, limits)?;
        let spec = ControllerSpec::read(&c)?;
        spec.check_state_size(limits)?;
        let guard = file::read_guard(&c, spec.dims.n_act)?;
        let fs = match c.get("fs") {
            Some(_) => Some(c.f64_scalar("fs")?),
            None => None,
        };
        check_fs(fs)?;
        let config = SelfTuningConfig::new(&spec)?.with_guard(guard)?;
        let shape = [spec.dims.n_act as u64, config.n_regressor() as u64];
        let (w, _) = c.f64_array("w", &shape)?;
        limits.check_weights("w", &w, config.guard().w_norm_max)?;
        let mut state = config.new_state();
        state.set_weights(&w)?;
        Ok(Self {
            spec,
            config,
            state,
            w0: w,
            fs,
            identity: file_crc(bytes),
        })
    }

    /// The controller file of this controller with its initial weights.
    pub fn to_bytes(&self) -> Vec<u8> {
        self.file_bytes(&self.w0, |_| {})
    }

    /// A controller file of this controller with the weights `w` (`n_weights` values; the
    /// caller checks the length) as its initial weights, and `extra` entries (`meta.*`)
    /// written after the others.
    pub fn file_bytes(&self, w: &[f64], extra: impl FnOnce(&mut Writer)) -> Vec<u8> {
        let mut f = Writer::new(KIND_CONTROLLER);
        self.spec.write(&mut f);
        if let Some(fs) = self.fs {
            f.f64("fs", &[], &[fs]);
        }
        let shape = [
            self.spec.dims.n_act as u64,
            self.config.n_regressor() as u64,
        ];
        f.f64("w", &shape, w);
        file::write_guard(&mut f, self.config.guard(), self.spec.dims.n_act);
        extra(&mut f);
        f.finish()
    }

    /// A checkpoint of the current weights, tied to this controller's identity.
    pub fn checkpoint(&self) -> Vec<u8> {
        file::checkpoint_bytes(&Checkpoint {
            weights: self.state.weights().to_vec(),
            n_regressor: self.config.n_regressor(),
            n_act: self.config.n_act(),
            samples: self.state.guard().samples(),
            faults_latched: self.state.faults_latched(),
            controller_crc: self.identity,
        })
    }

    /// Load the weights of a checkpoint: it must be well formed, of this controller's sizes
    /// and, when it records one, of this controller's identity, and its weights within this
    /// controller's `w_norm_max` ([`Limits::check_weights`]). The weights become the last
    /// good weights; nothing changes on error.
    pub fn restore(&mut self, bytes: &[u8]) -> Result<(), FormatError> {
        let cp = file::load_checkpoint(bytes)?;
        let (nr, na) = (self.config.n_regressor(), self.config.n_act());
        if (cp.n_regressor, cp.n_act) != (nr, na) {
            return Err(ConfigError::CheckpointSizes {
                n_act: cp.n_act,
                n_regressor: cp.n_regressor,
                want_n_act: na,
                want_n_regressor: nr,
            }
            .into());
        }
        if cp.controller_crc != 0 && cp.controller_crc != self.identity {
            return Err(ConfigError::CheckpointIdentity {
                got: cp.controller_crc,
                want: self.identity,
            }
            .into());
        }
        let w_norm_max = self.config.guard().w_norm_max;
        Limits::DEFAULT.check_weights("w", &cp.weights, w_norm_max)?;
        Ok(self.state.set_weights(&cp.weights)?)
    }

    /// Back to how it was built: every filter state and the guard zeroed, the weights set
    /// to the initial weights (they also become the last good ones); the adapt flag is kept.
    pub fn reset(&mut self) {
        self.state.reset();
        // Length and finiteness were checked when built.
        let _ = self.state.set_weights(&self.w0);
    }

    /// One sample ([`SelfTuningConfig::step`]).
    #[inline]
    pub fn step(&mut self, a0: &[f64], a1: &[f64], u: &mut [f64]) -> f64 {
        self.config.step(&mut self.state, a0, a1, u)
    }

    /// The validated configuration.
    pub fn config(&self) -> &SelfTuningConfig {
        &self.config
    }

    /// The spec it was built from.
    pub fn spec(&self) -> &ControllerSpec {
        &self.spec
    }

    /// The state: weights, filter states, guard.
    pub fn state(&self) -> &SelfTuningState {
        &self.state
    }

    /// The state, to set weights, freeze or resume.
    pub fn state_mut(&mut self) -> &mut SelfTuningState {
        &mut self.state
    }

    /// Configuration and state together, e.g. to run a block.
    pub fn parts_mut(&mut self) -> (&SelfTuningConfig, &mut SelfTuningState) {
        (&self.config, &mut self.state)
    }

    /// The initial weights.
    pub fn initial_weights(&self) -> &[f64] {
        &self.w0
    }

    /// The sample rate the filters were designed for, if known.
    pub fn fs(&self) -> Option<f64> {
        self.fs
    }

    /// The CRC-32 of the controller file it was read from, or of [`Self::to_bytes`] when
    /// built; checkpoints carry it.
    pub fn identity(&self) -> u32 {
        self.identity
    }
}

/// The CRC-32 a file's trailer holds.
fn file_crc(bytes: &[u8]) -> u32 {
    crc32(&bytes[..bytes.len().saturating_sub(4)])
}
