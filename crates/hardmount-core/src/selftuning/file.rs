//! Controller files and weight checkpoints (docs/export-format.md) on top of the
//! [`container`](crate::container): what the real-time controller needs, by name.

use alloc::{vec, vec::Vec};

use super::guard::{BadDataPolicy, GuardConfig};
use super::{SelfTuningConfig, SelfTuningSpec, SelfTuningState, SsMatrices};
use crate::container::{
    crc32, Container, FormatError, Shape, Writer, KIND_CONTROLLER, KIND_WEIGHTS,
};

const ANY: u64 = Shape::ANY;

/// A controller read from a file: the validated configuration (guard included), the
/// weights, the sample rate and the file's CRC-32 (to tie checkpoints to it).
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerFile {
    /// Coefficients and guard rails.
    pub config: SelfTuningConfig,
    /// `w` (`n_act * 2 n_ref`), `W` row by row.
    pub weights: Vec<f64>,
    /// Sample rate the filters were discretized for, Hz.
    pub fs: f64,
    /// CRC-32 of the whole file (its trailer).
    pub crc: u32,
}

impl ControllerFile {
    /// A state with the file's weights.
    pub fn new_state(&self) -> SelfTuningState {
        let mut s = self.config.new_state();
        // Length and finiteness were checked when the file was read.
        let _ = s.set_weights(&self.weights);
        s
    }
}

fn sos(c: &Container<'_>, name: &'static str) -> Result<Vec<[f64; 6]>, FormatError> {
    let (v, _) = c.f64_array(name, &[ANY, 6])?;
    Ok(v.chunks_exact(6)
        .map(|r| {
            let mut a = [0.0; 6];
            a.copy_from_slice(r);
            a
        })
        .collect())
}

fn u32_count(c: &Container<'_>, name: &'static str) -> Result<u32, FormatError> {
    Ok(c.count(name, u64::from(u32::MAX))? as u32)
}

/// Largest size accepted for `n_ref`, `n_sens`, `n_act`.
const MAX_CHANNELS: u64 = 4096;

