"""Excitation signals for the Sec. 6 experiment: PRBS (maximum-length sequences) and noise.

A PRBS here is the output of a Fibonacci LFSR of ``order`` n with feedback taps
t_1 = n > t_2 > ...: the register shifts one place per bit, the bit leaving
position n is the output, and the XOR of the tapped positions enters position 1.
The output bits o[k] obey

    o[k] = XOR_{t in taps} o[k - t]                                   (recurrence)

whose feedback polynomial p(x) = 1 + sum_t x^t must be primitive over GF(2) for
the period to be 2^n - 1 (an m-sequence). Bits map 1 -> +amplitude, 0 -> -amplitude,
so one period holds 2^(n-1) positive and 2^(n-1) - 1 negative values, its circular
autocorrelation is N a^2 at lag 0 and -a^2 at every other lag (N = 2^n - 1), and
its periodogram is flat at every nonzero bin.

The bits come from scipy.signal.max_len_seq. GF(2) arithmetic is kept for two things
scipy does not do: refusing taps whose polynomial is not primitive, and jumping ahead
(``shift``, the channel offsets of ``prbs_channels``) without generating the bits skipped.

All signals are (n_channels, n_samples) arrays with time on the last axis, except
``prbs`` which returns one channel as a 1-D array.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "PRIMITIVE_TAPS",
    "is_maximal_length",
    "prbs",
    "prbs_channels",
    "white_noise",
    "band_limited_noise",
]

# Feedback taps of a primitive polynomial x^n + ... + 1 for each order n: the
# two-, four-tap table of Xilinx XAPP052 (Alfke, 1996) as reprinted on Wikipedia's
# "Linear-feedback shift register" page. Where that table has a lowest tap of 1
# (n = 26, 27, 30) the reciprocal polynomial is listed instead: equally primitive
# (it gives the time-reversed sequence); kept so that every sequence stays what it
# was. tests/test_signals.py checks every entry.
PRIMITIVE_TAPS: dict[int, tuple[int, ...]] = {
    2: (2, 1),
    3: (3, 2),
    4: (4, 3),
    5: (5, 3),
    6: (6, 5),
    7: (7, 6),
    8: (8, 6, 5, 4),
    9: (9, 5),
    10: (10, 7),
    11: (11, 9),
    12: (12, 11, 10, 4),
    13: (13, 12, 11, 8),
    14: (14, 13, 12, 2),
    15: (15, 14),
    16: (16, 15, 13, 4),
    17: (17, 14),
    18: (18, 11),
    19: (19, 18, 17, 14),
    20: (20, 17),
    21: (21, 19),
    22: (22, 21),
    23: (23, 18),
    24: (24, 23, 22, 17),
    25: (25, 22),
    26: (26, 25, 24, 20),  # reciprocal of (26, 6, 2, 1)
    27: (27, 26, 25, 22),  # reciprocal of (27, 5, 2, 1)
    28: (28, 25),
    29: (29, 27),
    30: (30, 29, 26, 24),  # reciprocal of (30, 6, 4, 1)
    31: (31, 28),
}


# --- GF(2) polynomials as Python ints (bit k = coefficient of x^k) ---------------------

def _gf2_mulmod(a: int, b: int, p: int, deg: int) -> int:
    r = 0
    while b:
        if b & 1:
            r ^= a
        b >>= 1
        a <<= 1
        if (a >> deg) & 1:
            a ^= p
    return r


def _gf2_powmod(base: int, e: int, p: int, deg: int) -> int:
    r = 1
    while e:
        if e & 1:
            r = _gf2_mulmod(r, base, p, deg)
        base = _gf2_mulmod(base, base, p, deg)
        e >>= 1
    return r


def _prime_factors(m: int) -> list[int]:
    out, d = [], 2
    while d * d <= m:
        if m % d == 0:
            out.append(d)
            while m % d == 0:
                m //= d
        d += 1 if d == 2 else 2
    if m > 1:
        out.append(m)
    return out


def _check_taps(taps, order: int | None = None) -> tuple[int, ...]:
    try:
        t = tuple(sorted({int(x) for x in taps}, reverse=True))
    except (TypeError, ValueError):
        raise ValueError(f"taps must be a sequence of integers, got {taps!r}") from None
    if len(t) < 2 or t[-1] < 1:
        raise ValueError(f"taps must hold at least two distinct positions >= 1, got {taps!r}")
    if order is not None and t[0] != order:
        raise ValueError(f"the highest tap must equal the order {order}, got taps {taps!r}")
    if not 2 <= t[0] <= 31:
        raise ValueError(f"LFSR order (highest tap) must be in 2..31, got {t[0]}")
    return t


def is_maximal_length(taps) -> bool:
    """Whether the LFSR with these taps has period 2^n - 1 (n = max tap): its feedback
    polynomial 1 + sum x^t is primitive, i.e. x has order exactly 2^n - 1 modulo it."""
    t = _check_taps(taps)
    n = t[0]
    p = 1
    for k in t:
        p |= 1 << k
    m = (1 << n) - 1
    if _gf2_powmod(2, m, p, n) != 1:
        return False
    return all(_gf2_powmod(2, m // q, p, n) != 1 for q in _prime_factors(m))


# --- generator ------------------------------------------------------------------------

def _register(taps: tuple[int, ...], state: np.ndarray, n_bits: int) -> np.ndarray:
    """o[0..n_bits-1] from o[0..n-1] = ``state``, by scipy.signal.max_len_seq.

    scipy's register obeys s[k + n] = s[k] XOR_{t'} s[k + t'] for its taps t'; with
    t' = n - t this is the recurrence above, o[k] = XOR_{t in taps} o[k - t].
    """
    import scipy.signal

    n = taps[0]
    seq, _ = scipy.signal.max_len_seq(n, state=state.astype(np.int8), length=n_bits,
                                      taps=[n - t for t in taps[1:]])
    return seq.astype(np.uint8)


def _mls_bits(taps: tuple[int, ...], seed: int, shift: int, n_bits: int) -> np.ndarray:
    """Output bits o[shift], ..., o[shift + n_bits - 1] of the LFSR started in state ``seed``."""
    n = taps[0]
    period = (1 << n) - 1
    shift %= period
    # o[0..n-1] is the initial register read from position n down to 1 (bit j-1 of seed = position j)
    state = ((seed >> np.arange(n - 1, -1, -1)) & 1).astype(np.uint8)
    if shift:
        # Jump ahead instead of generating and dropping ``shift`` bits (up to 2^31 for
        # prbs_channels): with x^shift = sum_j r_j x^j modulo the characteristic polynomial
        # chi(x) = x^n + sum_t x^(n-t), o[shift + i] = XOR_j r_j o[j + i].
        head = _register(taps, state, 2 * n - 1)
        chi = 1 << n
        for t in taps:
            chi |= 1 << (n - t)
        r = _gf2_powmod(2, shift, chi, n)
        coef = np.array([(r >> j) & 1 for j in range(n)], dtype=bool)
        state = np.array([np.bitwise_xor.reduce(head[i: i + n][coef]) if coef.any() else 0
                          for i in range(n)], dtype=np.uint8)
    return _register(taps, state, n_bits)


def _resolve(order: int, taps, seed, n_samples: int, samples_per_bit: int):
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)):
        raise ValueError(f"order must be an integer, got {order!r}")
    order = int(order)
    if taps is None:
        if order not in PRIMITIVE_TAPS:
            raise ValueError(f"order must be in {min(PRIMITIVE_TAPS)}..{max(PRIMITIVE_TAPS)} "
                             f"(the primitive-tap table), got {order}")
        taps = PRIMITIVE_TAPS[order]
    else:
        taps = _check_taps(taps, order)
        if not is_maximal_length(taps):
            poly = " + ".join(f"x^{t}" for t in taps) + " + 1"
            raise ValueError(f"taps {taps} give the feedback polynomial {poly}, which is not "
                             f"primitive over GF(2): the period would be shorter than 2^{order} - 1")
    full = (1 << order) - 1
    seed = full if seed is None else seed
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 1 <= seed <= full:
        raise ValueError(f"seed (initial register state) must be an integer in 1..{full} for "
                         f"order {order}; the all-zero state 0 never leaves zero; got {seed!r}")
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) or n_samples < 1:
        raise ValueError(f"n_samples must be an integer >= 1, got {n_samples!r}")
    if (isinstance(samples_per_bit, bool) or not isinstance(samples_per_bit, (int, np.integer))
            or samples_per_bit < 1):
        raise ValueError(f"samples_per_bit must be an integer >= 1, got {samples_per_bit!r}")
    return taps, int(seed), int(n_samples), int(samples_per_bit)


def _to_levels(bits: np.ndarray, amplitude: float, samples_per_bit: int, n_samples: int):
    x = np.where(bits.astype(bool), float(amplitude), -float(amplitude))
    if samples_per_bit > 1:
        x = np.repeat(x, samples_per_bit, axis=-1)
    return x[..., :n_samples]


def prbs(order: int, n_samples: int, *, seed: int | None = None, taps=None, shift: int = 0,
         amplitude: float = 1.0, samples_per_bit: int = 1) -> np.ndarray:
    """A maximum-length PRBS of ``n_samples`` values +-amplitude, shape (n_samples,).

    order: register length n, 2..31; the period is 2^n - 1 bits.
    seed: initial register state, 1..2^n - 1 (default all ones). Every nonzero state
        lies on the one cycle, so another seed gives the same sequence shifted.
    taps: feedback taps (highest = order); default ``PRIMITIVE_TAPS[order]``; refused
        when not primitive.
    shift: start ``shift`` bits into the sequence (a jump-ahead, no bits generated).
    samples_per_bit: hold each bit this many samples (zero-order hold: the spectrum
        becomes |sinc|^2 shaped with nulls at multiples of fs / samples_per_bit).
    """
    taps, seed, n_samples, spb = _resolve(order, taps, seed, n_samples, samples_per_bit)
    bits = _mls_bits(taps, seed, int(shift), -(-n_samples // spb))
    return _to_levels(bits, amplitude, spb, n_samples)


def prbs_channels(n_channels: int, order: int, n_samples: int, *, amplitude: float = 1.0,
                  seed: int | None = None, samples_per_bit: int = 1) -> np.ndarray:
    """``n_channels`` mutually uncorrelated PRBS, shape (n_channels, n_samples).

    All channels are the same m-sequence (period N = 2^order - 1 bits), channel c
    started c * D bits later, D = floor(N / n_channels): the shifts are spread evenly
    over the period. By the two-valued MLS autocorrelation, over any whole number of
    periods the circular cross-correlation of channels c != d,
    sum_k x_c[k] x_d[k + tau] / (N a^2), is exactly -1/N at every lag except
    tau = (c - d) D mod N, where the channels coincide (it is 1 there). Hence at all
    lags |tau| < D bits the channels are uncorrelated to 1/N.

    For Welch/H1 estimation keep the segment length (nperseg) below D * samples_per_bit
    samples: a segment then never sees the lag at which one channel repeats another,
    and the inputs' cross-spectral matrix is well conditioned. A single FFT over the
    whole record would see channels that are pure delays of each other (rank one).
    """
    if isinstance(n_channels, bool) or not isinstance(n_channels, (int, np.integer)) or n_channels < 1:
        raise ValueError(f"n_channels must be an integer >= 1, got {n_channels!r}")
    taps, seed, n_samples, spb = _resolve(order, None, seed, n_samples, samples_per_bit)
    period = (1 << taps[0]) - 1
    if n_channels > period:
        raise ValueError(f"order {order} has period {period} bits, too short for {n_channels} "
                         "distinct shifts; use a higher order")
    spacing = period // n_channels
    n_bits = -(-n_samples // spb)
    bits = np.stack([_mls_bits(taps, seed, c * spacing, n_bits) for c in range(int(n_channels))])
    return _to_levels(bits, amplitude, spb, n_samples)


def white_noise(n_channels: int, n_samples: int, *, std: float = 1.0, seed=None) -> np.ndarray:
    """Independent zero-mean Gaussian white noise, shape (n_channels, n_samples).

    seed: anything ``numpy.random.default_rng`` takes (None, int, SeedSequence, Generator).
    """
    _check_counts(n_channels, n_samples)
    if not (np.isfinite(std) and std >= 0):
        raise ValueError(f"std must be finite and >= 0, got {std!r}")
    rng = np.random.default_rng(seed)
    return float(std) * rng.standard_normal((int(n_channels), int(n_samples)))


def band_limited_noise(n_channels: int, n_samples: int, fs: float, f_lo: float, f_hi: float, *,
                       std: float = 1.0, seed=None) -> np.ndarray:
    """Gaussian noise with a flat spectrum on f_lo <= f <= f_hi and none outside, shape
    (n_channels, n_samples): white noise with the FFT bins outside the band zeroed (so it
    is periodic in n_samples), each channel then scaled to sample standard deviation ``std``.
    """
    _check_counts(n_channels, n_samples)
    if not (np.isfinite(fs) and fs > 0):
        raise ValueError(f"fs must be finite and > 0, got {fs!r}")
    if not 0 <= f_lo < f_hi <= fs / 2:
        raise ValueError(f"need 0 <= f_lo < f_hi <= fs/2 = {fs / 2}, got f_lo={f_lo}, f_hi={f_hi}")
    x = white_noise(n_channels, n_samples, seed=seed)
    f = np.fft.rfftfreq(int(n_samples), 1.0 / fs)
    band = (f >= f_lo) & (f <= f_hi) & (f > 0)
    if not band.any():
        raise ValueError(f"no FFT bin (resolution {fs / n_samples:g} Hz) lies in "
                         f"[{f_lo}, {f_hi}] Hz; use more samples or a wider band")
    X = np.fft.rfft(x, axis=-1)
    X[:, ~band] = 0.0
    x = np.fft.irfft(X, n=int(n_samples), axis=-1)
    return float(std) * x / x.std(axis=-1, keepdims=True)


def _check_counts(n_channels, n_samples):
    for name, v in (("n_channels", n_channels), ("n_samples", n_samples)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
