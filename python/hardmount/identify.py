"""Identification of the plant [a0; u] -> a1 from a recording (``hardmount identify``).

The recording (hardmount.load_recording: a0, a1 and u, docs/plant-format.md) is made with
the feedforward off and an excitation on the actuators u (PRBS or white noise) while the
floor moves a0. Every output a1_i is fitted on its own, from every input x = [a0; u]:

- ``structure="arx"`` (default): one denominator per output, shared by its inputs as the
  modes of a mechanical plant are,

      A_i(q) y_i(t) = sum_j (1 - q^-1)^m_j B_ij(q) x_j(t - d_ij)

  with na coefficients in A_i and nb in each B_ij. Least squares on this equation is an
  ARX estimate, biased where the sensors' noise is not the equation error A_i e; the
  Steiglitz-McBride iteration (IEEE Trans. Autom. Control 10(4), 1965, 461-464) removes
  that bias: it solves the same least squares on the data filtered by 1 / A_i of the last
  step, and converges to the output-error estimate (the noise on y alone). The numerators
  are then solved once more with the poles fixed, a linear output-error fit.
- ``structure="fir"``: B_ij alone (A_i = 1), nb taps after the delay; unbiased for any
  noise on y, but long for lightly damped modes.
- ``structure="frf"``: the H1 estimate of each path (frf.estimate_frf, Hann windows of
  ``nperseg`` samples half overlapping, the inputs through their zeros at z = 1, the delays
  taken out), fitted with na poles shared by the paths by plant_forms.fit_frf, each path
  weighted by its own relative error down to its random error. The window's bias at lightly
  damped modes (a mode narrower than a few bins) limits it; a recording with fewer than
  _FRF_AVERAGES averages per input at the resolution asked is refused.

Delays d_ij: a first guess is the first of 48 numerator taps of an ARX fit with 2
``max_order`` poles that exceeds 3 standard errors. That guess fails for a weak path (a
floor path 10 dB or more below the actuator paths): its taps drown in the equation error,
which the strong paths and A_i times the noise dominate. So, with the orders chosen, every
input's delay is chosen again on its own: y less the other inputs' simulated paths, fitted
by nb taps of that input through 1 / A_i from each lag 0 .. 47; the least residual wins, and
the delay grows while the first tap is below 3 standard errors (where nb exceeds what the
path needs, a shorter delay fits as well). The orders are chosen again with the new delays,
until they stay (3 rounds at most). Zeros at
z = 1, m_j: an accelerometer on a hard-mounted machine sees the actuators' forces through
s^2 (two zeros at z = 1 in P2); ``zeros_at_one="auto"`` picks 0, 1 or 2 for the actuator
inputs (the floor paths get none) at the largest orders of the grid, and the factor is kept
exact.

Order selection: the part before the held-out tail is split 70/30; every (na, nb) of the
grid, na = 1 .. ``max_order`` and nb = na - 2 .. na + 1 (FIR: 12 lengths up to 8
``max_order``; FRF: na = 1 .. ``max_order``, nb = na + 1), is fitted on the first part
and simulated over the second; the model with the least mean-square simulation error there
wins, the one with the fewest parameters within 0.2 % of it. The winner is fitted again on the whole part before the tail, and its
fit is reported on the tail (``holdout``, the last 30 % by default), as the normalized RMS
fit 100 (1 - |y - y_sim| / |y - mean y|) per output, simulated from the first sample.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal

from .plant_file import Plant, make_plant, save_plant
from .frf import effective_averages, estimate_frf
from .plant_forms import discrete_tf_matrix, fit_frf
from .recording import Recording

__all__ = ["Identification", "identify"]

STRUCTURES = ("arx", "fir", "frf")
_FRF_AVERAGES = 8       # effective averages per input of the H1 estimate, at least
_FIR_SCAN = 48          # taps of the delay scan
_SM_ITERATIONS = 5
_TIE = 0.002            # simulation-error margin within which the simpler model wins


@dataclass(frozen=True, eq=False)
class Identification:
    """What ``identify`` found: ``plant`` ([a0; u] -> a1, a Plant to save), the held-out fit
    per output in percent, the orders per output (na, nb, delays d_ij, zeros at z = 1 m_j)
    and the sample counts."""

    plant: Plant
    fit_percent: np.ndarray
    orders: tuple
    structure: str
    n_estimation: int
    n_holdout: int
    residual_std: np.ndarray

    def save(self, path):
        """Write the plant file (hardmount.save_plant)."""
        return save_plant(path, self.plant)

    def report(self) -> str:
        lines = []
        for i, (name, fit, o) in enumerate(zip(self.plant.output_names, self.fit_percent, self.orders)):
            d = ", ".join(f"{n}: {k}" for n, k in zip(self.plant.input_names, o["delay"]))
            m = ", ".join(f"{n}: {k}" for n, k in zip(self.plant.input_names, o["zeros_at_one"]) if k)
            lines.append(f"{name}: fit {fit:.1f} % on the last {self.n_holdout} samples (held out); "
                         f"{self.structure} na = {o['na']}, nb = {o['nb']}; delays {d}"
                         + (f"; zeros at z = 1 {m}" if m else ""))
        return "\n".join(lines)

    def __repr__(self) -> str:
        fits = ", ".join(f"{x:.1f}" for x in self.fit_percent)
        return f"Identification({self.structure}, fit % [{fits}] held out, {self.plant!r})"


def _shift(x: np.ndarray, k: int) -> np.ndarray:
    out = np.zeros_like(x)
    if k < x.size:
        out[k:] = x[:x.size - k]
    return out


def _fit_percent(y: np.ndarray, ysim: np.ndarray) -> float:
    den = np.linalg.norm(y - y.mean())
    return float(100.0 * (1.0 - np.linalg.norm(y - ysim) / den)) if den > 0 else float("nan")


def _delays(y: np.ndarray, X: np.ndarray, taps: int, na: int) -> np.ndarray:
    """Per input, the first of ``taps`` numerator taps of an ARX fit with ``na`` poles
    (which takes up the modes, so that the residual is nearly white) above 3 standard
    errors; 0 where none is. A delay found too short costs a coefficient, one too long the
    fit: the threshold leans short."""
    p, N = X.shape
    cols = [-_shift(y, k) for k in range(1, na + 1)] + [_shift(X[j], k) for j in range(p) for k in range(taps)]
    R = np.column_stack(cols)[taps:]
    yy = y[taps:]
    G = R.T @ R
    h = np.linalg.solve(G, R.T @ yy)
    resid = yy - R @ h
    s2 = resid @ resid / max(1, yy.size - h.size)
    z = np.abs(h) / np.sqrt(np.maximum(np.diag(np.linalg.inv(G)) * s2, 1e-300))
    out = np.zeros(p, dtype=int)
    for j in range(p):
        above = np.flatnonzero(z[na + j * taps:na + (j + 1) * taps] > 3.0)
        out[j] = int(above[0]) if above.size else 0
    return out


def _refined_delay(r: np.ndarray, xf: np.ndarray, nb: int, start: int) -> int:
    """One input's delay from ``r``, y less every other input's simulated path, and ``xf``,
    the input through the output's poles 1 / A: the least squares fit of r by nb taps of xf
    from lag d, for d = 0 .. _FIR_SCAN - 1. The fit with the least residual wins; from it the
    delay grows while its first tap is below 3 standard errors, since where nb exceeds what
    this path needs, shorter delays with a first tap near zero fit as well as the true one.
    The residual here is the sensors' noise, whitened by the poles, not the equation error
    or the other paths: a weak path's delay is seen as a strong one's is."""
    L = _FIR_SCAN + nb
    lag = np.column_stack([_shift(xf, k) for k in range(L)])[start:]
    rr = r[start:]
    G, c = lag.T @ lag, lag.T @ rr
    fits = []
    for d in range(_FIR_SCAN):
        g_inv = np.linalg.pinv(G[d:d + nb, d:d + nb])
        theta = g_inv @ c[d:d + nb]
        fits.append((rr @ rr - c[d:d + nb] @ theta, theta[0] ** 2 / max(g_inv[0, 0], 1e-300)))
    best = min(range(_FIR_SCAN), key=lambda d: fits[d][0])
    s2 = fits[best][0] / max(1, rr.size - nb)
    while best + 1 < _FIR_SCAN and fits[best][1] < 9.0 * s2:
        best += 1
    return best


def _delays_on_their_own(out: "_Output", a: np.ndarray, bs: list, stop: int) -> np.ndarray:
    """Every input's delay chosen with the other inputs' paths in the model (_refined_delay):
    the model (a, bs) of ``out`` fitted on the samples before ``stop``, then per input the
    residual of y after the others' simulated paths against that input through 1 / A."""
    nb = max(b.size for b in bs)
    paths = np.array([scipy.signal.lfilter(np.r_[np.zeros(d), b], a, x[:stop])
                      for d, b, x in zip(out.delays, bs, out.Xm)])
    y = out.y[:stop]
    total = paths.sum(axis=0)
    start = min(stop // 2, _FIR_SCAN + nb + a.size)
    return np.array([_refined_delay(y - (total - paths[j]), scipy.signal.lfilter([1.0], a, out.Xm[j, :stop]), nb,
                                    start) for j in range(out.Xm.shape[0])])


def _frf_fit(out: "_Output", fs: float, nperseg: int, stop: int, order: int):
    """(a, [b_j]) of one output from its H1 estimate over the samples before ``stop``
    (frf.estimate_frf, Hann windows half overlapping), then ``order`` poles shared by the
    paths fitted by plant_forms.fit_frf (the relative error). The estimate is from the inputs
    through their zeros at z = 1, (1 - q^-1)^m_j x_j, not from x_j with the zeros divided out
    after: there the window's leakage, not the path, makes the few per cent of a response
    that falls as f^2 at the lowest bins. Each path's delay is taken out exactly."""
    est = estimate_frf(out.Xm[:, :stop], out.y[:stop], fs, nperseg=nperseg, noverlap=nperseg // 2,
                       f_range=(fs / nperseg, fs / 2 - fs / nperseg), rcond=1e-14)
    zi = np.exp(-2j * np.pi * est.freq_hz / fs)
    H = est.H[0] / np.array([zi ** d for d in out.delays])
    # each path's relative error, down to its random error: one weight per frequency for all
    # paths would leave a weak path (a floor path beside a resonant actuator path) unfitted
    W = 1 / np.maximum(np.abs(H), np.maximum(est.bound[0], 1e-300))
    sys = fit_frf(est.freq_hz, H[None], order=order, dt=1 / fs, weights=W[None]).sys
    n = sys.A.shape[0] // H.shape[0]
    a1, bs = None, []
    for j in range(H.shape[0]):
        sl = slice(j * n, (j + 1) * n)
        num, den = scipy.signal.ss2tf(sys.A[sl, sl], sys.B[sl, j:j + 1], sys.C[:, sl], sys.D[:, j:j + 1])
        a1 = den if a1 is None else a1
        bs.append(np.real(num[0]))
    return np.real(a1), bs


def _stable(a: np.ndarray) -> np.ndarray:
    """a with any root on or outside the unit circle reflected inside (1 / conj)."""
    if a.size <= 1:
        return a
    r = np.roots(a)
    if np.all(np.abs(r) < 1):
        return a
    r = np.where(np.abs(r) >= 1, 1 / np.conj(r) * 0.999, r)
    return np.real(np.poly(r))


class _Output:
    """One output's data: y, the inputs with their zeros at z = 1 applied, the delays."""

    def __init__(self, y, X, delays, m):
        self.y, self.X, self.delays, self.m = y, X, delays, m
        self.Xm = np.array([scipy.signal.lfilter(np.poly(np.ones(k)) if k else [1.0], [1.0], x)
                            for x, k in zip(X, m)])

    def regressors(self, yf, Xf, na, nb, rows: slice):
        cols = [-yf[rows.start - k:rows.stop - k] for k in range(1, na + 1)]
        for j in range(Xf.shape[0]):
            d = self.delays[j]
            cols += [Xf[j, rows.start - d - k:rows.stop - d - k] for k in range(nb)]
        return np.vstack(cols)  # one regressor per row: R^T, contiguous for the products

    def fit(self, stop: int, na: int, nb: int):
        """(a, [b_j]) from samples before ``stop``: ARX, Steiglitz-McBride, then b with a fixed."""
        y, Xm = self.y[:stop], self.Xm[:, :stop]
        rows = slice(max(na, max(self.delays) + nb), stop)
        a = np.ones(1)
        if na:
            yf, Xf = y, Xm
            for it in range(_SM_ITERATIONS + 1):
                if it:
                    yf, Xf = scipy.signal.lfilter([1.0], a, y), scipy.signal.lfilter([1.0], a, Xm, axis=1)
                R = self.regressors(yf, Xf, na, nb, rows)
                theta = _solve(R, yf[rows])
                new = _stable(np.r_[1.0, theta[:na]])
                done = it and np.max(np.abs(new - a)) < 1e-7
                a = new
                if done:
                    break
        Xf = scipy.signal.lfilter([1.0], a, Xm, axis=1)
        theta = _solve(self.regressors(y, Xf, 0, nb, rows), y[rows])
        return a, [theta[j * nb:(j + 1) * nb] for j in range(Xm.shape[0])]

    def simulate(self, a, bs) -> np.ndarray:
        out = np.zeros_like(self.y)
        for j, b in enumerate(bs):
            out += scipy.signal.lfilter(np.r_[np.zeros(self.delays[j]), b], a, self.Xm[j])
        return out


def _solve(Rt: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least squares min |Rt^T theta - y| by the normal equations with the regressors scaled
    to unit norm (fast for these few regressors), lstsq where they are nearly dependent."""
    G = Rt @ Rt.T
    scale = np.sqrt(np.diag(G))
    scale[scale == 0] = 1.0
    Gs = G / np.outer(scale, scale)
    if np.linalg.cond(Gs) > 1e10:
        return np.linalg.lstsq(Rt.T, y, rcond=None)[0]
    return np.linalg.solve(Gs, (Rt @ y) / scale) / scale


def _check_nperseg(nperseg, n: int, p: int, max_order: int, fs: float) -> int:
    """The FRF structure's segment length: checked against the ``n`` samples order selection
    estimates from (each estimate needs _FRF_AVERAGES averages per input, and fit_frf 4
    frequencies per pole), or the default."""
    def averages(L):
        return effective_averages(scipy.signal.get_window("hann", L), 1 + (n - L) // (L // 2), L // 2) if L <= n else 0

    if nperseg is None:
        fitting = [L for L in (2 ** k for k in range(6, 13)) if averages(L) >= _FRF_AVERAGES * p]
        if not fitting:
            raise ValueError(f"the recording is too short for the frf structure: order selection estimates the FRF "
                             f"from {n} samples, which give {averages(64):.1f} averages of 64 samples, fewer than "
                             f"{_FRF_AVERAGES * p} ({_FRF_AVERAGES} per input); record longer or use structure arx")
        nperseg = fitting[-1]
    if isinstance(nperseg, bool) or int(nperseg) != nperseg or not 16 <= nperseg <= 2 ** 24 or nperseg % 2:
        raise ValueError(f"nperseg must be an even whole number of samples from 16 to 2^24, got {nperseg!r}")
    nperseg = int(nperseg)
    if averages(nperseg) < _FRF_AVERAGES * p:
        raise ValueError(f"the recording is too short for a resolution of {fs / nperseg:.3g} Hz (nperseg {nperseg}): "
                         f"order selection estimates the FRF from {n} samples, {averages(nperseg):.1f} averages, "
                         f"fewer than {_FRF_AVERAGES * p} ({_FRF_AVERAGES} per input); record longer or give a "
                         "smaller nperseg")
    if nperseg // 2 - 1 < 4 * max_order:
        raise ValueError(f"nperseg {nperseg} gives {nperseg // 2 - 1} frequencies, too few to fit up to "
                         f"{max_order} poles (4 per pole); give nperseg of at least {8 * max_order + 2} or a lower "
                         "max_order")
    return nperseg


def _check(rec: Recording) -> None:
    if rec.u is None:
        raise ValueError("the recording has no u channels: identification needs the excitation on the actuators "
                         "recorded as u:<name> columns (PRBS or white noise), with a0 and a1")
    for g in ("a0", "u", "a1"):
        x = getattr(rec, g)
        dead = [n for n, row in zip(rec.names(g), x) if np.ptp(row) == 0]
        if dead:
            raise ValueError(f"{g} channel {dead[0]!r} is constant: every input must be excited and every output "
                             "measured; drop the channel or record it")
    peak = max(float(np.max(np.abs(getattr(rec, g)))) for g in ("a0", "u", "a1"))
    if peak > 1e100:
        raise ValueError(f"the recording reaches {peak:.3g}: too large for sums of squares; record in other units")


def identify(recording: Recording, *, structure: str = "arx", max_order: int = 8, holdout: float = 0.3,
             zeros_at_one="auto", nperseg: int | None = None, name: str = "") -> Identification:
    """P1 (a0 -> a1) and P2hat (u -> a1) from ``recording`` (module doc): a Plant with
    the floor channels a0 as its reference inputs and the actuators u after them, named as
    the recording names its channels (a0:<name> and u:<name> where a name is in both), the
    fit on the held-out last ``holdout`` of the
    samples. ``zeros_at_one`` "auto" or 0, 1, 2 (zeros at z = 1 of the actuator paths; the
    floor paths then get none); ``max_order`` bounds na and nb (ARX) or is the most taps
    divided by 8 (FIR: up to 8 max_order taps) or bounds the poles (FRF). ``nperseg``: the
    FRF structure's segment length, fs / nperseg its resolution (default: the longest power
    of two from 64 to 4096 that leaves _FRF_AVERAGES averages per input)."""
    if structure not in STRUCTURES:
        raise ValueError(f"structure must be one of {', '.join(STRUCTURES)}, got {structure!r}")
    if isinstance(max_order, bool) or int(max_order) != max_order or not 1 <= max_order <= 30:
        raise ValueError(f"max_order must be a whole number from 1 to 30, got {max_order!r}")
    if not (isinstance(holdout, (int, float)) and 0.05 <= holdout <= 0.5):
        raise ValueError(f"holdout must be a fraction from 0.05 to 0.5 of the recording, got {holdout!r}")
    if zeros_at_one != "auto" and zeros_at_one not in (0, 1, 2):
        raise ValueError(f"zeros_at_one must be 'auto', 0, 1 or 2, got {zeros_at_one!r}")
    _check(recording)
    X = np.vstack([recording.a0, recording.u])
    Y = recording.a1
    n_ref, p = recording.a0.shape[0], X.shape[0]
    N = X.shape[1]
    n_fit = int(round((1 - holdout) * N))
    n_sel = int(round(0.7 * n_fit))
    need = 40 * (p * (max_order + 2) + max_order) + 2 * _FIR_SCAN
    if n_sel < need or N - n_fit < 100:
        raise ValueError(f"the recording has {N} samples; identification up to order {max_order} with {p} inputs "
                         f"needs at least {int(np.ceil(need / 0.7 / (1 - holdout)))} (or a lower max_order)")
    mean_x, mean_y = X[:, :n_fit].mean(axis=1, keepdims=True), Y[:, :n_fit].mean(axis=1, keepdims=True)
    X, Y = X - mean_x, Y - mean_y
    cond = np.linalg.cond(X[:, :n_fit] @ X[:, :n_fit].T)
    if not np.isfinite(cond) or cond > 1e10:
        raise ValueError(f"the inputs [a0; u] are (nearly) linearly dependent (condition number {cond:.3g}): excite "
                         "the actuators with signals independent of the floor and of each other")
    if structure == "frf":
        nperseg = _check_nperseg(nperseg, n_sel, p, max_order, recording.fs)
    elif nperseg is not None:
        raise ValueError(f"nperseg is the frf structure's segment length; structure {structure!r} takes none")
    m_choices = [(0, 0), (0, 1), (0, 2)] if zeros_at_one == "auto" else [(0, int(zeros_at_one))]
    if structure == "fir":
        grid = [(0, nb) for nb in sorted({max(1, int(round(k))) for k in np.geomspace(1, 8 * max_order, 12)})]
    elif structure == "frf":  # n poles, a proper numerator of n + 1 taps per path
        grid = [(na, na + 1) for na in range(1, max_order + 1)]
    else:
        grid = [(na, nb) for na in range(1, max_order + 1) for nb in range(max(1, na - 2), na + 2)]
    def fitted(out, stop, na, nb):
        return _frf_fit(out, recording.fs, nperseg, stop, na) if structure == "frf" else out.fit(stop, na, nb)

    B, A, orders, fits, resid = [], [], [], [], []
    for i in range(Y.shape[0]):
        y = Y[i]
        delays = _delays(y[:n_sel], X[:, :n_sel], _FIR_SCAN, 0 if structure == "fir" else 2 * max_order)

        def score(m, na, nb):
            out = _Output(y[:n_fit], X[:, :n_fit], delays, m)
            a, bs = fitted(out, n_sel, na, nb)
            e = y[n_sel:n_fit] - out.simulate(a, bs)[n_sel:]
            return (float(e @ e / e.size), na + p * nb - sum(m), na, nb, m)

        def pick(cands):
            least = min(c[0] for c in cands)
            return min((c for c in cands if c[0] <= least * (1 + _TIE)), key=lambda c: (c[1], c[0]))

        # the zeros at z = 1 at the largest orders of the grid, then the orders with them
        top = grid[-1]
        m = pick([score([m0] * n_ref + [m1] * (p - n_ref), *top) for m0, m1 in m_choices])[4]
        best = pick([score(m, na, nb) for na, nb in grid])
        _, _, na, nb, m = best
        # the scan's delays are a first guess: a weak path's taps drown in the strong paths'
        # residual, so each input's delay is chosen again with the others modelled, and the
        # orders with the new delays, until the delays stay
        for _ in range(3):
            out = _Output(y, X, delays, m)
            new = _delays_on_their_own(out, *fitted(out, n_fit, na, nb), n_fit)
            if np.array_equal(new, delays):
                break
            delays = new
            _, _, na, nb, m = pick([score(m, na, nb) for na, nb in grid])
        out = _Output(y, X, delays, m)
        a, bs = fitted(out, n_fit, na, nb)
        ysim = out.simulate(a, bs)
        fits.append(_fit_percent(y[n_fit:], ysim[n_fit:]))
        resid.append(float(np.std(y[n_fit:] - ysim[n_fit:])))
        zf = [np.poly(np.ones(k)) if k else np.ones(1) for k in m]
        B.append([list(np.convolve(zf[j], bs[j])) for j in range(p)])
        A.append([list(a)] * p)
        orders.append({"na": na, "nb": nb, "delay": tuple(int(d) for d in delays), "zeros_at_one": tuple(m)})
    names_in = list(recording.a0_names) + list(recording.u_names)
    if len(set(names_in)) < len(names_in):  # a0 and u channels of one name (ch0, ...): told apart by group
        names_in = [f"a0:{n}" for n in recording.a0_names] + [f"u:{n}" for n in recording.u_names]
    tf = discrete_tf_matrix(B, A, dt=1.0 / recording.fs, delay=np.array([o["delay"] for o in orders]))
    plant = make_plant(tf, n_ref=n_ref, input_names=names_in, output_names=list(recording.a1_names),
                       name=name or "identified")
    return Identification(plant, np.array(fits), tuple(orders), structure, n_fit, N - n_fit, np.array(resid))
