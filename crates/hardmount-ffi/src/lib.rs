//! C ABI for hardmount-core: the self-tuning controller (`hm_controller_*`, loaded from an
//! exported controller file or built from its spec, with its guard rails and weight
//! checkpoints, `controller.rs`), its spec given entry by entry (`hm_spec_*`, `spec.rs`) and
//! a discrete state-space filter (`hm_ss_*`), each behind an opaque handle.
//!
//! Conventions: matrices are row-major `double` arrays with python-control's shapes
//! (A n x n, B n x p, C q x n, D q x p). A pointer may be NULL only where its array has zero
//! elements. Every function that can fail returns a status code (`HM_OK` on success) and
//! leaves its outputs untouched on failure; `hm_last_error` gives the message of the last
//! failure on the calling thread (every failing call sets it). A handle may be used by one
//! thread at a time. No Rust panic crosses the boundary; it is reported as `HM_ERR_PANIC`.
//!
//! Handles made with [`create_handle`] carry a check word (see [`Handle`]): a destroyed,
//! foreign or double-destroyed handle is refused with `HM_ERR_HANDLE` where that can be
//! detected.

use std::{
    cell::RefCell,
    ffi::c_char,
    fmt::Write as _,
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
/// Not a live handle of the function's type: destroyed already, or a handle of another
/// type (an `HmController *` given to `hm_ss_step`), or not a handle at all.
///
/// State-space handles (`hm_ss_*`) carry a check word that create sets and destroy clears,
/// and every call checks it first: a call on a destroyed handle, a second destroy and a
/// foreign handle are refused with this code (and `hm_last_error` says so) while the
/// handle's memory has not been reused. What stays undefined behaviour, as in C: a
/// destroyed handle whose memory the allocator has since handed out again (to a new handle
/// of the same type it then refers to that one; to anything else it is refused only if
/// the bytes there differ from the check word); a pointer to fewer than 8 readable bytes
/// (NULL excepted); one handle used by two threads at once, or destroyed while another
/// thread uses it.
pub const HM_ERR_HANDLE: i32 = 10;
/// A spec entry (`hm_spec_*`) that does not fit: a name no entry has, a value of another
/// kind than the entry's, or an entry of a basis or update algorithm that was not chosen.
pub const HM_ERR_ARGUMENT: i32 = 11;

mod controller;
mod spec;
pub use controller::*;
pub use spec::*;

/// Opaque state-space filter: coefficients plus one state vector.
pub struct HmStateSpace {
    sys: StateSpace,
    state: StateSpaceState,
}

impl Handle for HmStateSpace {
    const MAGIC: u64 = u64::from_le_bytes(*b"hm:ss:v1");
    const WHAT: &'static str = "state-space";
}

/// Borrow the `rows x cols` array `what` at `p`, with a message on failure.
///
/// # Safety
/// As [`input`].
unsafe fn array<'a>(what: &str, p: *const f64, rows: usize, cols: usize) -> Result<&'a [f64], i32> {
    let n = len(rows, cols).map_err(|c| {
        fail(
            c,
            format_args!("{what} would have {rows} x {cols} values: more than fit in memory"),
        )
    })?;
    // SAFETY: forwarded from the caller.
    unsafe { input(p, n) }.map_err(|c| {
        fail(
            c,
            format_args!("{what} is NULL but must point to {rows} x {cols} = {n} doubles"),
        )
    })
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

/// Remember `msg` as this thread's last error and return `code`. The message buffer is
/// reused, so a failing call allocates only when its message is longer than any before.
fn fail(code: i32, msg: impl std::fmt::Display) -> i32 {
    LAST_ERROR.with(|e| {
        let mut e = e.borrow_mut();
        e.clear();
        let _ = write!(e, "{msg}");
    });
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
        HM_ERR_HANDLE => "not a live handle of this type (destroyed or foreign)\0",
        HM_ERR_ARGUMENT => "not an entry of the controller spec, or not of this kind\0",
        _ => "unknown status\0",
    };
    s.as_ptr().cast()
}

/// The instruction set the controller's kernels run with now: `"avx512"`, `"avx2"` or
/// `"scalar"` (static, never NULL, never to be freed).
///
/// Built for x86_64, the library picks the best of AVX-512 and AVX2 + FMA the CPU reports
/// at run time (cpuid), once per controller step, and falls back to the portable scalar
/// code; built for any other target it has the scalar code only. Results of the paths agree
/// to rounding (about 1e-12 relative), each path is bitwise reproducible. To choose, call
/// [`hm_set_kernel_path`].
#[no_mangle]
pub extern "C" fn hm_kernel_path() -> *const c_char {
    let s: &'static str = match hardmount_core::simd::active() {
        hardmount_core::simd::KernelPath::Avx512 => "avx512\0",
        hardmount_core::simd::KernelPath::Avx2 => "avx2\0",
        hardmount_core::simd::KernelPath::Scalar => "scalar\0",
    };
    s.as_ptr().cast()
}

