"""MechanicalModel: the built-in Stewart platform, validation, generic sizes, model files."""
import os
import re
import shutil
import warnings
from importlib import resources

import numpy as np
import pytest
import scipy.io
import tomli_w

import hardmount as hm
from hardmount import MechanicalModel, ModelError, load_model

NAMES = ("M", "D", "K", "D0", "K0", "B", "R1")
EXTS = (".toml", ".npz", ".mat")


@pytest.fixture
def matrices_3dof():
    """2 platform coordinates + 1 internal coordinate, 1 floor input, 2 actuators."""
    return dict(
        M=np.array([[2.0, 0.0, 0.1], [0.0, 2.0, 0.1], [0.1, 0.1, 1.0]]),
        D=np.diag([0.3, 0.3, 0.1]),
        K=np.array([[100.0, 0.0, -10.0], [0.0, 100.0, -10.0], [-10.0, -10.0, 50.0]]),
        D0=np.array([[0.3], [0.3]]),
        K0=np.array([[100.0], [100.0]]),
        B=np.array([[1.0, 0.5], [0.0, 1.0]]),
    )


@pytest.fixture
def model_3dof(matrices_3dof):
    return MechanicalModel(**matrices_3dof, name="three dof")


@pytest.fixture
def model_1dof():
    return MechanicalModel([[2.0]], [[0.1]], [[50.0]], [[0.1]], [[50.0]], [[1.0]], name="one dof")


def assert_same_matrices(model, ref, rtol=0.0):
    for k in NAMES:
        np.testing.assert_allclose(getattr(model, k), getattr(ref, k), rtol=rtol, atol=0, err_msg=k)


# -- the paper's Stewart platform ----------------------------------------------------------


def test_flexible_sizes(flexible12):
    m = flexible12
    assert (m.n_dof, m.n_platform, m.n_internal, m.n_floor, m.n_actuators) == (12, 6, 6, 6, 6)


def test_flexible_natural_frequencies_match_appendix_e(flexible12):
    f = flexible12.natural_frequencies_hz()
    # Suspension modes are printed to 3 significant digits: half a unit in the last digit.
    np.testing.assert_allclose(f[:6], [16.5, 16.5, 21.8, 26.3, 26.3, 38.3], atol=0.05)
    # Payload-internal modes to 1 % (the data file's header lists them rounded).
    np.testing.assert_allclose(f[6:], [228, 238, 400, 1740, 3993, 4046], rtol=0.01)


def test_rigid_is_top_left_block_of_flexible(flexible12, rigid6):
    assert (rigid6.n_dof, rigid6.n_platform, rigid6.n_internal) == (6, 6, 0)
    for k in ("M", "D", "K"):
        np.testing.assert_array_equal(getattr(rigid6, k), getattr(flexible12, k)[:6, :6])
    for k in ("D0", "K0", "B", "R1"):
        np.testing.assert_array_equal(getattr(rigid6, k), getattr(flexible12, k))


def test_clamping_internal_coordinates_interlaces_frequencies(flexible12, rigid6):
    """Rayleigh's constraint theorem: clamping 6 DOFs moves each mode up, but not past mode i + 6."""
    f_flex, f_rigid = flexible12.natural_frequencies_hz(), rigid6.natural_frequencies_hz()
    assert np.all(f_flex[:6] <= f_rigid * (1 + 1e-12))
    assert np.all(f_rigid <= f_flex[6:] * (1 + 1e-12))


@pytest.mark.parametrize("name", NAMES)
def test_matrices_are_read_only(flexible12, name):
    with pytest.raises(ValueError, match="read-only"):
        getattr(flexible12, name)[0, 0] = 1.0


def test_model_copies_its_inputs(matrices_3dof):
    model = MechanicalModel(**matrices_3dof)
    matrices_3dof["K"][0, 0] = -1e9
    assert model.K[0, 0] == 100.0


# -- validation ----------------------------------------------------------------------------

