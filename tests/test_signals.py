import itertools

import numpy as np
import pytest

from hardmount.signals import (
    PRIMITIVE_TAPS,
    band_limited_noise,
    is_maximal_length,
    prbs,
    prbs_channels,
    white_noise,
)


def register_bits(taps, seed, n_bits):
    """A literal Fibonacci LFSR: position n is output, XOR of the taps enters position 1."""
    n = max(taps)
    reg = [(seed >> (j - 1)) & 1 for j in range(1, n + 1)]  # reg[j - 1] = position j
    out = []
    for _ in range(n_bits):
        out.append(reg[n - 1])
        fb = 0
        for t in taps:
            fb ^= reg[t - 1]
        reg = [fb] + reg[:-1]
    return np.array(out)


def register_period(taps):
    n = max(taps)
    start = reg = tuple([1] * n)
    for k in range(1, 2 ** n + 1):
        fb = 0
        for t in taps:
            fb ^= reg[t - 1]
        reg = (fb,) + reg[:-1]
        if reg == start:
            return k
    return None


def test_table_covers_orders_2_to_31_and_is_primitive():
    assert sorted(PRIMITIVE_TAPS) == list(range(2, 32))
    for order, taps in PRIMITIVE_TAPS.items():
        assert max(taps) == order
        assert is_maximal_length(taps), order


def test_primitivity_test_agrees_with_brute_force_period():
    """Every tap set of orders 2..7: the GF(2) test says maximal iff the register cycles
    through all 2^n - 1 nonzero states."""
    for n in range(2, 8):
        for k in range(1, n):
            for rest in itertools.combinations(range(1, n), k):
                taps = (n,) + rest
                assert is_maximal_length(taps) == (register_period(taps) == 2 ** n - 1), taps


@pytest.mark.parametrize("order", [2, 3, 5, 8, 12, 16, 26, 27, 30, 31])
def test_generator_matches_literal_register(order):
    taps = PRIMITIVE_TAPS[order]
    n_bits = min(2 ** order - 1, 3000) + 7
    for seed in (1, 2 ** order - 1, (0x5A5A5A5A % (2 ** order - 1)) + 1):
        ref = register_bits(taps, seed, n_bits)
        x = prbs(order, n_bits, seed=seed)
        np.testing.assert_array_equal(x, np.where(ref == 1, 1.0, -1.0))


def _proper_divisors(m):
    return [d for d in range(1, m) if m % d == 0]


@pytest.mark.parametrize("order", range(2, 17))
def test_period_balance_autocorrelation_and_flat_spectrum(order):
    N = 2 ** order - 1
    x = prbs(order, 2 * N)
    one = x[:N]
    # period exactly N: repeats after N and after no proper divisor of N
    np.testing.assert_array_equal(x[N:], one)
    for d in _proper_divisors(N):
        assert not np.array_equal(np.roll(one, d), one)
    # balance: 2^(n-1) ones, 2^(n-1) - 1 minus-ones
    assert np.sum(one == 1) == 2 ** (order - 1)
    assert np.sum(one == -1) == 2 ** (order - 1) - 1
    # two-valued circular autocorrelation: N at lag 0, -1 elsewhere
    X = np.fft.fft(one)
    r = np.fft.ifft(np.abs(X) ** 2).real
    assert r[0] == pytest.approx(N, abs=1e-6)
    np.testing.assert_allclose(r[1:], -1.0, rtol=0, atol=1e-6)
    # flat periodogram: every nonzero bin is N + 1, the DC bin 1
    P = np.abs(X[1:]) ** 2
    np.testing.assert_allclose(P, N + 1, rtol=1e-9, atol=0)
    assert abs(X[0]) ** 2 == pytest.approx(1.0)


def test_autocorrelation_scales_with_amplitude_exactly():
    x = prbs(7, 127, amplitude=0.5)
    r = np.array([x @ np.roll(x, k) for k in range(127)])
    assert r[0] == 127 * 0.25
    np.testing.assert_array_equal(r[1:], -0.25)


def test_other_seeds_and_shift_give_the_same_sequence_shifted():
    order, N = 9, 511
    base = prbs(order, N)
    for seed in (1, 77, 300):
        x = prbs(order, N, seed=seed)
        lags = [k for k in range(N) if np.array_equal(np.roll(base, -k), x)]
        assert len(lags) == 1
    for s in (1, 100, 510, 511 + 3):
        np.testing.assert_array_equal(prbs(order, N, shift=s), np.roll(base, -(s % N)))


