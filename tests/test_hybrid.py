"""The hybrid Fx-Fe-LMS for a non-minimum-phase P2hat (Remark 1; crates/hardmount-core/src/
selftuning/hybrid.rs, selftuning/inner_outer.py): the inner-outer factorization against a
SISO zero reflection and the all-pass property, the Rust kernel against the plain NumPy
version (reference.py, HybridLms) to 1e-9, the file round trip, and the tuned result
against the causal Wiener optimum of the cost it minimizes."""
import numpy as np
import pytest

import hardmount as hm
from hardmount import _core
from hardmount.lti import StateSpace
from hardmount.plant_forms import as_state_space, discrete_tf, to_modal
from hardmount.selftuning.general import design_general, general_closed_loop
from hardmount.selftuning.inner_outer import inner_outer
from hardmount.selftuning.reference import ReferenceClosedLoop, ReferenceController
from hardmount.selftuning.wiener import wiener_weights

FS = 2000.0
F = np.geomspace(0.5, FS / 2 * 0.999, 200)


def _rel(x, ref):
    x, ref = np.asarray(x, float), np.asarray(ref, float)
    return float(np.max(np.abs(x - ref)) / max(np.max(np.abs(ref)), 1e-300))


def _siso_nmp():
    """Zeros at z = 3 and 0.5, a resonant pole pair, a delay of 2 samples."""
    b = np.poly([3.0, 0.5])
    a = np.real(np.poly([0.95 * np.exp(0.3j), 0.95 * np.exp(-0.3j)]))
    return discrete_tf(b, a, dt=1 / FS, delay=2)


def _mimo_nmp():
    """A 2x2 coupled discrete plant with one transmission zero outside the unit circle."""
    rng = np.random.default_rng(4)
    lam = np.array([0.9, 0.7, -0.5, 0.3])
    A = np.diag(lam)
    B = rng.standard_normal((4, 2))
    C = rng.standard_normal((2, 4))
    D = np.array([[1.0, 0.4], [0.2, 0.8]])
    P = StateSpace(A, B, C, D, 1 / FS, "direct")
    from hardmount.selftuning.general import transmission_zeros
    assert np.any(np.abs(transmission_zeros(P)) > 1.0), "the example must be non-minimum phase"
    return P


def test_siso_factorization_reflects_the_zero_outside_and_keeps_the_delay():
    G = as_state_space(_siso_nmp())
    io = inner_outer(G)
    g, po, pi = (s.freqresp(F)[0, 0] for s in (G, io.outer, io.inner))
    assert np.max(np.abs(po * pi - g) / np.abs(g)) < 1e-10
    assert np.max(np.abs(np.abs(pi) - 1.0)) < 1e-10
    # The independent form: z^-2 (z^-1 - 1/3) / (1 - z^-1 / 3) is the inner factor of the
    # zero at 3 and the delay (up to sign); Po = G / Pi.
    zi = np.exp(-2j * np.pi * F / FS)
    blaschke = zi**2 * (zi - 1 / 3) / (1 - zi / 3)
    ratio = pi / blaschke
    assert np.max(np.abs(ratio - ratio[0])) < 1e-10 and abs(abs(ratio[0]) - 1) < 1e-10
    zeros_po = np.sort(np.linalg.eigvals(io.outer_inverse.A).real)
    assert np.allclose(zeros_po, [1 / 3, 0.5], atol=1e-10)
    assert np.max(np.abs(io.outer.freqresp(F)[0, 0] * io.outer_inverse.freqresp(F)[0, 0] - 1)) < 1e-10


def test_mimo_factorization_is_outer_times_inner():
    G = _mimo_nmp()
    io = inner_outer(G)
    g, po, pi = (np.moveaxis(s.freqresp(F), -1, 0) for s in (G, io.outer, io.inner))
    assert np.max(np.abs(po @ pi - g)) < 1e-10 * np.max(np.abs(g))
    assert np.max(np.abs(pi @ np.conj(np.swapaxes(pi, 1, 2)) - np.eye(2))) < 1e-10
    assert np.max(np.abs(io.outer_inverse.poles())) < 1.0  # Po^-1 stable: Po minimum phase
    poi = np.moveaxis(io.outer_inverse.freqresp(F), -1, 0)
    assert np.max(np.abs(po @ poi - np.eye(2))) < 1e-10


def test_a_zero_on_the_unit_circle_is_refused():
    G = as_state_space(discrete_tf(np.poly([1.0, 0.5]), np.poly([0.9, 0.2]), dt=1 / FS))
    with pytest.raises(ValueError, match="unit circle"):
        design_general(G, update="hybrid", fs=FS, basis=hm.TappedDelay(taps=4))