SINGULAR_2X2 = [[1.0, 2.0], [2.0, 4.0]]


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"M": [[2.0, 0.5, 0.1], [0.0, 2.0, 0.1], [0.1, 0.1, 1.0]]}, r"M must be symmetric: M\[0,1\] = 0\.5"),
        ({"M": np.diag([2.0, -1.0, 1.0])}, r"M must be positive definite; its smallest eigenvalue is -1"),
        ({"K": np.diag([100.0, -5.0, 50.0])}, r"K must be positive semi-definite; its smallest eigenvalue is -5"),
        ({"D": np.eye(2)}, r"D must have shape \(3, 3\) like M, got \(2, 2\)"),
        ({"D0": np.ones((3, 1))}, r"D0 must have 2 rows .*got shape \(3, 1\)"),
        ({"K0": np.ones((2, 2))}, r"D0 and K0 must have the same shape, got \(2, 1\) and \(2, 2\)"),
        ({"R1": np.eye(3)}, r"R1 must have shape \(2, 2\), got \(3, 3\)"),
        ({"B": SINGULAR_2X2}, r"B must be invertible"),
        ({"R1": SINGULAR_2X2}, r"R1 must be invertible"),
        ({"K": np.diag([100.0, np.nan, 50.0])}, r"K contains NaN or Inf"),
        ({"M": [[2.0, 0.0, 0.1], [0.0, 2.0], [0.1, 0.1, 1.0]]}, r"M must be a numeric matrix"),
        ({"D0": [0.3, 0.3]}, r"D0 must be a 2-D matrix, got shape \(2,\)"),
        ({"B": np.eye(4), "D0": np.ones((4, 1)), "K0": np.ones((4, 1))},
         r"B has 4 rows \(platform coordinates\) but M has only 3 degrees of freedom"),
    ],
    ids=["M-asymmetric", "M-indefinite", "K-indefinite", "D-shape", "D0-rows", "K0-vs-D0",
         "R1-shape", "B-singular", "R1-singular", "K-nan", "M-ragged", "D0-1d", "B-too-many-rows"],
)
def test_invalid_matrices_are_named(matrices_3dof, changes, match):
    with pytest.raises(ModelError, match=match):
        MechanicalModel(**{**matrices_3dof, **changes})


def test_model_error_is_a_value_error():
    assert issubclass(ModelError, ValueError)


# -- generic sizes -------------------------------------------------------------------------


def test_one_dof_frequency_is_sqrt_k_over_m(model_1dof):
    assert (model_1dof.n_dof, model_1dof.n_platform, model_1dof.n_internal) == (1, 1, 0)
    np.testing.assert_allclose(model_1dof.natural_frequencies_hz(), [np.sqrt(50.0 / 2.0) / (2 * np.pi)], rtol=1e-14)
    np.testing.assert_array_equal(model_1dof.R1, [[1.0]])


def test_three_dof_frequencies_match_eig_of_inverse_m_times_k(model_3dof):
    m = model_3dof
    assert (m.n_dof, m.n_platform, m.n_internal, m.n_floor, m.n_actuators) == (3, 2, 1, 1, 2)
    lam = np.sort(np.linalg.eigvals(np.linalg.solve(m.M, m.K)).real)
    np.testing.assert_allclose(m.natural_frequencies_hz(), np.sqrt(lam) / (2 * np.pi), rtol=1e-12)


def test_with_matrices_replaces_and_revalidates(model_3dof):
    stiffer = model_3dof.with_matrices(K=2 * model_3dof.K)
    np.testing.assert_allclose(stiffer.natural_frequencies_hz(), np.sqrt(2) * model_3dof.natural_frequencies_hz(),
                               rtol=1e-12)
    assert stiffer.name == model_3dof.name
    np.testing.assert_array_equal(stiffer.M, model_3dof.M)
    with pytest.raises(ModelError, match="K must be positive semi-definite"):
        model_3dof.with_matrices(K=-model_3dof.K)


# -- files ---------------------------------------------------------------------------------


@pytest.mark.parametrize("ext", EXTS)
@pytest.mark.parametrize("which", ["flexible12", "model_3dof", "model_1dof"])
def test_save_load_round_trip(tmp_path, request, which, ext):
    model = request.getfixturevalue(which)
    loaded = load_model(model.save(tmp_path / f"model{ext}"))
    assert_same_matrices(loaded, model, rtol=1e-15 if ext == ".toml" else 0.0)
    assert loaded.name == model.name


