import warnings

import numpy as np
import pytest
import scipy.signal

import hardmount as hm
from conftest import A_HZ, A_PAPER
from hardmount.selftuning import analysis as sa

FS = 6400.0
DT = 1.0 / FS


def _H(n, method="bilinear", a=A_PAPER):
    return hm.WeakIntegrator(a / (2 * np.pi), n).H_ss().discretize(DT, method)


class _Scaled:
    """P2 times a scalar frequency function g(f): a model with a pure gain or phase error."""

    def __init__(self, sys, g):
        self.sys, self.g, self.dt = sys, g, getattr(sys, "dt", 0.0)

    def freqresp(self, freq_hz):
        return self.sys.freqresp(freq_hz) * self.g(np.asarray(freq_hz, dtype=float))


@pytest.fixture(scope="module")
def P2(flexible12):
    return hm.secondary_path_ss(flexible12)


@pytest.fixture(scope="module")
def skyhook(flexible12):
    return hm.SkyhookFeedback.for_model(flexible12)


# -- beta, eq. (46) -------------------------------------------------------------------

@pytest.mark.parametrize("n", [1, 3, 5])
def test_beta_normalizes_the_impulse_response_energy(n):
    """beta ||H||_2 = 1, and ||H||_2 is the brute-force sum of h_k^2 (scipy.signal.dimpulse)."""
    H = _H(n)
    beta = sa.beta_scaling(H)
    assert beta * H.h2norm() == pytest.approx(1.0, rel=1e-12)
    _, (h,) = scipy.signal.dimpulse((H.A, H.B, H.C, H.D, DT), n=60000)
    assert beta * np.sqrt(np.sum(h**2)) == pytest.approx(1.0, rel=1e-9)


def test_beta_zoh_first_order_closed_form():
    """ZOH of 1/(s + a): h_k = (1 - p)/a p^(k-1), k >= 1, so beta = a sqrt(1 - p^2)/(1 - p)."""
    p = np.exp(-A_PAPER * DT)
    assert sa.beta_scaling(_H(1, "zoh")) == pytest.approx(A_PAPER * np.sqrt(1 - p * p) / (1 - p), rel=1e-10)


@pytest.mark.parametrize("n", [1, 3, 5])
def test_beta_matches_continuous_norm_and_falls_with_n(n):
    """h_k ~ dt h(k dt), so ||H(q)||_2 ~ sqrt(dt) ||H(s)||_2; H(0) = n/a grows, so beta falls with n."""
    Hc = hm.WeakIntegrator(A_HZ, n).H_ss()
    assert sa.beta_scaling(_H(n, "zoh")) * np.sqrt(DT) * Hc.h2norm() == pytest.approx(1.0, abs=1e-6)
    if n > 1:
        assert sa.beta_scaling(_H(n)) < sa.beta_scaling(_H(n - 2))


def test_beta_refuses_continuous_and_banks():
    with pytest.raises(ValueError, match="discrete"):
        sa.beta_scaling(hm.WeakIntegrator(A_HZ, 1).H_ss())
    with pytest.raises(ValueError, match="1x1"):
        sa.beta_scaling(hm.siso_bank(_H(1), 6))


# -- SPR, eq. (43) --------------------------------------------------------------------

def _quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("error", sa.SprWarning)
        return fn(*args, **kwargs)


@pytest.mark.parametrize("closed", [False, True])
def test_spr_exact_model_is_identity(P2, skyhook, freq_0p1_3k, closed):
    r = _quiet(sa.spr_check, P2, P2, freq_0p1_3k, feedback=skyhook if closed else None)
    assert r.satisfied and r.violating_freq_hz.size == 0 and r.closed_loop == closed
    assert np.max(np.abs(r.min_eigenvalue - 1.0)) < 1e-9