/// Read a controller file (kind 1): every kernel argument, `fs`, `w` and the guard
/// parameters are required; other entries (`meta.*`, `w_star`) are ignored.
pub fn load_controller(bytes: &[u8]) -> Result<ControllerFile, FormatError> {
    let c = Container::parse_kind(bytes, KIND_CONTROLLER)?;
    let nr = c.count("n_ref", MAX_CHANNELS)?;
    let ns = c.count("n_sens", MAX_CHANNELS)?;
    let na = c.count("n_act", MAX_CHANNELS)?;
    let fs = c.f64_scalar("fs")?;
    if !(fs.is_finite() && fs > 0.0) {
        return Err(FormatError::Value {
            name: "fs",
            need: "a finite sample rate > 0",
        });
    }
    let h = sos(&c, "h_sos")?;
    let n = sos(&c, "n_sos")?;
    let d = [
        sos(&c, "deriv_sos.0")?,
        sos(&c, "deriv_sos.1")?,
        sos(&c, "deriv_sos.2")?,
    ];
    let (mix_a, sa) = c.f64_array("mix_a", &[ANY, ANY])?;
    let nm = sa.dims()[0];
    if sa.dims()[1] != nm {
        return Err(FormatError::WrongShape {
            name: "mix_a",
            expected: Shape::new(&[nm, nm]),
            got: sa,
        });
    }
    let (mix_b, _) = c.f64_array("mix_b", &[nm, 3 * ns])?;
    let (mix_c, _) = c.f64_array("mix_c", &[na, nm])?;
    let (mix_d, _) = c.f64_array("mix_d", &[na, 3 * ns])?;
    let fb_sos = match c.get("fb_sos") {
        Some(_) => Some(sos(&c, "fb_sos")?),
        None => None,
    };
    let fb_gain = match c.get("fb_gain") {
        Some(_) => Some(c.f64_array("fb_gain", &[na, ns])?.0),
        None => None,
    };
    let (w, _) = c.f64_array("w", &[na, 2 * nr])?;
    let guard = GuardConfig {
        a0_max: c.f64_scalar("guard.a0_max")?,
        a1_max: c.f64_scalar("guard.a1_max")?,
        u_max: c.f64_array("guard.u_max", &[na])?.0,
        on_bad_data: match c.count("guard.on_bad_data", 1)? {
            0 => BadDataPolicy::Hold,
            _ => BadDataPolicy::RampToZero {
                samples: u32_count(&c, "guard.ramp_samples")?,
            },
        },
        w_norm_max: c.f64_scalar("guard.w_norm_max")?,
        cost_ratio: c.f64_scalar("guard.cost_ratio")?,
        cost_window: u32_count(&c, "guard.cost_window")?,
        cost_min_drift: c.f64_scalar("guard.cost_min_drift")?,
        cost_settle: u32_count(&c, "guard.cost_settle")?,
        cost_drift: u32_count(&c, "guard.cost_drift")?,
        snapshot_every: u32_count(&c, "guard.snapshot_every")?,
        recover_after: u32_count(&c, "guard.recover_after")?,
        stuck_after: u32_count(&c, "guard.stuck_after")?,
    };
    let spec = SelfTuningSpec {
        n_ref: nr as usize,
        n_sens: ns as usize,
        n_act: na as usize,
        h_sos: &h,
        beta: c.f64_scalar("beta")?,
        n_sos: &n,
        deriv_sos: [&d[0], &d[1], &d[2]],
        mixing: SsMatrices {
            n_states: nm as usize,
            a: &mix_a,
            b: &mix_b,
            c: &mix_c,
            d: &mix_d,
        },
        fb_sos: fb_sos.as_deref(),
        fb_gain: fb_gain.as_deref(),
        mu_bar: c.f64_scalar("mu_bar")?,
        eps: c.f64_scalar("eps")?,
    };
    let config = SelfTuningConfig::new(&spec)?.with_guard(guard)?;
    if let Some(index) = crate::first_non_finite(&w) {
        return Err(crate::ConfigError::NonFinite { what: "w", index }.into());
    }
    Ok(ControllerFile {
        config,
        weights: w,
        fs,
        crc: crc32(&bytes[..bytes.len() - 4]),
    })
}

fn put_sos(f: &mut Writer, name: &str, sos: &[[f64; 6]]) {
    let flat: Vec<f64> = sos.iter().flatten().copied().collect();
    f.f64(name, &[sos.len() as u64, 6], &flat);
}

