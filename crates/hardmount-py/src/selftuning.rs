//! `SelfTuningController` (the core's deployable [`Controller`]), `ClosedLoop` and the
//! timing helpers: arguments are converted and checked for shape here, everything else is
//! the core's.

use std::{borrow::Cow, path::PathBuf};

use hardmount_core::{
    bench,
    container::Limits,
    fsio,
    selftuning::{
        n_snapshots,
        spec::{SpecBuilder, SpecKind},
    },
    ClosedLoopConfig, ClosedLoopState, ConfigError, Controller, ControllerSpec, Injection,
    SelfTuningConfig, SelfTuningState, SsMatrices,
};
use numpy::{PyArray1, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::{
    prelude::*,
    types::{PyBytes, PyDict, PyList},
};

use crate::{count, float_array, guard, real, view, ArrayLike, Dim, Error};

/// The arguments `plant_a` to `plant_d`, converted strictly.
pub(crate) fn plant_arrays<'py>(abcd: [&Bound<'py, PyAny>; 4]) -> PyResult<[ArrayLike<'py>; 4]> {
    let [a, b, c, d] = abcd;
    Ok([
        float_array("plant_a", a)?,
        float_array("plant_b", b)?,
        float_array("plant_c", c)?,
        float_array("plant_d", d)?,
    ])
}

/// K closed loops' plants (A, B, C, D) from [`plant_arrays`], checked to be [K x] n_plant x
/// n_plant, n_plant x (n_ref + n_taps + n_act), n_sens x n_plant and n_sens x (n_ref + n_taps +
/// n_act): with the leading axis K for the lanes (`lanes` true), one plant without it.
/// `n_plant` `None`: as many states as `plant_a` has rows.
pub(crate) struct Plants<'a> {
    n_plant: usize,
    /// K, or 1 for one plant.
    count: usize,
    abcd: [Cow<'a, [f64]>; 4],
}

impl<'a> Plants<'a> {
    pub(crate) fn new(
        m: &'a [ArrayLike<'_>; 4],
        lanes: bool,
        n_plant: Option<usize>,
        n_in: usize,
        n_sens: usize,
    ) -> Result<Self, Error> {
        const IN: &str = "n_ref + n_taps + n_act";
        let lead = usize::from(lanes);
        let at = |axis: usize| m[0].shape().get(axis).copied().unwrap_or(0);
        let n_plant = n_plant.unwrap_or(at(lead));
        let (np, ni, ns) = (Dim::Is(n_plant), Dim::Is(n_in), Dim::Is(n_sens));
        let k = Dim::Is(at(0));
        let shapes = [
            ("plant_a", ("n_plant", np), ("n_plant", np)),
            ("plant_b", ("n_plant", np), (IN, ni)),
            ("plant_c", ("n_sens", ns), ("n_plant", np)),
            ("plant_d", ("n_sens", ns), (IN, ni)),
        ];
        // Plant j's view, its labels and extents without the K axis for one plant.
        let one = |j: usize| {
            let (name, rows, cols) = shapes[j];
            let (labels, want) = (["K", rows.0, cols.0], [k, rows.1, cols.1]);
            view(name, &m[j], &labels[1 - lead..], &want[1 - lead..])
        };
        let abcd = [one(0)?, one(1)?, one(2)?, one(3)?];
        let count = if lanes { at(0) } else { 1 };
        Ok(Self {
            n_plant,
            count,
            abcd,
        })
    }

    /// Plant `i`'s matrices (the one plant's: `i` 0).
    pub(crate) fn matrices(&self, i: usize) -> SsMatrices<'_> {
        let part = |j: usize| {
            let n = self.abcd[j].len() / self.count;
            &self.abcd[j][i * n..(i + 1) * n]
        };
        SsMatrices {
            n_states: self.n_plant,
            a: part(0),
            b: part(1),
            c: part(2),
            d: part(3),
        }
    }
}