def test_spr_exact_discrete_model_is_identity(P2, skyhook):
    f = hm.log_frequencies(0.1, FS / 2, 300)
    P2d = P2.discretize(DT, "bilinear")
    r = _quiet(sa.spr_check, P2d, P2d, f, feedback=skyhook.ss().discretize(DT, "bilinear"))
    assert np.max(np.abs(r.min_eigenvalue - 1.0)) < 1e-9


@pytest.mark.parametrize("closed", [False, True])
def test_spr_gain_error_still_satisfied(P2, skyhook, freq_0p1_3k, closed):
    """0.7 P2: open loop X = I/0.7 (normalized 1); closed loop X = I + (1/0.7 - 1) (I + C P)^-1."""
    P2hat = (0.7 * np.eye(6)) * P2
    r = _quiet(sa.spr_check, P2hat, P2, freq_0p1_3k, feedback=skyhook if closed else None)
    assert r.satisfied
    if not closed:
        assert np.allclose(r.min_eigenvalue, 1.0, atol=1e-9)
        assert np.allclose(r.scale, 1 / 0.7, rtol=1e-9)


def test_spr_delay_gives_cosine_and_warns(P2, freq_0p1_3k):
    """P2hat = P2 e^{-j w tau}: X = e^{j w tau} I, so the normalized eigenvalue is cos(w tau)."""
    tau = 1e-3
    f = freq_0p1_3k
    P2hat = _Scaled(P2, lambda f: np.exp(-2j * np.pi * f * tau))
    with pytest.warns(sa.SprWarning, match=r"fails at \d+ of 400 frequencies: 25\d") as record:
        r = sa.spr_check(P2hat, P2, f)
    c = np.cos(2 * np.pi * f * tau)
    assert np.max(np.abs(r.min_eigenvalue - c)) < 1e-9
    assert not r.satisfied
    assert np.array_equal(r.violating_freq_hz, f[c <= 0])
    assert len(r.bands) == 3  # cos < 0 on 250-750, 1250-1750, 2250-2750 Hz
    assert 250 < r.bands[0][0] < 260 and 740 < r.bands[0][1] < 750
    assert r.describe_bands() in str(record[0].message)


def test_spr_sign_error_violates_everywhere(P2, freq_0p1_3k):
    with pytest.warns(sa.SprWarning):
        r = sa.spr_check(-np.eye(6) * P2, P2, freq_0p1_3k)
    assert np.allclose(r.min_eigenvalue, -1.0, atol=1e-9)
    assert r.violating_freq_hz.size == freq_0p1_3k.size
    assert r.bands == ((freq_0p1_3k[0], freq_0p1_3k[-1]),)
    assert repr(r) == "SprResult(fails at 0.1-3000 Hz; min -1 over 400 frequencies, 0.1-3e+03 Hz)"


def test_spr_rigid_model_fails_from_first_antiresonance(flexible12, rigid6, skyhook):
    """A rigid P2hat misses the anti-resonances of G (first near 131 Hz): beyond it the
    flexible P2 turns by 180 degrees in some direction and (43) fails; below 120 Hz it holds."""
    f = hm.log_frequencies(1.0, 3000.0, 2000)
    with pytest.warns(sa.SprWarning):
        r = sa.spr_check(hm.secondary_path_ss(rigid6), hm.secondary_path_ss(flexible12), f, feedback=skyhook)
    assert np.all(r.min_eigenvalue[f < 120] > 0)
    assert 125 < r.violating_freq_hz[0] < 135


def test_spr_feedback_matches_siso_closed_form():
    """Footnote 2 for 1x1 systems: X = (phat^-1 + c)/(p^-1 + c), normalized = cos(arg X)."""
    p = hm.Zpk([], [-1.0], 1.0)
    phat = hm.Zpk([], [-1.0, -50.0, -50.0], 2500.0)  # p with two extra lags at 50 rad/s
    c = hm.Zpk([], [], 30.0)
    f = hm.log_frequencies(0.01, 1000, 500)
    s = 2j * np.pi * f
    X = ((s + 1) * (1 + s / 50) ** 2 + 30.0) / ((s + 1) + 30.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sa.SprWarning)
        r = sa.spr_check(phat, p, f, feedback=c)
    assert np.max(np.abs(r.min_eigenvalue - np.cos(np.angle(X)))) < 1e-12
    assert np.allclose(r.scale, np.abs(X), rtol=1e-12)
    assert not r.satisfied  # arg X reaches 180 degrees


