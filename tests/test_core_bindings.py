"""The Rust kernels in hardmount._core (and their Python wrappers) against scipy.signal."""
import re

import numpy as np
import pytest
import scipy.signal

import hardmount as hm
from hardmount import _core

N_SAMPLES = 500


def assert_close(x, ref, rtol=1e-12):
    """Elementwise, relative to the largest |ref| (entries near zero need no tighter bound)."""
    np.testing.assert_allclose(x, ref, rtol=rtol, atol=rtol * np.max(np.abs(ref)))


def relayout(x, layout):
    """The same values in another memory layout."""
    x = np.asarray(x, dtype=float)
    if layout == "fortran":
        return np.asfortranarray(x)
    if layout == "strided":  # every other element of a larger buffer
        big = np.full(tuple(2 * s for s in x.shape), np.nan)
        view = big[tuple(slice(None, None, 2) for _ in x.shape)]
        view[...] = x
        return view
    if layout == "reversed":  # negative strides
        return np.flip(np.flip(x).copy())
    raise ValueError(layout)


@pytest.fixture
def ss_4state_2in_3out():
    rng = np.random.default_rng(42)
    A = rng.standard_normal((4, 4))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))
    return dict(a=A, b=rng.standard_normal((4, 2)), c=rng.standard_normal((3, 4)), d=rng.standard_normal((3, 2)))


@pytest.fixture
def u_2x500():
    return np.random.default_rng(7).standard_normal((2, N_SAMPLES))


@pytest.fixture
def x0_4():
    return np.array([0.5, -1.0, 0.25, 2.0])


def dlsim_reference(sys, u, x0, dt=1.0):
    """scipy's y (q, N) and the state after the last sample, x[N] = A x[N-1] + B u[N-1]."""
    _, y, x = scipy.signal.dlsim((sys["a"], sys["b"], sys["c"], sys["d"], dt), u.T, x0=x0)
    y = y.reshape(u.shape[1], -1)  # dlsim drops the output axis for one output
    return y.T, sys["a"] @ x[-1] + sys["b"] @ u[:, -1]


# -- ss_filter -----------------------------------------------------------------------------


def test_ss_filter_matches_dlsim(ss_4state_2in_3out, u_2x500, x0_4):
    assert np.max(np.abs(np.linalg.eigvals(ss_4state_2in_3out["a"]))) == pytest.approx(0.9)
    y, x_final = _core.ss_filter(**ss_4state_2in_3out, u=u_2x500, x0=x0_4)
    y_ref, x_ref = dlsim_reference(ss_4state_2in_3out, u_2x500, x0_4)
    assert y.shape == (3, N_SAMPLES) and x_final.shape == (4,)
    assert_close(y, y_ref)
    assert_close(x_final, x_ref)


def test_ss_filter_zero_x0_is_the_default(ss_4state_2in_3out, u_2x500):
    y, x = _core.ss_filter(**ss_4state_2in_3out, u=u_2x500)
    y0, x0 = _core.ss_filter(**ss_4state_2in_3out, u=u_2x500, x0=np.zeros(4))
    assert np.array_equal(y, y0) and np.array_equal(x, x0)


@pytest.mark.parametrize("split", [0, 1, 137, N_SAMPLES])
def test_ss_filter_split_run_continues_exactly(ss_4state_2in_3out, u_2x500, x0_4, split):
    y, x_final = _core.ss_filter(**ss_4state_2in_3out, u=u_2x500, x0=x0_4)
    y1, x_mid = _core.ss_filter(**ss_4state_2in_3out, u=u_2x500[:, :split], x0=x0_4)
    y2, x_end = _core.ss_filter(**ss_4state_2in_3out, u=u_2x500[:, split:], x0=x_mid)
    assert np.array_equal(np.hstack([y1, y2]), y)
    assert np.array_equal(x_end, x_final)


def test_ss_filter_without_states_is_pure_gain(u_2x500):
    d = np.array([[1.0, -2.0], [0.5, 3.0], [0.0, 1.0]])
    y, x_final = _core.ss_filter(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((3, 0)), d, u_2x500)
    assert_close(y, d @ u_2x500, rtol=1e-15)
    assert x_final.shape == (0,)


