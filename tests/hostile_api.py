"""Hostile input for the Python API: plant forms, design parameters, the core's Lanes and
Excitation, simulate, sweeps, model and plant files.

Each case is a short snippet of Python run in a child process (``python hostile_api.py
--child``) under an address-space limit (RLIMIT_AS); the parent gives each case a time
limit and classifies how it ended:

- clean: refused by one exception of the expected kind (ValueError and hardmount's own
  errors, which derive from it; TypeError where a case says so) raised by hardmount (its last
  frame is in the package or is the case's own call into the core), with a one-line message
  holding the words the case names;
- ok: valid input accepted, and the case's check of the result holds;
- traceback: any other exception, or a multi-line message;
- crash: the child died by a signal (an abort, a segfault);
- timeout: no answer within the time limit;
- memory: MemoryError, or the child died allocating past the address-space limit;
- wrong: accepted where it should have been refused, refused for another reason than the
  case names, refused where it should have been accepted, or a result whose check fails
  (a result that hides a fault).

Cases run one after another in one child; a case that could hang or allocate without bound
runs in a child of its own (``alone``). When a child dies or hangs, the case it was running
gets the class and the others go on in a new child. ``KNOWN`` lists the cases that are not
clean or ok yet, with the reason; the tests (tests/test_hostile_api.py) require exactly those.

This file lives in the source tree's tests/, not in the installed package; ``hardmount
reproduce`` runs it when it finds it (hardmount.reproduce.reliability).
"""
from __future__ import annotations

import json
import os
import resource
import select
import subprocess
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass

CLASSES = ("clean", "ok", "traceback", "crash", "timeout", "memory", "wrong")
TIMEOUT_S = 20.0  # per case
AS_LIMIT = 2 << 30  # bytes of address space a child may map
_MARK = "@@hostile-api "


@dataclass(frozen=True)
class Case:
    name: str
    code: str  # statements run in the child with PRELUDE's names
    check: str = ""  # accepted cases: an expression that must be true afterwards
    says: str = ""  # refused cases: words the one-line message must hold
    kind: str = "ValueError"  # refused cases: the exception type expected (its subclasses count)
    alone: bool = False  # could hang or allocate without bound: a child of its own

    @property
    def accept(self) -> bool:
        return bool(self.check)


def refuse(name, code, says="", kind="ValueError", alone=False) -> Case:
    return Case(name, code, says=says, kind=kind, alone=alone)


def ok(name, code, check, alone=False) -> Case:
    return Case(name, code, check=check, alone=alone)


# Names every case sees. Fixtures are built on first use, once per child.
PRELUDE = '''
import functools
import numpy as np
import hardmount as hm
from hardmount import _core
from hardmount.sweep import make_cases, perturbed_plant, run_sweep
from hardmount.selftuning.general import design_general, MAX_DESIGN_DELAY
try:
    import control
except ImportError:  # python-control is optional: run_corpus leaves its cases out
    control = None

FS = 2000.0
DT = 1 / FS
SMALL = hm.MechanicalModel([[2.0]], [[8.0]], [[4e4]], [[8.0]], [[4e4]], [[1.0]])

def tf(delay=2, **kw):
    return hm.discrete_tf([1.0, 0.3], [1.0, -0.5], dt=DT, delay=delay, **kw)

@functools.lru_cache(None)
def paper_small():
    return hm.design_self_tuning(SMALL, n=2, feedback=None)

@functools.lru_cache(None)
def general():
    """A design for a P2hat given as a transfer function, and its plant [a0; u] -> a1."""
    d = hm.design(tf(), fs=FS, update="fxlms", basis=hm.TappedDelay(taps=4))
    plant = hm.discrete_tf_matrix([[[0.5, 0.2], [1.0, 0.3]]], [[[1.0, -0.6], [1.0, -0.5]]], dt=DT, delay=[[0, 2]])
    return d, plant

@functools.lru_cache(None)
def controller():
    from hardmount.export import controller_bytes
    return _core.controller_from_bytes(controller_bytes(paper_small()))

@functools.lru_cache(None)
def plant_abcd():
    from hardmount.selftuning.design import discrete_plant
    d = paper_small()
    P = discrete_plant(SMALL, d.fs, d.method)
    return {k: np.asarray(getattr(P, k), dtype=float) for k in "ABCD"}

def lanes(k=2, seeds=None, **changes):
    """Lanes of K copies of the small plant (zero-stride views); changes replace plant_* arrays."""
    p = plant_abcd()
    st = lambda n: np.broadcast_to(p[n], (k,) + p[n].shape)
    kw = dict(plant_a=st("A"), plant_b=st("B"), plant_c=st("C"), plant_d=st("D"))
    kw.update(changes)
    return _core.Lanes(controller=controller(), seeds=list(range(k)) if seeds is None else seeds, **kw)

def frf1(n=40):
    f = np.geomspace(1.0, 100.0, n)
    return f, 1.0 / (1.0 + 2j * np.pi * f / 20.0)

def write(name, text):
    path = TMP / name
    path.write_bytes(text) if isinstance(text, bytes) else path.write_text(text)
    return path

GOOD_PLANT = "b = [[[0.1], [1.0, 0.2]]]\\na = [[[1.0, -0.5], [1.0, -0.5]]]\\ndt = 0.0005\\nn_ref = 1\\n"
'''

_TF = "hm.discrete_tf([1.0], [1.0, -0.5], dt=DT"
_DG = "design_general(tf(), update='fxlms', fs=FS"
_TD = "basis=hm.TappedDelay(taps=4)"

