"""Plants from identified transfer functions, python-control systems and FRFs, against
independent forms: numpy.polyval and scipy.signal.freqz of b and a with the delay written
out as leading zeros, lfilter in the time domain, python-control's frequency response."""
import numpy as np
import pytest
import scipy.signal

import hardmount as hm
from hardmount.discrete import block_sizes
from hardmount.plant import paths_ss
from hardmount.selftuning.design import design_self_tuning, discrete_plant
from hardmount.selftuning.simulate import build_closed_loop

FS = 6400.0
DT = 1 / FS


def _pair(r, f_hz):
    """Coefficients of (1 - p z^-1)(1 - p* z^-1) for p = r exp(j 2 pi f dt)."""
    p = r * np.exp(2j * np.pi * f_hz * DT)
    return np.real(np.poly([p, np.conj(p)]))


def _rel(x, ref):
    x, ref = np.asarray(x), np.asarray(ref)
    return float(np.max(np.abs(x - ref)) / np.max(np.abs(ref)))


def _control_frf(sys, f):
    """python-control's own frequency response, (n_out, n_in, n_freq)."""
    resp = sys.frequency_response(2 * np.pi * f)
    return np.asarray(resp.complex if hasattr(resp, "complex") else resp.response).reshape(
        sys.noutputs, sys.ninputs, f.size)


def _freqz(b, a, delay, f):
    """The independent form: the delay written out as leading zeros of b."""
    _, h = scipy.signal.freqz(np.concatenate([np.zeros(delay), b]), a, worN=2 * np.pi * f * DT)
    return h


F = np.geomspace(1.0, 3000.0, 300)
# An identified-style plant: two resonances (80 Hz, 400 Hz), a zero at z = 1.6 (non-minimum
# phase), a0 = 2 (not normalized, as some tools write it) and 3 samples of input delay.
A_SISO = 2.0 * np.convolve(_pair(0.995, 80.0), _pair(0.98, 400.0))
B_SISO = 1e-3 * np.convolve([1.0, -1.6], [1.0, 0.5])


@pytest.fixture(scope="module")
def siso_delay3_nmp():
    return hm.discrete_tf(B_SISO, A_SISO, dt=DT, delay=3, input_names=["u"], output_names=["a1"])


@pytest.fixture(scope="module")
def mimo_2x2():
    """Two coupled channels with a common pair of modes, delays 1..3 samples."""
    den = [[np.convolve(_pair(0.99, 120.0), _pair(0.97, 700.0))] * 2] * 2
    num = [[[0.02, 0.01, -0.005], [0.004, -0.006]], [[0.003, 0.002], [0.015, -0.03, 0.02]]]
    return hm.discrete_tf_matrix(num, den, dt=DT, delay=[[1, 2], [2, 3]]), num, den


# -- discrete transfer functions -----------------------------------------------------
def test_freqresp_equals_freqz_and_polyval(siso_delay3_nmp):
    h = siso_delay3_nmp.freqresp(F)[0, 0]
    assert siso_delay3_nmp.freqresp(F).shape == (1, 1, F.size)
    zinv = np.exp(-2j * np.pi * F * DT)
    by_hand = zinv ** 3 * np.polyval(B_SISO[::-1], zinv) / np.polyval(A_SISO[::-1], zinv)
    assert _rel(h, _freqz(B_SISO, A_SISO, 3, F)) < 1e-12
    assert _rel(h, by_hand) < 1e-12
    dropped = _freqz(B_SISO, A_SISO, 0, F)
    assert np.max(np.abs(dropped - h) / np.abs(h)) > 1.0  # a dropped delay fails every check here