/// `plant_lags` (n_taps, 2) of whole numbers `[input, lag]` as the core's flat pairs;
/// `None` or empty: no taps. Their ranges are the core's to check.
pub(crate) fn lag_pairs(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Vec<usize>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(Vec::new());
    };
    let arr = float_array("plant_lags", obj)?;
    if arr.shape().first() == Some(&0) {
        return Ok(Vec::new());
    }
    let v = view(
        "plant_lags",
        &arr,
        &["n_taps", "2"],
        &[Dim::Any, Dim::Is(2)],
    )?;
    v.iter()
        .enumerate()
        .map(|(i, &x)| {
            if x.fract() == 0.0 && (0.0..4.0e9).contains(&x) {
                Ok(x as usize)
            } else {
                Err(Error::Value(format!(
                    "plant_lags[{}, {}] must be a whole number >= 0 (an input index or a lag in samples), got {x}",
                    i / 2,
                    i % 2
                ))
                .into())
            }
        })
        .collect()
}

/// An optional `(channels, n_samples)` signal, checked for shape (not for finiteness: a
/// NaN in a measured signal is a fault the guard handles).
fn optional_signal<'a>(
    name: &str,
    x: &'a Option<ArrayLike<'_>>,
    label: &str,
    channels: usize,
    n_samples: usize,
) -> Result<Option<Cow<'a, [f64]>>, Error> {
    let Some(x) = x else { return Ok(None) };
    let want = [Dim::Is(channels), Dim::Is(n_samples)];
    Ok(Some(view(name, x, &[label, "n_samples"], &want)?))
}

/// An optional array argument, converted strictly.
fn opt_array<'py>(name: &str, x: Option<&Bound<'py, PyAny>>) -> PyResult<Option<ArrayLike<'py>>> {
    match x {
        Some(x) if !x.is_none() => Ok(Some(float_array(name, x)?)),
        _ => Ok(None),
    }
}

/// The keyword arguments of a controller, given to the core's [`SpecBuilder`] by the kind
/// of each entry ([`ControllerSpec::field`]); `w0`, `guard` and `fs` are taken out.
fn controller_from_kwargs(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Controller> {
    let mut b = SpecBuilder::new();
    let (mut w0, mut guard, mut fs) = (None, None, None);
    for (k, v) in kwargs.into_iter().flat_map(|kw| kw.iter()) {
        let key: String = k.extract()?;
        if v.is_none() {
            // None leaves an argument out; an unknown name is refused all the same.
            if !matches!(key.as_str(), "w0" | "guard" | "fs") {
                ControllerSpec::field(&key).map_err(Error::from)?;
            }
            continue;
        }
        match key.as_str() {
            "w0" => {
                w0 = Some(
                    float_array("w0", &v)?
                        .as_array()
                        .iter()
                        .copied()
                        .collect::<Vec<_>>(),
                )
            }
            "guard" => {
                let d = v
                    .cast::<PyDict>()
                    .map_err(|_| Error::Value("guard must be a dict of guard parameters".into()))?;
                guard = Some(d.clone());
            }
            "fs" => fs = Some(real("fs", &v)?),
            _ => set_entry(&mut b, &key, &v)?,
        }
    }
    let spec = b.build().map_err(Error::from)?;
    let g = guard::from_dict(guard.as_ref(), spec.dims.n_act)?;
    Ok(Controller::new(spec, g, w0.as_deref(), fs).map_err(Error::from)?)
}

/// The argument `key` converted by its entry's kind and given to `b`.
fn set_entry(b: &mut SpecBuilder, key: &str, v: &Bound<'_, PyAny>) -> PyResult<()> {
    let field = ControllerSpec::field(key).map_err(Error::from)?;
    let name = field.name;
    let array = |name: &str, v: &Bound<'_, PyAny>| -> PyResult<(Vec<u64>, Vec<f64>)> {
        let a = float_array(name, v)?;
        let dims = a.shape().iter().map(|&d| d as u64).collect();
        Ok((dims, a.as_array().iter().copied().collect()))
    };
    let r = match field.kind {
        SpecKind::Count => b.set_count(name, count(name, v)?),
        SpecKind::Scalar => b.set_scalar(name, real(name, v)?),
        SpecKind::Array => {
            let (dims, data) = array(name, v)?;
            b.set_array(name, &dims, &data)
        }
        SpecKind::ArrayList => {
            let list = v.cast::<PyList>().map_err(|_| {
                Error::Value(format!("{name} must be a list of arrays ({})", field.shape))
            })?;
            b.start_array_list(name).map_err(Error::from)?;
            for (i, item) in list.iter().enumerate() {
                let (dims, data) = array(&format!("{name}.{i}"), &item)?;
                b.push_array_item(name, &dims, &data).map_err(Error::from)?;
            }
            Ok(&mut *b)
        }
        SpecKind::Text => {
            let t: String = v
                .extract()
                .map_err(|_| Error::Value(format!("{name} must be a string")))?;
            b.set_text(name, &t)
        }
    };
    r.map_err(Error::from)?;
    Ok(())
}