CASES = [
    # -- discrete transfer functions ------------------------------------------------------
    refuse("tf-a0-zero", "hm.discrete_tf([1.0], [0.0, 1.0], dt=DT)", "a[0] must be nonzero"),
    refuse("tf-dt-zero", f"{_TF.replace('dt=DT', 'dt=0.0')})", "positive sample time"),
    refuse("tf-dt-negative", f"{_TF.replace('dt=DT', 'dt=-1e-3')})", "positive sample time"),
    refuse("tf-dt-nan", "hm.discrete_tf([1.0], [1.0, -0.5], dt=float('nan'))", "sample time"),
    refuse("tf-dt-inf", "hm.discrete_tf([1.0], [1.0, -0.5], dt=float('inf'))", "sample time"),
    refuse("tf-dt-string", "hm.discrete_tf([1.0], [1.0, -0.5], dt='fast')", "sample time"),
    refuse("tf-dt-none", f"{_TF.replace('dt=DT', 'dt=None')})", "sample time"),
    refuse("tf-dt-true", f"{_TF.replace('dt=DT', 'dt=True')})", "sample time"),
    refuse("tf-delay-fraction", f"{_TF}, delay=1.5)", "whole number of samples"),
    refuse("tf-delay-negative", f"{_TF}, delay=-1)", "whole number of samples >= 0, got -1"),
    refuse("tf-delay-1e9", f"{_TF}, delay=10**9)", "above the limit of 65536"),
    refuse("tf-delay-2^64", f"{_TF}, delay=2**64)", "whole number of samples >= 0"),
    refuse("tf-delay-inf", f"{_TF}, delay=float('inf'))", "whole number of samples >= 0, got inf"),
    refuse("tf-delay-nan", f"{_TF}, delay=float('nan'))", "whole number of samples"),
    refuse("tf-delay-complex", f"{_TF}, delay=2 + 1j)", "whole number of samples"),
    refuse("tf-delay-string", f"{_TF}, delay='3')", "whole number of samples"),
    refuse("tf-leading-zeros-past-limit", "hm.discrete_tf(np.r_[np.zeros(9), 1.0], [1.0], dt=DT, delay=hm.MAX_LAG - 6)",
           "plus b's 9 leading zeros"),
    refuse("tf-b-complex", "hm.discrete_tf(np.array([1.0 + 0.5j]), [1.0, -0.5], dt=DT)", "complex entries"),
    refuse("tf-b-nan", "hm.discrete_tf([1.0, np.nan], [1.0, -0.5], dt=DT)", "b"),
    refuse("tf-a-inf", "hm.discrete_tf([1.0], [1.0, np.inf], dt=DT)", "a"),
    refuse("tf-b-empty", "hm.discrete_tf([], [1.0, -0.5], dt=DT)", "b"),
    refuse("tf-a-empty", "hm.discrete_tf([1.0], [], dt=DT)", "a"),
    refuse("tf-b-2d", "hm.discrete_tf([[1.0, 2.0], [3.0, 4.0]], [1.0, -0.5], dt=DT)", "b"),
    refuse("tf-b-strings", "hm.discrete_tf(['x'], [1.0, -0.5], dt=DT)", "b"),
    refuse("tf-a-object", "hm.discrete_tf([1.0], [1.0, None], dt=DT)", "a"),
    refuse("tf-names-count", f"{_TF}, input_names=['u', 'v'])", "names"),
    refuse("tf-a-1e5-coefficients", "hm.discrete_tf([1.0], np.r_[1.0, np.zeros(10**5), 0.5], dt=DT)",
           "more than the limit of 4096", alone=True),
    ok("tf-delay-max-lag", f"G = {_TF}, delay=hm.MAX_LAG)", "G.delay[0, 0] == hm.MAX_LAG"),
    ok("tf-scalars", "G = hm.discrete_tf(2.0, 4.0, dt=DT)",
       "G.freqresp(np.array([1.0, 10.0])).shape == (1, 1, 2) and np.allclose(G.dcgain(), 0.5)"),
    ok("tf-a0-not-one", "G = hm.discrete_tf([2.0], [2.0, -1.0], dt=DT)", "np.isclose(G.dcgain()[0, 0], 2.0)"),
    ok("tf-leading-zeros-are-delay", f"G = hm.discrete_tf([0.0, 0.0, 1.0], [1.0, -0.5], dt=DT, delay=1)",
       "G.delay[0, 0] == 3"),
    # -- matrices of transfer functions ---------------------------------------------------
    refuse("tfm-delay-shape", "hm.discrete_tf_matrix([[[1.0], [1.0]], [[1.0], [1.0]]], [[[1.0], [1.0]], [[1.0], "
           "[1.0]]], dt=DT, delay=[1, 2])", "2 x 2 matrix"),
    refuse("tfm-names-count", "hm.discrete_tf_matrix([[[1.0], [1.0]]], [[[1.0], [1.0]]], dt=DT, input_names=['u'])",
           "2 names"),
    refuse("tfm-empty", "hm.discrete_tf_matrix([[]], [[]], dt=DT)", "at least one input"),
    refuse("tfm-ragged", "hm.discrete_tf_matrix([[[1.0], [1.0]], [[1.0]]], [[[1.0], [1.0]], [[1.0]]], dt=DT)", ""),
    refuse("tfm-shapes-differ", "hm.discrete_tf_matrix([[[1.0], [1.0]]], [[[1.0]]], dt=DT)", ""),
    refuse("tfm-a-complex", "hm.discrete_tf_matrix([[[1.0], [1.0]]], [[[1.0], [1.0, 0.2j]]], dt=DT)",
           "a[0][1] has complex entries"),
    refuse("tfm-delay-negative", "hm.discrete_tf_matrix([[[1.0]]], [[[1.0, -0.5]]], dt=DT, delay=[[-1]])",
           "delay[0][0] must be a whole number"),
    refuse("tfm-delay-1e9", "hm.discrete_tf_matrix([[[1.0]]], [[[1.0, -0.5]]], dt=DT, delay=[[10**9]])",
           "above the limit of 65536"),
    refuse("tfm-not-nested", "hm.discrete_tf_matrix([1.0, 2.0], [1.0, 0.5], dt=DT)", ""),
    ok("tfm-1x1-is-tf", f"G = hm.discrete_tf_matrix([[[1.0]]], [[[1.0, -0.5]]], dt=DT, delay=[[3]]); "
       f"H = {_TF}, delay=3)", "np.allclose(G.freqresp(np.array([5.0, 50.0])), H.freqresp(np.array([5.0, 50.0])))"),
    # -- state space and python-control systems -------------------------------------------
    refuse("ss-from-ndarray", "hm.as_state_space(np.eye(2))", "cannot make a state-space plant from a ndarray",
           kind="TypeError"),
    refuse("ss-from-string", "hm.as_state_space('not a system')", "cannot make a state-space plant", kind="TypeError"),
    refuse("ss-from-none", "hm.as_state_space(None)", "cannot make a state-space plant", kind="TypeError"),
    refuse("ss-control-dt-true", "hm.as_state_space(control.tf([1.0], [1.0, -0.5], True))", "dt=True"),
    refuse("ss-control-dt-none", "hm.as_state_space(control.ss(-1.0, 1.0, 1.0, 0.0, None))", "no timebase (dt=None)"),
    refuse("ss-control-improper", "hm.as_state_space(control.tf([1.0, 0.0, 0.0], [1.0, -0.5], DT))", "improper"),
    refuse("ss-control-dt-true-negative-dt", "hm.as_state_space(control.tf([1.0], [1.0, -0.5], True), dt=-1.0)", "dt"),
    refuse("ss-control-dt-true-nan-dt", "hm.as_state_space(control.tf([1.0], [1.0, -0.5], True), dt=float('nan'))",
           "dt"),
    refuse("ss-control-nan-A", "hm.as_state_space(control.ss([[np.nan]], [[1.0]], [[1.0]], [[0.0]]))", "non-finite"),
    refuse("ss-complex-A", "hm.StateSpace(np.array([[-1 + 1j]]), [[1.0]], [[1.0]], [[0.0]])", "A has complex entries"),
    refuse("ss-dt-true", "hm.StateSpace(-1.0, 1.0, 1.0, 0.0, dt=True)", "dt must be 0"),
    refuse("ss-nan", "hm.StateSpace([[np.nan]], [[1]], [[1]], [[0]])", "non-finite"),
    refuse("ss-B-rows", "hm.StateSpace(np.eye(2), np.ones((3, 1)), np.ones((1, 2)), [[0]])", "B must have shape (2, *)"),
    refuse("ss-method", "hm.StateSpace([[0.5]], [[1]], [[1]], [[0]], dt=1.0, method='tustin')", "method must be"),
    refuse("ss-dt-negative", "hm.StateSpace([[0.5]], [[1]], [[1]], [[0]], dt=-1.0, method='zoh')", "dt must be"),
    refuse("ss-strings", "hm.StateSpace([['a']], [[1]], [[1]], [[0]])", "A"),
    ok("ss-scalars-are-1x1", "S = hm.StateSpace(-2.0, 1.0, 3.0, 0.5)",
       "(S.n_states, S.n_inputs, S.n_outputs) == (1, 1, 1) and np.isclose(S.dcgain()[0, 0], 2.0)"),
    ok("ss-control-dt-true-with-dt", "S = hm.as_state_space(control.tf([1.0], [1.0, 0.5], True), dt=0.5)",
       "S.dt == 0.5 and np.allclose(S.poles(), [-0.5])"),
    ok("ss-control-dt-1-is-discrete", "S = hm.as_state_space(control.tf([1.0], [1.0, 0.5], 1))",
       "S.dt == 1.0 and S.is_discrete and np.allclose(S.poles(), [-0.5])"),
    ok("ss-passes-through", "P = hm.StateSpace(-1.0, 1.0, 1.0, 0.0); S = hm.as_state_space(P)", "S is P"),
    # -- modal forms ----------------------------------------------------------------------
    refuse("lagged-control-dt-true", "hm.to_lagged_modal(control.tf([1.0], [1.0, 0.5], True))", "dt=True"),
    refuse("lagged-unstable", "hm.to_lagged_modal(hm.discrete_tf([1.0], [1.0, -1.5], dt=DT))", "unit circle"),
    refuse("lagged-ndarray", "hm.to_lagged_modal(np.eye(2))", "cannot make", kind="TypeError"),
    refuse("modal-unstable", "hm.to_modal(hm.StateSpace([[1.2]], [[1.0]], [[1.0]], [[0.0]], DT, 'direct'))",
           "needs a stable system"),
    refuse("modal-continuous-unstable", "hm.to_modal(hm.StateSpace([[1.0]], [[1.0]], [[1.0]], [[0.0]]))",
           "closed right half-plane"),
    ok("lagged-keeps-max-lag", f"L = hm.to_lagged_modal({_TF}, delay=hm.MAX_LAG))", "L.dt == DT"),
    ok("lagged-control-dt-true-with-dt", "L = hm.to_lagged_modal(control.tf([1.0], [1.0, 0.5], True), dt=0.5)",
       "L.dt == 0.5"),
    ok("modal-delay-chain", f"S = {_TF}, delay=3).to_state_space(); M = hm.to_modal(S)",
       "np.allclose(M.freqresp(np.array([10.0, 300.0])), S.freqresp(np.array([10.0, 300.0])))"),
    # -- fitting a frequency response -----------------------------------------------------
    refuse("fit-H-shape", "f, H = frf1(); hm.fit_frf(f, H[:-1], order=2)", "H must have shape (n_freq,) or"),
    refuse("fit-above-nyquist", "f = np.linspace(1.0, 100.0, 50); hm.fit_frf(f, np.ones(50), order=2, dt=0.01)",
           "below the Nyquist frequency 50 Hz"),
    refuse("fit-order-zero", "f, H = frf1(); hm.fit_frf(f, H, order=0)", "order must be a positive whole number"),
    refuse("fit-order-fraction", "f, H = frf1(); hm.fit_frf(f, H, order=1.5)", "order must be a positive whole"),
    refuse("fit-order-negative", "f, H = frf1(); hm.fit_frf(f, H, order=-2)", "order must be a positive whole"),
    refuse("fit-order-nan", "f, H = frf1(); hm.fit_frf(f, H, order=float('nan'))", "order must be a positive whole"),
    refuse("fit-order-1e9", "f, H = frf1(); hm.fit_frf(f, H, order=10**9)", "", alone=True),
    refuse("fit-order-string", "f, H = frf1(); hm.fit_frf(f, H, order='4')", "order must be a positive whole"),
    refuse("fit-too-few", "f, H = frf1(); hm.fit_frf(f[:3], H[:3], order=6)", "too few to fit"),
    refuse("fit-H-zero", "f, H = frf1(); hm.fit_frf(f, 0 * H, order=4)", "there is nothing to fit"),
    refuse("fit-H-nan", "f, H = frf1(); H[3] = np.nan; hm.fit_frf(f, H, order=2)", "H"),
    refuse("fit-H-inf", "f, H = frf1(); H[3] = np.inf; hm.fit_frf(f, H, order=2)", "H"),
    refuse("fit-f-nan", "f, H = frf1(); f[5] = np.nan; hm.fit_frf(f, H, order=2)", "freq"),
    refuse("fit-f-negative", "f, H = frf1(); hm.fit_frf(-f, H, order=2)", "freq"),
    refuse("fit-f-2d", "f, H = frf1(); hm.fit_frf(np.stack([f, f]), H, order=2)", ""),
    refuse("fit-weights-negative", "f, H = frf1(); hm.fit_frf(f, H, order=4, weights=-np.ones(f.size))",
           "weights must be finite and >= 0"),
    refuse("fit-weights-nan", "f, H = frf1(); hm.fit_frf(f, H, order=4, weights=np.full(f.size, np.nan))",
           "weights must be finite"),
    refuse("fit-weights-short", "f, H = frf1(); hm.fit_frf(f, H, order=4, weights=np.ones(7))",
           "weights must have shape (40,)"),
    refuse("fit-dt-zero", "f, H = frf1(); hm.fit_frf(f, H, order=2, dt=0.0)", "dt"),
    refuse("fit-dt-negative", "f, H = frf1(); hm.fit_frf(f, H, order=2, dt=-1e-3)", "dt"),
    ok("fit-n-iter-zero", "f, H = frf1(); fit = hm.fit_frf(f, H, order=1, n_iter=0)",
       "np.isfinite(fit.error) and fit.sys.n_states == 1"),
    refuse("fit-n-iter-1e9", "f, H = frf1(); hm.fit_frf(f, H + 0.01 * np.cos(7 * f), order=3, n_iter=10**9)",
           "n_iter", alone=True),
    ok("fit-exact-order", "f, H = frf1(); fit = hm.fit_frf(f, H, order=1)",
       "fit.error < 1e-8 and np.allclose(fit.sys.poles(), [-20.0])"),
    # -- design parameters ----------------------------------------------------------------
    refuse("design-delay-400", f"hm.design(tf(400), fs=FS)", "p2hat's delay of 400 samples is above the limit"),
    refuse("design-n-1e6", "hm.design(tf(), fs=FS, n=10**6)", "n = 1000000 lags"),
    refuse("design-n-fraction", f"{_DG}, n=2.5)", "n must be a positive whole number of lags"),
    refuse("design-n-zero", f"{_DG}, n=0)", "n must be a positive whole number"),
    refuse("design-n-negative", f"{_DG}, n=-3)", "n must be a positive whole number"),
    refuse("design-fs-nan", "hm.design(tf(), fs=float('nan'))", "fs must be the sample rate in Hz"),
    refuse("design-fs-zero", "hm.design(SMALL, fs=0.0)", "fs"),
    refuse("design-fs-negative", "hm.design(tf(), fs=-FS)", "fs must be the sample rate in Hz"),
    refuse("design-fs-inf", "hm.design(tf(), fs=float('inf'))", "fs must be the sample rate in Hz"),
    refuse("design-fs-string", "hm.design(tf(), fs='2000')", "fs must be the sample rate in Hz"),
    refuse("design-fs-differs", f"design_general(tf().to_state_space(), update='fxlms', fs=FS / 2, {_TD})",
           "1/fs"),
    refuse("design-fir-taps-fraction", f"{_DG}, basis=hm.TappedDelay(taps=4.5))",
           "TappedDelay taps (entry fir_taps) must be a whole number, got 4.5"),
    refuse("design-fir-taps-1e9", f"{_DG}, basis=hm.TappedDelay(taps=10**9))", "above the limit of 1024"),
    refuse("design-fir-taps-zero", f"{_DG}, basis=hm.TappedDelay(taps=0))", "fir_taps must be a positive"),
    refuse("design-fir-taps-missing", "hm.design(tf(), fs=FS, basis='tapped_delay')", "needs fir_taps"),
    refuse("design-laguerre-order-fraction", f"{_DG}, basis=hm.Laguerre(pole=0.5, order=3.5))",
           "Laguerre order (entry laguerre_order) must be a whole"),
    refuse("design-laguerre-order-1e9", f"{_DG}, basis=hm.Laguerre(pole=0.5, order=10**9))",
           "above the limit"),
    refuse("design-laguerre-pole-complex", f"{_DG}, basis=hm.Laguerre(pole=0.5 + 0.1j, order=3))",
           "Laguerre pole (entry laguerre_pole) must be a real number"),
    refuse("design-laguerre-pole-nan", f"{_DG}, basis=hm.Laguerre(pole=float('nan'), order=3))",
           "laguerre_pole"),
    refuse("design-laguerre-pole-one", f"{_DG}, basis=hm.Laguerre(pole=1.0, order=3))",
           "laguerre_pole"),
    refuse("design-laguerre-pole-two", f"{_DG}, basis=hm.Laguerre(pole=2.0, order=3))",
           "laguerre_pole"),
    refuse("design-kautz-600-pairs", f"{_DG}, basis=hm.Kautz(poles=np.ones((600, 2))))",
           "kautz_poles has 600 pairs, 1200 regressors"),
    refuse("design-kautz-shape", f"{_DG}, basis=hm.Kautz(poles=[0.5, 0.2, 0.1]))",
           "kautz_poles must be rows [s, w]"),
    refuse("design-kautz-nan", f"{_DG}, basis=hm.Kautz(poles=[[np.nan, 1.0]]))", "kautz_poles"),
    refuse("design-kautz-unstable", f"{_DG}, basis=hm.Kautz(poles=[[1.0, 10.0]]))", "kautz_poles"),
    refuse("design-mu-bar-zero", f"{_DG}, {_TD}, mu_bar=0.0)", "mu_bar"),
    refuse("design-mu-bar-two", f"{_DG}, {_TD}, mu_bar=2.0)", "mu_bar"),
    refuse("design-mu-bar-nan", f"{_DG}, {_TD}, mu_bar=float('nan'))", "mu_bar"),
    refuse("design-mu-bar-1e300", "hm.design(SMALL, n=2, mu_bar=1e300)", "mu_bar"),
    refuse("design-n-ref-fraction", f"{_DG}, {_TD}, n_ref=1.5)", "n_ref must be a positive whole number"),
    ok("design-n-ref-beyond-sensors", f"d = hm.design(hm.StateSpace(0.5 * np.eye(2), *(np.eye(2),) * 3, dt=DT, "
       f"method='direct'), fs=FS, {_TD}, n_ref=5)", "d.n_ref == 5 and d.n_weights == 5 * 4 * 2"),
    refuse("design-algorithm", "hm.design(tf(), fs=FS, update='lms')", "update must be one of"),
    refuse("design-basis", "hm.design(tf(), fs=FS, basis='wavelet')", "basis"),
    refuse("design-update", f"design_general(tf(), update='lms', fs=FS)", "update must be one of"),
    refuse("design-a-hz-zero", f"{_DG}, a_hz=0.0)", "a_hz"),
    refuse("design-a-hz-nan", f"{_DG}, a_hz=float('nan'))", "a_hz"),
    refuse("design-a-hz-past-nyquist", f"{_DG}, a_hz=FS)", "below the Nyquist frequency 1000 Hz"),
    refuse("design-rls-forgetting-zero", f"hm.design(tf(), fs=FS, update=hm.Mfxrls(rls_forgetting=0.0), {_TD})",
           "rls_forgetting"),
    refuse("design-rls-forgetting-above-one", f"hm.design(tf(), fs=FS, update=hm.Mfxrls("
           f"rls_forgetting=1.5), {_TD})", "rls_forgetting"),
    refuse("design-rls-p0-negative", f"hm.design(tf(), fs=FS, update=hm.Mfxrls(rls_p0=-1.0), {_TD})", "rls_p0"),
    refuse("design-continuous-no-fs", "hm.design(hm.StateSpace(-10.0, 1.0, 1.0, 1.0))", "needs fs="),
    refuse("design-control-dt-true-no-fs", "hm.design(control.tf([1.0], [1.0, 0.5], True), update='fxlms', "
           f"{_TD})", "dt=True"),
    refuse("design-ndarray", "hm.design(np.eye(2), fs=FS)", "cannot make", kind="TypeError"),
    refuse("design-paper-n-1e6", "hm.design(SMALL, n=10**6)", "n = 1000000 lags"),
    refuse("design-method", "hm.design(SMALL, n=2, method='tustin')", "method"),
    ok("design-max-design-delay", f"d = design_general(tf(MAX_DESIGN_DELAY), update='fxlms', fs=FS, {_TD})",
       "d.check_frequency() <= 1e-8"),
    ok("design-control-dt-true-with-fs", f"d = design_general(control.tf([1.0, 0.3], [1.0, -0.5, 0.0], True), "
       f"update='fxlms', fs=FS, {_TD})", "d.p2hat.dt == DT and d.fs == FS"),
    ok("design-control-dt-1", f"d = hm.design(control.ss(control.tf([1.0], [1.0, 0.5], 1)), update='fxlms', {_TD})",
       "d.fs == 1.0 and np.allclose(d.p2hat.poles(), [-0.5])"),
    # -- the core's Lanes and Excitation --------------------------------------------------
    refuse("lanes-run-negative", "lanes().run(-1)", "n_samples must be an integer from 0 to 2**64 - 1, got -1"),
    refuse("lanes-run-2^64", "lanes().run(2**64)", "n_samples must be an integer from 0 to 2**64 - 1"),
    refuse("lanes-run-1e9", "lanes().run(10**9)", "more than the limit of"),
    refuse("lanes-run-float", "lanes().run(64.5)", "n_samples"),
    refuse("lanes-decimate-huge", "lanes().run(64, decimate=2**40)", "decimate is 1099511627776"),
    refuse("lanes-decimate-negative", "lanes().run(64, decimate=-1)", "decimate must be an integer from 0"),
    refuse("lanes-1e6", "lanes(10**6)", "is 1000000, more than the limit of"),
    refuse("lanes-seed-negative", "lanes(2, seeds=[3, -1])", "seeds[1] must be an integer from 0 to 2**64 - 1"),
    refuse("lanes-seed-2^64", "lanes(2, seeds=[3, 2**64])", "seeds[1] must be an integer"),
    refuse("lanes-seeds-count", "lanes(2, seeds=[3])", "seeds"),
    refuse("lanes-form-unknown", "lanes(2, form='simd')", 'unknown lanes form; this build knows "vector", "per_lane"'),
    refuse("lanes-form-int", "lanes(2, form=1)", "is not an instance of 'str'", kind="TypeError"),
    refuse("lanes-zero", "lanes(0)", ""),
    refuse("lanes-plant-counts-differ", "p = plant_abcd(); lanes(2, plant_b=np.stack([p['B']] * 3))", ""),
    refuse("lanes-plant-nan", "p = plant_abcd(); A = np.stack([p['A']] * 2); A[1, 0, 0] = np.nan; lanes(2, plant_a=A)",
           ""),
    refuse("lanes-plant-unstable", "p = plant_abcd(); A = np.stack([p['A']] * 2); A[1] *= 3.0; lanes(2, plant_a=A)",
           "a pole on or outside the unit circle"),
    refuse("lanes-plant-wrong-width", "p = plant_abcd(); lanes(2, plant_b=np.stack([p['B'][:, :1]] * 2), "
           "plant_d=np.stack([p['D'][:, :1]] * 2))", ""),
    refuse("lanes-sigma-negative", "p = plant_abcd(); _core.Lanes(controller=controller(), plant_a=p['A'][None], "
           "plant_b=p['B'][None], plant_c=p['C'][None], plant_d=p['D'][None], seeds=[0], sigma_a0=-1.0)", "sigma"),
    refuse("excitation-1e10", "_core.Excitation(n_channels=6).next(10**10)", "n_samples is 10000000000"),
    refuse("excitation-values", "_core.Excitation(n_channels=64).next(2**24)", "Limits::max_values"),
    refuse("excitation-channels-1e10", "_core.Excitation(n_channels=10**10)", "n_channels is 10000000000"),
    refuse("excitation-channels-zero", "_core.Excitation(n_channels=0)", "n_channels"),
    refuse("excitation-channels-negative", "_core.Excitation(n_channels=-1)", "n_channels"),
    refuse("excitation-stream", "_core.Excitation(n_channels=1, stream=2**32)", "stream is 4294967296"),
    refuse("excitation-seed-negative", "_core.Excitation(n_channels=1, seed=-5)", "seed must be an integer from 0"),
    refuse("excitation-sigma-nan", "_core.Excitation(n_channels=1, sigma=float('nan'))", "sigma"),
    refuse("excitation-sigma-negative", "_core.Excitation(n_channels=1, sigma=-1.0)", "sigma"),
    refuse("excitation-sos-shape", "_core.Excitation(n_channels=1, shape_sos=np.ones((2, 5)))", "shape_sos"),
    refuse("excitation-sos-nan", "_core.Excitation(n_channels=1, shape_sos=np.full((1, 6), np.nan))", "not finite"),
    refuse("excitation-next-negative", "_core.Excitation(n_channels=1).next(-1)", "n_samples"),
    ok("excitation-next-zero", "x = _core.Excitation(n_channels=3).next(0)", "x.shape == (3, 0)"),
    ok("excitation-chunks-concatenate", "a = _core.Excitation(n_channels=2, seed=7); b = _core.Excitation("
       "n_channels=2, seed=7); x = np.hstack([a.next(5), a.next(11)])", "np.array_equal(x, b.next(16))"),
    ok("lanes-run-zero", "out = lanes().run(0)", "np.shape(out['J']) == (2, 0)"),
    ok("lanes-decimate-zero", "out = lanes().run(128, decimate=0)", "np.shape(out['J']) == (2, 128)"),
    # -- simulate -------------------------------------------------------------------------
    refuse("simulate-duration-zero", "d, P = general(); hm.simulate(d, 0.0, plant=P)", "duration_s must be positive"),
    refuse("simulate-duration-negative", "d, P = general(); hm.simulate(d, -1.0, plant=P)", "duration_s must be"),
    refuse("simulate-duration-nan", "d, P = general(); hm.simulate(d, float('nan'), plant=P)", "duration_s must be"),
    refuse("simulate-duration-inf", "d, P = general(); hm.simulate(d, float('inf'), plant=P)", "duration_s must be"),
    refuse("simulate-duration-1e12", "d, P = general(); hm.simulate(d, 1e12, plant=P)", "MAX_SAMPLES"),
    refuse("simulate-duration-string", "d, P = general(); hm.simulate(d, '10', plant=P)", "duration_s"),
    refuse("simulate-decimate-zero", "d, P = general(); hm.simulate(d, 0.1, plant=P, decimate=0)",
           "decimate must be a positive integer"),
    refuse("simulate-decimate-fraction", "d, P = general(); hm.simulate(d, 0.1, plant=P, decimate=2.5)",
           "decimate must be a positive integer"),
    refuse("simulate-no-plant", "d, P = general(); hm.simulate(d, 0.1)", "give plant="),
    refuse("simulate-plant-dt-differs", "d, P = general(); hm.simulate(d, 0.1, plant=hm.discrete_tf_matrix("
           "[[[0.5], [1.0]]], [[[1.0, -0.6], [1.0, -0.5]]], dt=2 * DT))", "the plant is discrete with dt = 0.001 s"),
    refuse("simulate-plant-unstable", "d, P = general(); hm.simulate(d, 0.1, plant=hm.discrete_tf_matrix("
           "[[[0.5], [1.0]]], [[[1.0, -0.6], [1.0, -1.1]]], dt=DT))", "poles on or outside the unit circle"),
    refuse("simulate-plant-sizes-differ", "d, P = general(); hm.simulate(d, 0.1, plant=hm.discrete_tf("
           "[1.0], [1.0, -0.5], dt=DT))", ""),
    refuse("simulate-plant-gain-1e300", "d, P = general(); r = hm.simulate(d, 0.5, plant=hm.discrete_tf_matrix("
           "[[[0.5e300], [1e300]]], [[[1.0, -0.6], [1.0, -0.5]]], dt=DT, delay=[[0, 2]])); r.a1_attenuation_db",
           "nothing is judged from this run"),
    refuse("simulate-w0-length", "d, P = general(); hm.simulate(d, 0.1, plant=P, w0=np.zeros(d.n_weights + 1))", "w0"),
    refuse("simulate-w0-nan", "d, P = general(); hm.simulate(d, 0.1, plant=P, w0=np.full(d.n_weights, np.nan))", "w0"),
    refuse("simulate-seed-negative", "d, P = general(); hm.simulate(d, 0.1, plant=P, seed=-1)", "seed"),
    refuse("simulate-sigma-nan", "d, P = general(); hm.simulate(d, 0.1, plant=P, sigma_a0=float('nan'))", "sigma_a0"),
    refuse("simulate-sigma-negative", "d, P = general(); hm.simulate(d, 0.1, plant=P, sigma_a0=-1.0)", "sigma_a0"),
    refuse("simulate-chunk-zero", "d, P = general(); hm.simulate(d, 0.1, plant=P, chunk_s=0.0)", "chunk_s"),
    refuse("simulate-chunk-nan", "d, P = general(); hm.simulate(d, 0.1, plant=P, chunk_s=float('nan'))", "chunk_s"),
    ok("simulate-short", "d, P = general(); r = hm.simulate(d, 0.2, plant=P, decimate=16)",
       "r.w_final.size == d.n_weights and np.all(np.isfinite(r.J))"),
    ok("simulate-paper-small", "r = hm.simulate(paper_small(), 0.2, decimate=16)", "np.all(np.isfinite(r.J))"),
    # -- sweeps ---------------------------------------------------------------------------
    refuse("sweep-n-cases-zero", "make_cases(0, model=SMALL, n=2)", "n_cases must be a positive whole number"),
    refuse("sweep-n-cases-fraction", "make_cases(1.5, model=SMALL, n=2)", "n_cases must be a positive whole number"),
    refuse("sweep-n-cases-1e9", "make_cases(10**9, model=SMALL, n=2)", "above the limit of 100000", alone=True),
    refuse("sweep-rel-one", "make_cases(2, model=SMALL, n=2, rel=1.0)", "rel"),
    refuse("sweep-rel-negative", "make_cases(2, model=SMALL, n=2, rel=-0.1)", "rel"),
    refuse("sweep-rel-nan", "make_cases(2, model=SMALL, n=2, rel=float('nan'))", "rel"),
    refuse("sweep-duration-zero", "make_cases(2, model=SMALL, n=2, duration_s=0.0)", "duration_s"),
    refuse("sweep-mu-bar-two", "make_cases(2, model=SMALL, n=2, mu_bar=2.0)", "mu_bar"),
    refuse("sweep-model-and-plant", "make_cases(2, model=SMALL, plant=general()[1])", "not both"),
    refuse("sweep-no-cases", "run_sweep([], progress=False)", "no cases to run"),
    refuse("sweep-workers-zero", "run_sweep(make_cases(1, model=SMALL, n=2), workers=0, progress=False)", "workers"),
    refuse("sweep-scheduler", "run_sweep(make_cases(1, model=SMALL, n=2), scheduler='gpu', progress=False)",
           "scheduler"),
    refuse("sweep-batch-zero", "run_sweep(make_cases(1, model=SMALL, n=2), batch=0, progress=False, "
           "scheduler='synchronous')", "batch"),
    refuse("sweep-perturb-rel-one", "perturbed_plant(general()[1], 1.0, 0)", "rel must be in [0, 1)"),
    ok("sweep-cases-seeds", "cases = make_cases(3, model=SMALL, n=2, first_seed=5)",
       "[c.seed for c in cases] == [5, 6, 7]"),
    # -- model and plant files ------------------------------------------------------------
    refuse("model-missing", "hm.load_model(TMP / 'none.toml')", "does not exist"),
    refuse("model-folder", "(TMP / 'dir.toml').mkdir(); hm.load_model(TMP / 'dir.toml')", "give a regular file"),
    refuse("model-dev-zero", "import os; os.symlink('/dev/zero', TMP / 'zero.toml'); hm.load_model(TMP / 'zero.toml')",
           "not a regular file"),
    refuse("model-json", "hm.load_model(write('m.json', '{}'))", "unknown model file type"),
    refuse("model-toml-syntax", "hm.load_model(write('m.toml', 'M = [[1, 2]\\n'))", "cannot read model file"),
    refuse("model-npz-not-zip", "hm.load_model(write('m.npz', 'not a zip'))", "is not an NPZ archive"),
    refuse("model-npz-huge-shape", "import io; fh = io.BytesIO(); np.lib.format.write_array_header_1_0(fh, "
           "{'descr': '<f8', 'fortran_order': False, 'shape': (10**6, 10**6)}); import zipfile; "
           "z = zipfile.ZipFile(TMP / 'huge.npz', 'w'); z.writestr('M.npy', fh.getvalue() + bytes(8)); z.close(); "
           "hm.load_model(TMP / 'huge.npz')", "declares shape (1000000, 1000000)"),
    refuse("plant-missing", "hm.load_plant(TMP / 'none.toml')", "does not exist"),
    refuse("plant-no-dt", "hm.load_plant(write('p.toml', GOOD_PLANT.replace('dt = 0.0005\\n', '')))",
           "needs its sample time"),
    refuse("plant-unstable", "hm.load_plant(write('p.toml', GOOD_PLANT.replace('-0.5], [1.0, -0.5]', "
           "'-1.5], [1.0, -0.5]')))", "is unstable"),
    refuse("plant-delay-past-limit", "hm.load_plant(write('p.toml', GOOD_PLANT + 'delay = [[0, 100000]]\\n'))",
           "from 0 to 65536"),
    refuse("plant-dt-nan", "hm.load_plant(write('p.toml', GOOD_PLANT.replace('0.0005', 'nan')))", "dt"),
    refuse("plant-garbage-mat", "hm.load_plant(write('p.mat', b'\\0garbage' * 40))", "cannot read the MAT file"),
    ok("plant-good", "P = hm.load_plant(write('p.toml', GOOD_PLANT))", "P.n_ref == 1"),
]

