//! `hm_controller_*` and `hm_checkpoint_*`: the self-tuning controller with its guard rails
//! behind an opaque handle, loaded from an exported controller file (docs/export-format.md)
//! or built entry by entry (`hm_spec_*`, spec.rs), and its weights saved atomically.

use std::{
    ffi::{c_char, CStr},
    io,
    path::{Path, PathBuf},
    ptr,
};

use hardmount_core::{
    container::Limits, flags, fsio, BadDataPolicy, ConfigError, Controller, FormatError,
    GuardConfig, SelfTuningState,
};

use crate::{
    create_handle, destroy_handle, fail, guard, handle_mut, handle_ref, input, output, Handle,
    HM_ERR_CONFIG, HM_ERR_DIMENSION, HM_ERR_FORMAT, HM_ERR_IO, HM_ERR_MISMATCH, HM_ERR_NONFINITE,
    HM_ERR_NULL, HM_ERR_PANIC, HM_ERR_VERSION, HM_OK,
};

/// A sensor sample was NaN or infinite (the sample was skipped).
pub const HM_FAULT_NONFINITE_INPUT: u32 = 1 << 0;
/// A sensor sample exceeded its range `a0_max` / `a1_max` (the sample was skipped).
pub const HM_FAULT_OUT_OF_RANGE: u32 = 1 << 1;
/// A sensor channel repeated one value `stuck_after` times (off unless configured).
pub const HM_FAULT_STUCK_INPUT: u32 = 1 << 2;
/// An output was clamped to its actuator limit; no adaptation on that sample.
pub const HM_FAULT_SATURATED: u32 = 1 << 3;
/// The weights diverged (non-finite, norm or cost bound).
pub const HM_FAULT_DIVERGED: u32 = 1 << 4;
/// The weights were restored from the last good snapshot.
pub const HM_FAULT_ROLLED_BACK: u32 = 1 << 5;
/// A computed output was not finite; filter states were reset.
pub const HM_FAULT_NONFINITE_OUTPUT: u32 = 1 << 6;
/// The output is the bad-data policy's (held or ramping to zero).
pub const HM_FAULT_HOLDING: u32 = 1 << 7;
/// Adaptation is suspended until enough good samples have passed.
pub const HM_FAULT_RECOVERING: u32 = 1 << 8;

/// Bad-data policy: hold the last good output.
pub const HM_BAD_DATA_HOLD: i32 = 0;
/// Bad-data policy: ramp the last good output to zero over `ramp_samples`.
pub const HM_BAD_DATA_RAMP_TO_ZERO: i32 = 1;

/// Guard-rail parameters (docs/guard-rails.md); `hm_guard_defaults` fills the defaults.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct HmGuardParams {
    /// Good sample: every `|a0_i| <= a0_max` (> 0, `INFINITY`: finiteness only).
    pub a0_max: f64,
    /// Good sample: every `|a1_i| <= a1_max`.
    pub a1_max: f64,
    /// `n_act` actuator limits `|u_i| <= u_max[i]` (each > 0), or NULL for none.
    pub u_max: *const f64,
    /// `HM_BAD_DATA_HOLD` or `HM_BAD_DATA_RAMP_TO_ZERO`.
    pub on_bad_data: i32,
    /// Ramp length in samples (>= 1) for `HM_BAD_DATA_RAMP_TO_ZERO`.
    pub ramp_samples: u32,
    /// Divergence when `||w||_2 > w_norm_max` (`INFINITY`: off).
    pub w_norm_max: f64,
    /// Divergence when the averaged normalized cost exceeds this times its reference (> 1).
    pub cost_ratio: f64,
    /// Samples of the cost average (>= 1).
    pub cost_window: u32,
    /// The cost test needs the weights moved by this fraction of the last good ones (>= 0).
    pub cost_min_drift: f64,
    /// Samples of high cost with unmoved weights after which the reference is renewed.
    pub cost_settle: u32,
    /// The cost reference may double once per this many samples (>= 1).
    pub cost_drift: u32,
    /// Samples between weight snapshots (>= 1).
    pub snapshot_every: u32,
    /// Good samples before adaptation resumes after a fault.
    pub recover_after: u32,
    /// Repeats of one value that make a channel stuck (0: off).
    pub stuck_after: u32,
    /// Samples over which the output returns to the control law after bad data (0: at once).
    pub resume_samples: u32,
    /// Divergence when a1 stays above this times its estimate without feedforward, or times
    /// its level per unit floor power measured before adapting (> 1, `INFINITY`: off).
    pub off_ratio: f64,
}

