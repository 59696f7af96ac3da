"""FxLMS, the second update algorithm behind the core's interface (crates/hardmount-core/src/
selftuning/fxlms.rs): the Rust kernel against the plain NumPy version of the same update
(reference.py, FilteredReferenceLms) on the guarded paths, the file round trip, and
convergence to the known optimum of a loop whose secondary path the controller knows."""
import numpy as np
import pytest
from scipy import signal

from hardmount import _core
from hardmount.selftuning.reference import ReferenceClosedLoop, ReferenceController

FS = 1000.0
H_SOS = signal.zpk2sos([], [0.99], 0.01)        # a weak integrator, pole at z = 0.99
BETA = 5.0


def _sec_sos(n_sens, n_act, g, sections=2):
    """S[s, j] = g[s, j] H (padded with an identity section), as (n_sens, n_act, k, 6)."""
    sec = np.zeros((n_sens, n_act, sections, 6))
    for s in range(n_sens):
        for j in range(n_act):
            sec[s, j, 0] = H_SOS[0] * [g[s, j], g[s, j], g[s, j], 1, 1, 1]
            sec[s, j, 1:] = [1, 0, 0, 1, 0, 0]
    return sec


def _kwargs(n_ref=2, n_sens=2, n_act=2, g=None, mu_bar=0.05, **extra):
    g = np.eye(n_sens, n_act) if g is None else g
    return dict(n_ref=n_ref, n_sens=n_sens, n_act=n_act, h_sos=H_SOS, beta=BETA, update="fxlms",
                sec_sos=_sec_sos(n_sens, n_act, g), mu_bar=mu_bar, eps=1e-6, **extra)


def _rel(x, ref):
    x, ref = np.asarray(x, float), np.asarray(ref, float)
    return float(np.max(np.abs(x - ref)) / max(np.max(np.abs(ref)), 1e-300))


def test_open_loop_steps_match_the_numpy_update():
    rng = np.random.default_rng(1)
    kw = _kwargs(g=np.array([[1.0, 0.3], [-0.2, 0.7]]))
    rust, ref = _core.SelfTuningController(**kw), ReferenceController(**kw)
    assert rust.update == "fxlms" and rust.n_regressor == 4
    a0, a1 = rng.standard_normal((2, 3000)), rng.standard_normal((2, 3000))
    a1[1, 1000:1010] = np.nan  # a burst of bad data: hold, then the bumpless resume
    for k in range(a0.shape[1]):
        u_r, j_r = rust.step(a0[:, k], a1[:, k])
        u_n, j_n = ref.step(a0[:, k], a1[:, k])
        assert np.allclose(u_r, u_n, rtol=1e-9, atol=1e-12) and j_r == pytest.approx(j_n, rel=1e-9), k
        assert rust.faults == ref.faults, k
    assert _rel(rust.weights, ref.weights) < 1e-9
    assert np.any(rust.weights != 0) and rust.fault_counts["HOLDING"] == 10


def test_closed_loop_matches_the_numpy_loop():
    rng = np.random.default_rng(2)
    kw = _kwargs(n_ref=1, n_sens=1, n_act=1, g=np.array([[0.8]]), guard={"u_max": 0.5})
    A = np.array([[0.9, 0.0], [0.0, -0.5]])
    B = np.array([[1.0, 0.0], [0.5, 1.0]])
    C = np.array([[0.4, -0.3]])
    D = np.array([[0.2, 0.8]])
    m = dict(plant_a=A, plant_b=B, plant_c=C, plant_d=D)
    rust = _core.ClosedLoop(controller=_core.SelfTuningController(**kw), **m)
    ref = ReferenceClosedLoop(controller=ReferenceController(**kw), **m)
    a0 = rng.standard_normal((1, 4000))
    n1 = 1e-3 * rng.standard_normal((1, 4000))
    n1[0, 2000:2005] = np.nan
    got = rust.run(a0, n1=n1, record=True, decimate=50)
    want = ref.run(a0, n1=n1, record=True, decimate=50)
    for key in ("u", "J", "w_hist", "w_final", "u_max_abs"):
        assert _rel(got[key], want[key]) < 1e-9, key
    assert np.array_equal(got["fault_mask"], want["fault_mask"])
    assert got["fault_counts"]["SATURATED"] > 0 and got["fault_counts"]["HOLDING"] == 5