/// The controller's configuration and state in a class's fields, for the shared methods.
trait Parts {
    fn config(&self) -> &SelfTuningConfig;
    fn state(&self) -> &SelfTuningState;
    fn state_mut(&mut self) -> &mut SelfTuningState;
    /// Multiply-adds per sample (the controller's, or the closed loop's).
    fn macs(&self) -> usize;
}

/// The `#[pymethods]` block of a class implementing [`Parts`]: the methods in braces, then
/// those both classes share, written once here (PyO3 takes one `#[pymethods]` block per
/// class short of its `multiple-pymethods` feature, hence a macro).
macro_rules! controller_pymethods {
    ($class:ident, { $($own:tt)* }) => {
        #[pymethods]
        impl $class {
            $($own)*

            /// The weights w (n_w,), W row by row; setting checks length, finiteness and the
            /// weight bounds loaded weights pass (the guard's w_norm_max, Limits::max_w_norm)
            /// and leaves the filter states alone (the new weights become the last good ones).
            #[getter]
            fn weights<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
                PyArray1::from_slice(py, self.state().weights())
            }

            #[setter]
            fn set_weights(&mut self, w: &Bound<'_, PyAny>) -> PyResult<()> {
                let nw = self.config().n_weights();
                let w = float_array("weights", w)?;
                let w = view("weights", &w, &["n_w"], &[Dim::Is(nw)])?;
                let w_norm_max = self.config().guard().w_norm_max;
                Ok(self
                    .state_mut()
                    .set_weights_within(&w, w_norm_max)
                    .map_err(Error::from)?)
            }

            /// Stop adapting: W stays bit-identical while every filter keeps running.
            fn freeze(&mut self) {
                self.state_mut().freeze();
            }

            /// Adapt again from the current W.
            fn resume(&mut self) {
                self.state_mut().resume();
            }

            /// Whether W is being adapted.
            #[getter]
            fn adapting(&self) -> bool {
                self.state().is_adapting()
            }

            /// Multiply-adds per sample of the implemented structure.
            fn macs_per_sample(&self) -> usize {
                Parts::macs(self)
            }

            /// The guard-rail parameters (dict; u_max per actuator, inf where none).
            #[getter]
            fn guard<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
                let c = self.config();
                guard::to_dict(py, c.guard(), c.u_max())
            }

            /// Fault bits of the last sample (see FAULT_FLAGS).
            #[getter]
            fn faults(&self) -> u32 {
                self.state().faults()
            }

            /// Fault bits raised since the last clear_faults().
            #[getter]
            fn faults_latched(&self) -> u32 {
                self.state().faults_latched()
            }

            /// Clear the latched fault bits.
            fn clear_faults(&mut self) {
                self.state_mut().clear_faults();
            }

            /// Samples on which each flag was raised since construction or reset, {name: count}.
            #[getter]
            fn fault_counts<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
                guard::counts_dict(py, self.state().guard().counts())
            }

            /// The weights a rollback would restore (n_w,).
            #[getter]
            fn last_good_weights<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
                PyArray1::from_slice(py, self.state().guard().last_good_weights())
            }
        }
    };
}

/// Self-tuning feedforward controller, running in Rust: a feedforward basis whose weights an
/// update algorithm tunes with the normalized step (45), optional skyhook feedback, and the
/// guard rails. All arguments are keyword-only and are the entries of a controller file
/// (docs/export-format.md, ``SPEC_FIELDS``), plus ``w0`` (initial weights, zeros if
/// omitted), ``guard`` (dict of guard parameters, ``GUARD_FIELDS``) and ``fs`` (Hz).
#[pyclass(module = "hardmount._core")]
pub struct SelfTuningController {
    ctl: Controller,
}

