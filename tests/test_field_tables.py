"""The controller's entries and the guard parameters are described once, in the core; the
docs, the stubs and the C header are checked against those tables here, so that a field
added in the core and forgotten elsewhere fails a test."""
import re
from pathlib import Path

import pytest

from hardmount import _core

ROOT = Path(__file__).resolve().parents[1]
EXPORT_DOC = (ROOT / "docs" / "export-format.md").read_text()
GUARD_DOC = (ROOT / "docs" / "guard-rails.md").read_text()
STUBS = (ROOT / "python" / "hardmount" / "_core.pyi").read_text()
HEADER = (ROOT / "crates" / "hardmount-ffi" / "include" / "hardmount.h").read_text()

GUARD = [f["name"] for f in _core.GUARD_FIELDS]
SPEC = [f["name"] for f in _core.SPEC_FIELDS]


def test_tables_are_whole():
    assert GUARD[:3] == ["a0_max", "a1_max", "u_max"] and "resume_samples" in GUARD
    assert {"n_ref", "n_sens", "n_act", "mu_bar", "eps", "h_sos", "deriv_sos", "sec_sos"} <= set(SPEC)
    assert _core.BASES[0] == "generalized_fir" and _core.UPDATES[:2] == ["felms", "fxlms"]
    owners = {f["owner"] for f in _core.SPEC_FIELDS}
    assert owners == {"controller"} | {f"basis={b}" for b in _core.BASES} | {f"update={u}" for u in _core.UPDATES}
    assert all(f["doc"] for f in _core.SPEC_FIELDS + _core.GUARD_FIELDS)


@pytest.mark.parametrize("name", GUARD)
def test_every_guard_parameter_is_documented_stubbed_and_in_the_c_struct(name):
    assert f"`{name}`" in GUARD_DOC, f"docs/guard-rails.md misses {name}"
    assert f"guard.{name}" in EXPORT_DOC, f"docs/export-format.md misses guard.{name}"
    assert name in STUBS, f"_core.pyi misses {name}"
    struct = HEADER[HEADER.index("typedef struct HmGuardParams"):]
    struct = struct[: struct.index("} HmGuardParams;")]
    assert re.search(rf"[ *]{name};", struct), f"HmGuardParams in hardmount.h misses {name}"
    assert name in _core.guard_defaults()


@pytest.mark.parametrize("name", SPEC)
def test_every_entry_is_documented_and_stubbed(name):
    assert f"`{name}" in EXPORT_DOC, f"docs/export-format.md misses {name}"
    assert f"{name}:" in STUBS or f"{name}," in STUBS, f"_core.pyi misses {name}"


# The C spec builder's setter of each kind of entry.
C_SETTERS = {"count": "hm_spec_set_count", "scalar": "hm_spec_set_scalar", "array": "hm_spec_set_array",
             "array list": "hm_spec_push_array", "text": "hm_spec_set_text"}


def test_every_kind_of_entry_has_a_c_setter_and_the_builder_is_documented():
    assert {f["kind"] for f in _core.SPEC_FIELDS} == set(C_SETTERS)
    declared = set(re.findall(r"\b(hm_spec_\w+)\(", HEADER))
    assert set(C_SETTERS.values()) | {"hm_spec_create", "hm_spec_build_controller", "hm_spec_destroy"} <= declared
    for name in sorted(declared):
        assert f"`{name}(" in EXPORT_DOC, f"docs/export-format.md misses {name}"


def test_the_binding_refuses_what_is_not_in_the_table(design_kw):
    with pytest.raises(ValueError, match='unknown argument "h_soss"'):
        _core.SelfTuningController(**design_kw, h_soss=design_kw["h_sos"])
    with pytest.raises(ValueError, match="sec_sos is not an argument of basis=\"generalized_fir\" with update=\"felms\""):
        _core.SelfTuningController(**design_kw, sec_sos=[[[[1, 0, 0, 1, 0, 0]]]])
    with pytest.raises(ValueError, match='unknown update; this build knows "felms", "fxlms"'):
        _core.SelfTuningController(**design_kw, update="rls")


@pytest.fixture(scope="module")
def design_kw(flexible12):
    from hardmount.selftuning.design import design_self_tuning

    return design_self_tuning(flexible12, n=1).kernel_arguments()
