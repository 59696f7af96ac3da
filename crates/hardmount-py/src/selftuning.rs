//! `SelfTuningController`, `ClosedLoop` and the timing helpers: shapes are checked here,
//! everything else in `hardmount_core`.

use std::{borrow::Cow, hint::black_box, time::Instant};

use hardmount_core::{
    selftuning::{file::ControllerFile, n_snapshots},
    ClosedLoopConfig, ClosedLoopState, Injection, Record, SelfTuningConfig, SelfTuningSpec,
    SelfTuningState, SsMatrices,
};
use numpy::{PyArray1, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::{prelude::*, types::PyDict};

use crate::{guard, view, ArrayLike, Dim, Error};

/// `sos` as rows `[b0, b1, b2, a0, a1, a2]`, checked to be `(n_sections, 6)`.
fn sos_rows(name: &str, sos: &ArrayLike<'_>) -> Result<Vec<[f64; 6]>, Error> {
    let v = view(name, sos, &["n_sections", "6"], &[Dim::Any, Dim::Is(6)])?;
    Ok(v.as_chunks::<6>().0.to_vec())
}

/// First axis of `arr`, 0 for a 0-d array (which `view` then refuses).
fn rows(arr: &ArrayLike<'_>) -> usize {
    arr.shape().first().copied().unwrap_or(0)
}

/// Refuse NaN and infinity in a signal (channels x n_samples, C order): one would poison
/// every state and weight.
fn finite(name: &str, x: &[f64], n_samples: usize) -> Result<(), Error> {
    let n = n_samples.max(1);
    match x.iter().position(|v| !v.is_finite()) {
        Some(i) if n_samples == 1 => Err(Error::Shape(format!("{name}[{i}] is not finite"))),
        Some(i) => Err(Error::Shape(format!(
            "{name}[{}, {}] is not finite",
            i / n,
            i % n
        ))),
        None => Ok(()),
    }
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

/// The floor motion a0 (n_floor, N) of a closed loop, checked for shape and finiteness,
/// with its N.
fn floor_motion<'a>(
    c: &ClosedLoopConfig,
    a0: &'a ArrayLike<'_>,
) -> Result<(Cow<'a, [f64]>, usize), Error> {
    let a0_ = view(
        "a0",
        a0,
        &["n_floor", "n_samples"],
        &[Dim::Is(c.n_floor()), Dim::Any],
    )?;
    let n = a0.shape()[1];
    finite("a0", &a0_, n)?;
    Ok((a0_, n))
}

/// A closed loop's plant (A, B, C, D), checked to be n_plant x n_plant,
/// n_plant x (n_floor + n_act), n_sens x n_plant and n_sens x (n_floor + n_act).
struct Plant<'a> {
    n_plant: usize,
    abcd: [Cow<'a, [f64]>; 4],
}

impl<'a> Plant<'a> {
    fn new(
        [a, b, c, d]: [&'a ArrayLike<'_>; 4],
        n_plant: usize,
        n_in: usize,
        n_sens: usize,
    ) -> Result<Self, Error> {
        const IN: &str = "n_floor + n_act";
        let (np, ni, ns) = (Dim::Is(n_plant), Dim::Is(n_in), Dim::Is(n_sens));
        let abcd = [
            view("plant_a", a, &["n_plant", "n_plant"], &[np, np])?,
            view("plant_b", b, &["n_plant", IN], &[np, ni])?,
            view("plant_c", c, &["n_sens", "n_plant"], &[ns, np])?,
            view("plant_d", d, &["n_sens", IN], &[ns, ni])?,
        ];
        Ok(Self { n_plant, abcd })
    }

    fn matrices(&self) -> SsMatrices<'_> {
        let [a, b, c, d] = &self.abcd;
        SsMatrices {
            n_states: self.n_plant,
            a,
            b,
            c,
            d,
        }
    }
}

/// The self-tuning controller's configuration in a class's `config` field: the field itself
/// for `SelfTuningController`, the closed loop's controller for `ClosedLoop`.
trait ControllerConfig {
    fn ctl(&self) -> &SelfTuningConfig;
}

