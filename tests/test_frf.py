import io

import numpy as np
import pytest
from scipy import signal, stats

from hardmount.analysis import FrequencyResponse
from hardmount.frf import FrfEstimate, effective_averages, estimate_frf
from hardmount.signals import prbs_channels, white_noise

FS = 1000.0


def fir_2x2():
    """FIR paths g [1, a, b] with |a| + |b| < 0.6: no zeros near the unit circle, so
    |H_yi| >= 0.4 g everywhere and relative bound widths are meaningful."""
    g = np.array([[1.0, 0.6], [0.8, 1.2]])
    ab = np.array([[[0.3, -0.2], [-0.25, 0.1]], [[0.2, 0.25], [-0.3, -0.15]]])
    return np.concatenate([np.ones((2, 2, 1)), ab], axis=-1) * g[..., None]


def fir_response(h, f):
    z = np.exp(-2j * np.pi * np.outer(f, np.arange(h.shape[-1])) / FS)
    return np.einsum("oik,fk->oif", h, z)


def fir_output(h, u):
    return np.array([sum(signal.lfilter(h[o, i], 1.0, u[i]) for i in range(h.shape[1]))
                     for o in range(h.shape[0])])


def ss_3x3():
    """A stable 3x3 discrete state space (poles |p| <= 0.6) whose dynamic part is small
    next to a well-conditioned direct term, so no entry of H comes near zero."""
    rng = np.random.default_rng(11)
    n = 4
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    A = Q @ np.diag([0.6, -0.5, 0.3, 0.45]) @ Q.T
    B = 0.3 * rng.standard_normal((n, 3))
    C = 0.3 * rng.standard_normal((3, n))
    D = np.array([[1.0, 0.7, -0.8], [-0.6, 1.1, 0.75], [0.8, -0.7, 0.9]])
    return A, B, C, D


def ss_response(A, B, C, D, f):
    z = np.exp(2j * np.pi * f / FS)
    n = A.shape[0]
    return np.stack([C @ np.linalg.solve(zk * np.eye(n) - A, B) + D for zk in z], axis=-1)


def coverage(est, H_true):
    return float(np.mean(np.abs(est.H - H_true) <= est.bound))


@pytest.fixture(scope="module")
def noisy_2x2():
    rng = np.random.default_rng(1)
    h = fir_2x2()
    u = white_noise(2, 256 * 64, seed=rng)
    y = fir_output(h, u) + 0.5 * rng.standard_normal((2, u.shape[1]))
    return h, u, y


def test_spectra_match_scipy_csd(noisy_2x2):
    _, u, y = noisy_2x2
    est = estimate_frf(u, y, FS, nperseg=256)
    for o in range(2):
        for i in range(2):
            f, P = signal.csd(u[i], y[o], fs=FS, nperseg=256, noverlap=0, window="hann",
                              detrend=False)  # conj(U_i) Y_o: our Syu[o, i]
            np.testing.assert_allclose(est.freq_hz, f)
            np.testing.assert_allclose(est.Syu[o, i], P, rtol=1e-10, atol=1e-12 * np.abs(P).max())
        f, P = signal.welch(u[o], fs=FS, nperseg=256, noverlap=0, window="hann", detrend=False)
        np.testing.assert_allclose(est.Suu[o, o].real, P, rtol=1e-10)


def test_memoryless_system_is_recovered_exactly():
    rng = np.random.default_rng(2)
    G = np.array([[1.0, -2.0, 0.5], [0.3, 0.7, -1.1]])
    u = rng.standard_normal((3, 4096))
    est = estimate_frf(u, G @ u, FS, nperseg=128)
    assert est.shape == (2, 3)
    np.testing.assert_allclose(est.H, np.broadcast_to(G[..., None], est.H.shape), atol=1e-12)
    np.testing.assert_allclose(est.coherence, 1.0, atol=1e-12)
    assert est.bound.max() < 1e-5