/// Status of a controller, filled by `hm_controller_status`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
pub struct HmStatus {
    /// Fault bits of the last sample (`HM_FAULT_*`).
    pub faults: u32,
    /// Fault bits raised since the last `hm_controller_clear_faults`.
    pub faults_latched: u32,
    /// 1 unless frozen by `hm_controller_freeze`.
    pub adapting: i32,
    /// 1 while the guard suspends adaptation after a fault.
    pub recovering: i32,
    /// Samples stepped since creation or reset.
    pub samples: u64,
    /// Samples with bad sensor data (skipped).
    pub bad_samples: u64,
    /// Samples with a clamped output.
    pub saturated_samples: u64,
    /// Rollbacks to the last good weights.
    pub rollbacks: u64,
}

/// Opaque self-tuning controller: the core's deployable controller (configuration, state,
/// initial weights, guard rails and identity).
pub struct HmController {
    ctl: Controller,
    /// Set when a panic was caught inside a call: the state may be inconsistent.
    poisoned: bool,
}

impl HmController {
    pub(crate) fn new(ctl: Controller) -> Self {
        Self {
            ctl,
            poisoned: false,
        }
    }
}

impl Handle for HmController {
    const MAGIC: u64 = u64::from_le_bytes(*b"hm:ctl:1");
    const WHAT: &'static str = "controller";
}

pub(crate) fn format_err(e: FormatError) -> i32 {
    let code = match e {
        FormatError::UnsupportedVersion { .. } => HM_ERR_VERSION,
        FormatError::Config(
            ConfigError::CheckpointSizes { .. } | ConfigError::CheckpointIdentity { .. },
        ) => HM_ERR_MISMATCH,
        FormatError::Config(_) => HM_ERR_CONFIG,
        _ => HM_ERR_FORMAT,
    };
    fail(code, e)
}

/// `HM_ERR_IO` for an error reading or writing `path`.
fn io_err(path: &Path) -> impl FnOnce(io::Error) -> i32 + '_ {
    move |e| fail(HM_ERR_IO, format!("{}: {e}", path.display()))
}

fn from_bytes(bytes: &[u8]) -> Result<HmController, i32> {
    Ok(HmController::new(
        Controller::from_bytes(bytes).map_err(format_err)?,
    ))
}

/// A Rust path from a C string.
///
/// # Safety
/// `path` must be NULL or a NUL-terminated string.
unsafe fn path_of(path: *const c_char) -> Result<PathBuf, i32> {
    if path.is_null() {
        return Err(fail(HM_ERR_NULL, "path is NULL"));
    }
    // SAFETY: non-null and NUL-terminated by the caller's guarantee.
    let s = unsafe { CStr::from_ptr(path) };
    let s = s
        .to_str()
        .map_err(|_| fail(HM_ERR_IO, "path is not valid UTF-8"))?;
    Ok(PathBuf::from(s))
}

/// The bytes of the file at the C string `path`.
///
/// # Safety
/// As [`path_of`].
unsafe fn read_path(path: *const c_char) -> Result<Vec<u8>, i32> {
    // SAFETY: forwarded from the caller.
    let path = unsafe { path_of(path) }?;
    fsio::read_bounded(&path, Limits::DEFAULT.max_file_bytes).map_err(io_err(&path))
}

/// Load a controller from an exported controller file (`hardmount export`). The checksum,
/// version and every array are checked; returns NULL on error with `*status_out` set
/// (`HM_ERR_IO`, `HM_ERR_FORMAT`, `HM_ERR_VERSION`, `HM_ERR_CONFIG`) and the reason in
/// `hm_last_error`.
///
/// # Safety
/// `path` must be NULL or a NUL-terminated string; `status_out` must be NULL or point to a
/// writable `int32_t`.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_create_from_file(
    path: *const c_char,
    status_out: *mut i32,
) -> *mut HmController {
    // SAFETY: forwarded from the caller.
    let made = || from_bytes(&unsafe { read_path(path) }?);
    // SAFETY: forwarded from the caller.
    unsafe { create_handle(status_out, made) }
}

