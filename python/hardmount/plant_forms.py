"""Plants from the forms a user has, and the real modal form the core's closed loop runs.

- ``discrete_tf`` / ``discrete_tf_matrix``: transfer functions in z^-1 as identified from
  data, b(z^-1) / a(z^-1), with an explicit input delay of ``delay`` samples, SISO or a
  matrix of them. The delay and the gain are kept: H = gain z^-delay prod(sos).
- ``as_state_space``: a hardmount StateSpace from hardmount's StateSpace or DiscreteTf, or
  python-control's StateSpace or TransferFunction (continuous or discrete).
- ``to_modal``: any stable realization in the form the core's closed loop runs: real 1x1
  and 2x2 blocks, repeated poles as chains of them coupled one way.
- ``to_lagged_modal``: what the closed loop runs: that modal form driven by the plant's
  inputs and by taps, past samples of them (the core's delay lines), so that pure delays
  and FIR tails of any length need no states.
- ``fit_frf``: a state-space model fitted to a measured frequency response (vector fitting).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.linalg
import scipy.signal
from scipy.sparse.csgraph import connected_components

from .discrete import block_sizes, sos_to_ss
from .lti import StateSpace, _import_control, _real, control_dt

__all__ = ["DiscreteTf", "FrfFit", "LaggedModal", "MAX_LAG", "as_state_space", "discrete_tf", "discrete_tf_matrix",
           "fit_frf", "to_lagged_modal", "to_modal"]

#: The longest delay, in samples, a plant element may have: the core's delay-line limit
#: (hardmount-core input_lags.rs MAX_LAG, which the bindings do not expose; a test checks
#: the two agree). Checked before anything of that length is built.
MAX_LAG = 1 << 16
#: The most coefficients a numerator or denominator may have (plant files: max_coefficients).
MAX_COEFFICIENTS = 4096


def _whole(name: str, value, low: int, high: int, what: str, why: str = "") -> int:
    """``value`` as a whole number from ``low`` to ``high``, refused (not truncated) otherwise,
    before anything of that size is built: one line naming the argument, its value and the
    range (``why``: the reason for ``high``)."""
    try:
        ok = not isinstance(value, bool) and np.ndim(value) == 0 and bool(np.isreal(value)) \
            and bool(np.isfinite(value)) and float(np.real(value)) == int(np.real(value))
    except (TypeError, ValueError, OverflowError):
        ok = False
    kind = f"a positive whole number of {what}" if low == 1 else f"a whole number of {what} >= {low}"
    if not ok or int(np.real(value)) < low:
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    if int(np.real(value)) > high:
        raise ValueError(f"{name} = {int(np.real(value))} {what} is above the limit of {high}" + (f": {why}" if why else ""))
    return int(np.real(value))


# -- discrete transfer functions in z^-1 -------------------------------------------------
def _poly(name: str, value) -> np.ndarray:
    c = np.atleast_1d(_real(name, value))
    if c.ndim != 1 or c.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D coefficient list in powers of z^-1, got shape {c.shape}")
    if c.size > MAX_COEFFICIENTS:  # the roots of a longer list take its size squared in memory
        raise ValueError(f"{name} has {c.size} coefficients, more than the limit of {MAX_COEFFICIENTS} "
                         "(MAX_COEFFICIENTS, as a plant file's max_coefficients)")
    if not np.all(np.isfinite(c)):
        raise ValueError(f"{name} contains non-finite coefficients")
    return c


def _trim_trailing(c: np.ndarray) -> np.ndarray:
    nz = np.flatnonzero(c)
    return c[: nz[-1] + 1] if nz.size else c[:1] * 0.0


@dataclass(frozen=True)
class _Element:
    """b(z^-1) z^-delay / a(z^-1) with b's leading zeros moved into ``delay``, a[0] = 1."""

    b: np.ndarray
    a: np.ndarray
    delay: int

    @classmethod
    def make(cls, b, a, delay, where: str) -> "_Element":
        b, a = _poly(f"b{where}", b), _poly(f"a{where}", a)
        if a[0] == 0:
            raise ValueError(f"a{where}[0] must be nonzero (a causal denominator 1 + a1 z^-1 + ...), got {a.tolist()}")
        delay = _whole(f"delay{where}", delay, 0, MAX_LAG, "samples", "the core's delay-line limit MAX_LAG")
        b, a = b / a[0], _trim_trailing(a / a[0])
        nz = np.flatnonzero(b)
        if nz.size == 0:
            return cls(np.zeros(1), np.ones(1), 0)
        if delay + int(nz[0]) > MAX_LAG:
            raise ValueError(f"delay{where} = {delay} plus b{where}'s {int(nz[0])} leading zeros is "
                             f"{delay + int(nz[0])} samples, above the core's delay-line limit MAX_LAG = {MAX_LAG}")
        return cls(_trim_trailing(b[nz[0]:]), a, delay + int(nz[0]))

    @property
    def gain(self) -> float:
        return float(self.b[0])

    def zeros(self) -> np.ndarray:
        return np.roots(self.b) if self.b.size > 1 else np.empty(0, complex)

    def poles(self) -> np.ndarray:
        return np.roots(self.a) if self.a.size > 1 else np.empty(0, complex)

    def sos(self) -> np.ndarray:
        """Sections with monic numerators: b/a = gain * prod(sos) (scipy rows, z^-1, a0 = 1)."""
        if self.gain == 0 or (self.b.size == 1 and self.a.size == 1):
            return np.array([[1.0, 0.0, 0.0, 1.0, 0.0, 0.0]])
        return scipy.signal.zpk2sos(self.zeros(), self.poles(), 1.0)

    def evaluate(self, zinv: np.ndarray) -> np.ndarray:
        # np.polyval takes the highest power first: b in ascending powers of z^-1, reversed
        return zinv ** self.delay * np.polyval(self.b[::-1], zinv) / np.polyval(self.a[::-1], zinv)

    def lagged_parts(self) -> tuple[list, tuple | None]:
        """z^-delay b/a as an FIR on past inputs and a rational part on one of them:
        ``([(lag, coefficient), ...], (lag, R) or None)`` with b/a = Q + z^-m R/a, Q the first
        m = len(b) - deg(a) samples of b/a's impulse response (none when b is shorter) and
        deg R < deg a; every lag counts the element's delay. Q comes from the causal
        recursion, so no large terms cancel (as dividing by a from its highest power would
        for a fast pole: z^-3/(1 - 0.01 z^-1) = -1e6 - 1e4 z^-1 - 100 z^-2 + 1e6/(1 - 0.01 z^-1))."""
        if self.gain == 0:
            return [], None
        nA = self.a.size - 1
        m = max(self.b.size - nA, 0)
        if nA == 0:
            return [(self.delay + k, float(v)) for k, v in enumerate(self.b) if v != 0], None
        impulse = np.zeros(m)
        if m:
            impulse[0] = 1.0
        Q = scipy.signal.lfilter(self.b, self.a, impulse)
        rem = np.zeros(max(self.b.size, m + nA))
        rem[: self.b.size] = self.b
        rem -= np.convolve(Q, self.a) if m else 0.0
        R = _trim_trailing(rem[m: m + nA])
        fir = [(self.delay + k, float(v)) for k, v in enumerate(Q) if v != 0]
        return fir, ((self.delay + m, R) if np.any(R) else None)

    def to_state_space(self, dt: float) -> StateSpace:
        """A minimal realization: Q(z^-1) + R(z^-1)/a(z^-1) from z^-delay b = Q a + R, deg R < deg a.
        R/a is a cascade of sections; the FIR part Q is a shift register of its own (states
        z^-1 u, z^-2 u, ...), so that the states at z = 0 form a separate block."""
        if self.gain == 0:
            return StateSpace(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[0.0]], dt, "direct")
        num = np.concatenate([np.zeros(self.delay), self.b])
        n = self.a.size - 1
        if n == 0:
            Q, R = num, np.zeros(0)
        else:
            q, r = np.polydiv(num[::-1], self.a[::-1])  # polynomials in x = z^-1, highest first
            Q, R = q[::-1], _trim_trailing(r[::-1])
            Q = Q if num.size > n else np.zeros(1)
        parts = [_fir_ss(Q, dt)]
        if n and np.any(R):
            parts.append(_ratio_ss(R, self.a, dt))
        sys = parts[0]
        for p in parts[1:]:
            sys = sys + p
        return sys