impl SelfTuningController {
    /// The core's controller (for the lanes binding).
    pub(crate) fn core(&self) -> &Controller {
        &self.ctl
    }
}

impl Parts for SelfTuningController {
    fn config(&self) -> &SelfTuningConfig {
        self.ctl.config()
    }
    fn state(&self) -> &SelfTuningState {
        self.ctl.state()
    }
    fn state_mut(&mut self) -> &mut SelfTuningState {
        self.ctl.state_mut()
    }
    fn macs(&self) -> usize {
        self.ctl.config().macs_per_sample()
    }
}

impl SelfTuningController {
    pub(crate) fn from_core(ctl: Controller) -> Self {
        Self { ctl }
    }
}

/// The file-reading limits of the bindings: the core's defaults.
pub(crate) const LIMITS: Limits = Limits::DEFAULT;

controller_pymethods! {
    SelfTuningController, {
    #[new]
    #[pyo3(signature = (**kwargs))]
    fn new(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        Ok(Self {
            ctl: controller_from_kwargs(kwargs)?,
        })
    }

    /// One sample: a0 (n_ref,), a1 (n_sens,) measured; returns (u (n_act,), J). u is always
    /// finite: a non-finite or out-of-range sample is a fault, and u follows the guard's
    /// bad-data policy.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        a0: &Bound<'py, PyAny>,
        a1: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyArray1<f64>>, f64)> {
        let c = self.ctl.config();
        let (a0, a1) = (float_array("a0", a0)?, float_array("a1", a1)?);
        let a0 = view("a0", &a0, &["n_ref"], &[Dim::Is(c.n_ref())])?;
        let a1 = view("a1", &a1, &["n_sens"], &[Dim::Is(c.n_sens())])?;
        let mut u = vec![0.0; c.n_act()];
        let j = self.ctl.step(&a0, &a1, &mut u);
        Ok((PyArray1::from_vec(py, u), j))
    }

    /// Process recorded signals open loop: a0 (n_ref, N), a1 (n_sens, N), time last.
    ///
    /// Returns dict(u=(n_act, N), J=(N,), w_hist=(N // decimate, n_w)); w_hist row s is w
    /// after the update of sample k = (s + 1) * decimate - 1 (none when decimate = 0).
    /// The state carries over to the next call.
    #[pyo3(signature = (a0, a1, *, decimate = 0))]
    fn run<'py>(
        &mut self,
        py: Python<'py>,
        a0: &Bound<'py, PyAny>,
        a1: &Bound<'py, PyAny>,
        decimate: usize,
    ) -> PyResult<Bound<'py, PyDict>> {
        let (a0, a1) = (float_array("a0", a0)?, float_array("a1", a1)?);
        let (c, state) = self.ctl.parts_mut();
        let a0_ = view("a0", &a0, &["n_ref", "n_samples"], &[Dim::Is(c.n_ref()), Dim::Any])?;
        let n = a0.shape()[1];
        let a1_ = view("a1", &a1, &["n_sens", "n_samples"], &[Dim::Is(c.n_sens()), Dim::Is(n)])?;
        let (nw, na) = (c.n_weights(), c.n_act());
        let snaps = n_snapshots(n, decimate);
        let (u, j, w) = py
            .detach(|| {
                let (mut u, mut j, mut w) =
                    (vec![0.0; na * n], vec![0.0; n], vec![0.0; snaps * nw]);
                c.run(state, &a0_, &a1_, &mut u, &mut j, &mut w, decimate)
                    .map(|()| (u, j, w))
            })
            .map_err(Error::from)?;
        let out = PyDict::new(py);
        out.set_item("u", PyArray1::from_vec(py, u).reshape([na, n])?)?;
        out.set_item("J", PyArray1::from_vec(py, j))?;
        out.set_item("w_hist", PyArray1::from_vec(py, w).reshape([snaps, nw])?)?;
        Ok(out)
    }

    /// Back to how it was built (or loaded): every filter state and the guard zeroed, the
    /// weights back to the initial weights w0; the adapt flag is kept.
    fn reset(&mut self) {
        self.ctl.reset();
    }

    /// The controller file of this controller (its initial weights, or ``weights`` (n_w,)
    /// instead), with ``meta`` entries {name: str | int | float | array} written as
    /// ``meta.<name>``.
    #[pyo3(signature = (*, weights = None, meta = None))]
    fn to_bytes<'py>(
        &self,
        py: Python<'py>,
        weights: Option<&Bound<'py, PyAny>>,
        meta: Option<&Bound<'py, PyDict>>,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let nw = self.ctl.config().n_weights();
        let w = match opt_array("weights", weights)? {
            Some(w) => view("weights", &w, &["n_w"], &[Dim::Is(nw)])?.into_owned(),
            None => self.ctl.initial_weights().to_vec(),
        };
        // What a loader would refuse is not written: finite, within the weight bounds.
        let w_norm_max = self.ctl.config().guard().w_norm_max;
        LIMITS
            .check_weights("weights", &w, w_norm_max)
            .map_err(Error::from)?;
        let mut entries = Vec::new();
        if let Some(m) = meta {
            for (k, v) in m.iter() {
                let key: String = k.extract()?;
                if key.is_empty() || !key.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_') {
                    return Err(Error::Value(format!(
                        "meta key {key:?} must be letters, digits and '_'"
                    ))
                    .into());
                }
                entries.push((format!("meta.{key}"), crate::MetaValue::from_py(&key, &v)?));
            }
        }
        let bytes = self.ctl.file_bytes(&w, |f| {
            for (name, v) in &entries {
                v.write(f, name);
            }
        });
        Ok(PyBytes::new(py, &bytes))
    }

    /// Write the controller file (as ``to_bytes()``) to ``path`` atomically: a crash leaves
    /// the old file or the new one; a path that is not a regular file is refused.
    fn save(&self, path: PathBuf) -> PyResult<()> {
        let bytes = self.ctl.to_bytes();
        Ok(fsio::write_atomic(&path, &bytes).map_err(Error::io(&path))?)
    }

    /// A checkpoint of the current weights (bytes), tied to this controller's identity.
    fn checkpoint<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        PyBytes::new(py, &self.ctl.checkpoint())
    }

    /// Load the weights of a checkpoint (bytes): refused when it is corrupt, of other sizes
    /// or of another controller; nothing changes then.
    fn restore(&mut self, data: &[u8]) -> PyResult<()> {
        Ok(self.ctl.restore(data).map_err(Error::from)?)
    }

    /// Save a checkpoint of the current weights to ``path`` atomically.
    fn save_checkpoint(&self, path: PathBuf) -> PyResult<()> {
        let bytes = self.ctl.checkpoint();
        Ok(fsio::write_atomic(&path, &bytes).map_err(Error::io(&path))?)
    }

    /// Load the weights of the checkpoint file at ``path`` (see ``restore``).
    fn load_checkpoint(&mut self, path: PathBuf) -> PyResult<()> {
        let data = fsio::read_bounded(&path, LIMITS.max_file_bytes).map_err(Error::io(&path))?;
        self.ctl
            .restore(&data)
            .map_err(|e| Error::Value(format!("{}: {e}", path.display())).into())
    }

    fn __repr__(&self) -> String {
        let c = self.ctl.config();
        format!(
            "SelfTuningController(n_ref={}, n_sens={}, n_act={}, basis={:?}, update={:?}, \
             n_weights={}, fs={}, adapting={}, samples={}, faults_latched={:#x}, identity={:#010x})",
            c.n_ref(),
            c.n_sens(),
            c.n_act(),
            c.basis().name(),
            c.update().name(),
            c.n_weights(),
            self.ctl.fs().map_or("None".to_string(), |f| format!("{f}")),
            py_bool(self.ctl.state().is_adapting()),
            self.ctl.state().guard().samples(),
            self.ctl.state().faults_latched(),
            self.ctl.identity(),
        )
    }

    /// Number of reference sensors a0.
    #[getter]
    fn n_ref(&self) -> usize {
        self.ctl.config().n_ref()
    }

    /// Number of error sensors a1.
    #[getter]
    fn n_sens(&self) -> usize {
        self.ctl.config().n_sens()
    }

    /// Number of actuators.
    #[getter]
    fn n_act(&self) -> usize {
        self.ctl.config().n_act()
    }

    /// Length of the regressor psi.
    #[getter]
    fn n_regressor(&self) -> usize {
        self.ctl.config().n_regressor()
    }

    /// Number of weights, n_act * n_regressor.
    #[getter]
    fn n_weights(&self) -> usize {
        self.ctl.config().n_weights()
    }

    /// The feedforward basis's name.
    #[getter]
    fn basis(&self) -> &'static str {
        self.ctl.config().basis().name()
    }

    /// The update algorithm's name.
    #[getter]
    fn update(&self) -> &'static str {
        self.ctl.config().update().name()
    }

    /// The initial weights (n_w,): what reset() returns to.
    #[getter]
    fn initial_weights<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.ctl.initial_weights())
    }

    /// Samples stepped since construction or reset.
    #[getter]
    fn samples(&self) -> u64 {
        self.ctl.state().guard().samples()
    }

    /// The controller's identity: the CRC-32 of the controller file it was loaded from, or
    /// of its own file (to_bytes()) when built from arrays. Checkpoints carry it.
    #[getter]
    fn file_crc(&self) -> u32 {
        self.ctl.identity()
    }

    /// Sample rate the filters were designed for, Hz (None when not given).
    #[getter]
    fn fs(&self) -> Option<f64> {
        self.ctl.fs()
    }
}
}