def test_sections_keep_gain_and_delay(siso_delay3_nmp):
    G = siso_delay3_nmp
    assert G.delay.tolist() == [[3]]
    assert G.gain[0, 0] == pytest.approx(B_SISO[0] / A_SISO[0], rel=1e-14)
    sos = G.sos[0][0]
    assert sos.shape[1] == 6 and np.allclose(sos[:, 3], 1.0) and np.allclose(sos[:, 0], 1.0)
    zinv = np.exp(-2j * np.pi * F * DT)
    _, h_sos = scipy.signal.sosfreqz(sos, worN=2 * np.pi * F * DT)
    # 1e-10: the expanded a(z^-1), with four roots near z = 1, is what loses digits here
    assert _rel(G.gain[0, 0] * zinv ** 3 * h_sos, _freqz(B_SISO, A_SISO, 3, F)) < 1e-10
    assert G.dcgain()[0, 0] == pytest.approx(B_SISO.sum() / A_SISO.sum(), rel=1e-12)


def test_leading_zeros_of_b_are_delay(siso_delay3_nmp):
    G = hm.discrete_tf(np.concatenate([[0.0, 0.0], B_SISO]), A_SISO, dt=DT, delay=1)
    assert G.delay.tolist() == [[3]]
    assert _rel(G.freqresp(F), siso_delay3_nmp.freqresp(F)) < 1e-14


def test_zero_outside_unit_circle_reported(siso_delay3_nmp):
    assert not siso_delay3_nmp.is_minimum_phase
    (i, j, z), = siso_delay3_nmp.nonminimum_phase_zeros
    assert (i, j) == (0, 0) and z == pytest.approx(1.6, rel=1e-12)
    assert "outside the unit circle" in repr(siso_delay3_nmp)
    assert hm.discrete_tf([1.0, 0.5], A_SISO, dt=DT).is_minimum_phase


@pytest.mark.filterwarnings("ignore::scipy.signal.BadCoefficients")  # dfreqresp goes through b, a
def test_state_space_keeps_delay(siso_delay3_nmp):
    S = siso_delay3_nmp.to_state_space()
    assert S.is_discrete and S.dt == DT
    assert S.n_states == max(3 + 2, 4)  # minimal: max(delay + deg b, deg a)
    h = _freqz(B_SISO, A_SISO, 3, F)
    assert _rel(S.freqresp(F)[0, 0], h) < 1e-10
    _, hd = scipy.signal.dfreqresp((S.A, S.B, S.C, S.D, DT), w=2 * np.pi * F * DT)
    assert _rel(hd, h) < 1e-10
    # time domain: the impulse response starts 3 samples late, as lfilter of b and a says
    N = 200
    imp = np.zeros(N)
    imp[0] = 1.0
    x, y = np.zeros(S.n_states), np.empty(N)
    for k in range(N):
        y[k] = (S.C @ x + S.D[:, 0] * imp[k])[0]
        x = S.A @ x + S.B[:, 0] * imp[k]
    ref = scipy.signal.lfilter(np.concatenate([np.zeros(3), B_SISO]), A_SISO, imp)
    # the minimal realization splits H into an FIR part and R/a, whose first samples cancel
    # to rounding
    assert np.max(np.abs(y[:3])) < 1e-12 * np.max(np.abs(y))
    assert y[3] == pytest.approx(B_SISO[0] / A_SISO[0], rel=1e-12)
    assert _rel(y, ref) < 1e-10


def test_mimo_matrix_against_each_element(mimo_2x2):
    G, num, den = mimo_2x2
    delays = [[1, 2], [2, 3]]
    H = G.freqresp(F)
    assert H.shape == (2, 2, F.size) and G.delay.tolist() == delays
    for i in range(2):
        for j in range(2):
            assert _rel(H[i, j], _freqz(np.asarray(num[i][j]), den[i][j], delays[i][j], F)) < 1e-12
    S = G.to_state_space()
    assert _rel(S.freqresp(F), H) < 1e-10
    M = hm.to_modal(S)
    block_sizes(M.A)
    assert _rel(M.freqresp(F), H) < 1e-9


