//! `Lanes` (K closed loops per call, the core's `LanesConfig`) and `Excitation` (the
//! core's seeded white or shaped noise): arguments converted and checked for shape here,
//! everything else is the core's, the limits on lanes, samples and streams included
//! (`hardmount_core::container::Limits`); outputs are allocated fallibly at the sizes the
//! core has checked.

use hardmount_core::{
    container::{Limit, Limits},
    excitation,
    selftuning::{
        lanes::{LanesConfig, LanesForm, LanesState, LANES},
        n_snapshots,
    },
    Cascade, SsMatrices,
};
use numpy::{PyArray1, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::{prelude::*, types::PyDict};

use crate::{
    count, float_array,
    guard::counts_dict,
    selftuning::{lag_pairs, plant_arrays, Plants, SelfTuningController},
    view, zeros, Dim, Error,
};

/// A cascade from an optional `(n_sections, 6)` argument.
fn shape_cascade(name: &str, sos: Option<&Bound<'_, PyAny>>) -> PyResult<Option<Cascade>> {
    let Some(sos) = sos.filter(|s| !s.is_none()) else {
        return Ok(None);
    };
    let a = float_array(name, sos)?;
    let flat = view(name, &a, &["n_sections", "6"], &[Dim::Any, Dim::Is(6)])?;
    let rows: Vec<[f64; 6]> = flat
        .chunks_exact(6)
        .map(|r| [r[0], r[1], r[2], r[3], r[4], r[5]])
        .collect();
    Ok(Some(Cascade::from_sos(&rows).map_err(Error::from)?))
}

/// Seeded Gaussian noise of standard deviation ``sigma`` on ``n_channels`` channels, from
/// stream ``stream`` of ``seed`` (hardmount-core excitation.rs: xoshiro256++, ziggurat),
/// optionally shaped by ``shape_sos`` (n_sections, 6) on every channel. ``next(m)``
/// returns the next m samples, (n_channels, m); chunks of any length concatenate to the
/// same signal.
#[pyclass(module = "hardmount._core")]
pub struct Excitation {
    inner: excitation::Excitation,
}

#[pymethods]
impl Excitation {
    #[new]
    // seed and stream default to 0 (None here: a default must be of the argument's type,
    // and they are taken as objects so that a negative one is a ValueError naming it).
    #[pyo3(signature = (*, n_channels, sigma = 1.0, seed = None, stream = None, shape_sos = None))]
    fn new(
        n_channels: &Bound<'_, PyAny>,
        sigma: f64,
        seed: Option<&Bound<'_, PyAny>>,
        stream: Option<&Bound<'_, PyAny>>,
        shape_sos: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        // Too many channels for a usize is too many for the core's limit.
        let nc = usize::try_from(count("n_channels", n_channels)?).unwrap_or(usize::MAX);
        let seed = seed.map_or(Ok(0), |v| count("seed", v))?;
        let stream = stream.map_or(Ok(0), |v| count("stream", v))?;
        let shape = shape_cascade("shape_sos", shape_sos)?;
        let inner =
            excitation::Excitation::new(nc, sigma, seed, stream, shape).map_err(Error::from)?;
        Ok(Self { inner })
    }

    /// The next ``n_samples`` samples, (n_channels, n_samples).
    fn next<'py>(
        &mut self,
        py: Python<'py>,
        n_samples: &Bound<'_, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let n = self.inner.n_channels();
        let len = self
            .inner
            .block_len(count("n_samples", n_samples)?)
            .map_err(Error::from)?;
        let n_samples = len / n;
        let mut out = zeros(len, "the excitation block")?;
        let inner = &mut self.inner;
        py.detach(|| inner.fill(&mut out, n_samples))
            .map_err(Error::from)?;
        Ok(PyArray1::from_vec(py, out)
            .reshape([n, n_samples])?
            .into_any())
    }

    #[getter]
    fn n_channels(&self) -> usize {
        self.inner.n_channels()
    }
}

/// K closed loops sharing ``controller`` (its design, guard rails, weights and adapt flag)
/// around K plants of the same sizes: ``plant_a`` (K, n_plant, n_plant), ``plant_b`` (K,
/// n_plant, n_ref + n_act), ``plant_c`` (K, n_sens, n_plant), ``plant_d`` (K, n_sens, n_ref
/// + n_act), each block-diagonal stable (a real modal form). Lane i is driven by the
/// signals of ``seeds[i]`` (streams 0, 1, 2: a0 with ``sigma_a0``, optionally shaped by
/// ``shape_sos``, n0 with ``sigma_n0``, n1 with ``sigma_n1``), generated in the core.
/// ``plant_lags`` (n_taps, 2) of [input, lag]: delay lines on every plant's inputs, as
/// ``ClosedLoop``'s (one structure for all lanes, each lane its own history); ``plant_b``
/// and ``plant_d`` then have n_ref + n_taps + n_act columns, [a0; taps; u].
/// Per lane the result is that of ``ClosedLoop`` with that plant and those signals. Any
/// controller runs; ``form`` ("vector" or "per_lane", default the fastest that runs it)
/// picks the kernel's form (the core's ``LanesForm``; ``form`` says which runs).
#[pyclass(module = "hardmount._core")]
pub struct Lanes {
    config: LanesConfig<LANES>,
    state: LanesState<LANES>,
}

