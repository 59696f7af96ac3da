"""hardmount.spec: the typed bases, updates and controller, made from the core's table."""
import dataclasses
import importlib.util
import re
import sys

import numpy as np
import pytest

import hardmount as hm
from hardmount import _core, spec


def _owner(owner):
    return [f["name"] for f in _core.SPEC_FIELDS if f["owner"] == owner]


def test_every_basis_and_update_of_the_core_has_its_class():
    assert hm.BASES == tuple(_core.BASES) and hm.UPDATES == tuple(_core.UPDATES)
    for family, names, specs in (("basis", _core.BASES, spec.BASIS_SPECS), ("update", _core.UPDATES,
                                                                             spec.UPDATE_SPECS)):
        assert list(specs) == list(names)
        for name, cls in specs.items():
            assert cls.name == name and cls.family == family
            assert getattr(hm, cls.__name__) is cls and cls.__name__ in hm.__all__
            assert cls.entry_names() == tuple(_owner(f"{family}={name}"))
            assert all(f"``{n}``" in cls.__doc__ for n in cls.FIELDS)


def test_class_and_field_names_follow_one_rule():
    assert [c.__name__ for c in spec.BASIS_SPECS.values()] == ["GeneralizedFir", "TappedDelay", "Laguerre", "Kautz"]
    assert [c.__name__ for c in spec.UPDATE_SPECS.values()] == ["Felms", "Fxlms", "Hybrid", "Mfxrls"]
    assert hm.TappedDelay(taps=200).entries() == {"fir_taps": 200}
    assert hm.Laguerre(pole=0.9, order=40).entries() == {"laguerre_pole": 0.9, "laguerre_order": 40}
    assert list(hm.Kautz.FIELDS) == ["poles"]
    # sec_sos is shared by three updates, rls_ not by every entry of mfxrls: the core's names stay
    assert list(hm.Fxlms.FIELDS) == ["sec_sos"] and list(hm.Mfxrls.FIELDS) == ["sec_sos", "rls_forgetting", "rls_p0"]
    assert list(hm.GeneralizedFir.FIELDS) == ["h_sos", "beta"]
    assert list(spec.ControllerSpec.__dataclass_fields__) == _owner("controller")


def test_specs_are_frozen_typed_and_convert_only():
    t = hm.TappedDelay(taps=np.int64(8))
    assert type(t.taps) is int and t == hm.TappedDelay(taps=8.0) and t != hm.TappedDelay(taps=9)
    with pytest.raises(dataclasses.FrozenInstanceError):
        t.taps = 9
    k = hm.Kautz(poles=[[0.5, 0.2]])
    assert k.poles.dtype == float and not k.poles.flags.writeable
    assert hm.Laguerre(pole=1, order=2).pole == 1.0 and hm.Laguerre().entries() == {}
    for bad, what in ((lambda: hm.TappedDelay(taps=2.5), r"^TappedDelay taps \(entry fir_taps\) must be a whole number, got 2.5$"),
                      (lambda: hm.TappedDelay(taps=True), r"TappedDelay taps \(entry fir_taps\) must be a whole number, got True"),
                      (lambda: hm.Laguerre(pole=0.5j), r"Laguerre pole \(entry laguerre_pole\) must be a real number"),
                      (lambda: hm.Laguerre(pole="0.5"), r"Laguerre pole \(entry laguerre_pole\) must be a real number"),
                      (lambda: hm.Kautz(poles=[[0.5 + 1j, 0.2]]), r"Kautz poles \(entry kautz_poles\) must be an array of real numbers"),
                      (lambda: hm.TappedDelay(fir_taps=8), "unexpected keyword argument 'fir_taps'")):
        with pytest.raises((ValueError, TypeError), match=what):
            bad()
    # the range is the core's to check, not the object's
    assert hm.TappedDelay(taps=0).taps == 0 and hm.Laguerre(pole=3.0).pole == 3.0


def _designs(flexible12):
    p2 = hm.secondary_path_ss(flexible12)
    return [hm.design_self_tuning(flexible12, n=1),
            hm.design(p2, fs=6400.0, update="fxlms", basis=hm.TappedDelay(taps=4), n_ref=flexible12.n_floor),
            hm.design(p2, fs=6400.0, update=hm.Mfxrls, basis=hm.Laguerre(pole=0.9, order=3), n_ref=flexible12.n_floor)]


def test_a_designs_spec_holds_every_entry_and_the_core_validates_it(flexible12):
    for d in _designs(flexible12):
        s = d.spec
        kw = {k: v for k, v in d.kernel_arguments().items() if v is not None}
        got = s.entries()
        assert set(got) - {"basis", "update"} == set(kw) - {"basis", "update"}
        assert (got["basis"], got["update"]) == (d.basis, d.update)
        for k, v in kw.items():
            if isinstance(v, str):
                assert got[k] == v
            elif isinstance(v, list):
                assert len(got[k]) == len(v) and all(np.array_equal(a, b) for a, b in zip(got[k], v)), k
            else:
                assert np.array_equal(got[k], v), k
        assert s.validate() is s and s == spec.ControllerSpec.from_entries(d.kernel_arguments())
        assert s.n_regressor * d.n_act == d.n_weights
        c = s.controller(fs=d.fs)
        assert (c.update, c.n_regressor) == (d.update, s.n_regressor)