# name: why it is not clean or ok yet (a fix removes it here; the tests require exactly these)
KNOWN: dict[str, str] = {}

BY_NAME = {c.name: c for c in CASES}
assert len(BY_NAME) == len(CASES), "case names must be unique"


# -- the child ---------------------------------------------------------------------------
def _raised_by_hardmount(exc: BaseException, case_file: str) -> bool:
    """The last frame is hardmount's, or the case's own line or a PRELUDE helper (a call into
    _core, whose errors come from the extension with no frame of their own)."""
    import hardmount

    here = os.path.dirname(os.path.abspath(hardmount.__file__)) + os.sep
    tb = exc.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    name = tb.tb_frame.f_code.co_filename if tb is not None else ""
    return name in (case_file, "<prelude>") or os.path.abspath(name).startswith(here)


def _classify(case: Case, namespace: dict) -> tuple[str, str]:
    import builtins

    case_file = f"<case {case.name}>"
    try:
        exec(compile(case.code, case_file, "exec"), namespace)
        if not case.accept:
            return "wrong", "accepted"
        passed = eval(compile(case.check, case_file, "eval"), namespace)
        return ("ok", "") if passed else ("wrong", f"check failed: {case.check}")
    except MemoryError as exc:
        return "memory", f"MemoryError: {exc}"
    except Exception as exc:  # noqa: BLE001 - every ending is classified, nothing is swallowed
        message = str(exc)
        head = f"{type(exc).__name__}: {message}"
        expected = getattr(builtins, case.kind)
        if not isinstance(exc, expected) or not _raised_by_hardmount(exc, case_file):
            tb = traceback.extract_tb(exc.__traceback__)[-1]
            return "traceback", f"{head} (at {os.path.basename(tb.filename)}:{tb.lineno})"
        if "\n" in message.strip() or not message.strip():
            return "traceback", f"not one line: {head!r}"
        if case.accept:
            return "wrong", f"refused valid input: {head}"
        if case.says not in message:
            return "wrong", f"refused for another reason than '{case.says}': {head}"
        return "clean", head


