//! Controller files and weight checkpoints (docs/export-format.md) on top of the
//! [`container`](crate::container): the guard parameters by the table of
//! [`GuardConfig::FIELDS`], the checkpoint's entries. The controller's own entries are read
//! and written by [`ControllerSpec`](super::ControllerSpec), the whole file by
//! [`Controller`](super::controller::Controller).

use alloc::vec::Vec;

use super::guard::{BadDataPolicy, FieldKind, GuardConfig, GuardValue};
use crate::container::{Container, FormatError, Limits, Shape, Writer, KIND_WEIGHTS};
use crate::ConfigError;

/// Read the `guard.*` entries; a parameter newer than the file's format keeps its default.
pub fn read_guard(c: &Container<'_>, n_act: usize) -> Result<GuardConfig, FormatError> {
    let mut g = GuardConfig::default();
    for f in GuardConfig::FIELDS {
        if f.optional_in_files && c.get(f.key).is_none() {
            continue;
        }
        let v = match f.kind {
            FieldKind::F64 => GuardValue::F64(c.f64_scalar(f.key)?),
            FieldKind::U32 => GuardValue::U32(c.count(f.key, u64::from(u32::MAX))? as u32),
            FieldKind::PerActuator => {
                GuardValue::PerActuator(c.f64_array(f.key, &[n_act as u64])?.0)
            }
            FieldKind::Policy => {
                let code = c.count(f.key, u64::from(u32::MAX))?;
                GuardValue::Policy(BadDataPolicy::from_code(code).ok_or(FormatError::Value {
                    name: f.key,
                    need: "0 (hold) or 1 (ramp_to_zero)",
                })?)
            }
        };
        g.set(f.name, v)?;
    }
    Ok(g)
}

/// Write every `guard.*` entry; no actuator limits are written as infinities.
pub fn write_guard(w: &mut Writer, g: &GuardConfig, n_act: usize) {
    for f in GuardConfig::FIELDS {
        match g.get(f.name) {
            Some(GuardValue::F64(v)) => {
                w.f64(f.key, &[], &[v]);
            }
            Some(GuardValue::U32(v)) => {
                w.i64(f.key, i64::from(v));
            }
            Some(GuardValue::PerActuator(v)) if v.is_empty() => {
                w.f64(f.key, &[n_act as u64], &alloc::vec![f64::INFINITY; n_act]);
            }
            Some(GuardValue::PerActuator(v)) => {
                w.f64(f.key, &[v.len() as u64], &v);
            }
            Some(GuardValue::Policy(p)) => {
                w.i64(f.key, i64::from(p.code()));
            }
            None => {}
        }
    }
}

/// A weight checkpoint (kind 2).
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// `W` (`n_act x n_regressor`) row by row.
    pub weights: Vec<f64>,
    /// Length of the controller's regressor.
    pub n_regressor: usize,
    /// Actuators of the controller.
    pub n_act: usize,
    /// Samples the controller had run when saved.
    pub samples: u64,
    /// Its latched fault bits when saved.
    pub faults_latched: u32,
    /// Identity (CRC-32 of the controller file) of the controller it came from, 0 if
    /// unknown.
    pub controller_crc: u32,
}

impl Checkpoint {
    /// A checkpoint of `weights` (`n_act x n_regressor`, row by row) with no samples, faults
    /// or controller identity: both sizes at least 1, that many weights, each finite. Their
    /// norm is not bounded here: a load checks it against its controller's bounds.
    pub fn of(weights: Vec<f64>, n_act: usize, n_regressor: usize) -> Result<Self, ConfigError> {
        for (what, n) in [("n_act", n_act), ("n_regressor", n_regressor)] {
            if n == 0 {
                return Err(ConfigError::Empty { what });
            }
        }
        let expected = n_act.saturating_mul(n_regressor);
        if weights.len() != expected {
            return Err(ConfigError::Size {
                what: "w",
                expected,
                got: weights.len(),
            });
        }
        if let Some(index) = crate::first_non_finite(&weights) {
            return Err(ConfigError::NonFinite { what: "w", index });
        }
        Ok(Self {
            weights,
            n_regressor,
            n_act,
            samples: 0,
            faults_latched: 0,
            controller_crc: 0,
        })
    }
}

/// The bytes of a checkpoint of `cp`.
pub fn checkpoint_bytes(cp: &Checkpoint) -> Vec<u8> {
    let mut f = Writer::new(KIND_WEIGHTS);
    f.f64("w", &[cp.n_act as u64, cp.n_regressor as u64], &cp.weights)
        .i64("samples", cp.samples.min(i64::MAX as u64) as i64)
        .i64("faults_latched", i64::from(cp.faults_latched))
        .i64("controller_crc", i64::from(cp.controller_crc));
    f.finish()
}

/// Read a checkpoint (kind 2); `W` must be non-empty and its weights finite and within
/// [`Limits::max_w_norm`].
pub fn load_checkpoint(bytes: &[u8]) -> Result<Checkpoint, FormatError> {
    let c = Container::parse_kind(bytes, KIND_WEIGHTS)?;
    let (w, shape) = c.f64_array("w", &[Shape::ANY, Shape::ANY])?;
    let (na, cols) = (shape.dims()[0], shape.dims()[1]);
    if cols == 0 || na == 0 {
        return Err(FormatError::WrongShape {
            name: "w",
            expected: Shape::new(&[Shape::ANY, Shape::ANY]),
            got: shape,
        });
    }
    // No controller here, so no w_norm_max: the bound of every load (`restore` adds the
    // controller's).
    Limits::DEFAULT.check_weights("w", &w, f64::INFINITY)?;
    let u32_count = |name| c.count(name, u64::from(u32::MAX)).map(|v| v as u32);
    Ok(Checkpoint {
        weights: w,
        n_regressor: cols as usize,
        n_act: na as usize,
        samples: c.count("samples", i64::MAX as u64)?,
        faults_latched: u32_count("faults_latched")?,
        controller_crc: u32_count("controller_crc")?,
    })
}