#[pymethods]
impl Lanes {
    #[new]
    #[pyo3(signature = (*, controller, plant_a, plant_b, plant_c, plant_d, seeds,
                        sigma_a0 = 1.0, sigma_n0 = 0.0, sigma_n1 = 0.0, shape_sos = None,
                        plant_lags = None, form = None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        controller: PyRef<'_, SelfTuningController>,
        plant_a: &Bound<'_, PyAny>,
        plant_b: &Bound<'_, PyAny>,
        plant_c: &Bound<'_, PyAny>,
        plant_d: &Bound<'_, PyAny>,
        seeds: &Bound<'_, PyAny>,
        sigma_a0: f64,
        sigma_n0: f64,
        sigma_n1: f64,
        shape_sos: Option<&Bound<'_, PyAny>>,
        plant_lags: Option<&Bound<'_, PyAny>>,
        form: Option<&str>,
    ) -> PyResult<Self> {
        let ctl = controller.core();
        let c = ctl.config();
        let (nr, ns, na) = (c.n_ref(), c.n_sens(), c.n_act());
        let lags = lag_pairs(plant_lags)?;
        let nt = lags.len() / 2;
        let m = plant_arrays([plant_a, plant_b, plant_c, plant_d])?;
        // Before the plants and their lane states are built.
        let k = m[0].shape().first().copied().unwrap_or(0);
        Limits::DEFAULT
            .check_arg(Limit::Lanes, "K (plant_a.shape[0])", k as u64)
            .map_err(Error::from)?;
        let seeds = seeds
            .try_iter()?
            .enumerate()
            .map(|(i, s)| count(&format!("seeds[{i}]"), &s?))
            .collect::<PyResult<Vec<u64>>>()?;
        let p = Plants::new(&m, true, None, nr + nt + na, ns)?;
        let plants: Vec<SsMatrices<'_>> = (0..k).map(|i| p.matrices(i)).collect();
        let form = match form {
            Some(name) => LanesForm::from_name(name).map_err(Error::from)?,
            None => LanesForm::best(ctl),
        };
        let config = LanesConfig::with_form(ctl, &plants, &lags, form).map_err(Error::from)?;
        let sigmas = [sigma_a0, sigma_n0, sigma_n1];
        let shape = shape_cascade("shape_sos", shape_sos)?;
        let state = config
            .new_state(&seeds, sigmas, shape.as_ref())
            .map_err(Error::from)?;
        Ok(Self { config, state })
    }

    /// Run every lane ``n_samples`` samples on. Returns dict(J=(K, N), w_hist=(K, N //
    /// decimate, n_w)); ``w_hist[i, s]`` is lane i's w after sample (s + 1) decimate - 1 of
    /// this call. Chunked calls continue from the state.
    // decimate defaults to 64 (None here, as Excitation's seed).
    #[pyo3(signature = (n_samples, *, decimate = None))]
    fn run<'py>(
        &mut self,
        py: Python<'py>,
        n_samples: &Bound<'_, PyAny>,
        decimate: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let n = count("n_samples", n_samples)?;
        let d = decimate.map_or(Ok(64), |v| count("decimate", v))?;
        let (j_len, w_len) = self.config.output_lens(n, d).map_err(Error::from)?;
        // Within the core's limits, so these fit a usize.
        let (n_samples, decimate) = (n as usize, d as usize);
        let (k, nw) = (self.config.n_lanes(), self.config.n_weights());
        let snaps = n_snapshots(n_samples, decimate);
        let (mut j, mut w) = (zeros(j_len, "J")?, zeros(w_len, "w_hist")?);
        let (config, state) = (&self.config, &mut self.state);
        py.detach(|| config.run(state, &mut j, &mut w, n_samples, decimate))
            .map_err(Error::from)?;
        let out = PyDict::new(py);
        out.set_item("J", PyArray1::from_vec(py, j).reshape([k, n_samples])?)?;
        out.set_item("w_hist", PyArray1::from_vec(py, w).reshape([k, snaps, nw])?)?;
        Ok(out)
    }

    /// The weights of every lane now, (K, n_w).
    #[getter]
    fn weights<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let (k, nw) = (self.config.n_lanes(), self.config.n_weights());
        let w: Vec<f64> = (0..k)
            .flat_map(|i| self.config.weights(&self.state, i))
            .collect();
        Ok(PyArray1::from_vec(py, w).reshape([k, nw])?.into_any())
    }

    /// Fault bits raised on each lane since it started (K,).
    #[getter]
    fn faults_latched(&self) -> Vec<u32> {
        (0..self.config.n_lanes())
            .map(|i| self.config.guard_state(&self.state, i).latched())
            .collect()
    }

    /// Samples on which each fault flag was raised, per lane since it started: a list of K
    /// `{flag: samples}` dicts, as `ClosedLoop.run`'s `fault_counts`.
    #[getter]
    fn fault_counts<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        (0..self.config.n_lanes())
            .map(|i| counts_dict(py, self.config.guard_state(&self.state, i).counts()))
            .collect()
    }

    /// The kernel's form that runs the lanes: "vector" or "per_lane".
    #[getter]
    fn form(&self) -> &'static str {
        self.config.form().name()
    }

    /// Number of lanes K.
    #[getter]
    fn n_lanes(&self) -> usize {
        self.config.n_lanes()
    }

    /// Lanes per group of the kernel (the SIMD width it is written for).
    #[classattr]
    fn group_lanes() -> usize {
        LANES
    }

    fn __repr__(&self) -> String {
        format!(
            "Lanes(K={}, n_weights={}, group={}, form={:?})",
            self.config.n_lanes(),
            self.config.n_weights(),
            LANES,
            self.config.form().name()
        )
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Excitation>()?;
    m.add_class::<Lanes>()?;
    Ok(())
}
