"""Design-time checks (hardmount.selftuning.checks): feedback-loop stability, SPR (43),
minimum phase; and their refusals in simulate and export."""
import dataclasses
import subprocess
import sys
import warnings

import numpy as np
import pytest

import hardmount as hm
from hardmount import cli
from hardmount.export import export_controller
from hardmount.selftuning.checks import DesignCheckError, check_design, feedback_loop_poles

# A rigid 25 kg table on three vertical mounts, q = [z, Rx, Ry]; vertical motion at a point
# (x, y) is z + y Rx - x Ry. Mounts (and, with R1 = I, the sensors' coordinates) at MOUNTS;
# the three vertical actuators at ACTUATORS, elsewhere under the table.
MOUNTS = np.array([[0.25, 0.15], [-0.25, 0.15], [0.05, -0.2]])        # m
ACTUATORS = np.array([[-0.2, -0.1], [0.3, -0.1], [-0.05, 0.25]])      # m
MASS, INERTIA = 25.0, (0.6, 0.9)                                       # kg, kg m^2
K_MOUNT, D_MOUNT = 2e5, 120.0                                          # N/m, N s/m per mount


def _rows(points):
    return np.column_stack([np.ones(len(points)), points[:, 1], -points[:, 0]])


def table(actuators=ACTUATORS, R1=None) -> hm.MechanicalModel:
    T = _rows(MOUNTS)
    K, D = K_MOUNT * T.T @ T, D_MOUNT * T.T @ T
    return hm.MechanicalModel(np.diag([MASS, *INERTIA]), D, K, D, K, _rows(actuators).T, R1,
                              name="table, actuators away from the sensors")


@pytest.fixture(scope="module")
def paper():
    return hm.design_self_tuning(hm.stewart_flexible())


@pytest.fixture(scope="module")
def non_collocated():
    return hm.design_self_tuning(table())


# -- the paper's plant passes everything ---------------------------------------------------
@pytest.mark.parametrize("method", ["bilinear", "zoh"])
def test_paper_design_passes_every_check(method):
    model = hm.stewart_flexible()
    design = hm.design_self_tuning(model, method=method)
    f = hm.log_frequencies(0.1, 3000.0, 200)
    for result in (check_design(design), check_design(design, model),
                   check_design(design, frf=(f, hm.secondary_path_direct(model, f)))):
        assert result.ok, result.problems
        assert all(c.ok for c in result.loops) and result.nonminimum_phase.size == 0
        result.raise_if_failed()
    assert len(check_design(design, model).loops) == 4  # P2hat and the plant, continuous and discrete
    assert check_design(design, model).spr.satisfied
    assert "ok" in repr(check_design(design)) and "SPR (43) satisfied" in repr(check_design(design, model))


def test_paper_loop_poles_are_those_of_the_closed_loop_frequency_response(paper):
    """Independent form: the closed-loop P2 (I + C P2)^-1 evaluated directly has its peaks
    where the state-space loop's lightly damped poles are."""
    P2, C = hm.secondary_path_ss(paper.model), paper.feedback.ss()
    p = feedback_loop_poles(P2, C)
    assert p.size == P2.n_states + C.n_states and np.all(p.real < 0)
    # a pole p makes det(I + C(s) P2(s)) vanish at s = p
    s = p[np.argmax(np.abs(p.imag))]
    L = C.evaluate([s])[:, :, 0] @ P2.evaluate([s])[:, :, 0]
    sv = np.linalg.svd(np.eye(L.shape[0]) + L, compute_uv=False)
    assert sv[-1] / sv[0] < 1e-6


def test_paper_zeros_are_the_clamped_internal_modes(paper):
    """P2 = s^2 G B: besides s = 0, its zeros are the modes of the internal coordinates with
    the platform clamped, the roots of det(M22 s^2 + D22 s + K22)."""
    m, p = paper.model, paper.model.n_platform
    M22, D22, K22 = m.M[p:, p:], m.D[p:, p:], m.K[p:, p:]
    n = M22.shape[0]
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(M22, K22), -np.linalg.solve(M22, D22)]])
    expected = np.sort_complex(np.linalg.eigvals(A))
    got = np.sort_complex(check_design(paper).zeros)
    np.testing.assert_allclose(got, expected, rtol=1e-6)