/// Load a controller from the `len` bytes of a controller file at `data` (copied).
///
/// # Safety
/// `data` must point to `len` readable bytes (or be NULL with `len` 0); `status_out` must
/// be NULL or point to a writable `int32_t`.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_create_from_bytes(
    data: *const u8,
    len: usize,
    status_out: *mut i32,
) -> *mut HmController {
    let made = || {
        let max = Limits::DEFAULT.max_file_bytes;
        if len as u64 > max {
            return Err(fail(
                HM_ERR_FORMAT,
                format!("{len} bytes is larger than a controller file may be ({max} bytes)"),
            ));
        }
        let bytes = match (len, data.is_null()) {
            (0, _) => &[][..],
            (_, true) => return Err(fail(HM_ERR_NULL, "data is NULL")),
            // SAFETY: non-null with `len` readable bytes by the caller's guarantee.
            _ => unsafe { std::slice::from_raw_parts(data, len) },
        };
        from_bytes(bytes)
    };
    // SAFETY: forwarded from the caller.
    unsafe { create_handle(status_out, made) }
}

/// Fill `out` with the default guard parameters (no actuator limits).
///
/// # Safety
/// `out` must be NULL or point to a writable `HmGuardParams`.
#[no_mangle]
pub unsafe extern "C" fn hm_guard_defaults(out: *mut HmGuardParams) -> i32 {
    // SAFETY: the caller guarantees `out` is NULL or writable.
    let Some(out) = (unsafe { out.as_mut() }) else {
        return fail(HM_ERR_NULL, "out is NULL");
    };
    *out = guard_params(&GuardConfig::default());
    HM_OK
}

/// `g` as C parameters (`u_max` NULL: none; the pointer of `g`'s own limits otherwise,
/// valid while `g` lives).
fn guard_params(g: &GuardConfig) -> HmGuardParams {
    HmGuardParams {
        a0_max: g.a0_max,
        a1_max: g.a1_max,
        u_max: if g.u_max.is_empty() {
            ptr::null()
        } else {
            g.u_max.as_ptr()
        },
        on_bad_data: g.on_bad_data.code() as i32,
        ramp_samples: g.ramp_samples,
        w_norm_max: g.w_norm_max,
        cost_ratio: g.cost_ratio,
        cost_window: g.cost_window,
        cost_min_drift: g.cost_min_drift,
        cost_settle: g.cost_settle,
        cost_drift: g.cost_drift,
        snapshot_every: g.snapshot_every,
        recover_after: g.recover_after,
        stuck_after: g.stuck_after,
        resume_samples: g.resume_samples,
        off_ratio: g.off_ratio,
    }
}

/// # Safety
/// `g` must be NULL or point to a valid `HmGuardParams` whose `u_max` is NULL or holds
/// `n_act` doubles.
pub(crate) unsafe fn guard_config(
    g: *const HmGuardParams,
    n_act: usize,
) -> Result<GuardConfig, i32> {
    // SAFETY: the caller guarantees `g` is NULL or valid.
    let Some(g) = (unsafe { g.as_ref() }) else {
        return Ok(GuardConfig::default());
    };
    let u_max = if g.u_max.is_null() {
        Vec::new()
    } else {
        // SAFETY: non-null with `n_act` doubles by the caller's guarantee.
        unsafe { input(g.u_max, n_act) }?.to_vec()
    };
    let on_bad_data = u64::try_from(g.on_bad_data)
        .ok()
        .and_then(BadDataPolicy::from_code)
        .ok_or_else(|| {
            fail(
                HM_ERR_CONFIG,
                format!(
                    "on_bad_data must be HM_BAD_DATA_HOLD or HM_BAD_DATA_RAMP_TO_ZERO, got {}",
                    g.on_bad_data
                ),
            )
        })?;
    Ok(GuardConfig {
        a0_max: g.a0_max,
        a1_max: g.a1_max,
        u_max,
        on_bad_data,
        ramp_samples: g.ramp_samples,
        w_norm_max: g.w_norm_max,
        cost_ratio: g.cost_ratio,
        cost_window: g.cost_window,
        cost_min_drift: g.cost_min_drift,
        cost_settle: g.cost_settle,
        cost_drift: g.cost_drift,
        snapshot_every: g.snapshot_every,
        recover_after: g.recover_after,
        stuck_after: g.stuck_after,
        resume_samples: g.resume_samples,
        off_ratio: g.off_ratio,
    })
}

