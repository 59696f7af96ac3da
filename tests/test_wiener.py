"""The optimum of a structure (selftuning/wiener.py) against independent forms: the core's
own bases run sample by sample, a plain least-squares fit of the frequency-domain residual,
the paper's w_opt (selftuning/wopt.py, which builds its loop and asks wiener_weights),
plants whose optimum is known in closed form, and the core's closed loop in the time domain."""
import numpy as np
import pytest
from scipy import signal

import hardmount as hm
from hardmount import _core
from hardmount.discrete import modal_freqresp
from hardmount.lti import StateSpace
from hardmount.selftuning.wiener import basis_freqresp, felms_error_freqresp, wiener_weights

FS = 1000.0
DT = 1.0 / FS

BASES = {
    "generalized_fir": dict(h_sos=signal.zpk2sos([], [0.99], 0.01), beta=5.0),
    "tapped_delay": dict(fir_taps=5),
    "laguerre": dict(laguerre_pole=0.6, laguerre_order=4),
    "kautz": dict(kautz_poles=np.array([[0.5, 0.6], [0.2, 0.0]])),
}


def _identity_sec(n_sens, n_act):
    sec = np.zeros((n_sens, n_act, 1, 6))
    sec[..., 0, :] = [1, 0, 0, 1, 0, 0]
    return sec


