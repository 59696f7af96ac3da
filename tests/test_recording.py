import os

import numpy as np
import pytest
from scipy import io as sio

from hardmount.recording import Recording, RecordingError, load_recording, save_recording

FS = 6400.0
N = 400


@pytest.fixture
def rec_3_2_2():
    """3 floor, 2 payload, 2 actuator channels; values spanning many magnitudes."""
    rng = np.random.default_rng(0)
    scale = 10.0 ** rng.uniform(-9, 3, size=(7, 1))
    x = rng.standard_normal((7, N)) * scale
    return Recording(a0=x[:3], a1=x[3:5], u=x[5:], fs=FS, a0_names=["x", "z", "Rx"],
                     a1_names=["x", "z"], u_names=["1", "2"],
                     metadata={"operator": "BB", "gain": 1.5, "run": [1, 2]})


def assert_same(a, b, rtol=0.0):
    for g in ("a0", "a1", "u"):
        x, y = getattr(a, g), getattr(b, g)
        if x is None:
            assert y is None
        elif rtol == 0.0:
            np.testing.assert_array_equal(y, x)
        else:
            np.testing.assert_allclose(y, x, rtol=rtol, atol=0)
        assert a.names(g) == b.names(g)
    assert a.fs == b.fs
    assert dict(a.metadata) == dict(b.metadata)


# --- the Recording object ---------------------------------------------------------------

def test_recording_basics(rec_3_2_2):
    r = rec_3_2_2
    assert r.n_samples == N
    assert r.duration_s == N / FS
    np.testing.assert_array_equal(r.t, np.arange(N) / FS)
    assert r.a0_names == ("x", "z", "Rx")
    with pytest.raises(ValueError):
        r.a0[0, 0] = 1.0  # read-only copy
    with pytest.raises(TypeError):
        r.metadata["x"] = 1
    plain = Recording(a0=np.zeros((2, 5)), a1=np.zeros((1, 5)), fs=100)
    assert plain.u is None and plain.u_names is None
    assert plain.a0_names == ("ch0", "ch1") and plain.fs == 100.0


def test_recording_validation_messages():
    a0, a1 = np.zeros((2, 10)), np.zeros((1, 10))
    with pytest.raises(RecordingError, match=r"a1 must be 2-D .* got shape \(10,\)"):
        Recording(a0=a0, a1=np.zeros(10), fs=FS)
    with pytest.raises(RecordingError, match="a0 has 10, u has 9"):
        Recording(a0=a0, a1=a1, u=np.zeros((1, 9)), fs=FS)
    bad = a0.copy()
    bad[1, 7] = np.inf
    with pytest.raises(RecordingError, match=r"a0 channel 'z' \(row 1\) has a non-finite value \(inf\) at sample 7"):
        Recording(a0=bad, a1=a1, fs=FS, a0_names=["x", "z"])
    for fs in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(RecordingError, match="fs must be finite and > 0"):
            Recording(a0=a0, a1=a1, fs=fs)
    with pytest.raises(RecordingError, match="fs must be a number"):
        Recording(a0=a0, a1=a1, fs=True)
    with pytest.raises(RecordingError, match=r"a0_names must have one name per row of a0 \(2\), got 3"):
        Recording(a0=a0, a1=a1, fs=FS, a0_names=["x", "y", "z"])
    with pytest.raises(RecordingError, match=r"duplicate a0 channel names \['z'\]"):
        Recording(a0=a0, a1=a1, fs=FS, a0_names=["z", "z"])
    with pytest.raises(RecordingError, match="without surrounding blanks, commas"):
        Recording(a0=a0, a1=a1, fs=FS, a1_names=["a,b"])
    with pytest.raises(RecordingError, match="u_names given"):
        Recording(a0=a0, a1=a1, fs=FS, u_names=["1"])
    with pytest.raises(RecordingError, match="a1 is required"):
        Recording(a0=a0, a1=None, fs=FS)
    with pytest.raises(RecordingError, match="real numeric array"):
        Recording(a0=np.array([["a", "b"]]), a1=a1[:, :2], fs=FS)