class _Constant:
    """A constant complex frequency response (n, n): for SPR cases with a known answer."""

    dt = 0.0

    def __init__(self, X):
        self.X = np.asarray(X, dtype=complex)

    def freqresp(self, freq_hz):
        return np.repeat(self.X[:, :, None], np.size(freq_hz), axis=2)


def test_spr_uses_the_complex_hermitian_part():
    """X = I + j b [[0, 1], [-1, 0]] is Hermitian with eigenvalues 1 +- b: its real symmetric part
    is I (which would pass), but Re(v^H X v) reaches 1 - b < 0 for b = 1.5."""
    b = 1.5
    X = np.eye(2) + 1j * b * np.array([[0.0, 1.0], [-1.0, 0.0]])
    with pytest.warns(sa.SprWarning):
        r = sa.spr_check(_Constant(np.eye(2)), _Constant(X), [1.0, 10.0])
    assert np.allclose(r.min_eigenvalue, (1 - b) / (1 + b), atol=1e-12)
    assert np.allclose(r.scale, 1 + b, atol=1e-12)


def test_spr_plot_shades_each_band(P2, freq_0p1_3k):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sa.SprWarning)
        r = sa.spr_check(_Scaled(P2, lambda f: np.exp(-2j * np.pi * f * 1e-3)), P2, freq_0p1_3k)
    fig, ax = r.plot()
    assert ax.figure is fig
    assert len(ax.patches) == len(r.bands) == 3
    assert np.array_equal(ax.lines[0].get_ydata(), r.min_eigenvalue)


def test_spr_refusals(P2, freq_0p1_3k):
    with pytest.raises(ValueError, match="all be continuous or all discrete"):
        sa.spr_check(P2.discretize(DT, "zoh"), P2, freq_0p1_3k)
    with pytest.raises(ValueError, match="> 0"):
        sa.spr_check(P2, P2, [0.0, 1.0])
    with pytest.raises(ValueError, match="Nyquist"):
        P2d = P2.discretize(DT, "zoh")
        sa.spr_check(P2d, P2d, [10.0, 4000.0])
    with pytest.raises(ValueError, match=r"6x6"):
        sa.spr_check(P2, hm.StateSpace(np.zeros((0, 0)), np.zeros((0, 3)), np.zeros((3, 0)), np.eye(3)),
                     freq_0p1_3k)


# -- regressor statistics ---------------------------------------------------------------

def _regressor(H, beta, a):
    """psi = [a; beta H(q) a] for every channel of a (n_ch, N): shape (2 n_ch, N)."""
    Ha, _ = hm.lsim_discrete(hm.siso_bank(H, a.shape[0]), a)
    return np.vstack([a, beta * Ha])


@pytest.mark.parametrize("n", [1, 3, 5])
def test_white_regressor_is_decorrelated_by_beta(n):
    """(C.6): ZOH H (no feedthrough) makes E[psi psi^T] = sigma^2 I; a bilinear H's feedthrough
    h_0 leaves beta h_0 sigma^2 between a0 and beta H a0."""
    Hz = _H(n, "zoh")
    R = sa.regressor_correlation_white(Hz, sa.beta_scaling(Hz), 0.5)
    assert np.allclose(R, 0.5 * np.eye(12), atol=1e-9)
    Hb = _H(n, "bilinear")
    beta = sa.beta_scaling(Hb)
    R = sa.regressor_correlation_white(Hb, beta, 1.0, n_channels=1)
    assert R[0, 1] == pytest.approx(beta * Hb.D[0, 0], rel=1e-9)
    assert np.allclose(np.diag(R), 1.0, atol=1e-9)