/// Closed-loop simulation of a controller with a plant [a0 (n_ref); u (n_act)] -> a1
/// (n_sens) driven by the floor motion the controller measures, A block diagonal in 1x1
/// and 2x2 blocks. Copies the controller's configuration, current weights (its initial
/// weights here) and adapt flag; the filter states start at zero. ``plant_lags`` (n_taps,
/// 2) of [input, lag] are delay lines on the plant's inputs, whose state-space inputs are
/// then [a0 (n_ref); taps (n_taps); u (n_act)].
#[pyclass(module = "hardmount._core")]
pub struct ClosedLoop {
    config: ClosedLoopConfig,
    state: ClosedLoopState,
}

impl Parts for ClosedLoop {
    fn config(&self) -> &SelfTuningConfig {
        self.config.controller()
    }
    fn state(&self) -> &SelfTuningState {
        self.state.controller()
    }
    fn state_mut(&mut self) -> &mut SelfTuningState {
        self.state.controller_mut()
    }
    fn macs(&self) -> usize {
        self.config.macs_per_sample()
    }
}

controller_pymethods! {
    ClosedLoop, {
    #[new]
    #[pyo3(signature = (*, controller, plant_a, plant_b, plant_c, plant_d, plant_lags=None))]
    fn new(
        controller: PyRef<'_, SelfTuningController>,
        plant_a: &Bound<'_, PyAny>,
        plant_b: &Bound<'_, PyAny>,
        plant_c: &Bound<'_, PyAny>,
        plant_d: &Bound<'_, PyAny>,
        plant_lags: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let c = controller.ctl.config();
        let lags = lag_pairs(plant_lags)?;
        let n_in = c.n_ref() + lags.len() / 2 + c.n_act();
        let m = plant_arrays([plant_a, plant_b, plant_c, plant_d])?;
        let plant = Plants::new(&m, false, None, n_in, c.n_sens())?;
        let config = ClosedLoopConfig::with_lags(c.clone(), plant.matrices(0), &lags)
            .map_err(Error::from)?;
        let state = config
            .state_from(controller.ctl.state())
            .map_err(Error::from)?;
        Ok(Self { config, state })
    }

    /// Simulate a0 (n_ref, N) with optional sensor noises n0 (n_ref, N) on the measured
    /// a0 and n1 (n_sens, N) on the measured a1.
    ///
    /// Fault injection (docs/guard-rails.md): a NaN or inf in n0/n1 makes that measurement
    /// non-finite; a0_override (n_ref, N) and a1_override (n_sens, N) replace the measured
    /// value wherever they are finite (NaN: use the true value plus noise), e.g. a stuck
    /// sensor. a0, the true floor motion, must be finite.
    ///
    /// Returns dict(J=(N,), w_hist=(N // decimate, n_w), w_final=(n_w,),
    /// u_max_abs=(n_act,), nonfinite_u=int, fault_counts={flag: samples in this call},
    /// faults=int, faults_latched=int), plus u=(n_act, N), a1m=(n_sens, N) and
    /// fault_mask=(N,) uint32 when record=True. Chunked calls continue from the state.
    #[pyo3(signature = (a0, *, n0 = None, n1 = None, a0_override = None, a1_override = None,
                        decimate = 64, record = false))]
    #[allow(clippy::too_many_arguments)]
    fn run<'py>(
        &mut self,
        py: Python<'py>,
        a0: &Bound<'py, PyAny>,
        n0: Option<&Bound<'py, PyAny>>,
        n1: Option<&Bound<'py, PyAny>>,
        a0_override: Option<&Bound<'py, PyAny>>,
        a1_override: Option<&Bound<'py, PyAny>>,
        decimate: usize,
        record: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let c = &self.config;
        let ctrl = c.controller();
        let a0 = float_array("a0", a0)?;
        let (n0, n1) = (opt_array("n0", n0)?, opt_array("n1", n1)?);
        let (o0, o1) = (opt_array("a0_override", a0_override)?, opt_array("a1_override", a1_override)?);
        let a0_ = view("a0", &a0, &["n_ref", "n_samples"], &[Dim::Is(c.n_floor()), Dim::Any])?;
        let n = a0.shape()[1];
        let (nr, ns, na) = (ctrl.n_ref(), ctrl.n_sens(), ctrl.n_act());
        let n0_ = optional_signal("n0", &n0, "n_ref", nr, n)?;
        let n1_ = optional_signal("n1", &n1, "n_sens", ns, n)?;
        let o0_ = optional_signal("a0_override", &o0, "n_ref", nr, n)?;
        let o1_ = optional_signal("a1_override", &o1, "n_sens", ns, n)?;
        let inj = Injection {
            n0: n0_.as_deref(),
            n1: n1_.as_deref(),
            a0_override: o0_.as_deref(),
            a1_override: o1_.as_deref(),
        };
        let state = &mut self.state;
        let r = py
            .detach(|| c.run_collected(state, &a0_, &inj, decimate, record))
            .map_err(Error::from)?;
        let (nw, cs) = (ctrl.n_weights(), self.state.controller());
        let out = PyDict::new(py);
        out.set_item("J", PyArray1::from_vec(py, r.j))?;
        let snaps = n_snapshots(n, decimate);
        out.set_item("w_hist", PyArray1::from_vec(py, r.w_hist).reshape([snaps, nw])?)?;
        out.set_item("w_final", PyArray1::from_slice(py, cs.weights()))?;
        out.set_item("u_max_abs", PyArray1::from_vec(py, r.u_max_abs))?;
        out.set_item("nonfinite_u", r.stats.nonfinite_u)?;
        out.set_item("fault_counts", guard::counts_dict(py, &r.fault_counts)?)?;
        out.set_item("faults", cs.faults())?;
        out.set_item("faults_latched", cs.faults_latched())?;
        if record {
            out.set_item("u", PyArray1::from_vec(py, r.u).reshape([na, n])?)?;
            out.set_item("a1m", PyArray1::from_vec(py, r.a1m).reshape([ns, n])?)?;
            out.set_item("fault_mask", PyArray1::from_vec(py, r.fault_mask))?;
        }
        Ok(out)
    }

    /// Back to how it was built: plant and every filter state zeroed, the weights back to
    /// those copied from the controller; the adapt flag is kept.
    fn reset(&mut self) {
        self.state.reset();
    }

    /// Swap the plant for another with as many states (a step change of the plant's
    /// parameters); the controller, its guard and every state carry on (the plant state is
    /// read in the new plant's coordinates). Shapes as in the constructor.
    #[pyo3(signature = (*, plant_a, plant_b, plant_c, plant_d))]
    fn set_plant(
        &mut self,
        plant_a: &Bound<'_, PyAny>,
        plant_b: &Bound<'_, PyAny>,
        plant_c: &Bound<'_, PyAny>,
        plant_d: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let c = self.config.controller();
        let m = plant_arrays([plant_a, plant_b, plant_c, plant_d])?;
        let plant = Plants::new(
            &m,
            false,
            Some(self.config.plant().n_states()),
            self.config.n_floor() + self.config.lags().n_taps() + c.n_act(),
            c.n_sens(),
        )?;
        self.config = self.config.with_plant(plant.matrices(0)).map_err(Error::from)?;
        Ok(())
    }

    fn __repr__(&self) -> String {
        let c = self.config.controller();
        format!(
            "ClosedLoop(n_ref={}, n_sens={}, n_act={}, plant_states={}, update={:?}, adapting={}, samples={})",
            self.config.n_floor(),
            c.n_sens(),
            c.n_act(),
            self.config.plant().n_states(),
            c.update().name(),
            py_bool(self.state.controller().is_adapting()),
            self.state.controller().guard().samples(),
        )
    }
}
}