def test_detrend_window_array_and_1d_signals():
    rng = np.random.default_rng(12)
    u = rng.standard_normal(4096)
    y = 2.0 * u + 5.0  # an offset that per-segment mean removal takes out
    est = estimate_frf(u, y, FS, nperseg=128, detrend="constant",
                       window=signal.get_window("hamming", 128))
    assert est.shape == (1, 1)
    np.testing.assert_allclose(est.H[0, 0, 1:], 2.0, rtol=1e-10)
    lin = estimate_frf(u, y + 0.01 * np.arange(4096), FS, nperseg=128, detrend="linear")
    np.testing.assert_allclose(lin.H[0, 0, 1:], 2.0, rtol=1e-10)
    with pytest.raises(ValueError, match=r"window array must have shape \(128,\)"):
        estimate_frf(u, y, FS, nperseg=128, window=np.ones(64))


def test_coverage_2x2_white_noise(noisy_2x2):
    """The true H lies inside the 95 % disc at >= 90 % of the bins: the per-element
    radius at about 95 %, the joint (Bendat & Piersol) one more often."""
    h, u, y = noisy_2x2
    joint = estimate_frf(u, y, FS, nperseg=256)
    element = estimate_frf(u, y, FS, nperseg=256, region="element")
    H = fir_response(h, joint.freq_hz)
    c_joint, c_elem = coverage(joint, H), coverage(element, H)
    assert 0.90 <= c_elem <= 0.99
    assert c_joint >= c_elem
    assert c_joint >= 0.95
    assert np.all(element.bound <= joint.bound)
    assert joint.n_averages == joint.n_segments == 64


def test_bound_is_not_trivially_wide():
    rng = np.random.default_rng(3)
    h = fir_2x2()
    u = white_noise(2, 256 * 64, seed=rng)
    y = fir_output(h, u) + 0.08 * rng.standard_normal((2, u.shape[1]))
    est = estimate_frf(u, y, FS, nperseg=256)
    H = fir_response(h, est.freq_hz)
    high = np.broadcast_to(est.coherence[:, None, :] > 0.99, H.shape)
    assert high.mean() > 0.9
    assert np.all(est.bound[high] < 0.1 * np.abs(H[high]))
    assert coverage(est, H) >= 0.90


def test_coverage_3x3_state_space():
    rng = np.random.default_rng(4)
    A, B, C, D = ss_3x3()
    N = 256 * 96
    u = white_noise(3, N, seed=rng)
    _, y, _ = signal.dlsim((A, B, C, D, 1.0 / FS), u.T)
    y = y.T + 0.1 * rng.standard_normal((3, N))
    est = estimate_frf(u, y, FS, nperseg=256)
    H = ss_response(A, B, C, D, est.freq_hz)
    assert coverage(est, H) >= 0.95
    high = np.broadcast_to(est.coherence[:, None, :] > 0.99, H.shape)
    assert high.mean() > 0.9
    assert np.all(est.bound[high] < 0.1 * np.abs(H[high]))
    # and the element-wise 95 % radius covers about 95 %
    assert 0.90 <= coverage(estimate_frf(u, y, FS, nperseg=256, region="element"), H) <= 0.99


def test_overlap_uses_welch_effective_averages():
    rng = np.random.default_rng(5)
    h = fir_2x2()
    u = white_noise(2, 128 * 64, seed=rng)
    y = fir_output(h, u) + 0.5 * rng.standard_normal((2, u.shape[1]))
    est = estimate_frf(u, y, FS, nperseg=128, noverlap=64)
    K = est.n_segments
    assert K == 127
    # Hann at 50 %: rho(1) = 1/6, rho(m >= 2) = 0
    assert est.n_averages == pytest.approx(K / (1 + 2 * (1 - 1 / K) / 36), rel=1e-3)
    assert coverage(est, fir_response(h, est.freq_hz)) >= 0.95
    w = signal.get_window("hann", 128)
    assert effective_averages(w, 10, 128) == 10  # no overlap: all independent