@pytest.mark.parametrize("layout", ["fortran", "strided", "reversed"])
@pytest.mark.parametrize("arg", ["a", "b", "c", "d", "u", "x0"])
def test_ss_filter_ignores_memory_layout(ss_4state_2in_3out, u_2x500, x0_4, arg, layout):
    kwargs = {**ss_4state_2in_3out, "u": u_2x500, "x0": x0_4}
    expected = _core.ss_filter(**kwargs)
    kwargs[arg] = relayout(kwargs[arg], layout)
    y, x_final = _core.ss_filter(**kwargs)
    assert np.array_equal(y, expected[0]) and np.array_equal(x_final, expected[1])


@pytest.mark.parametrize(
    "arg, shape, message",
    [
        ("a", (4, 3), "a must have shape (n_states, n_states) = (4, 4), got (4, 3)"),
        ("b", (4, 3), "b must have shape (n_states, n_inputs) = (4, 2), got (4, 3)"),
        ("b", (5, 2), "b must have shape (n_states, n_inputs) = (4, 2), got (5, 2)"),
        ("c", (3, 5), "c must have shape (n_outputs, n_states) = (3, 4), got (3, 5)"),
        ("d", (3,), "d must have shape (n_outputs, n_inputs), got (3,)"),
        ("u", (3, N_SAMPLES), f"u must have shape (n_inputs, n_samples) = (2, n_samples), got (3, {N_SAMPLES})"),
        ("u", (N_SAMPLES,), f"u must have shape (n_inputs, n_samples) = (2, n_samples), got ({N_SAMPLES},)"),
        ("x0", (3,), "x0 must have shape (n_states,) = (4,), got (3,)"),
    ],
)
def test_ss_filter_shape_errors_spell_out_expected_shape(ss_4state_2in_3out, u_2x500, x0_4, arg, shape, message):
    kwargs = {**ss_4state_2in_3out, "u": u_2x500, "x0": x0_4}
    kwargs[arg] = np.ones(shape)
    with pytest.raises(ValueError, match=re.escape(message)):
        _core.ss_filter(**kwargs)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("arg", ["a", "b", "c", "d"])
def test_ss_filter_rejects_non_finite_coefficients(ss_4state_2in_3out, u_2x500, arg, value):
    bad = ss_4state_2in_3out[arg].copy()
    bad[1, 0] = value  # flat row-major index = number of columns
    with pytest.raises(ValueError, match=re.escape(f"{arg}[{bad.shape[1]}] (row-major) is not finite")):
        _core.ss_filter(**{**ss_4state_2in_3out, arg: bad}, u=u_2x500)


# -- lsim_discrete -------------------------------------------------------------------------


@pytest.fixture
def oscillator_2state():
    """A 30 Hz mass-spring-damper with 5 % damping, force in, position out."""
    w, zeta = 2 * np.pi * 30.0, 0.05
    return hm.StateSpace([[0, 1], [-w * w, -2 * zeta * w]], [[0], [1]], [[1, 0]], [[0]])


def test_lsim_discrete_matches_dlsim(oscillator_2state):
    sysd = oscillator_2state.discretize(1e-3, "zoh")
    u = np.random.default_rng(3).standard_normal(2000)
    x0 = np.array([1e-3, -0.1])
    y, x_final = hm.lsim_discrete(sysd, u, x0=x0)
    y_ref, x_ref = dlsim_reference(dict(a=sysd.A, b=sysd.B, c=sysd.C, d=sysd.D), u[None, :], x0, dt=sysd.dt)
    assert y.shape == (1, u.size)
    assert_close(y, y_ref)
    assert_close(x_final, x_ref)


def test_lsim_discrete_needs_a_discrete_system(oscillator_2state):
    with pytest.raises(ValueError, match=r"needs a discrete system: call sys\.discretize"):
        hm.lsim_discrete(oscillator_2state, np.zeros((1, 10)))


def test_lsim_discrete_checks_input_rows(oscillator_2state):
    sysd = oscillator_2state.discretize(1e-3, "zoh")
    with pytest.raises(ValueError, match=re.escape("u must have shape (n_inputs, n_samples) = (1, N), got (2, 10)")):
        hm.lsim_discrete(sysd, np.zeros((2, 10)))


# -- sos_filter / sosfilt ------------------------------------------------------------------

SOS_FUNCTIONS = {"_core.sos_filter": _core.sos_filter, "hm.sosfilt": hm.sosfilt}


@pytest.fixture
def sos_butter4():
    return scipy.signal.butter(4, 0.1, output="sos")


@pytest.fixture
def x_3x500():
    return np.random.default_rng(11).standard_normal((3, N_SAMPLES))


@pytest.fixture
def zi_2x3x2():
    return np.random.default_rng(12).standard_normal((2, 3, 2))


