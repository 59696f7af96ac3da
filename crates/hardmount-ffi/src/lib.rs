//! C ABI for hardmount-core: the self-tuning controller (`hm_controller_*`, loaded from an
//! exported controller file or built from arrays, with its guard rails and weight
//! checkpoints, `controller.rs`) and a discrete state-space filter (`hm_ss_*`), each behind
//! an opaque handle.
//!
//! Conventions: matrices are row-major `double` arrays with python-control's shapes
//! (A n x n, B n x p, C q x n, D q x p). A pointer may be NULL only where its array has zero
//! elements. Every function that can fail returns a status code (`HM_OK` on success) and
//! leaves its outputs untouched on failure; `hm_last_error` gives the message of the last
//! failure on the calling thread. A handle may be used by one thread at a time.
//! No Rust panic crosses the boundary; it is reported as `HM_ERR_PANIC`.

use std::{
    cell::RefCell,
    ffi::c_char,
    panic::{catch_unwind, AssertUnwindSafe},
    ptr, slice,
};

use hardmount_core::{FilterError, StateSpace, StateSpaceState};

/// Success.
pub const HM_OK: i32 = 0;
/// A required pointer was NULL.
pub const HM_ERR_NULL: i32 = 1;
/// The dimensions overflow `size_t` or do not describe a valid system.
pub const HM_ERR_DIMENSION: i32 = 2;
/// A coefficient or input sample is NaN or infinite.
pub const HM_ERR_NONFINITE: i32 = 3;
/// Internal error (a Rust panic was caught); please report it. A controller handle that
/// panicked refuses further steps (its outputs are set to zero).
pub const HM_ERR_PANIC: i32 = 4;
/// A file could not be read or written (see `hm_last_error`).
pub const HM_ERR_IO: i32 = 5;
/// Not a hardmount file, corrupt (checksum mismatch), truncated or malformed.
pub const HM_ERR_FORMAT: i32 = 6;
/// A hardmount file of a format version this library does not read.
pub const HM_ERR_VERSION: i32 = 7;
/// Well-formed arrays that do not make a valid controller (unstable filter, size
/// mismatch, guard parameter out of range, non-finite coefficient).
pub const HM_ERR_CONFIG: i32 = 8;
/// A checkpoint that does not belong to this controller (sizes or controller CRC differ).
pub const HM_ERR_MISMATCH: i32 = 9;

mod controller;
pub use controller::*;

/// Opaque state-space filter: coefficients plus one state vector.
pub struct HmStateSpace {
    sys: StateSpace,
    state: StateSpaceState,
}

fn code(e: FilterError) -> i32 {
    match e {
        // The block-diagonal and stability variants come from filters this ABI does not
        // build; they would describe an invalid system.
        FilterError::DimensionMismatch { .. }
        | FilterError::NotNormalized { .. }
        | FilterError::NotBlockDiagonal { .. }
        | FilterError::UnstableBlock { .. }
        | FilterError::UnstableSection { .. } => HM_ERR_DIMENSION,
        FilterError::NonFinite { .. } => HM_ERR_NONFINITE,
    }
}

thread_local! {
    static LAST_ERROR: RefCell<String> = const { RefCell::new(String::new()) };
}

/// Remember `msg` as this thread's last error and return `code`.
fn fail(code: i32, msg: impl std::fmt::Display) -> i32 {
    LAST_ERROR.with(|e| *e.borrow_mut() = msg.to_string());
    code
}

/// Run `f`, turning a panic into `HM_ERR_PANIC`.
fn guard<T>(f: impl FnOnce() -> Result<T, i32>) -> Result<T, i32> {
    catch_unwind(AssertUnwindSafe(f)).unwrap_or_else(|_| {
        Err(fail(
            HM_ERR_PANIC,
            "internal error: a Rust panic was caught",
        ))
    })
}

/// Copy the message of the last failed call on this thread into `buf` (NUL-terminated,
/// truncated to `len - 1` bytes) and return the length of the whole message plus one (the
/// size `buf` needs). With `buf` NULL or `len` 0 only the size is returned; an empty
/// message means no call has failed on this thread.
///
/// # Safety
/// `buf` must be NULL or point to `len` writable bytes.
#[no_mangle]
pub unsafe extern "C" fn hm_last_error(buf: *mut c_char, len: usize) -> usize {
    LAST_ERROR.with(|e| {
        let e = e.borrow();
        let bytes = e.as_bytes();
        if !buf.is_null() && len > 0 {
            let n = bytes.len().min(len - 1);
            // SAFETY: the caller guarantees `len` writable bytes at `buf`; n + 1 <= len.
            let out = unsafe { slice::from_raw_parts_mut(buf.cast::<u8>(), n + 1) };
            out[..n].copy_from_slice(&bytes[..n]);
            out[n] = 0;
        }
        bytes.len() + 1
    })
}

