//! `hm_spec_*`: a controller spec given entry by entry (the entries of a controller file,
//! docs/export-format.md) and built into a controller, through the core's `SpecBuilder`:
//! the names, kinds and checks are those of the file reader and of the Python keywords, and
//! any basis and update algorithm can be built.

use std::ffi::{c_char, CStr};

use hardmount_core::{
    container::FormatError, selftuning::spec::SpecBuilder, Controller, ControllerSpec, SpecError,
};

use crate::{
    controller::{format_err, guard_config, HmController, HmGuardParams},
    create_handle, destroy_handle, fail, guard, handle_mut, input, len, status, Handle,
    HM_ERR_ARGUMENT, HM_ERR_CONFIG, HM_ERR_DIMENSION, HM_ERR_NULL, HM_OK,
};

/// Opaque controller spec under construction: the entries given so far.
pub struct HmSpec {
    builder: SpecBuilder,
}

impl Handle for HmSpec {
    const MAGIC: u64 = u64::from_le_bytes(*b"hm:spec1");
    const WHAT: &'static str = "spec";
}

/// The code of a refused spec, with its message: `HM_ERR_ARGUMENT` for a name, kind or
/// algorithm that does not fit, `HM_ERR_DIMENSION` for a shape, `HM_ERR_CONFIG` for entries
/// that do not make a valid controller.
fn spec_err(e: SpecError) -> i32 {
    let code = match e {
        SpecError::UnknownName { .. }
        | SpecError::WrongKind { .. }
        | SpecError::NotAnArgument { .. } => HM_ERR_ARGUMENT,
        SpecError::Shape { .. } | SpecError::Invalid(FormatError::WrongShape { .. }) => {
            HM_ERR_DIMENSION
        }
        SpecError::Invalid(_) => HM_ERR_CONFIG,
    };
    fail(code, e)
}

/// A controller from a spec, the guard parameters (NULL: the defaults; `u_max` holds
/// `n_act` doubles) and the initial weights (`None`: zeros).
///
/// # Safety
/// `g` must be NULL or point to a valid `HmGuardParams` whose `u_max` is NULL or holds
/// `n_act` doubles.
pub(crate) unsafe fn controller(
    spec: ControllerSpec,
    g: *const HmGuardParams,
    w0: Option<&[f64]>,
    fs: Option<f64>,
) -> Result<HmController, i32> {
    // SAFETY: forwarded from the caller.
    let g = unsafe { guard_config(g, spec.dims.n_act) }?;
    let ctl = Controller::new(spec, g, w0, fs).map_err(format_err)?;
    Ok(HmController::new(ctl))
}

/// A Rust string from the C string `what` at `p`.
///
/// # Safety
/// `p` must be NULL or a NUL-terminated string.
unsafe fn text<'a>(what: &str, p: *const c_char) -> Result<&'a str, i32> {
    if p.is_null() {
        return Err(fail(HM_ERR_NULL, format_args!("{what} is NULL")));
    }
    // SAFETY: non-null and NUL-terminated by the caller's guarantee.
    unsafe { CStr::from_ptr(p) }
        .to_str()
        .map_err(|_| fail(HM_ERR_ARGUMENT, format_args!("{what} is not valid UTF-8")))
}

/// Run `f` on the live spec `spec` with the entry name `name`, catching panics.
///
/// # Safety
/// `spec` must be NULL or a live handle used by no other thread; `name` NULL or a
/// NUL-terminated string.
unsafe fn with(
    spec: *mut HmSpec,
    name: *const c_char,
    f: impl FnOnce(&mut SpecBuilder, &str) -> Result<(), i32>,
) -> i32 {
    status(guard(|| {
        // SAFETY: forwarded from the caller.
        let (s, name) = unsafe { (handle_mut(spec)?, text("name", name)?) };
        f(&mut s.builder, name)
    }))
}

/// The `n` doubles of the entry `name` at `data`.
///
/// # Safety
/// `data` must be NULL or point to `n` doubles.
unsafe fn values<'a>(name: &str, data: *const f64, n: usize) -> Result<&'a [f64], i32> {
    // SAFETY: forwarded from the caller.
    unsafe { input(data, n) }.map_err(|c| {
        fail(
            c,
            format_args!("{name}: data is NULL but must point to {n} doubles"),
        )
    })
}

/// The `rows x cols` doubles of the entry `name` at `data`.
///
/// # Safety
/// `data` must be NULL or point to `rows * cols` doubles.
unsafe fn matrix<'a>(
    name: &str,
    data: *const f64,
    rows: usize,
    cols: usize,
) -> Result<&'a [f64], i32> {
    let n = len(rows, cols).map_err(|c| {
        fail(
            c,
            format_args!("{name}: {rows} x {cols} values do not fit in memory"),
        )
    })?;
    // SAFETY: forwarded from the caller.
    unsafe { values(name, data, n) }
}

