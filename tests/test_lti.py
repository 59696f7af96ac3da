import numpy as np
import pytest
import scipy.linalg
import scipy.signal

import hardmount as hm
from conftest import rel_err


@pytest.fixture
def oscillator_2state():
    w, z = 2 * np.pi * 30.0, 0.05
    return hm.StateSpace([[0, 1], [-w * w, -2 * z * w]], [[0], [1]], [[w * w, 0]], [[0]])


@pytest.fixture
def random_3x2_5state():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((5, 5))
    A -= (np.max(np.linalg.eigvals(A).real) + 1.0) * np.eye(5)
    return hm.StateSpace(A, rng.standard_normal((5, 2)), rng.standard_normal((3, 5)), rng.standard_normal((3, 2)))


def test_shapes_and_errors():
    with pytest.raises(ValueError, match=r"B must have shape \(2, \*\)"):
        hm.StateSpace(np.eye(2), np.ones((3, 1)), np.ones((1, 2)), [[0]])
    with pytest.raises(ValueError, match="D must have shape"):
        hm.StateSpace(np.eye(2), np.ones((2, 1)), np.ones((1, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        hm.StateSpace([[np.nan]], [[1]], [[1]], [[0]])
    with pytest.raises(ValueError, match="dt must be"):
        hm.StateSpace([[0.5]], [[1]], [[1]], [[0]], dt=-1.0, method="zoh")
    with pytest.raises(ValueError, match="method must be"):
        hm.StateSpace([[0.5]], [[1]], [[1]], [[0]], dt=1.0, method="tustin")


def test_series_parallel_gain_match_products(random_3x2_5state, oscillator_2state):
    f = np.logspace(-1, 3, 50)
    G = random_3x2_5state
    K = np.array([[1.0, 2.0, 3.0]])
    series = oscillator_2state * (K * G)
    expected = oscillator_2state.freqresp(f)[0, 0] * np.einsum("ij,jkf->ikf", K, G.freqresp(f))
    assert rel_err(series.freqresp(f), expected) < 1e-12
    parallel = G + G * np.array([[0.0, 1.0], [1.0, 0.0]])
    expected = G.freqresp(f) + G.freqresp(f)[:, ::-1]
    assert rel_err(parallel.freqresp(f), expected) < 1e-12
    assert rel_err((G - G).freqresp(f) + G.freqresp(f), G.freqresp(f)) < 1e-12


def test_zoh_matches_scipy(random_3x2_5state):
    G = random_3x2_5state
    Gd = G.discretize(0.01, "zoh")
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((G.A, G.B, G.C, G.D), 0.01, method="zoh")
    assert np.allclose(Gd.A, Ad, rtol=1e-12, atol=1e-14) and np.allclose(Gd.B, Bd, rtol=1e-12, atol=1e-14)
    assert (Gd.method, Gd.dt, Gd.is_discrete) == ("zoh", 0.01, True)


def test_zoh_is_step_invariant(random_3x2_5state):
    """ZOH: the discrete step response equals the continuous one at the sample instants."""
    G, T = random_3x2_5state, 0.05
    Gd = G.discretize(T, "zoh")
    k = np.arange(1, 40)
    Ainv = np.linalg.inv(G.A)
    cont = np.stack([G.C @ Ainv @ (scipy.linalg.expm(G.A * kk * T) - np.eye(5)) @ G.B + G.D for kk in k])
    _, y = scipy.signal.dstep((Gd.A, Gd.B, Gd.C, Gd.D, T), n=40)
    disc = np.stack([yi[1:] for yi in y], axis=-1)  # (n, q, p)
    assert np.allclose(disc, cont, rtol=1e-9, atol=1e-12)


def test_bilinear_is_exact_frequency_warping(random_3x2_5state):
    """Hd(exp(j w T)) = Hc(j (2/T) tan(w T / 2)): the bilinear map preserves the response."""
    G, T = random_3x2_5state, 1e-3
    Gd = G.discretize(T, "bilinear")
    f = np.logspace(0, np.log10(400), 30)
    warped = np.tan(np.pi * f * T) / (np.pi * T)
    assert rel_err(Gd.freqresp(f), G.freqresp(warped)) < 1e-10
    assert Gd.method == "bilinear"
    with pytest.raises(ValueError, match="already discrete"):
        Gd.discretize(T, "zoh")
    with pytest.raises(ValueError, match="method must be one of"):
        G.discretize(T, "foh")


def test_h2norm_continuous_and_discrete(oscillator_2state):
    G = oscillator_2state
    # continuous: integral of |g(t)|^2 by fine simulation of the impulse response
    t = np.linspace(0, 2.0, 400001)
    _, g = scipy.signal.impulse((G.A, G.B, G.C, G.D), T=t)
    assert np.isclose(G.h2norm(), np.sqrt(np.trapezoid(g**2, t)), rtol=1e-4)
    Gd = G.discretize(1e-3, "zoh")
    _, (h,) = scipy.signal.dimpulse((Gd.A, Gd.B, Gd.C, Gd.D, Gd.dt), n=20000)
    assert np.isclose(Gd.h2norm(), np.sqrt(np.sum(h**2)), rtol=1e-9)
    with pytest.raises(ValueError, match="stable"):
        hm.StateSpace([[1.0]], [[1]], [[1]], [[0]]).h2norm()


@pytest.mark.parametrize("zeros, poles", [
    ([0, 0, 0], [-1, -2, -3, -40, -1000]),
    ([0, -5 + 3j, -5 - 3j], [-1 + 10j, -1 - 10j, -200, -3000]),
    ([], [-4.0]),
    ([-1, -2], [-3, -4]),
])
def test_zpk_realization(zeros, poles):
    z = hm.Zpk(zeros, poles, 7.0)
    f = np.logspace(-2, 4, 200)
    s = 2j * np.pi * f
    assert rel_err(z.ss().freqresp(f)[0, 0], z.evaluate(s)) < 1e-9
    assert z.relative_degree == len(poles) - len(zeros)


def test_zpk_repr_gives_corners_in_hz():
    z = hm.Zpk([0.0], [-2 * np.pi * 2.0, -2 * np.pi * 2.0, -2 * np.pi * 50.0], 3.0)
    assert repr(z) == "Zpk(1 zeros, 3 poles, gain 3; poles at 2 (x2), 50 Hz)"


def test_zpk_errors():
    with pytest.raises(ValueError, match="conjugate"):
        hm.Zpk([1j], [-1, -2], 1.0)
    with pytest.raises(ValueError, match="improper"):
        hm.Zpk([-1, -2], [-3], 1.0).ss()
    with pytest.raises(ValueError, match="zeros at s = 0"):
        hm.Zpk([0], [-1, -2], 1.0).divide_by_s(2)


def test_siso_bank(oscillator_2state):
    bank = hm.siso_bank(oscillator_2state, 3)
    f = np.array([1.0, 30.0, 300.0])
    R = bank.freqresp(f)
    assert np.allclose(R, oscillator_2state.freqresp(f)[0, 0] * np.eye(3)[:, :, None])
    with pytest.raises(ValueError, match="single-input"):
        hm.siso_bank(hm.StateSpace(np.eye(1), np.ones((1, 2)), np.ones((1, 1)), np.zeros((1, 2))), 2)


def test_python_control_round_trip(random_3x2_5state):
    control = pytest.importorskip("control")
    G = random_3x2_5state
    sys = G.to_control()
    assert isinstance(sys, control.StateSpace)
    back = hm.as_state_space(sys)
    assert np.array_equal(back.A, G.A) and back.dt == 0
    f = np.array([0.5, 5.0])
    assert rel_err(hm.analysis.frequency_response(sys, f), G.freqresp(f)) < 1e-12
    d = hm.as_state_space(control.ss(G.A * 0.01, G.B, G.C, G.D, 0.1))
    assert d.dt == 0.1 and d.method == "direct"
    tf = hm.as_state_space(control.tf([1.0], [1.0, 2.0]))
    assert np.isclose(tf.dcgain()[0, 0], 0.5)
    with pytest.raises(TypeError):
        hm.as_state_space("not a system")


def test_scalars_are_1x1_and_complex_entries_are_refused():
    # a first-order SISO system given as scalars, as python-control takes it
    sys = hm.StateSpace(-2.0, 1.0, 3.0, 0.5)
    assert (sys.n_states, sys.n_inputs, sys.n_outputs) == (1, 1, 1)
    assert np.allclose(sys.evaluate([1j])[0, 0, 0], 3.0 / (1j + 2.0) + 0.5)
    # complex matrices would lose their imaginary parts in a cast to float: refused
    with pytest.raises(ValueError, match="A has complex entries.*give real values"):
        hm.StateSpace(np.array([[-1 + 1j]]), [[1.0]], [[1.0]], [[0.0]])
    with pytest.raises(ValueError, match="D has complex entries"):
        hm.StateSpace([[-1.0]], [[1.0]], [[1.0]], [[1j]])
    with pytest.raises(ValueError, match="dt must be 0"):
        hm.StateSpace(-1.0, 1.0, 1.0, 0.0, dt=True)


@pytest.mark.parametrize("dt", [0, 1, 0.5, True])
def test_python_control_sample_time_means_what_python_control_says(dt):
    """dt = 0 continuous, dt > 0 discrete with that sample time (1 included: True == 1 in
    Python), dt = True discrete with the caller's sample time, refused without one."""
    control = pytest.importorskip("control")
    sys = control.ss(control.tf([1.0], [1.0, 0.5], dt))
    if dt is True:
        with pytest.raises(ValueError, match=r"unspecified sample time \(dt=True\): give its sample time.*fs="):
            hm.as_state_space(sys)
        got = hm.as_state_space(sys, dt=0.25)
        assert got.dt == 0.25 and got.is_discrete
    else:
        got = hm.as_state_space(sys)
        assert got.dt == float(dt) and got.is_discrete == (dt > 0)
    # the pole stays where python-control has it: z = -0.5 or s = -0.5
    assert np.allclose(got.poles(), [-0.5])
    with pytest.raises(ValueError, match=r"no timebase \(dt=None\)"):
        hm.as_state_space(control.ss(-1.0, 1.0, 1.0, 0.0, None))
