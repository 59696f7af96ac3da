"""A plain NumPy, sample-by-sample implementation of docs/kernel.md and docs/guard-rails.md.

The correctness oracle for the Rust core (tests/test_reference_paths.py compares every path
to 1e-9 relative) and the baseline `hardmount bench` times beside it. Deliberately simple:
dense matrices, Python loops, no tricks. It follows the core's structure:

- the feedforward bases :class:`GeneralizedFirBasis` (crates/hardmount-core/src/selftuning/
  generalized_fir.rs), :class:`TappedDelayBasis` (tapped_delay.rs), :class:`LaguerreBasis`
  (laguerre.rs) and :class:`KautzBasis` (kautz.rs), picked by the ``basis`` keyword,
- :class:`FilteredErrorLms` (felms.rs), :class:`FilteredReferenceLms` (fxlms.rs) and
  :class:`HybridLms` (hybrid.rs), picked by the ``update`` keyword,
- :class:`Guard` (guard.rs),
- :class:`ReferenceController` (``SelfTuningConfig::step``, mod.rs),
- :class:`ReferenceClosedLoop` (closed_loop.rs),

and takes the same keyword arguments as hardmount._core.SelfTuningController and ClosedLoop.
"""
from __future__ import annotations

import numpy as np

FLAG_NAMES = ("NONFINITE_INPUT", "OUT_OF_RANGE", "STUCK_INPUT", "SATURATED", "DIVERGED",
              "ROLLED_BACK", "NONFINITE_OUTPUT", "HOLDING", "RECOVERING")
FLAGS = {name: 1 << bit for bit, name in enumerate(FLAG_NAMES)}
NONFINITE_INPUT, OUT_OF_RANGE, STUCK_INPUT, SATURATED, DIVERGED, ROLLED_BACK, NONFINITE_OUTPUT, \
    HOLDING, RECOVERING = (FLAGS[n] for n in FLAG_NAMES)

U32_MAX = 2**32 - 1
F64_MAX = float(np.finfo(float).max)
MIN_STEP_SCALE = 1.0 / 1024.0  # guard.rs: the smallest step scale divergences leave
LOCK_AFTER = 8  # guard.rs: runaways without a clean snapshot before adaptation stops
# guard.rs: the floor test's window (in cost windows), share, wait, lock and forgiveness
FLOOR_WINDOWS_PER_COST, FLOOR_SHARE, FLOOR_WAIT, FLOOR_LOCK, FLOOR_FORGIVE = 16, 16.0, 4, 2, 16


def _fmin(a: float, b: float) -> float:
    """`f64::min`: a NaN loses to a number."""
    if np.isnan(a):
        return b
    if np.isnan(b):
        return a
    return a if a < b else b


def _sat_add(n: int) -> int:
    """`u32::saturating_add(1)`."""
    return min(n + 1, U32_MAX)


# -- building blocks ---------------------------------------------------------------------

class SosBank:
    """One cascade of second-order sections (DF2T) applied to m channels; no sections is
    the identity."""

    def __init__(self, sos, m):
        self.sos = np.asarray(sos, dtype=float).reshape(-1, 6)
        self.z = np.zeros((m, self.sos.shape[0], 2))

    def reset(self):
        self.z[:] = 0.0

    def direct_gain(self):
        return float(np.prod(self.sos[:, 0]))

    def free_output(self):
        """Output for zero input, without changing the state."""
        y = np.zeros(self.z.shape[0])
        for i, (b0, _, _, _, _, _) in enumerate(self.sos):
            y = b0 * y + self.z[:, i, 0]
        return y

    def step(self, x):
        y = np.array(x, dtype=float)
        for i, (b0, b1, b2, _, a1, a2) in enumerate(self.sos):
            out = b0 * y + self.z[:, i, 0]
            self.z[:, i, 0] = b1 * y - a1 * out + self.z[:, i, 1]
            self.z[:, i, 1] = b2 * y - a2 * out
            y = out
        return y


class Dense:
    """`x[k+1] = A x + B u`, `y = C x + D u`, output from the old state."""

    def __init__(self, a, b, c, d):
        self.A, self.B, self.C, self.D = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (a, b, c, d))
        self.x = np.zeros(self.A.shape[0])

    def reset(self):
        self.x[:] = 0.0

    def step(self, u):
        y = self.C @ self.x + self.D @ u
        self.x = self.A @ self.x + self.B @ u
        return y


# -- the feedforward basis and the update ---------------------------------------------------

class GeneralizedFirBasis:
    """Eqs. (25), (27): `psi = [a0; beta H a0]`, `u_FF = H (W psi)`."""

    def __init__(self, h_sos, beta, n_ref, n_act):
        self.beta = float(beta)
        self.n_regressor = 2 * n_ref
        self.h_in, self.h_out = SosBank(h_sos, n_ref), SosBank(h_sos, n_act)

    def reset(self):
        self.h_in.reset()
        self.h_out.reset()

    def regressor(self, a0):
        return np.concatenate([a0, self.beta * self.h_in.step(a0)])

    def output(self, W, psi):
        return self.h_out.step(W @ psi)


class TappedDelayBasis:
    """`psi[r L + i] = a0_r(k - i)` over `L = fir_taps` taps, `u_FF = W psi`."""

    def __init__(self, fir_taps, n_ref):
        taps = _count("fir_taps", fir_taps)
        self.n_regressor = n_ref * taps
        self.history = np.zeros((n_ref, taps))

    def reset(self):
        self.history[:] = 0.0

    def regressor(self, a0):
        self.history = np.roll(self.history, 1, axis=1)
        self.history[:, 0] = a0
        return self.history.ravel().copy()

    def output(self, W, psi):
        return W @ psi


class LaguerreBasis:
    """`psi[r L + i] = L_{i+1}(q) a0_r`: `L_1 = sqrt(1 - p^2) / (1 - p z^-1)`, `L_i = L_{i-1}
    (z^-1 - p) / (1 - p z^-1)`, as a first-order section and a chain of all-pass sections;
    `u_FF = W psi`."""

    def __init__(self, laguerre_pole, laguerre_order, n_ref):
        order = _count("laguerre_order", laguerre_order)
        p = float(laguerre_pole)
        if not np.isfinite(p):
            raise ValueError("laguerre_pole[0] (row-major) is not finite")
        if not abs(p) < 1.0:
            raise ValueError(f"laguerre_pole: {p} is out of range; it must be inside the unit circle, -1 < p < 1")
        g = np.sqrt(1.0 - p * p)
        self.n_regressor = n_ref * order
        self.first = SosBank([[g, 0.0, 0.0, 1.0, -p, 0.0]], n_ref)
        self.allpass = [SosBank([[-p, 1.0, 0.0, 1.0, -p, 0.0]], n_ref) for _ in range(order - 1)]

    def reset(self):
        for bank in [self.first, *self.allpass]:
            bank.reset()

    def regressor(self, a0):
        out = [self.first.step(a0)]
        for bank in self.allpass:
            out.append(bank.step(out[-1]))
        return np.stack(out, axis=1).ravel()

    def output(self, W, psi):
        return W @ psi