def test_shift_jump_ahead_on_a_long_register():
    order, s = 31, 10_000_019
    tail = prbs(order, 200, shift=s)
    # the literal register would need 10^7 steps; instead compare two overlapping jumps
    np.testing.assert_array_equal(prbs(order, 150, shift=s + 50), tail[50:])
    np.testing.assert_array_equal(prbs(order, s + 200)[s:], tail)


def test_samples_per_bit_holds_each_bit():
    bits = prbs(5, 31)
    x = prbs(5, 100, samples_per_bit=4)
    assert x.shape == (100,)
    np.testing.assert_array_equal(x, np.repeat(bits, 4)[:100])


def test_custom_primitive_taps_accepted():
    x = prbs(8, 255, taps=(8, 4, 3, 2))
    assert np.sum(x == 1) == 128


def test_channels_uncorrelated_below_the_shift():
    """Over whole periods the normalized circular cross-correlation is exactly -1/N at
    every lag |tau| < D, D = floor(N / n_channels)."""
    order, n_ch = 10, 3
    N = 2 ** order - 1
    D = N // n_ch
    x = prbs_channels(n_ch, order, 2 * N, amplitude=2.0)
    assert x.shape == (n_ch, 2 * N)
    one = x[:, :N]
    X = np.fft.fft(one, axis=-1)
    for c in range(n_ch):
        for d in range(n_ch):
            if c == d:
                continue
            r = np.fft.ifft(X[c].conj() * X[d]).real / (N * 4.0)  # r[tau] = sum x_c[k] x_d[k+tau]
            lags = np.r_[0:D, N - D + 1:N]  # |tau| < D
            np.testing.assert_allclose(r[lags], -1.0 / N, rtol=0, atol=1e-9)
            assert np.max(np.abs(r)) == pytest.approx(1.0)  # they coincide at one lag
    # each channel is itself an m-sequence of the same order
    for c in range(n_ch):
        assert np.sum(one[c] > 0) == 2 ** (order - 1)


def test_prbs_errors():
    with pytest.raises(ValueError, match="order must be in 2..31"):
        prbs(1, 10)
    with pytest.raises(ValueError, match="order must be in 2..31"):
        prbs(32, 10)
    with pytest.raises(ValueError, match="all-zero state"):
        prbs(8, 10, seed=0)
    with pytest.raises(ValueError, match=r"1\.\.255"):
        prbs(8, 10, seed=256)
    with pytest.raises(ValueError, match="n_samples must be an integer >= 1"):
        prbs(8, 0)
    with pytest.raises(ValueError, match="samples_per_bit"):
        prbs(8, 10, samples_per_bit=0)
    with pytest.raises(ValueError, match="not primitive"):
        prbs(8, 10, taps=(8, 7))
    with pytest.raises(ValueError, match="highest tap must equal the order"):
        prbs(8, 10, taps=(7, 6))
    with pytest.raises(ValueError, match="n_channels"):
        prbs_channels(0, 8, 10)
    with pytest.raises(ValueError, match="too short"):
        prbs_channels(4, 2, 10)


def test_white_noise_shape_seed_and_std():
    a = white_noise(3, 20000, std=2.0, seed=5)
    assert a.shape == (3, 20000)
    np.testing.assert_array_equal(a, white_noise(3, 20000, std=2.0, seed=5))
    np.testing.assert_allclose(a.std(axis=1), 2.0, rtol=0.03)
    c = np.corrcoef(a)
    assert np.max(np.abs(c - np.eye(3))) < 0.03
    rng = np.random.default_rng(1)
    assert white_noise(1, 4, seed=rng).shape == (1, 4)
    with pytest.raises(ValueError, match="std"):
        white_noise(1, 4, std=-1.0)
    with pytest.raises(ValueError, match="n_samples"):
        white_noise(1, 0)


def test_band_limited_noise_has_no_power_outside_the_band():
    fs, N = 1000.0, 4096
    x = band_limited_noise(2, N, fs, 50.0, 200.0, std=0.5, seed=3)
    assert x.shape == (2, N)
    np.testing.assert_allclose(x.std(axis=1), 0.5, rtol=1e-12)
    f = np.fft.rfftfreq(N, 1 / fs)
    P = np.abs(np.fft.rfft(x, axis=-1)) ** 2
    outside = (f < 50.0) | (f > 200.0)
    assert P[:, outside].max() < 1e-20 * P[:, ~outside].max()
    with pytest.raises(ValueError, match="f_lo < f_hi"):
        band_limited_noise(1, N, fs, 200.0, 50.0)
    with pytest.raises(ValueError, match="no FFT bin"):
        band_limited_noise(1, 8, fs, 1.0, 2.0)