@pytest.mark.parametrize("sosfilt", SOS_FUNCTIONS.values(), ids=SOS_FUNCTIONS.keys())
def test_sos_filter_matches_scipy_from_rest(sosfilt, sos_butter4, x_3x500):
    y, zf = sosfilt(sos_butter4, x_3x500)
    y_ref, zf_ref = scipy.signal.sosfilt(sos_butter4, x_3x500, axis=-1, zi=np.zeros((2, 3, 2)))
    assert_close(y, y_ref)
    assert zf.shape == (2, 3, 2)
    assert_close(zf, zf_ref)
    assert_close(y, scipy.signal.sosfilt(sos_butter4, x_3x500, axis=-1))


@pytest.mark.parametrize("sosfilt", SOS_FUNCTIONS.values(), ids=SOS_FUNCTIONS.keys())
def test_sos_filter_matches_scipy_with_zi(sosfilt, sos_butter4, x_3x500, zi_2x3x2):
    y, zf = sosfilt(sos_butter4, x_3x500, zi=zi_2x3x2)
    y_ref, zf_ref = scipy.signal.sosfilt(sos_butter4, x_3x500, axis=-1, zi=zi_2x3x2)
    assert_close(y, y_ref)
    assert_close(zf, zf_ref)


@pytest.mark.parametrize("sosfilt", SOS_FUNCTIONS.values(), ids=SOS_FUNCTIONS.keys())
def test_sos_filter_continues_from_zf(sosfilt, sos_butter4, x_3x500, zi_2x3x2):
    y, zf = sosfilt(sos_butter4, x_3x500, zi=zi_2x3x2)
    y1, z_mid = sosfilt(sos_butter4, x_3x500[:, :123], zi=zi_2x3x2)
    y2, z_end = sosfilt(sos_butter4, x_3x500[:, 123:], zi=z_mid)
    assert np.array_equal(np.hstack([y1, y2]), y) and np.array_equal(z_end, zf)
    # and scipy agrees when continued from our zf
    y2_ref, _ = scipy.signal.sosfilt(sos_butter4, x_3x500[:, 123:], axis=-1, zi=z_mid)
    assert_close(y2, y2_ref)


@pytest.mark.parametrize("layout", ["fortran", "strided", "reversed"])
@pytest.mark.parametrize("arg", ["sos", "x", "zi"])
def test_sos_filter_ignores_memory_layout(sos_butter4, x_3x500, zi_2x3x2, arg, layout):
    kwargs = {"sos": sos_butter4, "x": x_3x500, "zi": zi_2x3x2}
    expected = _core.sos_filter(**kwargs)
    kwargs[arg] = relayout(kwargs[arg], layout)
    y, zf = _core.sos_filter(**kwargs)
    assert np.array_equal(y, expected[0]) and np.array_equal(zf, expected[1])


def test_sos_filter_rejects_unnormalized_section(sos_butter4, x_3x500):
    sos = sos_butter4.copy()
    sos[1] *= 2.0  # same filter, but a0 = 2
    with pytest.raises(ValueError, match=re.escape("section 1: a0 must be 1")):
        _core.sos_filter(sos, x_3x500)
    with pytest.raises(ValueError, match=re.escape("section 1: a0 must be 1")):
        hm.sosfilt(sos, x_3x500)


@pytest.mark.parametrize(
    "arg, shape, message",
    [
        ("sos", (2, 5), "sos must have shape (n_sections, 6), got (2, 5)"),
        ("x", (3, 4, 5), "x must have shape (n_channels, n_samples), got (3, 4, 5)"),
        ("zi", (2, 3, 3), "zi must have shape (n_sections, n_channels, 2) = (2, 3, 2), got (2, 3, 3)"),
        ("zi", (1, 3, 2), "zi must have shape (n_sections, n_channels, 2) = (2, 3, 2), got (1, 3, 2)"),
    ],
)
def test_sos_filter_shape_errors_spell_out_expected_shape(sos_butter4, x_3x500, arg, shape, message):
    kwargs = {"sos": sos_butter4, "x": x_3x500, "zi": None, arg: np.ones(shape)}
    with pytest.raises(ValueError, match=re.escape(message)):
        _core.sos_filter(**kwargs)


def test_sos_filter_rejects_non_finite_coefficients(sos_butter4, x_3x500):
    sos = sos_butter4.copy()
    sos[1, 4] = np.nan
    with pytest.raises(ValueError, match=re.escape("sos[10] (row-major) is not finite")):
        _core.sos_filter(sos, x_3x500)
