"""hardmount.identify on a simulated rig with a known plant: 2000 Hz, P2 with a delay of 3
samples, the accelerometer's double zero at z = 1 and a zero outside the unit circle, white
measurement noise on a1. The identified P2 is compared with the true one against a bound
derived from the output-error covariance of the true structure, the held-out fit against the
noise floor, and the attenuation tuned with the identified P2hat (on the TRUE plant) against
that tuned with the true P2hat."""
import numpy as np
import pytest
import scipy.signal as sig

import hardmount as hm
from hardmount.identify import identify

FS = 2000.0
DT = 1 / FS
SIGMA_V = 0.05  # noise on a1, relative to the noiseless a1's standard deviation
N = int(40 * FS)


def _true():
    """P1 (floor -> top): a low-pass through the mode, delay 1, DC gain 1; P2 (act -> top):
    z^-3 (1 - z^-1)^2 (0.5 + 0.9 z^-1) / a, zeros at 1, 1 and -1.8; one denominator."""
    r, th = 0.985, 2 * np.pi * 60 / FS
    a = np.real(np.poly([r * np.exp(1j * th), r * np.exp(-1j * th), 0.6]))
    b1 = np.array([0.02, 0.01])
    b1 = b1 * np.polyval(a[::-1], 1) / np.polyval(b1[::-1], 1)
    b2p = np.array([0.5, 0.9])
    b2 = np.convolve([1.0, -2.0, 1.0], b2p)
    tf = hm.discrete_tf_matrix([[list(b1), list(b2)]], [[list(a), list(a)]], dt=DT, delay=[[1, 3]])
    return tf, dict(a=a, b1=b1, b2p=b2p)


def _recording(seed=1):
    tf, _ = _true()
    rng = np.random.default_rng(seed)
    a0 = rng.standard_normal((1, N))
    u = np.sign(rng.standard_normal((1, N)))  # random binary excitation, white
    y = sum(sig.lfilter(np.r_[np.zeros(e.delay), e.b], e.a, x) for e, x in zip(tf.elements[0], (a0[0], u[0])))
    sigma_v = SIGMA_V * np.std(y)
    rec = hm.Recording(a0=a0, a1=(y + sigma_v * rng.standard_normal(N))[None], u=u, fs=FS,
                       a0_names=["floor"], a1_names=["top"], u_names=["act"])
    return rec, sigma_v, a0, u


@pytest.fixture(scope="module")
def identified():
    rec, sigma_v, a0, u = _recording()
    return identify(rec), rec, sigma_v, a0, u


def _p2_relative_std(f, n_fit, sigma_v, a0, u):
    """sigma(|dG2| / |G2|) per frequency from the asymptotic output-error covariance of the
    TRUE structure (Ljung, System Identification, 2nd ed., Sec. 9.2): Cov theta = sigma_v^2
    (Psi^T Psi)^-1 with Psi the gradient of the simulated a1 in theta = [a_1..a_3, b1 (2),
    b2' (2)] at the true theta, and dG2 = g^T dtheta, g the gradient of G2(e^jw)."""
    tf, p = _true()
    a, b1, b2p = p["a"], p["b1"], p["b2p"]
    x0, x1 = a0[0, :n_fit], sig.lfilter([1.0, -2.0, 1.0], [1.0], u[0, :n_fit])  # u through (1 - q^-1)^2
    y = sig.lfilter(np.r_[0.0, b1], a, x0) + sig.lfilter(np.r_[np.zeros(3), b2p], a, x1)
    cols = [-sig.lfilter(np.r_[np.zeros(k), 1.0], a, y) for k in (1, 2, 3)]
    cols += [sig.lfilter(np.r_[np.zeros(1 + k), 1.0], a, x0) for k in (0, 1)]
    cols += [sig.lfilter(np.r_[np.zeros(3 + k), 1.0], a, x1) for k in (0, 1)]
    Psi = np.column_stack(cols)[200:]  # after the start-up transient
    cov = sigma_v ** 2 * np.linalg.inv(Psi.T @ Psi)
    zi = np.exp(-2j * np.pi * f * DT)
    A = np.polyval(a[::-1], zi)
    F = (1 - zi) ** 2 * zi ** 3
    G2 = F * np.polyval(b2p[::-1], zi) / A
    g = np.zeros((7, f.size), complex)
    for k in (1, 2, 3):
        g[k - 1] = -zi ** k * G2 / A
    g[5], g[6] = F / A, F * zi / A
    var = np.real(np.einsum("if,ij,jf->f", g.conj(), cov, g))
    return np.sqrt(var) / np.abs(G2)


