"""design_general: the self-tuning controller for a P2hat that is not a MechanicalModel.

The filters are checked against the continuous pieces evaluated at the bilinear map's
warped frequency (an independent form: no discrete realization is involved), and the
closed loop runs in the core around example plants made here.

The 2x2 example is a rigid platform (heave, pitch) on two stiff mounts with actuators at
the mounts. Its error signal blends each axis's absolute acceleration with the relative
motion across the mounts below a corner f_b, a1 = q'' + a0 + 2 zeta_b w_b q' + w_b^2 q
(q the motion relative to the floor), so that P2hat = (s^2 + 2 zeta_b w_b s + w_b^2) G B
is biproper and minimum phase. (The platform's plain acceleration has P2hat = s^2 G B,
whose double zero at s = 0 the general inversion cannot take; the MechanicalModel path of
design_self_tuning cancels it symbolically.)
"""
import dataclasses

import numpy as np
import pytest

import hardmount as hm
from hardmount import _core
from hardmount.controllers import SkyhookFeedback
from hardmount.examples.any_plant import platform as shipped_platform
from hardmount.lti import StateSpace, Zpk
from hardmount.plant_forms import discrete_tf
from hardmount.selftuning.general import design_general, general_closed_loop

FS = 2000.0
A_HZ = 0.5  # weak integrator corner; the blend corners lie below it
PLATFORM = dict(m=20.0, J=1.2, k=(1e6, 1.5e6), l=(-0.4, 0.6), zeta=0.05, blend_hz=(0.2, 0.3))


def platform(m, J, k, l, zeta, blend_hz, actuator_delay_s=0.0):
    """The shipped example's platform (hardmount.examples.any_plant.platform: heave and pitch on
    two mounts, or heave on one), every actuator lagging by the same Pade delay when given."""
    return shipped_platform(m, J, k, l, zeta, blend_hz, [actuator_delay_s] * len(k) if actuator_delay_s else None)


def secondary(plant: StateSpace, n_ref: int) -> StateSpace:
    return StateSpace(plant.A, plant.B[:, n_ref:], plant.C, plant.D[:, n_ref:])


def warped(freq_hz):
    """s at which a continuous system equals its bilinear discretization at freq_hz."""
    return 2j * FS * np.tan(np.pi * np.asarray(freq_hz) / FS)


def cont_at(sys: StateSpace, s):
    return sys.evaluate(s)


def rel_miss(got, want):
    scale = np.max(np.abs(want), axis=(0, 1))
    return float(np.max(np.max(np.abs(got - want), axis=(0, 1)) / scale))


def sos_at(sos, f):
    from hardmount.discrete import sos_freqresp

    return sos_freqresp(np.asarray(sos), f, 1 / FS)


@pytest.fixture(scope="module")
def plant_2x2():
    return platform(**PLATFORM)


SKYHOOK = SkyhookFeedback(np.eye(2), kv=2000.0)
F_CHECK = np.linspace(0.05, FS / 2 - 1.0, 333)  # a grid of its own, not the design's


@pytest.mark.parametrize("feedback", [None, SKYHOOK], ids=["open loop", "skyhook"])
def test_felms_error_filter_inverts_the_closed_loop_secondary_path(plant_2x2, feedback):
    P2 = secondary(plant_2x2, 2)
    d = design_general(P2, update="felms", fs=FS, a_hz=A_HZ, feedback=feedback)
    kw = d.kernel_arguments()
    assert kw["basis"] == "generalized_fir" and len(kw["deriv_sos"]) == 1
    mix = StateSpace(kw["mix_a"], kw["mix_b"], kw["mix_c"], kw["mix_d"], 1 / FS, "direct")
    F = mix.freqresp(F_CHECK) * sos_at(kw["deriv_sos"][0], F_CHECK)
    s = warped(F_CHECK)
    P = np.moveaxis(cont_at(P2, s), -1, 0)
    C = np.zeros((F_CHECK.size, 2, 2)) if feedback is None else np.moveaxis(
        feedback.scalar().evaluate(s)[None, None, :] * feedback.gain_matrix[:, :, None], -1, 0)
    P2cl = np.moveaxis(np.linalg.solve(np.eye(2) + P @ C, P), 0, -1)
    NHinv = d.noise_shaping.evaluate(s) / d.weak_integrator.H(s)
    assert rel_miss(np.einsum("ijf,jkf->ikf", F, P2cl), NHinv * np.eye(2)[:, :, None]) < 1e-8
    assert d.check_frequency() < 1e-8
    controller = _core.SelfTuningController(**kw, fs=FS)
    assert controller.update == "felms" and controller.n_regressor == 4