class KautzBasis:
    """Per pole pair `beta = re + j im` of `kautz_poles` (n_pairs, 2), with `b = 2 re / (1 +
    |beta|^2)`, `c = -|beta|^2` and `D = 1 - 2 re z^-1 + |beta|^2 z^-2`: the functions
    `sqrt(1 - c^2) (1 - b z^-1) / D` and `sqrt((1 - c^2)(1 - b^2)) z^-1 / D` of the input, and
    the all-pass `z^-2 D(z^-1) / D(z)` of it as the next pair's input, each as its own
    section. `psi[r 2 n_pairs + 2 j + f]`; `u_FF = W psi`."""

    def __init__(self, kautz_poles, n_ref):
        poles = np.asarray(kautz_poles, dtype=float)
        if poles.ndim != 2 or poles.shape[1] != 2:
            raise ValueError(f"kautz_poles must have shape (n_pairs, 2), got {poles.shape}")
        if poles.shape[0] == 0:
            raise ValueError("kautz_poles must be at least 1, got 0")
        if not np.all(np.isfinite(poles)):
            raise ValueError(f"kautz_poles[{int(np.argmin(np.isfinite(poles).ravel()))}] (row-major) is not finite")
        self.n_regressor = 2 * poles.shape[0] * n_ref
        self.stages = []
        for i, (re, im) in enumerate(poles):
            r2 = re * re + im * im
            if not r2 < 1.0:
                raise ValueError(f"kautz_poles[{2 * i}] (row-major): {np.sqrt(r2)} is out of range; it must be a "
                                 "pole [re, im] whose radius (the value given) is below 1")
            b, c = 2.0 * re / (1.0 + r2), -r2
            g1, g2 = np.sqrt(1.0 - c * c), np.sqrt((1.0 - c * c) * (1.0 - b * b))
            d1, d2 = -2.0 * re, r2
            self.stages.append((SosBank([[g1, -g1 * b, 0.0, 1.0, d1, d2]], n_ref),
                                SosBank([[0.0, g2, 0.0, 1.0, d1, d2]], n_ref),
                                SosBank([[d2, d1, 1.0, 1.0, d1, d2]], n_ref)))

    def reset(self):
        for stage in self.stages:
            for bank in stage:
                bank.reset()

    def regressor(self, a0):
        x, out = np.asarray(a0, dtype=float), []
        for odd, even, allpass in self.stages:
            out += [odd.step(x), even.step(x)]
            x = allpass.step(x)
        return np.stack(out, axis=1).ravel()

    def output(self, W, psi):
        return W @ psi


def _count(name, v):
    if v is None or int(v) != v or v < 1:
        raise ValueError(f"{name} must be at least 1, got {v}")
    return int(v)


BASES = {
    "generalized_fir": (lambda kw, n_ref, n_act: GeneralizedFirBasis(kw["h_sos"], kw["beta"], n_ref, n_act),
                        ("h_sos", "beta")),
    "tapped_delay": (lambda kw, n_ref, n_act: TappedDelayBasis(kw["fir_taps"], n_ref), ("fir_taps",)),
    "laguerre": (lambda kw, n_ref, n_act: LaguerreBasis(kw["laguerre_pole"], kw["laguerre_order"], n_ref),
                 ("laguerre_pole", "laguerre_order")),
    "kautz": (lambda kw, n_ref, n_act: KautzBasis(kw["kautz_poles"], n_ref), ("kautz_poles",)),
}


def make_basis(basis, n_ref, n_act, **entries):
    """The basis named `basis` from its entries (None: not given); the entries of another
    basis are refused, as the core's bindings refuse them."""
    if basis not in BASES:
        raise ValueError(f"unknown basis; this build knows {', '.join(BASES)}")
    build, own = BASES[basis]
    for name, v in entries.items():
        if v is not None and name not in own:
            raise ValueError(f"{name} is not an argument of basis={basis!r}")
    for name in own:
        if entries.get(name) is None:
            raise ValueError(f"entry {name!r} is missing")
    return build(entries, n_ref, n_act)


class _Update:
    """The defaults of the core's `Update` trait (update.rs) that an update may override."""

    def disturbance(self):
        """`Update::disturbance`: no model of the feedforward's part of a1."""
        return None

    def learns_while_held(self):
        """`Update::learns_while_held`: by default not."""
        return False

    def on_rollback(self):
        """`Update::on_rollback`: nothing to forget."""

    def held(self, psi):
        """`Update::held`: a sample with bad a1 after psi(k) was formed; nothing to run."""

    def normalized(self, j, mu, psi):
        """The guard's normalized cost, J mu_bar / (eps + p) (mu is eq. (45)'s step)."""
        return j * mu


class FilteredErrorLms(_Update):
    """Filtered-error LMS, eqs. (31), (34), (45): `phi = N psi`, `e = mixing([bank_0 a1; ..;
    bank_{K-1} a1])` for the K cascades of `deriv_sos`, `W -= mu e phi^T`. With `deriv_taps`
    (one bank, output u): the K outputs `sum_j taps[k, j] D^j u`, `D^j u` the j-th backward
    difference, each one subtraction of this sample's and the last sample's `D^(j-1) u`."""

    def __init__(self, *, n_sos, deriv_sos, mix_a, mix_b, mix_c, mix_d, n_regressor, n_sens, mu_bar, eps,
                 deriv_taps=None):
        self.mu_bar, self.eps = float(mu_bar), float(eps)
        self.n_bank = SosBank(n_sos, n_regressor)
        self.derivs = [SosBank(s, n_sens) for s in deriv_sos]
        self.taps = None if deriv_taps is None else np.atleast_2d(np.asarray(deriv_taps, dtype=float))
        if self.taps is not None and len(self.derivs) != 1:
            raise ValueError(f"deriv_taps take exactly one bank deriv_sos, got {len(self.derivs)}")
        n_out = len(self.derivs) if self.taps is None else self.taps.shape[0]
        self.last = np.zeros((0 if self.taps is None else self.taps.shape[1] - 1, n_sens))
        self.mixing = Dense(mix_a, mix_b, mix_c, mix_d)
        k = n_out * n_sens
        if self.mixing.B.shape[1] != k or self.mixing.D.shape[1] != k:
            raise ValueError(f"mix_b and mix_d must have {n_out} * n_sens = {k} columns "
                             f"(one per channel of each error-filter output), got {self.mixing.B.shape[1]}")
        self.phi = np.zeros(n_regressor)
        self.e = np.zeros(self.mixing.C.shape[0])

    def reset(self):
        self.n_bank.reset()
        for d in self.derivs:
            d.reset()
        self.last = np.zeros_like(self.last)
        self.mixing.reset()
        self.phi = np.zeros_like(self.phi)
        self.e = np.zeros_like(self.e)

    def held(self, psi):
        """`Update::held`: phi = N psi(k) as on a measured sample."""
        self.phi = self.n_bank.step(psi)

    def measure(self, psi, a1, W=None):
        """Steps 3-4: returns `(J, mu)` with `J = e^T e`, `mu = mu_bar / (eps + phi^T phi)`."""
        self.held(psi)
        if self.taps is None:
            v = np.concatenate([d.step(a1) for d in self.derivs])
        else:
            diffs = [self.derivs[0].step(a1)]
            for j in range(self.last.shape[0]):
                diffs.append(diffs[j] - self.last[j])
                self.last[j] = diffs[j]
            v = np.zeros((self.taps.shape[0], a1.size))
            for k, row in enumerate(self.taps):
                for t, d in zip(row, diffs):
                    if t != 0.0:  # the core's order: v_k = t d + v_k, zero taps skipped
                        v[k] = t * d + v[k]
            v = v.ravel()
        self.e = self.mixing.step(v)
        mu = self.mu_bar / (self.eps + self.phi @ self.phi)
        return float(self.e @ self.e), float(mu)

    def update(self, W, mu):
        """Step 6 in place, `W -= mu e phi^T`; returns `||W||^2`."""
        W -= mu * np.outer(self.e, self.phi)
        return float(np.sum(W * W))