/// A new, empty spec in `*out`. Give its entries with `hm_spec_set_*` and
/// `hm_spec_push_array`, build controllers with `hm_spec_build_controller` (as many as
/// wanted), and free it with `hm_spec_destroy`.
///
/// # Safety
/// `out` must be NULL or point to a writable `HmSpec *`.
#[no_mangle]
pub unsafe extern "C" fn hm_spec_create(out: *mut *mut HmSpec) -> i32 {
    if out.is_null() {
        return fail(HM_ERR_NULL, "out is NULL");
    }
    let mut st = HM_OK;
    // SAFETY: `st` is writable.
    let h = unsafe {
        create_handle(&mut st, || {
            Ok(HmSpec {
                builder: SpecBuilder::new(),
            })
        })
    };
    if st == HM_OK {
        // SAFETY: non-null and writable by the caller's guarantee.
        unsafe { *out = h };
    }
    st
}

/// Set the count entry `name` (`n_ref`, `fir_taps`, `laguerre_order`, ...). Refused with
/// `HM_ERR_ARGUMENT` when no entry has this name or it is not a count; its range is checked
/// when the controller is built. Setting an entry again replaces it.
///
/// # Safety
/// `spec` must be NULL or a live handle used by no other thread; `name` NULL or a
/// NUL-terminated string.
#[no_mangle]
pub unsafe extern "C" fn hm_spec_set_count(
    spec: *mut HmSpec,
    name: *const c_char,
    value: u64,
) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe {
        with(spec, name, |b, n| {
            b.set_count(n, value).map(drop).map_err(spec_err)
        })
    }
}

/// Set the scalar entry `name` (`mu_bar`, `eps`, `beta`, `laguerre_pole`, ...); refusals as
/// `hm_spec_set_count`.
///
/// # Safety
/// As `hm_spec_set_count`.
#[no_mangle]
pub unsafe extern "C" fn hm_spec_set_scalar(
    spec: *mut HmSpec,
    name: *const c_char,
    value: f64,
) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe {
        with(spec, name, |b, n| {
            b.set_scalar(n, value).map(drop).map_err(spec_err)
        })
    }
}

/// Set the array entry `name` to the `rows x cols` row-major doubles at `data` (copied):
/// `h_sos` (sections x 6), `mix_b`, `fb_gain`, ... Refused with `HM_ERR_ARGUMENT` as
/// `hm_spec_set_count`; the shape the entry needs is checked when the controller is built
/// (`HM_ERR_DIMENSION`). Entries of more axes: `hm_spec_set_array_nd`.
///
/// # Safety
/// As `hm_spec_set_count`; `data` must point to `rows * cols` doubles (or be NULL when
/// that is 0).
#[no_mangle]
pub unsafe extern "C" fn hm_spec_set_array(
    spec: *mut HmSpec,
    name: *const c_char,
    data: *const f64,
    rows: usize,
    cols: usize,
) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe { matrix_entry(spec, name, data, rows, cols, SpecBuilder::set_array) }
}

/// How a matrix entry goes to the builder: set, or appended to a list entry.
type PutArray =
    for<'b> fn(&'b mut SpecBuilder, &str, &[u64], &[f64]) -> Result<&'b mut SpecBuilder, SpecError>;

/// A `rows x cols` entry given to the builder by `put` (set, or append to a list).
///
/// # Safety
/// As `hm_spec_set_array`.
unsafe fn matrix_entry(
    spec: *mut HmSpec,
    name: *const c_char,
    data: *const f64,
    rows: usize,
    cols: usize,
    put: PutArray,
) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe {
        with(spec, name, |b, n| {
            let v = matrix(n, data, rows, cols)?;
            put(b, n, &[rows as u64, cols as u64], v)
                .map(drop)
                .map_err(spec_err)
        })
    }
}

/// Set the array entry `name` of `ndim` axes (at most 4) of the sizes at `shape` to the
/// row-major doubles at `data`: `sec_sos` is (n_sens, n_act, n_sections, 6). Otherwise as
/// `hm_spec_set_array`.
///
/// # Safety
/// As `hm_spec_set_count`; `shape` must point to `ndim` sizes (or be NULL with `ndim` 0)
/// and `data` to their product of doubles (or be NULL when that is 0).
#[no_mangle]
pub unsafe extern "C" fn hm_spec_set_array_nd(
    spec: *mut HmSpec,
    name: *const c_char,
    data: *const f64,
    shape: *const usize,
    ndim: usize,
) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe {
        with(spec, name, |b, n| {
            let dims: &[usize] = match (ndim, shape.is_null()) {
                (0, _) => &[],
                (_, true) => return Err(fail(HM_ERR_NULL, format_args!("{n}: shape is NULL"))),
                (_, false) if ndim > hardmount_core::container::MAX_NDIM => {
                    return Err(fail(
                        HM_ERR_DIMENSION,
                        format_args!("{n} has {ndim} axes; a controller file holds at most 4"),
                    ))
                }
                // SAFETY: non-null with `ndim` (at most 4) sizes by the caller's guarantee.
                _ => std::slice::from_raw_parts(shape, ndim),
            };
            let count = dims.iter().try_fold(1usize, |n, &d| len(n, d).ok());
            let Some(count) = count else {
                return Err(fail(
                    HM_ERR_DIMENSION,
                    format_args!("{n}: the shape's values do not fit in memory"),
                ));
            };
            let v = values(n, data, count)?;
            let shape: Vec<u64> = dims.iter().map(|&d| d as u64).collect();
            b.set_array(n, &shape, v).map(drop).map_err(spec_err)
        })
    }
}