def test_white_regressor_with_noise_shaping_norms():
    """With N: E[psi_N psi_N^T] per channel = [||N||^2, beta <N, N H>; ., beta^2 ||N H||^2]."""
    H = _H(3)
    N = hm.noise_shaping_filter(A_HZ).ss().discretize(DT, "bilinear")
    beta = sa.beta_scaling(H)
    R = sa.regressor_correlation_white(H, beta, 2.0, noise_shaping=N, n_channels=6)
    assert R[0, 0] == pytest.approx(2.0 * N.h2norm() ** 2, rel=1e-9)
    assert R[6, 6] == pytest.approx(2.0 * beta**2 * (H * N).h2norm() ** 2, rel=1e-9)
    assert R[0, 1] == 0 and R[0, 6] == R[1, 7]  # channels independent, one pattern per channel
    _, (hn,) = scipy.signal.dimpulse((N.A, N.B, N.C, N.D, DT), n=80000)
    NH = H * N
    _, (hnh,) = scipy.signal.dimpulse((NH.A, NH.B, NH.C, NH.D, DT), n=80000)
    assert R[0, 6] == pytest.approx(2.0 * beta * np.sum(hn * hnh), rel=1e-8)


def test_sample_correlation_matches_lyapunov():
    """Time average of a simulated regressor against the analytic Gram (fast H: short memory)."""
    H = _H(1, "bilinear", a=2 * np.pi * 200)
    beta = sa.beta_scaling(H)
    a = np.random.default_rng(1).standard_normal((6, 2**18))
    R_sample = sa.regressor_correlation(_regressor(H, beta, a))
    R = sa.regressor_correlation_white(H, beta, 1.0)
    assert abs(R[0, 6]) > 0.1  # the feedthrough term is large for this H
    assert np.max(np.abs(R_sample - R)) < 0.03


# -- E[G1] and the step-size bound ----------------------------------------------------------

def _block_regressor(psi, n_act):
    """Psi~(k) = blockdiag(psi^T, ..., psi^T), (n_act, n_act n_psi), built entry by entry."""
    n_psi = psi.size
    out = np.zeros((n_act, n_act * n_psi))
    for r in range(n_act):
        out[r, r * n_psi:(r + 1) * n_psi] = psi
    return out


@pytest.fixture(scope="module")
def mismatch_problem():
    """2 actuators, 3 regressors, a static mismatch M = P2hat^-1 P2 (rotation by 50 deg, gains 1, 0.4)."""
    rng = np.random.default_rng(7)
    psi = rng.standard_normal((3, 400)) * np.array([[1.0], [2.0], [0.5]])
    th = np.radians(50)
    M = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]) @ np.diag([1.0, 0.4])
    X = np.stack([M @ _block_regressor(psi[:, k], 2) for k in range(psi.shape[1])], axis=-1)
    return psi, M, X


def test_g1_mean_against_explicit_products(mismatch_problem):
    psi, M, X = mismatch_problem
    explicit = np.mean([_block_regressor(psi[:, k], 2).T @ X[..., k] for k in range(psi.shape[1])], axis=0)
    assert np.allclose(sa.g1_mean(psi, n_act=2, filtered=X), explicit, rtol=1e-12, atol=1e-12)
    same = np.stack([_block_regressor(psi[:, k], 2) for k in range(psi.shape[1])], axis=-1)
    assert np.allclose(sa.g1_mean(psi, n_act=2, filtered=same), sa.g1_mean(psi, n_act=2), atol=1e-12)
    eps = 1e-3
    explicit = np.mean([_block_regressor(psi[:, k], 2).T @ X[..., k] / (eps + psi[:, k] @ psi[:, k])
                        for k in range(psi.shape[1])], axis=0)
    assert np.allclose(sa.g1_mean(psi, n_act=2, filtered=X, eps=eps), explicit, atol=1e-12)