def _hybrid_kwargs():
    d = design_general(_mimo_nmp(), update="hybrid", fs=FS, a_hz=5.0, n=2, mu_bar=0.05)
    assert d.check_frequency() < 1e-8
    return d, d.kernel_arguments()


def test_open_loop_steps_match_the_numpy_update():
    rng = np.random.default_rng(1)
    _, kw = _hybrid_kwargs()
    rust, ref = _core.SelfTuningController(**kw), ReferenceController(**kw)
    assert rust.update == "hybrid"
    a0, a1 = rng.standard_normal((2, 3000)), rng.standard_normal((2, 3000))
    a1[1, 1000:1010] = np.nan  # bad data: hold, then the bumpless resume
    for k in range(a0.shape[1]):
        u_r, j_r = rust.step(a0[:, k], a1[:, k])
        u_n, j_n = ref.step(a0[:, k], a1[:, k])
        assert np.allclose(u_r, u_n, rtol=1e-9, atol=1e-12) and j_r == pytest.approx(j_n, rel=1e-9), k
        assert rust.faults == ref.faults, k
    assert _rel(rust.weights, ref.weights) < 1e-9 and np.any(rust.weights != 0)


def test_closed_loop_matches_the_numpy_loop():
    rng = np.random.default_rng(2)
    G = as_state_space(_siso_nmp())
    d = design_general(G, update="hybrid", fs=FS, basis=hm.TappedDelay(taps=6), mu_bar=0.1)
    kw = {**d.kernel_arguments(), "guard": {"u_max": 2.0}}
    # the true plant [a0; u] -> a1: the disturbance through a first-order path, u through G
    A = np.array([[0.8]])
    Gm = to_modal(G)
    n = Gm.n_states
    plant = dict(plant_a=np.block([[A, np.zeros((1, n))], [np.zeros((n, 1)), Gm.A]]),
                 plant_b=np.block([[np.ones((1, 1)), np.zeros((1, 1))], [np.zeros((n, 1)), Gm.B]]),
                 plant_c=np.hstack([[[0.5]], Gm.C]), plant_d=np.array([[1.0, Gm.D[0, 0]]]))
    rust = _core.ClosedLoop(controller=_core.SelfTuningController(**kw), **plant)
    ref = ReferenceClosedLoop(controller=ReferenceController(**kw), **plant)
    a0 = rng.standard_normal((1, 3000))
    n1 = 1e-3 * rng.standard_normal((1, 3000))
    n1[0, 1500:1505] = np.nan
    got = rust.run(a0, n1=n1, record=True, decimate=50)
    want = ref.run(a0, n1=n1, record=True, decimate=50)
    for key in ("u", "J", "w_hist", "w_final", "u_max_abs"):
        assert _rel(got[key], want[key]) < 1e-9, key
    assert np.array_equal(got["fault_mask"], want["fault_mask"])
    assert np.any(got["w_final"] != 0)


def test_with_a_unit_inner_factor_the_hybrid_is_felms():
    """A SISO minimum-phase biproper P2hat: Pi is a constant of modulus 1, so the hybrid's
    step is FeLMS's (p = r^T r = phi^T phi) up to that sign, bit for bit on the weights'
    magnitude path."""
    G = as_state_space(discrete_tf([1.0, -0.5], [1.0, -0.8], dt=1 / FS))
    fe = design_general(G, update="felms", fs=FS, a_hz=5.0, n=2, mu_bar=0.05)
    hy = design_general(G, update="hybrid", fs=FS, a_hz=5.0, n=2, mu_bar=0.05)
    sign = np.sign(hy.sec_sos[0, 0, 0, 0])
    a0, a1 = np.random.default_rng(5).standard_normal((2, 1, 2000))
    out = [_core.SelfTuningController(**d.kernel_arguments()).run(a0, a1, decimate=0) for d in (fe, hy)]
    assert _rel(out[1]["u"], out[0]["u"]) < 1e-9 and sign != 0


def test_file_round_trip_keeps_the_update(tmp_path):
    _, kw = _hybrid_kwargs()
    c = _core.SelfTuningController(**kw, fs=FS)
    path = tmp_path / "hy.hmc"
    c.save(str(path))
    back = _core.controller_from_file(str(path))
    assert back.update == "hybrid" and back.file_crc == c.file_crc
    with pytest.raises(ValueError, match="as many actuators as sensors"):
        _core.SelfTuningController(**{**kw, "n_act": 1, "mix_c": kw["mix_c"][:1], "mix_d": kw["mix_d"][:1],
                                      "sec_sos": kw["sec_sos"][:, :1]})