def test_orders_delays_and_zeros_at_one_are_found(identified):
    idf, *_ = identified
    o = idf.orders[0]
    assert (o["na"], o["nb"], o["delay"], o["zeros_at_one"]) == (3, 2, (1, 3), (0, 2))
    p2 = idf.plant.p2hat.elements[0][0]
    z = p2.zeros()
    assert np.sum(np.abs(z - 1) < 1e-6) == 2 and np.any(np.abs(z) > 1.5)  # exact zeros at 1, one outside
    assert idf.plant.input_names == ("floor", "act") and idf.plant.n_ref == 1


def test_identified_p2_is_within_the_derived_bound(identified):
    """|20 log10 |G2_id / G2|| <= 20 log10(1 + 4 sigma_rel(f)) over the whole band the binary
    excitation covers (0.5 Hz to 0.99 fs/2), sigma_rel from the output-error covariance; the
    phase likewise (4 sigma_rel radians)."""
    idf, rec, sigma_v, a0, u = identified
    f = np.geomspace(0.5, 0.99 * FS / 2, 400)
    true, _ = _true()
    G, Gi = true.freqresp(f)[0, 1], idf.plant.freqresp(f)[0, 1]
    s = _p2_relative_std(f, idf.n_estimation, sigma_v, a0, u)
    err_db = np.abs(20 * np.log10(np.abs(Gi / G)))
    bound_db = 20 * np.log10(1 + 4 * s)
    assert np.all(err_db <= bound_db), np.max(err_db / bound_db)
    assert np.all(np.abs(np.angle(Gi / G)) <= 4 * s)
    assert np.max(bound_db) < 0.2  # the bound is tight enough to mean something: 0.2 dB
    # and the estimate is not better than chance allows: the errors are of the order of sigma
    assert np.max(err_db / (20 * np.log10(1 + s))) > 0.1


def test_held_out_fit_reaches_the_noise_floor(identified):
    """The measured a1 is y + v with |v| / |y| = SIGMA_V: no model fits the held-out tail
    better than 100 (1 - SIGMA_V / sqrt(1 + SIGMA_V^2)) %; the identified one is within 0.3 %."""
    idf, *_ = identified
    floor = 100 * (1 - SIGMA_V / np.sqrt(1 + SIGMA_V ** 2))
    assert idf.fit_percent[0] == pytest.approx(floor, abs=0.3)
    assert idf.n_holdout == N - idf.n_estimation == round(0.3 * N)