def _fir_ss(q: np.ndarray, dt: float) -> StateSpace:
    """q0 + q1 z^-1 + ... + qK z^-K as a shift register: x_i[k] = u[k - i]."""
    K = q.size - 1
    A = np.diag(np.ones(K - 1), -1) if K else np.zeros((0, 0))
    B = np.zeros((K, 1))
    if K:
        B[0, 0] = 1.0
    return StateSpace(A, B, q[1:].reshape(1, K), [[q[0]]], dt, "direct")


def _ratio_ss(R: np.ndarray, a: np.ndarray, dt: float) -> StateSpace:
    """R(z^-1)/a(z^-1), deg R < deg a, as a cascade of sections with deg a states: R's
    leading zeros (pure delays) go into the sections' spare numerator slots."""
    lead = int(np.flatnonzero(R)[0])
    Rs = R[lead:]
    sos = scipy.signal.zpk2sos(np.roots(Rs) if Rs.size > 1 else [], np.roots(a), 1.0)
    for row in sos:
        order = 1 if row[5] == 0 and row[2] == 0 else 2
        while lead and row[order] == 0:
            row[:3] = np.concatenate([[0.0], row[:2]])
            lead -= 1
    if lead:  # cannot happen: deg R < deg a leaves at least `lead` free slots
        raise AssertionError("no room for the numerator's delay in the sections")
    sys = sos_to_ss(sos, dt, "direct")
    return StateSpace(sys.A, sys.B, Rs[0] * sys.C, Rs[0] * sys.D, dt, "direct")


@dataclass(frozen=True, eq=False)
class DiscreteTf:
    """A matrix of discrete transfer functions H_ij = b_ij(z^-1) z^-delay_ij / a_ij(z^-1).

    ``delay`` counts every sample of pure delay: the explicit input delay plus any leading
    zeros of b. ``gain`` is b's first nonzero coefficient over a0, so that
    H_ij = gain_ij z^-delay_ij prod(sos_ij) with monic second-order sections.
    """

    elements: tuple  # rows of _Element
    dt: float
    input_names: tuple | None = None
    output_names: tuple | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.elements), len(self.elements[0])

    @property
    def n_outputs(self) -> int:
        return self.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.shape[1]

    def _map(self, f):
        return [[f(e) for e in row] for row in self.elements]

    @property
    def sos(self) -> list:
        """Second-order sections per element, (n_sections, 6) each, numerators monic."""
        return self._map(_Element.sos)

    @property
    def gain(self) -> np.ndarray:
        return np.array(self._map(lambda e: e.gain))

    @property
    def delay(self) -> np.ndarray:
        return np.array(self._map(lambda e: e.delay), dtype=int)

    def zeros(self) -> list:
        return self._map(_Element.zeros)

    def poles(self) -> list:
        return self._map(_Element.poles)

    @property
    def nonminimum_phase_zeros(self) -> list:
        """(output, input, zero) for every zero on or outside the unit circle."""
        return [(i, j, complex(z)) for i, row in enumerate(self.zeros()) for j, zs in enumerate(row)
                for z in zs if abs(z) >= 1.0]

    @property
    def is_minimum_phase(self) -> bool:
        return not self.nonminimum_phase_zeros

    def is_stable(self) -> bool:
        return all(np.all(np.abs(p) < 1) for row in self.poles() for p in row)

    def freqresp(self, freq_hz) -> np.ndarray:
        """H(exp(j 2 pi f dt)) from b, a and the delay directly; (n_outputs, n_inputs, n_freq)."""
        f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
        zinv = np.exp(-2j * np.pi * f * self.dt)
        return np.array(self._map(lambda e: e.evaluate(zinv)))

    def dcgain(self) -> np.ndarray:
        return np.array(self._map(lambda e: e.evaluate(np.ones(1))[0].real))

    def to_state_space(self) -> StateSpace:
        """A discrete hardmount StateSpace (method "direct") with the delays as states; each
        element is realized minimally and on its own states."""
        return _assemble(self._map(lambda e: e.to_state_space(self.dt)), self.dt, "direct")

    def __repr__(self) -> str:
        q, p = self.shape
        nmp = "" if self.is_minimum_phase else f", {len(self.nonminimum_phase_zeros)} zeros outside the unit circle"
        return f"DiscreteTf({q}x{p}, dt={self.dt:g}, delay {self.delay.tolist()}{nmp})"


def _names(name: str, names, n: int):
    if names is None:
        return None
    names = tuple(str(x) for x in names)
    if len(names) != n:
        raise ValueError(f"{name} must have {n} names, got {len(names)}")
    return names


def _check_dt(dt) -> float:
    try:  # True is python-control's "discrete, sample time unspecified", not 1 s
        good = dt is not None and not isinstance(dt, (bool, np.bool_)) and bool(np.isfinite(dt) and dt > 0)
    except TypeError:
        good = False
    if not good:
        raise ValueError(f"dt must be the positive sample time in seconds of the identified model, got {dt}")
    return float(dt)