def test_mimo_against_python_control(mimo_2x2):
    control = pytest.importorskip("control")
    G, num, den = mimo_2x2
    delays = [[1, 2], [2, 3]]
    # in python-control's form: powers of z, numerator and denominator padded to one length
    nums, dens = [[None] * 2 for _ in range(2)], [[None] * 2 for _ in range(2)]
    for i in range(2):
        for j in range(2):
            b = np.concatenate([np.zeros(delays[i][j]), num[i][j]])
            L = max(b.size, len(den[i][j]))
            nums[i][j] = np.pad(b, (0, L - b.size))
            dens[i][j] = np.pad(den[i][j], (0, L - len(den[i][j])))
    tf = control.tf(nums, dens, DT)
    ref = _control_frf(tf, F)
    assert _rel(G.freqresp(F), ref) < 1e-10
    S = hm.as_state_space(tf)
    assert _rel(hm.to_modal(S).freqresp(F), ref) < 1e-9


def test_discrete_tf_refusals():
    with pytest.raises(ValueError, match=r"a\[0\] must be nonzero"):
        hm.discrete_tf([1.0], [0.0, 1.0], dt=DT)
    with pytest.raises(ValueError, match="whole number of samples"):
        hm.discrete_tf([1.0], [1.0, -0.5], dt=DT, delay=1.5)
    with pytest.raises(ValueError, match="positive sample time"):
        hm.discrete_tf([1.0], [1.0, -0.5], dt=0.0)
    with pytest.raises(ValueError, match=r"2 x 2 matrix"):
        hm.discrete_tf_matrix([[[1.0], [1.0]], [[1.0], [1.0]]], [[[1.0], [1.0]], [[1.0], [1.0]]], dt=DT,
                              delay=[1, 2])
    with pytest.raises(ValueError, match="2 names"):
        hm.discrete_tf_matrix([[[1.0], [1.0]]], [[[1.0], [1.0]]], dt=DT, input_names=["u"])


# -- as_state_space ------------------------------------------------------------------
def test_as_state_space_forms(rigid6):
    P2 = hm.secondary_path_ss(rigid6)
    assert hm.as_state_space(P2) is P2
    control = pytest.importorskip("control")
    f = hm.log_frequencies(1.0, 1000.0, 60)
    for sys in (P2, P2.discretize(DT, "zoh")):
        c = sys.to_control()
        ref = _control_frf(c, f)
        assert _rel(hm.as_state_space(c).freqresp(f), ref) < 1e-10
    tf = control.tf([[[1.0, 0.0, 4e4], [2.0, 1.0]], [[0.0, 3.0], [1.0]]],
                    [[[1.0, 8.0, 4e4], [1.0, 20.0]], [[1.0, 5.0], [1.0, 1.0, 1e4]]])
    S = hm.as_state_space(tf)
    assert not S.is_discrete and S.n_inputs == 2 and S.n_outputs == 2
    assert _rel(S.freqresp(f), _control_frf(tf, f)) < 1e-10


def test_as_state_space_refuses_other_things():
    with pytest.raises(TypeError, match="cannot make a state-space plant from a ndarray; accepted: a hardmount"):
        hm.as_state_space(np.eye(2))
    control = pytest.importorskip("control")
    with pytest.raises(ValueError, match="dt=True"):
        hm.as_state_space(control.tf([1.0], [1.0, -0.5], True))
    with pytest.raises(ValueError, match=r"element \[0\]\[0\] of the transfer function is improper"):
        hm.as_state_space(control.tf([1.0, 0.0, 0.0], [1.0, -0.5], DT))


# -- to_modal ------------------------------------------------------------------------
def _dense(modal: hm.StateSpace, seed: int) -> hm.StateSpace:
    """The same system in a random dense basis."""
    T = np.random.default_rng(seed).standard_normal((modal.n_states, modal.n_states))
    Ti = np.linalg.inv(T)
    return hm.StateSpace(Ti @ modal.A @ T, Ti @ modal.B, modal.C @ T, modal.D, modal.dt, modal.method)


@pytest.mark.parametrize("discrete", [False, True])
def test_to_modal_keeps_the_response(flexible12, discrete):
    P = paths_ss(flexible12)  # dense companion-like A from M, D, K
    if discrete:
        P = _dense(discrete_plant(flexible12, FS, "zoh"), seed=1)
    f = hm.log_frequencies(0.5, 2500.0, 200)
    M = hm.to_modal(P)
    sizes = block_sizes(M.A)
    assert sum(sizes) == P.n_states and max(sizes) == 2
    assert np.allclose(np.sort_complex(M.poles()), np.sort_complex(P.poles()), rtol=1e-9)
    assert _rel(M.freqresp(f), P.freqresp(f)) < 1e-9
    control = pytest.importorskip("control")
    ref = _control_frf(P.to_control(), f)
    assert _rel(M.freqresp(f), ref) < 1e-9


