//! Guard rails (docs/guard-rails.md) between Python dicts and `hardmount_core::GuardConfig`,
//! following the core's table of parameters (`GuardConfig::FIELDS`), and the fault flags by
//! name.

use hardmount_core::{
    flags,
    selftuning::guard::{FieldKind, GuardValue},
    BadDataPolicy, GuardConfig,
};
use pyo3::{
    exceptions::PyValueError,
    prelude::*,
    types::{PyDict, PyList},
};

use crate::{count, float_array, real, Error};

fn names() -> String {
    GuardConfig::FIELDS
        .iter()
        .map(|f| f.name)
        .collect::<Vec<_>>()
        .join(", ")
}

/// The defaults of `hardmount_core::GuardConfig` with the keys of `guard` replaced;
/// `u_max` may be one number for every actuator, one per actuator, or None for none.
pub fn from_dict(guard: Option<&Bound<'_, PyDict>>, n_act: usize) -> PyResult<GuardConfig> {
    let mut g = GuardConfig::default();
    let Some(d) = guard else { return Ok(g) };
    for (k, v) in d.iter() {
        let key: String = k.extract()?;
        let Some(f) = GuardConfig::FIELDS.iter().find(|f| f.name == key) else {
            return Err(PyValueError::new_err(format!(
                "unknown guard parameter {key:?}; expected one of {}",
                names()
            )));
        };
        let what = format!("guard parameter {}", f.name);
        let value = match f.kind {
            FieldKind::F64 => GuardValue::F64(real(&what, &v)?),
            FieldKind::U32 => {
                let n = count(&what, &v)?;
                GuardValue::U32(u32::try_from(n).map_err(|_| {
                    Error::Value(format!("{what} must be at most {}, got {n}", u32::MAX))
                })?)
            }
            FieldKind::PerActuator if v.is_none() => GuardValue::PerActuator(Vec::new()),
            FieldKind::PerActuator if v.cast::<PyList>().is_err() && v.len().is_err() => {
                GuardValue::PerActuator(vec![real(&what, &v)?; n_act])
            }
            FieldKind::PerActuator => GuardValue::PerActuator(
                float_array(&what, &v)?.as_array().iter().copied().collect(),
            ),
            FieldKind::Policy => {
                let name: String = v.extract().map_err(|_| {
                    Error::Value(format!("{what} must be 'hold' or 'ramp_to_zero'"))
                })?;
                GuardValue::Policy(BadDataPolicy::from_name(&name).ok_or_else(|| {
                    Error::Value(format!(
                        "{what} must be 'hold' or 'ramp_to_zero', got {name:?}"
                    ))
                })?)
            }
        };
        g.set(f.name, value).map_err(Error::from)?;
    }
    Ok(g)
}

/// `guard` as a dict of every parameter; `u_max` is the effective per-actuator list.
pub fn to_dict<'py>(
    py: Python<'py>,
    g: &GuardConfig,
    u_max: &[f64],
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for f in GuardConfig::FIELDS {
        match g.get(f.name) {
            Some(GuardValue::F64(v)) => d.set_item(f.name, v)?,
            Some(GuardValue::U32(v)) => d.set_item(f.name, v)?,
            Some(GuardValue::PerActuator(_)) => d.set_item(f.name, u_max.to_vec())?,
            Some(GuardValue::Policy(p)) => d.set_item(f.name, p.name())?,
            None => {}
        }
    }
    Ok(d)
}

/// `{flag name: count}` from per-bit counts.
pub fn counts_dict<'py>(py: Python<'py>, counts: &[u64]) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (name, c) in flags::NAMES.iter().zip(counts) {
        d.set_item(*name, *c)?;
    }
    Ok(d)
}

/// Names of the bits set in ``mask``, in bit order (unknown bits are ignored).
#[pyfunction]
pub fn fault_names(mask: u32) -> Vec<&'static str> {
    flags::NAMES
        .iter()
        .enumerate()
        .filter(|(b, _)| mask >> b & 1 == 1)
        .map(|(_, n)| *n)
        .collect()
}

/// The guard parameters a controller gets when none are given, as a dict (``u_max`` is
/// None: no actuator limits).
#[pyfunction]
pub fn guard_defaults(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let d = to_dict(py, &GuardConfig::default(), &[])?;
    d.set_item("u_max", py.None())?;
    Ok(d)
}

/// Add the flags, the parameter table and the functions of this file to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    let f = PyDict::new(py);
    for (b, name) in flags::NAMES.iter().enumerate() {
        f.set_item(*name, 1u32 << b)?;
    }
    m.add("FAULT_FLAGS", f)?;
    let fields = PyList::empty(py);
    for g in GuardConfig::FIELDS {
        let d = PyDict::new(py);
        d.set_item("name", g.name)?;
        d.set_item("kind", format!("{:?}", g.kind))?;
        d.set_item("doc", g.doc.trim())?;
        fields.append(d)?;
    }
    m.add("GUARD_FIELDS", fields)?;
    m.add_function(wrap_pyfunction!(fault_names, m)?)?;
    m.add_function(wrap_pyfunction!(guard_defaults, m)?)?;
    Ok(())
}
