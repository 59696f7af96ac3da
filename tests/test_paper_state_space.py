"""The paper's plant through the state-space path: hardmount.design of the MechanicalModel's
P2hat as a plain state space (secondary_path_ss, continuous) finds the double zero at s = 0
per channel and builds the paper's three banks psi, s psi, s^2 psi with the mixing system
from the Laurent expansion of P2hat^-1. It must give what the MechanicalModel path gives:
the same error filter, the same tuned weights, and the same bias on a true plant that
differs from the model (eq. 47)."""
import numpy as np
import pytest

import hardmount as hm
from hardmount.selftuning.analysis import average_relative_bias
from hardmount.selftuning.wiener import felms_error_freqresp


@pytest.fixture(scope="module")
def both(flexible12):
    ref = hm.design_self_tuning(flexible12, n=5)
    ss = hm.design(hm.secondary_path_ss(flexible12), fs=ref.fs, feedback=hm.SkyhookFeedback.for_model(flexible12),
                   n_ref=flexible12.n_floor, a_hz=2.0, n=5)
    return ref, ss


def test_the_state_space_path_finds_the_double_zero_and_the_papers_filter(both):
    ref, ss = both
    assert ss.p2hat is not None and ss.model is None and ss.update == "felms" and len(ss.deriv_sos) == 3
    assert "double zero at s = 0" in ss.picked
    f = np.geomspace(0.1, 3000.0, 300)
    Fr = felms_error_freqresp(ref.kernel_arguments(), f, ref.dt)
    Fs = felms_error_freqresp(ss.kernel_arguments(), f, ss.dt)
    scale = np.max(np.abs(Fr), axis=(0, 1))
    assert np.max(np.max(np.abs(Fs - Fr), axis=(0, 1)) / scale) < 1e-9


def _rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - b)) / np.max(np.abs(b)))


def test_same_weights_and_same_bias(both, flexible12):
    """Tuned 2 s on the model itself and on a true plant whose mounts and moving mass are 20 %
    off (hardmount.experiment.perturbed_model: the model error that biases FeLMS, eq. 47):
    the two paths' weights agree to 1e-6, so their bias against w* is the same."""
    ref, ss = both
    from hardmount.experiment.rig import perturbed_model

    for plant in (flexible12, perturbed_model(flexible12, rel=0.2, seed=3)):
        r = hm.simulate(ref, 2.0, plant=plant, decimate=256)
        s = hm.simulate(ss, 2.0, plant=plant, decimate=256)
        assert _rel(s.w_final, r.w_final) < 1e-6
        assert np.any(np.abs(r.w_final) > 0)
        bias_r = average_relative_bias(r.w_final, ref.w_star())
        bias_s = average_relative_bias(s.w_final, ref.w_star())
        assert bias_s == pytest.approx(bias_r, rel=1e-6)


def test_the_hybrid_is_refused_naming_the_zeros_at_one(flexible12):
    with pytest.raises(ValueError, match=r"update='hybrid' cannot factor.*z = 1 \(\|z\| = 1\) x12: use update='fxlms'"):
        hm.design(hm.secondary_path_ss(flexible12), fs=6400.0, feedback=hm.SkyhookFeedback.for_model(flexible12),
                  n_ref=flexible12.n_floor, update="hybrid")