def test_to_modal_refuses_unstable():
    A = np.array([[0.5, 0.1, 0.0], [0.2, 1.2, 0.3], [0.0, 0.1, 0.4]])
    sys = hm.StateSpace(A, np.ones((3, 1)), np.ones((1, 3)), [[0.0]], DT, "direct")
    bad = np.linalg.eigvals(A)
    bad = bad[np.abs(bad) >= 1][0].real
    with pytest.raises(ValueError, match=f"needs a stable system; poles on or outside the unit circle: {bad:.6g}"):
        hm.to_modal(sys)
    with pytest.raises(ValueError, match="closed right half-plane"):
        hm.to_modal(hm.StateSpace([[1.0, 2.0, 0.0], [0.0, -1.0, 1.0], [1.0, 0.0, -3.0]],
                                  np.ones((3, 1)), np.ones((1, 3)), [[0.0]]))


def test_to_modal_realizes_a_defective_group_as_a_chain():
    """A triple pole as a Jordan block, in coordinates where it is dense (an orthogonal
    similarity): no modal basis, so a chain of three 1x1 blocks coupled one way; the old
    advice to perturb the poles is gone, and the frequency response is the original's."""
    J = np.array([[0.5, 1.0, 0.0], [0.0, 0.5, 1.0], [0.0, 0.0, 0.5]])  # one Jordan block
    Q, _ = np.linalg.qr(np.random.default_rng(5).standard_normal((3, 3)))
    sys = hm.StateSpace(Q.T @ J @ Q, Q.T @ np.ones((3, 1)), np.ones((1, 3)) @ Q, [[0.0]], DT, "direct")
    M = hm.to_modal(sys)
    assert M.n_states == 3 and np.allclose(np.diag(M.A), 0.5, rtol=1e-6)
    assert not np.any(np.triu(M.A, 1)) and np.all(np.diag(M.A, -1) != 0)  # one-way, below the diagonal
    f = np.linspace(0.0, 0.5 / DT, 301)
    z = np.exp(2j * np.pi * f * DT)
    want = 3 / (z - 0.5) + 2 / (z - 0.5) ** 2 + 1 / (z - 0.5) ** 3  # 1^T (zI - J)^-1 1
    assert np.max(np.abs(M.freqresp(f)[0, 0] - want)) <= 1e-10 * np.max(np.abs(want))
    assert hm.to_modal(M) is M  # a chain is the core's form already


def test_to_modal_keeps_a_delay_chain():
    """A delay's shift register is a one-way chain at z = 0: the core runs it as it is."""
    ok = hm.discrete_tf([1.0, 0.5], [1.0], dt=DT, delay=1).to_state_space()  # z^-1 + 0.5 z^-2
    assert block_sizes(hm.to_modal(ok).A) == [2]
    shift = hm.discrete_tf([1.0], [1.0], dt=DT, delay=5).to_state_space()
    assert hm.to_modal(shift) is shift


# -- fit_frf -------------------------------------------------------------------------
def test_fit_frf_exact_order_continuous_mimo(rigid6):
    """P2 of the rigid platform (6 x 6, biproper; 12 states, two pairs repeated, so its common
    denominator has 4 distinct pairs) from its FRF alone."""
    P2 = hm.secondary_path_ss(rigid6)
    f = hm.log_frequencies(0.5, 500.0, 300)
    fit = hm.fit_frf(f, P2.freqresp(f), order=8)
    check = hm.log_frequencies(0.7, 450.0, 157)  # frequencies the fit has not seen
    assert fit.error < 1e-6
    assert _rel(fit.sys.freqresp(check), P2.freqresp(check)) < 1e-6
    block_sizes(fit.sys.A)
    true, found = P2.poles(), fit.sys.poles()
    gap = lambda p, ref: np.min(np.abs(ref - p)) / abs(p)  # noqa: E731
    assert max(gap(p, true) for p in found) < 1e-6 and max(gap(p, found) for p in true) < 1e-6