/// Borrow a live handle (`HM_ERR_NULL`, or `HM_ERR_HANDLE` for a destroyed or foreign
/// one).
///
/// # Safety
/// `h` must be NULL or point to at least 8 readable bytes; if it is a live handle, no other
/// thread may use it meanwhile.
unsafe fn handle<'a>(h: *mut HmController) -> Result<&'a mut HmController, i32> {
    // SAFETY: forwarded from the caller.
    unsafe { handle_mut(h) }
}

/// Run `f` on the handle, catching panics (which poison it).
///
/// # Safety
/// As [`handle`].
unsafe fn with(h: *mut HmController, f: impl FnOnce(&mut HmController) -> Result<(), i32>) -> i32 {
    // SAFETY: forwarded from the caller.
    let c = match unsafe { handle(h) } {
        Ok(c) => c,
        Err(code) => return code,
    };
    if c.poisoned {
        return fail(
            HM_ERR_PANIC,
            "controller handle is unusable after an internal error",
        );
    }
    let r = guard(|| f(&mut *c));
    if r == Err(HM_ERR_PANIC) {
        c.poisoned = true;
    }
    r.err().unwrap_or(HM_OK)
}

/// A getter's view of a live handle, or `None` (with `hm_last_error` set).
///
/// # Safety
/// As [`handle`].
unsafe fn peek<'a>(h: *const HmController) -> Option<&'a HmController> {
    // SAFETY: forwarded from the caller.
    unsafe { handle_ref(h) }.ok()
}

/// [`with`] for a change of the state that cannot fail.
///
/// # Safety
/// As [`handle`].
unsafe fn with_state(h: *mut HmController, f: impl FnOnce(&mut SelfTuningState)) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe {
        with(h, |c| {
            f(c.ctl.state_mut());
            Ok(())
        })
    }
}

/// `HM_ERR_DIMENSION` unless `len` is the number of weights of `c`.
fn check_weights_len(c: &HmController, len: usize) -> Result<(), i32> {
    let nw = c.ctl.config().n_weights();
    if len != nw {
        return Err(fail(
            HM_ERR_DIMENSION,
            format!("len must be {nw}, got {len}"),
        ));
    }
    Ok(())
}

/// One sample: measured `a0` (`n_ref` doubles) and `a1` (`n_sens` doubles) in, `u`
/// (`n_act` doubles) out. Returns `HM_OK` for every sample, also a bad one: NaN, infinite
/// or out-of-range inputs are handled by the guard rails (see `hm_controller_faults`) and
/// `u` is always finite. `HM_ERR_NULL` for a NULL pointer (nothing is changed);
/// `HM_ERR_PANIC` (with `u` zeroed) for an internal error.
///
/// # Safety
/// `h` must be NULL or a live handle used by no other thread; `a0`, `a1`, `u` must be NULL
/// or hold `n_ref`, `n_sens`, `n_act` doubles, and `u` must not overlap them.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_step(
    h: *mut HmController,
    a0: *const f64,
    a1: *const f64,
    u: *mut f64,
) -> i32 {
    // SAFETY: forwarded from the caller.
    let (nr, ns, na) = match unsafe { handle(h) } {
        Ok(c) => {
            let cfg = c.ctl.config();
            (cfg.n_ref(), cfg.n_sens(), cfg.n_act())
        }
        Err(c) => return c,
    };
    if (nr > 0 && a0.is_null()) || (ns > 0 && a1.is_null()) || (na > 0 && u.is_null()) {
        return fail(HM_ERR_NULL, "a0, a1 or u is NULL");
    }
    // SAFETY: forwarded from the caller.
    let r = unsafe {
        with(h, |c| {
            // SAFETY: non-null (checked above) with the lengths the caller guarantees; `u`
            // overlaps neither input.
            let (a0, a1, u) = (input(a0, nr)?, input(a1, ns)?, output(u, na)?);
            c.ctl.step(a0, a1, u);
            Ok(())
        })
    };
    if r == HM_ERR_PANIC && na > 0 {
        // SAFETY: non-null with `na` doubles by the caller's guarantee; no borrow is live.
        unsafe { std::slice::from_raw_parts_mut(u, na) }.fill(0.0);
    }
    r
}