class FilteredReferenceLms(_Update):
    """Filtered-reference LMS (crates/hardmount-core/src/selftuning/fxlms.rs): every regressor
    entry filtered by every secondary-path element, `r[s, j, i] = S[s, j] psi_i`, the error
    `e = a1`, `W[j, i] -= mu sum_s e[s] r[s, j, i]`, `mu = mu_bar / (eps + r^T r)`."""

    def __init__(self, *, sec_sos, n_regressor, n_sens, n_act, mu_bar, eps):
        self.mu_bar, self.eps = float(mu_bar), float(eps)
        sec = np.asarray(sec_sos, dtype=float)
        if sec.ndim != 4 or sec.shape[:2] != (n_sens, n_act) or sec.shape[3] != 6:
            raise ValueError(f"sec_sos must have shape (n_sens, n_act, n_sections, 6) = "
                             f"({n_sens}, {n_act}, n_sections, 6), got {sec.shape}")
        self.banks = [[SosBank(sec[s, j], n_regressor) for j in range(n_act)] for s in range(n_sens)]
        self.v_banks = [[SosBank(sec[s, j], 1) for j in range(n_act)] for s in range(n_sens)]
        self.r = np.zeros((n_sens, n_act, n_regressor))
        self.e = np.zeros(n_sens)
        self.d = np.zeros(n_sens)

    def reset(self):
        for row in self.banks + self.v_banks:
            for b in row:
                b.reset()
        self.r = np.zeros_like(self.r)
        self.e = np.zeros_like(self.e)
        self.d = np.zeros_like(self.d)

    def disturbance(self):
        """`d = a1 - S (W psi)`: the estimate of a1 without feedforward."""
        return self.d

    def held(self, psi):
        """`Update::held`: the filtered reference takes psi(k), so that r stays S psi."""
        for s, row in enumerate(self.banks):
            for j, bank in enumerate(row):
                self.r[s, j] = bank.step(psi)

    def measure(self, psi, a1, W=None):
        """`r = S psi`, `e = a1` and, given W (not for the hybrid's inner factor),
        `d = a1 - S (W psi)`."""
        self.held(psi)
        self.e = np.array(a1, dtype=float)
        if W is not None:
            v = W @ psi
            self.d = np.array([a1[s] - sum(float(b.step(v[jj:jj + 1])[0]) for jj, b in enumerate(row))
                               for s, row in enumerate(self.v_banks)])
        mu = self.mu_bar / (self.eps + np.sum(self.r * self.r))
        return float(self.e @ self.e), float(mu)

    def update(self, W, mu):
        n_sens, n_act, n_reg = self.r.shape
        for j in range(n_act):
            for i in range(n_reg):
                W[j, i] -= mu * sum(self.e[s] * self.r[s, j, i] for s in range(n_sens))
        return float(np.sum(W * W))


class DelayCompensatedRls(_Update):
    """Delay-compensated filtered-reference RLS (crates/hardmount-core/src/selftuning/mfxrls.rs):
    FxLMS's `r = S psi`, `d = a1 - S (W psi)` (each element filtering `v = W psi`), and per
    sensor in turn `e' = d_s + r_s^T w`, `k = P r_s`, `alpha = lambda_s + r_s^T k`,
    `w -= mu_bar e' k / alpha`, `P = (P - k k^T / alpha) / lambda_s` (`lambda_s` the
    forgetting for the first sensor, 1 after), then `trace P <= N p0`."""

    def __init__(self, *, sec_sos, n_regressor, n_sens, n_act, mu_bar, eps, rls_forgetting, rls_p0):
        self.fx = FilteredReferenceLms(sec_sos=sec_sos, n_regressor=n_regressor, n_sens=n_sens, n_act=n_act,
                                       mu_bar=mu_bar, eps=eps)
        self.mu_bar, self.eps = float(mu_bar), float(eps)
        self.lam, self.p0 = float(rls_forgetting), float(rls_p0)
        self.n = n_act * n_regressor
        self.reset()

    def reset(self):
        self.fx.reset()
        self.P = self.p0 * np.eye(self.n)
        self.power = 0.0

    def learns_while_held(self):
        return True

    def disturbance(self):
        return self.fx.d

    def measure(self, psi, a1, W):
        j, _ = self.fx.measure(psi, a1, W)
        self.power = float(np.sum(self.fx.r * self.fx.r))
        return j, self.mu_bar

    def normalized(self, j, mu, psi):
        """mfxrls.rs: J over the reference's power psi^T psi, not over r^T r."""
        return j * (self.mu_bar / (self.eps + float(np.dot(psi, psi))))

    def on_rollback(self):
        self.P = self.p0 * np.eye(self.n)

    def held(self, psi):
        self.fx.held(psi)

    def update(self, W, mu):
        w = W.ravel()
        d = self.fx.d
        for s in range(d.size):
            r = self.fx.r[s].ravel()
            lam = self.lam if s == 0 else 1.0
            e = d[s] + r @ w
            k = self.P @ r
            alpha = lam + r @ k
            if not (alpha > 0 and np.isfinite(alpha)):
                continue
            w -= mu * e * k / alpha
            self.P = (self.P - np.outer(k, k) / alpha) / lam
        trace = np.trace(self.P)
        if trace > self.n * self.p0:
            self.P *= self.n * self.p0 / trace
        W[:] = w.reshape(W.shape)
        return float(w @ w)


class HybridLms(_Update):
    """Hybrid Fx-Fe-LMS (crates/hardmount-core/src/selftuning/hybrid.rs): FeLMS's filters give
    `phi = N psi` and the filtered error `e = mixing(bank a1)` (N Hout^-1 Po^-1 a1), the inner
    factor filters phi, `r[s, j, i] = Pi[s, j] phi_i`, and `W[j, i] -= mu sum_s e[s] r[s, j, i]`,
    `mu = mu_bar / (eps + r^T r)`."""

    def __init__(self, *, n_sos, deriv_sos, mix_a, mix_b, mix_c, mix_d, sec_sos, n_regressor, n_sens, n_act,
                 mu_bar, eps):
        if n_act != n_sens:
            raise ValueError(f"update='hybrid' needs as many actuators as sensors, got n_act={n_act}, n_sens={n_sens}")
        self.mu_bar, self.eps = float(mu_bar), float(eps)
        self.outer = FilteredErrorLms(n_sos=n_sos, deriv_sos=deriv_sos, mix_a=mix_a, mix_b=mix_b, mix_c=mix_c,
                                      mix_d=mix_d, n_regressor=n_regressor, n_sens=n_sens, mu_bar=mu_bar, eps=eps)
        self.inner = FilteredReferenceLms(sec_sos=sec_sos, n_regressor=n_regressor, n_sens=n_sens, n_act=n_act,
                                          mu_bar=mu_bar, eps=eps)

    def reset(self):
        self.outer.reset()
        self.inner.reset()

    @property
    def e(self):
        return self.outer.e

    def held(self, psi):
        """`Update::held`: phi = N psi(k) and r = Pi phi as on a measured sample."""
        self.outer.held(psi)
        self.inner.held(self.outer.phi)

    def measure(self, psi, a1, W=None):
        j, _ = self.outer.measure(psi, a1)
        _, mu = self.inner.measure(self.outer.phi, self.outer.e)
        return j, mu

    def update(self, W, mu):
        return self.inner.update(W, mu)


