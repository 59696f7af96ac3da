"""Linear time-invariant building blocks: state space, SISO zero-pole-gain, banks.

Conventions follow python-control: A (n, n), B (n, p), C (q, n), D (q, p);
frequency responses have shape (n_outputs, n_inputs, n_freq); ``dt = 0`` is
continuous time, ``dt > 0`` discrete time with sample time ``dt``.
Discrete systems record the method that made them (``"zoh"`` or ``"bilinear"``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.signal

__all__ = [
    "StateSpace",
    "Zpk",
    "siso_bank",
    "DISCRETIZATION_METHODS",
]

DISCRETIZATION_METHODS = ("zoh", "bilinear")


def _real(name: str, value) -> np.ndarray:
    """``value`` as a float array; complex entries are refused, not cast (numpy would drop
    their imaginary parts), and so is what is not a number."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be an array of real numbers: {err}") from None
    if np.iscomplexobj(arr):
        if np.any(arr.imag != 0):
            raise ValueError(f"{name} has complex entries; hardmount's systems are real: give real values (a pole "
                             "pair as a real second-order section, or as the real 2x2 block [[s, w], [-w, s]])")
        arr = arr.real
    if arr.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be an array of real numbers, got dtype {arr.dtype}")
    return arr.astype(float)


def _as_matrix(name: str, value, shape: tuple[int | None, int | None]) -> np.ndarray:
    arr = _real(name, value)
    if arr.ndim == 0:  # a scalar is the 1x1 matrix (a first-order SISO system), as in python-control
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array, got {arr.ndim}-D with shape {arr.shape}")
    for axis, want in enumerate(shape):
        if want is not None and arr.shape[axis] != want:
            raise ValueError(
                f"{name} must have shape ({', '.join('*' if s is None else str(s) for s in shape)}), got {arr.shape}"
            )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


