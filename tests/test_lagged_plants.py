"""Identified plants with delays and FIR tails in the closed loop: hardmount.to_lagged_modal
(modal states plus the core's delay lines, crates/hardmount-core/src/input_lags.rs)
against independent forms: the transfer function evaluated from b and a, scipy.signal.lfilter
of the recorded signals, and the plain NumPy closed loop on a dense realization with the
delays as states (scipy.signal.tf2ss)."""
import warnings

import numpy as np
import pytest
from scipy import signal

import hardmount as hm
from hardmount import _core
from hardmount.selftuning.reference import ReferenceClosedLoop, ReferenceController

DT = 1 / 2000.0
H_SOS = signal.zpk2sos([], [0.99], 0.01)


def _arx_pair(rng, nb, na):
    """A stable denominator of na poles (a lightly damped pair among them) and a numerator of
    nb coefficients, zeros anywhere (ARX fits put some outside the unit circle)."""
    poles = [0.97 * np.exp(1j * 0.2), 0.97 * np.exp(-1j * 0.2)] + list(rng.uniform(-0.8, 0.9, na - 2))
    return rng.standard_normal(nb), np.poly(poles[:na]).real


def _plant(rng, q, p, delays, nb=7, na=3):
    B, A = zip(*[zip(*[_arx_pair(rng, nb, na) for _ in range(p)]) for _ in range(q)])
    return hm.discrete_tf_matrix([list(r) for r in B], [list(r) for r in A], dt=DT, delay=delays)


def _lfilter(tf, x):
    """y_i = sum_j z^-d_ij b_ij / a_ij x_j, each element by scipy's direct recursion."""
    q, p = tf.shape
    y = np.zeros((q, x.shape[1]))
    for i in range(q):
        for j in range(p):
            e = tf.elements[i][j]
            y[i] += signal.lfilter(np.r_[np.zeros(e.delay), e.b], e.a, x[j])
    return y


def _dense(tf):
    """A dense realization with every delay on states: tf2ss per element, block diagonal."""
    q, p = tf.shape
    parts = []
    for i in range(q):
        for j in range(p):
            e = tf.elements[i][j]
            num = np.r_[np.zeros(e.delay), e.b]
            L = max(num.size, e.a.size)
            with warnings.catch_warnings():  # the delay's leading zeros, stripped: not a bad fit
                warnings.simplefilter("ignore", signal.BadCoefficients)
                parts.append((i, j, signal.tf2ss(np.r_[num, np.zeros(L - num.size)], np.r_[e.a, np.zeros(L - e.a.size)])))
    n = sum(s[0].shape[0] for _, _, s in parts)
    A, B, C, D = np.zeros((n, n)), np.zeros((n, p)), np.zeros((q, n)), np.zeros((q, p))
    k = 0
    for i, j, (a, b, c, d) in parts:
        sl = slice(k, k + a.shape[0])
        A[sl, sl], B[sl, j], C[i, sl], D[i, j] = a, b[:, 0], c[0], d[0, 0]
        k += a.shape[0]
    return dict(plant_a=A, plant_b=B, plant_c=C, plant_d=D)


def _fxlms(n_ref, n_sens, n_act, mu_bar=0.02, sec=None):
    """FxLMS on the weak-integrator basis; its secondary path ``sec`` (n_sens, n_act, k, 6),
    by default H itself."""
    if sec is None:
        sec = np.zeros((n_sens, n_act, 2, 6))
        sec[..., 0, :] = H_SOS[0]
        sec[..., 1, :] = [1, 0, 0, 1, 0, 0]
    return dict(n_ref=n_ref, n_sens=n_sens, n_act=n_act, h_sos=H_SOS, beta=5.0, update="fxlms", sec_sos=sec,
                mu_bar=mu_bar, eps=1e-6)


@pytest.mark.parametrize("delay", [0, 1, 3, 17, 50])
@pytest.mark.parametrize("nb,na", [(7, 3), (3, 3), (1, 2), (4, 0)])
def test_frequency_response_is_the_transfer_function(delay, nb, na):
    rng = np.random.default_rng(10 * delay + nb)
    b, a = _arx_pair(rng, nb, na) if na >= 2 else (rng.standard_normal(nb), np.ones(1))
    tf = hm.discrete_tf(b, a, dt=DT, delay=delay)
    L = hm.to_lagged_modal(tf)
    f = np.linspace(0.0, 0.5 / DT, 301)
    want = tf.freqresp(f)
    # Relative to the response's peak: realization and evaluation each lose a few eps times
    # the conditioning of the modal basis (below 1e3 for these poles).
    assert np.max(np.abs(L.freqresp(f) - want)) <= 1e-10 * np.max(np.abs(want))
    # No states at z = 0: only the poles of a, and taps for the rest.
    assert L.n_states == max(na, 0) if na >= 2 else L.n_states == 0
    assert np.all(L.taps[:, 1] >= 1) and (L.taps[:, 1].max() if len(L.taps) else 0) <= delay + max(nb - na, 0)


