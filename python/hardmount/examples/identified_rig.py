"""A shipped identified example: a rig recording, its plant identified, designed, tuned,
exported and stepped from the controller file.

The rig (``true_plant``) runs at 4000 Hz, not the paper's 6400 Hz. Its one floor sensor a0,
one actuator u and one top accelerometer a1 are related by a known discrete plant [P1, P2]
with one denominator (two lightly damped modes, 45 Hz and 210 Hz):

- P1 (a0 -> a1): a low-pass through the modes, a delay of 1 sample, DC gain 1;
- P2 (u -> a1): ``z^-4 (1 - z^-1)^2 (0.3 - 0.5 z^-1) / A``: the accelerometer's two zeros at
  z = 1, a delay of 4 samples and a zero at z = 5/3, outside the unit circle (FeLMS and the
  hybrid cannot handle it).

``make_recording`` generates what a user records with the feedforward off: white floor
motion a0, a random binary (PRBS-like) excitation on u, and a1 with white sensor noise of 5 %
of its standard deviation. ``run_identified_example`` then does what a user does with it:

1. ``hardmount.identify`` of the recording: P1hat and P2hat, the fit on the held-out tail;
2. ``hardmount.design(P2hat, disturbance=P1hat)`` with every other default;
3. tuning in the core's closed loop on the TRUE plant (white a0 of unit variance), and the
   same with the design of the true P2 for comparison; the attenuation of a1 of each one's
   final weights, frozen, from the Wiener quadratic of a1 on the true plant
   (hardmount.wiener_weights), against the causal Wiener optimum of a1 for the structure;
4. ``hardmount.export.export_controller`` of the tuned controller, the file loaded back
   (``controller_from_file``, the C ABI's loader) and stepped on closed-loop measurements
   beside the in-memory controller with the same weights: the outputs must agree to
   ``STEP_RTOL`` of max |u| (tests/c/check_example.py steps the same file from C).

The FRF error of P2hat against the true P2 is the largest |20 log10 |P2hat / P2|| over the
band the binary excitation covers (``BAND_HZ``).
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import scipy.signal

from ..identify import identify
from ..plant_file import make_plant, plant_design
from ..plant_forms import discrete_tf_matrix
from ..recording import Recording
from ..selftuning.general import general_closed_loop
from ..selftuning.wiener import wiener_weights
from .any_plant import _blocks, _samples_to_3db, held_at_start

__all__ = ["FS", "BAND_HZ", "STEP_RTOL", "true_plant", "make_recording", "run_identified_example",
           "tuned_controller_file"]

FS = 4000.0
DELAY_P1, DELAY_P2 = 1, 4
SIGMA_V = 0.05          # sensor noise on a1, relative to the noiseless a1's standard deviation
BAND_HZ = (1.0, 0.95 * FS / 2)
# Recording and tuning lengths [s], full and --quick.
RECORD_S = {False: 30.0, True: 8.0}
TUNE_S = {False: 20.0, True: 5.0}
N_FREQ = 2**12
# The file and the in-memory controller run the same Rust core on the same kernel path, so
# they agree bit for bit; the bound is tests/c/check_example.py's.
STEP_RTOL = 1e-12
# Long enough for the loaded controller to adapt: with its converged weights trusted, the
# guard measures the level without feedforward first (up to 5 x 4 cost_window samples).
STEP_SAMPLES = 8000


def true_plant():
    """The rig's [P1, P2] (a0; u) -> a1, a DiscreteTf 1 x 2 at FS (module doc)."""
    poles = []
    for f, r in ((45.0, 0.992), (210.0, 0.975)):
        th = 2 * np.pi * f / FS
        poles += [r * np.exp(1j * th), r * np.exp(-1j * th)]
    a = np.real(np.poly(poles))
    b1 = np.array([0.02, 0.015, 0.01])
    b1 = b1 * np.polyval(a[::-1], 1) / np.polyval(b1[::-1], 1)  # DC gain 1: the top follows the floor
    b2 = np.convolve([1.0, -2.0, 1.0], [0.3, -0.5])  # zeros at 1, 1 and 5/3
    return discrete_tf_matrix([[list(b1), list(b2)]], [[list(a), list(a)]], dt=1 / FS,
                              delay=[[DELAY_P1, DELAY_P2]])


def make_recording(seed: int = 0, seconds: float = 30.0) -> Recording:
    """The rig recording with the feedforward off: a0 white (unit variance), u a random
    binary excitation (+-1), a1 = P1 a0 + P2 u plus white sensor noise (SIGMA_V of its
    standard deviation); channels floor, act, top."""
    n = int(round(seconds * FS))
    rng = np.random.default_rng(seed)
    a0 = rng.standard_normal((1, n))
    u = np.sign(rng.standard_normal((1, n)))
    y = sum(scipy.signal.lfilter(np.r_[np.zeros(e.delay), e.b], e.a, x)
            for e, x in zip(true_plant().elements[0], (a0[0], u[0])))
    a1 = y + SIGMA_V * np.std(y) * rng.standard_normal(n)
    return Recording(a0=a0, a1=a1[None], u=u, fs=FS, a0_names=["floor"], a1_names=["top"], u_names=["act"])


def _responses(tf):
    return (lambda f: tf.freqresp(f)[:, :1]), (lambda f: tf.freqresp(f)[:, 1:])