impl ControllerConfig for SelfTuningConfig {
    fn ctl(&self) -> &SelfTuningConfig {
        self
    }
}

impl ControllerConfig for ClosedLoopConfig {
    fn ctl(&self) -> &SelfTuningConfig {
        self.controller()
    }
}

/// The self-tuning controller's state in a class's `state` field, as [`ControllerConfig`].
trait ControllerState {
    fn ctl(&self) -> &SelfTuningState;
    fn ctl_mut(&mut self) -> &mut SelfTuningState;
}

impl ControllerState for SelfTuningState {
    fn ctl(&self) -> &SelfTuningState {
        self
    }

    fn ctl_mut(&mut self) -> &mut SelfTuningState {
        self
    }
}

impl ControllerState for ClosedLoopState {
    fn ctl(&self) -> &SelfTuningState {
        self.controller()
    }

    fn ctl_mut(&mut self) -> &mut SelfTuningState {
        self.controller_mut()
    }
}

/// The `#[pymethods]` block of a class with fields `config`, `state` (see
/// [`ControllerConfig`], [`ControllerState`]) and `w0`: the methods in braces, then those
/// both classes share, written once here. PyO3 takes a single `#[pymethods]` block per class
/// (short of its `multiple-pymethods` feature), hence a macro. The call gives the doc
/// comments that differ between the classes and the label of the weights' length in shape
/// errors.
macro_rules! controller_pymethods {
    (
        $class:ident, weights_len = $n_w:literal;
        $(#[doc = $weights_doc:tt])* weights;
        $(#[doc = $freeze_doc:tt])* freeze;
        $(#[doc = $reset_doc:tt])* reset;
        $(#[doc = $macs_doc:tt])* macs_per_sample;
        $(#[doc = $guard_doc:tt])* guard;
        { $($own:tt)* }
    ) => {
        #[pymethods]
        impl $class {
            $($own)*

            $(#[doc = $weights_doc])*
            #[getter]
            fn weights<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
                PyArray1::from_slice(py, self.state.ctl().weights())
            }

            #[setter]
            fn set_weights(&mut self, w: ArrayLike<'_>) -> PyResult<()> {
                let nw = self.config.ctl().n_weights();
                let w = view("weights", &w, &[$n_w], &[Dim::Is(nw)])?;
                Ok(self.state.ctl_mut().set_weights(&w).map_err(Error::from)?)
            }

            $(#[doc = $freeze_doc])*
            fn freeze(&mut self) {
                self.state.ctl_mut().freeze();
            }

            /// Adapt again from the current W.
            fn resume(&mut self) {
                self.state.ctl_mut().resume();
            }

            /// Whether W is being adapted.
            #[getter]
            fn adapting(&self) -> bool {
                self.state.ctl().is_adapting()
            }

            $(#[doc = $reset_doc])*
            fn reset(&mut self) {
                self.state.reset();
                self.state
                    .ctl_mut()
                    .set_weights(&self.w0)
                    .expect("w0 was validated when built");
            }

            $(#[doc = $macs_doc])*
            fn macs_per_sample(&self) -> usize {
                self.config.macs_per_sample()
            }

            $(#[doc = $guard_doc])*
            #[getter]
            fn guard<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
                let c = self.config.ctl();
                guard::to_dict(py, c.guard(), c.u_max())
            }

            /// Fault bits of the last sample (see FAULT_FLAGS).
            #[getter]
            fn faults(&self) -> u32 {
                self.state.ctl().faults()
            }

            /// Fault bits raised since the last clear_faults().
            #[getter]
            fn faults_latched(&self) -> u32 {
                self.state.ctl().faults_latched()
            }

            /// Clear the latched fault bits.
            fn clear_faults(&mut self) {
                self.state.ctl_mut().clear_faults();
            }

            /// Samples on which each flag was raised since construction or reset, {name: count}.
            #[getter]
            fn fault_counts<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
                guard::counts_dict(py, self.state.ctl().guard().counts())
            }

            /// The weights a rollback would restore (n_w,).
            #[getter]
            fn last_good_weights<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
                PyArray1::from_slice(py, self.state.ctl().guard().last_good_weights())
            }
        }
    };
}

/// Self-tuning feedforward controller (generalized FIR filter + filtered-error LMS, Sec. 5
/// of Beijen et al. 2018) with optional skyhook feedback, running in Rust.
///
/// All arguments are keyword-only. Second-order sections are scipy's (n_sections, 6) with
/// a0 = 1. ``deriv_sos`` holds the three cascades psi, s psi, s^2 psi of the error filter;
/// ``mix_a`` .. ``mix_d`` map their 3 n_sens channels to the n_act filtered errors, with
/// ``mix_a`` block diagonal in 1x1 and 2x2 blocks. ``fb_sos``/``fb_gain`` give
/// u_FB = fb_gain @ sosfilt(fb_sos, a1); either may be None (identity gain, resp. no
/// cascade), both None means no feedback. ``w0`` (n_act * 2 n_ref,) are the initial weights
/// (zero if omitted), W stored row by row. ``guard`` (dict, optional) sets guard-rail
/// parameters (docs/guard-rails.md); the rest keep the defaults of ``guard_defaults()``.
/// Non-finite or out-of-range measurements are handled by the guard, not refused.
#[pyclass(module = "hardmount._core")]
pub struct SelfTuningController {
    config: SelfTuningConfig,
    state: SelfTuningState,
    w0: Vec<f64>,
    /// CRC-32 of the controller file it was loaded from (0: built from arrays).
    crc: u32,
    /// Sample rate recorded in the file, if loaded from one.
    fs: Option<f64>,
}

impl SelfTuningController {
    /// From a parsed controller file: its weights become `w0`.
    pub(crate) fn from_file(f: ControllerFile) -> Self {
        let state = f.new_state();
        Self {
            config: f.config,
            state,
            w0: f.weights,
            crc: f.crc,
            fs: Some(f.fs),
        }
    }
}

controller_pymethods! {
    SelfTuningController, weights_len = "n_act * 2 n_ref";
    /// The weights w (n_act * 2 n_ref,), W row by row; setting checks length and finiteness
    /// and leaves the filter states alone.
    weights;
    /// Stop adapting: W stays bit-identical while every filter keeps running.
    freeze;
    /// Zero every filter state and set the weights back to w0; the adapt flag is kept.
    reset;
    /// Multiply-adds per controller step of the implemented structure.
    macs_per_sample;
    /// The guard-rail parameters (dict; u_max per actuator, inf where none).
    guard;
{
    #[new]
    #[pyo3(signature = (
        *, n_ref, n_sens, n_act, h_sos, beta, n_sos, deriv_sos, mix_a, mix_b, mix_c, mix_d,
        fb_sos = None, fb_gain = None, mu_bar, eps, w0 = None, guard = None
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        n_ref: usize,
        n_sens: usize,
        n_act: usize,
        h_sos: ArrayLike<'_>,
        beta: f64,
        n_sos: ArrayLike<'_>,
        deriv_sos: Vec<ArrayLike<'_>>,
        mix_a: ArrayLike<'_>,
        mix_b: ArrayLike<'_>,
        mix_c: ArrayLike<'_>,
        mix_d: ArrayLike<'_>,
        fb_sos: Option<ArrayLike<'_>>,
        fb_gain: Option<ArrayLike<'_>>,
        mu_bar: f64,
        eps: f64,
        w0: Option<ArrayLike<'_>>,
        guard: Option<Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        use Dim::Is;
        let h = sos_rows("h_sos", &h_sos)?;
        let n = sos_rows("n_sos", &n_sos)?;
        if deriv_sos.len() != 3 {
            return Err(Error::Shape(format!(
                "deriv_sos must be a list of 3 sos arrays (psi, s psi, s^2 psi), got {}",
                deriv_sos.len()
            ))
            .into());
        }
        let names = ["deriv_sos[0]", "deriv_sos[1]", "deriv_sos[2]"];
        let d: Vec<Vec<[f64; 6]>> = deriv_sos
            .iter()
            .zip(names)
            .map(|(s, name)| sos_rows(name, s))
            .collect::<Result<_, _>>()?;
        let nm = rows(&mix_a);
        let m_a = view("mix_a", &mix_a, &["n_mix", "n_mix"], &[Is(nm), Is(nm)])?;
        let m_b = view(
            "mix_b",
            &mix_b,
            &["n_mix", "3 n_sens"],
            &[Is(nm), Is(3 * n_sens)],
        )?;
        let m_c = view("mix_c", &mix_c, &["n_act", "n_mix"], &[Is(n_act), Is(nm)])?;
        let m_d = view(
            "mix_d",
            &mix_d,
            &["n_act", "3 n_sens"],
            &[Is(n_act), Is(3 * n_sens)],
        )?;
        let fb = fb_sos.as_ref().map(|s| sos_rows("fb_sos", s)).transpose()?;
        let g = fb_gain
            .as_ref()
            .map(|g| view("fb_gain", g, &["n_act", "n_sens"], &[Is(n_act), Is(n_sens)]))
            .transpose()?;
        let spec = SelfTuningSpec {
            n_ref,
            n_sens,
            n_act,
            h_sos: &h,
            beta,
            n_sos: &n,
            deriv_sos: [&d[0], &d[1], &d[2]],
            mixing: SsMatrices {
                n_states: nm,
                a: &m_a,
                b: &m_b,
                c: &m_c,
                d: &m_d,
            },
            fb_sos: fb.as_deref(),
            fb_gain: g.as_deref(),
            mu_bar,
            eps,
        };
        let g = guard::from_dict(guard.as_ref(), n_act)?;
        let config = SelfTuningConfig::new(&spec)
            .and_then(|c| c.with_guard(g))
            .map_err(Error::from)?;
        let mut state = config.new_state();
        let nw = config.n_weights();
        let w0 = match &w0 {
            Some(w) => view("w0", w, &["n_act * 2 n_ref"], &[Is(nw)])?.into_owned(),
            None => vec![0.0; nw],
        };
        state.set_weights(&w0).map_err(|e| {
            Error::from(match e {
                hardmount_core::ConfigError::NonFinite { index, .. } => {
                    hardmount_core::ConfigError::NonFinite { what: "w0", index }
                }
                e => e,
            })
        })?;
        Ok(Self {
            config,
            state,
            w0,
            crc: 0,
            fs: None,
        })
    }

    /// One sample: a0 (n_ref,), a1 (n_sens,) measured; returns (u (n_act,), J = e^T e).
    /// W is updated after u_FF is formed (eqs. 27, 34); a frozen controller keeps W. A
    /// non-finite or out-of-range sample is a fault: u follows the guard's bad-data policy.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        a0: ArrayLike<'py>,
        a1: ArrayLike<'py>,
    ) -> PyResult<(Bound<'py, PyArray1<f64>>, f64)> {
        let c = &self.config;
        let a0 = view("a0", &a0, &["n_ref"], &[Dim::Is(c.n_ref())])?;
        let a1 = view("a1", &a1, &["n_sens"], &[Dim::Is(c.n_sens())])?;
        let mut u = vec![0.0; c.n_act()];
        let j = c.step(&mut self.state, &a0, &a1, &mut u);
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
        a0: ArrayLike<'py>,
        a1: ArrayLike<'py>,
        decimate: usize,
    ) -> PyResult<Bound<'py, PyDict>> {
        let c = &self.config;
        let a0_ = view(
            "a0",
            &a0,
            &["n_ref", "n_samples"],
            &[Dim::Is(c.n_ref()), Dim::Any],
        )?;
        let n = a0.shape()[1];
        let a1_ = view(
            "a1",
            &a1,
            &["n_sens", "n_samples"],
            &[Dim::Is(c.n_sens()), Dim::Is(n)],
        )?;
        let (nw, na) = (c.n_weights(), c.n_act());
        let snaps = n_snapshots(n, decimate);
        let state = &mut self.state;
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

    /// Number of floor sensors.
    #[getter]
    fn n_ref(&self) -> usize {
        self.config.n_ref()
    }

    /// Number of platform sensors.
    #[getter]
    fn n_sens(&self) -> usize {
        self.config.n_sens()
    }

    /// Number of actuators.
    #[getter]
    fn n_act(&self) -> usize {
        self.config.n_act()
    }

    /// Number of weights, n_act * 2 n_ref.
    #[getter]
    fn n_weights(&self) -> usize {
        self.config.n_weights()
    }

    /// Samples stepped since construction or reset.
    #[getter]
    fn samples(&self) -> u64 {
        self.state.guard().samples()
    }

    /// CRC-32 of the controller file this was loaded from (0 when built from arrays).
    #[getter]
    fn file_crc(&self) -> u32 {
        self.crc
    }

    /// Sample rate recorded in the controller file, None when built from arrays.
    #[getter]
    fn fs(&self) -> Option<f64> {
        self.fs
    }
}
}

/// Closed-loop simulation of a controller with a plant [a0 (n_floor); u (n_act)] -> a1
/// (n_sens), A block diagonal in 1x1 and 2x2 blocks. Copies the controller's configuration,
/// current weights and adapt flag; the filter states start at zero. n_floor must equal the
/// controller's n_ref.
#[pyclass(module = "hardmount._core")]
pub struct ClosedLoop {
    config: ClosedLoopConfig,
    state: ClosedLoopState,
    w0: Vec<f64>,
}

controller_pymethods! {
    ClosedLoop, weights_len = "n_w";
    /// The controller's weights w (n_w,); setting checks length and finiteness.
    weights;
    /// Stop adapting (W kept bit-identical; plant and filters keep running).
    freeze;
    /// Zero the plant and all filter states and set the weights back to those copied from
    /// the controller at construction; the adapt flag is kept.
    reset;
    /// Multiply-adds per closed-loop sample (controller, plant and loop solve).
    macs_per_sample;
    /// The guard-rail parameters of the controller (dict).
    guard;
{
    #[new]
    #[pyo3(signature = (*, controller, plant_a, plant_b, plant_c, plant_d, n_floor))]
    fn new(
        controller: PyRef<'_, SelfTuningController>,
        plant_a: ArrayLike<'_>,
        plant_b: ArrayLike<'_>,
        plant_c: ArrayLike<'_>,
        plant_d: ArrayLike<'_>,
        n_floor: usize,
    ) -> PyResult<Self> {
        let c = &controller.config;
        let plant = Plant::new(
            [&plant_a, &plant_b, &plant_c, &plant_d],
            rows(&plant_a),
            n_floor + c.n_act(),
            c.n_sens(),
        )?;
        let config =
            ClosedLoopConfig::new(c.clone(), n_floor, plant.matrices()).map_err(Error::from)?;
        let mut state = config.new_state();
        let w0 = controller.state.weights().to_vec();
        let ctrl = state.controller_mut();
        ctrl.set_weights(&w0)
            .expect("the controller's weights are valid");
        if !controller.state.is_adapting() {
            ctrl.freeze();
        }
        Ok(Self { config, state, w0 })
    }

    /// Simulate a0 (n_floor, N) with optional sensor noises n0 (n_ref, N) on the measured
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
    /// fault_mask=(N,) uint32 when record=True. w_hist row s is w after the update of sample
    /// k = (s + 1) * decimate - 1 of this call (none when decimate = 0). Chunked calls
    /// continue from the state.
    #[pyo3(signature = (a0, *, n0 = None, n1 = None, a0_override = None, a1_override = None,
                        decimate = 64, record = false))]
    #[allow(clippy::too_many_arguments)]
    fn run<'py>(
        &mut self,
        py: Python<'py>,
        a0: ArrayLike<'py>,
        n0: Option<ArrayLike<'py>>,
        n1: Option<ArrayLike<'py>>,
        a0_override: Option<ArrayLike<'py>>,
        a1_override: Option<ArrayLike<'py>>,
        decimate: usize,
        record: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let c = &self.config;
        let ctrl = c.controller();
        let (a0_, n) = floor_motion(c, &a0)?;
        let (nr, ns, na) = (ctrl.n_ref(), ctrl.n_sens(), ctrl.n_act());
        let n0_ = optional_signal("n0", &n0, "n_ref", nr, n)?;
        let n1_ = optional_signal("n1", &n1, "n_sens", ns, n)?;
        let o0_ = optional_signal("a0_override", &a0_override, "n_ref", nr, n)?;
        let o1_ = optional_signal("a1_override", &a1_override, "n_sens", ns, n)?;
        let nw = ctrl.n_weights();
        let snaps = n_snapshots(n, decimate);
        let counts_before = *self.state.controller().guard().counts();
        let state = &mut self.state;
        let rec_n = if record { n } else { 0 };
        let (j, w, peak, u, a1m, masks, stats) = py
            .detach(|| {
                let (mut j, mut w) = (vec![0.0; n], vec![0.0; snaps * nw]);
                let mut peak = vec![0.0; na];
                let (mut u, mut a1m, mut masks) = (
                    vec![0.0; na * rec_n],
                    vec![0.0; ns * rec_n],
                    vec![0u32; rec_n],
                );
                let inj = Injection {
                    n0: n0_.as_deref(),
                    n1: n1_.as_deref(),
                    a0_override: o0_.as_deref(),
                    a1_override: o1_.as_deref(),
                };
                let mut rec = Record {
                    u: record.then_some(&mut u[..]),
                    a1m: record.then_some(&mut a1m[..]),
                    faults: record.then_some(&mut masks[..]),
                    u_max_abs: Some(&mut peak),
                };
                let stats = c.run_with(state, &a0_, &inj, &mut j, &mut w, decimate, &mut rec)?;
                Ok::<_, hardmount_core::ConfigError>((j, w, peak, u, a1m, masks, stats))
            })
            .map_err(Error::from)?;
        let cs = self.state.controller();
        let delta: Vec<u64> = cs
            .guard()
            .counts()
            .iter()
            .zip(&counts_before)
            .map(|(a, b)| a - b)
            .collect();
        let out = PyDict::new(py);
        out.set_item("J", PyArray1::from_vec(py, j))?;
        out.set_item("w_hist", PyArray1::from_vec(py, w).reshape([snaps, nw])?)?;
        out.set_item("w_final", PyArray1::from_slice(py, cs.weights()))?;
        out.set_item("u_max_abs", PyArray1::from_vec(py, peak))?;
        out.set_item("nonfinite_u", stats.nonfinite_u)?;
        out.set_item("fault_counts", guard::counts_dict(py, &delta)?)?;
        out.set_item("faults", cs.faults())?;
        out.set_item("faults_latched", cs.faults_latched())?;
        if record {
            out.set_item("u", PyArray1::from_vec(py, u).reshape([na, n])?)?;
            out.set_item("a1m", PyArray1::from_vec(py, a1m).reshape([ns, n])?)?;
            out.set_item("fault_mask", PyArray1::from_vec(py, masks))?;
        }
        Ok(out)
    }

    /// Swap the plant for another with as many states (a step change of the plant's
    /// parameters); the controller, its guard and every state carry on (the plant state is
    /// read in the new plant's coordinates). Shapes as in the constructor.
    #[pyo3(signature = (*, plant_a, plant_b, plant_c, plant_d))]
    fn set_plant(
        &mut self,
        plant_a: ArrayLike<'_>,
        plant_b: ArrayLike<'_>,
        plant_c: ArrayLike<'_>,
        plant_d: ArrayLike<'_>,
    ) -> PyResult<()> {
        let c = self.config.controller();
        let plant = Plant::new(
            [&plant_a, &plant_b, &plant_c, &plant_d],
            self.config.plant().n_states(),
            self.config.n_floor() + c.n_act(),
            c.n_sens(),
        )?;
        self.config = self.config.with_plant(plant.matrices()).map_err(Error::from)?;
        Ok(())
    }
}
}