def test_mimo_delays_per_element_simulate_as_lfilter():
    """[a0 (1); u (2)] -> a1 (2) with a different delay in each element (0 to 9 samples),
    numerators longer than denominators: weights frozen at a nonzero w0 so that u is
    nonzero; the a1 the core records is P1 a0 + P2 u of the recorded u, from lfilter."""
    rng = np.random.default_rng(3)
    delays = [[2, 0, 5], [9, 3, 1]]
    tf = _plant(rng, 2, 3, delays)
    assert hm.to_lagged_modal(tf).n_states == 2 * 3 * 3  # each element's three poles, nothing for the delays
    out, want = _frozen_loop_and_lfilter(tf, rng, 3000)
    # lfilter's direct form and the modal form round differently; both are within a few
    # hundred eps of the exact output for these stable, moderately damped elements.
    assert np.max(np.abs(out["a1m"] - want)) <= 1e-10 * np.max(np.abs(want))


def _frozen_loop_and_lfilter(tf, rng, n):
    """The core's closed loop around ``tf`` (1 floor input, 2 actuators, 2 sensors) with
    FxLMS frozen at a random nonzero w0, over n samples of white a0; and lfilter's a1 of the
    recorded [a0; u]."""
    ctrl = _core.SelfTuningController(**_fxlms(1, 2, 2), w0=rng.standard_normal(4))
    ctrl.freeze()
    loop = _core.ClosedLoop(controller=ctrl, **hm.to_lagged_modal(tf).loop_arguments(1))
    a0 = rng.standard_normal((1, n))
    out = loop.run(a0, record=True, decimate=100)
    assert np.max(np.abs(out["u"])) > 0.1
    return out, _lfilter(tf, np.vstack([a0, out["u"]]))


def test_adapting_loop_is_the_numpy_loop_with_delay_states():
    """With adaptation, feedback-free FxLMS and the algebraic loop through a zero-delay
    element, the core's lagged plant and the NumPy loop on the delays-as-states realization
    are the same system."""
    rng = np.random.default_rng(4)
    tf = _plant(rng, 1, 2, [[4, 0]], nb=6, na=2)
    p2 = tf.elements[0][1]
    sec = p2.sos().copy()
    sec[0, :3] *= p2.gain
    kw = _fxlms(1, 1, 1, mu_bar=0.01, sec=sec[None, None])  # FxLMS with the true P2 as its model
    rust = _core.ClosedLoop(controller=_core.SelfTuningController(**kw), **hm.to_lagged_modal(tf).loop_arguments(1))
    ref = ReferenceClosedLoop(controller=ReferenceController(**kw), **_dense(tf))
    a0 = rng.standard_normal((1, 3000))
    got, want = rust.run(a0, record=True, decimate=50), ref.run(a0, record=True, decimate=50)
    for key in ("u", "a1m", "J", "w_hist"):
        scale = np.max(np.abs(want[key]))
        assert np.max(np.abs(got[key] - want[key])) <= 1e-9 * scale, key
    assert np.any(got["w_final"] != 0)


def test_state_space_fir_chains_become_taps():
    """A state space whose delay is a chain of states at z = 0 (the realization
    DiscreteTf.to_state_space and python-control give) runs on taps with its Markov
    parameters: the same response, no states for the chain."""
    tf = hm.discrete_tf([0.5, -0.2, 0.1, 0.3], [1.0, -0.6], dt=DT, delay=6)
    ss = tf.to_state_space()
    L = hm.to_lagged_modal(ss)
    f = np.linspace(0.0, 900.0, 200)
    want = tf.freqresp(f)
    assert L.n_states == 1 and len(L.taps) >= 6
    assert np.max(np.abs(L.freqresp(f) - want)) <= 1e-10 * np.max(np.abs(want))


def test_identified_plant_with_delay_simulates_end_to_end():
    """The user's path: hm.design of an identified P2hat with 4 samples of delay and zeros
    outside the unit circle, hm.simulate of the identified [P1, P2]: it runs (it was refused
    as a chain of states at z = 0) and the recorded signals are finite."""
    rng = np.random.default_rng(5)
    tf = _plant(rng, 1, 2, [[3, 4]], nb=6, na=3)
    p2 = hm.discrete_tf(tf.elements[0][1].b, tf.elements[0][1].a, dt=DT, delay=4)
    d = hm.design(p2)
    r = hm.simulate(d, 1.0, plant=tf)
    assert np.all(np.isfinite(r.J)) and r.J.size > 0