@pytest.mark.parametrize("ext", EXTS)
def test_unnamed_model_loads_with_empty_or_file_name(tmp_path, matrices_3dof, ext):
    loaded = load_model(MechanicalModel(**matrices_3dof).save(tmp_path / f"small{ext}"))
    assert loaded.name in ("", "small")


def test_shipped_appendix_file_loads_with_paper_aliases(tmp_path, flexible12):
    with resources.as_file(resources.files("hardmount").joinpath("data/appendix_e.toml")) as src:
        text = src.read_text()
        path = shutil.copy(src, tmp_path / "appendix_e.toml")
    assert all(re.search(rf"^{k} = ", text, re.M) for k in ("Mf", "Df", "Kf"))
    loaded = load_model(path)
    assert_same_matrices(loaded, flexible12)
    assert loaded.name == "appendix_e"


@pytest.mark.parametrize("suffix", ["f", "r"])
def test_aliases_for_m_d_k(tmp_path, model_3dof, suffix):
    data = {(k + suffix if k in "MDK" else k): v for k, v in model_3dof.to_dict().items()}
    np.savez(tmp_path / "alias.npz", **data)
    assert_same_matrices(load_model(tmp_path / "alias.npz"), model_3dof)


def _write_toml(path, data):
    path.write_text(tomli_w.dumps({k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in data.items()}))


def _without(data, key):
    return {k: v for k, v in data.items() if k != key}


BAD_FILES = {
    "no-K0": ("m.toml", lambda p, d: _write_toml(p, _without(d, "K0")), r"matrix K0 is missing in m\.toml"),
    "no-M": ("m.npz", lambda p, d: np.savez(p, **_without(d, "M")), r"matrix M \(or Mf / Mr\) is missing in m\.npz"),
    "M-and-Mf": ("m.npz", lambda p, d: np.savez(p, Mf=d["M"], **d), r"both M and Mf given in m\.npz"),
    "json": ("m.json", lambda p, d: p.write_text("{}"), r"unknown model file type '\.json': use \.toml, \.npz or \.mat"),
    "missing-file": ("m.toml", lambda p, d: None, r"model file '.*m\.toml' does not exist"),
    "toml-syntax": ("m.toml", lambda p, d: p.write_text("M = [[1, 2]\n"), r"cannot read model file '.*m\.toml'"),
    "npz-not-zip": ("m.npz", lambda p, d: p.write_text("not a zip"), r"model file '.*m\.npz' is not an NPZ archive"),
    "mat-string": ("m.mat", lambda p, d: scipy.io.savemat(p, {**d, "K": "stiff"}),
                   r"K in m\.mat must be a numeric matrix"),
    "toml-string-entry": ("m.toml", lambda p, d: _write_toml(p, {**d, "D": [["x", 0, 0], [0, 1, 0], [0, 0, 1]]}),
                          r"D in m\.toml must be a numeric matrix"),
    "toml-bool-entry": ("m.toml", lambda p, d: _write_toml(p, {**d, "B": [[True, False], [False, True]]}),
                        r"B in m\.toml must be a numeric matrix"),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_malformed_file_raises_model_error(tmp_path, matrices_3dof, case):
    filename, write, match = BAD_FILES[case]
    path = tmp_path / filename
    write(path, matrices_3dof)
    with pytest.raises(ModelError, match=match):
        load_model(path)


def test_save_unknown_extension_writes_nothing(tmp_path, model_3dof):
    with pytest.raises(ModelError, match=r"unknown model file type '\.json'"):
        model_3dof.save(tmp_path / "m.json")
    assert not (tmp_path / "m.json").exists()


# -- hostile files: refused, not coerced; sizes checked before reading ------------------------


def test_toml_is_written_one_array_per_matrix_row(tmp_path, flexible12):
    text = flexible12.save(tmp_path / "m.toml").read_text()
    rows = re.search(r"^M = \[\n((?:  \[[^\n]*\],\n)+)\]$", text, re.M)
    assert rows is not None, text[:400]
    lines = rows.group(1).splitlines()
    assert len(lines) == 12 and all(line.count(",") == 12 for line in lines)  # 11 between, 1 after
    assert_same_matrices(load_model(tmp_path / "m.toml"), flexible12, rtol=0.0)


@pytest.mark.parametrize("ext", [".npz", ".mat"])
def test_complex_b_is_refused_without_a_warning(tmp_path, matrices_3dof, ext):
    data = {**matrices_3dof, "B": matrices_3dof["B"] * (1 + 0.5j)}
    path = tmp_path / f"m{ext}"
    np.savez(path, **data) if ext == ".npz" else scipy.io.savemat(path, data)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ModelError, match=rf"B in m\{ext} must be a numeric matrix, got complex entries"):
            load_model(path)