def _tune(d, plant, a0):
    """Tune ``d`` on ``plant`` over a0; (final weights, a1^T a1 per sample, samples the
    guard held the update at the start)."""
    run = general_closed_loop(d, plant).run(a0, decimate=0, record=True)
    return np.asarray(run["w_final"]), np.sum(np.asarray(run["a1m"]) ** 2, axis=0), held_at_start(run)


def _closed_loop_frames(d, plant, w, n, seed):
    """a0 and the measured a1 of the loop run with ``w`` frozen: what the controller reads."""
    loop = general_closed_loop(d, plant, w0=w)
    loop.freeze()
    a0 = np.random.default_rng(seed).standard_normal((d.n_ref, n))
    return a0, np.asarray(loop.run(a0, decimate=0, record=True)["a1m"])


def tuned_controller_file(path, quick: bool = True, seed: int = 0) -> dict:
    """The example's steps 1 to 4 (module doc): identify, design, tune on the true plant and
    export to ``path``; returns the results and what the check needs (design, weights, the
    closed-loop frames a0, a1 the controller is stepped on)."""
    from ..export import export_controller

    true = true_plant()
    rec = make_recording(seed, RECORD_S[quick])
    idf = identify(rec)
    d_id = plant_design(idf.plant)
    a0 = np.random.default_rng(seed + 1).standard_normal((1, int(round(TUNE_S[quick] * FS))))
    w_id, a1_id, held = _tune(d_id, true, a0)
    export_controller(d_id, path, weights=w_id)
    frames = _closed_loop_frames(d_id, true, w_id, STEP_SAMPLES, seed + 2)
    return dict(identification=idf, design=d_id, weights=w_id, a1_curve=a1_id, guard_held_samples=held, a0_tune=a0,
                frames=frames)


def _step_check(path, design, w, frames) -> dict:
    """The loaded file against the in-memory controller with the same weights, stepped on
    the same frames: the largest difference of u relative to max |u|."""
    from .. import _core
    from ..export import controller_from_file

    a0, a1 = frames
    loaded = controller_from_file(path)
    memory = _core.SelfTuningController(**design.kernel_arguments(), w0=w, fs=design.fs)
    u_file, u_mem = np.asarray(loaded.run(a0, a1)["u"]), np.asarray(memory.run(a0, a1)["u"])
    err = float(np.max(np.abs(u_file - u_mem)) / np.max(np.abs(u_mem)))
    return dict(step_samples=int(a0.shape[1]), step_max_rel_diff=err, step_rtol=STEP_RTOL,
                step_matches=bool(err <= STEP_RTOL), file_bytes=int(Path(path).stat().st_size),
                weights_moved=bool(np.max(np.abs(np.asarray(loaded.weights) - w)) > 0))


def run_identified_example(quick: bool = False, seed: int = 0, out_dir=None) -> dict:
    """Every step of the module doc; the results.json entry any_plant["identified_rig"]
    (docs/results-schema.md). ``out_dir``: where the controller file identified_rig.hmc is
    written (a temporary folder by default)."""
    true = true_plant()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(out_dir or tmp) / "identified_rig.hmc"
        got = tuned_controller_file(path, quick=quick, seed=seed)
        idf, d_id, w_id = got["identification"], got["design"], got["weights"]
        step = _step_check(path, d_id, w_id, got["frames"])
    # the same tuning with the design of the true plant
    d_true = plant_design(make_plant(true, n_ref=1))
    w_true, _, _ = _tune(d_true, true, got["a0_tune"])
    P1, S = _responses(true)
    opt_id = wiener_weights(d_id.kernel_arguments(), P1=P1, S=S, dt=1 / FS, cost="plant", n_freq=N_FREQ)
    opt_true = wiener_weights(d_true.kernel_arguments(), P1=P1, S=S, dt=1 / FS, cost="plant", n_freq=N_FREQ)
    att_id = float(10 * np.log10(opt_id.J0 / opt_id.cost(w_id)))
    att_true = float(10 * np.log10(opt_true.J0 / opt_true.cost(w_true)))
    block = 100
    to_3db = _samples_to_3db(_blocks(got["a1_curve"], block), opt_id.cost_min, block)
    f = np.geomspace(*BAND_HZ, 400)
    G, Gi = true.freqresp(f)[0, 1], idf.plant.freqresp(f)[0, 1]
    frf_db = np.abs(20 * np.log10(np.abs(Gi / G)))
    o = idf.orders[0]
    return {
        "fs": FS,
        "record_s": RECORD_S[quick],
        "tune_s": TUNE_S[quick],
        "fit_percent": float(idf.fit_percent[0]),
        "fit_noise_floor_percent": float(100 * (1 - SIGMA_V / np.sqrt(1 + SIGMA_V**2))),
        "orders": {"na": o["na"], "nb": o["nb"], "delay": list(o["delay"]), "zeros_at_one": list(o["zeros_at_one"])},
        "true_delay": [DELAY_P1, DELAY_P2],
        "p2_frf_error_db": float(np.max(frf_db)),
        "p2_frf_phase_error_deg": float(np.degrees(np.max(np.abs(np.angle(Gi / G))))),
        "band_hz": list(BAND_HZ),
        "update": d_id.update,
        "basis": d_id.basis,
        "n_weights": int(d_id.n_weights),
        "true_update": d_true.update,
        "true_basis": d_true.basis,
        "a1_attenuation_db": att_id,
        "a1_attenuation_true_p2_db": att_true,
        "identified_vs_true_db": att_true - att_id,
        "a1_wiener_db": float(opt_id.attenuation_db),
        "samples_to_3db_a1": to_3db,
        "guard_held_samples": got["guard_held_samples"],
        **step,
    }