/// Force the kernels onto a path for every later call in this process: `scalar` (for
/// example to reproduce results of a build for another target bitwise), `avx2`, `avx512`
/// (where the CPU lacks it, the best below it), or `auto` (the default: the best the CPU
/// has). `HM_ERR_NULL` for NULL, `HM_ERR_CONFIG` for any other name (see `hm_last_error`).
///
/// # Safety
/// `path` must be NULL or a NUL-terminated string.
#[no_mangle]
pub unsafe extern "C" fn hm_set_kernel_path(path: *const c_char) -> i32 {
    if path.is_null() {
        return fail(
            HM_ERR_NULL,
            "path is NULL; give \"auto\", \"scalar\", \"avx2\" or \"avx512\"",
        );
    }
    // SAFETY: the caller passes a NUL-terminated string.
    let name = unsafe { std::ffi::CStr::from_ptr(path) }.to_string_lossy();
    match hardmount_core::simd::force_named(&name) {
        Ok(()) => HM_OK,
        Err(e) => fail(HM_ERR_CONFIG, e),
    }
}

fn status(r: Result<(), i32>) -> i32 {
    r.err().unwrap_or(HM_OK)
}

/// Build with `f` under [`guard`], write the status to `*status_out` (if not NULL) and
/// return `wrap` of the value, or NULL on error.
///
/// # Safety
/// `status_out` must be NULL or point to a writable `int32_t`.
unsafe fn build<T, H>(
    status_out: *mut i32,
    f: impl FnOnce() -> Result<T, i32>,
    wrap: impl FnOnce(T) -> *mut H,
) -> *mut H {
    let made = guard(f);
    // SAFETY: the caller guarantees `status_out` is NULL or writable.
    if let Some(s) = unsafe { status_out.as_mut() } {
        *s = made.as_ref().err().copied().unwrap_or(HM_OK);
    }
    made.map_or(ptr::null_mut(), wrap)
}

/// A type C holds behind an opaque pointer, with the check word its live handles carry.
///
/// The box C holds is a [`Checked<T>`]: the check word at offset 0, then the value.
/// [`create_handle`] sets the word to `MAGIC`, [`destroy_handle`] overwrites it before it
/// frees the box, and [`handle_mut`]/[`handle_ref`] refuse a pointer whose word is not
/// `MAGIC` (so every handle type needs its own `MAGIC`). `HM_ERR_HANDLE` says what remains
/// undetectable.
pub(crate) trait Handle: Sized {
    /// Check word of a live handle of this type; unique among handle types.
    const MAGIC: u64;
    /// What it is, in messages: "state-space".
    const WHAT: &'static str;
}

/// The check word a destroyed handle is left with (until the allocator reuses it).
const DESTROYED: u64 = u64::from_le_bytes(*b"hm:freed");