def test_step_size_bound_is_exact_for_mismatch(mismatch_problem):
    """Spectral radius of I - mu E[G1] below 1 exactly for 0 < mu < mu_max (non-symmetric E[G1])."""
    psi, _, X = mismatch_problem
    G = sa.g1_mean(psi, n_act=2, filtered=X)
    b = sa.step_size_bound(G)
    assert np.any(np.abs(b.eigenvalues.imag) > 1e-3)  # complex eigenvalues: not the 2/lambda_max case
    assert b.mu_max < 2 / np.max(np.abs(b.eigenvalues))
    mus = b.mu_max * np.concatenate([np.linspace(0.01, 0.999, 50), np.linspace(1.001, 3, 50)])
    radius = np.array([np.max(np.abs(np.linalg.eigvals(np.eye(6) - mu * G))) for mu in mus])
    assert np.array_equal(radius < 1, mus < b.mu_max)
    assert b.spectral_radius(b.mu_max) == pytest.approx(1.0, abs=1e-12)


def test_step_size_bound_symmetric_and_unstable(mismatch_problem):
    psi, _, _ = mismatch_problem
    R = sa.regressor_correlation(psi)
    b = sa.step_size_bound(sa.g1_mean(psi, n_act=2))
    assert b.mu_max == pytest.approx(2 / np.linalg.eigvalsh(R).max(), rel=1e-12)
    assert sa.step_size_bound(R).mu_max == pytest.approx(b.mu_max, rel=1e-12)
    assert b.is_stable(0.99 * b.mu_max) and not b.is_stable(1.01 * b.mu_max)
    flipped = sa.step_size_bound(-sa.g1_mean(psi, n_act=2))
    assert flipped.mu_max == 0.0 and not flipped.is_stable(1e-9)


def test_paper_regressor_bound_and_normalized_step():
    """Paper H (n = 5, bilinear), white a0 of variance 1, N = I: E[G1] ~ I, so mu < ~2; with the
    normalized step (45) the mean bound on mubar exceeds 2 (mubar in (0, 2) is sufficient)."""
    H = _H(5)
    beta = sa.beta_scaling(H)
    b = sa.step_size_bound(sa.regressor_correlation_white(H, beta, 1.0))
    assert b.mu_max == pytest.approx(2 / (1 + beta * H.D[0, 0]), rel=1e-9)
    psi = _regressor(H, beta, np.random.default_rng(3).standard_normal((6, 20000)))
    norm = sa.step_size_bound(sa.g1_mean(psi, n_act=6, eps=1e-3))
    assert norm.mu_max > 2.0
    inst = sa.instantaneous_step_bound(psi)
    assert inst.shape == (20000,)
    assert np.allclose(inst, 2 / np.sum(psi**2, axis=0))


# -- bias, eq. (47) ---------------------------------------------------------------------

def test_bias_prediction_paper_case():
    assert sa.bias_prediction(1.0, 0.01) == pytest.approx(0.01 / 1.01, rel=1e-15)
    assert 0.0098 < sa.bias_prediction(1.0, 0.01) < 0.0100
    assert sa.bias_prediction(1.0, 0.0) == 0.0
    assert sa.bias_prediction(1.0, 0.01, 0.02) == pytest.approx(0.03 / 1.01)
    assert sa.bias_prediction(1.0, 0.01, [-0.02, 0.02]) == pytest.approx(0.02 / 1.01)  # signs matter
    with pytest.raises(ValueError, match="sigma_n0_sq"):
        sa.bias_prediction(1.0, -0.01)