def test_fit_frf_exact_order_discrete_siso_with_delay(siso_delay3_nmp):
    f = np.linspace(2.0, 3100.0, 400)
    fit = hm.fit_frf(f, siso_delay3_nmp.freqresp(f)[0, 0], order=5, dt=DT)  # 4 poles + 1 at z = 0
    assert fit.sys.is_discrete and fit.sys.dt == DT
    assert fit.error < 1e-6
    assert _rel(fit.sys.freqresp(F)[0, 0], _freqz(B_SISO, A_SISO, 3, F)) < 1e-6


def test_fit_frf_noisy_error_at_noise_level(mimo_2x2):
    G = mimo_2x2[0]
    f = np.linspace(5.0, 3000.0, 600)
    H = G.freqresp(f)
    sigma = 0.01  # 1 % complex noise, relative to each frequency's largest element
    rng = np.random.default_rng(7)
    noise = (rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape)) / np.sqrt(2)
    Hn = H + sigma * np.abs(H).max(axis=(0, 1)) * noise
    fit = hm.fit_frf(f, Hn, order=7, dt=DT)  # 4 poles + up to 3 at z = 0 for the delays
    level = np.sqrt(np.sum(np.abs(Hn - H) ** 2 / np.abs(H).max(axis=(0, 1)) ** 2)
                    / np.sum(np.abs(Hn) ** 2 / np.abs(H).max(axis=(0, 1)) ** 2))
    assert 0.8 * level < fit.error < 1.1 * level
    truth = np.abs(fit.sys.freqresp(f) - H).max(axis=(0, 1)) / np.abs(H).max(axis=(0, 1))
    assert np.sqrt(np.mean(truth ** 2)) < 0.5 * sigma  # the fit averages the noise out


def test_fit_frf_weights_leave_out_a_corrupted_band(siso_delay3_nmp):
    """Weight 0 on a band of corrupted data: the fit follows the rest, exactly."""
    f = np.linspace(2.0, 3100.0, 400)
    H = siso_delay3_nmp.freqresp(f)[0, 0]
    bad = (f > 500) & (f < 700)
    Hc = np.where(bad, 10 * H, H)
    w = np.where(bad, 0.0, 1 / np.abs(H))
    assert hm.fit_frf(f, Hc, order=5, dt=DT).error > 0.1
    fit = hm.fit_frf(f, Hc, order=5, dt=DT, weights=w)
    assert fit.error < 1e-6
    assert _rel(fit.sys.freqresp(f[bad])[0, 0], H[bad]) < 1e-6


def test_fit_frf_refusals():
    f = np.linspace(1.0, 100.0, 50)
    with pytest.raises(ValueError, match=r"H must have shape \(n_freq,\) or"):
        hm.fit_frf(f, np.ones(49), order=2)
    with pytest.raises(ValueError, match="below the Nyquist frequency 50 Hz"):
        hm.fit_frf(f, np.ones(50), order=2, dt=0.01)
    with pytest.raises(ValueError, match="order must be a positive whole number"):
        hm.fit_frf(f, np.ones(50), order=0)
    with pytest.raises(ValueError, match="too few to fit"):
        hm.fit_frf(f[:3], np.ones(3), order=6)


# -- the closed loop around any plant ----------------------------------------------------
def test_closed_loop_any_realization_matches_mechanical(flexible12):
    """The closed loop around the model's own plant given as a continuous dense StateSpace,
    a dense discrete one and a python-control system equals the MechanicalModel path."""
    d = design_self_tuning(flexible12, n=5, method="bilinear", mu_bar=0.05)
    a0 = np.random.default_rng(3).standard_normal((6, 1600))
    ref = build_closed_loop(d).run(a0, decimate=32)
    plants = [paths_ss(flexible12), _dense(discrete_plant(flexible12, d.fs, d.method), seed=2)]
    if pytest.importorskip("control"):
        plants.append(plants[1].to_control())
    for P in plants:
        out = build_closed_loop(d, P).run(a0, decimate=32)
        assert _rel(np.asarray(out["w_hist"]), np.asarray(ref["w_hist"])) < 1e-7
        assert _rel(np.asarray(out["J"]), np.asarray(ref["J"])) < 1e-7