/// The allocation behind a [`Handle`]: `repr(C)` so that the check word is at offset 0
/// in every handle type, and a foreign handle's word is read from the same place.
#[repr(C)]
pub(crate) struct Checked<T> {
    check: u64,
    value: T,
}

/// [`new_handle`] for a [`Handle`]: the box carries `T::MAGIC`.
///
/// # Safety
/// As [`build`].
pub(crate) unsafe fn create_handle<T: Handle>(
    status_out: *mut i32,
    f: impl FnOnce() -> Result<T, i32>,
) -> *mut T {
    let wrap = |value| {
        Box::into_raw(Box::new(Checked {
            check: T::MAGIC,
            value,
        }))
        .cast::<T>()
    };
    // SAFETY: forwarded from the caller.
    unsafe { build(status_out, f, wrap) }
}

/// The box behind `h` if its check word is `T::MAGIC`; else `HM_ERR_NULL` (NULL) or
/// `HM_ERR_HANDLE` (misaligned, destroyed, foreign), with `hm_last_error` set.
///
/// # Safety
/// `h` must be NULL or point to at least 8 readable bytes.
unsafe fn checked<T: Handle>(h: *const T) -> Result<*mut Checked<T>, i32> {
    if h.is_null() {
        return Err(fail(
            HM_ERR_NULL,
            format_args!("{} handle is NULL", T::WHAT),
        ));
    }
    let c = h.cast::<Checked<T>>().cast_mut();
    // Misaligned: no handle of this library, and reading it would be undefined.
    let live = c.is_aligned()
        // SAFETY: aligned, and at least 8 readable bytes by the caller's guarantee.
        && unsafe { (&raw const (*c).check).read_volatile() } == T::MAGIC;
    if !live {
        return Err(fail(
            HM_ERR_HANDLE,
            format_args!(
                "not a live {} handle: destroyed already, or a handle of another type",
                T::WHAT
            ),
        ));
    }
    Ok(c)
}

/// Borrow the live handle `h` mutably; refusals as [`checked`].
///
/// # Safety
/// `h` must be NULL or point to at least 8 readable bytes; if it is a live handle of `T`,
/// no other thread may use it while the borrow lives.
pub(crate) unsafe fn handle_mut<'a, T: Handle>(h: *mut T) -> Result<&'a mut T, i32> {
    // SAFETY: forwarded from the caller; a matching check word means a live `Checked<T>`.
    unsafe { checked(h).map(|c| &mut (*c).value) }
}

/// Borrow the live handle `h`; refusals as [`checked`].
///
/// # Safety
/// As [`handle_mut`].
#[allow(
    dead_code,
    reason = "for the getters of handles that take `const` pointers"
)]
pub(crate) unsafe fn handle_ref<'a, T: Handle>(h: *const T) -> Result<&'a T, i32> {
    // SAFETY: forwarded from the caller; a matching check word means a live `Checked<T>`.
    unsafe { checked(h).map(|c| &(*c).value) }
}

/// Free the handle `h`: `HM_OK` (NULL is ignored, as by `free`), or the refusal of
/// [`checked`], in which case nothing is freed.
///
/// # Safety
/// As [`handle_mut`]; `h` is invalid afterwards.
pub(crate) unsafe fn destroy_handle<T: Handle>(h: *mut T) -> i32 {
    if h.is_null() {
        return HM_OK;
    }
    // SAFETY: forwarded from the caller.
    match unsafe { checked(h) } {
        Ok(c) => {
            // SAFETY: a live `Checked<T>` from `Box::into_raw` in `create_handle`; the word
            // is cleared (volatile, so the store is not elided) before the one free.
            unsafe {
                (&raw mut (*c).check).write_volatile(DESTROYED);
                status(guard(|| {
                    drop(Box::from_raw(c));
                    Ok(())
                }))
            }
        }
        Err(code) => code,
    }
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
        // SAFETY: the caller guarantees each array holds the count its dimensions give.
        let (a, b, c, d) = unsafe {
            (
                array("a (n_states x n_states)", a, n, n)?,
                array("b (n_states x n_inputs)", b, n, p)?,
                array("c (n_outputs x n_states)", c, q, n)?,
                array("d (n_outputs x n_inputs)", d, q, p)?,
            )
        };
        let sys = StateSpace::new(n, p, q, a, b, c, d).map_err(|e| fail(code(e), e))?;
        let state = sys.new_state();
        Ok(HmStateSpace { sys, state })
    };
    // SAFETY: the caller guarantees `status_out` is NULL or writable.
    unsafe { create_handle(status_out, made) }
}

