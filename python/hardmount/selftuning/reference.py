"""A plain NumPy, sample-by-sample implementation of docs/kernel.md.

The correctness oracle for the Rust core (the tests compare w(k) to 1e-9 relative) and
the baseline `hardmount bench` times beside it. Deliberately simple: dense matrices,
Python loops, no tricks. It takes the same keyword arguments as
hardmount._core.SelfTuningController and ClosedLoop.
"""
from __future__ import annotations

import numpy as np


class SosBank:
    """One cascade of second-order sections (DF2T) applied to m channels."""

    def __init__(self, sos, m):
        self.sos = np.atleast_2d(np.asarray(sos, dtype=float))
        self.z = np.zeros((m, self.sos.shape[0], 2))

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
    def __init__(self, a, b, c, d):
        self.A, self.B, self.C, self.D = (np.asarray(m, dtype=float) for m in (a, b, c, d))
        self.x = np.zeros(self.A.shape[0])

    def step(self, u):
        y = self.C @ self.x + self.D @ u
        self.x = self.A @ self.x + self.B @ u
        return y


class ReferenceController:
    def __init__(self, *, n_ref, n_sens, n_act, h_sos, beta, n_sos, deriv_sos, mix_a, mix_b, mix_c, mix_d,
                 fb_sos=None, fb_gain=None, mu_bar, eps, w0=None):
        self.n_ref, self.n_sens, self.n_act = n_ref, n_sens, n_act
        self.h_in, self.h_out = SosBank(h_sos, n_ref), SosBank(h_sos, n_act)
        self.beta, self.mu_bar, self.eps = beta, mu_bar, eps
        self.n_bank = SosBank(n_sos, 2 * n_ref)
        self.derivs = [SosBank(s, n_sens) for s in deriv_sos]
        self.mixing = Dense(mix_a, mix_b, mix_c, mix_d)
        self.fb = SosBank(fb_sos, n_sens) if fb_sos is not None else None
        self.fb_gain = None if fb_gain is None else np.asarray(fb_gain, dtype=float)
        self.W = np.zeros((n_act, 2 * n_ref)) if w0 is None else np.array(w0, dtype=float).reshape(n_act, 2 * n_ref)
        self.adapting = True

    @property
    def weights(self):
        return self.W.ravel().copy()

    def feedforward(self, a0):
        """Steps 1-2: regressor and u_FF with W(k)."""
        self.psi = np.concatenate([a0, self.beta * self.h_in.step(a0)])
        return self.h_out.step(self.W @ self.psi)

    def adapt(self, a1):
        """Steps 3-5: filtered regressor, filtered error, update. Returns J."""
        phi = self.n_bank.step(self.psi)
        v = np.concatenate([d.step(a1) for d in self.derivs])
        e = self.mixing.step(v)
        if self.adapting:
            mu = self.mu_bar / (self.eps + phi @ phi)
            self.W -= mu * np.outer(e, phi)
        return float(e @ e)

    def feedback(self, a1):
        return np.zeros(self.n_act) if self.fb is None else self.fb_gain @ self.fb.step(a1)

    def step(self, a0, a1):
        u_ff = self.feedforward(np.asarray(a0, dtype=float))
        J = self.adapt(np.asarray(a1, dtype=float))
        return u_ff - self.feedback(np.asarray(a1, dtype=float)), J


class ReferenceClosedLoop:
    def __init__(self, *, controller: ReferenceController, plant_a, plant_b, plant_c, plant_d, n_floor):
        self.c = controller
        self.plant = Dense(plant_a, plant_b, plant_c, plant_d)
        self.n_floor = n_floor
        self.D_a0, self.D_u = self.plant.D[:, :n_floor], self.plant.D[:, n_floor:]
        c = controller
        self.d_fb = c.fb.direct_gain() if c.fb is not None else 0.0
        G = c.fb_gain if c.fb is not None else np.zeros((c.n_act, c.n_sens))
        self.G = G
        self.loop_inv = np.linalg.inv(np.eye(c.n_sens) + self.d_fb * self.D_u @ G)

    def run(self, a0, *, n0=None, n1=None, decimate=64):
        c, N = self.c, a0.shape[1]
        J = np.empty(N)
        w_hist = []
        for k in range(N):
            a0k = a0[:, k]
            a0m = a0k + (n0[:, k] if n0 is not None else 0.0)
            n1k = n1[:, k] if n1 is not None else np.zeros(c.n_sens)
            u_ff = c.feedforward(a0m)
            y0 = self.plant.C @ self.plant.x + self.D_a0 @ a0k
            f0 = c.fb.free_output() if c.fb is not None else np.zeros(c.n_sens)
            a1 = self.loop_inv @ (y0 + self.D_u @ (u_ff - self.G @ f0 - self.d_fb * self.G @ n1k))
            a1m = a1 + n1k
            J[k] = c.adapt(a1m)
            u = u_ff - c.feedback(a1m)
            self.plant.x = self.plant.A @ self.plant.x + self.plant.B @ np.concatenate([a0k, u])
            if (k + 1) % decimate == 0:
                w_hist.append(c.weights)
        return {"J": J, "w_hist": np.array(w_hist).reshape(-1, c.W.size), "w_final": c.weights}