@pytest.mark.parametrize("value, word", [
    (np.array([["2", "0", "0.1"], ["0", "2", "0.1"], ["0.1", "0.1", "1"]]), "strings"),
    (np.eye(3) > 0, "true/false entries"),
    (np.ma.masked_array(np.eye(3), mask=np.eye(3) == 0), "a masked array"),
    (np.zeros((3, 3), dtype=[("a", "<f8")]), "structured records"),
    ([[2.0, 0.0, 0.1], [0.0, 2.0, 0.1], [0.1, 0.1, 1 + 1j]], "complex entries"),
    ([[2.0, 0.0, 0.1], [0.0, 2.0, 0.1], [0.1, 0.1, "1"]], "strings"),
])
def test_non_real_matrices_are_refused(matrices_3dof, value, word):
    with pytest.raises(ModelError, match=rf"M must be a numeric matrix, got {re.escape(word)}"):
        MechanicalModel(**{**matrices_3dof, "M": value})


def test_strings_in_npz_are_refused_not_parsed(tmp_path, matrices_3dof):
    np.savez(tmp_path / "m.npz", **{**matrices_3dof, "K": matrices_3dof["K"].astype(str)})
    with pytest.raises(ModelError, match=r"K in m\.npz must be a numeric matrix, got strings"):
        load_model(tmp_path / "m.npz")


def _npz_declaring(path, name, shape):
    import io
    import zipfile

    fh = io.BytesIO()
    np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": shape})
    with zipfile.ZipFile(path, "w") as z:
        z.writestr(f"{name}.npy", fh.getvalue() + b"\0" * 8)
    return path


def test_declared_shape_is_checked_before_loading(tmp_path, monkeypatch):
    path = _npz_declaring(tmp_path / "m.npz", "M", (10**6, 10**6))

    def no_load(*a, **k):
        raise AssertionError("np.load called before the declared shape was checked")

    monkeypatch.setattr(np, "load", no_load)
    with pytest.raises(ModelError, match=r"M declares shape \(1000000, 1000000\) .* but holds only 8 bytes"):
        load_model(path)


def test_limits_on_dimensions_and_channels(tmp_path, flexible12):
    flexible12.save(tmp_path / "m.npz")
    flexible12.save(tmp_path / "m.toml")
    from hardmount.model import ModelLimits

    for ext in (".npz", ".toml"):
        with pytest.raises(ModelError, match=r"the limit is 8|more than 8 rows"):
            load_model(tmp_path / f"m{ext}", limits=ModelLimits(max_dof=8))

    with pytest.raises(ModelError, match=r"6 platform coordinates, floor inputs or actuators; the limit is 4"):
        load_model(tmp_path / "m.npz", limits=ModelLimits(max_channels=4))
    assert load_model(tmp_path / "m.npz").n_dof == 12  # the defaults fit the paper's plant


def test_non_regular_files_are_refused(tmp_path):
    (tmp_path / "folder.toml").mkdir()
    with pytest.raises(ModelError, match=r"is a folder; give a regular file"):
        load_model(tmp_path / "folder.toml")
    os.mkfifo(tmp_path / "pipe.npz")
    with pytest.raises(ModelError, match=r"is not a regular file"):
        load_model(tmp_path / "pipe.npz")  # would block forever if it were opened


def test_name_must_be_a_string(tmp_path, matrices_3dof):
    _write_toml(tmp_path / "m.toml", {**matrices_3dof, "name": 5})
    with pytest.raises(ModelError, match=r"name in m\.toml must be a string"):
        load_model(tmp_path / "m.toml")