def _stack(G, delay):
    """[a0; u] -> a1 = P1 a0 + G u with P1 = 0.8 z^-delay / a(z), three real poles: a
    disturbance that reaches a1 later than u does, so that a causal feedforward can cancel
    much of it."""
    p1 = to_modal(as_state_space(discrete_tf([0.8], np.poly([0.6, 0.3, -0.2]), dt=1 / FS, delay=delay)))
    g = to_modal(as_state_space(G))
    n1, n2 = p1.n_states, g.n_states
    plant = StateSpace(np.block([[p1.A, np.zeros((n1, n2))], [np.zeros((n2, n1)), g.A]]),
                       np.block([[p1.B, np.zeros((n1, 1))], [np.zeros((n2, 1)), g.B]]),
                       np.hstack([p1.C, g.C]), np.hstack([p1.D, g.D]), 1 / FS, "direct")
    return plant, p1


def test_tunes_to_the_wiener_optimum_of_its_cost():
    """The hybrid minimizes |N Hout^-1 Po^-1 a1|^2; frozen at the end of a run its cost lies
    within 0.5 dB of the causal Wiener optimum of that cost (wiener_weights, cost='felms':
    the filtered error of the same entries)."""
    G = as_state_space(_siso_nmp())
    d = design_general(G, update="hybrid", fs=FS, basis=hm.TappedDelay(taps=8), mu_bar=0.02)
    kw = d.kernel_arguments()
    plant, p1 = _stack(G, delay=3)
    opt = wiener_weights(kw, P1=p1, S=G, dt=1 / FS, cost="felms")
    a0 = np.random.default_rng(6).standard_normal((1, 200000))
    loop = general_closed_loop(d, plant)
    out = loop.run(a0, decimate=0)
    assert opt.cost(out["w_final"]) <= opt.cost_min * 10 ** 0.05, (opt.cost(out["w_final"]), opt.cost_min)
    assert opt.attenuation_db > 3.0


def _mimo_plant(G):
    """[a0 (1); u (2)] -> a1 (2) = P1 a0 + G u with P1 two delayed low-pass channels of
    different delay and sign (a disturbance the 2x2 feedforward must shape per channel)."""
    chans = [to_modal(as_state_space(discrete_tf([0.8], np.poly([0.6, 0.3]), dt=1 / FS, delay=3))),
             to_modal(as_state_space(discrete_tf([-0.5], np.poly([0.5, -0.2]), dt=1 / FS, delay=2)))]
    A1 = np.block([[chans[0].A, np.zeros((chans[0].n_states, chans[1].n_states))],
                   [np.zeros((chans[1].n_states, chans[0].n_states)), chans[1].A]])
    p1 = StateSpace(A1, np.vstack([c.B for c in chans]),
                    np.block([[chans[0].C, np.zeros((1, chans[1].n_states))],
                              [np.zeros((1, chans[0].n_states)), chans[1].C]]),
                    np.vstack([c.D for c in chans]), 1 / FS, "direct")
    g = to_modal(as_state_space(G))
    n1, n2 = p1.n_states, g.n_states
    plant = StateSpace(np.block([[p1.A, np.zeros((n1, n2))], [np.zeros((n2, n1)), g.A]]),
                       np.block([[p1.B, np.zeros((n1, 2))], [np.zeros((n2, 1)), g.B]]),
                       np.hstack([p1.C, g.C]), np.hstack([p1.D, g.D]), 1 / FS, "direct")
    return plant, p1


def test_mimo_hybrid_tunes_to_the_wiener_optimum_of_its_cost():
    """The 2x2 non-minimum-phase plant: the hybrid, designed (Po on the left of P2cl = Po Pi)
    and run in the core's closed loop, ends within 0.5 dB of the causal Wiener optimum of
    the cost it minimizes, |N Hout^-1 Po^-1 a1|^2 (wiener_weights, cost='felms'). Only with
    the outer factor on the left is that error d + sum W r with r = Pi N psi; factored on
    the wrong side (P2cl = Pi Po), which SISO cannot tell apart, the update is not the
    gradient of that cost and the weights end elsewhere."""
    G = _mimo_nmp()
    d = design_general(G, update="hybrid", fs=FS, basis=hm.TappedDelay(taps=6), n_ref=1,
                       mu_bar=0.02)
    kw = d.kernel_arguments()
    assert (kw["n_ref"], kw["n_sens"], kw["n_act"]) == (1, 2, 2)
    plant, p1 = _mimo_plant(G)
    opt = wiener_weights(kw, P1=p1, S=G, dt=1 / FS, cost="felms")
    a0 = np.random.default_rng(7).standard_normal((1, 200000))
    out = general_closed_loop(d, plant).run(a0, decimate=0)
    assert np.all(np.isfinite(out["w_final"]))
    assert opt.cost(out["w_final"]) <= opt.cost_min * 10 ** 0.05, (opt.cost(out["w_final"]), opt.cost_min)
    assert opt.attenuation_db > 3.0
