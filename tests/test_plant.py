import numpy as np
import pytest

import hardmount as hm
from conftest import rel_err

PATHS = [
    (hm.compliance_ss, hm.compliance_direct),
    (hm.primary_path_ss, hm.primary_path_direct),
    (hm.secondary_path_ss, hm.secondary_path_direct),
]


@pytest.mark.parametrize("model_name", ["flexible12", "rigid6"])
@pytest.mark.parametrize("realize, direct", PATHS, ids=["G", "P1", "P2"])
def test_realization_matches_direct_evaluation(request, model_name, realize, direct, freq_0p1_3k):
    """eqs. (7)-(8): the state space and (M s^2 + D s + K)^-1 agree to 1e-9 relative."""
    model = request.getfixturevalue(model_name)
    assert rel_err(realize(model).freqresp(freq_0p1_3k), direct(model, freq_0p1_3k)) < 1e-9


def test_discrete_paths_record_method(flexible12):
    P2 = hm.secondary_path_ss(flexible12)
    T = 1 / 6400
    for method in ("zoh", "bilinear"):
        P2d = P2.discretize(T, method)
        assert P2d.method == method and P2d.is_stable()
    # bilinear: the continuous response at the warped frequency, including the double zero
    f = np.array([0.01, 1.0, 100.0])
    warped = np.tan(np.pi * f * T) / (np.pi * T)
    assert rel_err(P2.discretize(T, "bilinear").freqresp(f), P2.freqresp(warped)) < 1e-6
    # zoh keeps one zero exactly at z = 1 (a held constant force gives no steady acceleration)
    assert np.max(np.abs(P2.discretize(T, "zoh").dcgain())) < 1e-9 * np.max(np.abs(P2.D))


def test_floor_motion_passes_statically(flexible12):
    """K0 equals the platform stiffness and nothing else pulls on x1: at DC the platform follows the floor."""
    assert np.allclose(hm.primary_path_ss(flexible12).dcgain(), np.eye(6), atol=1e-9)


def test_secondary_path_double_zero_at_origin(flexible12):
    """P2 = s^2 G B: 40 dB/decade at low frequency in every channel."""
    f = np.array([1e-3, 1e-2])
    mag = np.abs(hm.secondary_path_ss(flexible12).freqresp(f)).max(axis=(0, 1))
    assert np.isclose(20 * np.log10(mag[1] / mag[0]), 40.0, atol=0.01)


def test_secondary_path_is_biproper(flexible12):
    """Acceleration responds directly to force: D = [I 0] M^-1 [I; 0] B."""
    P2 = hm.secondary_path_ss(flexible12)
    Minv = np.linalg.inv(flexible12.M)
    assert np.allclose(P2.D, Minv[:6, :6] @ flexible12.B)
    assert np.linalg.matrix_rank(P2.D) == 6


def test_dynamic_stiffness_inverse(flexible12, freq_0p1_3k):
    """G^-1 = Z11 - Z12 Z22^-1 Z21 inverts G."""
    G = hm.compliance_direct(flexible12, freq_0p1_3k)
    Ginv = hm.plant.dynamic_stiffness_inverse(flexible12, freq_0p1_3k)
    prod = np.einsum("ijf,jkf->ikf", G, Ginv)
    assert rel_err(prod, np.broadcast_to(np.eye(6)[:, :, None], prod.shape)) < 1e-9


def test_clamped_antiresonances(flexible12):
    """Zeros of G are the internal modes with x1 clamped: about 131, 137 and 298 Hz."""
    import scipy.linalg

    lam = scipy.linalg.eigh(flexible12.K[6:, 6:], flexible12.M[6:, 6:], eigvals_only=True)
    f = np.sqrt(lam) / (2 * np.pi)
    for expected in (131, 137, 298):
        assert np.min(np.abs(f - expected)) / expected < 0.02


@pytest.mark.parametrize("model_name", ["flexible12", "rigid6"])
def test_shared_state_paths(request, model_name, freq_0p1_3k):
    """[P1 P2] on one state vector equals the two realizations side by side."""
    model = request.getfixturevalue(model_name)
    P = hm.plant.paths_ss(model)
    assert P.n_states == 2 * model.n_dof
    R = P.freqresp(freq_0p1_3k)
    assert rel_err(R[:, :model.n_floor], hm.primary_path_direct(model, freq_0p1_3k)) < 1e-8
    assert rel_err(R[:, model.n_floor:], hm.secondary_path_direct(model, freq_0p1_3k)) < 1e-9