/// `True` / `False`, as Python prints a bool.
fn py_bool(b: bool) -> &'static str {
    if b {
        "True"
    } else {
        "False"
    }
}

/// Nanoseconds of each controller step over ``inputs`` (n_samples, n_ref + n_sens): row k is
/// [a0(k), a1(k)], timed one by one in Rust.
///
/// Runs on a copy of the controller's state (the controller is unchanged). Each step is
/// bracketed by two ``Instant::now()`` calls; the median cost of an empty pair (measured
/// just before) is subtracted, so single entries may be slightly negative.
#[pyfunction]
fn bench_controller_step<'py>(
    py: Python<'py>,
    controller: PyRef<'py, SelfTuningController>,
    inputs: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let c = controller.ctl.config();
    let x = float_array("inputs", inputs)?;
    let want = [Dim::Any, Dim::Is(c.n_ref() + c.n_sens())];
    let x = view("inputs", &x, &["n_samples", "n_ref + n_sens"], &want)?;
    let state = controller.ctl.state();
    let times = py.detach(|| bench::controller_step_ns(c, state, &x));
    Ok(PyArray1::from_vec(py, times))
}

/// A timer of `bench` on the closed loop, its `a0` (n_floor x n_samples) checked first.
type LoopTimer =
    fn(&ClosedLoopConfig, &ClosedLoopState, &[f64], usize, usize) -> Result<f64, ConfigError>;