def test_fxlms_secondary_path_is_p2cl_times_h(plant_2x2):
    P2 = secondary(plant_2x2, 2)
    d = design_general(P2, update="fxlms", fs=FS, a_hz=A_HZ, feedback=SKYHOOK)
    sec = d.kernel_arguments()["sec_sos"]
    assert sec.shape[:2] == (2, 2) and sec.shape[3] == 6
    S = np.array([[sos_at(sec[i, j], F_CHECK) for j in range(2)] for i in range(2)])
    s = warped(F_CHECK)
    P = np.moveaxis(cont_at(P2, s), -1, 0)
    C = np.moveaxis(SKYHOOK.scalar().evaluate(s)[None, None, :] * np.eye(2)[:, :, None], -1, 0)
    P2cl = np.moveaxis(np.linalg.solve(np.eye(2) + P @ C, P), 0, -1)
    assert rel_miss(S, P2cl * d.weak_integrator.H(s)) < 1e-8
    assert _core.SelfTuningController(**d.kernel_arguments(), fs=FS).update == "fxlms"


def test_fxlms_keeps_the_delay_and_gain_of_an_identified_plant():
    p2 = discrete_tf([0.5, -0.2], [1.0, -1.2, 0.5], dt=1 / FS, delay=3)
    d = design_general(p2, update="fxlms", fs=FS, a_hz=A_HZ)
    S = sos_at(d.sec_sos[0, 0], F_CHECK)
    want = p2.freqresp(F_CHECK)[0, 0] * sos_at(d.h_sos, F_CHECK)
    assert np.max(np.abs(S - want) / np.abs(want)) < 1e-8
    with pytest.raises(ValueError, match="biproper.*fxlms"):
        design_general(p2, update="felms", fs=FS)


def test_felms_refusals_say_what_would_work(plant_2x2):
    P2 = secondary(plant_2x2, 2)
    with pytest.raises(ValueError, match="square.*2 x 1.*fxlms"):
        design_general(StateSpace(P2.A, P2.B[:, :1], P2.C, P2.D[:, :1]), update="felms", fs=FS)
    with pytest.raises(ValueError, match="biproper.*fxlms"):
        design_general(StateSpace(P2.A, P2.B, P2.C, 0 * P2.D), update="felms", fs=FS, method="zoh")
    nmp = secondary(platform(**{**PLATFORM, "k": PLATFORM["k"][:1]}, actuator_delay_s=1e-3), 1)
    with pytest.raises(ValueError, match=r"minimum phase.*\|z\| = 3.*update='fxlms'"):
        design_general(nmp, update="felms", fs=FS)
    with pytest.raises(ValueError, match="update must be one of"):
        design_general(P2, update="lms", fs=FS)


