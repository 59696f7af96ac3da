//! `hardmount._core`: thin bindings over `hardmount-core`.
//!
//! Each function checks shapes, fills a core configuration, and runs the core loop with the
//! GIL released. Shapes follow python-control (A (n, n), B (n, p), C (q, n), D (q, p)) with
//! time on the last axis; second-order sections follow scipy (`a0 = 1`, DF2T state `zi`).
#![forbid(unsafe_code)]

use std::{borrow::Cow, fmt, path::Path};

use hardmount_core::{
    container::Writer, Cascade, ConfigError, FilterError, FormatError, Layout, SpecError,
    StateSpace,
};
use numpy::{
    AllowTypeChange, PyArray1, PyArray2, PyArray3, PyArrayDescrMethods, PyArrayLikeDyn,
    PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::{
    exceptions::{PyOSError, PyValueError},
    prelude::*,
    types::{PyBool, PyFloat, PyInt, PyString},
};

/// Anything numpy can turn into a float64 array.
type ArrayLike<'py> = PyArrayLikeDyn<'py, f64, AllowTypeChange>;

mod file;
mod guard;
mod lanes;
mod selftuning;

/// Every error this module raises: a refused value (ValueError, worded by the core or by a
/// shape check here) or a failed read or write (OSError).
enum Error {
    Value(String),
    /// errno (if any), the reason, the path.
    Io(Option<i32>, String, String),
}

impl Error {
    /// An I/O error on `path`, as one line naming it.
    fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Self + '_ {
        move |e| {
            let errno = e.raw_os_error();
            // The reason without Rust's " (os error N)" suffix, as Python's strerror.
            let reason = e.to_string();
            let reason = match reason.find(" (os error") {
                Some(i) => reason[..i].to_string(),
                None => reason,
            };
            Self::Io(errno, reason, path.display().to_string())
        }
    }
}

/// The core's errors say what was wrong and what would be right: their text is the message.
macro_rules! value_errors {
    ($($t:ty),*) => {$(
        impl From<$t> for Error {
            fn from(e: $t) -> Self {
                Self::Value(e.to_string())
            }
        }
    )*};
}
value_errors!(FilterError, ConfigError, FormatError, SpecError);

/// The one place errors become Python exceptions.
impl From<Error> for PyErr {
    fn from(e: Error) -> Self {
        match e {
            Error::Value(msg) => PyValueError::new_err(msg),
            // OSError(errno, strerror, filename), as Python's own I/O errors.
            Error::Io(errno, reason, path) => match errno {
                Some(n) => PyOSError::new_err((n, reason, path)),
                None => PyOSError::new_err(format!("{path}: {reason}")),
            },
        }
    }
}

/// Extent expected along one axis: fixed by an earlier argument, or free.
#[derive(Clone, Copy)]
enum Dim {
    Is(usize),
    Any,
}

/// A shape as Python prints it: `(3,)`, `(4, 2)`.
struct Shape<'a, T>(&'a [T]);

impl<T: fmt::Display> fmt::Display for Shape<'_, T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("(")?;
        for (i, v) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "{v}")?;
        }
        f.write_str(if self.0.len() == 1 { ",)" } else { ")" })
    }
}

/// What a numpy dtype kind is, for an error.
fn kind_refused(kind: u8) -> Option<&'static str> {
    match kind {
        b'f' | b'i' | b'u' => None,
        b'b' => Some("booleans"),
        b'c' => Some("complex numbers"),
        b'U' | b'S' => Some("strings"),
        b'M' | b'm' => Some("dates or times"),
        b'V' => Some("a structured array"),
        _ => Some("Python objects"),
    }
}

