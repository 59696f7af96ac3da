"""The error filter's derivative banks (hardmount.selftuning.banks): the paper's three
cascades psi, s psi, s^2 psi against the one-bank form (one cascade and its differences),
each against psi and the bilinear map evaluated directly; what each costs and how much
rounding noise each leaves at low frequency."""
import numpy as np
import pytest

import hardmount as hm
from hardmount import _core
from hardmount.discrete import modal_freqresp, sos_freqresp
from hardmount.selftuning.banks import bank_sections, banks_filter, banks_freqresp, derivative_banks
from hardmount.selftuning.design import design_self_tuning, discrete_plant
from hardmount.selftuning.simulate import build_closed_loop, build_controller, white_excitation


@pytest.fixture(scope="module")
def designs(flexible12):
    return {b: design_self_tuning(flexible12, n=5, banks=b) for b in ("three", "one")}


def _exact(psi, freq_hz, fs):
    """s^k psi at the bilinear image of e^jw, s = 2 fs j tan(w / 2): no realization, no
    cancellation."""
    s = 2 * fs * 1j * np.tan(np.pi * np.asarray(freq_hz) / fs)
    return np.array([psi.evaluate(s) * s**k for k in range(3)])


def test_both_forms_are_the_bilinear_filter(designs):
    """Both forms to 1e-9 of psi, s psi, s^2 psi evaluated directly from 1 Hz to Nyquist (the
    three cascades' s^2 psi reaches 1.2e-9 at 0.1 Hz); the one-bank coefficients keep 1e-9 down
    to 1 mHz, where the three cascades' s psi and s^2 psi drift to 1e-7."""
    f = np.geomspace(1e-3, 3199.0, 600)
    psi, fs = designs["three"].error_filter.psi, designs["three"].fs
    exact = _exact(psi, f, fs)
    got = {b: banks_freqresp(d.deriv_sos, d.deriv_taps, f, d.dt) for b, d in designs.items()}
    miss = {b: np.abs(g - exact) / np.abs(exact) for b, g in got.items()}
    assert np.max(miss["three"][:, f >= 1.0]) < 1e-9 and np.max(miss["three"][:, f >= 0.1]) < 2e-9
    assert np.max(miss["one"]) < 1e-9
    assert np.max(miss["three"][1:, f < 0.01]) > 1e-8  # the reason the comparison goes to 1 mHz
    # the written-out cascades (bank_sections) are the same filter as the taps evaluated directly
    one = designs["one"]
    sections = np.array([sos_freqresp(s, f, one.dt) for s in bank_sections(one.deriv_sos, one.deriv_taps)])
    assert np.max(np.abs(sections - got["one"]) / np.abs(got["one"])[:, :] * (f >= 1.0)) < 1e-9


def test_taps_are_the_bilinear_derivatives(designs):
    """[[4, -4, 1], [0, 2c, -c], [0, 0, c^2]], c = 2 fs: s^k psi = c^k D^k (2 - D)^(2-k) u."""
    one = designs["one"]
    c = 2 * one.fs
    assert np.array_equal(one.deriv_taps, [[4, -4, 1], [0, 2 * c, -c], [0, 0, c * c]])
    assert len(one.deriv_sos) == 1 and designs["three"].deriv_taps is None


def test_one_bank_form_is_refused_where_it_does_not_hold(flexible12):
    with pytest.raises(ValueError, match="banks='one' needs method='bilinear'"):
        design_self_tuning(flexible12, method="zoh", banks="one")
    with pytest.raises(ValueError, match="banks must be 'three'"):
        design_self_tuning(flexible12, banks="two")


def test_the_core_runs_one_bank_at_a_third_of_the_banks_cost(designs):
    """The core's multiply-add count: one cascade of 6 sections (5 each) and 6 taps and 2
    subtractions per channel instead of three cascades; the mixing system's zero B columns
    (it is driven by v'' alone) skipped in both."""
    three, one = (build_controller(designs[b]) for b in ("three", "one"))
    p, sections = 6, designs["one"].deriv_sos[0].shape[0]
    assert sections == 6 and all(s.shape[0] == 6 for s in designs["three"].deriv_sos)
    assert three.macs_per_sample() - one.macs_per_sample() == p * (3 * 5 * sections - (5 * sections + 6 + 2))
    assert np.count_nonzero(np.any(designs["three"].error_filter.mixing.B != 0, axis=0)) == 6


