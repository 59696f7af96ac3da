import numpy as np
import pytest

import hardmount as hm
from conftest import A_PAPER
from hardmount.discrete import modal_freqresp, sos_freqresp
from hardmount.selftuning.banks import banks_freqresp
from hardmount.selftuning.design import design_self_tuning, discrete_plant
from hardmount.selftuning.wopt import optimal_weights


def _mm(X, Y):
    return np.einsum("ijf,jkf->ikf", X, Y)


@pytest.fixture(scope="module")
def designs(flexible12):
    return {(n, m): design_self_tuning(flexible12, n=n, method=m) for n in (1, 3, 5) for m in ("bilinear", "zoh")}


def test_bilinear_design_is_consistent(flexible12, designs):
    """Bilinear everywhere: F S P2 H = N in discrete time, the premise of the update (34)."""
    d = designs[(5, "bilinear")]
    f = hm.log_frequencies(1.0, 3000.0, 50)
    P = modal_freqresp(discrete_plant(flexible12, d.fs, d.method), f)
    P2 = P[:, 6:]
    S = np.moveaxis(np.linalg.inv(np.moveaxis(np.eye(6)[:, :, None] + _mm(P2, d.feedback_freqresp(f)), -1, 0)), 0, -1)
    mix = modal_freqresp(d.error_filter.mixing, f)
    banks = banks_freqresp(d.deriv_sos, d.deriv_taps, f, d.dt)
    F = sum(mix[:, 6 * k:6 * (k + 1)] * b for k, b in enumerate(banks))
    G = _mm(_mm(F, S), P2) * d.h_freqresp(f)
    assert np.allclose(G, d.n_freqresp(f) * np.eye(6)[:, :, None], rtol=0, atol=1e-9 * np.abs(d.n_freqresp(f)).max())


def test_design_refuses_bad_tuning(flexible12):
    for kw, match in (({"mu_bar": 0.0}, "mu_bar"), ({"mu_bar": 2.0}, "mu_bar"), ({"eps": 0.0}, "eps"),
                      ({"method": "foh"}, "method"), ({"fs": -1.0}, "fs"), ({"n": 0}, "n must be"),
                      ({"feedback": "pid"}, "feedback")):
        with pytest.raises(ValueError, match=match):
            design_self_tuning(flexible12, **kw)


def test_corner_is_given_in_hz_and_the_rad_s_keyword_still_works(flexible12, designs):
    d = designs[(5, "bilinear")]
    assert d.weak_integrator.a_hz == 2.0
    assert d.weak_integrator.a == pytest.approx(4 * np.pi, rel=1e-15)
    with pytest.warns(DeprecationWarning, match="a_hz=2"):
        old = design_self_tuning(flexible12, a=4 * np.pi, n=5)
    np.testing.assert_allclose(old.h_sos, d.h_sos, rtol=1e-12)
    assert design_self_tuning(flexible12, a_hz=4.0, n=5).weak_integrator.a_hz == 4.0


def test_beta_normalizes_h(designs):
    from hardmount.discrete import sos_to_ss

    d = designs[(3, "bilinear")]
    assert d.beta * sos_to_ss(d.h_sos, d.dt, d.method).h2norm() == pytest.approx(1.0, rel=1e-9)


def test_w_star_layout(flexible12, designs):
    d = designs[(5, "bilinear")]
    W = d.weights_matrix(d.w_star())
    wiener = hm.WienerFeedforward.for_model(flexible12)
    assert np.allclose(W[:, :6], -wiener.Dbar) and np.allclose(W[:, 6:] * d.beta, -wiener.Kbar)


def test_w_star_of_another_model_is_its_own_designs(flexible12, designs):
    """The sweep's w* of a perturbed plant: the nominal design's basis on the other model is
    exactly the w* of that model's own design (beta depends on the basis alone)."""
    from hardmount.experiment.rig import perturbed_model

    d = designs[(5, "bilinear")]
    other = perturbed_model(flexible12, 0.1, 7)
    own = hm.design_self_tuning(other, n=5, method="bilinear")
    assert own.beta == d.beta
    assert np.array_equal(d.w_star(other), own.w_star())
    assert not np.allclose(d.w_star(other), d.w_star(), rtol=1e-3)


def test_w_opt_minimizes_predicted_cost(designs):
    d = designs[(3, "bilinear")]
    o = optimal_weights(d, n_freq=2**12)
    rng = np.random.default_rng(0)
    for _ in range(5):
        dw = rng.standard_normal(o.w_opt.size) * 1e-3 * np.abs(o.w_opt)
        assert o.cost(o.w_opt + dw) > o.cost_min
    assert o.cost_min < o.cost(d.w_star()) < o.cost(np.zeros_like(o.w_opt))


def test_w_opt_approaches_w_star_with_n(designs):
    """Bilinear: the discrete optimum is w* up to the weak-integrator residual, which shrinks with n."""
    bias = []
    for n in (1, 3, 5):
        d = designs[(n, "bilinear")]
        w_opt = optimal_weights(d, n_freq=2**13).w_opt
        bias.append(np.mean(np.abs(w_opt - d.w_star()) / np.abs(d.w_star())))
    assert bias[0] > bias[1] > bias[2]
    assert bias[2] < 1e-4


def test_zoh_damping_bias(designs):
    """zoh: the feedforward acts late, and the damping weights absorb it."""
    d = designs[(5, "zoh")]
    W = d.weights_matrix(optimal_weights(d, n_freq=2**12).w_opt)
    Ws = d.weights_matrix(d.w_star())
    damping = np.mean(np.abs(W[:, :6] - Ws[:, :6]) / np.abs(Ws[:, :6]))
    stiffness = np.mean(np.abs(W[:, 6:] - Ws[:, 6:]) / np.abs(Ws[:, 6:]))
    assert damping > 0.01 and damping > 2 * stiffness


def test_input_noise_shrinks_w_opt(designs):
    """eq. (47), first term: with n0, w_opt = sa^2/(sa^2 + sn^2) times the noise-free optimum."""
    d = designs[(5, "bilinear")]
    w0 = optimal_weights(d, n_freq=2**12).w_opt
    wn = optimal_weights(d, sigma_n0=0.1, n_freq=2**12).w_opt
    assert np.allclose(wn, w0 / 1.01, rtol=1e-9)


def test_design_repr_is_one_line(designs):
    assert repr(designs[(5, "bilinear")]) == (
        "SelfTuningDesign for 'Stewart platform, flexible (Appendix E)'(n=5, a_hz=2, fs=6400 Hz, bilinear, "
        "6x12 weights, mu_bar=0.001, skyhook)")