# --- round trips ------------------------------------------------------------------------

@pytest.mark.parametrize("ext", [".npz", ".mat"])
def test_binary_round_trip_is_exact(tmp_path, rec_3_2_2, ext):
    back = load_recording(save_recording(rec_3_2_2, tmp_path / f"r{ext}"))
    assert_same(rec_3_2_2, back)


def test_csv_round_trip(tmp_path, rec_3_2_2):
    path = save_recording(rec_3_2_2, tmp_path / "r.csv")
    lines = path.read_text().splitlines()
    assert lines[1] == "# fs = 6400.0"
    assert lines[3] == "t,a0:x,a0:z,a0:Rx,a1:x,a1:z,u:1,u:2"
    back = load_recording(path)
    assert_same(rec_3_2_2, back, rtol=1e-15)
    assert_same(rec_3_2_2, back)  # repr floats: in fact exact


def test_csv_without_time_column(tmp_path, rec_3_2_2):
    path = save_recording(rec_3_2_2, tmp_path / "r.csv", time_column=False)
    assert path.read_text().splitlines()[3].startswith("a0:x,")
    assert_same(rec_3_2_2, load_recording(path))


@pytest.mark.parametrize("ext", [".csv", ".npz", ".mat"])
def test_round_trip_without_u_and_single_channels(tmp_path, ext):
    rec = Recording(a0=np.arange(6.0)[None], a1=-np.arange(6.0)[None], fs=1.0e3,
                    a0_names=["z"], a1_names=["z"])
    back = load_recording(save_recording(rec, tmp_path / f"r{ext}"))
    assert back.u is None
    assert back.a0.shape == (1, 6)
    assert_same(rec, back)


def test_mat_written_by_matlab_style_cells(tmp_path):
    """Names as cell arrays, fs as a 1 x 1 matrix, no metadata variable."""
    a0, a1 = np.ones((2, 8)), np.zeros((1, 8))
    sio.savemat(tmp_path / "m.mat", {"a0": a0, "a1": a1, "fs": np.array([[512.0]]),
                                     "a0_names": np.array(["x", "Rz"], dtype=object),
                                     "a1_names": np.array(["z"], dtype=object)})
    rec = load_recording(tmp_path / "m.mat")
    assert rec.a0_names == ("x", "Rz") and rec.a1_names == ("z",)
    assert rec.fs == 512.0 and dict(rec.metadata) == {}


def test_hand_written_csv_with_integer_fs(tmp_path):
    (tmp_path / "h.csv").write_text("# fs = 4\n# a note\na0:z,a1:z,u:1\n1,2,3\n4,5,6\n\n")
    rec = load_recording(tmp_path / "h.csv")
    np.testing.assert_array_equal(rec.a1, [[2.0, 5.0]])
    assert rec.fs == 4.0 and rec.u_names == ("1",)


def test_unknown_extension(tmp_path, rec_3_2_2):
    with pytest.raises(RecordingError, match=r"unknown recording format '\.txt'.*\.csv, \.npz or \.mat"):
        save_recording(rec_3_2_2, tmp_path / "r.txt")
    (tmp_path / "r.txt").write_text("x")
    with pytest.raises(RecordingError, match="unknown recording format"):
        load_recording(tmp_path / "r.txt")
    with pytest.raises(FileNotFoundError):
        load_recording(tmp_path / "missing.npz")


# --- malformed CSV ----------------------------------------------------------------------

GOOD_CSV = "# fs = 1000\nt,a0:x,a0:z,a1:z\n0.0,1,2,3\n0.001,4,5,6\n0.002,7,8,9\n"


