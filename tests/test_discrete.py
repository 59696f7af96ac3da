import numpy as np
import pytest
import scipy.linalg
import scipy.signal

import hardmount as hm
from conftest import A_PAPER, rel_err
from hardmount.discrete import (block_sizes, discretize_modal, modal_freqresp, sos_freqresp,
                                sos_to_ss, zpk_to_sos)

DT = 1 / 6400


@pytest.fixture
def bandpass_zpk():
    """Zeros at the origin, repeated real poles, a complex pair: what N and psi look like."""
    return hm.Zpk([0, 0, 0], [-60, -60, -60, -1000, -1000, -30 + 200j, -30 - 200j], 1e8)


def test_bilinear_sos_is_exact(bandpass_zpk):
    sos = zpk_to_sos(bandpass_zpk, DT, "bilinear")
    assert np.all(sos[:, 3] == 1.0)
    f = np.logspace(-1, np.log10(3000), 100)
    warped = np.tan(np.pi * f * DT) / (np.pi * DT)
    assert rel_err(sos_freqresp(sos, f, DT), bandpass_zpk.evaluate(2j * np.pi * warped)) < 1e-9


@pytest.mark.parametrize("method", ["bilinear", "zoh"])
def test_zeros_at_origin_land_on_z_equals_one(bandpass_zpk, method):
    sos = zpk_to_sos(bandpass_zpk, DT, method)
    num_at_1 = np.array([np.sum(row[:3]) for row in sos])
    assert np.sum(np.abs(num_at_1) < 1e-15 * np.abs(sos[:, :3]).sum(axis=1)) == 3


def test_zoh_section_matches_scipy():
    z = hm.Zpk([], [-50.0], 50.0)
    sos = zpk_to_sos(z, DT, "zoh")
    b, a, _ = scipy.signal.cont2discrete(([50.0], [1.0, 50.0]), DT, method="zoh")
    assert np.allclose(sos[0, 3:5], a) and np.isclose(sos[0, 1], np.squeeze(b)[-1]) and sos[0, 0] == 0


@pytest.mark.parametrize("method", ["bilinear", "zoh"])
def test_sos_to_ss_matches_sos(bandpass_zpk, method):
    sos = zpk_to_sos(bandpass_zpk, DT, method)
    f = np.logspace(0, 3, 40)
    assert rel_err(sos_to_ss(sos, DT, method).freqresp(f)[0, 0], sos_freqresp(sos, f, DT)) < 1e-8


def test_to_modal_and_block_discretization(flexible12):
    P2 = hm.secondary_path_ss(flexible12)
    M = hm.to_modal(P2)
    assert block_sizes(M.A) == [2] * 12
    f = hm.log_frequencies(0.1, 3000, 200)
    assert rel_err(M.freqresp(f), P2.freqresp(f)) < 1e-8
    assert rel_err(modal_freqresp(M, f), P2.freqresp(f)) < 1e-8
    for method in ("zoh", "bilinear"):
        Md = discretize_modal(M, DT, method)
        block_sizes(Md.A)  # exact zero pattern kept
        assert Md.method == method
        assert rel_err(modal_freqresp(Md, f), P2.discretize(DT, method).freqresp(f)) < 1e-6


@pytest.mark.parametrize("dt", [None, DT])
def test_modal_freqresp_is_the_resolvent(dt):
    """1x1 and 2x2 blocks against C (zI - A)^-1 B + D solved densely, and a gain."""
    rng = np.random.default_rng(4)
    A = scipy.linalg.block_diag([[-2.0]], [[-1.0, 50.0], [-70.0, -3.0]], [[-400.0]], [[-5.0, 9.0], [-9.0, -5.0]])
    B, C, D = rng.normal(size=(6, 3)), rng.normal(size=(2, 6)), rng.normal(size=(2, 3))
    sys = hm.StateSpace(A, B, C, D)
    if dt is not None:
        sys = discretize_modal(sys, dt, "bilinear")
    f = hm.log_frequencies(1e-3, 3000, 40)
    z = np.exp(2j * np.pi * f * dt) if dt else 2j * np.pi * f
    direct = np.stack([sys.C @ np.linalg.solve(zz * np.eye(6) - sys.A, sys.B) + sys.D for zz in z], axis=-1)
    assert modal_freqresp(sys, f).shape == (2, 3, f.size)
    assert rel_err(modal_freqresp(sys, f), direct) < 1e-12
    gain = hm.StateSpace(np.zeros((0, 0)), np.zeros((0, 3)), np.zeros((2, 0)), D)
    assert np.array_equal(modal_freqresp(gain, f), np.broadcast_to(D[:, :, None], (2, 3, f.size)))


def test_block_sizes_refuses_dense():
    with pytest.raises(ValueError, match="block diagonal"):
        block_sizes(np.ones((3, 3)))


def test_a_defective_pair_is_kept_and_discretized_as_a_block():
    """A double pole has no modal basis; to_modal keeps a coupled pair as it is (one 2x2
    block), which discretize_modal takes: the same response as the whole discretized."""
    jordan = hm.StateSpace([[-1.0, 1.0], [0.0, -1.0]], [[0], [1]], [[1, 0]], [[0]])
    M = hm.to_modal(jordan)
    assert M is jordan and block_sizes(M.A) == [2]
    f = hm.log_frequencies(0.01, 100, 40)
    for method in ("zoh", "bilinear"):
        assert rel_err(discretize_modal(M, DT, method).freqresp(f), jordan.discretize(DT, method).freqresp(f)) < 1e-10