# -- a non-collocated plant ----------------------------------------------------------------
def test_non_collocated_default_r1_is_found_unstable(non_collocated):
    result = check_design(non_collocated)
    assert not result.ok and len(result.problems) == 1
    cont, disc = result.loops
    assert not cont.ok and not disc.ok
    assert np.all(cont.unstable.real > 0) and np.all(np.abs(disc.unstable) > 1)
    msg = result.problems[0]
    assert "R1^-1 is not collocated with B" in msg and "feedback=None" in msg and "Hz" in msg
    assert "\n" not in msg
    # the discrete poles are the continuous ones mapped by the bilinear transform, to O(dt^2)
    s_of_z = np.log(disc.unstable) * non_collocated.fs
    for s in cont.unstable[cont.unstable.imag >= 0]:
        assert np.min(np.abs(s_of_z - s)) < 0.02 * abs(s)


def test_the_remedies_named_do_work(non_collocated):
    msg = check_design(non_collocated).problems[0]
    B = non_collocated.model.B
    assert check_design(hm.design_self_tuning(table(R1=np.linalg.inv(B.T)))).ok
    kv = float(msg.split("lower kv (kv = ")[1].split(" ")[0])
    fb = hm.SkyhookFeedback(np.eye(3), kv=kv)
    assert check_design(hm.design_self_tuning(table(), feedback=fb)).ok
    assert not check_design(hm.design_self_tuning(table(), feedback=hm.SkyhookFeedback(np.eye(3), kv=10 * kv))).ok
    assert check_design(hm.design_self_tuning(table(), feedback=None)).ok


def test_collocated_actuators_pass():
    """Actuators at the mounts, R1 mapping the mount sensors to x1: B R1^-1 = T^T T."""
    T = _rows(MOUNTS)
    assert check_design(hm.design_self_tuning(table(MOUNTS, R1=np.linalg.inv(T)))).ok


def test_simulate_refuses_the_unstable_loop(non_collocated):
    with pytest.raises(DesignCheckError, match="not collocated with B") as info:
        hm.simulate(non_collocated, 1.0)
    assert isinstance(info.value, ValueError) and "\n" not in str(info.value)
    with pytest.raises(DesignCheckError, match="unstable"):
        hm.build_closed_loop(non_collocated)


def test_export_refuses_the_unstable_loop(non_collocated, tmp_path):
    out = tmp_path / "c.hmc"
    with pytest.raises(DesignCheckError, match="R1 so that R1\\^-1 = B\\^T"):
        export_controller(non_collocated, out)
    assert not out.exists()