def discrete_tf(b, a, *, dt: float, delay: int = 0, input_names=None, output_names=None) -> DiscreteTf:
    """SISO H(z) = z^-delay (b0 + b1 z^-1 + ...) / (a0 + a1 z^-1 + ...), sample time ``dt`` s."""
    return DiscreteTf(((_Element.make(b, a, delay, ""),),), _check_dt(dt), _names("input_names", input_names, 1),
                      _names("output_names", output_names, 1))


def discrete_tf_matrix(B, A, *, dt: float, delay=0, input_names=None, output_names=None) -> DiscreteTf:
    """A q x p matrix of discrete transfer functions: ``B[i][j]``, ``A[i][j]`` coefficient lists
    in z^-1 (an element with b = [0] is absent), ``delay`` one number or a q x p matrix."""
    if not (isinstance(B, (list, tuple)) and B and all(isinstance(r, (list, tuple)) for r in B)):
        raise ValueError("B must be a list of rows, each a list of numerator coefficient lists")
    q, p = len(B), len(B[0])
    if p == 0:
        raise ValueError(f"B is {q} x 0: a plant needs at least one input (one numerator per row)")
    if any(len(r) != p for r in B):
        raise ValueError(f"every row of B must have {p} elements, got {[len(r) for r in B]}")
    if not isinstance(A, (list, tuple)) or len(A) != q or any(len(r) != p for r in A):
        raise ValueError(f"A must be a {q} x {p} list of lists of denominator coefficient lists, like B")
    D = np.asarray(delay, dtype=object)
    if D.ndim == 0:
        D = np.full((q, p), delay, dtype=object)
    if D.shape != (q, p):
        raise ValueError(f"delay must be one number or a {q} x {p} matrix, got shape {D.shape}")
    els = tuple(tuple(_Element.make(B[i][j], A[i][j], D[i, j], f"[{i}][{j}]") for j in range(p)) for i in range(q))
    return DiscreteTf(els, _check_dt(dt), _names("input_names", input_names, p),
                      _names("output_names", output_names, q))


def _assemble(systems: list, dt: float, method) -> StateSpace:
    """A q x p matrix of SISO systems on separate states: A block diagonal, B column j and
    C row i carry element (i, j)."""
    q, p = len(systems), len(systems[0])
    flat = [s for row in systems for s in row]
    n_states = sum(s.n_states for s in flat)
    A, B, C, D = np.zeros((n_states, n_states)), np.zeros((n_states, p)), np.zeros((q, n_states)), np.zeros((q, p))
    k = 0
    for i, row in enumerate(systems):
        for j, s in enumerate(row):
            sl = slice(k, k + s.n_states)
            A[sl, sl], B[sl, j], C[i, sl], D[i, j] = s.A, s.B[:, 0], s.C[0], s.D[0, 0]
            k += s.n_states
    return StateSpace(A, B, C, D, dt, method)


# -- any form to a hardmount StateSpace --------------------------------------------------
_ACCEPTED = ("a hardmount StateSpace or DiscreteTf (hm.discrete_tf, hm.discrete_tf_matrix), "
             "or a python-control StateSpace or TransferFunction")


def as_state_space(sys, dt: float | None = None) -> StateSpace:
    """A hardmount StateSpace from hardmount's StateSpace or DiscreteTf, or python-control's
    StateSpace or TransferFunction (continuous or discrete, its sample time kept as
    hardmount.lti.control_dt says; ``dt`` is the sample time of one with dt=True, which
    python-control leaves unspecified). python-control is imported only when one of its
    systems is given."""
    if isinstance(sys, StateSpace):
        return sys
    if isinstance(sys, DiscreteTf):
        return sys.to_state_space()
    if type(sys).__module__.split(".")[0] == "control":
        control = _import_control()
        if isinstance(sys, control.StateSpace):
            return StateSpace.from_control(sys, dt=dt)
        if isinstance(sys, control.TransferFunction):
            return _from_control_tf(sys, control, dt)
    raise TypeError(f"cannot make a state-space plant from a {type(sys).__name__}; accepted: {_ACCEPTED}")


def _control_tf_to_discrete_tf(tf, dt: float | None = None) -> DiscreteTf:
    """A discrete python-control TransferFunction (descending powers of z) as a DiscreteTf;
    ``dt`` is its sample time where tf.dt is True."""
    num, den = tf.num, tf.den
    q, p = len(num), len(num[0])
    B = [[np.trim_zeros(np.atleast_1d(num[i][j]), "f") for j in range(p)] for i in range(q)]
    for i in range(q):
        for j in range(p):
            lag = len(den[i][j]) - len(B[i][j])
            if lag < 0 and np.any(B[i][j]):
                raise ValueError(f"element [{i}][{j}] of the transfer function is improper: a causal plant "
                                 "needs a numerator degree in z no higher than the denominator's")
            B[i][j] = np.concatenate([np.zeros(max(lag, 0)), B[i][j]]) if np.any(B[i][j]) else [0.0]
    A = [[den[i][j] for j in range(p)] for i in range(q)]
    return discrete_tf_matrix(B, A, dt=control_dt(tf.dt, dt))


def _from_control_tf(tf, control, dt: float | None = None) -> StateSpace:
    num, den = tf.num, tf.den
    q, p = len(num), len(num[0])
    if control_dt(tf.dt, dt):  # descending powers of z, as z^-1 coefficients with the delay counted
        return _control_tf_to_discrete_tf(tf, dt).to_state_space()
    elements = [[StateSpace.from_control(control.ss(control.tf(num[i][j], den[i][j]))) for j in range(p)]
                for i in range(q)]
    return _assemble(elements, 0.0, None)


# -- the closed loop's form: modal states and delay lines ---------------------------------
@dataclass(frozen=True, eq=False)
class LaggedModal:
    """A discrete plant as the core's closed loop runs it: ``modal``, a real modal state
    space (hardmount.to_modal) whose inputs are the plant's ``n_inputs`` inputs and then
    one per tap, and ``taps`` (n_taps, 2) ``[input, lag]``, tap m being input taps[m, 0]
    delayed by taps[m, 1] >= 1 samples: y = modal([u; u(k - lag_0)[input_0]; ...])."""

    modal: StateSpace
    taps: np.ndarray

    @property
    def n_inputs(self) -> int:
        return self.modal.n_inputs - len(self.taps)

    @property
    def n_outputs(self) -> int:
        return self.modal.n_outputs

    @property
    def n_states(self) -> int:
        return self.modal.n_states

    @property
    def dt(self) -> float:
        return self.modal.dt

    def freqresp(self, freq_hz) -> np.ndarray:
        """The plant's H(exp(j 2 pi f dt)), (n_outputs, n_inputs, n_freq): every tap's column
        times z^-lag added to its input's."""
        f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
        H = self.modal.freqresp(f)
        p, zinv = self.n_inputs, np.exp(-2j * np.pi * f * self.dt)
        out = H[:, :p].copy()
        for m, (j, lag) in enumerate(self.taps):
            out[:, j] += H[:, p + m] * zinv ** lag
        return out

    def loop_arguments(self, n_floor: int) -> dict:
        """``plant_a`` ... ``plant_d``, ``plant_lags`` for hardmount._core.ClosedLoop, whose
        plant inputs are [a0 (n_floor); taps; u]: the inputs after the first n_floor move
        behind the taps."""
        p, P = self.n_inputs, self.modal
        order = np.r_[0:n_floor, p:p + len(self.taps), n_floor:p]
        return dict(plant_a=P.A, plant_b=P.B[:, order], plant_c=P.C, plant_d=P.D[:, order],
                    plant_lags=self.taps.reshape(-1, 2))

    def __repr__(self) -> str:
        longest = int(self.taps[:, 1].max()) if len(self.taps) else 0
        return (f"LaggedModal({self.n_outputs}x{self.n_inputs}, {self.n_states} states, {len(self.taps)} taps "
                f"up to {longest} samples, dt={self.dt:g})")


