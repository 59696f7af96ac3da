"""hardmount.design: one entry point that picks the update that works for the plant,
says which, lets the user choose, refuses what cannot work with the zeros that stop it,
and whose result simulate and export take."""
import logging

import numpy as np
import pytest

import hardmount as hm
from hardmount import _core
from hardmount.export import controller_bytes
from hardmount.selftuning.general import transmission_zeros
from test_general_design import A_HZ, FS, PLATFORM, plant_2x2, platform, secondary  # noqa: F401 (fixture)


@pytest.fixture(scope="module")
def nmp_plant():
    return platform(**{**PLATFORM, "k": PLATFORM["k"][:1]}, actuator_delay_s=1e-3)


def test_a_mechanical_model_gets_the_papers_design(flexible12, caplog):
    with caplog.at_level(logging.INFO, logger="hardmount"):
        d = hm.design(flexible12, n=1)
    ref = hm.design_self_tuning(flexible12, n=1)
    assert d.model is flexible12 and (d.update, d.basis) == ("felms", "generalized_fir")
    assert "paper" in d.picked and "paper" in caplog.text
    for k, v in ref.kernel_arguments().items():
        got = d.kernel_arguments()[k]
        assert np.array_equal(np.asarray(got, dtype=float) if got is not None else got,
                              np.asarray(v, dtype=float) if v is not None else v) or k == "deriv_sos", k


def test_each_p2hat_gets_an_a1_optimal_update(nmp_plant, plant_2x2, caplog):
    """Minimum phase or not, square or not: the default for a P2hat is an update whose fixed
    point is the a1 optimum (mfxrls where RLS fits the real-time budget), and it says why."""
    with caplog.at_level(logging.INFO, logger="hardmount"):
        mp = hm.design(secondary(plant_2x2, 2), fs=FS, a_hz=A_HZ)
        nmp = hm.design(secondary(nmp_plant, 1), fs=FS, a_hz=A_HZ)
        wide = hm.design(hm.StateSpace(*(np.array(x) for x in ([[0.5]], [[1.0, 0.5]], [[1.0]], [[1.0, 0.0]])),
                                       dt=1 / FS, method="direct"), basis=hm.TappedDelay(taps=3))
    assert mp.update == nmp.update == wide.update == "mfxrls"
    assert "a1 optimum" in nmp.picked and "a1 optimum" in caplog.text
    # no basis given and no disturbance: a tapped-delay line past P2hat's delay, said so
    assert mp.basis == "tapped_delay" and "give disturbance=" in mp.picked
    assert wide.basis == "tapped_delay" and wide.n_weights == 2 * 3 and "as asked" in wide.picked


def test_the_basis_comes_from_the_disturbance(nmp_plant):
    """With P1 the basis is the shortest tapped-delay line within 0.5 dB of the best a1
    Wiener attenuation tried, and the design carries that attenuation."""
    P2, n = secondary(nmp_plant, 1), 1
    P1 = hm.StateSpace(nmp_plant.A, nmp_plant.B[:, :n], nmp_plant.C, nmp_plant.D[:, :n])
    d = hm.design(P2, fs=FS, disturbance=P1)
    assert d.update == "mfxrls" and d.a1_wiener_db is not None and "shortest within 0.5 dB" in d.picked
    best = hm.design(P2, fs=FS, update="mfxrls", basis=hm.TappedDelay(taps=512))
    from hardmount.selftuning.entry import _a1_attenuation, _disturbance_response
    top = _a1_attenuation(best, _disturbance_response(P1, best))
    assert d.a1_wiener_db >= top - 0.5 - 1e-9 and d.n_weights <= 512
    # a disturbance the references cannot see ahead of a1: refused in one line
    lagging = hm.StateSpace(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[0.0]])
    with pytest.raises(ValueError, match="^no structure tried takes even 0.5 dB off a1"):
        hm.design(P2, fs=FS, disturbance=lagging)


def test_the_user_chooses_and_a_refusal_names_the_zeros(nmp_plant, flexible12):
    P2 = secondary(nmp_plant, 1)
    fx = hm.design(P2, fs=FS, update="fxlms", basis=hm.Laguerre(pole=0.99, order=4))
    assert (fx.update, fx.basis, fx.n_weights) == ("fxlms", "laguerre", 4)
    with pytest.raises(ValueError, match=r"^update='felms' .*\|z\| = 3\): use update='hybrid'.*'fxlms'$"):
        hm.design(P2, fs=FS, update="felms")
    with pytest.raises(ValueError, match=r"^update='hybrid' cannot factor.*z = 1 .*x\d+: use update='fxlms'"):
        hm.design(flexible12, n=1, update="hybrid")
    with pytest.raises(ValueError, match="update must be one of"):
        hm.design(P2, fs=FS, update="lms")
    with pytest.raises(ValueError, match="basis='tapped_delay' needs fir_taps"):
        hm.design(P2, fs=FS, basis="tapped_delay")
    with pytest.raises(ValueError, match="continuous P2hat needs fs="):
        hm.design(P2)


