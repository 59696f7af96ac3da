"""MIMO frequency response estimation from measured time series: the H1 estimator with
Welch averaging, multiple coherence and random-error confidence bounds.

For inputs u (q channels) and outputs y, segment k of length ``nperseg`` is windowed
and transformed, U_k(f) (q,), Y_k(f) (n_out,), and the one-sided cross spectra are
averaged over the K segments:

    Suu = c <U U^H>   (q, q)        Syu = c <Y U^H>   (n_out, q)        Syy = c <Y Y^H>
    c = 2 / (fs sum w^2)  (1 / (fs sum w^2) at 0 Hz and Nyquist)

    H1 = Syu Suu^-1                                       (least squares over segments)
    gamma^2_y = (Syu Suu^-1 Suy)_yy / Syy_yy              multiple coherence of output y
    Gnn_y = (1 - gamma^2_y) Syy_yy                        residual (noise) spectrum
    gamma^2_yi = |Syu_yi|^2 / (Syy_yy Suu_ii)             ordinary coherence (diagnostic)

Confidence bound (Bendat & Piersol, Random Data, 4th ed., Sec. 9.3, multiple-input
random errors): with Gaussian output noise uncorrelated with the inputs and n_d
independent averages, the row H_y of H obeys, with probability 1 - alpha,

    (H1_y - H_y) Suu (H1_y - H_y)^H <= q / (n_d - q) * F_{2q, 2(n_d - q); alpha} * Gnn_y,

an F statistic: 2q real parameters, 2(n_d - q) real residual degrees of freedom.
Its extent along element i gives the radius reported in ``bound``:

    |H1_yi - H_yi| <= r_yi,   r_yi^2 = q / (n_d - q) F_{2q, 2(n_d-q); alpha} (1 - gamma^2_y) Syy / G_ii.(q-1)!

where G_ii.(q-1)! = 1 / (Suu^-1)_ii is input i's auto spectrum conditioned on the
other q - 1 inputs. (Bendat & Piersol write 2q / (n - 2q) F_{2q, n - 2q} with
n = 2 n_d statistical degrees of freedom; that is the same number.) This
``region="joint"`` radius bounds all q elements of a row at once, so each element
alone is covered with probability >= 1 - alpha. ``region="element"`` gives the
per-element (marginal) radius, 1 / (n_d - q) F_{2, 2(n_d - q); alpha} in place of the
joint factor, covered with probability 1 - alpha. At 0 Hz and Nyquist the Fourier
coefficients are real and the degrees of freedom halve: F_{q, n_d-q} and F_{1, n_d-q}.
For q = 1 the joint form is the familiar SISO bound
r^2 = 1/(n_d - 1) F_{2, 2(n_d-1)} (1 - gamma^2) / gamma^2 |H|^2.

Effective number of averages: with ``noverlap = 0`` (the default) the segments are
disjoint and n_d = K. With overlap, n_d is Welch's (1967) equivalent count for the
variance of an averaged spectrum,

    n_d = K / (1 + 2 sum_{m=1}^{K-1} (1 - m/K) rho(m)^2),
    rho(m) = sum_n w[n] w[n + m S] / sum_n w[n]^2,   S = nperseg - noverlap,

e.g. about 0.95 K for a Hann window at 50 % overlap (rho(1) = 1/6).

The bounds cover random error only; the window's bias (leakage, significant where
H changes within a few bins, e.g. at lightly damped resonances) is not in them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal as _sig
from scipy import stats as _stats

from .analysis import FrequencyResponse

__all__ = ["FrfEstimate", "estimate_frf", "effective_averages"]


@dataclass(frozen=True, eq=False)
class FrfEstimate:
    """An H1 estimate with its quality measures, shapes in python-control order.

    freq_hz (n_freq,); H (n_out, n_in, n_freq) complex; coherence (n_out, n_freq): the
    multiple coherence of each output with all inputs of the estimate; ordinary_coherence
    (n_out, n_in, n_freq); bound (n_out, n_in, n_freq): the radius r of the disc
    |H - H_true| <= r at ``confidence`` (see the module docstring); n_averages: the
    effective number of independent averages n_d; n_segments: segments averaged;
    Suu (n_in, n_in, n_freq), Syu (n_out, n_in, n_freq), Syy (n_out, n_out, n_freq):
    one-sided cross spectra in units^2/Hz.
    """

    freq_hz: np.ndarray
    H: np.ndarray
    coherence: np.ndarray
    ordinary_coherence: np.ndarray
    bound: np.ndarray
    n_averages: float
    n_segments: int
    confidence: float
    region: str
    Suu: np.ndarray
    Syu: np.ndarray
    Syy: np.ndarray
    input_names: tuple = ()
    output_names: tuple = ()

    def __post_init__(self):
        n_out, n_in, n_f = np.shape(self.H)
        expect = {"freq_hz": (n_f,), "coherence": (n_out, n_f), "ordinary_coherence": (n_out, n_in, n_f),
                  "bound": (n_out, n_in, n_f), "Suu": (n_in, n_in, n_f), "Syu": (n_out, n_in, n_f),
                  "Syy": (n_out, n_out, n_f)}
        for name, shape in expect.items():
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"{name} must have shape {shape} to match H {np.shape(self.H)}, "
                                 f"got {np.shape(getattr(self, name))}")
        for name, n, prefix in (("input_names", n_in, "u"), ("output_names", n_out, "y")):
            names = tuple(getattr(self, name)) or tuple(f"{prefix}{k}" for k in range(n))
            if len(names) != n:
                raise ValueError(f"{name} must have {n} entries, got {len(names)}")
            object.__setattr__(self, name, names)

    def __repr__(self) -> str:
        n_out, n_in, n_f = self.H.shape
        f = self.freq_hz
        span = f"{f[0]:.3g}-{f[-1]:.4g} Hz" if n_f else "no frequencies"
        res = f", {f[1] - f[0]:.3g} Hz resolution" if n_f > 1 else ""
        return (f"FrfEstimate({n_out}x{n_in} H1, {n_f} frequencies, {span}{res}, "
                f"{self.n_averages:.0f} averages, median coherence {np.median(self.coherence):.3f})")

    @property
    def shape(self) -> tuple[int, int]:
        """(n_outputs, n_inputs)."""
        return self.H.shape[:2]

    def to_frequency_response(self, name: str = "") -> FrequencyResponse:
        return FrequencyResponse(self.freq_hz, self.H, name)

    def magnitude_db(self) -> np.ndarray:
        """20 log10 |H|, shape (n_out, n_in, n_freq)."""
        with np.errstate(divide="ignore"):
            return 20 * np.log10(np.abs(self.H))

    def select(self, outputs=None, inputs=None) -> "FrfEstimate":
        """The sub-matrix H[outputs][:, inputs]; each argument an int, slice or index list
        (None: all). Coherences and bounds are kept as estimated with all inputs."""
        n_out, n_in = self.shape
        o = _indices(outputs, n_out, "outputs")
        i = _indices(inputs, n_in, "inputs")
        return FrfEstimate(
            freq_hz=self.freq_hz, H=self.H[np.ix_(o, i)], coherence=self.coherence[o],
            ordinary_coherence=self.ordinary_coherence[np.ix_(o, i)], bound=self.bound[np.ix_(o, i)],
            n_averages=self.n_averages, n_segments=self.n_segments, confidence=self.confidence,
            region=self.region, Suu=self.Suu[np.ix_(i, i)], Syu=self.Syu[np.ix_(o, i)],
            Syy=self.Syy[np.ix_(o, o)], input_names=tuple(self.input_names[k] for k in i),
            output_names=tuple(self.output_names[k] for k in o))

    def plot(self, axes=None, channels=None, label: str = "H1 estimate", **kwargs):
        """Grid of |H| in dB against log frequency, one panel per (output, input), with the
        confidence band shaded and the output's multiple coherence on a right-hand axis.

        channels: optional (outputs, inputs) as for ``select``. axes: an existing
        (n_out, n_in) array of axes. ``label`` names the estimate's curve; matplotlib line
        keywords (``color=``, ``lw=``, ...) apply to it. Returns (fig, axes), axes shaped
        (n_out, n_in).
        """
        from .plots import new_figure

        est = self if channels is None else self.select(*channels)
        n_out, n_in = est.shape
        if axes is None:
            fig, axes = new_figure(n_out, n_in, figsize=(2.8 * n_in + 1.0, 2.2 * n_out + 0.6),
                                   sharex=True, squeeze=False)
        else:
            axes = np.asarray(axes, dtype=object)
            if axes.size != n_out * n_in:
                raise ValueError(f"axes must hold {n_out} x {n_in} = {n_out * n_in} axes for this "
                                 f"estimate, got {axes.size}")
            axes = axes.reshape(n_out, n_in)
            fig = axes.flat[0].figure
        keep = est.freq_hz > 0
        f = est.freq_hz[keep]
        mag = np.abs(est.H[..., keep])
        r = est.bound[..., keep]
        floor = max(float(mag[mag > 0].min()) if np.any(mag > 0) else 1e-12, 1e-300) * 1e-2
        for o in range(n_out):
            for i in range(n_in):
                ax = axes[o, i]
                lo = np.maximum(mag[o, i] - r[o, i], floor)
                line = {"color": "C0", "lw": 1.0, **kwargs}
                ax.fill_between(f, 20 * np.log10(lo), 20 * np.log10(mag[o, i] + r[o, i]),
                                color=line["color"], alpha=0.25, lw=0,
                                label=f"{est.confidence:.0%} confidence bound")
                ax.semilogx(f, 20 * np.log10(np.maximum(mag[o, i], floor)), label=label, **line)
                ax.grid(True, which="both", alpha=0.3)
                tw = ax.twinx()
                tw.semilogx(f, est.coherence[o, keep], color="0.45", lw=0.7, ls="--",
                            label="multiple coherence (right axis)")
                tw.set_ylim(0.0, 1.05)
                if i == n_in - 1:
                    tw.set_ylabel(r"$\gamma^2$ (multiple)", fontsize="small")
                else:
                    tw.set_yticklabels([])
                ax.set_title(f"{est.output_names[o]} / {est.input_names[i]}", fontsize="small")
                if i == 0:
                    ax.set_ylabel("magnitude [dB]")
                if o == n_out - 1:
                    ax.set_xlabel("frequency [Hz]")
        h, lab = axes[0, 0].get_legend_handles_labels()
        th, tlab = tw.get_legend_handles_labels()
        fig.legend(h + th, lab + tlab, loc="outside lower center", ncols=3, fontsize="small", frameon=False)
        return fig, axes


def _indices(sel, n: int, what: str) -> np.ndarray:
    if sel is None:
        return np.arange(n)
    try:
        idx = np.atleast_1d(np.arange(n)[sel])
    except (IndexError, TypeError) as exc:
        raise ValueError(f"{what} must be an int, slice or list of indices below {n}, got {sel!r} "
                         f"({exc})") from None
    if idx.size == 0:
        raise ValueError(f"{what} selection {sel!r} is empty")
    return idx


def effective_averages(window: np.ndarray, n_segments: int, step: int) -> float:
    """Welch's equivalent number of independent averages for ``n_segments`` windowed
    segments ``step`` samples apart (module docstring); equals n_segments without overlap."""
    w = np.asarray(window, dtype=float)
    L, K = w.size, int(n_segments)
    ww = float(np.dot(w, w))
    acc = 0.0
    for m in range(1, K):
        lag = m * step
        if lag >= L:
            break
        rho = float(np.dot(w[: L - lag], w[lag:])) / ww
        acc += (1.0 - m / K) * rho * rho
    return K / (1.0 + 2.0 * acc)


def _as_channels(x, name: str) -> np.ndarray:
    a = np.asarray(x)
    if a.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be a real numeric array (n_channels, n_samples), got dtype {a.dtype}")
    a = a.astype(float)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[0] < 1:
        raise ValueError(f"{name} must have shape (n_channels, n_samples) with time on the last "
                         f"axis, got shape {np.shape(x)}")
    bad = ~np.isfinite(a)
    if bad.any():
        ch, k = np.argwhere(bad)[0]
        raise ValueError(f"{name} has a non-finite value ({a[ch, k]}) in channel {ch} at sample {k}; "
                         "remove or repair it before estimating")
    return a


def _fmt_freqs(f: np.ndarray) -> str:
    shown = ", ".join(f"{x:g}" for x in f[:8])
    return shown + (f", ... ({f.size} in all)" if f.size > 8 else "")


def estimate_frf(u, y, fs: float, *, nperseg: int, noverlap: int | None = None, window="hann",
                 detrend=False, confidence: float = 0.95, region: str = "joint", f_range=None,
                 rcond: float = 1e-10, input_names=None, output_names=None) -> FrfEstimate:
    """H1 estimate of the MIMO response from u (n_inputs, N) to y (n_outputs, N).

    nperseg: segment length (frequency resolution fs / nperseg). noverlap: samples
    shared by consecutive segments, default 0 (independent averages). window: a
    ``scipy.signal.get_window`` spec or an array of length nperseg. detrend: False,
    "constant" or "linear", per segment. confidence: 1 - alpha of ``bound``. region:
    "joint" (Bendat & Piersol, default) or "element" (module docstring). f_range:
    (f_lo, f_hi) Hz, keep only those bins (and require excitation only there). rcond:
    Suu(f) counts as singular where its smallest eigenvalue is below rcond times its
    largest, or its largest below rcond times the largest over all kept frequencies.
    1-D u or y count as one channel.
    """
    u = _as_channels(u, "u")
    y = _as_channels(y, "y")
    if u.shape[1] != y.shape[1]:
        raise ValueError(f"u and y must have the same number of samples (last axis), got u "
                         f"{u.shape} and y {y.shape}")
    if not (np.isscalar(fs) and np.isfinite(fs) and fs > 0):
        raise ValueError(f"fs must be a finite sampling frequency > 0 Hz, got {fs!r}")
    q, N = u.shape
    if isinstance(nperseg, bool) or not isinstance(nperseg, (int, np.integer)) or not 2 <= nperseg <= N:
        raise ValueError(f"nperseg must be an integer in 2..{N} (the record length), got {nperseg!r}")
    noverlap = 0 if noverlap is None else noverlap
    if isinstance(noverlap, bool) or not isinstance(noverlap, (int, np.integer)) or not 0 <= noverlap < nperseg:
        raise ValueError(f"noverlap must be an integer in 0..{nperseg - 1}, got {noverlap!r}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), e.g. 0.95, got {confidence!r}")
    if region not in ("joint", "element"):
        raise ValueError(f"region must be 'joint' or 'element', got {region!r}")
    if detrend not in (False, None, "constant", "linear"):
        raise ValueError(f"detrend must be False, 'constant' or 'linear', got {detrend!r}")

    if isinstance(window, np.ndarray):
        w = np.asarray(window, dtype=float)
        if w.shape != (nperseg,):
            raise ValueError(f"window array must have shape ({nperseg},), got {w.shape}")
    else:
        w = _sig.get_window(window, nperseg)
    step = nperseg - noverlap
    K = 1 + (N - nperseg) // step
    n_d = effective_averages(w, K, step)
    if n_d <= q:
        raise ValueError(f"too few averages: {K} segments of {nperseg} samples (step {step}) give "
                         f"n_d = {n_d:.3g} effective averages, need n_d > n_inputs = {q}; "
                         f"use a shorter nperseg or a longer record (a few tens of averages "
                         f"per input for useful bounds)")

    def spectra(x):
        seg = np.lib.stride_tricks.sliding_window_view(x, nperseg, axis=-1)[:, : K * step: step]
        if detrend:
            seg = _sig.detrend(seg, type=detrend, axis=-1)
        return np.fft.rfft(seg * w, axis=-1)  # (n_ch, K, n_freq)

    Uf, Yf = spectra(u), spectra(y)
    f = np.fft.rfftfreq(nperseg, 1.0 / fs)
    scale = np.full(f.size, 2.0 / (fs * float(np.dot(w, w)) * K))
    real_bin = np.zeros(f.size, dtype=bool)
    real_bin[0] = True
    if nperseg % 2 == 0:
        real_bin[-1] = True
    scale[real_bin] /= 2.0

    if f_range is not None:
        lo, hi = f_range
        keep = (f >= lo) & (f <= hi)
        if not keep.any():
            raise ValueError(f"f_range {f_range} holds no frequency bin; bins are 0..{f[-1]:g} Hz "
                             f"in steps of {fs / nperseg:g} Hz")
        f, scale, real_bin = f[keep], scale[keep], real_bin[keep]
        Uf, Yf = Uf[..., keep], Yf[..., keep]

    Suu = np.einsum("ikf,jkf->ijf", Uf, Uf.conj()) * scale
    Syu = np.einsum("okf,ikf->oif", Yf, Uf.conj()) * scale
    Syy = np.einsum("okf,pkf->opf", Yf, Yf.conj()) * scale

    S = np.moveaxis(Suu, -1, 0)  # (n_freq, q, q)
    lam = np.linalg.eigvalsh(S)
    lam_max = lam[:, -1]
    singular = (lam[:, 0] <= rcond * lam_max) | (lam_max <= rcond * lam_max.max())
    if singular.any():
        raise ValueError(f"the input cross-spectral matrix Suu is singular (eigenvalue ratio below "
                         f"rcond = {rcond:g}) at {singular.sum()} of {f.size} frequencies: "
                         f"{_fmt_freqs(f[singular])} Hz. The inputs are not persistently exciting "
                         f"there (missing power, or channels that are linear combinations of each "
                         f"other within a segment); excite them independently or restrict f_range")
    S_inv = np.linalg.inv(S)
    H = np.moveaxis(np.moveaxis(Syu, -1, 0) @ S_inv, 0, -1)  # Syu Suu^-1

    syy = np.real(np.einsum("oof->of", Syy))
    explained = np.real(np.einsum("oif,oif->of", H, Syu.conj()))  # (Syu Suu^-1 Suy)_oo
    resid = np.maximum(syy - explained, 0.0)
    pos = syy > 0
    coh = np.clip(np.divide(explained, syy, out=np.zeros_like(syy), where=pos), 0.0, 1.0)
    suu = np.real(np.einsum("iif->if", Suu))
    den = syy[:, None, :] * suu[None, :, :]
    ord_coh = np.clip(np.divide(np.abs(Syu) ** 2, den, out=np.zeros_like(den), where=den > 0), 0.0, 1.0)

    dfd_c = 2.0 * (n_d - q)  # complex bins; real bins (0 Hz, Nyquist) have half
    if region == "joint":
        factor = np.where(real_bin, q / (n_d - q) * _stats.f.ppf(confidence, q, dfd_c / 2),
                          q / (n_d - q) * _stats.f.ppf(confidence, 2 * q, dfd_c))
    else:
        factor = np.where(real_bin, 1.0 / (n_d - q) * _stats.f.ppf(confidence, 1, dfd_c / 2),
                          1.0 / (n_d - q) * _stats.f.ppf(confidence, 2, dfd_c))
    inv_cond = np.real(np.einsum("fii->if", S_inv))  # 1 / G_ii.(q-1)!
    bound = np.sqrt(factor * resid[:, None, :] * inv_cond[None, :, :])

    return FrfEstimate(freq_hz=f, H=H, coherence=coh, ordinary_coherence=ord_coh, bound=bound,
                       n_averages=float(n_d), n_segments=int(K), confidence=float(confidence),
                       region=region, Suu=Suu, Syu=Syu, Syy=Syy,
                       input_names=tuple(input_names or ()), output_names=tuple(output_names or ()))
