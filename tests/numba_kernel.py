"""The paper's closed loop, sample by sample, in numba: what a Python user writes to compare
against the Rust core (`hardmount bench` reports the ratio of the two).

A comparison, not part of the package. It runs the same algorithm as
crates/hardmount-core/src/selftuning/closed_loop.rs for the paper's structure (docs/kernel.md):
the generalized FIR basis (H on a0, beta, eq. (25); u_FF = H (W psi), eq. (27)), the skyhook
feedback (5), the FeLMS error filter (31) (for a bilinear design the core's minimal form, one bank
and its taps on the differences; otherwise a bank per output) and update (34) with the normalized step (45), and
the plant as a real modal form, with the algebraic loop through D_u and d_fb solved by the
inverse built once. The same structures as the core: DF2T cascades, block-diagonal state
space (a tridiagonal sweep for A), no dense A.

Written as a capable user would: one @njit function over typed float64 arrays, fastmath
off, nopython mode, no allocation in the loop, the small helpers inlined by numba
(`inline="always"`: 10-15 % faster here than leaving it to LLVM).

The guard rails: every check the core's guard runs on a healthy sample runs here too (a0
and a1 finite and in range, u finite, J and the step finite, the averaged cost against its
reference, which also gates the update, the weight norm, the snapshots), so that both loops
do the same work per sample; with no actuator limits the clamp changes nothing and is left
out. What the guard does on a fault (hold, ramp, roll back, resume) is not written: the run
stops at that sample and `run` raises, naming it.
Sensor noise, overrides, actuator limits (`u_max`) and stuck-input detection
(`stuck_after`) are not supported and refused when configured.
"""
from __future__ import annotations

import time

import numpy as np
from numba import njit

from hardmount.selftuning.reference import guard_config

__all__ = ["NumbaClosedLoop"]

U32_MAX = 2**32 - 1
F64_MAX = float(np.finfo(float).max)

# Guard constants, in this order in the `guard` array of _run.
_G_A0_MAX, _G_A1_MAX, _G_W_NORM2_MAX, _G_DRIFT2, _G_ALPHA, _G_LEAK, _G_COST_RATIO, _G_WARMUP, \
    _G_RECOVER_AFTER, _G_COST_SETTLE, _G_SNAPSHOT_EVERY = range(11)
# What stopped a run (`status[1]`).
STOP_REASONS = {1: "a0 not finite or out of range", 2: "a1 not finite or out of range",
                3: "u not finite", 4: "J or the step size not finite", 5: "the weights diverged"}


@njit(inline="always")
def _bank_free(sos, z, y):
    """`y`: the outputs of a bank (one cascade on every channel) for zero input, the state
    `z` (n_sections, 2, channels) unchanged."""
    for ch in range(y.shape[0]):
        y[ch] = 0.0
    for i in range(sos.shape[0]):
        b0 = sos[i, 0]
        for ch in range(y.shape[0]):
            y[ch] = b0 * y[ch] + z[i, 0, ch]


@njit(inline="always")
def _bank_step(sos, z, xy):
    """One sample of a bank of DF2T sections `[b0, b1, b2, 1, a1, a2]`, in place: `xy[ch]`
    becomes channel ch's output. Section by section over all channels (the channels are
    independent, so the inner loop vectorizes without reordering any sum)."""
    for i in range(sos.shape[0]):
        b0, b1, b2, a1, a2 = sos[i, 0], sos[i, 1], sos[i, 2], sos[i, 4], sos[i, 5]
        for ch in range(xy.shape[0]):
            x = xy[ch]
            y = b0 * x + z[i, 0, ch]
            z[i, 0, ch] = b1 * x - a1 * y + z[i, 1, ch]
            z[i, 1, ch] = b2 * x - a2 * y
            xy[ch] = y


@njit(inline="always")
def _add_mul(mt, x, y):
    """`y += M x` with `mt = M^T` (C order): one contiguous axpy per column of M."""
    for j in range(x.shape[0]):
        xj = x[j]
        for r in range(y.shape[0]):
            y[r] += mt[j, r] * xj