def test_closed_loop_around_identified_plant():
    """A SISO plant [P1 P2] identified in z^-1, P2 with 3 samples of delay and a zero at
    z = 1.6: the core's recorded a1 equals lfilter of b and a applied to a0 and u."""
    small = hm.MechanicalModel([[2.0]], [[8.0]], [[4e4]], [[8.0]], [[4e4]], [[1.0]])
    d = design_self_tuning(small, n=2, feedback=None)
    b1, a1 = [2e-3, 1e-3], np.convolve(_pair(0.995, 20.0), [1.0])
    plant = hm.discrete_tf_matrix([[b1, B_SISO]], [[a1, A_SISO]], dt=d.dt, delay=[[0, 3]])
    loop = build_closed_loop(d, plant, w0=[0.3, -2.0])
    loop.freeze()
    a0 = np.random.default_rng(5).standard_normal((1, 3000))
    out = loop.run(a0, decimate=0, record=True)
    u = np.asarray(out["u"])[0]
    assert np.max(np.abs(u)) > 0
    from_u = np.asarray(out["a1m"])[0] - scipy.signal.lfilter(b1, a1, a0[0])
    ref = scipy.signal.lfilter(np.concatenate([np.zeros(3), B_SISO]), A_SISO, u)
    assert _rel(from_u, ref) < 1e-9
    # u is slow (weak integrators), so a dropped delay shows as 0.6 %, far above the 1e-9
    assert _rel(scipy.signal.lfilter(B_SISO, A_SISO, u), ref) > 1e-3


def test_closed_loop_refuses_wrong_dt_and_unstable_plant():
    small = hm.MechanicalModel([[2.0]], [[8.0]], [[4e4]], [[8.0]], [[4e4]], [[1.0]])
    d = design_self_tuning(small, n=2, feedback=None)
    plant = hm.discrete_tf_matrix([[[1.0], [1.0]]], [[[1.0, -0.5], [1.0, -0.5]]], dt=2 * d.dt)
    with pytest.raises(ValueError, match="plant must be discrete with dt = 0.00015625 s"):
        build_closed_loop(d, plant)
    unstable = hm.discrete_tf_matrix([[[1.0], [1.0]]], [[[1.0, -0.5], [1.0, -1.1]]], dt=d.dt)
    with pytest.raises(ValueError, match="poles on or outside the unit circle: 1.1"):
        build_closed_loop(d, unstable)


# -- hostile input: refused in one line, before anything is built ------------------------
def test_max_lag_is_the_cores_delay_line_limit():
    """hm.MAX_LAG states the core's MAX_LAG once in Python (the bindings do not expose it)."""
    import pathlib
    import re

    src = (pathlib.Path(__file__).parents[1] / "crates" / "hardmount-core" / "src" / "input_lags.rs").read_text()
    m = re.search(r"pub const MAX_LAG: usize = 1 << (\d+);", src)
    assert m is not None and hm.MAX_LAG == 1 << int(m.group(1))


@pytest.mark.parametrize("delay, match", [
    (10**9, r"delay = 1000000000 samples is above the limit of 65536: the core's delay-line limit MAX_LAG"),
    (10**6, r"delay = 1000000 samples is above the limit of 65536"),
    (float("inf"), r"delay must be a whole number of samples >= 0, got inf"),
    (2.5, r"delay must be a whole number of samples >= 0, got 2.5"),
    (-1, r"delay must be a whole number of samples >= 0, got -1"),
    (2 + 1j, r"delay must be a whole number of samples >= 0"),
])
def test_delays_beyond_the_delay_line_or_not_whole_are_refused(delay, match):
    with pytest.raises(ValueError, match=match):
        hm.discrete_tf([1.0], [1.0, -0.5], dt=DT, delay=delay)
    with pytest.raises(ValueError, match=match.replace("delay", r"delay\[0\]\[0\]", 1)):
        hm.discrete_tf_matrix([[[1.0]]], [[[1.0, -0.5]]], dt=DT, delay=[[delay]])