def test_bad_lags_are_refused_in_one_line():
    kw = _fxlms(1, 1, 1)
    m = dict(plant_a=np.zeros((0, 0)), plant_b=np.zeros((0, 3)), plant_c=np.zeros((1, 0)), plant_d=np.zeros((1, 3)))
    for lags, words in [([[0, 0]], "lag from 1 to 65536"), ([[5, 1]], "an input of the plant"),
                        ([[0, 70000]], "lag from 1 to 65536"), ([[0.5, 1]], "whole number"),
                        ([[0, 1, 2]], "shape")]:
        with pytest.raises(ValueError, match=words) as err:
            _core.ClosedLoop(controller=_core.SelfTuningController(**kw), plant_lags=np.array(lags), **m)
        assert "\n" not in str(err.value)
    # taps change the plant's input count: a plant without the tap's columns is refused
    with pytest.raises(ValueError, match="plant_b"):
        _core.ClosedLoop(controller=_core.SelfTuningController(**kw), plant_lags=[[0, 1], [1, 2]], **m)


def _pair(zeta, f_hz):
    """The denominator of one pair of damping ``zeta`` at ``f_hz``, in z^-1."""
    wn = 2 * np.pi * f_hz
    p = np.exp((-zeta * wn + 1j * wn * np.sqrt(1 - zeta ** 2)) * DT)
    return np.poly([p, p.conjugate()]).real


#: Denominators with repeated poles, as identified ARX models and cascaded identical
#: filters have them: no modal basis, realized as chains (hardmount.to_modal). The 1 %
#: pair is at 300 Hz: at 60 Hz (2 kHz sampling) the coefficients of a, rounded to doubles,
#: already move the peak response by 8e-10 (against 40-digit evaluation), so no realization
#: and no direct evaluation can agree there to 1e-10.
REPEATED = {
    "double real": np.poly([0.9, 0.9]),
    "triple real": np.poly([0.95, 0.95, 0.95]),
    "double pair, 1 % damped": np.convolve(_pair(0.01, 300.0), _pair(0.01, 300.0)),
    "double real and a double pair": np.convolve(np.poly([0.8, 0.8]), np.convolve(_pair(0.05, 200.0),
                                                                                 _pair(0.05, 200.0))),
}


@pytest.mark.parametrize("name", list(REPEATED))
def test_repeated_poles_frequency_response_is_the_transfer_function(name):
    rng = np.random.default_rng(len(name))
    a = REPEATED[name]
    tf = hm.discrete_tf(rng.standard_normal(a.size - 1), a, dt=DT, delay=2)
    L = hm.to_lagged_modal(tf)
    assert L.n_states == a.size - 1  # the repeated poles once each: no extra states
    f = np.linspace(0.0, 0.5 / DT, 2001)
    want = tf.freqresp(f)
    assert np.max(np.abs(L.freqresp(f) - want)) <= 1e-10 * np.max(np.abs(want))


@pytest.mark.parametrize("name", list(REPEATED))
def test_repeated_poles_simulate_as_lfilter(name):
    """A 2 x 3 plant [a0; u (2)] -> a1 (2) whose every element has the repeated poles (so the
    MIMO plant repeats them across elements too), different numerators and delays, weights
    frozen at a nonzero w0: the a1 the core's closed loop records is lfilter's."""
    rng = np.random.default_rng(7 + len(name))
    a = REPEATED[name]
    nb = a.size - 1
    B = [[list(rng.standard_normal(nb)) for _ in range(3)] for _ in range(2)]
    A = [[list(a) for _ in range(3)] for _ in range(2)]
    tf = hm.discrete_tf_matrix(B, A, dt=DT, delay=[[1, 0, 2], [0, 3, 1]])
    out, want = _frozen_loop_and_lfilter(tf, rng, 4000)
    assert np.max(np.abs(out["a1m"] - want)) <= 1e-10 * np.max(np.abs(want))


@pytest.mark.parametrize("name", list(REPEATED))
def test_repeated_poles_in_dense_coordinates_are_no_longer_refused(name):
    """The same denominators in a dense realization (an orthogonal similarity of the element's
    own): to_modal used to refuse them ("perturb the repeated poles"); it now gives chains
    with the transfer function's response."""
    rng = np.random.default_rng(20 + len(name))
    a = REPEATED[name]
    tf = hm.discrete_tf(rng.standard_normal(a.size - 1), a, dt=DT)
    P = tf.to_state_space()
    Q, _ = np.linalg.qr(rng.standard_normal((P.n_states, P.n_states)))
    dense = hm.StateSpace(Q.T @ P.A @ Q, Q.T @ P.B, P.C @ Q, P.D, DT, "direct")
    M = hm.to_modal(dense)
    f = np.linspace(0.0, 0.5 / DT, 2001)
    want = tf.freqresp(f)
    assert np.max(np.abs(M.freqresp(f) - want)) <= 1e-10 * np.max(np.abs(want))
