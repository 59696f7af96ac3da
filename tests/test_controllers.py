import numpy as np
import pytest

import hardmount as hm
from conftest import A_HZ, A_PAPER, rel_err


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8])
@pytest.mark.parametrize("a", [0.5, A_PAPER, 300.0])
def test_weak_integrator_realizations(a, n, freq_0p1_3k):
    """eqs. (16)-(17): L = (a/(s+a))^n, H = (1 - L)/s, from the realization and the formulas."""
    w = hm.WeakIntegrator(a / (2 * np.pi), n)  # a in rad/s here, the constructor takes Hz
    assert w.a == pytest.approx(a, rel=1e-15)
    s = 2j * np.pi * freq_0p1_3k
    L = (a / (s + a)) ** n
    assert rel_err(w.L_ss().freqresp(freq_0p1_3k)[0, 0], L) < 1e-12
    # (1 - L)/s evaluated where it does not cancel, the chain form everywhere
    far = np.abs(L) < 0.5
    assert rel_err(w.H(s)[far], ((1 - L) / s)[far]) < 1e-12
    assert rel_err(w.H_ss().freqresp(freq_0p1_3k)[0, 0], w.H(s)) < 1e-12
    assert rel_err(w.H_zpk().evaluate(s), w.H(s)) < 1e-9
    assert np.isclose(w.H_ss().dcgain()[0, 0], n / a, rtol=1e-12)  # eq. (22)
    assert np.all(w.H_inverse_poles().real < 0)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "3"])
def test_weak_integrator_rejects_bad_order(bad):
    with pytest.raises(ValueError, match="n must be an integer >= 1"):
        hm.WeakIntegrator(A_HZ, bad)


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, np.inf])
def test_weak_integrator_rejects_bad_cutoff(bad):
    with pytest.raises(ValueError, match="a_hz must be a positive"):
        hm.WeakIntegrator(bad, 3)


def test_skyhook(flexible12, freq_0p1_3k):
    """eq. (5): kv wi/(s + wi) R1^-1."""
    fb = hm.SkyhookFeedback.for_model(flexible12)
    s = 2j * np.pi * freq_0p1_3k
    expected = (2000.0 * 1.0 / (s + 1.0)) * np.linalg.inv(flexible12.R1)[:, :, None]
    assert rel_err(fb.freqresp(freq_0p1_3k), expected) < 1e-12
    assert rel_err(fb.ss().freqresp(freq_0p1_3k), expected) < 1e-10
    with pytest.raises(ValueError, match="kv must be"):
        hm.SkyhookFeedback(flexible12.R1, kv=-1.0)
    assert fb.wi == pytest.approx(1.0, rel=1e-15)  # wi_hz defaults to the paper's 1 rad/s
    assert repr(fb) == "SkyhookFeedback(kv=2000, wi_hz=0.1592, 6 sensors)"


def test_wiener_parameters(flexible12):
    """eq. (14): Dbar = B^-1 D0, Kbar = B^-1 K0, and C_FF,opt = -P2^-1 P1 exactly."""
    w = hm.WienerFeedforward.for_model(flexible12)
    assert np.allclose(flexible12.B @ w.Dbar, flexible12.D0)
    assert np.allclose(flexible12.B @ w.Kbar, flexible12.K0)
    f = np.array([0.3, 3.0, 30.0, 300.0])
    P1 = hm.primary_path_direct(flexible12, f)
    P2 = hm.secondary_path_direct(flexible12, f)
    minus_P2inv_P1 = -np.moveaxis(np.linalg.solve(np.moveaxis(P2, -1, 0), np.moveaxis(P1, -1, 0)), 0, -1)
    assert rel_err(w.freqresp(f), minus_P2inv_P1) < 1e-8


@pytest.mark.parametrize("n", [1, 3, 5])
def test_approximate_feedforward(flexible12, freq_0p1_3k, n):
    """eq. (15) from formula and realization; static gain (21); convergence to Wiener beyond a."""
    ff = hm.ApproximateFeedforward.for_model(flexible12, A_HZ, n)
    assert rel_err(ff.ss().freqresp(freq_0p1_3k), ff.freqresp(freq_0p1_3k)) < 1e-9
    Kbar = hm.WienerFeedforward.for_model(flexible12).Kbar
    assert np.allclose(ff.static_gain(), -((n / A_PAPER) ** 2) * Kbar)
    assert rel_err(ff.ss().dcgain(), ff.static_gain()) < 1e-10
    f_high = np.array([200.0])
    wiener = hm.WienerFeedforward.for_model(flexible12).freqresp(f_high)
    assert rel_err(ff.freqresp(f_high), wiener) < 2.5 * n * A_PAPER / (2 * np.pi * 200.0)


def test_parameter_error_scales_parameters(flexible12):
    f = np.array([1.0, 10.0])
    ff = hm.ApproximateFeedforward.for_model(flexible12, A_HZ, 5)
    ff_err = hm.ApproximateFeedforward.for_model(flexible12, A_HZ, 5, rel_error=-0.1)
    assert np.allclose(ff_err.freqresp(f), 0.9 * ff.freqresp(f))
    with pytest.raises(ValueError, match="rel_error"):
        hm.ApproximateFeedforward.for_model(flexible12, A_HZ, 5, rel_error=-1.0)


def test_sensor_conditioning_filter():
    """Sec. 4.2.2: 2nd-order 0.1 Hz high-pass times 3 kHz low-pass, damping 0.7."""
    sf = hm.sensor_conditioning_filter()
    f = np.array([0.1, 30.0, 3000.0])
    mag = np.abs(sf.ss().freqresp(f)[0, 0])
    assert np.allclose(mag[[0, 2]], 1 / (2 * 0.7), rtol=1e-3)  # |H(j w_c)| = 1/(2 zeta)
    assert np.isclose(mag[1], 1.0, atol=1e-3)
    with pytest.raises(ValueError, match="below"):
        hm.sensor_conditioning_filter(f_highpass=5000.0)


def test_noise_shaping_filter():
    """eq. (48): (s/(s + 5a))^5 (1000/(s + 1000))^2."""
    N = hm.noise_shaping_filter(A_HZ)
    s = 2j * np.pi * np.array([0.5, 10.0, 500.0])
    expected = (s / (s + 5 * A_PAPER)) ** 5 * (1000 / (s + 1000)) ** 2
    assert rel_err(N.evaluate(s), expected) < 1e-12
    assert N.zeros_at_origin() == 5 and N.relative_degree == 2