# -- axis names ---------------------------------------------------------------------------------
def test_axes_are_derived_when_not_named(model_3dof, model_1dof):
    assert model_3dof.platform_axes == ("x1_1", "x1_2") and model_3dof.floor_axes == ("x0_1",)
    assert model_1dof.platform_axes == model_1dof.floor_axes == ("x1_1",)  # same size: the floor takes them
    named = model_3dof.with_matrices(platform_axes=["z", "Ry"])
    assert named.platform_axes == ("z", "Ry") and named.floor_axes == ("x0_1",)
    assert named.rigid().platform_axes == ("z", "Ry")
    square = MechanicalModel([[2.0]], [[0.1]], [[50.0]], [[0.1]], [[50.0]], [[1.0]], floor_axes=["z"])
    assert square.platform_axes == ("z",)  # one side named, same size: both


@pytest.mark.parametrize("ext", EXTS)
def test_axes_survive_every_file_format(tmp_path, model_3dof, ext):
    model = model_3dof.with_matrices(platform_axes=("z", "Ry"), floor_axes=("z0",))
    loaded = load_model(model.save(tmp_path / f"m{ext}"))
    assert loaded.platform_axes == ("z", "Ry") and loaded.floor_axes == ("z0",)


def test_shipped_models_name_their_axes(flexible12):
    assert flexible12.platform_axes == flexible12.floor_axes == ("x", "y", "z", "Rx", "Ry", "Rz")
    example = load_model(hm.example_model_path())
    assert example.platform_axes == example.floor_axes == ("z", "Rx", "Ry")


@pytest.mark.parametrize("axes, message", [
    (["z"], r"platform_axes must name 2 coordinates \(one per row of B\), got 1"),
    (["z", "z"], "names 'z' twice"),
    (["z", "R y"], "'R y' is not an axis name"),
    (["z", ""], "'' is not an axis name"),
    (["z", 3], "3 is not an axis name"),
    ("zRy", "must be a list of 2 names"),
    (["z", "x" * 33], "is not an axis name; give a word of 1 to 32 characters"),
])
def test_bad_axis_names_are_refused(model_3dof, axes, message):
    with pytest.raises(ModelError, match=message):
        model_3dof.with_matrices(platform_axes=axes)


def test_bad_axis_names_in_a_file_name_the_file(tmp_path, model_3dof):
    data = {k: v.tolist() for k, v in model_3dof.to_dict().items()}
    (tmp_path / "m.toml").write_text(tomli_w.dumps({**data, "floor_axes": ["a", "b"]}))
    with pytest.raises(ModelError, match=r"floor_axes in m\.toml must name 1 coordinates \(one per column of D0\)"):
        load_model(tmp_path / "m.toml")
    np.savez(tmp_path / "m.npz", **model_3dof.to_dict(), platform_axes=np.array([1.0, 2.0]))
    with pytest.raises(ModelError, match="platform_axes in m.npz must be a list"):
        load_model(tmp_path / "m.npz")


def test_axis_index_names_the_axes_the_model_has(model_3dof):
    m = model_3dof.with_matrices(platform_axes=("z", "Ry"))
    assert m.axis_index("platform", ["Ry", "z"]) == [1, 0]
    with pytest.raises(ModelError, match=r"model 'three dof' has no platform axis 'Rx'; its platform axes are z, Ry"):
        m.axis_index("platform", ["Rx"])
    # an unknown side is refused, not read as "floor"
    with pytest.raises(ModelError, match=r"side must be 'platform' or 'floor', got 'roof'"):
        m.axis_index("roof", ["z"])


# -- keys the loader does not know, sizes beyond the file, empty matrices ------------------------


@pytest.mark.parametrize("ext", EXTS)
def test_an_unknown_key_is_refused_with_the_nearest(tmp_path, model_3dof, ext):
    data = {("KO" if k == "K0" else k): v for k, v in model_3dof.to_dict().items()}
    path = tmp_path / f"m{ext}"
    if ext == ".toml":
        _write_toml(path, data)
    elif ext == ".npz":
        np.savez(path, **data)
    else:
        scipy.io.savemat(path, data)
    with pytest.raises(ModelError, match=rf"^m\{ext} has an unknown key 'KO'; did you mean 'K0'\? the keys are M / Mf"):
        load_model(path)