# -- the guard rails -------------------------------------------------------------------------

def guard_config(guard: dict | None, n_act: int) -> dict:
    """The guard dict of hardmount._core.SelfTuningController(guard=...) filled with the
    defaults of hardmount._core.guard_defaults(), checked as the core checks it."""
    from .. import _core

    g = dict(_core.guard_defaults())
    guard = dict(guard or {})
    unknown = set(guard) - set(g)
    if unknown:
        raise ValueError(f"unknown guard parameter {sorted(unknown)[0]!r}; expected one of {', '.join(g)}")
    g.update(guard)
    policy = g["on_bad_data"]
    if policy not in ("hold", "ramp_to_zero"):
        raise ValueError(f"guard parameter on_bad_data must be 'hold' or 'ramp_to_zero', got {policy!r}")
    g["ramp_samples"] = int(g["ramp_samples"])
    u_max = g["u_max"]
    if u_max is None:
        u_max = [np.inf] * n_act
    elif np.ndim(u_max) == 0:
        u_max = [float(u_max)] * n_act
    u_max = np.asarray(u_max, dtype=float)
    if u_max.shape != (n_act,):
        raise ValueError(f"u_max must have {n_act} entries (one per actuator), got {u_max.size}")
    g["u_max"] = u_max
    for key in ("a0_max", "a1_max", "w_norm_max"):
        if not g[key] > 0:
            raise ValueError(f"guard parameter {key} must be > 0 (infinity for no limit), got {g[key]}")
    if not np.all(u_max > 0):
        raise ValueError(f"guard parameter u_max must be > 0 (infinity for no limit), got {u_max}")
    if not g["cost_ratio"] > 1:
        raise ValueError(f"guard parameter cost_ratio must be > 1 (infinity for off), got {g['cost_ratio']}")
    if not (np.isfinite(g["cost_min_drift"]) and g["cost_min_drift"] >= 0):
        raise ValueError(f"guard parameter cost_min_drift must be finite and >= 0, got {g['cost_min_drift']}")
    for key in ("cost_window", "cost_drift", "snapshot_every") + (("ramp_samples",) if policy != "hold" else ()):
        if not int(g[key]) >= 1:
            raise ValueError(f"guard parameter {key} must be >= 1, got {g[key]}")
    for key in ("cost_settle", "recover_after", "stuck_after", "resume_samples"):
        if not int(g[key]) >= 0:
            raise ValueError(f"guard parameter {key} must be >= 0, got {g[key]}")
    return g


class _FloorTest:
    """guard.rs `FloorTest`: the floor test's state."""

    def __init__(self):
        self.a0_power = self.a1 = self.a0 = self.y = self.d = 0.0
        self.level_d = self.level_a0 = 0.0
        self.measured = self.waited = self.worse_run = self.quiet = self.strikes = 0


