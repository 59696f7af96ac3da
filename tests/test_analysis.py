import numpy as np
import pytest

import hardmount as hm
from conftest import A_HZ, A_PAPER, rel_err
from hardmount.plots import plot_max_singular_value


@pytest.fixture(scope="module")
def paths(flexible12):
    return hm.primary_path_ss(flexible12), hm.secondary_path_ss(flexible12), hm.SkyhookFeedback.for_model(flexible12)


def test_no_control_is_primary_path(paths, freq_0p1_3k):
    P1, P2, _ = paths
    T = hm.transmissibility(P1, P2, freq_0p1_3k)
    assert np.array_equal(T.response, P1.freqresp(freq_0p1_3k))


@pytest.mark.parametrize("rel_error", [0.0, -0.01, -0.1])
@pytest.mark.parametrize("n", [1, 3, 5])
def test_model_based_feedforward_closed_form(flexible12, paths, freq_0p1_3k, n, rel_error):
    """eqs. (19)-(20): with C_FF,n the transmissibility is (1 - (1+e)(1 - L)^2) S_FB P1; the
    generic S_FB (P1 + P2 C_FF) agrees wherever its cancellation leaves digits."""
    P1, P2, fb = paths
    ff = hm.ApproximateFeedforward.for_model(flexible12, A_HZ, n, rel_error=rel_error)
    T = hm.transmissibility(P1, P2, freq_0p1_3k, C_FB=fb, C_FF=ff).response
    T_fb = hm.transmissibility(P1, P2, freq_0p1_3k, C_FB=fb).response
    L = hm.WeakIntegrator(A_HZ, n).L(2j * np.pi * freq_0p1_3k)
    # (2 - L) L keeps its digits where L is tiny; with |e| >= 1 % the plain form is well conditioned
    exact = ((2 - L) * L if rel_error == 0 else 1 - (1 + rel_error) * (1 - L) ** 2) * T_fb
    T_mb = hm.model_based_transmissibility(P1, P2, ff, freq_0p1_3k, C_FB=fb).response
    assert rel_err(T_mb, exact) < 1e-12
    # the generic form loses digits in proportion to 1/|L|; compare where |L| > 1e-4
    keep = np.abs(L) > 1e-4
    assert rel_err(T[..., keep], exact[..., keep]) < 1e-7


def test_noise_sensitivities_add_up(flexible12, paths, freq_0p1_3k):
    """T = S_FB P1 + T0, and T1 = S_FB - I (eq. 10 with 11)."""
    P1, P2, fb = paths
    ff = hm.ApproximateFeedforward.for_model(flexible12, A_HZ, 3)
    T = hm.transmissibility(P1, P2, freq_0p1_3k, C_FB=fb, C_FF=ff).response
    T0, T1 = hm.noise_sensitivities(P2, fb, ff, freq_0p1_3k)
    S = hm.sensitivity(P2, fb, freq_0p1_3k).response
    SP1 = np.einsum("ijf,jkf->ikf", S, P1.freqresp(freq_0p1_3k))
    keep = freq_0p1_3k < 30  # below, T is not yet a cancellation residual
    assert rel_err(T[..., keep], (SP1 + T0.response)[..., keep]) < 1e-9
    eye = np.eye(6)[:, :, None]
    assert np.allclose(T1.response, S - eye, atol=1e-9)


def test_feedback_is_stable_and_damps(flexible12, paths):
    """The loop P2 C_FB closed: all poles in the left half-plane, the suspension peak suppressed."""
    P1, P2, fb = paths
    L = fb.ss() * P2
    closed = hm.StateSpace(L.A - L.B @ np.linalg.solve(np.eye(6) + L.D, L.C), L.B, L.C, L.D)
    assert closed.is_stable()
    f = hm.log_frequencies(5, 60, 300)
    peak_passive = hm.transmissibility(P1, P2, f).max_singular_value_db().max()
    peak_fb = hm.transmissibility(P1, P2, f, C_FB=fb).max_singular_value_db().max()
    assert peak_passive - peak_fb > 20


def test_frequency_response_object(paths):
    P1, _, _ = paths
    f = np.array([1.0, 10.0])
    fr = hm.FrequencyResponse(f, P1.freqresp(f), "P1")
    sv = fr.singular_values()
    assert sv.shape == (6, 2) and np.all(np.diff(sv, axis=0) <= 0)
    assert np.allclose(fr.max_singular_value_db(), 20 * np.log10(sv[0]))
    fig, ax = fr.plot()
    assert ax.get_xscale() == "log"
    with pytest.raises(ValueError, match="response must have shape"):
        hm.FrequencyResponse(f, np.ones((2, 2, 3)))
    assert repr(fr) == "FrequencyResponse 'P1'(6x6, 2 frequencies, 1-10 Hz)"


def test_curves_are_named_and_plots_take_label_and_line_keywords(paths, freq_0p1_3k):
    P1, P2, fb = paths
    assert hm.transmissibility(P1, P2, freq_0p1_3k).name == "T, passive"
    T = hm.transmissibility(P1, P2, freq_0p1_3k, C_FB=fb)
    assert T.name == "T, feedback"
    fig, ax = T.plot()
    assert ax.get_lines()[0].get_label() == r"$\bar\sigma$(T, feedback)"
    fig2, ax2 = T.plot(ax=ax, label="mine", color="tab:red", lw=2.5, linestyle="--")
    assert fig2 is fig and ax2 is ax
    line = ax.get_lines()[1]
    assert (line.get_label(), line.get_color(), line.get_linewidth(), line.get_linestyle()) == (
        "mine", "tab:red", 2.5, "--")
    # the legend sits outside the axes: its box starts right of the data area
    fig.canvas.draw()
    legend = ax.get_legend().get_window_extent()
    assert legend.x0 >= ax.get_window_extent().x1
    with pytest.raises(ValueError, match="one label per curve"):
        plot_max_singular_value([T, T], label=["only one"])
