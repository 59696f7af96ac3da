"""K closed loops per call (hardmount._core.Lanes) against K single loops, the core's
seeded excitation against NumPy and scipy, and the sweep on lanes against case-by-case runs."""
import numpy as np
import pytest
import scipy.signal

from hardmount import _core
from hardmount.experiment.rig import perturbed_model
from hardmount.selftuning.design import design_self_tuning, discrete_plant
from hardmount.selftuning.simulate import build_closed_loop, build_controller, simulate, white_excitation
from hardmount.sweep import batches, evaluate_batch, evaluate_case, lanes_realtime_factor_per_core, make_cases, \
    tune_lanes


@pytest.fixture(scope="module")
def design(flexible12):
    return design_self_tuning(flexible12, n=5, method="bilinear", mu_bar=0.02)  # a large step: w moves


def _white(seed, stream, n_channels, n):
    return _core.Excitation(n_channels=n_channels, seed=seed, stream=stream).next(n)


def test_white_statistics():
    """Mean 0, variance sigma^2, no correlation over lags, Gaussian fourth moment."""
    n = 200_000
    x = 2.0 * _white(5, 0, 1, n)[0]
    y = _core.Excitation(n_channels=1, sigma=2.0, seed=5).next(n)[0]
    assert np.array_equal(x, y)  # sigma scales the same draws
    se = 1 / np.sqrt(n)
    assert abs(x.mean()) < 5 * 2 * se
    assert abs(x.var() / 4 - 1) < 5 * np.sqrt(2) * se
    xc = (x - x.mean()) / x.std()
    for lag in range(1, 17):
        assert abs(np.mean(xc[:-lag] * xc[lag:])) < 5 * se, lag
    assert abs(np.mean(xc**4) - 3) < 0.1


def test_streams_seeds_and_chunks():
    """Per-lane independence (seeds, streams), reproducibility, chunks of any length."""
    n = 100_000
    se = 1 / np.sqrt(n)
    a, b, c = _white(1, 0, 1, n)[0], _white(2, 0, 1, n)[0], _white(1, 1, 1, n)[0]
    for u, v in ((a, b), (a, c), (b, c)):
        assert abs(np.corrcoef(u, v)[0, 1]) < 5 * se
    assert np.array_equal(a, _white(1, 0, 1, n)[0])
    e = _core.Excitation(n_channels=3, seed=9)
    parts = np.concatenate([e.next(m) for m in (1, 999, 0, 4000)], axis=1)
    one = _white(9, 0, 3, 5000)
    assert np.array_equal(parts, one)
    # channel c, sample k is draw k * n_channels + c of the stream
    assert np.array_equal(one.T.ravel(), _white(9, 0, 1, 15000)[0])
    with pytest.raises(ValueError, match="sigma"):
        _core.Excitation(n_channels=2, sigma=float("nan"))
    with pytest.raises(ValueError, match="n_channels"):
        _core.Excitation(n_channels=0)


def test_shaped_is_sosfilt_of_the_white_sequence():
    sos = scipy.signal.butter(4, 0.1, output="sos")
    shaped = _core.Excitation(n_channels=2, sigma=0.5, seed=4, shape_sos=sos).next(3000)
    white = 0.5 * _white(4, 0, 2, 3000)
    ref = scipy.signal.sosfilt(sos, white, axis=1)
    assert np.max(np.abs(shaped - ref)) < 1e-12 * np.max(np.abs(ref))
    with pytest.raises(ValueError, match="shape_sos"):
        _core.Excitation(n_channels=1, shape_sos=[[1, 0, 0, 1, 0, 1.5]])


def _plants(flexible12, design, k):
    models = [perturbed_model(flexible12, 0.1, s) for s in range(k)]
    return models, [discrete_plant(m, design.fs, design.method) for m in models]


