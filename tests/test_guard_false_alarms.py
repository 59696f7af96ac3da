"""A healthy loop raises no runaway: on lightly damped plants at high sample rates, where a
mode rings for tens of thousands of samples, the guard's tests must not mistake the slow
fading of the signals for a divergence (docs/guard-rails.md, "The normalized cost"). Each
run is judged by what it leaves on a1: the tuned weights against the a1 optimum of the
structure, from the plant's impulse responses by least squares (independent of the
design's frequency-domain Wiener solve)."""
import numpy as np
import pytest
import scipy.signal

import hardmount as hm


def _mode(fs, f_hz, zeta):
    s = -zeta * 2 * np.pi * f_hz + 1j * 2 * np.pi * f_hz * np.sqrt(1 - zeta * zeta)
    return np.poly([np.exp(s / fs), np.exp(np.conj(s) / fs)]).real


@pytest.mark.parametrize("fs, zeta, seconds", [(20000.0, 0.002, 8.0), (20000.0, 0.01, 8.0), (2000.0, 0.002, 30.0)])
def test_a_lightly_damped_plant_tunes_without_a_runaway(fs, zeta, seconds):
    """An identified-looking SISO plant: one mode at 120 Hz, the actuator 8 samples late, a
    numerator longer than its denominator. The mfxrls default used to trip its cost test
    (J over the filtered reference's power, whose envelope fades with the mode) and, after
    repeated strikes, stop at zero weights: 0 dB where 42 dB were there to take."""
    a = _mode(fs, 120.0, zeta)
    b2, b1, d2, d1 = [0.01, 0.02, -0.005, 0.004, 0.002, -0.001], [0.005, 0.001, 0.0], 8, 1
    p2 = hm.discrete_tf(b2, a, dt=1 / fs, delay=d2)
    plant = hm.discrete_tf_matrix([[b1, b2]], [[a, a]], dt=1 / fs, delay=[[d1, d2]])
    d = hm.design(p2, disturbance=hm.discrete_tf(b1, a, dt=1 / fs, delay=d1))
    assert d.update == "mfxrls" and d.basis == "tapped_delay"
    r = hm.simulate(d, seconds, plant=plant, compare_off=False)
    assert r.fault_counts["DIVERGED"] == 0 and r.fault_counts["ROLLED_BACK"] == 0, r.fault_counts
    # the a1 optimum of the tapped-delay line, from impulse responses (least squares)
    n = int(12 / (zeta * 2 * np.pi * 120.0) * fs)  # 12 time constants of the mode
    imp = np.zeros(n)
    imp[0] = 1.0
    h1 = scipy.signal.lfilter(np.r_[np.zeros(d1), b1], a, imp)
    hs = scipy.signal.lfilter(np.r_[np.zeros(d2), b2], a, imp)
    R = np.stack([np.r_[np.zeros(k), hs[: n - k]] for k in range(d.n_weights)], axis=1)
    w_opt = np.linalg.lstsq(R, -h1, rcond=None)[0]
    att = lambda w: 10 * np.log10(np.sum(h1**2) / np.sum((h1 + R @ w) ** 2))  # noqa: E731
    assert att(w_opt) > 15
    assert att(r.w_final.ravel()) > att(w_opt) - 0.3, (att(r.w_final.ravel()), att(w_opt))