def test_matrix_bias_reduces_to_eq_47(flexible12):
    Wstar = np.hstack([-np.linalg.solve(flexible12.B, flexible12.D0),
                       -np.linalg.solve(flexible12.B, flexible12.K0) / sa.beta_scaling(_H(5))])
    w = sa.w_from_weights(Wstar)
    dw = sa.bias_prediction_from_regressor(np.eye(12), 0.01 * np.eye(12), w)
    assert np.allclose(dw, -0.01 / 1.01 * w, rtol=1e-12)
    assert sa.average_relative_bias(w + dw, w) == pytest.approx(sa.bias_prediction(1.0, 0.01), rel=1e-12)
    # a0, n0 of one spectrum: the same relative bias for any N and beta
    H = _H(5)
    N = hm.noise_shaping_filter(A_HZ).ss().discretize(DT, "bilinear")
    Ra = sa.regressor_correlation_white(H, sa.beta_scaling(H), 1.0, noise_shaping=N)
    dw = sa.bias_prediction_from_regressor(Ra, 0.01 * Ra, w)
    assert np.allclose(dw, -0.01 / 1.01 * w, rtol=1e-9)


@pytest.mark.parametrize("colored", [False, True])
def test_bias_matches_least_squares(colored):
    """The mean LMS fixed point (D.1) is the least-squares w for the noisy regressor:
    w = (sum psi~ psi~^T)^-1 sum psi~ psi^T w*. Its bias matches the matrix prediction,
    and for colored n0 it differs from the white value sigma_n0^2/(sigma_a0^2 + sigma_n0^2)."""
    H = _H(1, "bilinear", a=2 * np.pi * 200)
    beta = sa.beta_scaling(H)
    rng = np.random.default_rng(11)
    n_s = 2**18
    a = rng.standard_normal((1, n_s))
    v = rng.standard_normal((1, n_s))
    F = (hm.Zpk([], [-2 * np.pi * 50], 2 * np.pi * 50).ss().discretize(DT, "bilinear") if colored
         else None)
    n0 = 0.1 * (hm.lsim_discrete(F, v)[0] if colored else v)
    psi, psi_t = _regressor(H, beta, a), _regressor(H, beta, a + n0)
    w_star = np.array([1.5, -0.8])
    w_ls = np.linalg.solve(psi_t @ psi_t.T, psi_t @ (psi.T @ w_star))
    Ra = sa.regressor_correlation_white(H, beta, 1.0, n_channels=1)
    Rn = sa.regressor_correlation_white(H, beta, 0.01, noise_shaping=F, n_channels=1)
    dw = sa.bias_prediction_from_regressor(Ra, Rn, w_star)
    assert np.allclose(w_ls - w_star, dw, atol=0.1 * np.abs(dw).max())
    white = sa.bias_prediction(1.0, 0.01)
    if colored:
        assert abs(sa.average_relative_bias(w_star + dw, w_star) - white) > 0.5 * white
    else:
        assert np.allclose(dw, -white * w_star, rtol=1e-9)


# -- average relative bias and the weight layout -----------------------------------------

def test_average_relative_bias():
    assert sa.average_relative_bias([1.1, -1.8, 3.0], [1.0, -2.0, 3.0]) == pytest.approx((0.1 + 0.1 + 0.0) / 3)
    with pytest.raises(ValueError, match=r"\(3,\) and \(2,\)"):
        sa.average_relative_bias([1, 2, 3], [1, 2])
    with pytest.raises(ValueError, match=r"indices \[1, 3\]"):
        sa.average_relative_bias([1, 2, 3, 4], [1, 0, 3, 0])
    with pytest.raises(ValueError, match=r"\(0, 1\)"):
        sa.average_relative_bias(np.ones((2, 2)), np.array([[1.0, 0.0], [1.0, 1.0]]))


def test_weight_layout_row_by_row():
    """Psi~(k) w = W psi~(k) with w = W stored row by row (eqs. 26-27)."""
    rng = np.random.default_rng(0)
    W = rng.standard_normal((6, 12))
    w = sa.w_from_weights(W)
    psi = rng.standard_normal(12)
    assert np.allclose(_block_regressor(psi, 6) @ w, W @ psi)
    assert np.array_equal(sa.weights_from_w(w, 6, 12), W)
    with pytest.raises(ValueError, match="72"):
        sa.weights_from_w(w[:-1], 6, 12)