@pytest.mark.parametrize("form", [None, "per_lane"])
@pytest.mark.parametrize("sigmas", [(1.0, 0.0, 0.0), (1.0, 0.1, 0.01)])
def test_every_lane_is_its_closed_loop(flexible12, design, sigmas, form):
    """K = 5 (not a multiple of the lane group): each lane against ClosedLoop with that
    plant and the signals of its seed, to rounding (see below), over chunked calls; in both
    forms of the kernel (the paper's controller runs on lane vectors by default)."""
    k, n = 5, 3200
    models, plants = _plants(flexible12, design, k)
    seeds = [11, 3, 7, 100, 5]
    stack = lambda name: np.stack([getattr(P, name) for P in plants])  # noqa: E731
    lanes = _core.Lanes(controller=build_controller(design), plant_a=stack("A"), plant_b=stack("B"),
                        plant_c=stack("C"), plant_d=stack("D"), seeds=seeds, sigma_a0=sigmas[0],
                        sigma_n0=sigmas[1], sigma_n1=sigmas[2], form=form)
    assert lanes.form == (form or "vector")
    outs = [lanes.run(m, decimate=32) for m in (1600, 1600)]
    J = np.concatenate([o["J"] for o in outs], axis=1)
    w = np.concatenate([o["w_hist"] for o in outs], axis=1)
    assert J.shape == (k, n) and w.shape == (k, n // 32, design.w_star().size)
    # The lanes run the single loop's algorithm in plain a * b + c, but not its kernels' order of
    # additions (panel sums in two accumulators; FMA on the dispatched paths), and this loop
    # amplifies rounding: the tolerance is what one rounding unit in a0 does to the single loop
    # itself, measured here, times 100 (the lanes round differently in every product, not in one
    # input), or 1e-12 of the signal's size where that is larger; and it must stay at rounding
    # level, 1e-9 of the signal's size.
    def single(i, a0, n0, n1):
        return build_closed_loop(design, models[i]).run(a0, n0=n0, n1=n1, decimate=32)

    for i, s in enumerate(seeds):
        a0, n0, n1 = white_excitation(design, *sigmas, seed=s)(n)
        ref, nudged = single(i, a0, n0, n1), single(i, np.nextafter(a0, np.inf), n0, n1)
        for got, key in ((J[i], "J"), (w[i], "w_hist"), (lanes.weights[i], "w_final")):
            ulp_effect = np.max(np.abs(nudged[key] - ref[key]))
            tol = max(100 * ulp_effect, 1e-12 * np.max(np.abs(ref[key])))
            assert tol <= 1e-9 * np.max(np.abs(ref[key])), (key, ulp_effect)  # the loop is not chaotic
            assert np.max(np.abs(got - ref[key])) <= tol, (i, key)
        assert np.max(np.abs(ref["w_final"])) > 0.1  # the weights did adapt
    assert lanes.faults_latched == [0] * k


def test_lanes_with_delay_lines_are_their_closed_loops(flexible12, design):
    """Plants reading past inputs (a0 channel 0 three samples back, u channel 1 two back, each
    lane its own tap coefficients in B and D): each lane against ClosedLoop with the same
    plant_lags, to the tolerance of test_every_lane_is_its_closed_loop, over chunked calls."""
    k, n, nr = 3, 3200, design.n_ref
    _, plants = _plants(flexible12, design, k)
    lags = np.array([[0, 3], [nr + 1, 2]])
    rng = np.random.default_rng(3)

    def with_taps(P):
        # the delayed copies, scaled: the u tap small, as the controller's P2hat lacks it
        scale = np.array([0.3, 0.03]) * rng.uniform(0.5, 1.0, len(lags))
        tb, td = P.B[:, lags[:, 0]] * scale, P.D[:, lags[:, 0]] * scale
        return dict(plant_a=P.A, plant_b=np.hstack([P.B[:, :nr], tb, P.B[:, nr:]]), plant_c=P.C,
                    plant_d=np.hstack([P.D[:, :nr], td, P.D[:, nr:]]))

    args = [with_taps(P) for P in plants]
    seeds = [8, 2, 9]
    lanes = _core.Lanes(controller=build_controller(design), seeds=seeds, plant_lags=lags,
                        **{key: np.stack([a[key] for a in args]) for key in args[0]})
    outs = [lanes.run(m, decimate=32) for m in (1024, 2176)]
    J = np.concatenate([o["J"] for o in outs], axis=1)
    w = np.concatenate([o["w_hist"] for o in outs], axis=1)

    def single(i, a0, lags=lags):
        loop = _core.ClosedLoop(controller=build_controller(design), plant_lags=lags, **args[i])
        return loop.run(a0, decimate=32)

    for i, s in enumerate(seeds):
        a0, _, _ = white_excitation(design, seed=s)(n)
        ref, nudged = single(i, a0), single(i, np.nextafter(a0, np.inf))
        for got, key in ((J[i], "J"), (w[i], "w_hist"), (lanes.weights[i], "w_final")):
            ulp_effect = np.max(np.abs(nudged[key] - ref[key]))
            tol = max(100 * ulp_effect, 1e-12 * np.max(np.abs(ref[key])))
            assert tol <= 1e-9 * np.max(np.abs(ref[key])), (key, ulp_effect)
            assert np.max(np.abs(got - ref[key])) <= tol, (i, key)
        assert np.max(np.abs(ref["w_final"])) > 0.1  # the weights did adapt
        # the delay lines are in the run: other lags are another loop
        other = single(i, a0, lags=np.array([[0, 4], [nr + 1, 2]]))
        assert np.max(np.abs(other["J"] - ref["J"])) > 1e-6 * np.max(np.abs(ref["J"]))
    assert lanes.faults_latched == [0] * k
    with pytest.raises(ValueError, match="plant_b must have shape"):
        _core.Lanes(controller=build_controller(design), seeds=seeds, plant_lags=lags[:1],
                    **{key: np.stack([a[key] for a in args]) for key in args[0]})
    with pytest.raises(ValueError, match="plant_lags"):
        _core.Lanes(controller=build_controller(design), seeds=seeds, plant_lags=[[0, 0], [nr + 1, 2]],
                    **{key: np.stack([a[key] for a in args]) for key in args[0]})


def test_any_controller_runs_in_lanes(flexible12):
    """An FxLMS controller on a tapped-delay basis, with actuator limits that clamp: not the
    paper's controller, so it runs per lane, each lane its ClosedLoop to rounding; the vector
    form refuses it in one line."""
    import hardmount as hm

    d = hm.design(flexible12, update="fxlms", basis=hm.TappedDelay(taps=6), mu_bar=0.5)
    k, n = 3, 4800
    models, plants = _plants(flexible12, d, k)
    seeds = [2, 9, 4]
    abcd = dict(plant_a=[P.A for P in plants], plant_b=[P.B for P in plants],
                plant_c=[P.C for P in plants], plant_d=[P.D for P in plants])

    def controller(u_max=None):
        return _core.SelfTuningController(**d.kernel_arguments(), fs=d.fs,
                                          guard=None if u_max is None else {"u_max": u_max})

    def single(i, a0, u_max):
        loop = _core.ClosedLoop(controller=controller(u_max), **{key: v[i] for key, v in abcd.items()})
        return loop.run(a0, decimate=32)

    free = single(0, white_excitation(d, seed=seeds[0])(n)[0], None)
    u_max = 0.5 * float(np.max(free["u_max_abs"]))  # half the largest output: some samples clamp
    lanes = _core.Lanes(controller=controller(u_max), seeds=seeds, **{key: np.stack(v) for key, v in abcd.items()})
    assert lanes.form == "per_lane"
    out = lanes.run(n, decimate=32)
    saturated = 0
    for i, s in enumerate(seeds):
        a0 = white_excitation(d, seed=s)(n)[0]
        ref, nudged = single(i, a0, u_max), single(i, np.nextafter(a0, np.inf), u_max)
        saturated += ref["fault_counts"]["SATURATED"]
        assert lanes.fault_counts[i] == ref["fault_counts"]  # the guard on the same samples
        for got, key in ((out["J"][i], "J"), (out["w_hist"][i], "w_hist"), (lanes.weights[i], "w_final")):
            # the tolerance of test_every_lane_is_its_closed_loop; a clamp is a discontinuity,
            # so one rounding unit in a0 moves this loop more (measured 2e-10 to 4e-10 of the
            # weights' size), and rounding level here is 1e-7 of the signal's size
            ulp_effect = np.max(np.abs(nudged[key] - ref[key]))
            tol = max(100 * ulp_effect, 1e-12 * np.max(np.abs(ref[key])))
            assert tol <= 1e-7 * np.max(np.abs(ref[key])), (key, ulp_effect)
            assert np.max(np.abs(got - ref[key])) <= tol, (i, key)
    assert saturated > 1000  # the limits were reached
    with pytest.raises(ValueError, match='the vector form runs .* only; form "per_lane" runs any controller'):
        _core.Lanes(controller=controller(u_max), seeds=seeds, form="vector",
                    **{key: np.stack(v) for key, v in abcd.items()})
    with pytest.raises(ValueError, match='unknown lanes form; this build knows "vector", "per_lane"'):
        _core.Lanes(controller=controller(), seeds=seeds, form="simd", **{key: np.stack(v) for key, v in abcd.items()})


def test_lanes_refuse_bad_plants(flexible12, design):
    _, plants = _plants(flexible12, design, 2)
    A = np.stack([P.A for P in plants])
    B, C, D = (np.stack([getattr(P, x) for P in plants]) for x in "BCD")
    ctl = build_controller(design)
    with pytest.raises(ValueError, match="plant_b must have shape"):
        _core.Lanes(controller=ctl, plant_a=A, plant_b=B[:, :, :3], plant_c=C, plant_d=D, seeds=[1, 2])
    with pytest.raises(ValueError, match="seeds"):
        _core.Lanes(controller=ctl, plant_a=A, plant_b=B, plant_c=C, plant_d=D, seeds=[1])
    bad = A.copy()
    bad[1, 0, 5] = 0.1
    with pytest.raises(ValueError, match="plant_a"):
        _core.Lanes(controller=ctl, plant_a=bad, plant_b=B, plant_c=C, plant_d=D, seeds=[1, 2])


def test_tune_lanes_is_simulate(flexible12, design):
    """The sweep's lane runs are simulate's runs, block for block: the same plants, seeds and
    signals (another seed or plant differs at order one). simulate runs the dispatched kernels
    (FMA), the lanes plain arithmetic: the rounding-level agreement of the two kernels is
    test_every_lane_is_its_closed_loop's; here 1e-9 of the signal's size."""
    models, plants = _plants(flexible12, design, 3)
    J, w_hist, w_final, latched, counts = tune_lanes(design, build_controller(design), plants, [4, 5, 6], 0.6,
                                                     chunk_s=0.25)
    for i, s in enumerate([4, 5, 6]):
        r = simulate(design, 0.6, plant=models[i], seed=s, chunk_s=0.25)
        assert np.max(np.abs(J[i] - r.J)) <= 1e-9 * np.max(np.abs(r.J))
        assert np.max(np.abs(w_hist[i] - r.w_hist)) <= 1e-9 * np.max(np.abs(r.w_hist))
        assert np.max(np.abs(w_final[i] - r.w_final)) <= 1e-9 * np.max(np.abs(r.w_final))
        assert latched[i] == r.faults_latched  # the guard raised the same flags in both
        assert counts[i] == r.fault_counts  # on the same samples


def test_batches_do_not_change_results():
    cases = make_cases(3, duration_s=0.5) + make_cases(1, duration_s=0.25, first_seed=10)
    tasks = batches(cases, 2)
    assert sorted(len(t) for t in tasks) == [1, 1, 2]  # equal tuning together, at most 2
    assert all(len({c.duration_s for c in t}) == 1 for t in tasks)
    together = evaluate_batch(cases)
    for case, row in zip(cases, together):
        alone = evaluate_case(case)
        assert alone.keys() == row.keys()
        for key, v in alone.items():
            if isinstance(v, float):
                assert row[key] == pytest.approx(v, rel=1e-9, abs=0), key
            else:
                assert row[key] == v, key
    with pytest.raises(ValueError, match="batch size"):
        batches(cases, 0)


def test_lanes_realtime_factor_runs():
    r = lanes_realtime_factor_per_core(n_lanes=5, seconds=0.05, repeats=1)
    assert r["n_lanes"] == 5 and r["macs_per_lane_sample"] > 1000
    assert r["group_lanes"] == 8
    assert r["lanes_realtime_factor_per_core"] > 0 and r["single_loop_realtime_factor_per_core"] > 0
    assert r["lanes_form"] == "vector" and r["lanes_per_lane_realtime_factor_per_core"] > 0
