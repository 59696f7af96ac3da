"""A virtual test rig that behaves like the paper's (Sec. 6).

The true plant differs from the nominal model the controller is designed from; both
sensor sets see the conditioning filters of Sec. 4.2.2 and additive white noise; the
floor is shaken by PRBS (or any signal) in chosen directions.

The rig works for any model: its axes are the model's named coordinates
(``MechanicalModel.floor_axes`` and ``platform_axes``). Unless told otherwise it shakes the
paper's z, Rx, Ry (Sec. 6) where the model's floor has all three, else every floor axis, and
measures, where floor and platform have the same coordinates, the platform axes named like
the shaken ones (the paper's Fig. 11: transmissibility from an axis to the same axis), else
every platform axis.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..controllers import sensor_conditioning_filter
from ..discrete import zpk_to_sos
from ..filtering import sosfilt
from ..lti import StateSpace, Zpk
from ..model import MechanicalModel
from ..selftuning.design import discrete_plant
from ..signals import prbs_channels

__all__ = ["VirtualRig", "perturbed_model", "default_excited_axes", "default_measured_axes", "AXES",
           "PAPER_EXCITED_AXES"]

AXES = ("x", "y", "z", "Rx", "Ry", "Rz")  # the paper's platform and floor coordinates (Appendix E)
PAPER_EXCITED_AXES = ("z", "Rx", "Ry")  # the floor axes the paper's rig shakes (Sec. 6)


def default_excited_axes(model: MechanicalModel) -> tuple[str, ...]:
    """The paper's z, Rx, Ry where the model's floor has all three, else every floor axis."""
    if set(PAPER_EXCITED_AXES) <= set(model.floor_axes):
        return PAPER_EXCITED_AXES
    return tuple(model.floor_axes)


def default_measured_axes(model: MechanicalModel, excited) -> tuple[str, ...]:
    """Where floor and platform have the same coordinates (the same names in the same order),
    the platform axes named like the ``excited`` floor axes; else every platform axis."""
    if tuple(model.floor_axes) == tuple(model.platform_axes):
        return tuple(excited)
    return tuple(model.platform_axes)


def perturbed_model(model: MechanicalModel, rel: float = 0.05, seed: int = 0) -> MechanicalModel:
    """The 'true' plant: hard-mount stiffness and damping and the moving mass off nominal.

    With a seeded generator, each diagonal entry i of K0 and D0 is scaled by (1 + d_i),
    d_i ~ U(-rel, rel) independently for K0 and D0 (as S K0 S with S = diag(sqrt(1 + d)),
    which keeps symmetry and definiteness), the same increments are added to the platform
    block of K and D (the mounts are part of both), and M is scaled by (1 + d_M),
    d_M ~ U(-rel/2, rel/2). The leaf springs, B and R1 are unchanged. Where the floor has
    another number of coordinates than the platform (K0 not square), the same draws scale
    row i of K0 and D0 by sqrt(1 + d_i) and K and D as T K T with T = diag(S, I) (platform
    rows and columns scaled, a congruence: definiteness is kept).
    """
    if not (0 <= rel < 1):
        raise ValueError(f"rel must lie in [0, 1), got {rel}")
    rng = np.random.default_rng(seed)
    p = model.n_platform
    Sk = np.diag(np.sqrt(1 + rng.uniform(-rel, rel, p)))
    Sd = np.diag(np.sqrt(1 + rng.uniform(-rel, rel, p)))
    mass = 1 + rng.uniform(-rel / 2, rel / 2)
    K, D = model.K.copy(), model.D.copy()
    if model.n_floor == p:
        K0, D0 = Sk @ model.K0 @ Sk, Sd @ model.D0 @ Sd
        K[:p, :p] += K0 - model.K0
        D[:p, :p] += D0 - model.D0
    else:
        K0, D0 = Sk @ model.K0, Sd @ model.D0
        Tk, Td = np.eye(model.n_dof), np.eye(model.n_dof)
        Tk[:p, :p], Td[:p, :p] = Sk, Sd
        K, D = Tk @ K @ Tk, Td @ D @ Td
    return MechanicalModel(model.M * mass, D, K, D0, K0, model.B, model.R1,
                           name=f"{model.name} perturbed (rel={rel:g}, seed={seed})",
                           platform_axes=model.platform_axes, floor_axes=model.floor_axes)


@dataclass(frozen=True, eq=False)
class VirtualRig:
    """True plant, sensor filters and noise; ``nominal`` is what the controller knows.

    Sensor noise is white with standard deviation ``sigma_n0`` (floor) and ``sigma_n1``
    (platform), or, with ``noise_shape``, that white noise passed through the filter (e.g. a
    1/f-like or band-limited accelerometer noise spectrum).

    ``excited`` names the floor axes the rig shakes and ``measured`` the platform axes its
    transmissibility measurements report (None: ``default_excited_axes`` and
    ``default_measured_axes`` of the true model). Nominal and true model must have the same
    sizes and axes; a name the model does not have is refused with the axes it has.
    """

    nominal: MechanicalModel
    true: MechanicalModel
    fs: float = 6400.0
    method: str = "bilinear"
    sensor_filter: Zpk | None = field(default_factory=sensor_conditioning_filter)
    sigma_n0: float = 1e-3
    sigma_n1: float = 1e-3
    noise_shape: Zpk | None = None  # colours both sensor noises: white of std sigma through this filter
    excited: tuple | None = None
    measured: tuple | None = None

    def __post_init__(self):
        n, t = self.nominal, self.true
        sizes = lambda m: (m.n_floor, m.n_platform, m.n_actuators)  # noqa: E731
        if sizes(n) != sizes(t):
            raise ValueError(f"the true plant has {t.n_floor} floor axes, {t.n_platform} sensors and "
                             f"{t.n_actuators} actuators, the nominal model {n.n_floor}, {n.n_platform}, "
                             f"{n.n_actuators}: they must describe the same rig")
        if (n.floor_axes, n.platform_axes) != (t.floor_axes, t.platform_axes):
            raise ValueError(f"the true plant's axes (floor {', '.join(t.floor_axes)}; platform "
                             f"{', '.join(t.platform_axes)}) differ from the nominal model's (floor "
                             f"{', '.join(n.floor_axes)}; platform {', '.join(n.platform_axes)})")
        excited = default_excited_axes(t) if self.excited is None else self._names("excited", self.excited)
        n.axis_index("floor", excited)  # errors name the nominal model, as the user gave it
        measured = (default_measured_axes(t, excited) if self.measured is None
                    else self._names("measured", self.measured))
        n.axis_index("platform", measured)
        object.__setattr__(self, "excited", excited)
        object.__setattr__(self, "measured", measured)

    @staticmethod
    def _names(what: str, names) -> tuple[str, ...]:
        if isinstance(names, str) or not all(isinstance(a, str) for a in names) or not len(names):
            raise ValueError(f"{what} must be a non-empty list of axis names, e.g. ('z', 'Rx'), got {names!r}")
        return tuple(names)

    @classmethod
    def paper(cls, nominal: MechanicalModel, rel: float = 0.05, seed: int = 0, **kw) -> "VirtualRig":
        return cls(nominal, perturbed_model(nominal, rel, seed), **kw)

    @property
    def dt(self) -> float:
        return 1.0 / self.fs

    def plant(self) -> StateSpace:
        """[a0; u] -> measured a1 before noise (sensor filter included), discrete, modal form."""
        return discrete_plant(self.true, self.fs, self.method, self.sensor_filter)

    def prbs_excitation(self, axes=None, amplitude: float = 1.0, order: int = 23, seed: int = 0,
                        signal=None):
        """An ``excitation`` for hardmount.selftuning.simulate: uncorrelated PRBS on the floor
        ``axes`` (default: the rig's ``excited``; one shifted copy of one maximum-length
        sequence, 2^order - 1 samples long, per axis), or ``signal(m) -> (n_axes, m)`` for
        white or recorded floor motion instead."""
        axes = self.excited if axes is None else self._names("axes", axes)
        idx = self.nominal.axis_index("floor", axes)
        rng = np.random.default_rng(seed)
        n_floor = self.true.n_floor
        state = {"done": 0, "zi": None, "buf": np.zeros((len(idx), 0)), "z0": None, "z1": None}
        sos = None if self.sensor_filter is None else zpk_to_sos(self.sensor_filter, self.dt, self.method)
        shape = None if self.noise_shape is None else zpk_to_sos(self.noise_shape, self.dt, self.method)

        def noise(sigma, rows, m, key):
            white = sigma * rng.standard_normal((rows, m))
            if shape is None:
                return white
            out, state[key] = sosfilt(shape, white, zi=state[key])
            return out

        def next_chunk(m: int):
            start = state["done"]
            a0 = np.zeros((n_floor, m))
            if signal is None:
                if state["buf"].shape[1] < start + m:  # grow geometrically: O(N) overall
                    n = max(2 * state["buf"].shape[1], start + m, 1 << 16)
                    state["buf"] = prbs_channels(len(idx), order, n, amplitude=amplitude, seed=1)
                a0[idx] = state["buf"][:, start:start + m]
            else:
                a0[idx] = signal(m)
            if sos is None:
                a0m = a0
            else:
                a0m, state["zi"] = sosfilt(sos, a0, zi=state["zi"])
            n0 = a0m - a0 + noise(self.sigma_n0, n_floor, m, "z0")
            n1 = noise(self.sigma_n1, self.true.n_platform, m, "z1")
            state["done"] = start + m
            return a0, n0, n1

        return next_chunk