/// Deterministic xorshift64* noise in [-1, 1).
fn noise(seed: u64, n: usize) -> Vec<f64> {
    let mut s = seed ^ 0x9e37_79b9_7f4a_7c15;
    if s == 0 {
        s = 1;
    }
    (0..n)
        .map(|_| {
            s ^= s >> 12;
            s ^= s << 25;
            s ^= s >> 27;
            (s.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        })
        .collect()
}

/// Nanoseconds of each of n_samples controller steps, timed one by one in Rust.
///
/// Runs on a copy of the controller's state (the controller is unchanged), driven by
/// deterministic uniform noise in [-1, 1) from ``seed``, generated before timing. Each step
/// is bracketed by two ``Instant::now()`` calls; the median cost of an empty pair (measured
/// just before) is subtracted, so single entries may be slightly negative.
#[pyfunction]
#[pyo3(signature = (controller, n_samples, *, seed = 0))]
fn bench_controller_step<'py>(
    py: Python<'py>,
    controller: PyRef<'py, SelfTuningController>,
    n_samples: usize,
    seed: u64,
) -> Bound<'py, PyArray1<f64>> {
    let c = &controller.config;
    let mut state = controller.state.clone();
    let (nr, ns) = (c.n_ref(), c.n_sens());
    let times = py.detach(|| {
        let inputs = noise(seed, (nr + ns) * n_samples);
        let mut u = vec![0.0; c.n_act()];
        let mut empty: Vec<f64> = (0..1001)
            .map(|_| {
                let t = Instant::now();
                black_box(&t);
                t.elapsed().as_nanos() as f64
            })
            .collect();
        empty.sort_by(f64::total_cmp);
        let overhead = empty[empty.len() / 2];
        let mut times = Vec::with_capacity(n_samples);
        if nr + ns > 0 {
            for x in inputs.chunks_exact(nr + ns) {
                let (a0, a1) = x.split_at(nr);
                let t = Instant::now();
                black_box(c.step(&mut state, black_box(a0), black_box(a1), &mut u));
                times.push(t.elapsed().as_nanos() as f64 - overhead);
            }
        }
        times
    });
    PyArray1::from_vec(py, times)
}