@njit(inline="always")
def _ss_output(cdt, x, u, n_u, y):
    """`y = C x + D[:, :n_u] u[:n_u]` (the later inputs taken as zero), `cdt = [C D]^T`."""
    n = x.shape[0]
    for r in range(y.shape[0]):
        y[r] = 0.0
    for j in range(n):
        xj = x[j]
        for r in range(y.shape[0]):
            y[r] += cdt[j, r] * xj
    for j in range(n_u):
        uj = u[j]
        for r in range(y.shape[0]):
            y[r] += cdt[n + j, r] * uj


@njit(inline="always")
def _ss_update(diag, upper, lower, bt, x, u, scratch):
    """`x <- A x + B u` with A block diagonal in 1x1 and 2x2 blocks (`A[i, i]`, `A[i, i + 1]`,
    `A[i + 1, i]`: three multiply-adds per state), `bt = B^T`."""
    n = x.shape[0]
    for i in range(n):
        scratch[i] = diag[i] * x[i]
    for i in range(n - 1):
        scratch[i] += upper[i] * x[i + 1]
        scratch[i + 1] += lower[i] * x[i]
    _add_mul(bt, u, scratch)
    for i in range(n):
        x[i] = scratch[i]


@njit(inline="always")
def _bad(x, limit):
    for v in x:
        if not np.isfinite(v) or abs(v) > limit:
            return True
    return False