/// An array argument as float64, refusing what numpy would otherwise coerce silently:
/// booleans, strings, complex numbers, dates, objects, structured and masked arrays.
fn float_array<'py>(name: &str, obj: &Bound<'py, PyAny>) -> PyResult<ArrayLike<'py>> {
    let py = obj.py();
    if obj.hasattr("mask")? && obj.hasattr("filled")? {
        return Err(Error::Value(format!(
            "{name} is a masked array; pass the data (e.g. x.filled(np.nan)) so that \
             masked samples are seen as missing"
        ))
        .into());
    }
    let arr = match obj.cast::<PyUntypedArray>() {
        Ok(a) => a.clone(),
        Err(_) => py
            .import("numpy")?
            .getattr("asarray")?
            .call1((obj,))?
            .cast_into::<PyUntypedArray>()
            .map_err(PyErr::from)?,
    };
    if let Some(what) = kind_refused(arr.dtype().kind()) {
        return Err(Error::Value(format!(
            "{name} must hold real numbers, got {what} (dtype {})",
            arr.dtype()
        ))
        .into());
    }
    arr.extract::<ArrayLike<'py>>()
}

/// A real number argument (int or float, not bool, not complex, not a string).
fn real(name: &str, v: &Bound<'_, PyAny>) -> PyResult<f64> {
    if v.is_instance_of::<PyBool>() || v.is_instance_of::<PyString>() {
        return Err(
            Error::Value(format!("{name} must be a real number, got {}", v.repr()?)).into(),
        );
    }
    if let Ok(a) = v.cast::<PyUntypedArray>() {
        if let Some(what) = kind_refused(a.dtype().kind()) {
            return Err(Error::Value(format!("{name} must be a real number, got {what}")).into());
        }
    }
    v.extract::<f64>().map_err(|_| {
        Error::Value(format!(
            "{name} must be a real number, got {}",
            v.repr().map(|r| r.to_string()).unwrap_or_default()
        ))
        .into()
    })
}

/// A count argument (an int from 0 to 2**64 - 1, not bool, not a float); a bound below
/// that is the core's to check.
fn count(name: &str, v: &Bound<'_, PyAny>) -> PyResult<u64> {
    let is_int = v.is_instance_of::<PyInt>() && !v.is_instance_of::<PyBool>();
    let np_int = v
        .cast::<PyUntypedArray>()
        .map(|a| a.ndim() == 0 && matches!(a.dtype().kind(), b'i' | b'u'))
        .unwrap_or(false)
        || v.hasattr("__index__").unwrap_or(false)
            && !v.is_instance_of::<PyBool>()
            && !v.is_instance_of::<PyFloat>();
    if !(is_int || np_int) {
        return Err(Error::Value(format!(
            "{name} must be an integer from 0 to 2**64 - 1, got {}",
            v.repr()?
        ))
        .into());
    }
    v.extract::<u64>().map_err(|_| {
        Error::Value(format!(
            "{name} must be an integer from 0 to 2**64 - 1, got {}",
            v.repr().map(|r| r.to_string()).unwrap_or_default()
        ))
        .into()
    })
}

/// `n` zeros for the output `what`, allocated fallibly: `n` comes from a caller (sized
/// within the core's limits), and memory the system refuses is an error, not an abort.
fn zeros(n: usize, what: &'static str) -> Result<Vec<f64>, Error> {
    let mut v = hardmount_core::container::try_vec(n, what)?;
    v.resize(n, 0.0);
    Ok(v)
}

/// A `meta.*` entry's value: text, an integer, a float or a float array.
enum MetaValue {
    Text(String),
    Int(i64),
    Array(Vec<u64>, Vec<f64>),
}

impl MetaValue {
    fn from_py(key: &str, v: &Bound<'_, PyAny>) -> PyResult<Self> {
        if let Ok(s) = v.extract::<String>() {
            return Ok(Self::Text(s));
        }
        if v.is_instance_of::<PyInt>() && !v.is_instance_of::<PyBool>() {
            return Ok(Self::Int(v.extract()?));
        }
        let a = float_array(&format!("meta {key}"), v)?;
        let dims = a.shape().iter().map(|&d| d as u64).collect();
        Ok(Self::Array(dims, a.as_array().iter().copied().collect()))
    }

    fn write(&self, f: &mut Writer, name: &str) {
        match self {
            Self::Text(s) => f.text(name, s),
            Self::Int(i) => f.i64(name, *i),
            Self::Array(dims, v) => f.f64(name, dims, v),
        };
    }
}