/// Best wall-clock seconds of ``closed_loop.run(a0)`` (decimate = 64) over ``repeats``
/// runs, each on a fresh copy of the current state, so the object is unchanged.
#[pyfunction]
#[pyo3(signature = (closed_loop, a0, *, repeats = 3))]
fn bench_closed_loop(
    py: Python<'_>,
    closed_loop: PyRef<'_, ClosedLoop>,
    a0: ArrayLike<'_>,
    repeats: usize,
) -> PyResult<f64> {
    let c = &closed_loop.config;
    let (a0_, n) = floor_motion(c, &a0)?;
    let decimate = 64;
    let nw = c.controller().n_weights();
    let base = &closed_loop.state;
    let best = py
        .detach(|| {
            let (mut j, mut w) = (vec![0.0; n], vec![0.0; n_snapshots(n, decimate) * nw]);
            let mut best = f64::INFINITY;
            for _ in 0..repeats.max(1) {
                let mut state = base.clone();
                let t = Instant::now();
                c.run(&mut state, &a0_, None, None, &mut j, &mut w, decimate)?;
                best = best.min(t.elapsed().as_secs_f64());
                black_box(&j);
            }
            Ok::<_, hardmount_core::ConfigError>(best)
        })
        .map_err(Error::from)?;
    Ok(best)
}

/// Add the classes and functions of this file to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<SelfTuningController>()?;
    m.add_class::<ClosedLoop>()?;
    m.add_function(wrap_pyfunction!(bench_controller_step, m)?)?;
    m.add_function(wrap_pyfunction!(bench_closed_loop, m)?)?;
    Ok(())
}