def test_validation_is_the_cores(flexible12):
    s = hm.design_self_tuning(flexible12, n=1).spec
    bad = dataclasses.replace(s, mu_bar=2.5)
    with pytest.raises(ValueError) as core:
        _core.SelfTuningController(**bad.entries())
    with pytest.raises(ValueError, match=re.escape(str(core.value))):
        bad.validate()
    with pytest.raises(ValueError, match=r"^basis must be one of \('generalized_fir'.*hm\.TappedDelay\(\.\.\.\).*got 3$"):
        dataclasses.replace(s, basis=3)
    assert dataclasses.replace(s, basis="generalized_fir").basis == hm.GeneralizedFir()
    assert dataclasses.replace(s, update=hm.Felms).update == hm.Felms()


def test_a_basis_added_in_the_core_appears_with_no_python_edit(monkeypatch):
    rows = [*_core.SPEC_FIELDS, dict(owner="basis=wavelet", name="wavelet_levels", kind="count", shape="()",
                                     optional=None, doc="levels"),
            dict(owner="basis=wavelet", name="wavelet_mother", kind="array", shape="(m,)", optional=None, doc="m")]
    monkeypatch.setattr(_core, "SPEC_FIELDS", rows)
    monkeypatch.setattr(_core, "BASES", [*_core.BASES, "wavelet"])
    where = importlib.util.find_spec("hardmount.spec").origin
    probe = importlib.util.spec_from_file_location("hardmount._spec_probe", where)
    mod = importlib.util.module_from_spec(probe)
    monkeypatch.setitem(sys.modules, probe.name, mod)
    probe.loader.exec_module(mod)
    w = mod.Wavelet(levels=3, mother=[1.0, -1.0])
    assert mod.BASES[-1] == "wavelet" and w.entries()["wavelet_levels"] == 3 and w.name == "wavelet"
    assert mod.basis_spec("wavelet") == mod.Wavelet()


def test_the_design_functions_take_the_typed_objects():
    p2 = hm.StateSpace(0.5, 1.0, 1.0, 1.0, dt=1 / 2000, method="direct")
    for basis in (hm.TappedDelay(taps=4), hm.Laguerre(pole=0.5, order=4), hm.Kautz(poles=[[0.5, 0.3], [0.2, 0.0]])):
        for update in ("fxlms", hm.Fxlms, hm.Fxlms(), hm.Mfxrls(rls_forgetting=0.999)):
            d = hm.design(p2, basis=basis, update=update)
            assert d.basis == basis.name and type(basis).from_entries(d.basis_entries) == basis and d.n_weights == 4
            assert d.update == spec.update_spec(update).name
    assert hm.design(p2, update=hm.Mfxrls(rls_forgetting=0.999), basis=hm.TappedDelay(taps=4)).rls_forgetting == 0.999
    assert hm.design(p2, update="fxlms", basis=hm.GeneralizedFir, n=2).basis == "generalized_fir"
    for kw, what in ((dict(basis=hm.GeneralizedFir(beta=1.0)), r"is designed \(h_sos and beta from a_hz and n\)"),
                     (dict(basis=hm.TappedDelay()), r"^basis='tapped_delay' needs fir_taps: give hm\.TappedDelay\(taps"),
                     (dict(basis="wavelet"), r"^basis must be one of .* or None \(generalized_fir, or picked"),
                     (dict(basis=4), r"^basis must be one of .*got 4$"),
                     (dict(update=hm.Laguerre), r"^update must be one of .*or None \(picked for the plant\)"),
                     (dict(update=hm.Fxlms(sec_sos=np.ones((1, 1, 1, 6)))), r"gives sec_sos, which the design computes")):
        with pytest.raises(ValueError, match=what):
            hm.design(p2, **{"update": "fxlms", **kw})
    with pytest.raises(TypeError, match="fir_taps"):
        hm.design(p2, basis="tapped_delay", fir_taps=4)


def test_one_design_type_whatever_the_plant(flexible12):
    paper, fx, rls = _designs(flexible12)
    assert type(paper) is type(fx) is type(rls) is hm.SelfTuningDesign and not hasattr(hm, "GeneralDesign")
    assert paper.model is flexible12 and paper.p2hat is None and fx.model is None and fx.p2hat is not None
    assert paper.w_star().shape == (paper.n_weights,) and fx.w_star() is None
    assert fx.checked and not paper.checked
    for d in (paper, fx, rls):
        assert d.n_regressor == _core.SelfTuningController(**d.kernel_arguments(), fs=d.fs).n_regressor
    assert (paper.n_regressor, fx.n_regressor, rls.n_regressor) == (2 * 6, 4 * 6, 3 * 6)
    with pytest.raises(ValueError, match="give plant="):
        hm.build_closed_loop(fx)
    with pytest.raises(TypeError, match="of a MechanicalModel"):
        hm.check_design(fx)
