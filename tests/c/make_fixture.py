"""Fixture of tests/c/test_controller.c: the paper's controller (n = 5) exported with
hardmount.export, closed-loop measurements to drive it, and the outputs and final weights of
the Python/Rust path (build_controller(design).run) on them.

Writes into the folder given as argv[1]: paper.hmc, inputs.csv (k, a0[6], a1[6]),
expected_u.csv (k, u[6]), expected_w.csv (72 values, one a line), and two well-formed files
of finite but absurd weights (1e300 times w0) that must be refused on load: absurd.hmc (a
controller file) and absurd.hmw (a checkpoint).

For tests/c/test_spec.c it also writes tapped_fxlms.hmc and laguerre_mfxrls.hmc: controllers
of other bases and update algorithms, built from keywords (the coefficients test_spec.c
gives its spec builder) and written by the core's writer.
"""
import struct
import zlib
import sys
from pathlib import Path

import numpy as np

import hardmount as hm
from hardmount import _core, export
from hardmount.selftuning.design import design_self_tuning
from hardmount.selftuning.simulate import build_closed_loop, build_controller

N = 2000
out = Path(sys.argv[1])
out.mkdir(parents=True, exist_ok=True)
design = design_self_tuning(hm.stewart_flexible(), n=5, method="bilinear", mu_bar=0.05)
w0 = 0.5 * design.w_star()
export.export_controller(design, out / "paper.hmc", weights=w0)
rng = np.random.default_rng(11)
a0 = rng.standard_normal((design.n_ref, N))
rec = build_closed_loop(design, w0=w0).run(a0, decimate=0, record=True)
a1 = np.asarray(rec["a1m"])
ctrl = build_controller(design, w0)
ref = ctrl.run(a0, a1)
u = np.asarray(ref["u"])
loaded = export.controller_from_file(out / "paper.hmc").run(a0, a1)
assert np.array_equal(np.asarray(loaded["u"]), u), "file and design controllers differ"
fmt = "%.17g"
k = np.arange(N)[:, None]
np.savetxt(out / "inputs.csv", np.hstack([k, a0.T, a1.T]), fmt=fmt, delimiter=",")
np.savetxt(out / "expected_u.csv", np.hstack([k, u.T]), fmt=fmt, delimiter=",")
np.savetxt(out / "expected_w.csv", np.asarray(ctrl.weights), fmt=fmt)
# paper.hmc with its weights (stored row by row, as w0) scaled by 1e300, re-sealed.
data = (out / "paper.hmc").read_bytes()
old = np.ascontiguousarray(w0, dtype="<f8").tobytes()
i = data.index(old)
body = data[:i] + np.ascontiguousarray(1e300 * w0, dtype="<f8").tobytes() + data[i + len(old):-4]
(out / "absurd.hmc").write_bytes(body + struct.pack("<I", zlib.crc32(body)))
(out / "absurd.hmw").write_bytes(_core.checkpoint_bytes(np.reshape(1e300 * w0, (design.n_act, -1))))
print(f"fixture: {out}/paper.hmc, {N} samples, max |u| = {np.max(np.abs(u)):.3g}")

# The spec-builder controllers of tests/c/test_spec.c (the same numbers there).
sec = np.zeros((2, 2, 1, 6))
for s_ in range(2):
    for j in range(2):
        sec[s_, j, 0] = [1.0 if s_ == j else 0.25, 0.5, 0.0, 1.0, -0.5, 0.0]
common = dict(n_ref=2, n_sens=2, n_act=2, sec_sos=sec, fs=1000.0)
specs = {
    "tapped_fxlms.hmc": dict(basis="tapped_delay", update="fxlms", fir_taps=4, mu_bar=0.1, eps=1e-3),
    "laguerre_mfxrls.hmc": dict(basis="laguerre", update="mfxrls", laguerre_pole=0.5, laguerre_order=3,
                                rls_forgetting=0.999, rls_p0=100.0, mu_bar=0.5, eps=1e-2,
                                fb_sos=[[0.5, 0.0, 0.0, 1.0, -0.25, 0.0]], fb_gain=np.eye(2)),
}
for (name, kw), n_w in zip(specs.items(), [16, 12]):
    ctl = _core.SelfTuningController(**common, **kw, w0=np.full(n_w, 0.05))
    export.atomic_write(out / name, ctl.to_bytes())
