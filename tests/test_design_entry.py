"""hardmount.design: one entry point that picks the algorithm that works for the plant,
says which, lets the user choose, refuses what cannot work with the zeros that stop it,
and whose result simulate and export take."""
import logging

import numpy as np
import pytest

import hardmount as hm
from hardmount import _core
from hardmount.export import controller_bytes
from hardmount.selftuning.general import transmission_zeros
from test_general_design import A_HZ, FS, PLATFORM, plant_2x2, platform, secondary  # noqa: F401 (fixture)


@pytest.fixture(scope="module")
def nmp_plant():
    return platform(**{**PLATFORM, "k": PLATFORM["k"][:1]}, actuator_delay_s=1e-3)


def test_a_mechanical_model_gets_the_papers_design(flexible12, caplog):
    with caplog.at_level(logging.INFO, logger="hardmount"):
        d = hm.design(flexible12, n=1)
    ref = hm.design_self_tuning(flexible12, n=1)
    assert isinstance(d, hm.SelfTuningDesign) and (d.algorithm, d.basis) == ("felms", "generalized_fir")
    assert "paper" in d.picked and "paper" in caplog.text
    for k, v in ref.kernel_arguments().items():
        got = d.kernel_arguments()[k]
        assert np.array_equal(np.asarray(got, dtype=float) if got is not None else got,
                              np.asarray(v, dtype=float) if v is not None else v) or k == "deriv_sos", k


def test_each_p2hat_gets_what_works(nmp_plant, plant_2x2, caplog):
    with caplog.at_level(logging.INFO, logger="hardmount"):
        mp = hm.design(secondary(plant_2x2, 2), fs=FS, a_hz=A_HZ)
        nmp = hm.design(secondary(nmp_plant, 1), fs=FS, a_hz=A_HZ)
        wide = hm.design(hm.StateSpace(*(np.array(x) for x in ([[0.5]], [[1.0, 0.5]], [[1.0]], [[1.0, 0.0]])),
                                       dt=1 / FS, method="direct"), basis="tapped_delay", fir_taps=3)
    assert mp.algorithm == "felms" and nmp.algorithm == "hybrid" and wide.algorithm == "fxlms"
    # the reason names the zero that stopped FeLMS, from the plant itself
    z = transmission_zeros(nmp.p2hat)
    assert np.any(np.isclose(np.abs(z), 3.0, rtol=1e-6)) and "|z| = 3" in nmp.picked
    assert "hybrid: felms was refused" in caplog.text and "square" in wide.picked


def test_the_user_chooses_and_a_refusal_names_the_zeros(nmp_plant, flexible12):
    P2 = secondary(nmp_plant, 1)
    fx = hm.design(P2, fs=FS, algorithm="fxlms", basis="laguerre", laguerre_pole=0.99, laguerre_order=4)
    assert (fx.algorithm, fx.basis, fx.n_weights) == ("fxlms", "laguerre", 4)
    with pytest.raises(ValueError, match=r"^algorithm='felms' .*\|z\| = 3\): use algorithm='hybrid'.*'fxlms'$"):
        hm.design(P2, fs=FS, algorithm="felms")
    with pytest.raises(ValueError, match=r"^algorithm='hybrid' cannot factor.*z = 1 .*x\d+: use algorithm='fxlms'"):
        hm.design(flexible12, n=1, algorithm="hybrid")
    with pytest.raises(ValueError, match="algorithm must be one of"):
        hm.design(P2, fs=FS, algorithm="lms")
    with pytest.raises(ValueError, match="basis='tapped_delay' needs fir_taps"):
        hm.design(P2, fs=FS, basis="tapped_delay")
    with pytest.raises(ValueError, match="continuous P2hat needs fs="):
        hm.design(P2)


def test_simulate_and_export_take_the_result(nmp_plant, tmp_path):
    d = hm.design(secondary(nmp_plant, 1), fs=FS, a_hz=A_HZ)
    res = hm.simulate(d, 2.0, plant=nmp_plant, decimate=100)
    assert res.w_final.size == d.n_weights and res.w_star is None and np.all(np.isfinite(res.J))
    with pytest.raises(ValueError, match="give plant="):
        hm.simulate(d, 1.0)
    back = _core.controller_from_bytes(controller_bytes(d))
    assert back.update == "hybrid" and back.n_regressor == 2