fn time_loop(
    py: Python<'_>,
    closed_loop: &ClosedLoop,
    a0: &Bound<'_, PyAny>,
    repeats: usize,
    timer: LoopTimer,
) -> PyResult<f64> {
    let c = &closed_loop.config;
    let a0 = float_array("a0", a0)?;
    let want = [Dim::Is(c.n_floor()), Dim::Any];
    let a0_ = view("a0", &a0, &["n_ref", "n_samples"], &want)?;
    let n = a0.shape()[1];
    let state = &closed_loop.state;
    let best = py.detach(|| timer(c, state, &a0_, n, repeats));
    Ok(best.map_err(Error::from)?)
}

/// Best wall-clock seconds of ``closed_loop.run(a0)`` (decimate = 64) over ``repeats``
/// runs, each on a fresh copy of the current state, so the object is unchanged.
#[pyfunction]
#[pyo3(signature = (closed_loop, a0, *, repeats = 3))]
fn bench_closed_loop(
    py: Python<'_>,
    closed_loop: PyRef<'_, ClosedLoop>,
    a0: &Bound<'_, PyAny>,
    repeats: usize,
) -> PyResult<f64> {
    time_loop(py, &closed_loop, a0, repeats, bench::closed_loop_seconds)
}

/// Best wall-clock seconds over ``repeats`` runs of the closed loop's controller work that
/// depends on ``a0`` alone (the basis's regressor and the update's filters on it, sample by
/// sample, from a copy of the current state).
#[pyfunction]
#[pyo3(signature = (closed_loop, a0, *, repeats = 3))]
fn bench_floor_driven(
    py: Python<'_>,
    closed_loop: PyRef<'_, ClosedLoop>,
    a0: &Bound<'_, PyAny>,
    repeats: usize,
) -> PyResult<f64> {
    time_loop(py, &closed_loop, a0, repeats, bench::floor_driven_seconds)
}

/// Add the classes and functions of this file to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<SelfTuningController>()?;
    m.add_class::<ClosedLoop>()?;
    m.add_function(wrap_pyfunction!(bench_controller_step, m)?)?;
    m.add_function(wrap_pyfunction!(bench_closed_loop, m)?)?;
    m.add_function(wrap_pyfunction!(bench_floor_driven, m)?)?;
    Ok(())
}