class Guard:
    """crates/hardmount-core/src/selftuning/guard.rs: `Guard` (the constants) and its
    `GuardState` (everything else) in one object."""

    NONE, LAST_GOOD, TRUSTED = "none", "last_good", "trusted"

    def __init__(self, guard: dict | None, *, n_ref, n_sens, n_act, n_w):
        self.config = c = guard_config(guard, n_act)
        self.a0_max = c["a0_max"] if np.isfinite(c["a0_max"]) else F64_MAX
        self.a1_max = c["a1_max"] if np.isfinite(c["a1_max"]) else F64_MAX
        self.u_max = c["u_max"]
        self.has_limits = bool(np.any(np.isfinite(self.u_max)))
        self.w_norm2_max = c["w_norm_max"] * c["w_norm_max"]
        self.drift2 = c["cost_min_drift"] * c["cost_min_drift"]
        self.alpha = 1.0 / c["cost_window"]
        self.leak = float(np.exp2(1.0 / c["cost_drift"]))
        self.warmup_len = min(4 * int(c["cost_window"]), U32_MAX)
        self.worse_after = max(int(c["cost_window"]) // 4, 1)
        floor_window = min(FLOOR_WINDOWS_PER_COST * int(c["cost_window"]), U32_MAX)
        self.floor_beta = 1.0 / floor_window
        self.floor_forgive = min(floor_window * FLOOR_FORGIVE, U32_MAX)
        self.floor_wait = min(FLOOR_WAIT * self.warmup_len, U32_MAX)
        self.floor_ratio = float(np.sqrt(c["off_ratio"]))
        self.floor_after = self.warmup_len
        self.n_ref, self.n_sens = n_ref, n_sens
        self.u_good = np.zeros(n_act)
        self.u_from = np.zeros(n_act)
        self.w_good, self.w_cand, self.w_trusted = np.zeros(n_w), np.zeros(n_w), np.zeros(n_w)
        self.reset()

    def reset(self):
        """As after construction, except the snapshots (`GuardState::reset`)."""
        self.faults = 0
        self.latched = 0
        self.counts = [0] * len(FLAG_NAMES)
        self.u_good = np.zeros_like(self.u_good)
        self.u_from = np.zeros_like(self.u_from)
        self.resume_left = 0
        self.bad_run = 0
        self.good_run = U32_MAX
        self.since_snapshot = 0
        self.window_clean = True
        self.cost_fast = 0.0
        self.cost_ref = np.inf
        self.high_run = 0
        self.warmup = self.warmup_len
        self.probation = self.NONE
        self.last_j = 0.0
        self.prev = np.zeros(self.n_ref + self.n_sens)
        self.stuck = [0] * (self.n_ref + self.n_sens)
        self.samples = 0
        self.a1_avg = 0.0
        self.off_avg = 0.0
        self.off_warmup = self.warmup_len
        self.worse_run = 0
        self.off_strikes = 0
        self.off_in_range = False
        self.step_scale = 1.0
        self.locked = False
        self.floor = _FloorTest()
        self.a1_out_run = 0

    def trust(self, w):
        """Weights set by the user: the last good, the candidate and the trusted ones."""
        self.w_good = np.array(w, dtype=float)
        self.w_cand = np.array(w, dtype=float)
        self.w_trusted = np.array(w, dtype=float)
        self.probation = self.NONE
        self.locked = False
        self.off_strikes = 0
        self.floor = _FloorTest()

    def check_input(self, x, which):
        """Fault bits of one frame of a0 (`which` 0) or a1 (1)."""
        limit = self.a0_max if which == 0 else self.a1_max
        nonfinite = bool(np.any(~np.isfinite(x)))
        out = bool(np.any(np.abs(x) > limit))
        bits = (NONFINITE_INPUT if nonfinite else 0) | (OUT_OF_RANGE if out and not nonfinite else 0)
        if which == 0:
            p = 0.0
            for v in x:
                p += float(v) * float(v)
            self.floor.a0_power = p
        after = self.config["stuck_after"]
        if after > 0:
            offset = 0 if which == 0 else self.n_ref
            stuck = False
            for i, v in enumerate(x):
                ch = offset + i
                self.stuck[ch] = _sat_add(self.stuck[ch]) if v == self.prev[ch] else 0
                self.prev[ch] = v
                stuck |= self.stuck[ch] >= after
            bits |= STUCK_INPUT if stuck else 0
        return bits

    def hold(self, bits, u):
        """A bad sample: `u` (written in place) is the bad-data policy's; returns the last
        good J."""
        self.bad_run = _sat_add(self.bad_run)
        self.good_run = 0
        self.window_clean = False
        if self.config["on_bad_data"] == "hold":
            scale = 1.0
        else:
            scale = max(1.0 - self.bad_run / self.config["ramp_samples"], 0.0)
        u[:] = scale * self.u_good
        self.u_from = np.array(u, dtype=float)
        self.resume_left = self.config["resume_samples"]
        self.record(bits | HOLDING | RECOVERING)
        return self.last_j

    def resume_scale(self):
        """Weight of the control law in the output during a bumpless resume (1: none)."""
        if self.resume_left == 0:
            return 1.0
        r = float(self.config["resume_samples"])
        return (r - self.resume_left + 1.0) / r

    def blend(self, u):
        """`u = u_from + s (u - u_from)` in place, and one step of the resume counted."""
        if self.resume_left == 0:
            return
        s = self.resume_scale()
        u[:] = self.u_from + s * (u - self.u_from)
        self.resume_left -= 1

    def resumed(self):
        self.resume_left = max(self.resume_left - 1, 0)

    def limit(self, u):
        """Clamp `u` in place to the actuator limits; returns (saturated, any non-finite)."""
        sat, nonfinite = False, False
        for i, m in enumerate(self.u_max):
            nonfinite |= not np.isfinite(u[i])
            c = min(max(u[i], -m), m)
            sat |= c != u[i]
            u[i] = c
        return sat, nonfinite

    def observe(self, jn):
        self.cost_fast += self.alpha * (jn - self.cost_fast)

    def high(self):
        return self.cost_fast > self.config["cost_ratio"] * self.cost_ref

    def may_adapt(self, saturated):
        return (not saturated
                and not self.locked
                and _sat_add(self.good_run) >= self.config["recover_after"]
                and self.probation == self.NONE
                and not self.high())

    def good(self, w, u, j, norm2, adapting, adapted, saturated):
        """Book-keeping of a good sample after the update; `w` may be rolled back in place.
        Returns whether it was."""
        self.bad_run = 0
        self.good_run = _sat_add(self.good_run)
        self.last_j = j
        self.u_good = np.array(u, dtype=float)
        bits = SATURATED if saturated else 0
        diverged = adapted and not norm2 <= self.w_norm2_max
        if self.warmup > 0:
            self.warmup -= 1
            if self.warmup == 0 and self.probation != self.NONE:
                bits |= self.end_probation(w)
        else:
            self.cost_ref = _fmin(self.cost_ref * self.leak, self.cost_fast)
            high = self.high()
            self.high_run = _sat_add(self.high_run) if high else 0
            if high and adapting:
                if self.moved(w):
                    diverged = True
                elif self.high_run >= self.config["cost_settle"]:
                    self.cost_ref = np.inf
                    self.warmup = self.warmup_len
                    self.high_run = 0
        if diverged:
            self.roll_back(w)
            self.strike()
            bits |= DIVERGED | ROLLED_BACK
        if not adapted and adapting and not saturated:
            bits |= RECOVERING
        self.since_snapshot += 1
        if self.since_snapshot >= self.config["snapshot_every"]:
            self.snapshot(w)
        self.record(bits)
        return diverged

    def moved(self, w):
        d2 = float(np.sum((w - self.w_good) ** 2))
        g2 = float(np.sum(self.w_good ** 2))
        return not d2 <= self.drift2 * g2

    def strike(self):
        self.off_strikes = _sat_add(self.off_strikes)
        self.step_scale = max(self.step_scale * 0.5, MIN_STEP_SCALE)

    def off_test(self, w, a1, d, adapting):
        """`Guard::off_test`: a1 against the estimate without feedforward; a runaway rolls
        back in place. Returns the bits."""
        a2, d2 = float(np.sum(np.square(a1))), float(np.sum(np.square(d)))
        self.off_in_range = bool(np.all(np.abs(d) <= self.a1_max))
        self.a1_avg += self.alpha * (a2 - self.a1_avg)
        self.off_avg += self.alpha * (d2 - self.off_avg)
        y2 = 0.0
        for a, e in zip(np.asarray(a1, dtype=float), np.asarray(d, dtype=float)):
            y2 += (a - e) * (a - e)
        bits = self.floor_test(w, a2, d2, y2, adapting)
        if bits:
            self.raise_bits(bits)
            return bits
        if self.off_warmup > 0:
            self.off_warmup -= 1
            return 0
        worse = self.a1_avg > self.config["off_ratio"] * self.off_avg
        if worse:
            self.window_clean = False
        self.worse_run = _sat_add(self.worse_run) if worse and adapting else 0
        if self.worse_run < self.worse_after:
            return 0
        bits = self.runaway(w)
        self.raise_bits(bits)
        return bits

    def measuring(self):
        """`Guard::measuring`: the floor test still measures its level."""
        return self.floor.measured < self.warmup_len and np.isfinite(self.config["off_ratio"])

    def floor_test(self, w, a2, d2, y2, adapting):
        """`Guard::floor_test`: a1 per unit floor power against the level without
        feedforward measured before adapting. Returns the bits (not yet recorded)."""
        f, beta = self.floor, self.floor_beta
        f.a1 += beta * (a2 - f.a1)
        f.a0 += beta * (f.a0_power - f.a0)
        f.y += self.alpha * (y2 - f.y)
        f.d += self.alpha * (d2 - f.d)
        small = FLOOR_SHARE * f.y <= f.d
        n = self.warmup_len
        if f.measured < n:
            f.waited = _sat_add(f.waited)
            if not small and f.waited < self.floor_wait:
                return 0
            f.level_d += d2
            f.level_a0 += f.a0_power
            f.measured += 1
            if f.measured == n:
                f.level_d /= float(n)
                f.level_a0 /= float(n)
        elif small:
            f.level_d += beta * (d2 - f.level_d)
            f.level_a0 += beta * (f.a0_power - f.level_a0)
        f.quiet = _sat_add(f.quiet)
        if f.quiet >= self.floor_forgive:
            f.quiet = 0
            f.strikes = max(f.strikes - 1, 0)
        seen = self.a1_avg > self.config["off_ratio"] * self.off_avg
        worse = (adapting and not seen and f.measured >= n
                 and f.a1 * f.level_a0 > self.floor_ratio * f.level_d * f.a0)
        f.worse_run = _sat_add(f.worse_run) if worse else 0
        if f.worse_run < self.floor_after:
            return 0
        strikes = _sat_add(f.strikes)
        self.floor = _FloorTest()
        self.floor.a0_power, self.floor.strikes = f.a0_power, strikes
        self.w_good = self.w_trusted.copy()
        self.roll_back(w)
        self.strike()
        self.locked |= strikes >= FLOOR_LOCK
        return self.restart_off_test()

    def restart_off_test(self):
        """`Guard::restart_off_test`: the off test starts again after a warm-up."""
        self.worse_run = 0
        self.a1_avg = 0.0
        self.off_avg = 0.0
        self.off_warmup = self.warmup_len
        return DIVERGED | ROLLED_BACK

    def out_of_range_test(self, w, bits, adapting):
        """`Guard::out_of_range_test`: a1 out of range for cost_window / 4 frames in a row
        while adapting is a runaway; the held output is zeroed. Returns the bits raised."""
        if not bits & OUT_OF_RANGE:
            self.a1_out_run = 0
            return 0
        if not adapting:
            return 0
        self.a1_out_run = _sat_add(self.a1_out_run)
        if self.a1_out_run < self.worse_after:
            return 0
        self.a1_out_run = 0
        raised = self.runaway(w)
        self.u_good = np.zeros_like(self.u_good)
        return raised

    def runaway(self, w):
        self.roll_back(w)
        self.strike()
        if self.off_strikes >= 2:
            w[:] = self.w_trusted
            self.w_good = self.w_trusted.copy()
            self.w_cand = self.w_trusted.copy()
        if self.off_strikes >= LOCK_AFTER:
            self.locked = True
        return self.restart_off_test()

    def raise_bits(self, bits):
        new = bits & ~self.faults
        self.faults |= bits
        self.latched |= bits
        for b in range(len(FLAG_NAMES)):
            self.counts[b] += (new >> b) & 1

    def roll_back(self, w):
        w[:] = self.w_good
        self.w_cand = self.w_good.copy()
        self.good_run = 0
        self.window_clean = False
        self.since_snapshot = 0
        self.warmup = self.warmup_len
        self.probation = self.LAST_GOOD
        self.floor.a1 = 0.0
        self.floor.a0 = 0.0

    def end_probation(self, w):
        high = not self.cost_fast <= self.config["cost_ratio"] * self.cost_ref
        if not high:
            self.probation = self.NONE
            return 0
        if self.probation == self.LAST_GOOD:
            w[:] = self.w_trusted
            self.warmup = self.warmup_len
            self.probation = self.TRUSTED
            return ROLLED_BACK
        w[:] = self.w_good
        self.cost_ref = np.inf
        self.warmup = self.warmup_len
        self.probation = self.NONE
        return ROLLED_BACK

    def snapshot(self, w):
        self.since_snapshot = 0
        if self.window_clean and self.warmup == 0 and self.probation == self.NONE:
            self.w_good = self.w_cand.copy()
            self.w_cand = np.array(w, dtype=float)
            self.off_strikes = 0
        self.window_clean = True

    def record(self, bits):
        self.faults = bits
        self.latched |= bits
        self.samples += 1
        for b in range(len(FLAG_NAMES)):
            self.counts[b] += (bits >> b) & 1

    def counts_dict(self):
        return dict(zip(FLAG_NAMES, self.counts))


# -- the controller ----------------------------------------------------------------------------

class ReferenceController:
    """`SelfTuningConfig` and its state: one :meth:`step` is `SelfTuningConfig::step`."""

    def __init__(self, *, n_ref, n_sens, n_act, basis="generalized_fir", h_sos=None, beta=None, fir_taps=None,
                 laguerre_pole=None, laguerre_order=None, kautz_poles=None, n_sos=None, deriv_sos=None,
                 deriv_taps=None, mix_a=None, mix_b=None, mix_c=None, mix_d=None, fb_sos=None, fb_gain=None, mu_bar, eps,
                 w0=None, guard=None, update="felms", sec_sos=None, rls_forgetting=None, rls_p0=None):
        entries = dict(h_sos=h_sos, beta=beta, fir_taps=fir_taps, laguerre_pole=laguerre_pole,
                       laguerre_order=laguerre_order, kautz_poles=kautz_poles)
        self._arguments = dict(n_ref=n_ref, n_sens=n_sens, n_act=n_act, basis=basis, **entries, n_sos=n_sos,
                               deriv_sos=deriv_sos, deriv_taps=deriv_taps, mix_a=mix_a, mix_b=mix_b,
                               mix_c=mix_c, mix_d=mix_d, fb_sos=fb_sos, fb_gain=fb_gain, mu_bar=mu_bar, eps=eps, guard=guard,
                               update=update, sec_sos=sec_sos, rls_forgetting=rls_forgetting, rls_p0=rls_p0)
        if not 0 < mu_bar < 2:
            raise ValueError(f"mu_bar must be in (0, 2), got {mu_bar}")
        if not (0 < eps < np.inf):
            raise ValueError(f"eps must be finite and > 0, got {eps}")
        self.n_ref, self.n_sens, self.n_act = n_ref, n_sens, n_act
        self.basis = make_basis(basis, n_ref, n_act, **entries)
        n_w = n_act * self.basis.n_regressor
        if update == "felms":
            self.lms = FilteredErrorLms(n_sos=n_sos, deriv_sos=deriv_sos, mix_a=mix_a, mix_b=mix_b, mix_c=mix_c,
                                        mix_d=mix_d, n_regressor=self.basis.n_regressor, n_sens=n_sens,
                                        mu_bar=mu_bar, eps=eps, deriv_taps=deriv_taps)
        elif update == "fxlms":
            self.lms = FilteredReferenceLms(sec_sos=sec_sos, n_regressor=self.basis.n_regressor, n_sens=n_sens,
                                            n_act=n_act, mu_bar=mu_bar, eps=eps)
        elif update == "hybrid":
            self.lms = HybridLms(n_sos=n_sos, deriv_sos=deriv_sos, mix_a=mix_a, mix_b=mix_b, mix_c=mix_c,
                                 mix_d=mix_d, sec_sos=sec_sos, n_regressor=self.basis.n_regressor, n_sens=n_sens,
                                 n_act=n_act, mu_bar=mu_bar, eps=eps)
        elif update == "mfxrls":
            self.lms = DelayCompensatedRls(sec_sos=sec_sos, n_regressor=self.basis.n_regressor, n_sens=n_sens,
                                           n_act=n_act, mu_bar=mu_bar, eps=eps, rls_forgetting=rls_forgetting,
                                           rls_p0=rls_p0)
        else:
            raise ValueError(f"unknown update {update!r}; the reference knows 'felms', 'fxlms', 'hybrid', 'mfxrls'")
        if fb_sos is None and fb_gain is None:
            self.fb, self.fb_gain = None, None
        else:
            self.fb = SosBank(np.zeros((0, 6)) if fb_sos is None else fb_sos, n_sens)
            if fb_gain is None:
                if n_act != n_sens:
                    raise ValueError("fb_gain is needed when n_act != n_sens")
                fb_gain = np.eye(n_act)
            self.fb_gain = np.asarray(fb_gain, dtype=float).reshape(n_act, n_sens)
        self.guard = Guard(guard, n_ref=n_ref, n_sens=n_sens, n_act=n_act, n_w=n_w)
        self.w0 = np.zeros(n_w) if w0 is None else np.array(w0, dtype=float).reshape(n_w)
        self.W = np.zeros((n_act, self.basis.n_regressor))
        self.weights = self.w0
        self.adapting = True
        self.psi = np.zeros(self.basis.n_regressor)
        self.u_ff = np.zeros(n_act)

    # -- the Python API of hardmount._core.SelfTuningController -------------------------------
    @property
    def weights(self):
        return self.W.ravel().copy()

    @weights.setter
    def weights(self, w):
        w = np.array(w, dtype=float).reshape(self.W.size)
        if not np.all(np.isfinite(w)):
            raise ValueError("weights must be finite")
        self.W = w.reshape(self.W.shape).copy()
        self.guard.trust(w)

    @property
    def faults(self):
        return self.guard.faults

    @property
    def faults_latched(self):
        return self.guard.latched

    @property
    def fault_counts(self):
        return self.guard.counts_dict()

    @property
    def last_good_weights(self):
        return self.guard.w_good.copy()

    @property
    def samples(self):
        return self.guard.samples

    def clear_faults(self):
        self.guard.latched = 0

    def freeze(self):
        self.adapting = False

    def resume(self):
        self.adapting = True

    def reset(self):
        """Filters, flags and counters zeroed, weights back to w0, adapt flag kept."""
        self.reset_filters()
        self.guard.reset()
        self.weights = self.w0

    def reset_filters(self):
        self.basis.reset()
        self.lms.reset()
        if self.fb is not None:
            self.fb.reset()
        self.psi = np.zeros_like(self.psi)
        self.u_ff = np.zeros_like(self.u_ff)

    def fresh_copy(self):
        """Same configuration, the current weights (trusted) and adapt flag, every state new:
        what hardmount._core.ClosedLoop copies from its controller."""
        c = ReferenceController(**self._arguments, w0=self.weights)
        c.adapting = self.adapting
        return c

    # -- the kernel ---------------------------------------------------------------------------
    def output_held(self):
        """`SelfTuningConfig::output_held`: the output formed with the trusted weights while
        the floor test measures, for an update that learns meanwhile."""
        return self.lms.learns_while_held() and self.adapting and self.guard.measuring()

    def output_weights(self):
        """The weights this sample's output is formed with."""
        return self.guard.w_trusted.reshape(self.W.shape) if self.output_held() else self.W

    def feedforward(self, a0):
        """Steps 1-2: regressor and u_FF with W(k)."""
        self.psi = self.basis.regressor(a0)
        self.u_ff = self.basis.output(self.output_weights(), self.psi)

    def step(self, a0, a1):
        """`SelfTuningConfig::step`: returns (u, J)."""
        a0, a1 = np.asarray(a0, dtype=float), np.asarray(a1, dtype=float)
        u = np.zeros(self.n_act)
        g = self.guard
        bad = g.check_input(a0, 0)
        if bad:
            return u, g.hold(bad, u)
        self.feedforward(a0)
        bad = self.check_measurement(a1)
        if bad:
            return u, g.hold(bad, u)
        j, mu = self.lms.measure(self.psi, a1, self.output_weights())
        u[:] = self.u_ff
        if self.fb is not None:
            u -= self.fb_gain @ self.fb.step(a1)
        g.blend(u)
        return u, self.finish(u, j, mu, False, a1)

    def check_measurement(self, a1):
        """`SelfTuningConfig::check_measurement`: an a1 out of range while the estimate of a1
        without feedforward was within it is the controller's doing: a runaway as well."""
        g = self.guard
        bits = g.check_input(a1, 1)
        if bits:
            self.lms.held(self.psi)
        w = self.W.ravel()
        if bits & OUT_OF_RANGE and self.adapting and g.off_in_range:
            raised = g.runaway(w)
        else:
            raised = g.out_of_range_test(w, bits, self.adapting)
        self.W = w.reshape(self.W.shape)
        if raised:
            bits |= raised
            self.lms.on_rollback()
        return bits

    def finish(self, u, j, mu, saturated, a1):
        """`SelfTuningConfig::finish`: clamp `u` in place, update unless frozen, saturated or
        recovering, then the guard's tests and snapshots. Returns J."""
        g = self.guard
        clamped, nonfinite = g.limit(u)
        if nonfinite:
            self.reset_filters()
            w = self.W.ravel()
            g.roll_back(w)
            self.W = w.reshape(self.W.shape)
            return g.hold(NONFINITE_OUTPUT | ROLLED_BACK, u)
        mu0, mu = mu, mu * g.step_scale
        if not (np.isfinite(j) and np.isfinite(mu) and mu > 0.0):
            # The error filter overflowed (a non-finite J or step): treated as a non-finite
            # output.
            self.reset_filters()
            w = self.W.ravel()
            g.roll_back(w)
            self.W = w.reshape(self.W.shape)
            return g.hold(NONFINITE_OUTPUT | ROLLED_BACK, u)
        sat = saturated or clamped
        g.observe(self.lms.normalized(j, mu0, self.psi))
        d = self.lms.disturbance()
        measuring = d is not None and g.measuring()
        held = self.output_held()
        adapt = self.adapting and g.may_adapt(sat)
        norm2 = self.lms.update(self.W, 0.0 if measuring and not held else mu) if adapt else 0.0
        w = self.W.ravel()
        g.good(w, u, j, norm2, self.adapting, adapt and not measuring, sat)
        if d is not None:
            g.off_test(w, a1, d, self.adapting)
        self.W = w.reshape(self.W.shape)
        if g.faults & ROLLED_BACK:
            self.lms.on_rollback()
        return j

    def run(self, a0, a1, *, decimate=0):
        """`SelfTuningConfig::run`: dict(u, J, w_hist) as hardmount._core.SelfTuningController.run."""
        a0, a1 = np.asarray(a0, dtype=float), np.asarray(a1, dtype=float)
        n = a0.shape[1]
        u_out, J = np.zeros((self.n_act, n)), np.zeros(n)
        w_hist = []
        for k in range(n):
            u_out[:, k], J[k] = self.step(a0[:, k], a1[:, k])
            if decimate and (k + 1) % decimate == 0:
                w_hist.append(self.weights)
        return {"u": u_out, "J": J, "w_hist": np.array(w_hist).reshape(-1, self.W.size)}


# -- the closed loop ----------------------------------------------------------------------------

def _solve(m, b):
    """`linalg::solve_in_place`: Gaussian elimination with partial pivoting; None when a
    pivot is no more than `n * EPSILON` times the largest entry (or not finite)."""
    m, b = np.array(m, dtype=float), np.array(b, dtype=float)
    n = len(b)
    tol = n * np.finfo(float).eps * np.max(np.abs(m))
    for col in range(n):
        piv = col + int(np.argmax(np.abs(m[col:, col])))
        best = abs(m[piv, col])
        if not (best > tol and np.isfinite(best)):
            return None
        m[[col, piv]], b[[col, piv]] = m[[piv, col]], b[[piv, col]]
        for r in range(col + 1, n):
            f = m[r, col] / m[col, col]
            m[r, col:] -= f * m[col, col:]
            b[r] -= f * b[col]
    for col in reversed(range(n)):
        b[col] = (b[col] - m[col, col + 1:] @ b[col + 1:]) / m[col, col]
    return b


class ReferenceClosedLoop:
    """`ClosedLoopConfig` and its state (closed_loop.rs) around a copy of `controller`
    (its configuration, current weights and adapt flag; every state starts at zero)."""

    def __init__(self, *, controller: ReferenceController, plant_a, plant_b, plant_c, plant_d):
        self.c = c = controller.fresh_copy()
        self.plant = Dense(plant_a, plant_b, plant_c, plant_d)
        n_floor = self.n_floor = c.n_ref
        self.D_a0, self.D_u = self.plant.D[:, :n_floor], self.plant.D[:, n_floor:]
        self.d_fb = c.fb.direct_gain() if c.fb is not None else 0.0
        self.G = c.fb_gain if c.fb is not None else np.zeros((c.n_act, c.n_sens))
        if c.fb is not None and self.d_fb != 0.0 and np.any(self.D_u != 0.0):
            self.loop_inv = np.linalg.inv(np.eye(c.n_sens) + self.d_fb * self.D_u @ self.G)
        else:
            self.loop_inv = None
        # Scratch that carries over between samples as in the core.
        self.fixed = np.zeros(c.n_act, dtype=bool)
        self.uc = np.zeros(c.n_act)
        self.t = np.zeros(c.n_act)

    @property
    def controller(self):
        return self.c

    @property
    def weights(self):
        return self.c.weights

    def freeze(self):
        self.c.freeze()

    def resume(self):
        self.c.resume()

    def _f0(self):
        return self.c.fb.free_output() if self.c.fb is not None else np.zeros(self.c.n_sens)

    def solve(self, y0, n1):
        """The loop with nothing fixed: returns (a1, a1m, u)."""
        c = self.c
        if c.fb is not None:
            f0 = self._f0()
            self.t = c.u_ff - self.G @ (f0 + self.d_fb * n1)
            y = y0 + self.D_u @ self.t
            a1 = self.loop_inv @ y if self.loop_inv is not None else y
            a1m = a1 + n1
            u = c.u_ff - self.G @ (f0 + self.d_fb * a1m)
        else:
            a1 = y0 + self.D_u @ c.u_ff
            a1m = a1 + n1
            u = c.u_ff.copy()
        return a1, a1m, u

    def solve_any(self, y0, n1, o1, scale):
        """The one loop solve of the core: the inverse built once when nothing is fixed, no
        sensor overridden and no resume under way, else the general solve."""
        if np.any(np.isfinite(o1)) or scale != 1.0 or np.any(self.fixed):
            return self.solve_general(y0, n1, o1, scale)
        return self.solve(y0, n1)

    def solve_general(self, y0, n1, o1, scale=1.0):
        """The loop with `a1m` overridden where `o1` is finite, the actuators in `self.fixed`
        held at `self.uc` and the law weighted by `scale` against where a bumpless resume
        started: returns (a1, a1m, u); `self.t` is the (weighted) control law."""
        c = self.c
        ns, na = c.n_sens, c.n_act
        given = np.isfinite(o1)
        d = self.d_fb
        f0 = self._f0()
        m0 = f0 + d * np.where(given, o1, n1)
        t = c.u_ff.copy()
        if c.fb is not None:
            t = t - self.G @ m0
        u_from = c.guard.u_from
        if scale != 1.0:
            t = u_from + scale * (t - u_from)
        t = np.where(self.fixed, self.uc, t)
        y = y0 + self.D_u @ t
        M = np.eye(ns)
        if c.fb is not None:
            for i in range(ns):
                for j in range(ns):
                    if not given[j]:
                        M[i, j] += scale * d * sum(self.D_u[i, l] * self.G[l, j] for l in range(na)
                                                   if not self.fixed[l])
        a1 = _solve(M, y)
        if a1 is None:
            a1 = y
        a1m = np.where(given, o1, a1 + n1)
        self.t = c.u_ff.copy()
        if c.fb is not None:
            self.t = self.t - self.G @ (f0 + d * a1m)
        if scale != 1.0:
            self.t = u_from + scale * (self.t - u_from)
        u = np.where(self.fixed, self.uc, self.t)
        return a1, a1m, u

    def open_response(self, y0, u, n1, o1):
        """With `u` given: `a1 = y0 + D_u u` and the measured `a1m`."""
        a1 = y0 + self.D_u @ u
        return a1, np.where(np.isfinite(o1), o1, a1 + n1)

    def good_sample(self, y0, n1, o1, a1, a1m, u):
        """After a good `a1m`: the clamp iteration, the update and the feedback bank.
        Returns (J, a1m, u)."""
        c, g = self.c, self.c.guard
        scale = g.resume_scale()
        saturated, law_in_u = False, True
        passes = 2 * c.n_act + 2 if g.has_limits else 0
        for _ in range(passes):
            law = u if law_in_u else self.t
            changed = False
            for i, m in enumerate(g.u_max):
                fix = abs(law[i]) > m
                val = min(max(law[i], -m), m) if fix else 0.0
                changed |= fix != self.fixed[i] or (fix and val != self.uc[i])
                self.fixed[i], self.uc[i] = fix, val
            if not changed:
                break
            saturated = bool(np.any(self.fixed))
            a1, a1m, u = self.solve_general(y0, n1, o1, scale)
            law_in_u = False
        g.resumed()
        if not np.all(np.isfinite(u)):
            c.reset_filters()
            w = c.W.ravel()
            g.roll_back(w)
            c.W = w.reshape(c.W.shape)
            j = g.hold(NONFINITE_OUTPUT | ROLLED_BACK, u)
            _, a1m = self.open_response(y0, u, n1, o1)
            return j, a1m, u
        j, mu = c.lms.measure(c.psi, a1m, c.output_weights())
        j = c.finish(u, j, mu, saturated, a1m)
        if c.faults & NONFINITE_OUTPUT:
            _, a1m = self.open_response(y0, u, n1, o1)
            return j, a1m, u
        if c.fb is not None:
            c.fb.step(a1m)
        return j, a1m, u

    def sample(self, a0, n0, n1, o0, o1):
        """`ClosedLoopConfig::sample`: one guarded closed-loop sample. Returns (J, a1m, u)."""
        c, g = self.c, self.c.guard
        a0m = np.where(np.isfinite(o0), o0, a0 + n0)
        y0 = self.plant.C @ self.plant.x + self.D_a0 @ a0
        u = np.zeros(c.n_act)
        bad = g.check_input(a0m, 0)
        if bad:
            j = g.hold(bad, u)
            _, a1m = self.open_response(y0, u, n1, o1)
        else:
            c.feedforward(a0m)
            self.fixed[:] = False
            a1, a1m, u = self.solve_any(y0, n1, o1, g.resume_scale())
            bad = c.check_measurement(a1m)
            if bad:
                j = g.hold(bad, u)
                _, a1m = self.open_response(y0, u, n1, o1)
            else:
                j, a1m, u = self.good_sample(y0, n1, o1, a1, a1m, u)
        self.plant.x = self.plant.A @ self.plant.x + self.plant.B @ np.concatenate([a0, u])
        return j, a1m, u

    def run(self, a0, *, n0=None, n1=None, a0_override=None, a1_override=None, decimate=64, record=False):
        """`ClosedLoopConfig::run_with`; the same dict as hardmount._core.ClosedLoop.run."""
        c = self.c
        a0 = np.asarray(a0, dtype=float)
        N = a0.shape[1]

        def frames(x, rows, fill):
            return np.full((rows, N), fill) if x is None else np.asarray(x, dtype=float).reshape(rows, N)

        n0, n1 = frames(n0, c.n_ref, 0.0), frames(n1, c.n_sens, 0.0)
        o0, o1 = frames(a0_override, c.n_ref, np.inf), frames(a1_override, c.n_sens, np.inf)
        counts_before = list(c.guard.counts)
        J = np.empty(N)
        u_rec, a1m_rec, masks = np.zeros((c.n_act, N)), np.zeros((c.n_sens, N)), np.zeros(N, dtype=np.uint32)
        peak = np.zeros(c.n_act)
        nonfinite_u = 0
        w_hist = []
        for k in range(N):
            J[k], a1m, u = self.sample(a0[:, k], n0[:, k], n1[:, k], o0[:, k], o1[:, k])
            nonfinite_u += int(not np.all(np.isfinite(u)))
            peak = np.fmax(peak, np.abs(u))
            u_rec[:, k], a1m_rec[:, k], masks[k] = u, a1m, c.faults
            if decimate and (k + 1) % decimate == 0:
                w_hist.append(c.weights)
        out = {
            "J": J, "w_hist": np.array(w_hist).reshape(-1, c.W.size), "w_final": c.weights,
            "u_max_abs": peak, "nonfinite_u": nonfinite_u,
            "fault_counts": {name: n - b for (name, n), b in zip(c.fault_counts.items(), counts_before)},
            "faults": c.faults, "faults_latched": c.faults_latched,
        }
        if record:
            out.update(u=u_rec, a1m=a1m_rec, fault_mask=masks)
        return out