def test_leading_zeros_count_in_the_delay_limit():
    b = np.zeros(10)
    b[-1] = 1.0
    with pytest.raises(ValueError, match=r"delay = 65530 plus b's 9 leading zeros is 65539 samples, above .* 65536"):
        hm.discrete_tf(b, [1.0], dt=DT, delay=hm.MAX_LAG - 6)
    assert hm.discrete_tf([1.0], [1.0, -0.5], dt=DT, delay=hm.MAX_LAG).delay[0, 0] == hm.MAX_LAG


def test_complex_coefficients_and_empty_matrices_are_refused():
    with pytest.raises(ValueError, match="b has complex entries"):
        hm.discrete_tf(np.array([1.0 + 0.5j]), [1.0, -0.5], dt=DT)
    with pytest.raises(ValueError, match=r"a\[0\]\[1\] has complex entries"):
        hm.discrete_tf_matrix([[[1.0], [1.0]]], [[[1.0], [1.0, 0.2j]]], dt=DT)
    with pytest.raises(ValueError, match="B is 1 x 0: a plant needs at least one input"):
        hm.discrete_tf_matrix([[]], [[]], dt=DT)


@pytest.mark.parametrize("dt", [0, 1, True])
def test_python_control_transfer_functions_keep_their_sample_time(dt):
    """z = -0.5 at dt = 1 stays a discrete pole (True == 1 in Python must not make it s = -0.5)."""
    control = pytest.importorskip("control")
    tf = control.tf([1.0], [1.0, 0.5], dt)
    if dt is True:
        with pytest.raises(ValueError, match=r"dt=True.*give its sample time"):
            hm.as_state_space(tf)
        with pytest.raises(ValueError, match=r"dt=True"):
            hm.to_lagged_modal(tf)
        P = hm.as_state_space(tf, dt=0.5)
        assert P.dt == 0.5 and hm.to_lagged_modal(tf, dt=0.5).dt == 0.5
    else:
        P = hm.as_state_space(tf)
        assert P.dt == float(dt)
    assert np.allclose(P.poles(), [-0.5])
    if dt is not True and dt > 0:
        f = np.array([0.05, 0.2])
        assert np.allclose(P.freqresp(f)[0, 0], 1 / (np.exp(2j * np.pi * f) + 0.5))


def _frf_data():
    f = np.geomspace(1.0, 100.0, 40)
    return f, 1.0 / (1.0 + 2j * np.pi * f / 20.0)


@pytest.mark.parametrize("H, weights, match", [
    ("zeros", None, "H is zero at every frequency with a nonzero weight: there is nothing to fit"),
    ("data", "zeros", "H is zero at every frequency with a nonzero weight"),
    ("data", "negative", r"weights must be finite and >= 0"),
    ("data", "short", r"weights must have shape \(40,\) \(one per frequency\) or H's \(1, 1, 40\), got \(7,\)"),
    ("data", "few", r"2 frequencies with a nonzero weight are too few to fit 4 poles; give at least 5"),
])
def test_fit_frf_refuses_data_with_nothing_to_fit(H, weights, match):
    f, h = _frf_data()
    H = np.zeros_like(h) if H == "zeros" else h
    w = {None: None, "zeros": np.zeros(f.size), "negative": -np.ones(f.size), "short": np.ones(7),
         "few": np.r_[1.0, 1.0, np.zeros(f.size - 2)]}[weights]
    with pytest.raises(ValueError, match=match):
        hm.fit_frf(f, H, order=4, weights=w)
    # the same data with proper weights fits
    assert hm.fit_frf(f, h, order=1).error < 1e-8


def test_fit_frf_order_must_be_whole():
    f, h = _frf_data()
    with pytest.raises(ValueError, match="order must be a positive whole number of poles, got 1.5"):
        hm.fit_frf(f, h, order=1.5)