def to_lagged_modal(sys, dt: float | None = None) -> LaggedModal:
    """Any stable discrete plant in the closed loop's form (hardmount.LaggedModal).

    A DiscreteTf (from identification: hm.discrete_tf, hm.discrete_tf_matrix) or a discrete
    python-control TransferFunction is realized element by element: its delay and its FIR
    part (numerator longer than the denominator) on taps, the rest in modal form driven by
    the tap of its delay. Any other system goes through hardmount.to_modal, where a block of
    states that is an FIR (a chain at z = 0) becomes taps with its Markov parameters."""
    if type(sys).__module__.split(".")[0] == "control" and not isinstance(sys, (StateSpace, DiscreteTf)):
        control = _import_control()
        if isinstance(sys, control.TransferFunction) and control_dt(sys.dt, dt):
            sys = _control_tf_to_discrete_tf(sys, dt)
    if isinstance(sys, DiscreteTf):
        return _lagged_tf(sys)
    P = as_state_space(sys, dt)
    if not P.is_discrete:
        raise ValueError("to_lagged_modal needs a discrete plant: discretize a continuous one first "
                         "(hardmount.discretize_modal of hardmount.to_modal)")
    return _lagged_ss(P)


def _tap_index(taps: dict, j: int, lag: int, p: int) -> int:
    """The column of input j delayed by lag: j itself for lag 0, else its tap's, added once."""
    if lag == 0:
        return j
    return p + taps.setdefault((j, lag), len(taps))


def _lagged_tf(tf: DiscreteTf) -> LaggedModal:
    q, p, dt = tf.n_outputs, tf.n_inputs, tf.dt
    bad = [(i, j, z) for i, row in enumerate(tf.elements) for j, e in enumerate(row) for z in e.poles()
           if abs(z) >= 1]
    if bad:
        listed = ", ".join(f"{z:.6g} in element [{i}][{j}]" for i, j, z in bad)
        raise ValueError(f"the plant must be stable; poles on or outside the unit circle: {listed}")
    taps: dict = {}
    fir_terms, parts = [], []
    for i, row in enumerate(tf.elements):
        for j, e in enumerate(row):
            fir, rational = e.lagged_parts()
            fir_terms += [(i, _tap_index(taps, j, lag, p), c) for lag, c in fir]
            if rational is not None:
                lag, R = rational
                parts.append((i, _tap_index(taps, j, lag, p), to_modal(_companion(R, e.a, dt))))
    n_in = p + len(taps)
    n_states = sum(s.n_states for _, _, s in parts)
    A, B, C = np.zeros((n_states, n_states)), np.zeros((n_states, n_in)), np.zeros((q, n_states))
    D = np.zeros((q, n_in))
    k = 0
    for i, col, s in parts:
        sl = slice(k, k + s.n_states)
        A[sl, sl], B[sl, col], C[i, sl] = s.A, s.B[:, 0], s.C[0]
        D[i, col] += s.D[0, 0]
        k += s.n_states
    for i, col, c in fir_terms:
        D[i, col] += c
    tap_list = sorted(taps, key=taps.get)
    return LaggedModal(StateSpace(A, B, C, D, dt, "direct"), np.array(tap_list, dtype=int).reshape(-1, 2))


def _companion(R: np.ndarray, a: np.ndarray, dt: float) -> StateSpace:
    """R(z^-1)/a(z^-1), deg R < deg a, on exactly deg a states (scipy's controllable
    canonical form; in powers of z the two are the same coefficient lists)."""
    n = a.size - 1
    num = np.zeros(n + 1)
    num[: R.size] = R
    A, B, C, D = scipy.signal.tf2ss(num, a)
    return StateSpace(A, B, C, D, dt, "direct")


def _lagged_ss(P: StateSpace) -> LaggedModal:
    """to_modal's form, with every group of states that is an FIR (A nilpotent on it, a chain
    at z = 0) replaced by taps carrying its Markov parameters C A^(k-1) B, exact."""
    n_states, p = P.n_states, P.n_inputs
    if n_states == 0:
        return LaggedModal(P, np.zeros((0, 2), dtype=int))
    n_groups, label = connected_components((P.A != 0) | (P.A != 0).T, directed=False)
    keep, D_taps, taps = [], [], {}
    for g in range(n_groups):
        idx = np.flatnonzero(label == g)
        Ag = P.A[np.ix_(idx, idx)]
        if idx.size > 2 and not np.any(np.linalg.matrix_power(Ag, idx.size)):
            CA = P.C[:, idx]  # C A^(lag - 1) on the group
            for lag in range(1, idx.size + 1):
                M = CA @ P.B[idx]
                for j in np.flatnonzero(np.any(M != 0, axis=0)):
                    D_taps.append((_tap_index(taps, int(j), lag, p), M[:, j]))
                CA = CA @ Ag
        else:
            keep.extend(idx)
    keep = np.array(keep, dtype=int)
    rest = to_modal(StateSpace(P.A[np.ix_(keep, keep)], P.B[keep], P.C[:, keep], P.D, P.dt, P.method, P.name))
    B = np.hstack([rest.B, np.zeros((rest.n_states, len(taps)))])
    D = np.hstack([rest.D, np.zeros((P.n_outputs, len(taps)))])
    for col, v in D_taps:
        D[:, col] += v
    tap_list = sorted(taps, key=taps.get)
    return LaggedModal(StateSpace(rest.A, B, rest.C, D, P.dt, P.method, P.name),
                       np.array(tap_list, dtype=int).reshape(-1, 2))


# -- real modal form ---------------------------------------------------------------------
def _unstable(sys: StateSpace) -> np.ndarray:
    p = sys.poles()
    bad = np.abs(p) >= 1 if sys.is_discrete else p.real >= 0
    return p[bad]