@njit
def _run(a0, decimate, j_out, w_out, a1_out,
         h_sos, beta, n_sos, deriv_sos, taps, mix_diag, mix_upper, mix_lower, mix_bt, mix_cdt,
         fb_sos, neg_gain_t, d_fb, mu_bar, eps,
         p_diag, p_upper, p_lower, p_bt, p_cdt, d_u_t, loop_inv_t, guard, adapting,
         w, z_h, z_uff, z_n, z_deriv, z_last, x_mix, z_fb, x_plant, g_w_good, g_w_cand, g_scalars, status):
    """`ClosedLoopConfig::run` for the paper's structure; the state arrays (`w` to
    `g_scalars`) carry over. Matrices come transposed (`*_t`, `*_bt = B^T`, `*_cdt =
    [C D]^T`) so that every product is a run of contiguous axpys. `a1_out` (n_sens, N)
    records a1, (n_sens, 0) nothing. `status` gets (samples run, stop reason or 0)."""
    n_ref, n_samples = a0.shape
    n_act, n_sens = d_u_t.shape
    n_reg = 2 * n_ref
    n_w = w.shape[0]
    n_k = deriv_sos.shape[0]
    n_out = taps.shape[0] if taps.shape[0] > 0 else n_k
    n_col = taps.shape[1]
    n_floor = n_ref
    # Per-sample scratch, allocated once per run.
    a0k = np.empty(n_ref)
    psi = np.empty(n_reg)
    phi = np.empty(n_reg)
    u_ff = np.empty(n_act)
    u = np.empty(n_act)
    y0 = np.empty(n_sens)
    y = np.empty(n_sens)
    f0 = np.empty(n_sens)
    a1 = np.empty(n_sens)
    v = np.empty(n_out * n_sens)
    diffs = np.empty((max(n_col, 1), n_sens))
    e = np.empty(n_act)
    plant_in = np.empty(n_floor + n_act)
    s_plant = np.empty(x_plant.shape[0])
    s_mix = np.empty(x_mix.shape[0])
    a0_max, a1_max = guard[_G_A0_MAX], guard[_G_A1_MAX]
    w_norm2_max, drift2, alpha, leak = guard[_G_W_NORM2_MAX], guard[_G_DRIFT2], guard[_G_ALPHA], guard[_G_LEAK]
    cost_ratio = guard[_G_COST_RATIO]
    warmup_len, recover_after = int(guard[_G_WARMUP]), int(guard[_G_RECOVER_AFTER])
    cost_settle, snapshot_every = int(guard[_G_COST_SETTLE]), int(guard[_G_SNAPSHOT_EVERY])
    # Guard state: cost_fast, cost_ref, high_run, warmup, good_run, since_snapshot, window_clean.
    cost_fast, cost_ref = g_scalars[0], g_scalars[1]
    high_run, warmup, good_run = int(g_scalars[2]), int(g_scalars[3]), int(g_scalars[4])
    since_snapshot, window_clean = int(g_scalars[5]), g_scalars[6] != 0.0
    record = a1_out.shape[1] == n_samples
    snap = 0
    stop = 0
    k = 0
    while k < n_samples:
        for i in range(n_ref):
            a0k[i] = a0[i, k]
        # Plant free output y0 = C x + D_a0 a0.
        _ss_output(p_cdt, x_plant, a0k, n_floor, y0)
        # Feedforward: guard check, psi = [a0; beta H a0] (25), u_FF = H (W psi) (27).
        if _bad(a0k, a0_max):
            stop = 1
            break
        for i in range(n_ref):
            psi[i] = a0k[i]
            psi[n_ref + i] = a0k[i]
        _bank_step(h_sos, z_h, psi[n_ref:])
        for i in range(n_ref):
            psi[n_ref + i] *= beta
        for i in range(n_act):
            acc = 0.0
            for j in range(n_reg):
                acc += w[i * n_reg + j] * psi[j]
            u_ff[i] = acc
        _bank_step(h_sos, z_uff, u_ff)
        # The loop: f0 the feedback bank's free output, u = u_FF - G (f0 + d_fb a1) and
        # a1 = (I + d_fb D_u G)^-1 (y0 + D_u (u_FF - G f0)).
        _bank_free(fb_sos, z_fb, f0)
        for i in range(n_act):
            u[i] = u_ff[i]
        _add_mul(neg_gain_t, f0, u)
        for i in range(n_sens):
            y[i] = y0[i]
        _add_mul(d_u_t, u, y)
        for i in range(n_sens):
            a1[i] = 0.0
        _add_mul(loop_inv_t, y, a1)
        for i in range(n_sens):
            f0[i] += d_fb * a1[i]
        for i in range(n_act):
            u[i] = u_ff[i]
        _add_mul(neg_gain_t, f0, u)
        if _bad(a1, a1_max):
            stop = 2
            break
        # Adapt: u clamped (no limits: only the finite test), the error filter (31), J, the
        # step (45), the guard's cost test, the update (34), the book-keeping.
        for i in range(n_act):
            if not np.isfinite(u[i]):
                stop = 3
        if stop:
            break
        for i in range(n_reg):
            phi[i] = psi[i]
        _bank_step(n_sos, z_n, phi)
        power = 0.0
        for i in range(n_reg):
            power += phi[i] * phi[i]
        if n_col > 0:
            # one bank u, its differences D^j u, v_k = sum_j taps[k, j] D^j u
            for i in range(n_sens):
                diffs[0, i] = a1[i]
            _bank_step(deriv_sos[0], z_deriv[0], diffs[0])
            for jd in range(1, n_col):
                for i in range(n_sens):
                    diffs[jd, i] = diffs[jd - 1, i] - z_last[jd - 1, i]
                    z_last[jd - 1, i] = diffs[jd - 1, i]
            for b in range(n_out):
                for i in range(n_sens):
                    v[b * n_sens + i] = 0.0
                for jd in range(n_col):
                    t = taps[b, jd]
                    if t != 0.0:
                        for i in range(n_sens):
                            v[b * n_sens + i] = t * diffs[jd, i] + v[b * n_sens + i]
        else:
            for b in range(n_k):
                vb = v[b * n_sens:(b + 1) * n_sens]
                for i in range(n_sens):
                    vb[i] = a1[i]
                _bank_step(deriv_sos[b], z_deriv[b], vb)
        _ss_output(mix_cdt, x_mix, v, v.shape[0], e)
        _ss_update(mix_diag, mix_upper, mix_lower, mix_bt, x_mix, v, s_mix)
        j = 0.0
        for i in range(n_act):
            j += e[i] * e[i]
        mu = mu_bar / (eps + power)
        if not (np.isfinite(j) and np.isfinite(mu) and mu > 0.0):
            stop = 4
            break
        cost_fast += alpha * (j * mu - cost_fast)
        adapt = adapting and min(good_run + 1, U32_MAX) >= recover_after and not (cost_fast > cost_ratio * cost_ref)
        norm2 = 0.0
        if adapt:
            for i in range(n_act):
                g = mu * e[i]
                for jj in range(n_reg):
                    w[i * n_reg + jj] -= g * phi[jj]
            for i in range(n_w):
                norm2 += w[i] * w[i]
        good_run = min(good_run + 1, U32_MAX)
        diverged = adapt and not (norm2 <= w_norm2_max)
        if warmup > 0:
            warmup -= 1
        else:
            cost_ref = min(cost_ref * leak, cost_fast)
            high = cost_fast > cost_ratio * cost_ref
            high_run = min(high_run + 1, U32_MAX) if high else 0
            if high and adapting:
                d2, g2 = 0.0, 0.0
                for i in range(n_w):
                    d2 += (w[i] - g_w_good[i]) * (w[i] - g_w_good[i])
                    g2 += g_w_good[i] * g_w_good[i]
                if not (d2 <= drift2 * g2):
                    diverged = True
                elif high_run >= cost_settle:
                    cost_ref = np.inf
                    warmup = warmup_len
                    high_run = 0
        if diverged:
            stop = 5
            break
        since_snapshot += 1
        if since_snapshot >= snapshot_every:
            since_snapshot = 0
            if window_clean and warmup == 0:
                g_w_good[:] = g_w_cand
                g_w_cand[:] = w
            window_clean = True
        # The feedback bank advanced with a1; the plant with [a0; u].
        for i in range(n_sens):
            f0[i] = a1[i]
        _bank_step(fb_sos, z_fb, f0)
        for i in range(n_floor):
            plant_in[i] = a0k[i]
        for i in range(n_act):
            plant_in[n_floor + i] = u[i]
        _ss_update(p_diag, p_upper, p_lower, p_bt, x_plant, plant_in, s_plant)
        j_out[k] = j
        if record:
            for i in range(n_sens):
                a1_out[i, k] = a1[i]
        if decimate != 0 and (k + 1) % decimate == 0:
            w_out[snap, :] = w
            snap += 1
        k += 1
    g_scalars[0], g_scalars[1] = cost_fast, cost_ref
    g_scalars[2], g_scalars[3], g_scalars[4] = high_run, warmup, good_run
    g_scalars[5], g_scalars[6] = since_snapshot, 1.0 if window_clean else 0.0
    status[0], status[1] = k, stop