/// A static English description of a status code (never NULL, never to be freed).
#[no_mangle]
pub extern "C" fn hm_status_message(status: i32) -> *const c_char {
    let s: &'static str = match status {
        HM_OK => "ok\0",
        HM_ERR_NULL => "a required pointer was NULL\0",
        HM_ERR_DIMENSION => "wrong dimensions or length\0",
        HM_ERR_NONFINITE => "a value is NaN or infinite\0",
        HM_ERR_PANIC => "internal error (Rust panic caught)\0",
        HM_ERR_IO => "file could not be read or written\0",
        HM_ERR_FORMAT => "not a hardmount file, corrupt or truncated\0",
        HM_ERR_VERSION => "unsupported file format version\0",
        HM_ERR_CONFIG => "not a valid controller\0",
        HM_ERR_MISMATCH => "checkpoint does not fit this controller\0",
        _ => "unknown status\0",
    };
    s.as_ptr().cast()
}

fn status(r: Result<(), i32>) -> i32 {
    r.err().unwrap_or(HM_OK)
}

/// Build a handle with `f` under [`guard`]: write the status to `*status_out` (if not
/// NULL) and return the boxed value, or NULL on error.
///
/// # Safety
/// `status_out` must be NULL or point to a writable `int32_t`.
unsafe fn new_handle<T>(status_out: *mut i32, f: impl FnOnce() -> Result<T, i32>) -> *mut T {
    let made = guard(f);
    // SAFETY: the caller guarantees `status_out` is NULL or writable.
    if let Some(s) = unsafe { status_out.as_mut() } {
        *s = made.as_ref().err().copied().unwrap_or(HM_OK);
    }
    made.map_or(ptr::null_mut(), |h| Box::into_raw(Box::new(h)))
}

/// Element count of a `rows x cols` matrix that a slice can hold.
fn len(rows: usize, cols: usize) -> Result<usize, i32> {
    rows.checked_mul(cols)
        .filter(|&n| n <= isize::MAX as usize / size_of::<f64>())
        .ok_or(HM_ERR_DIMENSION)
}

/// Borrow `len` doubles at `p`.
///
/// # Safety
/// If `len > 0` and `p` is non-null, `p` must point to `len` aligned, initialised doubles
/// that nothing writes while the borrow lives.
unsafe fn input<'a>(p: *const f64, len: usize) -> Result<&'a [f64], i32> {
    match (len, p.is_null()) {
        (0, _) => Ok(&[]),
        (_, true) => Err(HM_ERR_NULL),
        // SAFETY: non-null, and the caller guarantees `len` valid doubles (`len` bounded by `len()`).
        _ => Ok(unsafe { slice::from_raw_parts(p, len) }),
    }
}

/// Mutably borrow `len` doubles at `p`.
///
/// # Safety
/// As [`input`], and nothing else may read or write them while the borrow lives.
unsafe fn output<'a>(p: *mut f64, len: usize) -> Result<&'a mut [f64], i32> {
    match (len, p.is_null()) {
        (0, _) => Ok(&mut []),
        (_, true) => Err(HM_ERR_NULL),
        // SAFETY: non-null, and the caller guarantees `len` exclusive, valid doubles.
        _ => Ok(unsafe { slice::from_raw_parts_mut(p, len) }),
    }
}

/// Create a filter `x[k+1] = A x[k] + B u[k]`, `y[k] = C x[k] + D u[k]` with zero state.
///
/// The coefficients are copied. Returns NULL on error; `*status_out` (if `status_out` is
/// not NULL) receives `HM_OK` or the error code.
///
/// # Safety
/// `a`, `b`, `c`, `d` must point to `n*n`, `n*p`, `q*n`, `q*p` doubles (or be NULL where
/// that count is 0); `status_out` must be NULL or point to a writable `int32_t`.
#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn hm_ss_create(
    n_states: usize,
    n_inputs: usize,
    n_outputs: usize,
    a: *const f64,
    b: *const f64,
    c: *const f64,
    d: *const f64,
    status_out: *mut i32,
) -> *mut HmStateSpace {
    let (n, p, q) = (n_states, n_inputs, n_outputs);
    let made = || {
        // SAFETY: the caller guarantees each array holds the count `len` computes.
        let (a, b, c, d) = unsafe {
            (
                input(a, len(n, n)?)?,
                input(b, len(n, p)?)?,
                input(c, len(q, n)?)?,
                input(d, len(q, p)?)?,
            )
        };
        let sys = StateSpace::new(n, p, q, a, b, c, d).map_err(code)?;
        let state = sys.new_state();
        Ok(HmStateSpace { sys, state })
    };
    // SAFETY: the caller guarantees `status_out` is NULL or writable.
    unsafe { new_handle(status_out, made) }
}