def learning_curve(design, plant, seconds, seed=0, block=2000):
    """J = a1^T a1 (the physical cost, the same for both updates): untuned mean, mean over the
    last 10 % of an adapting run, and the samples until a block mean (1 s) first lies within
    3 dB of that final J."""
    a0 = np.random.default_rng(seed).standard_normal((design.n_ref, int(seconds * FS)))
    frozen = general_closed_loop(design, plant)
    frozen.freeze()
    J0 = np.mean(np.sum(frozen.run(a0[:, :40000], record=True, decimate=0)["a1m"] ** 2, axis=0)[4000:])
    out = general_closed_loop(design, plant).run(a0, record=True, decimate=0)
    J = np.sum(out["a1m"] ** 2, axis=0)
    tail = float(np.mean(J[-J.size // 10:]))
    blocks = J[: J.size // block * block].reshape(-1, block).mean(axis=1)
    reached = np.flatnonzero(blocks <= 10 ** 0.3 * tail)
    assert out["faults_latched"] & _core.FAULT_FLAGS["DIVERGED"] == 0
    return J0, tail, int((reached[0] + 1) * block)


def test_felms_and_fxlms_tune_the_2x2_platform_and_felms_is_faster(plant_2x2):
    """Measured (2000 Hz, white a0, seed 0): FeLMS (mu_bar 1e-3) -21.2 dB, within 3 dB of its final
    J after 38 000 samples; FxLMS needs a larger step (mu_bar 1.8; at 1e-3 it gains 0.1 dB in
    30 s, 1 dB at mu_bar 1: the filtered regressor's eigenvalue spread, which F whitens for
    FeLMS) and reaches -21.7 dB after 1 272 000 samples, 33.5 times as many."""
    P2 = secondary(plant_2x2, 2)
    fe = design_general(P2, update="felms", fs=FS, a_hz=A_HZ, mu_bar=1e-3)
    fx = design_general(P2, update="fxlms", fs=FS, a_hz=A_HZ, mu_bar=1.8)
    J0, J_fe, n_fe = learning_curve(fe, plant_2x2, 300.0)
    J0x, J_fx, n_fx = learning_curve(fx, plant_2x2, 1000.0)
    db_fe, db_fx = 10 * np.log10(J_fe / J0), 10 * np.log10(J_fx / J0x)
    print(f"\n2x2 FeLMS {db_fe:.1f} dB in {n_fe} samples; FxLMS {db_fx:.1f} dB in {n_fx} samples; "
          f"ratio {n_fx / n_fe:.1f}")
    assert db_fe <= -20.0 and db_fx <= -20.0
    assert n_fe < n_fx


def test_nonminimum_phase_plant_tunes_with_fxlms():
    """A heave mass whose actuator lags by a Pade delay of 1 ms: P2hat has a zero at z = 3.
    FeLMS is refused; FxLMS (mu_bar 1.8) reduces J, measured -10.8 dB in 300 s."""
    plant = platform(**{**PLATFORM, "k": PLATFORM["k"][:1]}, actuator_delay_s=1e-3)
    P2 = secondary(plant, 1)
    with pytest.raises(ValueError, match="minimum phase"):
        design_general(P2, update="felms", fs=FS, a_hz=A_HZ)
    d = design_general(P2, update="fxlms", fs=FS, a_hz=A_HZ, mu_bar=1.8)
    J0, tail, _ = learning_curve(d, plant, 300.0)
    print(f"\nSISO NMP FxLMS {10 * np.log10(tail / J0):.1f} dB")
    assert 10 * np.log10(tail / J0) <= -6.0


def test_closed_loop_refuses_a_plant_of_other_sizes(plant_2x2):
    d = design_general(secondary(plant_2x2, 2), update="felms", fs=FS, a_hz=A_HZ)
    with pytest.raises(ValueError, match=r"\[a0 \(2\); u \(2\)\] to a1 \(2\): 4 inputs and 2 outputs, got 3"):
        general_closed_loop(d, StateSpace(plant_2x2.A, plant_2x2.B[:, 1:], plant_2x2.C, plant_2x2.D[:, 1:]))


def test_an_unstable_feedback_loop_is_refused(plant_2x2):
    P2 = secondary(plant_2x2, 2)
    positive = (Zpk([], [-2 * np.pi], -1e3), np.eye(2))  # the skyhook's cascade with its sign flipped
    design_general(P2, update="fxlms", fs=FS, feedback=(Zpk([], [-2 * np.pi], 1e3), np.eye(2)))
    for update in ("felms", "fxlms"):
        with pytest.raises(ValueError, match=r"feedback loop around P2hat is unstable \(poles z = .*\|z\| = 1\.07"):
            design_general(P2, update=update, fs=FS, feedback=positive)


def test_any_form_of_p2hat_gives_the_same_filters(plant_2x2):
    """Continuous, discretized beforehand (bilinear) and python-control's form of one P2hat."""
    control = pytest.importorskip("control")
    P2 = secondary(plant_2x2, 2)
    ref = design_general(P2, update="felms", fs=FS, a_hz=A_HZ)
    f = np.geomspace(0.1, FS / 2, 50)
    for form in (P2.discretize(1 / FS, "bilinear"), control.ss(P2.A, P2.B, P2.C, P2.D)):
        d = design_general(form, update="felms", fs=FS, a_hz=A_HZ)
        assert rel_miss(d.error_filter_freqresp(f), ref.error_filter_freqresp(f)) < 1e-8
    with pytest.raises(ValueError, match=r"dt = 0.001 s.*1/fs = 0.0005 s"):
        design_general(P2.discretize(1e-3, "bilinear"), update="felms", fs=FS)


# -- hostile input: limits checked before anything is built -----------------------------
def _tf(delay=2):
    return discrete_tf([1.0, 0.3], [1.0, -0.5], dt=1 / FS, delay=delay)


@pytest.mark.parametrize("update", ["fxlms", "hybrid", "mfxrls"])
def test_a_delay_the_design_cannot_realize_is_refused_at_once(update):
    """A hybrid with a delay of 400 samples ran for minutes (a dense solve of 400 states per
    frequency) and missed its check anyway: refused before the states are built."""
    from hardmount.selftuning.general import MAX_DESIGN_DELAY

    with pytest.raises(ValueError, match=rf"p2hat's delay of 400 samples is above the limit of {MAX_DESIGN_DELAY}"):
        design_general(_tf(400), update=update, fs=FS, basis=hm.TappedDelay(taps=4))
    d = design_general(_tf(MAX_DESIGN_DELAY), update=update, fs=FS, basis=hm.TappedDelay(taps=4))
    assert d.check_frequency() <= 1e-8


def test_a_hybrid_on_too_many_states_is_refused():
    from hardmount.selftuning.general import MAX_HYBRID_STATES

    n = MAX_HYBRID_STATES + 1
    P = StateSpace(np.diag(np.linspace(0.1, 0.5, n)), np.ones((n, 1)), np.ones((1, n)) / n, [[1.0]], 1 / FS, "direct")
    with pytest.raises(ValueError, match=rf"p2hat has {n} states, above the limit of {MAX_HYBRID_STATES} a hybrid"):
        design_general(P, update="hybrid", fs=FS, basis=hm.TappedDelay(taps=4))


@pytest.mark.parametrize("kw, match", [
    (lambda: dict(basis=hm.TappedDelay(taps=4.5)), r"TappedDelay taps \(entry fir_taps\) must be a whole number, got 4.5"),
    (lambda: dict(basis=hm.TappedDelay(taps=0)), r"fir_taps must be a positive whole number of regressors, got 0"),
    (lambda: dict(basis=hm.TappedDelay(taps=10**9)), r"fir_taps = 1000000000 regressors is above the limit of 1024"),
    (lambda: dict(basis=hm.Laguerre(pole=0.5, order=3.5)), r"Laguerre order \(entry laguerre_order\) must be a whole"),
    (lambda: dict(basis=hm.Laguerre(pole=0.5, order=0)), r"laguerre_order must be a positive whole"),
    (lambda: dict(basis=hm.Laguerre(pole=0.5 + 0.1j, order=3)), r"Laguerre pole \(entry laguerre_pole\) must be a real"),
    (lambda: dict(basis=hm.Laguerre(pole=1.5, order=3)), r"laguerre_pole must be one real number inside the unit"),
    (lambda: dict(basis=hm.Kautz(poles=np.ones((600, 2)))), r"kautz_poles has 600 pairs, 1200 regressors, above .* 1024"),
    (lambda: dict(basis=hm.Kautz(poles=[0.5, 0.2, 0.1])), r"kautz_poles must be rows \[s, w\]"),
    (lambda: dict(n=10**6), r"n = 1000000 lags \(the weak integrator's order\) is above the limit of 64"),
    (lambda: dict(n=2.5), r"n must be a positive whole number of lags"),
    (lambda: dict(n_ref=1.5), r"n_ref must be a positive whole number of reference channels, got 1.5"),
])
def test_orders_and_lengths_are_whole_and_bounded(kw, match):
    with pytest.raises(ValueError, match=match):
        design_general(_tf(), update="fxlms", fs=FS, **kw())


def test_python_control_dt_true_takes_the_design_rate():
    control = pytest.importorskip("control")
    tf = control.tf([1.0, 0.3], [1.0, -0.5, 0.0], True)
    d = design_general(tf, update="fxlms", fs=FS, basis=hm.TappedDelay(taps=4))
    ref = design_general(_tf(1), update="fxlms", fs=FS, basis=hm.TappedDelay(taps=4))
    f = np.array([10.0, 300.0])
    assert d.p2hat.dt == 1 / FS and np.allclose(d.p2hat.freqresp(f), ref.p2hat.freqresp(f), rtol=1e-12, atol=0)


def test_filters_are_checked_against_what_double_precision_knows_of_p2cl():
    """A plant with poles near z = 1 given as a polynomial (modes at 37 and 120 Hz sampled at
    20 kHz): every realization of it misses the polynomial's own response by about 3e-7,
    measured here in extended precision, so the 1e-8 check of the realized S cannot hold.
    The design accepts S within 10 times P2cl's rounding floor (check_floor, two
    realizations compared) instead, and still refuses an S that is off by 1e-5."""
    import hardmount.selftuning.general as general

    def mode(fs, f, zeta):
        s = -zeta * 2 * np.pi * f + 1j * 2 * np.pi * f * np.sqrt(1 - zeta * zeta)
        return np.poly([np.exp(s / fs), np.exp(np.conj(s) / fs)]).real

    fs = 20000.0
    a = np.convolve(mode(fs, 120, 0.005), mode(fs, 37.2, 0.02))
    b = np.array([0.01, 0.02, -0.005, 0.004, 0.002, -0.001])
    d = hm.design(hm.discrete_tf(b, a, dt=1 / fs, delay=1))
    miss, floor = d.check_frequency(), d.check_floor()
    assert general.CHECK_TOLERANCE < miss <= general.FLOOR_FACTOR * floor
    # the floor against the truth: the polynomial evaluated in extended precision
    f = np.geomspace(0.1, fs / 2, 400)
    z = np.exp(2j * np.pi * f.astype(np.longdouble) / np.longdouble(fs)).astype(np.clongdouble)
    bl, al = b.astype(np.longdouble), a.astype(np.longdouble)
    exact = (np.polyval(bl[::-1], 1 / z) / np.polyval(al[::-1], 1 / z) / z).astype(complex)
    error = np.max(np.abs(d.p2cl_freqresp(f)[0, 0] - exact) / np.abs(exact))
    assert floor / 10 < error < 10 * floor, (floor, error)
    # a realization error is still refused: S off by 1e-5 misses by far more than the floor
    bad = dataclasses.replace(d, sec_sos=d.sec_sos * np.r_[1 + 1e-5, np.ones(5)])
    assert bad.check_frequency() > general.FLOOR_FACTOR * floor
    # at a moderate rate the floor is far below the 1e-8 the check asks for
    p2 = hm.discrete_tf(b, np.convolve(mode(2000.0, 120, 0.005), mode(2000.0, 37.2, 0.02)), dt=1 / 2000.0, delay=1)
    assert hm.design(p2).check_floor() < 1e-10
