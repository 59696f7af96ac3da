//! Guard rails (docs/guard-rails.md) between Python dicts and `hardmount_core::GuardConfig`,
//! and the fault flags by name.

use hardmount_core::{flags, BadDataPolicy, GuardConfig};
use pyo3::{exceptions::PyValueError, prelude::*, types::PyDict};

/// Every key of a guard dict, in documentation order.
pub const KEYS: [&str; 14] = [
    "a0_max",
    "a1_max",
    "u_max",
    "on_bad_data",
    "ramp_samples",
    "w_norm_max",
    "cost_ratio",
    "cost_window",
    "cost_min_drift",
    "cost_settle",
    "cost_drift",
    "snapshot_every",
    "recover_after",
    "stuck_after",
];

fn param<'a, 'py, T: FromPyObject<'a, 'py>>(key: &str, v: &'a Bound<'py, PyAny>) -> PyResult<T> {
    v.extract::<T>().map_err(|e| {
        let e: PyErr = e.into();
        PyValueError::new_err(format!("guard parameter {key}: {}", e.value(v.py())))
    })
}

/// The defaults of `hardmount_core::GuardConfig` with the keys of `guard` replaced;
/// `u_max` may be one number for every actuator or one per actuator.
pub fn from_dict(guard: Option<&Bound<'_, PyDict>>, n_act: usize) -> PyResult<GuardConfig> {
    let mut g = GuardConfig::default();
    let Some(d) = guard else { return Ok(g) };
    let (mut policy, mut ramp) = (None::<String>, None::<u32>);
    for (k, v) in d.iter() {
        let key: String = k.extract()?;
        match key.as_str() {
            "a0_max" => g.a0_max = param(&key, &v)?,
            "a1_max" => g.a1_max = param(&key, &v)?,
            "u_max" => {
                g.u_max = match v.extract::<f64>() {
                    Ok(x) => vec![x; n_act],
                    Err(_) => param::<Vec<f64>>(&key, &v)?,
                }
            }
            "on_bad_data" => policy = Some(param(&key, &v)?),
            "ramp_samples" => ramp = Some(param(&key, &v)?),
            "w_norm_max" => g.w_norm_max = param(&key, &v)?,
            "cost_ratio" => g.cost_ratio = param(&key, &v)?,
            "cost_window" => g.cost_window = param(&key, &v)?,
            "cost_min_drift" => g.cost_min_drift = param(&key, &v)?,
            "cost_settle" => g.cost_settle = param(&key, &v)?,
            "cost_drift" => g.cost_drift = param(&key, &v)?,
            "snapshot_every" => g.snapshot_every = param(&key, &v)?,
            "recover_after" => g.recover_after = param(&key, &v)?,
            "stuck_after" => g.stuck_after = param(&key, &v)?,
            other => {
                return Err(PyValueError::new_err(format!(
                    "unknown guard parameter {other:?}; expected one of {}",
                    KEYS.join(", ")
                )))
            }
        }
    }
    let default_ramp = match g.on_bad_data {
        BadDataPolicy::RampToZero { samples } => samples,
        BadDataPolicy::Hold => 1024,
    };
    g.on_bad_data = match policy.as_deref() {
        Some("hold") => BadDataPolicy::Hold,
        Some("ramp_to_zero") | None => BadDataPolicy::RampToZero {
            samples: ramp.unwrap_or(default_ramp),
        },
        Some(other) => {
            return Err(PyValueError::new_err(format!(
                "guard parameter on_bad_data must be 'hold' or 'ramp_to_zero', got {other:?}"
            )))
        }
    };
    if policy.as_deref() == Some("hold") && ramp.is_some() {
        return Err(PyValueError::new_err(
            "guard parameter ramp_samples needs on_bad_data='ramp_to_zero'",
        ));
    }
    Ok(g)
}

/// `guard` as a dict of the keys in [`KEYS`]; `u_max` is the effective per-actuator list.
pub fn to_dict<'py>(
    py: Python<'py>,
    g: &GuardConfig,
    u_max: &[f64],
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("a0_max", g.a0_max)?;
    d.set_item("a1_max", g.a1_max)?;
    d.set_item("u_max", u_max.to_vec())?;
    match g.on_bad_data {
        BadDataPolicy::Hold => {
            d.set_item("on_bad_data", "hold")?;
            d.set_item("ramp_samples", py.None())?;
        }
        BadDataPolicy::RampToZero { samples } => {
            d.set_item("on_bad_data", "ramp_to_zero")?;
            d.set_item("ramp_samples", samples)?;
        }
    }
    d.set_item("w_norm_max", g.w_norm_max)?;
    d.set_item("cost_ratio", g.cost_ratio)?;
    d.set_item("cost_window", g.cost_window)?;
    d.set_item("cost_min_drift", g.cost_min_drift)?;
    d.set_item("cost_settle", g.cost_settle)?;
    d.set_item("cost_drift", g.cost_drift)?;
    d.set_item("snapshot_every", g.snapshot_every)?;
    d.set_item("recover_after", g.recover_after)?;
    d.set_item("stuck_after", g.stuck_after)?;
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

/// Add the flags and functions of this file to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    let f = PyDict::new(py);
    for (b, name) in flags::NAMES.iter().enumerate() {
        f.set_item(*name, 1u32 << b)?;
    }
    m.add("FAULT_FLAGS", f)?;
    m.add_function(wrap_pyfunction!(fault_names, m)?)?;
    m.add_function(wrap_pyfunction!(guard_defaults, m)?)?;
    Ok(())
}