/// Check `arr` against `want` (axes named by `labels`) and return its data in C order,
/// borrowed when it already is C-contiguous.
fn view<'a>(
    name: &str,
    arr: &'a ArrayLike<'_>,
    labels: &[&str],
    want: &[Dim],
) -> Result<Cow<'a, [f64]>, Error> {
    let got = arr.shape();
    let fits = got.len() == want.len()
        && got.iter().zip(want).all(|(&g, w)| match *w {
            Dim::Is(v) => v == g,
            Dim::Any => true,
        });
    if !fits {
        let named: Vec<String> = want
            .iter()
            .zip(labels)
            .map(|(w, l)| match w {
                Dim::Is(v) => v.to_string(),
                Dim::Any => l.to_string(),
            })
            .collect();
        let (labels, named) = (Shape(labels).to_string(), Shape(&named).to_string());
        let value = if named == labels {
            String::new()
        } else {
            format!(" = {named}")
        };
        return Err(Error::Value(format!(
            "{name} must have shape {labels}{value}, got {}",
            Shape(got)
        )));
    }
    // Not `as_slice`: it also accepts Fortran order, whose memory order is not C order.
    let view = arr.as_array();
    Ok(match view.to_slice() {
        Some(s) => Cow::Borrowed(s),
        None => Cow::Owned(view.iter().copied().collect()),
    })
}

/// Simulate the discrete system x[k+1] = A x[k] + B u[k], y[k] = C x[k] + D u[k].
///
/// Parameters
/// ----------
/// a, b, c, d : array_like
///     Shapes (n_states, n_states), (n_states, n_inputs), (n_outputs, n_states),
///     (n_outputs, n_inputs). n_states may be 0 (pure gain y = D u).
/// u : array_like, shape (n_inputs, n_samples)
///     Input, time on the last axis.
/// x0 : array_like, shape (n_states,), optional
///     Initial state x[0]; zero if omitted.
///
/// Returns
/// -------
/// y : ndarray, shape (n_outputs, n_samples)
/// x_final : ndarray, shape (n_states,)
///     State after the last sample, x[n_samples]; pass it as x0 to continue.
#[pyfunction]
#[pyo3(signature = (a, b, c, d, u, *, x0 = None))]
#[allow(clippy::type_complexity)]
fn ss_filter<'py>(
    py: Python<'py>,
    a: ArrayLike<'py>,
    b: ArrayLike<'py>,
    c: ArrayLike<'py>,
    d: ArrayLike<'py>,
    u: ArrayLike<'py>,
    x0: Option<ArrayLike<'py>>,
) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>)> {
    use Dim::{Any, Is};
    let n = a.shape().first().copied().unwrap_or(0);
    let a_ = view("a", &a, &["n_states", "n_states"], &[Is(n), Is(n)])?;
    let d_ = view("d", &d, &["n_outputs", "n_inputs"], &[Any, Any])?;
    let (q, p) = (d.shape()[0], d.shape()[1]);
    let b_ = view("b", &b, &["n_states", "n_inputs"], &[Is(n), Is(p)])?;
    let c_ = view("c", &c, &["n_outputs", "n_states"], &[Is(q), Is(n)])?;
    let u_ = view("u", &u, &["n_inputs", "n_samples"], &[Is(p), Any])?;
    let n_samples = u.shape()[1];

    let sys = StateSpace::new(n, p, q, &a_, &b_, &c_, &d_).map_err(Error::from)?;
    let mut state = sys.new_state();
    if let Some(x0) = &x0 {
        state
            .x_mut()
            .copy_from_slice(&view("x0", x0, &["n_states"], &[Is(n)])?);
    }
    let y = py.detach(|| {
        let mut y = vec![0.0; q * n_samples];
        sys.process_block(&mut state, &u_, &mut y, n_samples, Layout::ChannelMajor);
        y
    });
    Ok((
        PyArray1::from_vec(py, y).reshape([q, n_samples])?,
        PyArray1::from_slice(py, state.x()),
    ))
}

