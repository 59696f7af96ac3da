"""Plant paths of eqs. (6)-(8): A1 = P1 A0 + P2 U.

    G  = [I 0] (M s^2 + D s + K)^-1 [I; 0]     (force on x1 -> x1)
    P1 = G (D0 s + K0)                          (floor motion -> platform motion)
    P2 = s^2 G B                                (actuator force -> platform acceleration)

Each path has a state-space realization (states [q; q'] of the mechanics) and a
direct frequency evaluation from the matrices, used to check each other.
"""
from __future__ import annotations

import numpy as np

from .lti import StateSpace
from .model import MechanicalModel

__all__ = [
    "compliance_ss",
    "primary_path_ss",
    "secondary_path_ss",
    "paths_ss",
    "compliance_direct",
    "primary_path_direct",
    "secondary_path_direct",
    "dynamic_stiffness_inverse",
]


def _mechanics(model: MechanicalModel):
    n, p = model.n_dof, model.n_platform
    Minv = np.linalg.inv(model.M)
    E = np.zeros((n, p))
    E[:p] = np.eye(p)  # inputs act on the platform coordinates only
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ model.K, -Minv @ model.D]])
    return A, Minv, E


def compliance_ss(model: MechanicalModel) -> StateSpace:
    """G(s), eq. (8): generalized force on x1 -> x1 displacement."""
    A, Minv, E = _mechanics(model)
    n, p = model.n_dof, model.n_platform
    B = np.vstack([np.zeros((n, p)), Minv @ E])
    C = np.hstack([E.T, np.zeros((p, n))])
    return StateSpace(A, B, C, np.zeros((p, p)), name="G")


def primary_path_ss(model: MechanicalModel) -> StateSpace:
    """P1(s) = G (D0 s + K0), eq. (7): floor acceleration a0 -> platform acceleration a1.

    The D0 s term is absorbed by the state change z = q' - M^-1 E D0 x0, which keeps
    the realization strictly proper (same state count as G).
    """
    A, Minv, E = _mechanics(model)
    n = model.n_dof
    F0 = Minv @ E @ model.D0  # jump of q' per unit step of x0
    B = np.vstack([F0, Minv @ E @ model.K0 - Minv @ model.D @ F0])
    C = np.hstack([E.T, np.zeros((model.n_platform, n))])
    return StateSpace(A, B, C, np.zeros((model.n_platform, model.n_floor)), name="P1")


def secondary_path_ss(model: MechanicalModel) -> StateSpace:
    """P2(s) = s^2 G B, eq. (7): actuator forces u -> platform acceleration a1 (biproper)."""
    A, Minv, E = _mechanics(model)
    n = model.n_dof
    B = np.vstack([np.zeros((n, model.n_actuators)), Minv @ E @ model.B])
    C = E.T @ np.hstack([-Minv @ model.K, -Minv @ model.D])
    D = E.T @ Minv @ E @ model.B
    return StateSpace(A, B, C, D, name="P2")


def paths_ss(model: MechanicalModel) -> StateSpace:
    """[P1 P2]: [a0; u] -> a1 with the 2 n_dof states of the mechanics shared by both paths.

    P2's output is C2 = C1 A^2 with C1 = [E^T 0] the position output of P1's realization
    (same A), so P1 = C1 (sI - A)^-1 B1 = C2 (sI - A)^-1 A^-2 B1: one state vector serves
    both inputs, half the states of stacking the two realizations.
    """
    P1, P2 = primary_path_ss(model), secondary_path_ss(model)
    B1 = np.linalg.solve(P2.A, np.linalg.solve(P2.A, P1.B))
    return StateSpace(P2.A, np.hstack([B1, P2.B]), P2.C, np.hstack([P1.D, P2.D]), name="[P1 P2]")


def _s_points(freq_hz) -> np.ndarray:
    return 2j * np.pi * np.atleast_1d(np.asarray(freq_hz, dtype=float))


def compliance_direct(model: MechanicalModel, freq_hz) -> np.ndarray:
    """G(j w) from [I 0] (M s^2 + D s + K)^-1 [I; 0]; shape (p, p, n_freq)."""
    s = _s_points(freq_hz)[:, None, None]
    Z = model.M * s**2 + model.D * s + model.K
    p = model.n_platform
    E = np.zeros((model.n_dof, p))
    E[:p] = np.eye(p)
    G = np.linalg.solve(Z, np.broadcast_to(E, Z.shape[:1] + E.shape))[:, :p, :]
    return np.moveaxis(G, 0, -1)


def primary_path_direct(model: MechanicalModel, freq_hz) -> np.ndarray:
    s = _s_points(freq_hz)
    G = compliance_direct(model, freq_hz)
    return np.einsum("ijf,jkf->ikf", G, model.D0[:, :, None] * s + model.K0[:, :, None])


def secondary_path_direct(model: MechanicalModel, freq_hz) -> np.ndarray:
    s = _s_points(freq_hz)
    G = compliance_direct(model, freq_hz)
    return np.einsum("ijf,jk->ikf", G, model.B) * s**2


def dynamic_stiffness_inverse(model: MechanicalModel, freq_hz) -> np.ndarray:
    """G^-1(j w) = Z11 - Z12 Z22^-1 Z21 (the Schur complement of the partitioned dynamic stiffness); shape (p, p, n_freq)."""
    s = _s_points(freq_hz)[:, None, None]
    Z = model.M * s**2 + model.D * s + model.K
    p = model.n_platform
    Z11, Z12, Z21, Z22 = Z[:, :p, :p], Z[:, :p, p:], Z[:, p:, :p], Z[:, p:, p:]
    Ginv = Z11 - Z12 @ np.linalg.solve(Z22, Z21) if model.n_internal else Z11
    return np.moveaxis(Ginv, 0, -1)