/// Advance one sample: write `y[k]` (`n_outputs` doubles) from `u[k]` (`n_inputs` doubles).
///
/// A non-finite `u` returns `HM_ERR_NONFINITE` and leaves state and `y` unchanged, so one
/// bad sample cannot poison the state.
///
/// # Safety
/// `h` must be NULL or a live handle from `hm_ss_create` used by no other thread; `u` and
/// `y` must hold `n_inputs` and `n_outputs` doubles (or be NULL where that count is 0) and
/// must not overlap.
#[no_mangle]
pub unsafe extern "C" fn hm_ss_step(h: *mut HmStateSpace, u: *const f64, y: *mut f64) -> i32 {
    // SAFETY: the caller guarantees `h` is NULL or a live, unshared handle.
    let Some(h) = (unsafe { h.as_mut() }) else {
        return HM_ERR_NULL;
    };
    status(guard(|| {
        // SAFETY: the caller guarantees the lengths and that `u` and `y` do not overlap.
        let (u, y) = unsafe { (input(u, h.sys.n_inputs())?, output(y, h.sys.n_outputs())?) };
        if u.iter().any(|v| !v.is_finite()) {
            return Err(HM_ERR_NONFINITE);
        }
        h.sys.process(&mut h.state, u, y);
        Ok(())
    }))
}

/// Set the state to zero.
///
/// # Safety
/// `h` must be NULL or a live handle used by no other thread.
#[no_mangle]
pub unsafe extern "C" fn hm_ss_reset(h: *mut HmStateSpace) -> i32 {
    // SAFETY: the caller guarantees `h` is NULL or a live, unshared handle.
    match unsafe { h.as_mut() } {
        Some(h) => {
            h.state.reset();
            HM_OK
        }
        None => HM_ERR_NULL,
    }
}

/// Free a handle. NULL is ignored, as by `free`.
///
/// # Safety
/// `h` must be NULL or a live handle from `hm_ss_create`; it is invalid afterwards.
#[no_mangle]
pub unsafe extern "C" fn hm_ss_destroy(h: *mut HmStateSpace) {
    if !h.is_null() {
        // SAFETY: `h` came from `Box::into_raw` in `new_handle` and is freed only once.
        drop(unsafe { Box::from_raw(h) });
    }
}

/// Library version, e.g. "0.1.0"; a static string the caller must not free.
#[no_mangle]
pub extern "C" fn hm_version() -> *const c_char {
    concat!(env!("CARGO_PKG_VERSION"), "\0").as_ptr().cast()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let mut st = -1;
        // SAFETY: all arrays have the lengths the dimensions call for.
        unsafe {
            let h = hm_ss_create(1, 1, 1, &0.5, &1.0, &2.0, &0.0, &mut st);
            assert_eq!(st, HM_OK);
            let mut y = 0.0;
            assert_eq!(hm_ss_step(h, &1.0, &mut y), HM_OK);
            assert_eq!(y, 0.0);
            assert_eq!(hm_ss_step(h, &0.0, &mut y), HM_OK);
            assert_eq!(y, 2.0);
            assert_eq!(hm_ss_step(h, &f64::NAN, &mut y), HM_ERR_NONFINITE);
            assert_eq!(hm_ss_step(h, ptr::null(), &mut y), HM_ERR_NULL);
            assert_eq!(hm_ss_step(ptr::null_mut(), &0.0, &mut y), HM_ERR_NULL);
            assert_eq!(hm_ss_step(h, &0.0, &mut y), HM_OK);
            assert_eq!(y, 1.0, "state survived the rejected calls");
            assert_eq!(hm_ss_reset(h), HM_OK);
            hm_ss_destroy(h);

            let h = hm_ss_create(1, 1, 1, &f64::INFINITY, &1.0, &2.0, &0.0, &mut st);
            assert!(h.is_null());
            assert_eq!(st, HM_ERR_NONFINITE);
            let h = hm_ss_create(
                usize::MAX,
                0,
                0,
                &0.0,
                ptr::null(),
                ptr::null(),
                ptr::null(),
                &mut st,
            );
            assert!(h.is_null());
            assert_eq!(st, HM_ERR_DIMENSION);
            // Pure gain: no state arrays needed.
            let h = hm_ss_create(
                0,
                1,
                1,
                ptr::null(),
                ptr::null(),
                ptr::null(),
                &3.0,
                ptr::null_mut(),
            );
            let mut y = 0.0;
            assert_eq!(hm_ss_step(h, &2.0, &mut y), HM_OK);
            assert_eq!(y, 6.0);
            hm_ss_destroy(h);
        }
    }

    #[test]
    fn version_is_the_crate_version() {
        // SAFETY: hm_version returns a static NUL-terminated string.
        let v = unsafe { std::ffi::CStr::from_ptr(hm_version()) };
        assert_eq!(v.to_str().unwrap(), env!("CARGO_PKG_VERSION"));
    }
}