def test_siso_joint_bound_is_the_textbook_formula(noisy_2x2):
    """q = 1: r^2 = 1/(n_d - 1) F_{2, 2(n_d - 1)} (1 - gamma^2)/gamma^2 |H|^2."""
    _, u, y = noisy_2x2
    est = estimate_frf(u[0], y[0], FS, nperseg=256)
    n_d = est.n_averages
    g2 = est.coherence[0]
    F = stats.f.ppf(0.95, 2, 2 * (n_d - 1))
    r2 = F / (n_d - 1) * (1 - g2) / g2 * np.abs(est.H[0, 0]) ** 2
    inner = slice(1, -1)  # 0 Hz and Nyquist have real coefficients and use F_{1, n_d - 1}
    np.testing.assert_allclose(est.bound[0, 0, inner] ** 2, r2[inner], rtol=1e-9)
    np.testing.assert_allclose(est.ordinary_coherence[0, 0], g2, rtol=1e-12)


def test_coherence_follows_signal_to_noise():
    """White output noise: gamma^2 = S / (S + S_n), S = sum_i |H_yi|^2 S_u."""
    rng = np.random.default_rng(6)
    h = fir_2x2()
    u = white_noise(2, 256 * 128, seed=rng)
    clean = fir_output(h, u)
    means = []
    for sigma in (0.0, 0.3, 1.0, 2.0):
        y = clean + sigma * rng.standard_normal(clean.shape)
        est = estimate_frf(u, y, FS, nperseg=256)
        H = fir_response(h, est.freq_hz)
        S = np.sum(np.abs(H) ** 2, axis=1)
        predicted = S / (S + sigma ** 2)
        assert abs(np.mean(est.coherence - predicted)) < 0.02
        assert np.mean(np.abs(est.coherence - predicted)) < 0.05
        # independent inputs: the ordinary coherences add up to the multiple one
        assert np.mean(np.abs(est.ordinary_coherence.sum(axis=1) - est.coherence)) < 0.05
        means.append(est.coherence.mean())
        if sigma == 0.0:
            assert est.coherence.min() > 0.999  # only segment-edge leakage remains
    assert np.all(np.diff(means) < 0)


def test_three_prbs_channels_identify_a_3x3_system():
    """The Sec. 6 set-up: three shifted PRBS of one order, segments shorter than the shift."""
    A, B, C, D = ss_3x3()
    order = 12
    N = 4 * (2 ** order - 1)
    u = prbs_channels(3, order, N, seed=5)
    _, y, _ = signal.dlsim((A, B, C, D, 1.0 / FS), u.T)
    y = y.T + 0.05 * np.random.default_rng(7).standard_normal((3, N))
    est = estimate_frf(u, y, FS, nperseg=256, input_names=["x", "y", "z"])
    H = ss_response(A, B, C, D, est.freq_hz)
    assert np.max(np.abs(est.H - H)) < 0.05 * np.abs(H).min()
    assert coverage(est, H) >= 0.90
    assert est.input_names == ("x", "y", "z")
    assert est.output_names == ("y0", "y1", "y2")


def test_result_object_helpers(noisy_2x2):
    _, u, y = noisy_2x2
    est = estimate_frf(u, y, FS, nperseg=256, output_names=["a1:z", "a1:Rx"])
    fr = est.to_frequency_response("T")
    assert isinstance(fr, FrequencyResponse) and fr.name == "T"
    np.testing.assert_array_equal(fr.response, est.H)
    np.testing.assert_allclose(est.magnitude_db(), 20 * np.log10(np.abs(est.H)))
    sub = est.select(1, [0])
    assert isinstance(sub, FrfEstimate) and sub.shape == (1, 1)
    np.testing.assert_array_equal(sub.H, est.H[1:2, 0:1])
    np.testing.assert_array_equal(sub.bound, est.bound[1:2, 0:1])
    np.testing.assert_array_equal(sub.coherence, est.coherence[1:2])
    assert sub.output_names == ("a1:Rx",) and sub.input_names == ("u0",)
    with pytest.raises(ValueError, match="outputs must be"):
        est.select(5, 0)