def to_modal(sys, max_condition: float = 1e8) -> StateSpace:
    """The real modal form the core's closed loop runs: A block diagonal in 1x1 and 2x2
    blocks, continuous or discrete, the frequency response unchanged to rounding.

    States already in the core's form are kept as they are: groups of at most two, and
    chains of 1x1 / 2x2 blocks coupled one way between consecutive blocks (a delay's shift
    register is one). Each larger group is transformed with its real eigenvectors into 1x1
    blocks (real poles) and 2x2 blocks [[s, w], [-w, s]] (pairs s +- j w). Where its
    eigenvalues repeat (defective: a double pole 1/(1 - 0.9 z^-1)^2, cascaded identical
    sections, copies of a pole) there is no such basis, and the group becomes chains
    (_chains): a repeated real pole a Jordan-like chain, a repeated pair a cascade of 2x2
    blocks, each fed by the one before through one entry A[i+1, i]. Refused, with what
    would work: unstable poles, an ill-conditioned eigenvector basis without repeats or a
    chain that misses the response by more than rounding (the refusal names hm.minreal or
    hm.balred where the system's minimal or balanced realization goes through, having
    tried it), a dense group of more than two states at z = 0 (to_lagged_modal puts it on
    delay lines).
    """
    sys = as_state_space(sys)
    try:
        return _to_modal(sys, max_condition)
    except _NoModalBasis as err:
        raise _NoModalBasis(err.head, _modal_advice(sys, max_condition)) from None


class _NoModalBasis(ValueError):
    """No well-conditioned real eigenvector basis for a coupled group of states: ``head``
    says why, the message adds what works."""

    def __init__(self, head: str, advice: str | None = None):
        super().__init__(head if advice is None else f"{head}: {advice}")
        self.head = head


def _modal_advice(sys: StateSpace, max_condition: float) -> str:
    """What works where _to_modal finds no modal basis, tried before it is named: the minimal
    realization (copies of a pole removed), a balanced one (better coordinates), else the
    poles themselves repeat."""
    from .realization import balred, minreal

    def works(candidate: StateSpace) -> bool:
        try:
            _to_modal(candidate, max_condition)
        except ValueError:
            return False
        return True

    n_states, m = sys.n_states, minreal(sys)
    if m.n_states < n_states and works(m):
        return (f"the realization is not minimal, {n_states - m.n_states} of its {n_states} states are "
                "uncontrollable or unobservable (as the copies of a shared pole that a transfer matrix realized "
                f"element by element keeps): hm.to_modal(hm.minreal(sys)) works, the same response on {m.n_states} "
                "states")
    try:
        b = balred(m)
    except (ValueError, np.linalg.LinAlgError):
        b = None
    if b is not None and b.sys.n_states == m.n_states and works(b.sys):
        return ("its coordinates make the eigenvector basis ill-conditioned (a companion form, for example): "
                "hm.to_modal(hm.balred(sys).sys) works, a balanced minimal realization with the same response")
    return ("no chain realization of the repeated poles reaches rounding accuracy in this, the minimal or a "
            "balanced realization: give the plant as hm.discrete_tf(b, a, delay=...), whose elements are "
            "realized from their own coefficients")


def _to_modal(sys: StateSpace, max_condition: float) -> StateSpace:
    bad = _unstable(sys)
    if bad.size:
        where = "on or outside the unit circle" if sys.is_discrete else "in the closed right half-plane"
        listed = ", ".join(f"{x:.6g}" for x in bad)
        raise ValueError(f"to_modal needs a stable system; poles {where}: {listed}")
    n_states = sys.n_states
    if n_states == 0:
        return sys
    try:
        block_sizes(sys.A)
        return sys
    except ValueError:
        pass
    if _is_chain(sys.A):
        return sys
    n_groups, label = connected_components((sys.A != 0) | (sys.A != 0).T, directed=False)
    parts = []
    for g in range(n_groups):
        idx = np.flatnonzero(label == g)
        Ag = sys.A[np.ix_(idx, idx)]
        if idx.size <= 2:
            parts.append((Ag, sys.B[idx], sys.C[:, idx]))
        elif sys.is_discrete and not np.any(np.linalg.matrix_power(Ag, idx.size)):
            raise ValueError(
                f"A holds a chain of {idx.size} states at z = 0 (a pure delay or FIR of {idx.size} samples); "
                "to_modal leaves those to delay lines: hardmount.to_lagged_modal puts it on taps instead "
                "(what hardmount.simulate does)")
        else:
            parts.append(_modal_group(Ag, sys.B[idx], sys.C[:, idx], sys.is_discrete, max_condition))
    A = scipy.linalg.block_diag(*(a for a, _, _ in parts))
    B = np.vstack([b for _, b, _ in parts])
    C = np.hstack([c for _, _, c in parts])
    return StateSpace(A, B, C, sys.D, sys.dt, sys.method, sys.name)


def diagonal_block_sizes(A: np.ndarray) -> list[int]:
    """Sizes of the diagonal blocks of an A in the core's form (``_is_chain``): a 2x2 block
    where both couplings of two states are nonzero, else 1x1. A block-triangular A has the
    eigenvalues of its diagonal blocks, so moving a block moves its poles alone."""
    if not _is_chain(A):
        raise ValueError("A is not in the core's form (1x1 and 2x2 diagonal blocks, chained one way)")
    n_states, sizes, i = A.shape[0], [], 0
    while i < n_states:
        size = 2 if i + 1 < n_states and A[i, i + 1] != 0 and A[i + 1, i] != 0 else 1
        sizes.append(size)
        i += size
    return sizes


def _is_chain(A: np.ndarray) -> bool:
    """A in the form the core runs (hardmount-core BlockDiagonal::new): tridiagonal, 2x2
    blocks where both couplings of two states are nonzero, no two such in a row."""
    n_states = A.shape[0]
    if np.any(np.triu(A, 2)) or np.any(np.tril(A, -2)):
        return False
    two_way = (np.diag(A, 1) != 0) & (np.diag(A, -1) != 0)
    return not np.any(two_way[1:] & two_way[:-1]) if n_states > 2 else True