/// Write a controller file (kind 1) from the spec it was built from; `w` must have
/// `n_act * 2 n_ref` values. Python's `hardmount.export.export_controller` writes the same
/// layout (plus `meta.*`).
pub fn controller_bytes(
    spec: &SelfTuningSpec<'_>,
    guard: &GuardConfig,
    fs: f64,
    w: &[f64],
) -> Vec<u8> {
    let (nr, ns, na) = (spec.n_ref as u64, spec.n_sens as u64, spec.n_act as u64);
    let m = spec.mixing;
    let nm = m.n_states as u64;
    let mut f = Writer::new(KIND_CONTROLLER);
    f.i64("n_ref", nr as i64)
        .i64("n_sens", ns as i64)
        .i64("n_act", na as i64)
        .f64("fs", &[], &[fs])
        .f64("beta", &[], &[spec.beta])
        .f64("mu_bar", &[], &[spec.mu_bar])
        .f64("eps", &[], &[spec.eps]);
    put_sos(&mut f, "h_sos", spec.h_sos);
    put_sos(&mut f, "n_sos", spec.n_sos);
    for (k, name) in ["deriv_sos.0", "deriv_sos.1", "deriv_sos.2"]
        .iter()
        .enumerate()
    {
        put_sos(&mut f, name, spec.deriv_sos[k]);
    }
    f.f64("mix_a", &[nm, nm], m.a)
        .f64("mix_b", &[nm, 3 * ns], m.b)
        .f64("mix_c", &[na, nm], m.c)
        .f64("mix_d", &[na, 3 * ns], m.d);
    if let Some(s) = spec.fb_sos {
        put_sos(&mut f, "fb_sos", s);
    }
    if let Some(g) = spec.fb_gain {
        f.f64("fb_gain", &[na, ns], g);
    }
    f.f64("w", &[na, 2 * nr], w);
    let u_max = if guard.u_max.is_empty() {
        vec![f64::INFINITY; spec.n_act]
    } else {
        guard.u_max.clone()
    };
    let (policy, ramp) = match guard.on_bad_data {
        BadDataPolicy::Hold => (0, 0),
        BadDataPolicy::RampToZero { samples } => (1, samples),
    };
    f.f64("guard.a0_max", &[], &[guard.a0_max])
        .f64("guard.a1_max", &[], &[guard.a1_max])
        .f64("guard.u_max", &[na], &u_max)
        .i64("guard.on_bad_data", policy)
        .i64("guard.ramp_samples", i64::from(ramp))
        .f64("guard.w_norm_max", &[], &[guard.w_norm_max])
        .f64("guard.cost_ratio", &[], &[guard.cost_ratio])
        .i64("guard.cost_window", i64::from(guard.cost_window))
        .f64("guard.cost_min_drift", &[], &[guard.cost_min_drift])
        .i64("guard.cost_settle", i64::from(guard.cost_settle))
        .i64("guard.cost_drift", i64::from(guard.cost_drift))
        .i64("guard.snapshot_every", i64::from(guard.snapshot_every))
        .i64("guard.recover_after", i64::from(guard.recover_after))
        .i64("guard.stuck_after", i64::from(guard.stuck_after));
    f.finish()
}

/// A weight checkpoint (kind 2).
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// `W` (`n_act x 2 n_ref`) row by row.
    pub weights: Vec<f64>,
    /// Floor sensors of the controller.
    pub n_ref: usize,
    /// Actuators of the controller.
    pub n_act: usize,
    /// Samples the controller had run when saved.
    pub samples: u64,
    /// Its latched fault bits when saved.
    pub faults_latched: u32,
    /// CRC-32 of the controller file it came from, 0 if unknown.
    pub controller_crc: u32,
}

/// The bytes of a checkpoint of `cp`.
pub fn checkpoint_bytes(cp: &Checkpoint) -> Vec<u8> {
    let mut f = Writer::new(KIND_WEIGHTS);
    f.f64("w", &[cp.n_act as u64, 2 * cp.n_ref as u64], &cp.weights)
        .i64("samples", cp.samples.min(i64::MAX as u64) as i64)
        .i64("faults_latched", i64::from(cp.faults_latched))
        .i64("controller_crc", i64::from(cp.controller_crc));
    f.finish()
}

/// Read a checkpoint (kind 2); the weights must be finite and `W` must have an even
/// number of columns.
pub fn load_checkpoint(bytes: &[u8]) -> Result<Checkpoint, FormatError> {
    let c = Container::parse_kind(bytes, KIND_WEIGHTS)?;
    let (w, shape) = c.f64_array("w", &[ANY, ANY])?;
    let (na, cols) = (shape.dims()[0], shape.dims()[1]);
    if cols % 2 != 0 || cols == 0 || na == 0 {
        return Err(FormatError::WrongShape {
            name: "w",
            expected: Shape::new(&[ANY, ANY]),
            got: shape,
        });
    }
    if let Some(index) = crate::first_non_finite(&w) {
        return Err(crate::ConfigError::NonFinite { what: "w", index }.into());
    }
    Ok(Checkpoint {
        weights: w,
        n_ref: (cols / 2) as usize,
        n_act: na as usize,
        samples: c.count("samples", i64::MAX as u64)?,
        faults_latched: u32_count(&c, "faults_latched")?,
        controller_crc: u32_count(&c, "controller_crc")?,
    })
}