@dataclass(frozen=True, eq=False)
class StateSpace:
    """x' = A x + B u, y = C x + D u (``dt = 0``), or x[k+1] = A x[k] + B u[k] (``dt > 0``)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float = 0.0
    method: str | None = None
    name: str = field(default="", compare=False)

    # make ``ndarray * sys`` call sys.__rmul__ (a constant gain on the output)
    __array_ufunc__ = None

    def __post_init__(self):
        A, B, C, D = (_real(k, getattr(self, k)) for k in "ABCD")
        A, B, C, D = (x.reshape(1, 1) if x.ndim == 0 else x for x in (A, B, C, D))
        n_states = A.shape[0] if A.ndim == 2 else 0
        p = B.shape[1] if B.ndim == 2 else (D.shape[-1] if D.ndim else 1)
        q = C.shape[0] if C.ndim == 2 else (D.shape[0] if D.ndim else 1)
        object.__setattr__(self, "A", _as_matrix("A", A.reshape(n_states, n_states) if A.size == 0 else A,
                                                 (n_states, n_states)))
        object.__setattr__(self, "B", _as_matrix("B", B.reshape(n_states, p) if B.size == 0 else B, (n_states, None)))
        p = self.B.shape[1]
        object.__setattr__(self, "C", _as_matrix("C", C.reshape(q, n_states) if C.size == 0 else C, (None, n_states)))
        q = self.C.shape[0]
        object.__setattr__(self, "D", _as_matrix("D", D, (q, p)))
        if isinstance(self.dt, bool) or not (np.isfinite(self.dt) and self.dt >= 0):
            raise ValueError(f"dt must be 0 (continuous) or a positive sample time, got {self.dt}")
        if self.dt == 0 and self.method is not None:
            raise ValueError("a continuous-time system has no discretization method")
        if self.dt > 0 and self.method not in (*DISCRETIZATION_METHODS, "direct"):
            raise ValueError(
                f"method must be one of {DISCRETIZATION_METHODS + ('direct',)} for a discrete system, got {self.method!r}"
            )

    # -- shape -----------------------------------------------------------------
    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[1]

    @property
    def n_outputs(self) -> int:
        return self.C.shape[0]

    @property
    def is_discrete(self) -> bool:
        return self.dt > 0

    def __repr__(self) -> str:
        kind = "continuous" if self.dt == 0 else f"discrete dt={self.dt:g} ({self.method})"
        label = f" {self.name!r}" if self.name else ""
        return (
            f"StateSpace{label}(states={self.n_states}, inputs={self.n_inputs}, "
            f"outputs={self.n_outputs}, {kind})"
        )

    # -- evaluation ------------------------------------------------------------
    def evaluate(self, points) -> np.ndarray:
        """C (s I - A)^-1 B + D at complex points s (or z); shape (q, p, len(points))."""
        pts = np.atleast_1d(np.asarray(points, dtype=complex))
        n_states = self.n_states
        out = np.empty((pts.size, self.n_outputs, self.n_inputs), dtype=complex)
        if n_states == 0:
            out[:] = self.D
        else:
            # Balance once, then one LU solve per point: accurate for stiff mechanics.
            T = _balancing(self.A)
            Ab = self.A * (T[None, :] / T[:, None])  # T^-1 A T with T diagonal
            Bb = self.B / T[:, None]
            Cb = self.C * T[None, :]
            eye = np.eye(n_states)
            for i, s in enumerate(pts):
                out[i] = Cb @ np.linalg.solve(s * eye - Ab, Bb) + self.D
        return np.moveaxis(out, 0, -1)

    def freqresp(self, freq_hz) -> np.ndarray:
        """Frequency response at ``freq_hz`` (Hz): shape (n_outputs, n_inputs, n_freq)."""
        w = 2 * np.pi * np.atleast_1d(np.asarray(freq_hz, dtype=float))
        pts = np.exp(1j * w * self.dt) if self.is_discrete else 1j * w
        return self.evaluate(pts)

    def dcgain(self) -> np.ndarray:
        return self.evaluate([1.0 if self.is_discrete else 0.0])[:, :, 0].real

    def poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.A) if self.n_states else np.empty(0, dtype=complex)

    def is_stable(self) -> bool:
        p = self.poles()
        if p.size == 0:
            return True
        return bool(np.all(np.abs(p) < 1)) if self.is_discrete else bool(np.all(p.real < 0))

    # -- interconnection -------------------------------------------------------
    def _check_compatible(self, other: "StateSpace") -> None:
        if self.dt != other.dt:
            raise ValueError(f"cannot connect systems with dt={self.dt} and dt={other.dt}")

    def __mul__(self, other) -> "StateSpace":
        """Series connection ``self(s) @ other(s)`` (``other`` acts first), or a constant gain."""
        if not isinstance(other, StateSpace):
            K = np.atleast_2d(np.asarray(other, dtype=float))
            if K.shape[0] != self.n_inputs:
                raise ValueError(f"gain must have {self.n_inputs} rows, got shape {K.shape}")
            return StateSpace(self.A, self.B @ K, self.C, self.D @ K, self.dt, self.method)
        self._check_compatible(other)
        if other.n_outputs != self.n_inputs:
            raise ValueError(
                f"series connection needs other.n_outputs == self.n_inputs, got {other.n_outputs} and {self.n_inputs}"
            )
        n1, n2 = other.n_states, self.n_states
        A = np.block([
            [other.A, np.zeros((n1, n2))],
            [self.B @ other.C, self.A],
        ])
        B = np.vstack([other.B, self.B @ other.D])
        C = np.hstack([self.D @ other.C, self.C])
        D = self.D @ other.D
        return StateSpace(A, B, C, D, self.dt, self.method or other.method)

    def __rmul__(self, gain) -> "StateSpace":
        K = np.atleast_2d(np.asarray(gain, dtype=float))
        if K.shape[1] != self.n_outputs:
            raise ValueError(f"gain must have {self.n_outputs} columns, got shape {K.shape}")
        return StateSpace(self.A, self.B, K @ self.C, K @ self.D, self.dt, self.method)

    def __add__(self, other: "StateSpace") -> "StateSpace":
        """Parallel connection: same inputs, outputs added."""
        self._check_compatible(other)
        if (other.n_inputs, other.n_outputs) != (self.n_inputs, self.n_outputs):
            raise ValueError(
                f"parallel connection needs equal shapes, got {self.n_outputs}x{self.n_inputs} "
                f"and {other.n_outputs}x{other.n_inputs}"
            )
        A = scipy.linalg.block_diag(self.A, other.A)
        return StateSpace(
            A, np.vstack([self.B, other.B]), np.hstack([self.C, other.C]),
            self.D + other.D, self.dt, self.method or other.method,
        )

    def __neg__(self) -> "StateSpace":
        return StateSpace(self.A, self.B, -self.C, -self.D, self.dt, self.method, self.name)

    def __sub__(self, other: "StateSpace") -> "StateSpace":
        return self + (-other)

    # -- discretization --------------------------------------------------------
    def discretize(self, dt: float, method: str = "zoh") -> "StateSpace":
        """Discretize with ``method`` in ("zoh", "bilinear"); the method is recorded on the result."""
        if self.is_discrete:
            raise ValueError("system is already discrete")
        if method not in DISCRETIZATION_METHODS:
            raise ValueError(f"method must be one of {DISCRETIZATION_METHODS}, got {method!r}")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive sample time, got {dt}")
        n_states = self.n_states
        if n_states == 0:
            return StateSpace(self.A, self.B, self.C, self.D, dt, method, self.name)
        if method == "zoh":
            p = self.n_inputs
            M = np.zeros((n_states + p, n_states + p))
            M[:n_states, :n_states], M[:n_states, n_states:] = self.A, self.B
            E = scipy.linalg.expm(M * dt)
            return StateSpace(E[:n_states, :n_states], E[:n_states, n_states:], self.C, self.D, dt, method, self.name)
        Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete(
            (self.A, self.B, self.C, self.D), dt, method="bilinear"
        )
        return StateSpace(Ad, Bd, Cd, Dd, dt, method, self.name)

    # -- norms -----------------------------------------------------------------
    def h2norm(self) -> float:
        """H2 norm; for discrete systems sqrt(sum_k trace(h_k^T h_k)) over the impulse response."""
        if not self.is_stable():
            raise ValueError("the H2 norm is only finite for a stable system")
        if self.is_discrete:
            P = scipy.linalg.solve_discrete_lyapunov(self.A, self.B @ self.B.T)
            return float(np.sqrt(np.trace(self.C @ P @ self.C.T + self.D @ self.D.T)))
        if np.any(self.D):
            raise ValueError("a continuous-time system with D != 0 has an infinite H2 norm")
        P = scipy.linalg.solve_continuous_lyapunov(self.A, -self.B @ self.B.T)
        return float(np.sqrt(np.trace(self.C @ P @ self.C.T)))

    # -- python-control interop ------------------------------------------------
    def to_control(self):
        """Return a ``control.StateSpace`` (needs the optional python-control dependency)."""
        control = _import_control()
        return control.ss(self.A, self.B, self.C, self.D, self.dt)

    @classmethod
    def from_control(cls, sys, method: str | None = None, dt: float | None = None) -> "StateSpace":
        """A python-control StateSpace with its sample time kept (control_dt says how);
        ``dt`` is the sample time of one with dt=True (discrete, sample time unspecified)."""
        dt = control_dt(sys.dt, dt)
        if dt and method is None:
            method = "direct"
        return cls(np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C), np.asarray(sys.D), dt, method)


def control_dt(sys_dt, dt: float | None = None) -> float:
    """hardmount's dt of a python-control system's ``sys_dt``, as python-control means it:
    0 continuous, a number > 0 discrete with that sample time, True discrete with the
    sample time unspecified (then ``dt``, the caller's, is it; refused without one), None no
    timebase at all (refused: it may be either). ``True == 1`` in Python, so True is told
    from a sample time of 1 s by identity, never by ``in`` or ``==``."""
    if sys_dt is True:
        if dt is None:
            raise ValueError("the python-control system is discrete with an unspecified sample time (dt=True): "
                             "give its sample time, control.sample_system or sys.dt = T, or fs= (Hz) to hm.design")
        return float(dt)
    if sys_dt is None:
        raise ValueError("the python-control system has no timebase (dt=None): give it dt=0 (continuous) or its "
                         "sample time in seconds")
    if isinstance(sys_dt, bool) or not (np.isfinite(sys_dt) and sys_dt >= 0):
        raise ValueError(f"the python-control system's dt must be 0, a sample time > 0 or True, got {sys_dt!r}")
    return float(sys_dt)


def _balancing(A: np.ndarray) -> np.ndarray:
    """Diagonal similarity scaling (power-of-two) that equalizes row and column norms."""
    _, scale = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    return scale[0] if isinstance(scale, tuple) else np.asarray(scale)


def _import_control():
    try:
        import control
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "python-control is an optional dependency: pip install 'hardmount[control]'"
        ) from exc
    return control


def siso_bank(sys: StateSpace, n_channels: int) -> StateSpace:
    """The same single-input system applied to each of ``n_channels`` channels (kron(I, sys)).

    With a SISO ``sys`` this is sys * I; with q outputs per channel the outputs are
    grouped by channel: [y_0^(0..q-1), y_1^(0..q-1), ...].
    """
    if sys.n_inputs != 1:
        raise ValueError(f"siso_bank needs a single-input system, got {sys.n_inputs} inputs")
    if n_channels < 1:
        raise ValueError(f"n_channels must be >= 1, got {n_channels}")
    eye = np.eye(n_channels)
    return StateSpace(
        np.kron(eye, sys.A), np.kron(eye, sys.B), np.kron(eye, sys.C), np.kron(eye, sys.D),
        sys.dt, sys.method, sys.name,
    )


@dataclass(frozen=True, eq=False)
class Zpk:
    """A continuous-time SISO transfer function k * prod(s - z) / prod(s - p).

    Kept as roots, never expanded to polynomials: the filters here mix poles from
    1 rad/s to 1e4 rad/s, where polynomial coefficients lose all precision.
    """

    zeros: np.ndarray
    poles: np.ndarray
    gain: float

    def __post_init__(self):
        z = np.atleast_1d(np.asarray(self.zeros, dtype=complex))
        p = np.atleast_1d(np.asarray(self.poles, dtype=complex))
        for name, r in (("zeros", z), ("poles", p)):
            if not np.all(np.isfinite(r)):
                raise ValueError(f"{name} must be finite")
            if not _is_conjugate_closed(r):
                raise ValueError(f"{name} must come in complex-conjugate pairs for a real system")
        if not np.isfinite(self.gain):
            raise ValueError("gain must be finite")
        object.__setattr__(self, "zeros", z)
        object.__setattr__(self, "poles", p)
        object.__setattr__(self, "gain", float(self.gain))

    def __repr__(self) -> str:
        corners: dict = {}  # pole magnitudes as corner frequencies in Hz, with multiplicity
        for x in self.poles:
            key = f"{abs(x) / (2 * np.pi):.3g}"
            corners[key] = corners.get(key, 0) + 1
        listed = ", ".join(k + (f" (x{m})" if m > 1 else "") for k, m in corners.items())
        return (f"Zpk({self.zeros.size} zeros, {self.poles.size} poles, gain {self.gain:.4g}"
                + (f"; poles at {listed} Hz" if listed else "") + ")")

    @property
    def relative_degree(self) -> int:
        return self.poles.size - self.zeros.size

    def zeros_at_origin(self) -> int:
        return int(np.sum(self.zeros == 0))

    def __mul__(self, other: "Zpk") -> "Zpk":
        return Zpk(np.concatenate([self.zeros, other.zeros]),
                   np.concatenate([self.poles, other.poles]), self.gain * other.gain)

    def divide_by_s(self, power: int) -> "Zpk":
        """Remove ``power`` zeros at exactly s = 0 (exact, symbolic cancellation)."""
        z = list(self.zeros)
        for _ in range(power):
            try:
                z.remove(0)
            except ValueError:
                raise ValueError(
                    f"cannot cancel s^{power}: the filter has only {self.zeros_at_origin()} zeros at s = 0"
                ) from None
        return Zpk(np.array(z, dtype=complex), self.poles, self.gain)

    def evaluate(self, s) -> np.ndarray:
        s = np.asarray(s, dtype=complex)
        num = np.prod(s[..., None] - self.zeros, axis=-1) if self.zeros.size else np.ones_like(s)
        den = np.prod(s[..., None] - self.poles, axis=-1) if self.poles.size else np.ones_like(s)
        return self.gain * num / den

    def freqresp(self, freq_hz) -> np.ndarray:
        w = 2 * np.pi * np.atleast_1d(np.asarray(freq_hz, dtype=float))
        return self.evaluate(1j * w)[None, None, :]

    def ss(self) -> StateSpace:
        """Cascade of first- and second-order sections (real arithmetic)."""
        if self.relative_degree < 0:
            raise ValueError(
                f"an improper transfer function (relative degree {self.relative_degree}) has no state-space realization"
            )
        # fast poles first, slow poles last: the output end then carries the low-frequency
        # detail without cancelling large terms
        sections = sorted(_pair_sections(self.zeros, self.poles), key=lambda nd: -abs(nd[1][-1]))
        sys = StateSpace(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[self.gain]])
        for num, den in sections:
            sys = _section_ss(num, den) * sys
        return sys


def _is_conjugate_closed(r: np.ndarray) -> bool:
    cplx = r[np.abs(r.imag) > 0]
    return np.allclose(np.sort_complex(cplx), np.sort_complex(cplx.conj()))


def _split_roots(r: np.ndarray):
    real = sorted(float(x.real) for x in r if x.imag == 0)
    pairs = sorted((x for x in r if x.imag > 0), key=lambda x: abs(x))
    return real, pairs


def _pair_sections(zeros: np.ndarray, poles: np.ndarray):
    """Group roots into real polynomial sections with deg(num) <= deg(den) <= 2."""
    zr, zc = _split_roots(zeros)
    pr, pc = _split_roots(poles)
    dens = [np.real(np.poly([p, np.conj(p)])) for p in pc]
    while len(pr) >= 2:
        dens.append(np.poly([pr.pop(), pr.pop()]))
    if pr:
        dens.append(np.poly([pr.pop()]))
    capacity = [len(d) - 1 for d in dens]
    nums = [[] for _ in dens]
    # Zeros at s = 0 go one per section first: s/(s^2 + ...) is realized without
    # the D - C (sI - A)^-1 B subtraction that loses all digits at low frequency.
    origin = [z for z in zr if z == 0]
    zr = [z for z in zr if z != 0]
    for j, z in enumerate(origin):
        free = [i for i, c in enumerate(capacity) if c - len(nums[i]) >= 1]
        i = min(free, key=lambda i: (len([x for x in nums[i] if x == 0]), -(capacity[i] - len(nums[i]))))
        nums[i].append(z)
    # Other zeros prefer sections without a zero at s = 0, so those stay strictly proper.
    def pick(need: int) -> int:
        free = [i for i, c in enumerate(capacity) if c - len(nums[i]) >= need]
        return min(free, key=lambda i: (0 in nums[i], i))

    for z in zc:
        i = pick(2)
        nums[i] += [z, np.conj(z)]
    for z in zr:
        nums[pick(1)].append(z)
    return [(np.real(np.poly(n)) if n else np.array([1.0]), d) for n, d in zip(nums, dens)]


def _section_ss(num: np.ndarray, den: np.ndarray) -> StateSpace:
    """Controllable canonical form of one monic section of order 1 or 2."""
    order = len(den) - 1
    num = np.concatenate([np.zeros(order + 1 - len(num)), num])  # pad to den length
    d = num[0]
    rem = num - d * den  # strictly proper remainder, rem[0] == 0
    A = np.zeros((order, order))
    A[-1, :] = -den[1:][::-1]
    if order == 2:
        A[0, 1] = 1.0
    B = np.zeros((order, 1))
    B[-1, 0] = 1.0
    C = rem[1:][::-1].reshape(1, order)
    return StateSpace(A, B, C, [[d]])
