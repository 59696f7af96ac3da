"""The protocol of Sec. 6 on the virtual rig: tune until converged, freeze (mu_bar = 0), then
measure the transmissibility as MIMO frequency response functions (H1, Welch averaging).

With the weights frozen the loop is linear and time-invariant, so the measurement runs
the assembled closed loop [a0; n0; n1] -> [a0m; a1m] as one discrete state space in
the Rust core (``lsim_discrete``), chunk by chunk.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..discrete import sos_to_ss
from ..filtering import lsim_discrete
from ..frf import FrfEstimate, estimate_frf
from ..lti import StateSpace, siso_bank
from ..selftuning.design import SelfTuningDesign, design_self_tuning
from ..selftuning.simulate import SimulationResult, simulate
from .rig import VirtualRig

__all__ = ["frozen_controller", "close_loop", "measure_transmissibility", "run_experiment", "ExperimentResult"]


def frozen_controller(design: SelfTuningDesign, W=None, feedforward: bool = True,
                      feedback: bool = True) -> StateSpace:
    """The controller with weights frozen at W: [a0m; a1m] -> u = u_FF - u_FB (Fig. 2)."""
    nr, ns, na, dt = design.n_ref, design.n_sens, design.n_act, design.dt
    K = StateSpace(np.zeros((0, 0)), np.zeros((0, nr + ns)), np.zeros((na, 0)), np.zeros((na, nr + ns)),
                   dt, design.method)
    if feedforward:
        H = sos_to_ss(design.h_sos, dt, design.method)
        bank = siso_bank(H, nr)
        psi = StateSpace(bank.A, bank.B, np.vstack([np.zeros((nr, bank.n_states)), design.beta * bank.C]),
                         np.vstack([np.eye(nr), design.beta * bank.D]), dt, design.method)
        u_ff = siso_bank(H, na) * (design.weights_matrix(W) * psi)
        K = K + u_ff * np.hstack([np.eye(nr), np.zeros((nr, ns))])
    if feedback and design.fb_sos is not None:
        fb = design.fb_gain * siso_bank(sos_to_ss(design.fb_sos, dt, design.method), ns)
        K = K - fb * np.hstack([np.zeros((ns, nr)), np.eye(ns)])
    return K


def close_loop(plant: StateSpace, controller: StateSpace, n_floor: int) -> StateSpace:
    """Plant [a0; u] -> y, controller [a0m; a1m] -> u with a0m = a0 + n0, a1m = y + n1:
    the loop [a0; n0; n1] -> [a0m; a1m], direct feedthrough around the loop solved exactly."""
    nf, ns = n_floor, plant.n_outputs
    na = controller.n_outputs
    Ap, Bp0, Bpu, Cp, Dp0, Dpu = (plant.A, plant.B[:, :nf], plant.B[:, nf:], plant.C, plant.D[:, :nf],
                                  plant.D[:, nf:])
    Ak, Bk0, Bk1, Ck, Dk0, Dk1 = (controller.A, controller.B[:, :nf], controller.B[:, nf:], controller.C,
                                  controller.D[:, :nf], controller.D[:, nf:])
    E = np.linalg.inv(np.eye(na) - Dk1 @ Dpu)
    Ux = E @ np.hstack([Dk1 @ Cp, Ck])
    Uw = E @ np.hstack([Dk0 + Dk1 @ Dp0, Dk0, Dk1])
    Cy = np.hstack([Cp, np.zeros((ns, Ak.shape[0]))]) + Dpu @ Ux
    Dy = np.hstack([Dp0, np.zeros((ns, nf)), np.zeros((ns, ns))]) + Dpu @ Uw
    pick_n1 = np.hstack([np.zeros((ns, 2 * nf)), np.eye(ns)])
    A = np.vstack([
        np.hstack([Ap, np.zeros((Ap.shape[0], Ak.shape[0]))]) + Bpu @ Ux,
        np.hstack([np.zeros((Ak.shape[0], Ap.shape[0])), Ak]) + Bk1 @ Cy,
    ])
    B = np.vstack([
        np.hstack([Bp0, np.zeros((Ap.shape[0], nf + ns))]) + Bpu @ Uw,
        Bk0 @ np.hstack([np.eye(nf), np.eye(nf), np.zeros((nf, ns))]) + Bk1 @ (Dy + pick_n1),
    ])
    C = np.vstack([np.zeros((nf, A.shape[0])), Cy])
    D = np.vstack([np.hstack([np.eye(nf), np.eye(nf), np.zeros((nf, ns))]), Dy + pick_n1])
    return StateSpace(A, B, C, D, plant.dt, plant.method, name="closed loop")


def measure_transmissibility(rig: VirtualRig, controller: StateSpace, duration_s: float, *,
                             axes=None, outputs=None, nperseg: int = 2**14, seed: int = 11,
                             chunk_s: float = 10.0) -> FrfEstimate:
    """Shake the floor with PRBS on the floor ``axes`` (default: the rig's ``excited``) and
    estimate T from measured a0 on those axes to measured a1 on the platform ``outputs``
    (default: the rig's ``measured``): an (n_outputs, n_axes) H1 estimate named by the axes."""
    axes = rig.excited if axes is None else rig._names("axes", axes)
    outputs = rig.measured if outputs is None else rig._names("outputs", outputs)
    idx = rig.nominal.axis_index("floor", axes)
    out_idx = rig.nominal.axis_index("platform", outputs)
    cl = close_loop(rig.plant(), controller, rig.true.n_floor)
    nf = rig.true.n_floor
    rows = idx + [nf + i for i in out_idx]
    cl = StateSpace(cl.A, cl.B, cl.C[rows], cl.D[rows], cl.dt, cl.method)
    excitation = rig.prbs_excitation(axes, seed=seed)
    n_total = int(round(duration_s * rig.fs))
    chunk = int(round(chunk_s * rig.fs))
    x, outs, done = None, [], 0
    while done < n_total:
        m = min(chunk, n_total - done)
        a0, n0, n1 = excitation(m)
        y, x = lsim_discrete(cl, np.vstack([a0, n0, n1]), x0=x)
        outs.append(np.asarray(y))
        done += m
    y = np.hstack(outs)
    k = len(idx)
    return estimate_frf(y[:k], y[k:], rig.fs, nperseg=nperseg, noverlap=nperseg // 2,
                        input_names=list(axes), output_names=list(outputs))


@dataclass
class ExperimentResult:
    """The estimates by configuration; ``axes`` are the excited floor axes (the inputs of every
    estimate), ``outputs`` the measured platform axes (default: the same names)."""

    frf: dict
    tuning: dict
    designs: dict
    axes: tuple
    meta: dict = field(default_factory=dict)
    outputs: tuple = ()

    def __post_init__(self):
        self.outputs = tuple(self.outputs) or tuple(self.axes)

    def __repr__(self) -> str:
        outs = "" if self.outputs == tuple(self.axes) else f" -> {'/'.join(self.outputs)}"
        return (f"ExperimentResult(axes={'/'.join(self.axes)}{outs}, configurations {', '.join(self.frf)}; "
                f"orders {', '.join(str(n) for n in self.designs)})")


def run_experiment(rig: VirtualRig, *, orders=(1, 3, 5), tune_s: float = 200.0, measure_s: float = 60.0,
                   nperseg: int = 2**14, progress=None, seed: int = 5) -> ExperimentResult:
    """Sec. 6: passive, feedback only, feedback + self-tuned feedforward (n in ``orders``) and
    feedback + model-based feedforward from the nominal parameters (n = max(orders)).
    The floor axes shaken and the platform axes measured are the rig's (``excited``,
    ``measured``), for any model."""
    step = progress.step if progress is not None else (lambda _: None)
    designs = {n: design_self_tuning(rig.nominal, n=n, fs=rig.fs, method=rig.method) for n in orders}
    plant = rig.plant()
    frf, tuning = {}, {}
    d_top = designs[max(orders)]
    step(f"Sec. 6: measuring passive and feedback only ({measure_s:g} s each)")
    frf["passive"] = measure_transmissibility(rig, frozen_controller(d_top, feedforward=False, feedback=False),
                                              measure_s, nperseg=nperseg)
    frf["feedback"] = measure_transmissibility(rig, frozen_controller(d_top, feedforward=False), measure_s,
                                               nperseg=nperseg)
    for n in orders:
        step(f"Sec. 6: tuning n = {n} on the rig ({tune_s:g} s), then measuring")
        run: SimulationResult = simulate(designs[n], tune_s, plant=plant, chunk_s=10.0,
                                         excitation=rig.prbs_excitation(seed=seed + n))
        tuning[f"ff_n{n}"] = run
        frf[f"ff_n{n}"] = measure_transmissibility(rig, frozen_controller(designs[n], run.w_mean_tail),
                                                   measure_s, nperseg=nperseg)
    frf["model_based_nominal"] = measure_transmissibility(
        rig, frozen_controller(d_top, d_top.w_star()), measure_s, nperseg=nperseg)
    return ExperimentResult(frf, tuning, designs, tuple(rig.excited),
                            {"tune_s": tune_s, "measure_s": measure_s, "nperseg": nperseg,
                             "sigma_n0": rig.sigma_n0, "sigma_n1": rig.sigma_n1, "method": rig.method},
                            outputs=tuple(rig.measured))