def test_converges_to_the_known_optimum():
    """With a static secondary gain g and a disturbance path that the basis can represent
    exactly, FxLMS (knowing S = g H) must find W* = [w1, w2] and cancel the disturbance."""
    g, w_star = 0.8, np.array([0.6, -0.4])
    # The filtered reference of H's slow pole is strongly correlated: a small normalized step
    # (a large one diverges here, and the guard rolls it back).
    kw = _kwargs(n_ref=1, n_sens=1, n_act=1, g=np.array([[g]]), mu_bar=0.01)
    # The plant: x = [H-state of a0, H-state of (H a0)]; with H(z) = h (1 + z^-1)... use the
    # exact section: H = (b0 + b1 z^-1) / (1 - p z^-1), DF2T realization per stage.
    (b0, b1, _, _, a1_, _), p = H_SOS[0], -H_SOS[0, 4]
    # Stage 1: y1 = b0 a0 + s1, s1+ = b1 a0 + p y1 = (b1 + p b0) a0 + p s1.
    # Stage 2 on y1: y2 = b0 y1 + s2, s2+ = (b1 + p b0) y1 + p s2.
    # a1 = -g (w1 y1 + w2 beta y2) + g u. Poles p and p (identical): perturb stage 2 by 1e-9
    # so that the modal form has two 1x1 blocks; the optimum moves by ~1e-7.
    c = b1 + p * b0
    A = np.array([[p, 0.0], [c, p + 1e-9]])
    # A is lower triangular (not block diagonal): diagonalize it exactly.
    lam, V = np.linalg.eig(A)
    Vi = np.linalg.inv(V)
    Bx = np.array([c, c * b0])          # s+ input from a0 (stage 2 sees y1 = b0 a0 + s1)
    y1_c, y1_d = np.array([1.0, 0.0]), b0
    y2_c, y2_d = np.array([b0, 1.0]), b0 * b0
    C = -g * (w_star[0] * y1_c + w_star[1] * BETA * y2_c)
    Da0 = -g * (w_star[0] * y1_d + w_star[1] * BETA * y2_d)
    plant = dict(plant_a=np.diag(lam.real), plant_b=np.column_stack([Vi @ Bx, np.zeros(2)]).real,
                 plant_c=(C @ V).real[None, :], plant_d=np.array([[Da0, g]]))
    loop = _core.ClosedLoop(controller=_core.SelfTuningController(**kw), **plant)
    a0 = np.random.default_rng(3).standard_normal((1, 20000))
    frozen = _core.SelfTuningController(**kw, w0=w_star)
    frozen.freeze()
    at_optimum = _core.ClosedLoop(controller=frozen, **plant).run(a0[:, :5000], decimate=0)
    assert np.max(at_optimum["J"][100:]) < 1e-12, "the plant is built so that W* cancels P1"
    out = loop.run(a0, decimate=0)
    assert np.allclose(out["w_final"], w_star, atol=1e-5), out["w_final"]
    assert np.mean(out["J"][-5000:]) < 1e-9 * np.mean(out["J"][:500])
    assert out["faults_latched"] & _core.FAULT_FLAGS["DIVERGED"] == 0


def test_file_round_trip_keeps_the_update(tmp_path):
    c = _core.SelfTuningController(**_kwargs(), fs=FS, w0=np.arange(8.0))
    path = tmp_path / "fx.hmc"
    c.save(str(path))
    back = _core.controller_from_file(str(path))
    assert back.update == "fxlms" and back.file_crc == c.file_crc
    assert np.array_equal(back.initial_weights, np.arange(8.0))
    with pytest.raises(ValueError, match="sec_sos"):
        _core.SelfTuningController(**{**_kwargs(), "sec_sos": np.zeros((2, 2, 1, 5))})


def test_a_flipped_model_is_caught_by_the_floor_test_alike():
    """The model's sign flipped: d = a1 - S W psi grows with the runaway, so only the floor
    test (a1 per unit a0 against the level measured before adapting) sees it. The core and
    the NumPy guard agree sample for sample: the measuring phase holds the update, the
    floor-test runaways restore the trusted weights, and the second stops adaptation."""
    rng = np.random.default_rng(4)
    kw = _kwargs(n_ref=1, n_sens=1, n_act=1, g=np.array([[-0.8]]), mu_bar=0.2)
    m = dict(plant_a=np.array([[0.9]]), plant_b=np.array([[1.0, 0.0]]), plant_c=np.array([[0.4]]),
             plant_d=np.array([[0.0, 0.8]]))
    rust = _core.ClosedLoop(controller=_core.SelfTuningController(**kw), **m)
    ref = ReferenceClosedLoop(controller=ReferenceController(**kw), **m)
    a0 = rng.standard_normal((1, 20000))
    got, want = rust.run(a0, record=True, decimate=100), ref.run(a0, record=True, decimate=100)
    assert np.array_equal(got["fault_mask"], want["fault_mask"])
    for key in ("u", "J", "w_hist", "w_final"):
        assert _rel(got[key], want[key]) < 1e-9, key
    recovering = (np.asarray(got["fault_mask"]) & _core.FAULT_FLAGS["RECOVERING"]) != 0
    assert np.all(recovering[:1024]) and not recovering[1024]  # the measuring phase, then adapting
    diverged = np.flatnonzero(np.asarray(got["fault_mask"]) & _core.FAULT_FLAGS["DIVERGED"])
    assert diverged.size >= 2
    assert np.all(recovering[diverged[-1] + 1:]) and np.all(np.asarray(got["w_final"]) == 0)  # stopped, trusted w