def _block_diagonal(name, a):
    """`A[i, i]`, `A[i, i + 1]`, `A[i + 1, i]` of a real modal form; refuses anything else."""
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    i, j = np.nonzero(a)
    if np.any(np.abs(i - j) > 1):
        raise ValueError(f"{name} must be block diagonal in 1x1 and 2x2 blocks (a real modal form, "
                         "hardmount.to_modal); it has entries off the tridiagonal")
    upper, lower = np.diag(a, 1).copy(), np.diag(a, -1).copy()
    if np.any((upper[:-1] != 0) & (upper[1:] != 0)) or np.any((lower[:-1] != 0) & (lower[1:] != 0)) \
            or np.any((upper[:-1] != 0) & (lower[1:] != 0)) or np.any((lower[:-1] != 0) & (upper[1:] != 0)):
        raise ValueError(f"{name} must be block diagonal in 1x1 and 2x2 blocks; it has a larger block")
    return np.diag(a).copy(), upper if n > 1 else np.zeros(0), lower if n > 1 else np.zeros(0)


def _modal_ss(name, a, b, c, d):
    """(diag, upper, lower, B^T, [C D]^T) of a system in real modal form."""
    b, c, d = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (b, c, d))
    return (*_block_diagonal(f"{name}_a", a), _c(b.T), _c(np.hstack([c, d]).T))


def _c(x):
    return np.ascontiguousarray(x, dtype=float)