/// Stop adapting: the weights stay bit-identical while every filter keeps running.
///
/// # Safety
/// `h` must be NULL or a live handle used by no other thread.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_freeze(h: *mut HmController) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe { with_state(h, SelfTuningState::freeze) }
}

/// Adapt again from the current weights.
///
/// # Safety
/// `h` must be NULL or a live handle used by no other thread.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_resume(h: *mut HmController) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe { with_state(h, SelfTuningState::resume) }
}

/// Back to how it was created: every filter state and the guard's flags and counters
/// zeroed, the weights back to the initial weights (the file's, or `w0`); the adapt flag is
/// kept. The same meaning as `reset()` in Python.
///
/// # Safety
/// `h` must be NULL or a live handle used by no other thread.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_reset(h: *mut HmController) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe {
        with(h, |c| {
            c.ctl.reset();
            Ok(())
        })
    }
}

/// Copy the weights (`W` row by row, `n_act * n_regressor` values) into `out`; `len` must be
/// `hm_controller_n_weights(h)` (`HM_ERR_DIMENSION` otherwise).
///
/// # Safety
/// `h` must be NULL or a live handle used by no other thread; `out` must hold `len`
/// doubles.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_get_weights(
    h: *mut HmController,
    out: *mut f64,
    len: usize,
) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe {
        with(h, |c| {
            check_weights_len(c, len)?;
            let out = output(out, len).map_err(|e| fail(e, "out is NULL"))?;
            out.copy_from_slice(c.ctl.state().weights());
            Ok(())
        })
    }
}

/// Replace the weights between samples (bumpless; they become the last good weights).
/// `HM_ERR_DIMENSION` when `len` is not `n_weights`, `HM_ERR_NONFINITE` for a NaN or
/// infinity, `HM_ERR_CONFIG` for weights beyond the bounds a loaded file's pass (the guard's
/// `w_norm_max`, `Limits::max_w_norm`); nothing changed on an error.
///
/// # Safety
/// `h` must be NULL or a live handle used by no other thread; `w` must hold `len` doubles.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_set_weights(
    h: *mut HmController,
    w: *const f64,
    len: usize,
) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe {
        with(h, |c| {
            check_weights_len(c, len)?;
            let w = input(w, len).map_err(|e| fail(e, "w is NULL"))?;
            let w_norm_max = c.ctl.config().guard().w_norm_max;
            c.ctl
                .state_mut()
                .set_weights_within(w, w_norm_max)
                .map_err(|e| match e {
                    ConfigError::WeightNorm { .. } => fail(HM_ERR_CONFIG, e),
                    _ => fail(HM_ERR_NONFINITE, e),
                })
        })
    }
}

/// Fault bits of the last sample (`HM_FAULT_*`); 0 for NULL.
///
/// # Safety
/// `h` must be NULL or a live handle used by no other thread.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_faults(h: *const HmController) -> u32 {
    // SAFETY: forwarded from the caller.
    unsafe { peek(h) }.map_or(0, |c| c.ctl.state().faults())
}

/// Fault bits raised since the last `hm_controller_clear_faults`; 0 for NULL.
///
/// # Safety
/// `h` must be NULL or a live handle used by no other thread.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_faults_latched(h: *const HmController) -> u32 {
    // SAFETY: forwarded from the caller.
    unsafe { peek(h) }.map_or(0, |c| c.ctl.state().faults_latched())
}

/// Clear the latched fault bits.
///
/// # Safety
/// `h` must be NULL or a live handle used by no other thread.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_clear_faults(h: *mut HmController) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe { with_state(h, SelfTuningState::clear_faults) }
}