def test_simulate_and_export_take_the_result(nmp_plant, tmp_path):
    d = hm.design(secondary(nmp_plant, 1), fs=FS, a_hz=A_HZ)
    res = hm.simulate(d, 2.0, plant=nmp_plant, decimate=100)
    assert res.w_final.size == d.n_weights and res.w_star is None and np.all(np.isfinite(res.J))
    with pytest.raises(ValueError, match="give plant="):
        hm.simulate(d, 1.0)
    back = _core.controller_from_bytes(controller_bytes(d))
    assert back.update == "mfxrls" and back.n_regressor == d.n_weights


def test_a_python_control_system_at_dt_1_is_designed_for_as_discrete():
    """control's dt = 1 compares equal to True: the plant with its pole at z = -0.5 became
    one at s = -0.5, and design() designed for another plant."""
    control = pytest.importorskip("control")
    d = hm.design(control.ss(control.tf([1.0], [1.0, 0.5], 1)), update="fxlms", basis=hm.TappedDelay(taps=4))
    assert d.fs == 1.0 and d.p2hat.dt == 1.0 and np.allclose(d.p2hat.poles(), [-0.5])
    with pytest.raises(ValueError, match=r"dt=True.*fs= \(Hz\) to hm.design"):
        hm.design(control.tf([1.0], [1.0, 0.5], True), update="fxlms", basis=hm.TappedDelay(taps=4))


@pytest.mark.parametrize("kw, match", [
    (dict(plant="delay"), r"delay = 1000000000 samples is above the limit of 65536"),
    (dict(plant="long"), r"p2hat's delay of 400 samples is above the limit of 24 the design takes"),
    (dict(n=10**6), r"n = 1000000 lags .* above the limit of 64"),
    (dict(fs=float("nan")), r"fs must be the sample rate in Hz, a positive number, got nan"),
])
def test_design_refuses_sizes_it_cannot_build_at_once(kw, match):
    plant = kw.pop("plant", "short")
    with pytest.raises(ValueError, match=match):
        delay = {"delay": 10**9, "long": 400, "short": 2}[plant]
        hm.design(hm.discrete_tf([1.0], [1.0, -0.5], dt=1 / FS, delay=delay), **kw)


def test_the_papers_path_checks_the_integrator_order_too(flexible12):
    with pytest.raises(ValueError, match=r"n = 1000000 lags"):
        hm.design(flexible12, n=10**6)


def _spans_by_powers(P):
    """(delay, length) of the impulse response, by powers of A in a plain NumPy loop."""
    X, h = P.B.copy(), [float(np.max(np.abs(P.D))) if P.D.size else 0.0]
    for _ in range(65535):
        h.append(float(np.max(np.abs(P.C @ X))) if X.size else 0.0)
        if len(h) > 64 and max(h[-64:]) < 1e-6 * max(h):
            break
        X = P.A @ X
    h = np.array(h)
    above = np.flatnonzero(h > 0.01 * np.max(h)) if np.max(h) > 0 else np.array([0])
    return int(above[0]), int(above[-1]) + 1


def test_impulse_spans_run_in_the_core_and_agree_with_powers_of_a():
    """The default basis length comes from P2hat's impulse response, which for a 0.1 % mode
    rings for 30 000 samples (at 6.4 kHz): run in the core, as a loop over powers of A gives it."""
    from hardmount.selftuning.entry import _impulse_spans
    from hardmount.selftuning.general import _discrete_p2

    def mode(fs, f, zeta):
        s = -zeta * 2 * np.pi * f + 1j * 2 * np.pi * f * np.sqrt(1 - zeta * zeta)
        return np.poly([np.exp(s / fs), np.exp(np.conj(s) / fs)]).real

    cases = [hm.discrete_tf([0.01, 0.02, -0.005], np.convolve(mode(fs, 100, z), mode(fs, 31, 0.02)), dt=1 / fs,
                            delay=d) for fs, z, d in ((800.0, 0.02, 1), (6400.0, 0.01, 5), (2000.0, 0.05, 0))]
    cases.append(hm.discrete_tf_matrix([[[0.01, 0.02], [0.003]], [[0.001], [0.02, -0.01]]],
                                       [[mode(2000.0, 40, 0.01)] * 2] * 2, dt=1 / 2000.0, delay=[[1, 2], [3, 1]]))
    for tf in cases:
        P = _discrete_p2(tf, tf.dt, "bilinear")
        assert _impulse_spans(P, chunk=1000) == _spans_by_powers(P)
    assert _impulse_spans(P) == _spans_by_powers(P)