/// Append one `rows x cols` array to the list entry `name`: the error-filter banks
/// `deriv_sos` (sections x 6 each, in order; stored as `deriv_sos.0`, `deriv_sos.1`, ...).
/// Otherwise as `hm_spec_set_array`.
///
/// # Safety
/// As `hm_spec_set_array`.
#[no_mangle]
pub unsafe extern "C" fn hm_spec_push_array(
    spec: *mut HmSpec,
    name: *const c_char,
    data: *const f64,
    rows: usize,
    cols: usize,
) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe { matrix_entry(spec, name, data, rows, cols, SpecBuilder::push_array_item) }
}

/// Set the text entry `name`: `basis` (`"generalized_fir"`, the default, `"tapped_delay"`,
/// `"laguerre"`, `"kautz"`) or `update` (`"felms"`, the default, `"fxlms"`, `"hybrid"`,
/// `"mfxrls"`). Refusals as `hm_spec_set_count`; an unknown algorithm is refused when the
/// controller is built (`HM_ERR_CONFIG`, with the names this library knows).
///
/// # Safety
/// As `hm_spec_set_count`; `value` must be NULL or a NUL-terminated string.
#[no_mangle]
pub unsafe extern "C" fn hm_spec_set_text(
    spec: *mut HmSpec,
    name: *const c_char,
    value: *const c_char,
) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe {
        with(spec, name, |b, n| {
            let v = text(n, value)?;
            b.set_text(n, v).map(drop).map_err(spec_err)
        })
    }
}

/// Build a controller from the spec into `*out` (the spec is unchanged and may build
/// more). Refused: an entry of a basis or update algorithm that was not chosen
/// (`HM_ERR_ARGUMENT`), an entry of the wrong shape (`HM_ERR_DIMENSION`), a missing entry or
/// one that does not make a valid controller (`HM_ERR_CONFIG`), each with its reason in
/// `hm_last_error`; `*out` is untouched then. The checks are those of a controller file's
/// entries.
///
/// `guard` NULL: the default guard rails (`hm_guard_defaults`). `w0` NULL (with `w0_len`
/// 0): zero initial weights; else `w0_len` must be the controller's number of weights.
/// `fs`: the sample rate in Hz the filters were designed for, or 0 if unknown.
///
/// # Safety
/// `spec` must be NULL or a live handle used by no other thread; `guard` NULL or a valid
/// `HmGuardParams` whose `u_max` is NULL or holds `n_act` doubles; `w0` NULL or `w0_len`
/// doubles; `out` NULL or a writable `HmController *`.
#[no_mangle]
pub unsafe extern "C" fn hm_spec_build_controller(
    spec: *mut HmSpec,
    guard_params: *const HmGuardParams,
    w0: *const f64,
    w0_len: usize,
    fs: f64,
    out: *mut *mut HmController,
) -> i32 {
    if out.is_null() {
        return fail(HM_ERR_NULL, "out is NULL");
    }
    let made = || {
        // SAFETY: forwarded from the caller.
        let s = unsafe { handle_mut(spec) }?;
        let spec = s.builder.build().map_err(spec_err)?;
        let w0 = match w0.is_null() {
            true if w0_len == 0 => None,
            // SAFETY: `w0_len` doubles at `w0` by the caller's guarantee.
            _ => Some(unsafe { values("w0", w0, w0_len) }?),
        };
        // SAFETY: forwarded from the caller.
        unsafe { controller(spec, guard_params, w0, (fs != 0.0).then_some(fs)) }
    };
    let mut st = HM_OK;
    // SAFETY: `st` is writable.
    let h = unsafe { create_handle(&mut st, made) };
    if st == HM_OK {
        // SAFETY: non-null and writable by the caller's guarantee.
        unsafe { *out = h };
    }
    st
}

/// Free a spec: `HM_OK`; NULL is ignored. A destroyed or foreign handle is refused with
/// `HM_ERR_HANDLE` and nothing is freed.
///
/// # Safety
/// `spec` must be NULL or point to at least 8 readable bytes; it is invalid afterwards.
#[no_mangle]
pub unsafe extern "C" fn hm_spec_destroy(spec: *mut HmSpec) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe { destroy_handle(spec) }
}

#[cfg(test)]
mod tests;