def _modal_group(A: np.ndarray, B: np.ndarray, C: np.ndarray, discrete: bool, max_condition: float):
    """The group (A, B, C) in the core's form: T^-1 A T in 1x1 / 2x2 blocks from a real
    eigenvector basis T; where the eigenvalues repeat (no such basis), chains (_chains)."""
    _, scale = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    s = scale[0] if isinstance(scale, tuple) else np.asarray(scale)
    lam, V = np.linalg.eig(A * (s[None, :] / s[:, None]))
    V = s[:, None] * V  # eigenvectors of D^-1 A D, back to A's coordinates
    cols, blocks, i = [], [], 0
    while i < lam.size:  # LAPACK returns a pair as (s + jw, s - jw) with conjugate vectors
        if lam[i].imag == 0:
            v = V[:, i].real
            cols.append(v / np.linalg.norm(v))
            blocks.append(np.array([[lam[i].real]]))
            i += 1
        else:  # one scale for both columns of a pair keeps its block [[s, w], [-w, s]]
            v, sr, w = V[:, i], lam[i].real, abs(lam[i].imag)
            v = (v if lam[i].imag > 0 else v.conj()) / np.linalg.norm(v)
            cols += [v.real, v.imag]
            blocks.append(np.array([[sr, w], [-w, sr]]))
            i += 2
    T = np.column_stack(cols)
    cond = np.linalg.cond(T)
    L = scipy.linalg.block_diag(*blocks)
    residual = np.linalg.norm(A @ T - T @ L) / max(np.linalg.norm(A), 1e-300)
    if np.isfinite(cond) and cond <= max_condition and residual <= 1e-10:
        return L, np.linalg.solve(T, B), C @ T
    where = "z" if discrete else "s"
    if any(m > 1 for _, m in _clusters(lam)):
        return _chains(A, B, C, discrete, max_condition, where)
    if not cond <= max_condition:
        raise _NoModalBasis(f"A's eigenvectors are nearly dependent (modal basis condition number {cond:.3g}, "
                            f"above max_condition = {max_condition:.3g}; no eigenvalue repeats)")
    raise _NoModalBasis(f"A's modal basis is inaccurate (relative residual |A T - T L| = {residual:.3g}, above "
                        "1e-10; no eigenvalue repeats)")


def _clusters(lam: np.ndarray) -> list:
    """Eigenvalues grouped where they repeat, within 1e-4 relative (a defective eigenvalue
    of multiplicity m spreads by about eps^(1/m) in rounding, a double real one even into a
    pair), one entry per real pole or pair (positive imaginary part): [(mean, multiplicity)];
    a cluster merged wrongly fails _chain's fit."""
    out, used = [], np.zeros(lam.size, bool)
    for i in range(lam.size):
        if used[i]:
            continue
        tol = 1e-4 * max(abs(lam[i]), 1e-3)
        near = ~used & (np.abs(lam - lam[i]) <= tol)
        used |= near
        c = complex(np.mean(lam[near]))
        if abs(c.imag) <= tol:
            c = complex(c.real, 0.0)
        else:
            c = complex(c.real, abs(c.imag))
            used |= ~used & (np.abs(lam - np.conj(c)) <= tol)
        out.append((c, int(near.sum())))
    return out


#: A chain realization's largest relative miss of its group's response (rounding).
_CHAIN_MISS = 1e-10


def _chains(A, B, C, discrete: bool, max_condition: float, where: str):
    """(A, B, C) of a coupled group with repeated poles as chains the core runs: its
    eigenvalue clusters are split apart (a real Schur form ordered by cluster, the couplings
    between clusters removed by Sylvester equations, as the clusters are well apart), and
    each cluster is realized per input column from its response, C_k (zI - T_k)^-1 B_k[:, j]:
    a real pole of multiplicity m as a Jordan-like chain of m 1x1 blocks, a pair as m 2x2
    blocks [[s, w], [-w, s]], each block's first state fed by the last state of the one
    before through A[i+1, i] (a cascade of sections), so the coupling is one way and the
    first block alone is driven by u_j. The couplings are r, the cluster's distance to the
    stability boundary (1 - |z|, or |Re s|), so every state of the chain has the size of
    the first on that scale; the output matrix comes from a least-squares fit on a circle
    of radius r around the pole, where that basis is well conditioned. A chain's trailing
    states that no output sees are dropped (they feed nothing back). Refused where the
    result misses the group's frequency response by more than rounding."""
    n_states = A.shape[0]
    clusters = _clusters(np.linalg.eigvals(A))
    # real Schur form with the clusters in turn at the top left of what is left
    Z, T = np.eye(n_states), A.copy()
    sizes, k = [], 0
    for c, m in clusters:
        size = m if c.imag == 0 else 2 * m
        if k + size < n_states:
            tol = 1e-4 * max(abs(c), 1e-3)
            Tk, Zk, sdim = scipy.linalg.schur(T[k:, k:], output="real",
                                              sort=lambda x, y, c=c, tol=tol: abs(complex(x, y) - c) <= tol
                                              or abs(complex(x, y) - np.conj(c)) <= tol)
            if sdim != size:
                raise _NoModalBasis(f"A's repeated eigenvalues ({where} = {c:.6g}) do not separate from the others")
            T[k:, k:], T[:k, k:] = Tk, T[:k, k:] @ Zk
            Z[:, k:] = Z[:, k:] @ Zk
        sizes.append(size)
        k += size
    Bt, Ct = Z.T @ B, C @ Z
    # remove the couplings above the diagonal blocks, cluster after cluster
    edges = np.cumsum([0] + sizes)
    for a in range(len(sizes)):
        i0, i1 = edges[a], edges[a + 1]
        if i1 == n_states:
            break
        A11, A12, A22 = T[i0:i1, i0:i1], T[i0:i1, i1:], T[i1:, i1:]
        X = scipy.linalg.solve_sylvester(A11, -A22, -A12)  # A11 X - X A22 = -A12
        if not np.all(np.isfinite(X)) or np.linalg.norm(X) > max_condition:
            raise _NoModalBasis(f"A's repeated eigenvalues ({where} = {clusters[a][0]:.6g}) are too close to its "
                                f"others to split them apart (|X| = {np.linalg.norm(X):.3g})")
        # x = [[I, X], [0, I]] x': B' = [B1 - X B2; B2], C' = [C1, C1 X + C2]
        T[i0:i1, i1:] = 0.0
        Bt[i0:i1] -= X @ Bt[i1:]
        Ct[:, i1:] += Ct[:, i0:i1] @ X
    parts = []
    for (c, m), i0, i1 in zip(clusters, edges[:-1], edges[1:]):
        Tk, Bk, Ck = T[i0:i1, i0:i1], Bt[i0:i1], Ct[:, i0:i1]
        if m == 1:  # one real pole or one pair: its modal block
            parts.append(_modal_group(Tk, Bk, Ck, discrete, max_condition) if Tk.shape[0] > 1
                         else (Tk, Bk, Ck))
            continue
        for j in range(Bk.shape[1]):
            if np.any(Bk[:, j]):
                parts.append(_chain(Tk, Bk[:, j], Ck, c, m, discrete, where))
    A2 = scipy.linalg.block_diag(*(a for a, _, _ in parts))
    B2 = np.vstack([b for _, b, _ in parts])
    C2 = np.hstack([c for _, _, c in parts])
    # the whole group against the original off the poles (|z| = 1.5, Re s = max |s|), where
    # both evaluate to rounding: the splitting and the fits near the poles are checked above
    rho = max(np.abs(np.linalg.eigvals(A)).max(), 1e-300)
    t = np.linspace(-1.0, 1.0, 65)
    zs = 1.5 * np.exp(1j * np.pi * t) if discrete else rho * (1 + 3j * t)

    def response(a, b, c):
        eye = np.eye(a.shape[0])
        return np.stack([c @ np.linalg.solve(zi * eye - a, b) for zi in zs])

    want = response(A, B, C)
    miss = np.linalg.norm(response(A2, B2, C2) - want) / max(np.linalg.norm(want), 1e-300)
    if not miss <= _CHAIN_MISS:
        raise _NoModalBasis(f"A has repeated eigenvalues ({where} = {', '.join(f'{c:.6g}' for c, m in clusters if m > 1)}) "
                            f"and their chain realization misses the response by {miss:.3g} relative")
    return A2, B2, C2


