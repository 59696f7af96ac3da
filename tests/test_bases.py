"""The feedforward bases of the Rust core (tapped delay, Laguerre, Kautz) against their
plain NumPy versions in reference.py, built from the same keyword arguments: u, J and the
weights agree to 1e-9 relative to their scale, tuned by FeLMS (the paper's error filter)
and by FxLMS; bad parameters are refused alike."""
import numpy as np
import pytest

from hardmount import _core
from hardmount.selftuning.design import design_self_tuning
from hardmount.selftuning.reference import ReferenceController

TOL = 1e-9
N = 3000


def _relative(x, ref):
    x, ref = np.asarray(x, dtype=float), np.asarray(ref, dtype=float)
    assert x.shape == ref.shape
    return float(np.max(np.abs(x - ref)) / np.max(np.abs(ref)))


def _kautz_poles(radius_angle):
    return np.array([[r * np.cos(a), r * np.sin(a)] for r, a in radius_angle])


BASES = {
    "tapped_delay": ({"fir_taps": 12}, 12),
    "laguerre": ({"laguerre_pole": 0.97, "laguerre_order": 5}, 5),
    "kautz": ({"kautz_poles": _kautz_poles([(0.98, 0.05), (0.9, 0.4), (0.6, 0.0)])}, 6),
}


@pytest.fixture(scope="module")
def felms_arguments(flexible12):
    """The paper's error filter and step for the 12-state model, without its basis."""
    kw = design_self_tuning(flexible12, n=5, method="bilinear").kernel_arguments()
    del kw["h_sos"], kw["beta"]
    return kw


def _signals(n_ref, n_sens, seed):
    """A floor signal and a platform signal correlated with it (something to tune to)."""
    rng = np.random.default_rng(seed)
    a0 = rng.standard_normal((n_ref, N))
    mix = rng.standard_normal((n_sens, n_ref))
    a1 = mix @ np.roll(a0, 2, axis=1) + 0.1 * rng.standard_normal((n_sens, N))
    return a0, a1


def _agree(rust, ref, a0, a1):
    out = rust.run(a0, a1, decimate=50)
    expected = ref.run(a0, a1, decimate=50)
    for key in ("u", "J", "w_hist"):
        assert _relative(out[key], expected[key]) < TOL, key
    assert _relative(rust.weights, ref.weights) < TOL
    return out


@pytest.mark.parametrize("basis", BASES)
def test_felms_with_each_basis(felms_arguments, basis):
    entries, per_channel = BASES[basis]
    kw = {**felms_arguments, "basis": basis, **entries}
    rust, ref = _core.SelfTuningController(**kw), ReferenceController(**kw)
    n_ref, n_act = kw["n_ref"], kw["n_act"]
    assert rust.n_weights == ref.weights.size == n_act * n_ref * per_channel
    out = _agree(rust, ref, *_signals(n_ref, kw["n_sens"], 1))
    assert np.max(np.abs(out["w_hist"][-1])) > 1e-3  # the weights did adapt
    assert rust.faults_latched == ref.faults_latched == 0
    # After a reset both start again from w0 = 0 and still agree.
    for c in (rust, ref):
        c.reset()
    _agree(rust, ref, *_signals(n_ref, kw["n_sens"], 2))


def _stable_sections(rng, shape):
    """Sections of poles with radius 0.3..0.8 and random zeros, of shape (..., n_sections, 6)."""
    out = np.zeros((*shape, 6))
    r, a = 0.3 + 0.5 * rng.random(shape), np.pi * rng.random(shape)
    out[..., 0] = 1.0 + 0.3 * rng.standard_normal(shape)
    out[..., 1] = 0.5 * rng.standard_normal(shape)
    out[..., 2] = 0.2 * rng.standard_normal(shape)
    out[..., 3], out[..., 4], out[..., 5] = 1.0, -2.0 * r * np.cos(a), r * r
    return out


@pytest.mark.parametrize("basis", BASES)
def test_fxlms_with_each_basis(basis):
    """FxLMS through a secondary path of two sections per element: the regressor of each
    basis is filtered by every element."""
    n_ref, n_sens, n_act = 2, 3, 2
    rng = np.random.default_rng(3)
    sec_sos = _stable_sections(rng, (n_sens, n_act, 2))
    entries, per_channel = BASES[basis]
    kw = dict(n_ref=n_ref, n_sens=n_sens, n_act=n_act, basis=basis, **entries, mu_bar=0.05, eps=1e-3)
    rust = _core.SelfTuningController(**kw, update="fxlms", sec_sos=sec_sos)
    ref = ReferenceController(**kw, update="fxlms", sec_sos=sec_sos)
    assert rust.n_weights == ref.weights.size == n_act * n_ref * per_channel
    out = _agree(rust, ref, *_signals(n_ref, n_sens, 4))
    assert np.max(np.abs(out["w_hist"][-1])) > 1e-3


@pytest.mark.parametrize("entries, match", [
    ({"basis": "tapped_delay", "fir_taps": 0}, "fir_taps"),
    ({"basis": "laguerre", "laguerre_pole": 1.0, "laguerre_order": 3}, "laguerre_pole"),
    ({"basis": "laguerre", "laguerre_pole": -1.5, "laguerre_order": 3}, "laguerre_pole"),
    ({"basis": "laguerre", "laguerre_pole": np.nan, "laguerre_order": 3}, "laguerre_pole"),
    ({"basis": "laguerre", "laguerre_pole": 0.5, "laguerre_order": 0}, "laguerre_order"),
    ({"basis": "kautz", "kautz_poles": [[0.6, 0.8]]}, "radius"),
    ({"basis": "kautz", "kautz_poles": [[0.1, 0.2], [np.inf, 0.0]]}, r"kautz_poles\[2\]"),
    ({"basis": "kautz", "kautz_poles": np.zeros((0, 2))}, "kautz_poles"),
    ({"basis": "kautz", "kautz_poles": [0.5, 0.5]}, "kautz_poles"),
    ({"basis": "tapped_delay", "fir_taps": 4, "beta": 0.5}, "beta is not an argument"),
])
def test_bad_parameters_are_refused_alike(felms_arguments, entries, match):
    for build in (_core.SelfTuningController, ReferenceController):
        with pytest.raises(ValueError, match=match):
            build(**felms_arguments, **entries)


def test_a_controller_file_keeps_its_basis(felms_arguments):
    kw = {**felms_arguments, "basis": "kautz", **BASES["kautz"][0]}
    rust = _core.SelfTuningController(**kw)
    a0, a1 = _signals(kw["n_ref"], kw["n_sens"], 5)
    rust.run(a0[:, :500], a1[:, :500])
    back = _core.controller_from_bytes(rust.to_bytes(weights=rust.weights))
    assert np.array_equal(back.weights, rust.weights) and back.n_weights == rust.n_weights
    a0, a1 = a0[:, 500:1000], a1[:, 500:1000]
    fresh = _core.SelfTuningController(**kw, w0=rust.weights)
    out, again = fresh.run(a0, a1), back.run(a0, a1)
    assert np.array_equal(out["u"], again["u"])  # the same basis, bit for bit