def _low_frequency_error(design, f0, seconds=8.0):
    """The core's e for a1 = cos(2 pi f0 t + phase_i) on the six channels, frozen weights,
    against F(e^jw0) of the same design evaluated from its pieces (psi exactly, the mixing
    system's modal response) over the last 2 s: max | |e| - |e_exact| | / max |e_exact|."""
    fs = design.fs
    n = int(seconds * fs)
    t = np.arange(n) / fs
    ph = 0.7 * np.arange(6)
    a1 = np.cos(2 * np.pi * f0 * t[None] + ph[:, None])
    M = modal_freqresp(design.error_filter.mixing, [f0])[:, :, 0]
    banks = _exact(design.error_filter.psi, [f0], fs)[:, 0]
    F = sum(M[:, 6 * k:6 * (k + 1)] * banks[k] for k in range(3))
    e = np.real(F @ (np.exp(1j * ph)[:, None] * np.exp(2j * np.pi * f0 * t[None])))
    c = _core.SelfTuningController(**design.kernel_arguments())
    c.freeze()
    J = c.run(np.zeros((6, n)), a1)["J"]
    tail = slice(n - int(2 * fs), n)
    ref = np.sqrt(np.sum(e[:, tail] ** 2, axis=0))
    return float(np.max(np.abs(np.sqrt(J[tail]) - ref)) / np.max(ref))


def test_rounding_noise_at_low_frequency(designs):
    """The three cascades give e to 1.8e-8 of its exact value at 1 Hz, 1.3e-10 at 3 Hz and
    1.3e-12 at 10 Hz. The one bank's differences amplify its cascade's rounding noise by up to
    1 / (w T)^2 in s^2 psi: 2.8e-7, 3.6e-8 and 2.1e-10 (15x to 270x the three cascades'), far
    below any sensor's noise but a loss, which is why the paper's design keeps three."""
    err = {b: [_low_frequency_error(designs[b], f) for f in (1.0, 3.0, 10.0)] for b in designs}
    assert err["three"][0] < 1e-7 and err["three"][1] < 1e-9 and err["three"][2] < 1e-11
    assert err["one"][0] < 2e-6 and err["one"][1] < 2e-7 and err["one"][2] < 2e-9
    assert all(o > 3 * t for o, t in zip(err["one"], err["three"]))


def test_one_bank_time_domain_is_the_three_cascades(designs):
    """banks_filter with the taps (the differences taken as the core takes them) against the
    three cascades on white a1: the same outputs to 1e-10."""
    x = np.random.default_rng(3).standard_normal((2, 6000))
    three = banks_filter(designs["three"].deriv_sos, None, x)
    one = banks_filter(designs["one"].deriv_sos, designs["one"].deriv_taps, x)
    assert three.shape == one.shape == (3, 2, 6000)
    assert np.max(np.abs(one - three), axis=(1, 2)).max() / np.max(np.abs(three)) < 1e-10


def test_lanes_run_the_one_bank_form(flexible12, designs):
    """The lanes take the one bank and its taps: each lane against ClosedLoop of the same
    design, at the rounding tolerance of tests/test_lanes.py (one rounding unit in a0 of the
    single loop, measured, times 100). That unit moves this loop's J by 2.3e-10 of its size,
    30x what it does with three cascades (7e-12): the differences' noise gain."""
    d = design_self_tuning(flexible12, n=5, banks="one", mu_bar=0.02)
    P = discrete_plant(flexible12, d.fs, d.method)
    lanes = _core.Lanes(controller=build_controller(d), plant_a=P.A[None], plant_b=P.B[None], plant_c=P.C[None],
                        plant_d=P.D[None], seeds=[5], sigma_a0=1.0)
    out = lanes.run(3200, decimate=32)
    a0, n0, n1 = white_excitation(d, 1.0, 0.0, 0.0, seed=5)(3200)
    single = lambda a: build_closed_loop(d, flexible12).run(a, n0=n0, n1=n1, decimate=32)  # noqa: E731
    ref, nudged = single(a0), single(np.nextafter(a0, np.inf))
    for got, key in ((out["J"][0], "J"), (out["w_hist"][0], "w_hist")):
        tol = max(100 * np.max(np.abs(nudged[key] - ref[key])), 1e-12 * np.max(np.abs(ref[key])))
        assert tol <= 1e-7 * np.max(np.abs(ref[key]))
        assert np.max(np.abs(got - ref[key])) <= tol, key
    assert np.max(np.abs(ref["w_final"])) > 0.1


def test_bad_taps_are_refused_in_one_line(designs):
    """Taps with three banks, out of their size, of the wrong shape or not finite, and taps
    whose outputs do not match the mixing system: a ValueError of one line naming the entry."""
    three, one = designs["three"].kernel_arguments(), designs["one"].kernel_arguments()
    cases = [({**three, "deriv_taps": one["deriv_taps"]}, "exactly one bank"),
             ({**one, "deriv_taps": np.zeros((3, 9))}, "1 <= m <= 8"),
             ({**one, "deriv_taps": np.zeros(3)}, "deriv_taps"),
             ({**one, "deriv_taps": np.where(np.eye(3) > 0, np.nan, 0.0)}, "deriv_taps.*not finite"),
             ({**one, "deriv_taps": np.zeros((2, 3))}, "mix_b")]
    for kw, match in cases:
        with pytest.raises(ValueError, match=match) as err:
            _core.SelfTuningController(**kw)
        assert "\n" not in str(err.value)
