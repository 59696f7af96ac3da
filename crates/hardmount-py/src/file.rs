//! Controller files and checkpoints (docs/export-format.md) through the core's one parser
//! and one writer, so that Python and the C ABI load and save the same way.

use std::path::PathBuf;

use hardmount_core::container::{Container, Dtype};
use hardmount_core::selftuning::{basis::BasisSpec, file, spec::Owner, update::UpdateSpec};
use hardmount_core::{fsio, Controller, ControllerSpec};
use numpy::{PyArray1, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::{
    prelude::*,
    types::{PyDict, PyList},
};

use crate::{
    selftuning::{SelfTuningController, LIMITS},
    Dim, Error,
};

/// A SelfTuningController from the bytes of a controller file (``hardmount.export``):
/// checksum, version, limits, every array and the guard parameters are checked by the same
/// Rust parser the C ABI uses. Raises ValueError saying what is wrong.
#[pyfunction]
fn controller_from_bytes(data: &[u8]) -> PyResult<SelfTuningController> {
    let c = Controller::from_bytes_with(data, &LIMITS).map_err(Error::from)?;
    Ok(SelfTuningController::from_core(c))
}

/// A SelfTuningController from the controller file at ``path`` (a regular file within the
/// size limit; read as the C ABI's ``hm_controller_create_from_file`` reads it).
#[pyfunction]
fn controller_from_file(path: PathBuf) -> PyResult<SelfTuningController> {
    let data = fsio::read_bounded(&path, LIMITS.max_file_bytes).map_err(Error::io(&path))?;
    let c = Controller::from_bytes_with(&data, &LIMITS)
        .map_err(|e| Error::Value(format!("{}: {e}", path.display())))?;
    Ok(SelfTuningController::from_core(c))
}

/// The bytes of the file at ``path``: a regular file of at most the limit's size.
#[pyfunction]
fn read_file(path: PathBuf) -> PyResult<Vec<u8>> {
    Ok(fsio::read_bounded(&path, LIMITS.max_file_bytes).map_err(Error::io(&path))?)
}

/// Write ``data`` to ``path`` atomically (a temporary file unique to this write, fsync,
/// rename, fsync of the folder): a crash leaves the old file or the new one, and a path
/// that exists but is not a regular file is refused. Stale temporaries of crashed writers
/// are removed.
#[pyfunction]
fn write_atomic(path: PathBuf, data: &[u8]) -> PyResult<()> {
    let _ = fsio::clean_stale_temporaries(&path);
    Ok(fsio::write_atomic(&path, data).map_err(Error::io(&path))?)
}

/// Every entry of a hardmount file, parsed and verified by the Rust parser:
/// dict(kind=int, entries={name: value}) with f64 arrays as ndarrays of their shape
/// (scalars as float), i64 scalars as int (arrays as int64 ndarrays), text as str.
#[pyfunction]
fn read_container<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyDict>> {
    let c = Container::parse_with(data, &LIMITS).map_err(Error::from)?;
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
                    return Err(Error::Value(format!(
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

/// A weight checkpoint's contents: dict(w=(n_act, n_regressor), samples, faults_latched,
/// controller_crc), verified by the Rust parser (finite weights, checksum, version).
#[pyfunction]
fn checkpoint_from_bytes<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyDict>> {
    let cp = file::load_checkpoint(data).map_err(Error::from)?;
    let out = PyDict::new(py);
    out.set_item(
        "w",
        PyArray1::from_vec(py, cp.weights).reshape([cp.n_act, cp.n_regressor])?,
    )?;
    out.set_item("samples", cp.samples)?;
    out.set_item("faults_latched", cp.faults_latched)?;
    out.set_item("controller_crc", cp.controller_crc)?;
    Ok(out)
}

/// The bytes of a weight checkpoint of ``w`` (n_act, n_regressor), finite, both at least 1.
#[pyfunction]
#[pyo3(signature = (w, *, samples = 0, faults_latched = 0, controller_crc = 0))]
fn checkpoint_bytes<'py>(
    py: Python<'py>,
    w: &Bound<'py, PyAny>,
    samples: u64,
    faults_latched: u32,
    controller_crc: u32,
) -> PyResult<Bound<'py, pyo3::types::PyBytes>> {
    let a = crate::float_array("w", w)?;
    let w = crate::view("w", &a, &["n_act", "n_regressor"], &[Dim::Any, Dim::Any])?;
    let (n_act, n_regressor) = (a.shape()[0], a.shape()[1]);
    let cp = file::Checkpoint {
        samples,
        faults_latched,
        controller_crc,
        ..file::Checkpoint::of(w.into_owned(), n_act, n_regressor).map_err(Error::from)?
    };
    Ok(pyo3::types::PyBytes::new(py, &file::checkpoint_bytes(&cp)))
}

/// The core's table of controller entries, as a list of dicts (name, kind, shape,
/// optional, doc, owner: "controller", "basis=<name>" or "update=<name>").
fn spec_fields(py: Python<'_>) -> PyResult<Bound<'_, PyList>> {
    let out = PyList::empty(py);
    for (owner, f) in ControllerSpec::fields_by_owner() {
        let owner = match owner {
            Owner::Controller => "controller".to_string(),
            Owner::Basis(n) => format!("basis={n}"),
            Owner::Update(n) => format!("update={n}"),
        };
        let d = PyDict::new(py);
        d.set_item("name", f.name)?;
        d.set_item("kind", f.kind.name())?;
        d.set_item("shape", f.shape)?;
        d.set_item("optional", f.optional)?;
        d.set_item("doc", f.doc)?;
        d.set_item("owner", owner)?;
        out.append(d)?;
    }
    Ok(out)
}

/// Add the functions of this file to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(controller_from_bytes, m)?)?;
    m.add_function(wrap_pyfunction!(controller_from_file, m)?)?;
    m.add_function(wrap_pyfunction!(read_file, m)?)?;
    m.add_function(wrap_pyfunction!(write_atomic, m)?)?;
    m.add_function(wrap_pyfunction!(read_container, m)?)?;
    m.add_function(wrap_pyfunction!(checkpoint_from_bytes, m)?)?;
    m.add_function(wrap_pyfunction!(checkpoint_bytes, m)?)?;
    m.add("FORMAT_VERSION", hardmount_core::container::VERSION)?;
    m.add("SPEC_FIELDS", spec_fields(m.py())?)?;
    m.add("BASES", BasisSpec::NAMES.to_vec())?;
    m.add("UPDATES", UpdateSpec::NAMES.to_vec())?;
    m.add("MAX_FILE_BYTES", LIMITS.max_file_bytes)?;
    Ok(())
}