def _chain(Tk, bk, Ck, c: complex, m: int, discrete: bool, where: str):
    """One input column of a cluster of m repeated poles at c (or pairs c, c*) as a chain;
    _chains says how."""
    real = c.imag == 0
    r = (1 - abs(c)) if discrete else abs(c.real)
    r = max(r, 1e-3 * max(abs(c), 1e-300))
    if real:
        Ach = np.diag(np.full(m, c.real)) + np.diag(np.full(m - 1, r), -1)
    else:
        s, w = c.real, abs(c.imag)
        Ach = scipy.linalg.block_diag(*([np.array([[s, w], [-w, s]])] * m))
        for k in range(1, m):
            Ach[2 * k, 2 * k - 1] = r
    nc = Ach.shape[0]
    bch = np.zeros(nc)
    bch[0] = 1.0
    # both responses on circles of radius r around the pole (and its conjugate)
    theta = 2 * np.pi * (np.arange(4 * nc) + 0.5) / (4 * nc)
    # a pair's two states differ in their response near c by the radius over w: at w / 2
    z = c + (r if real else max(r, 0.5 * abs(c.imag))) * np.exp(1j * theta)
    if not real:
        z = np.concatenate([z, np.conj(z)])
    I_k, I_c = np.eye(Tk.shape[0]), np.eye(nc)
    G = np.column_stack([Ck @ np.linalg.solve(zi * I_k - Tk, bk) for zi in z])  # (q, n_z)
    X = np.column_stack([np.linalg.solve(zi * I_c - Ach, bch) for zi in z])  # (nc, n_z)
    M = np.hstack([X.real, X.imag]).T
    rhs = np.hstack([G.real, G.imag]).T
    Cch = np.linalg.lstsq(M, rhs, rcond=None)[0].T  # (q, nc)
    miss = np.linalg.norm(Cch @ X - G) / max(np.linalg.norm(G), 1e-300)
    if not miss <= _CHAIN_MISS:
        raise _NoModalBasis(f"A's repeated eigenvalues ({where} = {c:.6g}, {m} times) give a chain realization "
                            f"that misses the response by {miss:.3g} relative")
    step = 1 if real else 2
    seen = np.flatnonzero(np.any(np.abs(Cch) > 1e-14 * max(np.abs(Cch).max(), 1e-300), axis=0))
    keep = 0 if seen.size == 0 else (seen[-1] // step + 1) * step
    return Ach[:keep, :keep], bch[:keep, None], Cch[:, :keep]


# -- FRF fitting -------------------------------------------------------------------------
class FrfFit(NamedTuple):
    """A fitted model and its weighted relative RMS error against the data."""

    sys: StateSpace
    error: float


def fit_frf(freq_hz, H, *, order: int, dt: float | None = None, weights=None, n_iter: int = 30) -> FrfFit:
    """A state-space model of ``order`` poles (common to all elements) fitted to a measured
    frequency response ``H`` (n_freq,) or (n_outputs, n_inputs, n_freq) at ``freq_hz`` (Hz);
    continuous with ``dt`` None, else discrete with sample time ``dt``.

    Method: vector fitting (Gustavsen and Semlyen, "Rational approximation of frequency
    domain responses by vector fitting", IEEE Trans. Power Delivery 14(3), 1999, 1052-1061),
    a Sanathanan-Koerner iteration (IEEE Trans. Autom. Control 8(1), 1963, 56-58) in a
    partial-fraction basis. With the poles a_k of the last step, one linear least-squares
    problem over all elements at once gives residues of H sigma and of a shared
    sigma = 1 + sum c~_k / (x - a_k) from sum c_k / (x - a_k) + d - H sigma~ = H (x = s or
    z); the zeros of sigma, eig(A - b c~^T), are the next poles, unstable ones reflected
    (s -> -conj(s), z -> 1/conj(z)). The last step fits the residues with the poles fixed.
    Rows are weighted by ``weights`` ((n_freq,) or H's shape, finite and >= 0: a 0 leaves
    a frequency out, but enough must stay in to fit); the default 1/max_ij |H_ij| per
    frequency fits the relative error, as a response over several decades needs. H that is
    zero wherever it is weighted is refused: there is nothing to fit (the error would be 0/0).

    Starting poles: pairs with damping 0.01 at log-spaced frequencies over the data's band.
    The result is in real modal form (states per input column), ``error`` is
    sqrt(sum |w (H_fit - H)|^2 / sum |w H|^2).
    """
    f = np.atleast_1d(_real("freq_hz", freq_hz))
    try:
        Hd = np.asarray(H, dtype=complex)
    except (TypeError, ValueError) as err:
        raise ValueError(f"H must be an array of complex numbers: {err}") from None
    if Hd.ndim == 1:
        Hd = Hd[None, None, :]
    if f.ndim != 1 or Hd.ndim != 3 or Hd.shape[2] != f.size:
        raise ValueError(f"H must have shape (n_freq,) or (n_outputs, n_inputs, n_freq) with n_freq = {f.size}, "
                         f"got {np.shape(H)}")
    if not (np.all(np.isfinite(f)) and np.all(f > 0) and np.all(np.isfinite(Hd))):
        raise ValueError("freq_hz must be positive and finite and H finite")
    if dt is not None:
        dt = _check_dt(dt)
        if np.any(f >= 0.5 / dt):
            raise ValueError(f"freq_hz must stay below the Nyquist frequency {0.5 / dt:g} Hz for dt = {dt:g} s")
    q, p, nf = Hd.shape
    if q == 0 or p == 0:
        raise ValueError(f"H is {q} x {p} x {nf}: a response needs at least one output and one input")
    order = _whole("order", order, 1, 2**31, "poles")
    n_iter = _whole("n_iter", n_iter, 0, 1000, "iterations")
    if weights is None:
        W = (1 / np.maximum(np.abs(Hd).max(axis=(0, 1)), 1e-300))[None, None, :] * np.ones(Hd.shape)
    else:
        w = _real("weights", weights)
        if w.shape not in ((nf,), Hd.shape):
            raise ValueError(f"weights must have shape ({nf},) (one per frequency) or H's {Hd.shape}, got {w.shape}")
        if np.any(w < 0) or not np.all(np.isfinite(w)):
            raise ValueError("weights must be finite and >= 0")
        W = np.broadcast_to(w, Hd.shape)
    seen = np.any((W > 0) & (Hd != 0), axis=(0, 1))
    if not np.any(seen):
        raise ValueError("H is zero at every frequency with a nonzero weight: there is nothing to fit (give the "
                         "measured response, and weights > 0 where it was measured)")
    kept = int(np.sum(np.any(W > 0, axis=(0, 1))))
    if 2 * kept * q * p < q * p * (order + 1) + order:
        raise ValueError(f"{kept} frequencies with a nonzero weight are too few to fit {order} poles; "
                         f"give at least {order + 1}")
    x = np.exp(2j * np.pi * f * dt) if dt else 2j * np.pi * f
    poles = _start_poles(f, int(order), dt)
    Hf, Wf = Hd.reshape(q * p, nf), W.reshape(q * p, nf)
    for _ in range(n_iter):
        new = _relocate(x, Hf, Wf, poles, dt)
        done = new.size == poles.size and np.max(np.abs(new - poles)) <= 1e-12 * np.max(np.abs(new))
        poles = new
        if done:
            break
    R, d = _residues(x, Hf, Wf, poles)
    sys = _modal_ss(poles, R.reshape(-1, q, p), d.reshape(q, p), dt)
    fit = sys.evaluate(x)
    err = float(np.sqrt(np.sum(np.abs(W * (fit - Hd)) ** 2) / np.sum(np.abs(W * Hd) ** 2)))
    return FrfFit(sys, err)


def _start_poles(f: np.ndarray, order: int, dt):
    """order // 2 lightly damped pairs over the band, plus one real pole for an odd order;
    kept as [real..., pairs (positive imaginary part)...]."""
    n_pairs = order // 2
    w = 2 * np.pi * np.geomspace(f.min(), f.max(), n_pairs + 2)[1:-1] if n_pairs else np.empty(0)
    s = list(-0.01 * w + 1j * w)
    if order % 2:
        s = [-2 * np.pi * np.sqrt(f.min() * f.max()) + 0j] + s
    s = np.array(s, dtype=complex)
    return np.exp(s * dt) if dt else s


def _basis(x: np.ndarray, poles: np.ndarray) -> np.ndarray:
    """Real-parameter partial fractions, (n_freq, order): 1/(x - a) for a real pole; for a pair
    1/(x - a) + 1/(x - a*) and j/(x - a) - j/(x - a*)."""
    cols = []
    for a in poles:
        if a.imag == 0:
            cols.append(1 / (x - a.real))
        else:
            u, v = 1 / (x - a), 1 / (x - np.conj(a))
            cols += [u + v, 1j * u - 1j * v]
    return np.column_stack(cols)


def _real_form(poles: np.ndarray):
    blocks, b = [], []
    for a in poles:
        if a.imag == 0:
            blocks.append(np.array([[a.real]]))
            b.append(1.0)
        else:
            blocks.append(np.array([[a.real, a.imag], [-a.imag, a.real]]))
            b += [2.0, 0.0]
    return scipy.linalg.block_diag(*blocks), np.array(b)


def _lstsq(M: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    Mr, rr = np.vstack([M.real, M.imag]), np.concatenate([rhs.real, rhs.imag])
    scale = np.linalg.norm(Mr, axis=0)
    scale[scale == 0] = 1.0
    return np.linalg.lstsq(Mr / scale, rr, rcond=None)[0] / scale


def _relocate(x, Hf, Wf, poles, dt):
    """One pole relocation. The shared sigma is solved element by element (Deschrijver et al.,
    "Macromodeling of multiport systems using a fast implementation of the vector fitting
    method", IEEE Microw. Wireless Compon. Lett. 18(6), 2008): a QR of each element's
    columns [Phi, 1 | -H Phi] leaves rows that involve sigma's residues only."""
    Phi = _basis(x, poles)
    N = Phi.shape[1]
    rows, rhs = [], []
    for h, w in zip(Hf, Wf):
        M = np.column_stack([w[:, None] * Phi, w, -(w * h)[:, None] * Phi])
        Mr = np.vstack([M.real, M.imag])
        r = np.concatenate([(w * h).real, (w * h).imag])
        Q, R = np.linalg.qr(Mr)
        rows.append(R[N + 1:, N + 1:])
        rhs.append((Q.T @ r)[N + 1:])
    ct = _lstsq(np.vstack(rows), np.concatenate(rhs))
    A, b = _real_form(poles)
    z = np.linalg.eigvals(A - np.outer(b, ct))
    if dt:
        z = np.where(np.abs(z) >= 1, 1 / np.conj(z), z)
    else:
        z = np.where(z.real > 0, -np.conj(z), z)
    real = np.sort(z[np.abs(z.imag) <= 1e-12 * np.abs(z)].real)
    pairs = z[z.imag > 1e-12 * np.abs(z)]
    return np.concatenate([real.astype(complex), pairs[np.argsort(np.abs(pairs))]])


def _residues(x, Hf, Wf, poles):
    Phi = np.column_stack([_basis(x, poles), np.ones_like(x)])
    sol = np.array([_lstsq(Wf[e][:, None] * Phi, Wf[e] * Hf[e]) for e in range(Hf.shape[0])])
    return sol[:, :-1].T, sol[:, -1]


def _modal_ss(poles, R, d, dt) -> StateSpace:
    """Real modal realization, one copy of the poles per input: for a pair with residue
    c' + j c'', A = [[s, w], [-w, s]], B = [1, 0]^T, C = [2 c', 2 c'']."""
    A1, _ = _real_form(poles)
    N, q, p = R.shape
    b1 = np.zeros((N, 1))
    k = 0
    for a in poles:
        b1[k, 0] = 1.0
        k += 1 if a.imag == 0 else 2
    # the residue parameters of a pair are (c', c''): the C entries are 2 c', 2 c''
    gainC = np.array([1.0 if a.imag == 0 else 2.0 for a in poles for _ in range(1 if a.imag == 0 else 2)])
    A = np.kron(np.eye(p), A1)
    B = np.kron(np.eye(p), b1)
    C = np.hstack([(R[:, :, j] * gainC[:, None]).T for j in range(p)])
    return StateSpace(A, B, C, d, dt or 0.0, "direct" if dt else None)