def _cli(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_cli_export_refuses_in_one_line(tmp_path, capsys):
    model = tmp_path / "table.toml"
    table().save(model)
    out = tmp_path / "c.hmc"
    rc, _, err = _cli(capsys, "export", out, "--model", model)
    assert rc == 1 and err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("hardmount export: the skyhook feedback loop with P2hat is unstable")
    assert "not collocated with B" in err and not out.exists()
    proc = subprocess.run([sys.executable, "-m", "hardmount.cli", "export", str(out), "--model", str(model)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert "not collocated with B" in proc.stderr and not out.exists()


def test_cli_export_still_writes_the_paper_controller(tmp_path, capsys):
    rc, out, _ = _cli(capsys, "export", tmp_path / "p.hmc")
    assert rc == 0 and "wrote" in out


def test_plant_loop_is_checked_against_a_true_plant(paper):
    """The design from the paper's model, run on a plant whose actuator 0 pushes the other way."""
    m = paper.model
    B = m.B.copy()
    B[:, 0] *= -1
    result = check_design(paper, m.with_matrices(B=B))
    assert [c.ok for c in result.loops] == [True, True, False, False]
    assert any("with the plant is unstable" in p for p in result.problems)
    assert not result.spr.satisfied and result.spr.bands[0][0] == pytest.approx(0.1)


def test_sweep_plants_keep_the_loop_stable():
    """The sweep's perturbed plants (mounts and mass off by up to 10 %): every feedback loop
    stays stable, so nothing the sweep runs is refused."""
    from hardmount.experiment.rig import perturbed_model

    nominal = hm.stewart_flexible()
    design = hm.design_self_tuning(nominal)
    for seed in range(4):
        result = check_design(design, perturbed_model(nominal, 0.1, seed))
        assert all(c.ok for c in result.loops), (seed, result.problems)


def test_virtual_rig_fails_spr_only_near_the_sensor_low_pass():
    """The rig's sensor conditioning (Sec. 4.2.2: low-pass at 3 kHz) turns the phase of
    P2hat^-1 P2 past 90 degrees near its corner; in 1-1000 Hz (43) holds (Remark 2: N
    suppresses the rest)."""
    from hardmount.experiment.rig import VirtualRig

    rig = VirtualRig.paper(hm.stewart_flexible())
    design = hm.design_self_tuning(rig.nominal, fs=rig.fs, method=rig.method)
    result = check_design(design, rig.plant())
    assert all(c.ok for c in result.loops) and len(result.loops) == 3  # a discrete plant: no continuous loop
    f, lam = result.spr.freq_hz, result.spr.min_eigenvalue
    assert np.all(lam[(f > 1.0) & (f < 1000.0)] > 0)
    lo, hi = result.spr.bands[-1]
    assert 1000.0 < lo and hi == pytest.approx(rig.fs / 2)


# -- SPR (43) against an FRF ---------------------------------------------------------------
def test_spr_against_a_delayed_frf_fails_where_cos_w_tau_is_negative():
    """Without feedback, P2hat^-1 P2 = e^{-j w tau} I: (43) fails where cos(w tau) <= 0,
    first from 1/(4 tau) to 3/(4 tau)."""
    model = hm.stewart_flexible()
    design = hm.design_self_tuning(model, feedback=None)
    tau = 1e-3
    f = np.linspace(10.0, 1000.0, 991)
    H = hm.secondary_path_direct(model, f) * np.exp(-2j * np.pi * f * tau)
    result = check_design(design, frf=(f, H))
    assert not result.ok and "measured FRF" in result.problems[0]
    lo, hi = result.spr.bands[0]
    assert 250.0 <= lo <= 251.0 and 749.0 <= hi <= 750.0


def test_frf_shape_is_checked(paper):
    f = np.array([1.0, 2.0])
    with pytest.raises(ValueError, match=r"\(n_sens, n_act, n_freq\) = \(6, 6, 2\)"):
        check_design(paper, frf=(f, np.ones((6, 5, 2))))


def test_discrete_true_plant_is_compared_in_the_discrete_domain(paper):
    from hardmount.selftuning.design import discrete_plant

    P = discrete_plant(paper.model, paper.fs, paper.method)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = check_design(paper, P)
    assert result.ok and [c.dt for c in result.loops][2:] == [paper.dt]
    with pytest.raises(ValueError, match="dt = "):
        check_design(paper, hm.StateSpace(P.A, P.B, P.C, P.D, 2 * paper.dt, "bilinear"))


# -- minimum phase -------------------------------------------------------------------------
def test_undamped_internal_coordinate_is_not_minimum_phase():
    """An internal coordinate with no damping puts zeros of P2 on the imaginary axis: the
    error filter would have poles there."""
    m = hm.load_model(hm.example_model_path())
    D = m.D.copy()
    D[3, :] = D[:, 3] = 0.0  # the payload's damper removed
    D[0, 0] -= 80.0
    undamped = m.with_matrices(D=D)
    with pytest.raises(hm.RemarkOneError):  # the design itself refuses to invert it
        hm.design_self_tuning(undamped)
    # a design carrying that model as P2hat (made without design_self_tuning's own check)
    result = check_design(dataclasses.replace(hm.design_self_tuning(m), model=undamped))
    assert result.nonminimum_phase.size == 2
    assert any("not minimum phase" in p for p in result.problems)
    f_payload = np.sqrt(m.K[3, 3] / m.M[3, 3]) / (2 * np.pi)
    assert np.abs(result.nonminimum_phase[0]) / (2 * np.pi) == pytest.approx(f_payload, rel=1e-6)


def test_nominal_check_is_cached(paper):
    from hardmount.selftuning.checks import check_nominal

    assert check_nominal(paper) is check_nominal(paper)