class NumbaClosedLoop:
    """The closed loop of `hardmount._core.ClosedLoop(controller=, plant_a=, ...)` for a
    controller of the paper's structure (`kernel_arguments` of a SelfTuningDesign: basis
    generalized_fir, update felms, skyhook feedback), from zero states and `w0`."""

    def __init__(self, kernel_arguments: dict, *, plant_a, plant_b, plant_c, plant_d, w0=None):
        kw = dict(kernel_arguments)
        if kw.get("basis", "generalized_fir") != "generalized_fir" or kw.get("update", "felms") != "felms":
            raise ValueError("NumbaClosedLoop runs basis='generalized_fir' with update='felms' only, got "
                             f"basis={kw.get('basis')!r}, update={kw.get('update')!r}")
        if kw.get("fb_sos") is None or kw.get("fb_gain") is None:
            raise ValueError("NumbaClosedLoop needs the skyhook feedback: fb_sos and fb_gain")
        self.n_ref, self.n_sens, self.n_act = nr, ns, na = kw["n_ref"], kw["n_sens"], kw["n_act"]
        g = guard_config(kw.get("guard"), na)
        if np.any(np.isfinite(g["u_max"])) or g["stuck_after"] > 0:
            raise ValueError("NumbaClosedLoop runs without actuator limits and stuck-input detection: "
                             f"u_max must be None (got {g['u_max']}) and stuck_after 0 (got {g['stuck_after']})")
        self.guard = np.array([
            g["a0_max"] if np.isfinite(g["a0_max"]) else F64_MAX,
            g["a1_max"] if np.isfinite(g["a1_max"]) else F64_MAX,
            g["w_norm_max"] ** 2, g["cost_min_drift"] ** 2, 1.0 / g["cost_window"],
            float(np.exp2(1.0 / g["cost_drift"])), g["cost_ratio"], min(4 * int(g["cost_window"]), U32_MAX),
            g["recover_after"], g["cost_settle"], g["snapshot_every"]], dtype=float)
        self.h_sos = _c(np.reshape(kw["h_sos"], (-1, 6)))
        self.beta = float(kw["beta"])
        self.n_sos = _c(np.reshape(kw["n_sos"], (-1, 6)))
        self.deriv_sos = _c(kw["deriv_sos"])
        taps = kw.get("deriv_taps")
        self.taps = np.zeros((0, 0)) if taps is None else _c(np.atleast_2d(taps))
        self.mix = _modal_ss("mix", kw["mix_a"], kw["mix_b"], kw["mix_c"], kw["mix_d"])
        self.fb_sos = _c(np.reshape(kw["fb_sos"], (-1, 6)))
        fb_gain = np.reshape(np.asarray(kw["fb_gain"], dtype=float), (na, ns))
        self.neg_gain_t = _c(-fb_gain.T)
        self.d_fb = float(np.prod(self.fb_sos[:, 0]))
        self.mu_bar, self.eps = float(kw["mu_bar"]), float(kw["eps"])
        pd = _c(plant_d)
        if pd.shape != (ns, nr + na):
            raise ValueError(f"plant_d must have shape (n_sens, n_ref + n_act) = ({ns}, {nr + na}), got {pd.shape}")
        self.plant = _modal_ss("plant", plant_a, plant_b, plant_c, pd)
        d_u = pd[:, nr:]
        self.d_u_t = _c(d_u.T)
        self.loop_inv_t = _c(np.linalg.inv(np.eye(ns) + self.d_fb * d_u @ fb_gain).T)
        self.n_w = na * 2 * nr
        self.w0 = np.zeros(self.n_w) if w0 is None else _c(np.reshape(w0, self.n_w))
        self.adapting = True
        self.reset()

    def reset(self):
        """Every state zeroed, the weights back to w0 (trusted by the guard)."""
        nr, ns, na = self.n_ref, self.n_sens, self.n_act
        self.w = self.w0.copy()
        # Bank states (n_sections, 2, channels): scipy's zi of every channel, section by section.
        self.z_h = np.zeros((self.h_sos.shape[0], 2, nr))
        self.z_uff = np.zeros((self.h_sos.shape[0], 2, na))
        self.z_n = np.zeros((self.n_sos.shape[0], 2, 2 * nr))
        self.z_deriv = np.zeros((self.deriv_sos.shape[0], self.deriv_sos.shape[1], 2, ns))
        self.z_last = np.zeros((max(self.taps.shape[1] - 1, 0), ns))
        self.x_mix = np.zeros(self.mix[0].shape[0])
        self.z_fb = np.zeros((self.fb_sos.shape[0], 2, ns))
        self.x_plant = np.zeros(self.plant[0].shape[0])
        self.w_good, self.w_cand = self.w0.copy(), self.w0.copy()
        # cost_fast, cost_ref, high_run, warmup, good_run, since_snapshot, window_clean
        self.g_scalars = np.array([0.0, np.inf, 0.0, self.guard[_G_WARMUP], U32_MAX, 0.0, 1.0])

    def _call(self, a0, j_out, w_out, a1_out, decimate):
        status = np.zeros(2, dtype=np.int64)
        _run(a0, decimate, j_out, w_out, a1_out,
             self.h_sos, self.beta, self.n_sos, self.deriv_sos, self.taps, *self.mix,
             self.fb_sos, self.neg_gain_t, self.d_fb, self.mu_bar, self.eps,
             *self.plant, self.d_u_t, self.loop_inv_t, self.guard, self.adapting,
             self.w, self.z_h, self.z_uff, self.z_n, self.z_deriv, self.z_last, self.x_mix, self.z_fb, self.x_plant,
             self.w_good, self.w_cand, self.g_scalars, status)
        done, stop = int(status[0]), int(status[1])
        if stop:
            raise RuntimeError(f"NumbaClosedLoop stopped at sample {done}: {STOP_REASONS[stop]}; this comparison "
                               "kernel runs the guard's checks but not its responses (hardmount._core.ClosedLoop does)")

    def _outputs(self, a0, decimate, record=True):
        a0 = _c(a0)
        if a0.ndim != 2 or a0.shape[0] != self.n_ref:
            raise ValueError(f"a0 must have shape (n_ref, n_samples) = ({self.n_ref}, N), got {a0.shape}")
        if decimate < 0:
            raise ValueError(f"decimate must be >= 0 (0: no history), got {decimate}")
        n = a0.shape[1]
        n_snap = n // decimate if decimate else 0
        return a0, np.zeros(n), np.zeros((n_snap, self.n_w)), np.zeros((self.n_sens, n if record else 0))

    def run(self, a0, *, decimate: int = 64) -> dict:
        """`ClosedLoop.run(a0, decimate=, record=True)` without noise: dict(J, w_hist, w_final,
        a1m); the state carries over to the next call."""
        a0, j, w_hist, a1 = self._outputs(a0, decimate)
        self._call(a0, j, w_hist, a1, decimate)
        return {"J": j, "w_hist": w_hist, "w_final": self.w.copy(), "a1m": a1}

    def compile(self) -> float:
        """Compile for these argument types (a short run from a fresh state, which is then
        thrown away); returns the seconds it took."""
        t0 = time.perf_counter()
        saved = {k: v.copy() for k, v in vars(self).items() if isinstance(v, np.ndarray)}
        self.run(np.zeros((self.n_ref, 64)))
        for k, v in saved.items():
            setattr(self, k, v)
        return time.perf_counter() - t0

    def time_run(self, a0, *, decimate: int = 64) -> float:
        """Wall-clock seconds of one run of the compiled loop over `a0` from a fresh state,
        as `hardmount._core.bench_closed_loop` times one repeat: outputs allocated before the
        clock starts, a1 not recorded; the object's state is unchanged."""
        a0, j, w_hist, a1 = self._outputs(a0, decimate, record=False)
        saved = {k: v.copy() for k, v in vars(self).items() if isinstance(v, np.ndarray)}
        self.reset()
        t0 = time.perf_counter()
        self._call(a0, j, w_hist, a1, decimate)
        elapsed = time.perf_counter() - t0
        for k, v in saved.items():
            setattr(self, k, v)
        return elapsed