def test_plot_grid_headless(noisy_2x2):
    _, u, y = noisy_2x2
    est = estimate_frf(u, y, FS, nperseg=256)
    fig, axes = est.plot()
    assert axes.shape == (2, 2)
    fig.savefig(io.BytesIO(), format="png")
    fig1, axes1 = est.plot(channels=([0], [1]))
    assert axes1.shape == (1, 1)
    assert axes1[0, 0].get_title() == "y0 / u1"
    fig2, axes2 = est.plot(axes=axes)
    assert fig2 is fig
    with pytest.raises(ValueError, match="axes must hold 2 x 2"):
        est.plot(axes=axes1)
    fig3, axes3 = est.plot(label="rig A", color="k", lw=2.0)
    lines = [ln for ln in axes3[0, 0].get_lines() if ln.get_label() == "rig A"]
    assert len(lines) == 1 and lines[0].get_color() == "k" and lines[0].get_linewidth() == 2.0


def test_repr_is_one_line(noisy_2x2):
    _, u, y = noisy_2x2
    est = estimate_frf(u, y, FS, nperseg=256)
    text = repr(est)
    assert "\n" not in text and len(text) < 200
    assert text.startswith("FrfEstimate(2x2 H1, 129 frequencies")


def test_errors():
    rng = np.random.default_rng(8)
    u = rng.standard_normal((2, 2048))
    y = rng.standard_normal((2, 2048))
    with pytest.raises(ValueError, match="same number of samples"):
        estimate_frf(u, y[:, :-1], FS, nperseg=256)
    with pytest.raises(ValueError, match=r"\(n_channels, n_samples\)"):
        estimate_frf(u[None], y, FS, nperseg=256)
    with pytest.raises(ValueError, match="fs must be"):
        estimate_frf(u, y, 0.0, nperseg=256)
    with pytest.raises(ValueError, match="fs must be"):
        estimate_frf(u, y, -1.0, nperseg=256)
    with pytest.raises(ValueError, match="too few averages.*n_inputs = 2"):
        estimate_frf(u, y, FS, nperseg=1024)  # 2 segments, 2 inputs
    with pytest.raises(ValueError, match="nperseg must be"):
        estimate_frf(u, y, FS, nperseg=4096)
    with pytest.raises(ValueError, match="noverlap"):
        estimate_frf(u, y, FS, nperseg=256, noverlap=256)
    bad = y.copy()
    bad[1, 5] = np.nan
    with pytest.raises(ValueError, match="y has a non-finite value .* channel 1 at sample 5"):
        estimate_frf(u, bad, FS, nperseg=256)
    # the same signal on both inputs is not persistently exciting at any frequency
    with pytest.raises(ValueError, match=r"singular .* at 129 of 129 frequencies: 0, 3\.90625"):
        estimate_frf(np.vstack([u[0], u[0]]), y, FS, nperseg=256)


def test_band_limited_excitation_names_the_unexcited_frequencies():
    """Segments that hold no power above 200 Hz: refused, naming those bins; f_range
    restricted to the excited band works."""
    rng = np.random.default_rng(9)
    n_seg, L = 32, 256
    f = np.fft.rfftfreq(L, 1 / FS)
    U = rng.standard_normal((2, n_seg, f.size)) + 1j * rng.standard_normal((2, n_seg, f.size))
    U[..., f > 200.0] = 0.0
    u = np.fft.irfft(U, n=L, axis=-1).reshape(2, n_seg * L)
    y = u[::-1] + 0.01 * rng.standard_normal((2, n_seg * L))
    with pytest.raises(ValueError, match=r"at 77 of 129 frequencies: 203\.125, 207\.031.*not persistently exciting"):
        estimate_frf(u, y, FS, nperseg=L, window="boxcar")
    est = estimate_frf(u, y, FS, nperseg=L, window="boxcar", f_range=(0.0, 200.0))
    assert est.freq_hz.max() <= 200.0
    np.testing.assert_allclose(est.H[0, 1], 1.0, atol=0.05)
    np.testing.assert_allclose(est.H[0, 0], 0.0, atol=0.05)