def test_attenuation_with_the_identified_p2hat_is_within_1_db_of_the_true(identified):
    """hm.design of each plant's P2hat (its P1 picking the basis, as hardmount design does),
    each tuned by hm.simulate on the TRUE plant: the identified one within 1 dB of the true."""
    from hardmount.plant_file import plant_design
    from hardmount.selftuning.general import FILTERED_REFERENCE

    idf, *_ = identified
    true, _ = _true()
    out = {}
    for label, plant in (("true", hm.make_plant(true, n_ref=1)), ("identified", idf.plant)):
        d = plant_design(plant)
        tuned = hm.simulate(d, 40.0, plant=true, seed=7)
        off = hm.simulate(d, 40.0, plant=true, seed=7, adapt=False)
        tail = max(1, tuned.J.size // 10)
        out[label] = (d.update, d.basis, 10 * np.log10(np.mean(off.J[-tail:]) / np.mean(tuned.J[-tail:])))
    assert out["true"][:2] == out["identified"][:2] and out["true"][0] in FILTERED_REFERENCE
    assert out["true"][2] > 10.0
    assert abs(out["identified"][2] - out["true"][2]) < 1.0, out


def test_fir_structure_recovers_an_fir_plant():
    rng = np.random.default_rng(3)
    h1, h2 = np.array([0.3, -0.2, 0.1]), np.array([1.0, 0.5, -0.25, 0.125])
    n = 30000
    a0, u = rng.standard_normal((1, n)), rng.standard_normal((1, n))
    y = sig.lfilter(np.r_[0.0, 0.0, h1], 1, a0[0]) + sig.lfilter(np.r_[np.zeros(4), h2], 1, u[0])
    rec = hm.Recording(a0=a0, a1=(y + 0.01 * rng.standard_normal(n))[None], u=u, fs=1000.0)
    idf = identify(rec, structure="fir", max_order=2, zeros_at_one=0)
    e = idf.plant.system.elements[0]
    assert idf.plant.system.delay.tolist() == [[2, 4]]
    assert np.allclose(e[0].b[:3], h1, atol=3e-3) and np.allclose(e[1].b[:4], h2, atol=3e-3)
    assert np.all(np.abs(e[0].b[3:]) < 3e-3) and e[0].a.tolist() == [1.0]


@pytest.mark.parametrize("change, words", [
    (dict(u=None, u_names=None), "no u channels"),
    (dict(u=np.ones((1, 4000))), "u channel 'ch0' is constant"),
])
def test_unusable_recordings_are_refused(change, words):
    rng = np.random.default_rng(0)
    kw = dict(a0=rng.standard_normal((1, 4000)), a1=rng.standard_normal((1, 4000)), u=rng.standard_normal((1, 4000)),
              fs=1000.0)
    kw.update(change)
    with pytest.raises(ValueError, match=words):
        identify(hm.Recording(**kw))


def test_a_short_recording_is_refused_with_what_it_needs():
    rng = np.random.default_rng(0)
    rec = hm.Recording(a0=rng.standard_normal((1, 500)), a1=rng.standard_normal((1, 500)),
                       u=rng.standard_normal((1, 500)), fs=1000.0)
    with pytest.raises(ValueError, match=r"has 500 samples; .* needs at least \d+ \(or a lower max_order\)"):
        identify(rec)


def _weak_floor_path_recording(level_db, delay, seed=0, seconds=8.0):
    """The shipped rig's poles and P2 (delay 4, zeros at 1, 1 and 5/3) with a floor path
    P1 = g z^-delay (1 + 0.5 z^-1) / A, g setting |P1|_2 = level_db below |P2|_2 (the norms
    of the impulse responses, the paths' shares of a1 for unit white a0 and +-1 u)."""
    from hardmount.examples.identified_rig import FS as RIG_FS, SIGMA_V as RIG_SIGMA, true_plant

    _, e2 = true_plant().elements[0]
    imp = np.r_[1.0, np.zeros(40000)]
    b1 = np.array([1.0, 0.5])
    b1 *= 10 ** (level_db / 20) * np.linalg.norm(sig.lfilter(e2.b, e2.a, imp)) / np.linalg.norm(
        sig.lfilter(b1, e2.a, imp))
    tf = hm.discrete_tf_matrix([[list(b1), list(e2.b)]], [[list(e2.a), list(e2.a)]], dt=1 / RIG_FS,
                               delay=[[delay, e2.delay]])
    n = int(seconds * RIG_FS)
    rng = np.random.default_rng(seed)
    a0, u = rng.standard_normal((1, n)), np.sign(rng.standard_normal((1, n)))
    y = sum(sig.lfilter(np.r_[np.zeros(e.delay), e.b], e.a, x) for e, x in zip(tf.elements[0], (a0[0], u[0])))
    rec = hm.Recording(a0=a0, a1=(y + RIG_SIGMA * np.std(y) * rng.standard_normal(n))[None], u=u, fs=RIG_FS)
    return tf, rec


@pytest.mark.parametrize("level_db, tol_db", [(-10.0, 0.5), (-20.0, 2.0)])
def test_a_weak_floor_path_gets_its_own_delay(level_db, tol_db):
    """P1 10 and 20 dB below P2 with a delay of 3 samples: the delay scan alone took 5 and 6
    here (the floor taps drown in the actuator paths' equation error); chosen again with the
    other paths modelled it is 3, and P1's response matches the true one over 1 Hz .. 0.95
    fs/2 within tol_db (over seeds 0 to 2 the largest errors were 0.42 and 1.7 dB), P2's
    within 0.1 dB."""
    tf, rec = _weak_floor_path_recording(level_db, 3)
    idf = identify(rec)
    assert idf.orders[0]["delay"] == (3, 4)
    f = np.geomspace(1.0, 0.95 * rec.fs / 2, 400)
    err = np.abs(20 * np.log10(np.abs(idf.plant.freqresp(f)[0] / tf.freqresp(f)[0])))
    assert np.max(err[0]) < tol_db and np.max(err[1]) < 0.1, np.max(err, axis=1)


@pytest.fixture(scope="module")
def identified_by_frf():
    from hardmount.examples.identified_rig import make_recording

    rec = make_recording(0, 8.0)
    return identify(rec, structure="frf"), rec


def test_frf_structure_fits_the_rig(identified_by_frf):
    """The rig's P2 through the H1 estimate (3.9 Hz bins) and fit_frf: within 2 dB of the true
    P2 from 10 Hz (2.5 bins) to 0.95 fs/2 (measured 1.5 dB); the window's bias at the 45 Hz
    mode keeps the held-out fit below ARX's (measured 88.8 %, the noise floor 95.0 %)."""
    from hardmount.examples.identified_rig import SIGMA_V as RIG_SIGMA, true_plant

    idf, rec = identified_by_frf
    f = np.geomspace(10.0, 0.95 * rec.fs / 2, 400)
    err = np.abs(20 * np.log10(np.abs(idf.plant.freqresp(f)[0, 1] / true_plant().freqresp(f)[0, 1])))
    assert np.max(err) < 2.0, np.max(err)
    floor = 100 * (1 - RIG_SIGMA / np.sqrt(1 + RIG_SIGMA ** 2))
    assert 85.0 < idf.fit_percent[0] < floor + 0.3
    assert idf.structure == "frf" and idf.orders[0]["delay"][1] == 4
    assert idf.n_holdout == rec.a1.shape[1] - idf.n_estimation


def test_frf_structure_refuses_a_recording_too_short_for_its_resolution():
    from hardmount.examples.identified_rig import make_recording

    rec = make_recording(0, 4.0)
    with pytest.raises(ValueError, match=r"too short for a resolution of 0\.977 Hz \(nperseg 4096\).*smaller nperseg"):
        identify(rec, structure="frf", nperseg=4096)
    with pytest.raises(ValueError, match="structure 'arx' takes none"):
        identify(rec, nperseg=256)


def test_cli_identify_frf_writes_a_plant_design_loads(tmp_path):
    from hardmount.cli import main
    from hardmount.examples.identified_rig import make_recording

    hm.save_recording(make_recording(0, 8.0), tmp_path / "rec.csv")
    out = tmp_path / "p.toml"
    assert main(["identify", str(tmp_path / "rec.csv"), "--structure", "frf", "--out", str(out)]) == 0
    plant = hm.load_plant(out)
    assert plant.n_ref == 1 and plant.dt == pytest.approx(1 / 4000.0)
    assert main(["design", str(out), "--duration", "1", "--out", str(tmp_path / "d")]) == 0