@pytest.mark.parametrize("basis", list(BASES))
def test_basis_freqresp_matches_the_core_sample_by_sample(basis):
    """With W = I (n_act = n_regressor) the core's u_FF is Hout psi: its impulse response,
    transformed, is basis_freqresp's, entry by entry and channel by channel."""
    n_ref, N = 2, 4096
    n_reg = _core.SelfTuningController(n_ref=n_ref, n_sens=1, n_act=1, basis=basis, update="fxlms",
                                       sec_sos=_identity_sec(1, 1), mu_bar=0.1, eps=1.0,
                                       **BASES[basis]).n_regressor
    c = _core.SelfTuningController(n_ref=n_ref, n_sens=1, n_act=n_reg, basis=basis, update="fxlms",
                                   sec_sos=_identity_sec(1, n_reg), mu_bar=0.1, eps=1.0,
                                   w0=np.eye(n_reg).ravel(), **BASES[basis])
    c.freeze()
    f = np.arange(1, N // 2) * FS / N
    kw = dict(n_ref=n_ref, basis=basis, **BASES[basis])
    psi, hout = basis_freqresp(kw, f, DT)
    assert psi.shape == (n_reg, n_ref, f.size)
    for r in range(n_ref):
        a0 = np.zeros((n_ref, N))
        a0[r, 0] = 1.0
        c.reset()
        u = c.run(a0, np.zeros((1, N)))["u"]
        got = np.fft.fft(u, axis=1)[:, 1:N // 2]
        want = hout * psi[:, r]
        assert np.max(np.abs(got - want)) < 1e-9 * np.max(np.abs(want)), (basis, r)


def _closed_loop_paths(design, model):
    """P1 and S of the discrete plant the design runs on, with the skyhook loop closed."""
    nr = design.n_ref
    P = hm.discrete_plant(model, design.fs, design.method)

    def paths(f):
        X = np.moveaxis(modal_freqresp(P, f), -1, 0)
        C = np.moveaxis(design.feedback_freqresp(f), -1, 0)
        Sens = np.linalg.inv(np.eye(design.n_sens) + X[:, :, nr:] @ C)
        return np.moveaxis(Sens @ X, 0, -1)

    return (lambda f: paths(f)[:, :nr]), (lambda f: paths(f)[:, nr:])


def _least_squares_optimum(design, P1, S, n_freq):
    """The optimum of the FeLMS cost for white unit a0 as a plain least-squares problem: the
    residual e_f = D_f + G_f W Psi_f on the midpoint grid, every frequency weighted alike,
    linear in W (column (i, j) of the design matrix is G_f[:, i] Psi_f[j, :]), real and
    imaginary parts stacked; numpy.linalg.lstsq solves it without forming normal equations.
    Returns w and the mean of |e_f|^2 at w and at w = 0."""
    f = (np.arange(n_freq) + 0.5) / n_freq * (0.5 * design.fs)
    kw = design.kernel_arguments()
    F = np.moveaxis(felms_error_freqresp(kw, f, design.dt), -1, 0)  # (nf, n_act, n_sens)
    H = design.h_freqresp(f)
    eye = np.eye(design.n_ref)
    Psi = np.concatenate([np.broadcast_to(eye, (n_freq, *eye.shape)), design.beta * H[:, None, None] * eye], axis=1)
    D = F @ np.moveaxis(P1(f), -1, 0)
    G = (F @ np.moveaxis(S(f), -1, 0)) * H[:, None, None]
    M = np.einsum("fei,fjr->ferij", G, Psi).reshape(n_freq * D.shape[1] * D.shape[2], -1)
    d = D.reshape(-1)
    w = np.linalg.lstsq(np.vstack([M.real, M.imag]), -np.concatenate([d.real, d.imag]), rcond=None)[0]
    J = lambda w: float(np.sum(np.abs(d + M @ w) ** 2)) / n_freq  # noqa: E731
    return w, J(w), J(np.zeros_like(w))


def test_paper_structure_reproduces_w_opt():
    """Generalized FIR + FeLMS on the paper's plant: the optimum of the FeLMS cost E = F is
    a least-squares fit of the residual solved by numpy alone, and the w_opt that
    hm.optimal_weights finds from its own assembly of the same loop."""
    model = hm.stewart_flexible()
    design = hm.design_self_tuning(model, n=3)
    n_freq = 2**11
    P1, S = _closed_loop_paths(design, model)
    w_ls, j_ls, j0_ls = _least_squares_optimum(design, P1, S, n_freq)
    f = (np.arange(n_freq) + 0.5) / n_freq * (0.5 * design.fs)
    got = wiener_weights(design.kernel_arguments(), P1=P1, S=S, dt=design.dt, cost="felms", freq_hz=f)
    assert got.w.shape == (design.n_weights,)
    assert np.max(np.abs(got.w - w_ls)) < 1e-6 * np.max(np.abs(w_ls))
    assert got.cost_min == pytest.approx(j_ls, rel=1e-6)
    assert got.J0 == pytest.approx(j0_ls, rel=1e-9)
    ref = hm.optimal_weights(design, n_freq=n_freq)
    assert np.max(np.abs(ref.w_opt - w_ls)) < 1e-6 * np.max(np.abs(w_ls))
    assert ref.cost_min == pytest.approx(j_ls, rel=1e-6)
    assert ref.c == pytest.approx(j0_ls, rel=1e-9)
    full = wiener_weights(design.kernel_arguments(), P1=P1, S=S, dt=design.dt, cost="felms")
    assert np.max(np.abs(full.w - hm.optimal_weights(design).w_opt)) < 1e-6 * np.max(np.abs(full.w))
    assert full.attenuation_db > 20.0


def _siso_s(f):
    """A stable, lightly damped secondary path with a one-sample delay."""
    zi = np.exp(-2j * np.pi * f * DT)
    return (0.3 * zi - 0.1 * zi**2) / (1 - 1.6 * zi + 0.9 * zi**2)


def test_tapped_delay_finds_an_fir_it_can_represent():
    """P1 = -S G with G an FIR of 3 taps: the 5-tap basis's optimum is G's taps, cost ~ 0."""
    g = np.array([0.5, -0.3, 0.2])
    kw = dict(n_ref=1, n_sens=1, n_act=1, basis="tapped_delay", fir_taps=5)

    def P1(f):
        zi = np.exp(-2j * np.pi * f * DT)
        return -_siso_s(f) * sum(c * zi**k for k, c in enumerate(g))

    r = wiener_weights(kw, P1=P1, S=_siso_s, dt=DT, n_freq=4096)
    assert np.allclose(r.w, [*g, 0.0, 0.0], atol=1e-9)
    assert r.cost_min < 1e-12 * r.J0 and r.attenuation_db > 100
    doubled = wiener_weights(kw, P1=P1, S=_siso_s, dt=DT, n_freq=4096, cost=[[2.0]])  # E = 2: J times 4
    assert np.allclose(doubled.w, r.w, atol=1e-9) and doubled.J0 == pytest.approx(4 * r.J0, rel=1e-12)
    with pytest.raises(ValueError, match=r"S must be a frequency response of shape \(1, 1, 4096\)"):
        wiener_weights(kw, P1=P1, S=np.ones((2, 1, 4096)), dt=DT, n_freq=4096)


@pytest.mark.parametrize("Phi", [None, "colored"])
def test_laguerre_finds_one_of_its_functions(Phi):
    """P1 = -S L_3 (the third Laguerre function): w = e_3 whatever the spectrum of a0."""
    p = 0.7
    kw = dict(n_ref=1, n_sens=1, n_act=1, basis="laguerre", laguerre_pole=p, laguerre_order=5)
    f = (np.arange(8192) + 0.5) / 8192 * FS / 2
    L3 = basis_freqresp(kw, f, DT).psi[2, 0]
    zi = np.exp(-2j * np.pi * f * DT)
    Phi_a0 = None if Phi is None else (np.abs(1 / (1 - 0.8 * zi)) ** 2)[None, None]
    r = wiener_weights(kw, P1=-_siso_s(f) * L3, S=_siso_s(f), Phi_a0=Phi_a0, dt=DT, freq_hz=f)
    assert np.allclose(r.w, [0, 0, 1, 0, 0], atol=1e-9)
    assert r.cost_min < 1e-12 * r.J0


# -- the time domain: the core's closed loop on a plant built in real modal form -------------

def _rot(radius, f_hz):
    th = 2 * np.pi * f_hz * DT
    return radius * np.array([[np.cos(th), np.sin(th)], [-np.sin(th), np.cos(th)]])


# P1: a real pole and a lightly damped mode, with a direct term the delayed secondary path
# cannot cancel; P2: one mode, one sample of delay (D_u = 0). Neither is representable.
PLANT = dict(
    plant_a=np.block([[np.array([[0.9]]), np.zeros((1, 4))],
                      [np.zeros((2, 1)), _rot(0.97, 60.0), np.zeros((2, 2))],
                      [np.zeros((2, 3)), _rot(0.95, 25.0)]]),
    plant_b=np.array([[1.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 1.0]]),
    plant_c=np.array([[0.3, 0.2, -0.1, 0.4, 0.2]]),
    plant_d=np.array([[0.5, 0.0]]),
)


def _plant_paths(f):
    P = modal_freqresp(StateSpace(PLANT["plant_a"], PLANT["plant_b"], PLANT["plant_c"], PLANT["plant_d"],
                                  DT, "direct"), f)
    return P[:, :1], P[:, 1:]


def _p2_sos():
    A, B = PLANT["plant_a"][3:, 3:], PLANT["plant_b"][3:, 1:]
    b, a = signal.ss2tf(A, B, PLANT["plant_c"][:, 3:], [[0.0]])
    b = b[0] * (np.abs(b[0]) > 1e-12)  # b[0] is D = 0 exactly: the delay z^-1 stays in the section
    return np.concatenate([b, a])[None]


LAG = dict(n_ref=1, n_sens=1, n_act=1, basis="laguerre", laguerre_pole=0.9, laguerre_order=8)
FB_SOS = np.array([[0.05, 0.0, 0.0, 1.0, -0.5, 0.0]])  # C_FB = 0.05 / (1 - 0.5 z^-1)


@pytest.mark.parametrize("feedback", [False, True])
def test_frozen_optimum_costs_what_is_predicted(feedback):
    """The core's closed loop, weights frozen at the optimum, white a0: the mean a1^2 is the
    predicted J(w) (5 %, statistical), at the optimum and half way to it."""
    fb = dict(fb_sos=FB_SOS, fb_gain=[[1.0]]) if feedback else {}

    def paths(f):
        P1, P2 = _plant_paths(f)
        C = signal.sosfreqz(FB_SOS, worN=2 * np.pi * f * DT)[1] if feedback else 0.0
        return P1 / (1 + P2 * C), P2 / (1 + P2 * C)

    r = wiener_weights(LAG, P1=lambda f: paths(f)[0], S=lambda f: paths(f)[1], dt=DT)
    assert 1.0 < r.attenuation_db < 60.0  # a structure that does not cancel everything
    a0 = np.random.default_rng(5).standard_normal((1, 400_000))
    for w in (r.w, 0.5 * r.w):
        c = _core.SelfTuningController(**LAG, **fb, update="fxlms", sec_sos=_p2_sos()[None, None],
                                       mu_bar=0.01, eps=1e-6, w0=w)
        c.freeze()
        J = _core.ClosedLoop(controller=c, **PLANT).run(a0, decimate=0)["J"][2000:]
        assert np.mean(J) == pytest.approx(r.cost(w), rel=0.05)
    assert r.cost(0.5 * r.w) > 1.3 * r.cost_min  # the two points are told apart


def test_fxlms_tunes_to_within_1_db_of_the_optimum():
    r = wiener_weights(LAG, P1=lambda f: _plant_paths(f)[0], S=lambda f: _plant_paths(f)[1], dt=DT)
    c = _core.SelfTuningController(**LAG, update="fxlms", sec_sos=_p2_sos()[None, None], mu_bar=0.005, eps=1e-6)
    a0 = np.random.default_rng(6).standard_normal((1, 400_000))
    out = _core.ClosedLoop(controller=c, **PLANT).run(a0, decimate=0)
    J_end = np.mean(out["J"][-100_000:])
    assert abs(10 * np.log10(J_end / r.cost_min)) < 1.0, (J_end, r.cost_min)
    assert 10 * np.log10(r.cost(out["w_final"]) / r.cost_min) < 1.0


def test_colored_correlated_reference_costs_what_is_predicted():
    """Two reference channels, a0 = M(q) v with v white and M coupling them through a delay
    (a complex cross-spectrum): Phi_a0 = M M^H, checked against the core's loop."""
    plant = dict(PLANT, plant_b=np.array([[1.0, 0.0, 0.0], [0.0, 0.5, 0.0], [0.5, 1.0, 0.0], [0.0, 0.0, 0.0],
                                          [0.0, 0.0, 1.0]]),
                 plant_d=np.array([[0.5, -0.2, 0.0]]))
    sys = StateSpace(plant["plant_a"], plant["plant_b"], plant["plant_c"], plant["plant_d"], DT, "direct")
    kw = dict(n_ref=2, n_sens=1, n_act=1, basis="tapped_delay", fir_taps=4)

    def M(f):
        zi = np.exp(-2j * np.pi * f * DT)
        return np.array([[1 / (1 - 0.8 * zi), 0 * zi], [0.7 * zi**2, 0 * zi + 1]])

    def Phi(f):
        m = np.moveaxis(M(f), -1, 0)
        return np.moveaxis(m @ np.conj(np.swapaxes(m, 1, 2)), 0, -1)

    r = wiener_weights(kw, P1=lambda f: modal_freqresp(sys, f)[:, :2], S=lambda f: modal_freqresp(sys, f)[:, 2:],
                       Phi_a0=Phi, dt=DT)
    v = np.random.default_rng(7).standard_normal((2, 400_000))
    a0 = np.vstack([signal.lfilter([1.0], [1.0, -0.8], v[0]), 0.7 * np.concatenate([[0.0, 0.0], v[0, :-2]]) + v[1]])
    for w in (r.w, 0.5 * r.w):
        c = _core.SelfTuningController(**kw, update="fxlms", sec_sos=_p2_sos()[None, None], mu_bar=0.01, eps=1e-6,
                                       w0=w)
        c.freeze()
        J = _core.ClosedLoop(controller=c, **plant).run(a0, decimate=0)["J"][2000:]
        assert np.mean(J) == pytest.approx(r.cost(w), rel=0.05)
    assert r.cost(0.5 * r.w) > 1.3 * r.cost_min


@pytest.mark.parametrize("update, cost", [("fxlms", "plant"), ("hybrid", "felms")])
def test_sensor_noise_in_the_cost_matches_a_simulated_frozen_run(update, cost):
    """Reference noise n0 (enters the regressor) and error-sensor noise n1 (fed back through
    a static feedback gain, so Sn = 1 / (1 + g P2)): the predicted E[e^T e] for frozen weights
    against the mean J of a long closed-loop run of the core with those noises, at w = 0 and
    at the noisy optimum; and n0 moves the optimum (it regularizes) while n1 only adds."""
    from hardmount.plant_forms import as_state_space, discrete_tf, to_modal
    from hardmount.selftuning.general import design_general, general_closed_loop

    fs, g = 1000.0, 0.1
    P2 = as_state_space(discrete_tf(np.poly([2.0, 0.4]), np.poly([0.8, -0.3]), dt=1 / fs, delay=1))
    P1o = as_state_space(discrete_tf([0.5, 0.2], np.poly([0.9, 0.4]), dt=1 / fs, delay=2))
    d = design_general(P2, update=update, fs=fs, basis=hm.TappedDelay(taps=6), mu_bar=0.1,
                       feedback=(np.array([[1.0, 0, 0, 1, 0, 0]]), np.array([[g]])))
    kw = d.kernel_arguments()
    p1m, p2m = to_modal(P1o), to_modal(P2)
    n1s, n2s = p1m.n_states, p2m.n_states
    plant = StateSpace(np.block([[p1m.A, np.zeros((n1s, n2s))], [np.zeros((n2s, n1s)), p2m.A]]),
                       np.block([[p1m.B, np.zeros((n1s, 1))], [np.zeros((n2s, 1)), p2m.B]]),
                       np.hstack([p1m.C, p2m.C]), np.hstack([p1m.D, p2m.D]), 1 / fs, "direct")

    def sens(f):
        return 1.0 / (1.0 + g * P2.freqresp(f))

    def p1cl(f):
        return sens(f) * P1o.freqresp(f)

    s0, s1 = 0.3**2, 0.2**2
    common = dict(P1=p1cl, S=lambda f: sens(f) * P2.freqresp(f), dt=1 / fs, cost=cost, n_freq=2**14)
    noisy = wiener_weights(kw, **common, Phi_n0=s0, Phi_n1=s1, Sn=sens)
    clean = wiener_weights(kw, **common)
    only_n1 = wiener_weights(kw, **common, Phi_n1=s1, Sn=sens)
    assert np.allclose(only_n1.w, clean.w, rtol=1e-10, atol=1e-12) and only_n1.c > clean.c
    assert np.max(np.abs(noisy.w - clean.w)) > 1e-2 * np.max(np.abs(clean.w))
    rng = np.random.default_rng(11)
    n = 400_000
    a0 = rng.standard_normal((1, n))
    n0 = np.sqrt(s0) * rng.standard_normal((1, n))
    n1 = np.sqrt(s1) * rng.standard_normal((1, n))
    for w in (np.zeros_like(noisy.w), noisy.w):
        loop = general_closed_loop(d, plant, w0=w)
        loop.freeze()
        J = np.asarray(loop.run(a0, n0=n0, n1=n1, decimate=0)["J"])[1000:]
        assert np.mean(J) == pytest.approx(noisy.cost(w), rel=0.02), (update, np.mean(J), noisy.cost(w))
    assert noisy.cost_min == pytest.approx(noisy.cost(noisy.w), rel=1e-9)