/// Fill `out` with the controller's status.
///
/// # Safety
/// `h` must be NULL or a live handle used by no other thread; `out` must be NULL or point
/// to a writable `HmStatus`.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_status(h: *const HmController, out: *mut HmStatus) -> i32 {
    // SAFETY: forwarded from the caller.
    let c = match unsafe { handle_ref(h) } {
        Ok(c) => c,
        Err(code) => return code,
    };
    // SAFETY: the caller guarantees `out` is NULL or writable.
    let Some(out) = (unsafe { out.as_mut() }) else {
        return fail(HM_ERR_NULL, "out is NULL");
    };
    let g = c.ctl.state().guard();
    let n = g.counts();
    let bit = |f: u32| n[f.trailing_zeros() as usize];
    *out = HmStatus {
        faults: g.faults(),
        faults_latched: g.latched(),
        adapting: i32::from(c.ctl.state().is_adapting()),
        recovering: i32::from(g.recovering(c.ctl.config().guard().recover_after)),
        samples: g.samples(),
        bad_samples: bit(flags::HOLDING),
        saturated_samples: bit(flags::SATURATED),
        rollbacks: bit(flags::ROLLED_BACK),
    };
    HM_OK
}

/// Number of floor sensors (`a0`); 0 for NULL.
///
/// # Safety
/// `h` must be NULL or a live handle.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_n_ref(h: *const HmController) -> usize {
    // SAFETY: forwarded from the caller.
    unsafe { peek(h) }.map_or(0, |c| c.ctl.config().n_ref())
}

/// Number of platform sensors (`a1`); 0 for NULL.
///
/// # Safety
/// `h` must be NULL or a live handle.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_n_sens(h: *const HmController) -> usize {
    // SAFETY: forwarded from the caller.
    unsafe { peek(h) }.map_or(0, |c| c.ctl.config().n_sens())
}

/// Number of actuators (`u`); 0 for NULL.
///
/// # Safety
/// `h` must be NULL or a live handle.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_n_act(h: *const HmController) -> usize {
    // SAFETY: forwarded from the caller.
    unsafe { peek(h) }.map_or(0, |c| c.ctl.config().n_act())
}

/// Number of weights, `n_act * n_regressor` (`2 n_ref` for the paper's basis); 0 for NULL.
///
/// # Safety
/// `h` must be NULL or a live handle.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_n_weights(h: *const HmController) -> usize {
    // SAFETY: forwarded from the caller.
    unsafe { peek(h) }.map_or(0, |c| c.ctl.config().n_weights())
}

/// Sample rate in Hz recorded in the controller file (0 if unknown or NULL).
///
/// # Safety
/// `h` must be NULL or a live handle.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_fs(h: *const HmController) -> f64 {
    // SAFETY: forwarded from the caller.
    unsafe { peek(h) }.map_or(0.0, |c| c.ctl.fs().unwrap_or(0.0))
}

/// Free a handle: `HM_OK`; NULL is ignored. A destroyed (double destroy) or foreign handle
/// is refused with `HM_ERR_HANDLE` and nothing is freed.
///
/// # Safety
/// `h` must be NULL or point to at least 8 readable bytes (see `HM_ERR_HANDLE` for what
/// remains undefined); it is invalid afterwards.
#[no_mangle]
pub unsafe extern "C" fn hm_controller_destroy(h: *mut HmController) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe { destroy_handle(h) }
}

/// Save the current weights as a checkpoint file (docs/export-format.md, kind 2),
/// atomically: a crash at any moment leaves the previous checkpoint loadable.
///
/// # Safety
/// `h` must be NULL or a live handle used by no other thread; `path` must be NULL or a
/// NUL-terminated string.
#[no_mangle]
pub unsafe extern "C" fn hm_checkpoint_save(h: *mut HmController, path: *const c_char) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe {
        with(h, |c| {
            let path = path_of(path)?;
            let _ = fsio::clean_stale_temporaries(&path);
            fsio::write_atomic(&path, &c.ctl.checkpoint()).map_err(io_err(&path))
        })
    }
}

/// Load weights from a checkpoint file: checksum and version checked, sizes must match
/// (`HM_ERR_MISMATCH`), and so must the controller file's CRC when both are known. The
/// weights become the last good weights. Nothing changes on error.
///
/// # Safety
/// `h` must be NULL or a live handle used by no other thread; `path` must be NULL or a
/// NUL-terminated string.
#[no_mangle]
pub unsafe extern "C" fn hm_checkpoint_load(h: *mut HmController, path: *const c_char) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe {
        with(h, |c| {
            let bytes = read_path(path)?;
            c.ctl.restore(&bytes).map_err(format_err)
        })
    }
}

#[cfg(test)]
mod tests;