/// Filter every channel through the same cascade of second-order sections.
///
/// Equals scipy.signal.sosfilt(sos, x, axis=-1, zi=zi) for 2-D x.
///
/// Parameters
/// ----------
/// sos : array_like, shape (n_sections, 6)
///     Rows [b0, b1, b2, a0, a1, a2] with a0 == 1 (scipy's convention).
/// x : array_like, shape (n_channels, n_samples)
///     Input, time on the last axis.
/// zi : array_like, shape (n_sections, n_channels, 2), optional
///     Initial DF2T state, scipy's zi layout; zero if omitted.
///
/// Returns
/// -------
/// y : ndarray, shape (n_channels, n_samples)
/// zf : ndarray, shape (n_sections, n_channels, 2)
///     Final state; pass it as zi to continue.
#[pyfunction]
#[pyo3(signature = (sos, x, *, zi = None))]
#[allow(clippy::type_complexity)]
fn sos_filter<'py>(
    py: Python<'py>,
    sos: ArrayLike<'py>,
    x: ArrayLike<'py>,
    zi: Option<ArrayLike<'py>>,
) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray3<f64>>)> {
    use Dim::{Any, Is};
    let sos_ = view("sos", &sos, &["n_sections", "6"], &[Any, Is(6)])?;
    let x_ = view("x", &x, &["n_channels", "n_samples"], &[Any, Any])?;
    let (ns, (nc, n_samples)) = (sos.shape()[0], (x.shape()[0], x.shape()[1]));

    let cascade = Cascade::from_sos(sos_.as_chunks::<6>().0).map_err(Error::from)?;
    let mut states = cascade.new_state(nc);
    // Core keeps each channel's sections together; scipy's zi is section-major.
    let at = |s: usize, ch: usize| 2 * (s * nc + ch);
    if let Some(zi) = &zi {
        let zi = view(
            "zi",
            zi,
            &["n_sections", "n_channels", "2"],
            &[Is(ns), Is(nc), Is(2)],
        )?;
        for (i, z) in states.iter_mut().enumerate() {
            let k = at(i % ns, i / ns);
            *z = [zi[k], zi[k + 1]];
        }
    }
    let y = py.detach(|| {
        let mut y = vec![0.0; x_.len()];
        cascade.process_bank(&mut states, &x_, &mut y, n_samples);
        y
    });
    let mut zf = vec![0.0; 2 * ns * nc];
    for (i, z) in states.iter().enumerate() {
        let k = at(i % ns, i / ns);
        zf[k..k + 2].copy_from_slice(z);
    }
    Ok((
        PyArray1::from_vec(py, y).reshape([nc, n_samples])?,
        PyArray1::from_vec(py, zf).reshape([ns, nc, 2])?,
    ))
}

/// Real-time kernels of hardmount, implemented in Rust.
/// The instruction set the core's kernels run with now: ``"avx512"``, ``"avx2"`` or ``"scalar"``.
#[pyfunction]
fn kernel_path() -> &'static str {
    hardmount_core::simd::active().name()
}

/// Force the kernels onto ``"scalar"`` (or ``"avx2"``) for every later call in this process,
/// or ``"auto"``: back to the best the CPU has.
#[pyfunction]
fn set_kernel_path(path: &str) -> PyResult<()> {
    hardmount_core::simd::force_named(path).map_err(|e| PyValueError::new_err(e.to_string()))
}

/// The machine's multiply-add peak on the current kernel path, multiply-adds per ns:
/// independent FMA chains over full SIMD registers, best of ``repeats`` timings.
#[pyfunction]
#[pyo3(signature = (*, iterations = 20_000, repeats = 200))]
fn bench_fma_peak(py: Python<'_>, iterations: usize, repeats: usize) -> PyResult<f64> {
    Ok(py
        .detach(|| hardmount_core::simd::fma_peak(iterations, repeats))
        .map_err(Error::from)?)
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(ss_filter, m)?)?;
    m.add_function(wrap_pyfunction!(sos_filter, m)?)?;
    m.add_function(wrap_pyfunction!(kernel_path, m)?)?;
    m.add_function(wrap_pyfunction!(set_kernel_path, m)?)?;
    m.add_function(wrap_pyfunction!(bench_fma_peak, m)?)?;
    selftuning::register(m)?;
    guard::register(m)?;
    lanes::register(m)?;
    file::register(m)
}