def _child(names: list[str]) -> None:
    import pathlib

    with tempfile.TemporaryDirectory() as tmp:
        base = {"__name__": "__hostile_case__", "TMP": pathlib.Path(tmp)}
        exec(compile(PRELUDE, "<prelude>", "exec"), base)
        print(_MARK + json.dumps({"ready": True}), flush=True)
        for name in names:
            print(_MARK + json.dumps({"start": name}), flush=True)
            cls, detail = _classify(BY_NAME[name], dict(base))
            print(_MARK + json.dumps({"name": name, "class": cls, "detail": detail[:500]}), flush=True)


# -- the parent --------------------------------------------------------------------------
def _limit_address_space(limit: int) -> None:
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))


def _run_child(names: list[str], timeout_s: float, as_limit: int) -> dict:
    """Run ``names`` in one child; returns {name: (class, detail)} for the cases it finished
    or that ended it (died, hung). Cases after the one that ended it are left out."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "RUST_BACKTRACE": "0"}
    with tempfile.TemporaryFile("w+b") as err:
        proc = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--child", *names], stdout=subprocess.PIPE,
                                stderr=err, env=env, preexec_fn=lambda: _limit_address_space(as_limit))
        out: dict = {}
        current, deadline, buffer = None, time.monotonic() + 60.0 + timeout_s, b""
        try:
            while True:
                wait = deadline - time.monotonic()
                if wait <= 0:
                    proc.kill()
                    proc.wait()
                    if current is not None:
                        out[current] = ("timeout", f"no answer within {timeout_s:g} s")
                    return out
                ready, _, _ = select.select([proc.stdout], [], [], wait)
                if not ready:
                    continue
                chunk = os.read(proc.stdout.fileno(), 65536)
                if not chunk:
                    break
                buffer += chunk
                *lines, buffer = buffer.split(b"\n")
                for line in lines:
                    text = line.decode(errors="replace")
                    if not text.startswith(_MARK):
                        continue
                    msg = json.loads(text[len(_MARK):])
                    if "start" in msg:
                        current, deadline = msg["start"], time.monotonic() + timeout_s
                    elif "name" in msg:
                        out[msg["name"]] = (msg["class"], msg["detail"])
                        current = None
            rc = proc.wait()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stdout.close()
        err.seek(0)
        tail = err.read()[-2000:].decode(errors="replace").strip()
    if current is not None:
        died = f"signal {-rc}" if rc < 0 else f"exit {rc}"
        memory = "memory allocation of" in tail or "MemoryError" in tail or "Cannot allocate memory" in tail
        out[current] = ("memory" if memory else "crash", f"the child died ({died}): {tail[-300:]}")
    elif rc != 0 and not out:
        raise RuntimeError(f"the hostile API corpus could not start (exit {rc}): {tail[-1000:]}")
    return out


def run_corpus(names=None, *, timeout_s: float = TIMEOUT_S, as_limit: int = AS_LIMIT) -> dict:
    """Run the cases (all, or ``names``) and count them by class: {"tried", "by_class",
    "not_clean_or_ok": [names], "known_failures": {name: reason}, "skipped": [names of cases
    that need python-control where it is missing], "cases": {name: [class, detail]}}."""
    import importlib.util

    chosen = [BY_NAME[n] for n in (names if names is not None else BY_NAME)]
    skipped = []  # python-control is optional: its cases run where it is installed
    if importlib.util.find_spec("control") is None:
        skipped = sorted(c.name for c in chosen if "control." in c.code)
        chosen = [c for c in chosen if c.name not in skipped]
    results: dict = {}
    batches = [[c.name for c in chosen if not c.alone]] + [[c.name] for c in chosen if c.alone]
    for batch in batches:
        left = list(batch)
        while left:
            got = _run_child(left, timeout_s, as_limit)
            if not got:  # the child ended before its first case: give it the class it ended with
                raise RuntimeError(f"the hostile API corpus's child answered nothing for {left[0]}")
            results.update(got)
            left = [n for n in left if n not in results]
    by_class = {k: 0 for k in CLASSES}
    for cls, _ in results.values():
        by_class[cls] += 1
    bad = sorted(n for n, (cls, _) in results.items() if cls not in ("clean", "ok"))
    return {"tried": len(results), "by_class": by_class, "not_clean_or_ok": bad,
            "known_failures": {n: KNOWN[n] for n in sorted(KNOWN) if n in results}, "skipped": skipped,
            "cases": {n: list(results[n]) for n in sorted(results)}}


if __name__ == "__main__":
    if sys.argv[1:2] == ["--child"]:
        _child(sys.argv[2:])
    else:
        summary = run_corpus(sys.argv[1:] or None)
        for name, (cls, detail) in summary["cases"].items():
            if cls not in ("clean", "ok"):
                print(f"{cls:9s} {name}: {detail}")
        print(json.dumps({k: summary[k] for k in ("tried", "by_class")}))