/// Advance one sample: write `y[k]` (`n_outputs` doubles) from `u[k]` (`n_inputs` doubles).
///
/// A non-finite `u` returns `HM_ERR_NONFINITE` and leaves state and `y` unchanged, so one
/// bad sample cannot poison the state. A NULL handle is `HM_ERR_NULL`; a destroyed or
/// foreign one `HM_ERR_HANDLE`.
///
/// # Safety
/// `h` must be NULL or a handle from `hm_ss_create` used by no other thread (see
/// `HM_ERR_HANDLE` for what is detected once it is destroyed); `u` and `y` must hold
/// `n_inputs` and `n_outputs` doubles (or be NULL where that count is 0) and must not
/// overlap.
#[no_mangle]
pub unsafe extern "C" fn hm_ss_step(h: *mut HmStateSpace, u: *const f64, y: *mut f64) -> i32 {
    // SAFETY: the caller guarantees `h` is NULL or a handle, used by no other thread.
    let h = match unsafe { handle_mut(h) } {
        Ok(h) => h,
        Err(code) => return code,
    };
    status(guard(|| {
        let (p, q) = (h.sys.n_inputs(), h.sys.n_outputs());
        // SAFETY: the caller guarantees the lengths and that `u` and `y` do not overlap.
        let (u, y) = unsafe {
            (
                input(u, p).map_err(|c| {
                    fail(c, format_args!("u is NULL but must point to {p} doubles"))
                })?,
                output(y, q).map_err(|c| {
                    fail(c, format_args!("y is NULL but must point to {q} doubles"))
                })?,
            )
        };
        h.sys
            .process_checked(&mut h.state, u, y)
            .map_err(|e| fail(code(e), format_args!("{e}; the state and y are unchanged")))
    }))
}

/// Set the state to zero.
///
/// # Safety
/// As `hm_ss_step`.
#[no_mangle]
pub unsafe extern "C" fn hm_ss_reset(h: *mut HmStateSpace) -> i32 {
    // SAFETY: the caller guarantees `h` is NULL or a handle, used by no other thread.
    match unsafe { handle_mut(h) } {
        Ok(h) => {
            h.state.reset();
            HM_OK
        }
        Err(code) => code,
    }
}

/// Free a handle and return `HM_OK`; NULL is ignored, as by `free`. A handle destroyed
/// already, or of another type, is refused with `HM_ERR_HANDLE` and nothing is freed
/// (see `HM_ERR_HANDLE` for what cannot be detected).
///
/// # Safety
/// `h` must be NULL or a handle from `hm_ss_create` that no other thread uses; it is
/// invalid afterwards.
#[no_mangle]
pub unsafe extern "C" fn hm_ss_destroy(h: *mut HmStateSpace) -> i32 {
    // SAFETY: forwarded from the caller.
    unsafe { destroy_handle(h) }
}

/// Library version, e.g. "0.1.0"; a static string the caller must not free.
#[no_mangle]
pub extern "C" fn hm_version() -> *const c_char {
    concat!(env!("CARGO_PKG_VERSION"), "\0").as_ptr().cast()
}

#[cfg(test)]
mod tests;