def test_a_key_like_none_is_refused_without_a_guess(tmp_path, model_3dof):
    _write_toml(tmp_path / "m.toml", {**model_3dof.to_dict(), "notes": "x" * 1000})
    with pytest.raises(ModelError, match=r"^m\.toml has an unknown key 'notes'; the keys are "):
        load_model(tmp_path / "m.toml")


def test_a_toml_file_over_the_limit_is_refused_before_parsing(tmp_path, monkeypatch):
    from hardmount.model import DEFAULT_LIMITS

    path = tmp_path / "m.toml"
    with path.open("wb") as fh:  # sparse: no 8 MiB written
        fh.truncate(DEFAULT_LIMITS.max_toml_bytes + 1)
    monkeypatch.setattr("hardmount.model.tomllib.loads", lambda *a, **k: pytest.fail("parsed"))
    with pytest.raises(ModelError, match=rf"has {DEFAULT_LIMITS.max_toml_bytes + 1} bytes, more than the limit of "
                                         rf"{DEFAULT_LIMITS.max_toml_bytes}$"):
        load_model(path)


def test_an_empty_matrix_is_one_line(tmp_path, matrices_3dof):
    np.savez(tmp_path / "m.npz", **{**matrices_3dof, "M": np.zeros((0, 0))})
    with pytest.raises(ModelError, match=r"^M in m\.npz is empty \(shape \(0, 0\)\); a model has at least one"):
        load_model(tmp_path / "m.npz")


def _mat_with_real_part_declaring(path, matrices, nbytes):
    """A .mat file (v5, uncompressed) whose first matrix's data tag declares ``nbytes``."""
    import struct

    scipy.io.savemat(path, matrices)
    raw = bytearray(path.read_bytes())
    p = 128 + 8  # inside the first miMATRIX: flags, dims, name, then the real part
    for _ in range(3):
        w0, w1 = struct.unpack_from("<II", raw, p)
        p += 8 if w0 >> 16 else 8 + w1 + (-w1 % 8)
    assert struct.unpack_from("<I", raw, p)[0] == 9  # miDOUBLE
    struct.pack_into("<I", raw, p + 4, nbytes)
    path.write_bytes(bytes(raw))
    return path, p


def test_a_mat_tag_declaring_more_than_the_file_is_refused_before_loading(tmp_path, matrices_3dof, monkeypatch):
    path, at = _mat_with_real_part_declaring(tmp_path / "m.mat", matrices_3dof, 3_200_000_000)
    monkeypatch.setattr(scipy.io, "loadmat", lambda *a, **k: pytest.fail("loadmat called"))
    with pytest.raises(ModelError, match=rf"not a readable MATLAB file: an element at byte {at} declares 3200000000 "
                                         r"bytes but only \d+ follow: the file is truncated or corrupt$"):
        load_model(path)


def test_a_compressed_mat_variable_is_unpacked_within_the_limit(tmp_path, matrices_3dof):
    from hardmount.model import ModelLimits

    path = tmp_path / "m.mat"
    scipy.io.savemat(path, {**matrices_3dof, "K": np.zeros((200, 200))}, do_compression=True)
    assert path.stat().st_size < 20_000  # 320 kB of zeros packed
    with pytest.raises(ModelError, match=r"its compressed variables unpack to more than 100000 bytes$"):
        load_model(path, limits=ModelLimits(max_file_bytes=100_000))
    scipy.io.savemat(path, matrices_3dof, do_compression=True)
    assert_same_matrices(load_model(path, limits=ModelLimits(max_file_bytes=100_000)),
                         MechanicalModel(**matrices_3dof))


@pytest.mark.parametrize("fmt", ["4", "5"])
def test_mat_sizes_of_good_files_pass(tmp_path, model_3dof, fmt):
    from hardmount._files import mat_check_sizes

    path = tmp_path / "m.mat"
    scipy.io.savemat(path, {**model_3dof.to_dict(), **({} if fmt == "4" else {
        "cell": np.array([np.ones(2), np.ones(3)], dtype=object), "s": {"x": 1.0}})}, format=fmt)
    mat_check_sizes(path)  # nested cells and structs walked, v4 headers read
    raw = path.read_bytes()
    path.write_bytes(raw[:-3])
    with pytest.raises(ValueError, match="the file is truncated or corrupt|truncated"):
        mat_check_sizes(path)
