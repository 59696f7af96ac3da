import numpy as np
import pytest

import hardmount as hm
from conftest import A_HZ, A_PAPER, rel_err

FS = 6400.0


def _identity_error(model, n, feedback, freq):
    """F (I + P2 C_FB)^-1 P2 against N H^-1 I (eq. 31 with footnote 2, P2hat = P2)."""
    w = hm.WeakIntegrator(A_HZ, n)
    F = hm.error_filter(model, w, feedback=feedback)
    P2 = hm.secondary_path_ss(model)
    PS = (hm.process_sensitivity(P2, feedback, freq).response if feedback is not None
          else P2.freqresp(freq))
    s = 2j * np.pi * freq
    target = (hm.noise_shaping_filter(A_HZ).evaluate(s) / w.H(s)) * np.eye(model.n_platform)[:, :, None]
    return rel_err(np.einsum("ijf,jkf->ikf", F.freqresp(freq), PS), target)


@pytest.mark.parametrize("n", [1, 3, 5])
@pytest.mark.parametrize("model_name", ["flexible12", "rigid6"])
def test_error_filter_inverts_process_sensitivity(request, model_name, n, freq_0p1_3k):
    model = request.getfixturevalue(model_name)
    fb = hm.SkyhookFeedback.for_model(model)
    assert _identity_error(model, n, fb, freq_0p1_3k) < 1e-9


def test_error_filter_open_loop(flexible12, freq_0p1_3k):
    assert _identity_error(flexible12, 5, None, freq_0p1_3k) < 1e-9


def test_error_filter_general_feedback(flexible12, freq_0p1_3k):
    """C_FB may be any proper state space (here: the skyhook as a plain StateSpace)."""
    fb_ss = hm.SkyhookFeedback.for_model(flexible12, kv=800.0).ss()
    assert _identity_error(flexible12, 3, fb_ss, freq_0p1_3k) < 1e-9


def test_error_filter_has_no_pole_at_origin(flexible12):
    """The s^2 of P2 cancels symbolically: the slowest pole is the skyhook's wi = 1 rad/s."""
    fb = hm.SkyhookFeedback.for_model(flexible12)
    F = hm.error_filter(flexible12, hm.WeakIntegrator(A_HZ, 5), feedback=fb)
    assert np.min(np.abs(F.poles())) == pytest.approx(1.0, rel=1e-9)
    assert np.all(F.poles().real < 0)
    # strictly proper (Remark 1): e(k) does not depend on a1(k) directly
    assert all(np.all(q.D == 0) for q in F.derivative_filters)


def test_assembled_realization_matches_blocks(flexible12):
    fb = hm.SkyhookFeedback.for_model(flexible12)
    F = hm.error_filter(flexible12, hm.WeakIntegrator(A_HZ, 3), feedback=fb)
    f = hm.log_frequencies(1.0, 3000.0, 60)  # above 1 Hz the dense solve keeps its digits
    assert rel_err(F.ss().freqresp(f), F.freqresp(f)) < 1e-6
    assert F.ss().n_states == F.n_states


@pytest.mark.parametrize("method", ["zoh", "bilinear"])
def test_discrete_error_filter_is_stable_and_does_not_drift(flexible12, method):
    """60 s of white noise at 6400 Hz: the output statistics stay put (no pole at z = 1)."""
    fb = hm.SkyhookFeedback.for_model(flexible12)
    Fd = hm.error_filter(flexible12, hm.WeakIntegrator(A_HZ, 5), feedback=fb).discretize(1 / FS, method)
    assert Fd.is_stable() and Fd.method == method and Fd.dt == 1 / FS
    assert np.max(np.abs(Fd.poles())) < np.exp(-0.9 / FS)  # slowest pole: wi = 1 rad/s
    rng = np.random.default_rng(7)
    e = Fd.apply(rng.standard_normal((6, int(60 * FS))))
    assert np.all(np.isfinite(e))
    win = int(10 * FS)
    rms = [np.sqrt(np.mean(e[:, k:k + win] ** 2, axis=1)) for k in range(0, e.shape[1], win)]
    ratio = rms[-1] / rms[1]
    assert np.all((ratio > 0.8) & (ratio < 1.25))
    # a random walk would put the mean of the last window far from zero
    assert np.all(np.abs(e[:, -win:].mean(axis=1)) < 0.02 * rms[-1])


def test_bilinear_error_filter_preserves_products(flexible12):
    """With bilinear everywhere F_d S_d P2_d = (N H^-1)_d: eq. (31) holds in discrete time too."""
    T = 1 / FS
    fb = hm.SkyhookFeedback.for_model(flexible12)
    w = hm.WeakIntegrator(A_HZ, 5)
    Fd = hm.error_filter(flexible12, w, feedback=fb).discretize(T, "bilinear")
    f = hm.log_frequencies(1.0, 1000.0, 40)
    warped = np.tan(np.pi * f * T) / (np.pi * T)
    P2 = hm.secondary_path_ss(flexible12)
    PS = hm.process_sensitivity(P2, fb, warped).response
    s = 2j * np.pi * warped
    target = (hm.noise_shaping_filter(A_HZ).evaluate(s) / w.H(s)) * np.eye(6)[:, :, None]
    assert rel_err(np.einsum("ijf,jkf->ikf", Fd.freqresp(f), PS), target) < 1e-6


def test_noise_shaping_must_cancel_double_zero(flexible12):
    w = hm.WeakIntegrator(A_HZ, 3)
    N1 = hm.Zpk([0.0], [-60.0, -1000.0, -1000.0], 1e6)
    with pytest.raises(ValueError, match="at least two zeros at s = 0"):
        hm.error_filter(flexible12, w, noise_shaping=N1)
    N_fast = hm.Zpk([0.0, 0.0], [-60.0, -60.0], 1.0)  # relative degree 0
    with pytest.raises(ValueError, match="strictly proper"):
        hm.error_filter(flexible12, w, noise_shaping=N_fast)


def test_refuses_undamped_internal_modes(flexible12):
    """Remark 1: clamped internal modes without damping put zeros of P2hat on the imaginary axis."""
    D = flexible12.D.copy()
    D[6:, :] = 0.0
    D[:, 6:] = 0.0
    undamped = flexible12.with_matrices(D=D)
    with pytest.raises(hm.RemarkOneError, match="minimum-phase"):
        hm.error_filter(undamped, hm.WeakIntegrator(A_HZ, 3))


def test_refuses_non_mechanical_plant(flexible12):
    with pytest.raises(TypeError, match="MechanicalModel"):
        hm.error_filter(hm.secondary_path_ss(flexible12), hm.WeakIntegrator(A_HZ, 3))


def test_feedback_shape_checked(flexible12):
    bad = hm.StateSpace(np.zeros((0, 0)), np.zeros((0, 3)), np.zeros((6, 0)), np.zeros((6, 3)))
    with pytest.raises(ValueError, match="feedback must map 6"):
        hm.error_filter(flexible12, hm.WeakIntegrator(A_HZ, 3), feedback=bad)


def test_apply_checks_input(flexible12):
    F = hm.error_filter(flexible12, hm.WeakIntegrator(A_HZ, 1))
    with pytest.raises(ValueError, match="discrete"):
        F.apply(np.zeros((6, 10)))
    with pytest.raises(ValueError, match=r"\(6, N\)"):
        F.discretize(1 / FS).apply(np.zeros((5, 10)))