@pytest.mark.parametrize("text, message", [
    (GOOD_CSV.replace(",a1:z", ",u:1"), r"no a1 channels: the header needs at least one 'a1:<name>'"),
    (GOOD_CSV.replace("4,5,6", "4,nan,6"), r"a0 channel 'z' \(row 1\) has a non-finite value \(nan\) at sample 1"),
    (GOOD_CSV.replace("4,5,6", "4,5"), r"line 4: 3 values, but the header has 4 columns"),
    (GOOD_CSV.replace("# fs = 1000\n", "# recorded on a Tuesday\n"), r"missing sampling frequency: expected a comment line '# fs = <Hz>'"),
    (GOOD_CSV.replace("fs = 1000", "fs = -1000"), r"fs must be finite and > 0 Hz, got -1000"),
    (GOOD_CSV.replace("fs = 1000", "fs = 0"), r"fs must be finite and > 0 Hz, got 0"),
    (GOOD_CSV.replace("fs = 1000", "fs = fast"), r"line 1: cannot parse fs 'fast'"),
    (GOOD_CSV.replace("fs = 1000", "fs = 1200"), r"time column disagrees with fs = 1200 Hz at data row 1 \(line 4\)"),
    (GOOD_CSV.replace("0.0,1", "0.5,1"), r"time column disagrees with fs = 1000 Hz at data row 0"),
    (GOOD_CSV.replace("a0:z", "a0:x"), r"line 2: duplicate a0 channel names \['x'\]"),
    (GOOD_CSV.replace("7,8,9", "7,8.0.1,9"), r"line 5, column 'a0:z': cannot parse '8.0.1' as a number"),
    (GOOD_CSV.replace("a1:z", "b1:z"), r"column 4 is named 'b1:z'; expected 't' first or '<group>:<channel>'"),
    ("# fs = 1000\nt,a0:x,a1:z\n", r"no data rows after the header"),
    ("# fs = 1000\n", r"no header line"),
    ("# fs = 1000\n# fs = 2000\na0:x,a1:z\n1,2\n", r"line 2: 'fs' is given twice"),
    ("# fs = 1000\n# metadata = [1]\na0:x,a1:z\n1,2\n", r"metadata must be a JSON object"),
])
def test_malformed_csv(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(RecordingError, match=message) as info:
        load_recording(path)
    assert str(path) in str(info.value)


def test_good_csv_template_loads(tmp_path):
    (tmp_path / "good.csv").write_text(GOOD_CSV)
    rec = load_recording(tmp_path / "good.csv")
    np.testing.assert_array_equal(rec.a0, [[1, 4, 7], [2, 5, 8]])


# --- malformed npz / mat ----------------------------------------------------------------

def good_vars():
    return {"a0": np.ones((2, 5)), "a1": np.zeros((1, 5)), "fs": np.float64(100.0),
            "a0_names": np.array(["x", "z"]), "a1_names": np.array(["z"])}


def write(path, variables):
    if path.suffix == ".npz":
        np.savez(path, **variables)
    else:
        v = dict(variables)
        if "fs" in v and np.ndim(v["fs"]) == 0 and np.asarray(v["fs"]).dtype.kind == "f":
            v["fs"] = np.array([[v["fs"]]])
        sio.savemat(path, v)


def _without(key):
    v = good_vars()
    del v[key]
    return v


def _with(**kw):
    v = good_vars()
    v.update(kw)
    return v


def _nan_a0():
    a0 = np.ones((2, 5))
    a0[1, 3] = np.nan
    return _with(a0=a0)


@pytest.mark.parametrize("ext", [".npz", ".mat"])
@pytest.mark.parametrize("variables, message", [
    (_without("a1"), r"missing a1: no variable 'a1'"),
    (_nan_a0(), r"a0 channel 'z' \(row 1\) has a non-finite value \(nan\) at sample 3"),
    (_with(a1=np.zeros((1, 4))), r"a0 has 5, a1 has 4"),
    (_without("fs"), r"missing sampling frequency: no variable 'fs'"),
    (_with(fs=np.float64(-100.0)), r"fs must be finite and > 0 Hz, got -100"),
    (_with(fs=np.float64(0.0)), r"fs must be finite and > 0 Hz, got 0"),
    (_with(fs=np.array([100.0, 200.0])), r"fs must be one number"),
    (_with(a0_names=np.array(["x", "x"])), r"duplicate a0 channel names \['x'\]"),
    (_with(a0_names=np.array(["x"])), r"a0_names must have one name per row of a0 \(2\), got 1"),
    (_with(a0=np.array([["1", "2"]])), r"a0 must be a real numeric array"),
    (_with(extra=np.ones(3)), r"unexpected variables \['extra'\]"),
    (_with(metadata=np.str_("{not json")), r"metadata is not valid JSON"),
])
def test_malformed_binary(tmp_path, ext, variables, message):
    path = tmp_path / f"bad{ext}"
    write(path, variables)
    with pytest.raises(RecordingError, match=message) as info:
        load_recording(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("ext", [".npz", ".mat"])
def test_good_binary_template_loads(tmp_path, ext):
    write(tmp_path / f"good{ext}", good_vars())
    rec = load_recording(tmp_path / f"good{ext}")
    assert rec.a0_names == ("x", "z") and rec.fs == 100.0


@pytest.mark.parametrize("ext", [".npz", ".mat"])
def test_corrupt_binary_file(tmp_path, ext):
    path = tmp_path / f"junk{ext}"
    path.write_bytes(b"\x00garbage" * 20)
    with pytest.raises(RecordingError, match="not a readable"):
        load_recording(path)


def test_one_dimensional_arrays(tmp_path):
    """npz keeps a 1-D a0 and is refused; MATLAB has no 1-D arrays, so a vector comes back
    as one row (1, N) and here the two names no longer fit."""
    write(tmp_path / "v.npz", _with(a0=np.ones(5)))
    with pytest.raises(RecordingError, match=r"a0 must be 2-D \(n_channels, n_samples\), got shape \(5,\)"):
        load_recording(tmp_path / "v.npz")
    write(tmp_path / "v.mat", _with(a0=np.ones(5)))
    with pytest.raises(RecordingError, match=r"a0_names must have one name per row of a0 \(1\), got 2"):
        load_recording(tmp_path / "v.mat")


def test_npz_with_pickled_objects_is_refused(tmp_path):
    path = tmp_path / "p.npz"
    np.savez(path, **_with(a0=np.array([[1, "a"]], dtype=object)))
    with pytest.raises(RecordingError, match="without pickles"):
        load_recording(path)


# --- hostile files: refused, not coerced; sizes checked before the data is read -------------

def test_npz_fs_true_is_refused(tmp_path):
    write(tmp_path / "b.npz", _with(fs=np.bool_(True)))
    with pytest.raises(RecordingError, match=r"fs must be one number in Hz, got booleans"):
        load_recording(tmp_path / "b.npz")


@pytest.mark.parametrize("ext", [".npz", ".mat"])
def test_boolean_and_complex_signals_are_refused(tmp_path, ext):
    for name, a0, word in (("bool", np.ones((2, 5), dtype=bool), "booleans"),
                           ("complex", np.ones((2, 5)) + 1j, "complex")):
        write(tmp_path / f"{name}{ext}", _with(a0=a0))
        with pytest.raises(RecordingError, match=rf"a0 must be a real numeric array, got .*{word}"):
            load_recording(tmp_path / f"{name}{ext}")


@pytest.mark.parametrize("a0, message", [
    (np.ones((1, 3), dtype=bool), "real numeric array"),
    (np.ma.masked_array(np.ones((1, 3)), mask=[[0, 1, 0]]), "masked array"),
    (np.ones((1, 3)) + 0j, "real numeric array"),
    (np.array([["1", "2", "3"]]), "real numeric array"),
    (np.zeros((1, 3), dtype=[("x", "<f8")]), "real numeric array"),
])
def test_recording_refuses_non_real_arrays(a0, message):
    with pytest.raises(RecordingError, match=message):
        Recording(a0=a0, a1=np.ones((1, 3)), fs=1.0)


def _npz_declaring(path, shape):
    import io
    import zipfile

    fh = io.BytesIO()
    np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": shape})
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("a0.npy", fh.getvalue() + b"\0" * 8)
        z.writestr("a1.npy", fh.getvalue() + b"\0" * 8)
        buf = io.BytesIO()
        np.save(buf, np.float64(100.0))
        z.writestr("fs.npy", buf.getvalue())
    return path


def test_npz_declared_shape_is_checked_before_loading(tmp_path, monkeypatch):
    path = _npz_declaring(tmp_path / "huge.npz", (6, 10**11))
    monkeypatch.setattr(np, "load", lambda *a, **k: pytest.fail("np.load before the header check"))
    with pytest.raises(RecordingError, match=r"a0 declares shape \(6, 100000000000\) .* holds only 8 bytes"):
        load_recording(path)


@pytest.mark.parametrize("ext", [".csv", ".npz", ".mat"])
def test_limits_are_checked_from_headers(tmp_path, monkeypatch, ext):
    from hardmount.recording import RecordingLimits

    rec = Recording(a0=np.ones((3, 40)), a1=np.ones((2, 40)), fs=100.0)
    path = save_recording(rec, tmp_path / f"r{ext}")
    assert load_recording(path).n_samples == 40
    monkeypatch.setattr(np, "loadtxt", lambda *a, **k: pytest.fail("loadtxt before the size check"))
    monkeypatch.setattr(np, "load", lambda *a, **k: pytest.fail("np.load before the size check"))
    import scipy.io

    monkeypatch.setattr(scipy.io, "loadmat", lambda *a, **k: pytest.fail("loadmat before the size check"))
    with pytest.raises(RecordingError, match=r"(40 data lines|declares 40 samples), more than the limit of 39"):
        load_recording(path, limits=RecordingLimits(max_samples=39))
    with pytest.raises(RecordingError, match=r"(3 a0 columns|a0 declares 3 channels), more than the limit of 2"):
        load_recording(path, limits=RecordingLimits(max_channels=2))
    with pytest.raises(RecordingError, match=r"more than the limit of 100 values"):
        load_recording(path, limits=RecordingLimits(max_values=100))


def test_csv_line_longer_than_its_columns_is_refused(tmp_path):
    (tmp_path / "long.csv").write_text("# fs = 10\na0:x,a1:x\n" + "1" * 10_000 + ",2\n")
    with pytest.raises(RecordingError, match=r"line 3 has 10003 bytes, too long for 2 numbers"):
        load_recording(tmp_path / "long.csv")


def test_csv_is_written_by_savetxt_and_read_by_loadtxt(tmp_path, rec_3_2_2, monkeypatch):
    calls = []
    for name in ("savetxt", "loadtxt"):
        real = getattr(np, name)
        monkeypatch.setattr(np, name, lambda *a, _real=real, _name=name, **k: calls.append(_name) or _real(*a, **k))
    assert_same(rec_3_2_2, load_recording(save_recording(rec_3_2_2, tmp_path / "r.csv")))
    assert calls == ["savetxt", "loadtxt"]


@pytest.mark.parametrize("ext", [".csv", ".npz", ".mat"])
def test_non_regular_files_are_refused(tmp_path, ext):
    (tmp_path / f"folder{ext}").mkdir()
    with pytest.raises(RecordingError, match="is a folder"):
        load_recording(tmp_path / f"folder{ext}")
    os.mkfifo(tmp_path / f"pipe{ext}")
    with pytest.raises(RecordingError, match="not a regular file"):
        load_recording(tmp_path / f"pipe{ext}")


def test_mat_v73_is_refused_with_a_way_out(tmp_path):
    head = b"MATLAB 7.3 MAT-file, Platform: GLNXA64".ljust(116, b" ") + b"\0" * 8 + b"\x00\x02IM"
    (tmp_path / "v73.mat").write_bytes(head + b"\0" * 512)
    with pytest.raises(RecordingError, match=r"v7\.3 \(HDF5\) file; save with -v7"):
        load_recording(tmp_path / "v73.mat")
