//! Controller files and checkpoints (docs/export-format.md) through the core's one parser,
//! so that Python and the C ABI load the same way.

use hardmount_core::container::{Container, Dtype};
use hardmount_core::selftuning::file;
use numpy::{PyArray1, PyArrayMethods};
use pyo3::{prelude::*, types::PyDict};

use crate::{selftuning::SelfTuningController, Error};

/// A SelfTuningController from the bytes of a controller file (``hardmount.export``):
/// checksum, version, every array and the guard parameters are checked by the same Rust
/// parser the C ABI uses. Raises ValueError saying what is wrong.
#[pyfunction]
fn controller_from_bytes(data: &[u8]) -> PyResult<SelfTuningController> {
    let f = file::load_controller(data).map_err(Error::from)?;
    Ok(SelfTuningController::from_file(f))
}

/// Every entry of a hardmount file, parsed and verified by the Rust parser:
/// dict(kind=int, entries={name: value}) with f64 arrays as ndarrays of their shape
/// (scalars as float), i64 scalars as int (arrays as int64 ndarrays), text as str.
#[pyfunction]
fn read_container<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyDict>> {
    let c = Container::parse(data).map_err(Error::from)?;
    let entries = PyDict::new(py);
    for e in c.entries() {
        let dims: Vec<usize> = e.shape().dims().iter().map(|&d| d as usize).collect();
        let value: Bound<'py, PyAny> = match e.dtype() {
            Dtype::F64 => {
                let v = e.f64_values().unwrap_or_default();
                if dims.is_empty() {
                    v[0].into_pyobject(py)?.into_any()
                } else {
                    PyArray1::from_vec(py, v).reshape(dims)?.into_any()
                }
            }
            Dtype::I64 => {
                let v = e.i64_values().unwrap_or_default();
                if dims.is_empty() {
                    v[0].into_pyobject(py)?.into_any()
                } else {
                    PyArray1::from_vec(py, v).reshape(dims)?.into_any()
                }
            }
            Dtype::Text => match e.text() {
                Some(t) => t.into_pyobject(py)?.into_any(),
                None => {
                    return Err(Error::Shape(format!(
                        "entry {:?} is not valid UTF-8 text",
                        e.name()
                    ))
                    .into())
                }
            },
        };
        entries.set_item(e.name(), value)?;
    }
    let out = PyDict::new(py);
    out.set_item("kind", c.kind())?;
    out.set_item("entries", entries)?;
    Ok(out)
}

/// A weight checkpoint's contents: dict(w=(n_act, 2 n_ref), samples, faults_latched,
/// controller_crc), verified by the Rust parser (finite weights, checksum, version).
#[pyfunction]
fn checkpoint_from_bytes<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyDict>> {
    let cp = file::load_checkpoint(data).map_err(Error::from)?;
    let out = PyDict::new(py);
    out.set_item(
        "w",
        PyArray1::from_vec(py, cp.weights).reshape([cp.n_act, 2 * cp.n_ref])?,
    )?;
    out.set_item("samples", cp.samples)?;
    out.set_item("faults_latched", cp.faults_latched)?;
    out.set_item("controller_crc", cp.controller_crc)?;
    Ok(out)
}

/// Add the functions of this file to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(controller_from_bytes, m)?)?;
    m.add_function(wrap_pyfunction!(read_container, m)?)?;
    m.add_function(wrap_pyfunction!(checkpoint_from_bytes, m)?)?;
    m.add("FORMAT_VERSION", hardmount_core::container::VERSION)?;
    Ok(())
}
