"""Plant files (hardmount.load_plant / save_plant, docs/plant-format.md): every form in every
format round-trips to the frequency response of the object written; files as MATLAB writes
them (scipy.io.savemat of num/den cell arrays in descending powers of z, delays, names; A to
D; an frd's Frequency in rad/s) load to the response MATLAB means, evaluated here from the
arrays directly; bad files are refused in one line; the docs list the code's keys."""
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.io

import hardmount as hm
from hardmount.plant_file import KEYS, PlantError

DT = 1 / 2000.0
F = np.geomspace(1.0, 990.0, 120)


def _mimo():
    """2 outputs x (1 floor + 2 actuators): shared modes per output, delays 0 to 5, zeros at
    z = 1 and outside the unit circle, one element absent."""
    a = [np.real(np.poly([0.98 * np.exp(0.2j), 0.98 * np.exp(-0.2j), 0.5])),
         np.real(np.poly([0.95 * np.exp(0.6j), 0.95 * np.exp(-0.6j)]))]
    B = [[[0.02, 0.01], np.convolve([1, -2, 1], [0.4, 0.7]).tolist(), [0.0]],
         [[0.05], [0.3, -0.2], np.convolve([1, -1], [1.0, 1.5]).tolist()]]
    A = [[a[0].tolist()] * 3, [a[1].tolist()] * 3]
    return hm.discrete_tf_matrix(B, A, dt=DT, delay=[[1, 3, 0], [0, 5, 2]])


@pytest.mark.parametrize("ext", [".toml", ".npz", ".mat"])
def test_transfer_functions_round_trip(tmp_path, ext):
    tf = _mimo()
    path = hm.save_plant(tmp_path / f"p{ext}", tf, n_ref=1, input_names=["floor", "u1", "u2"],
                         output_names=["z", "rx"], name="rig")
    back = hm.load_plant(path)
    assert (back.form, back.n_ref, back.n_act, back.n_sens, back.name) == ("tf", 1, 2, 2, "rig")
    assert back.input_names == ("floor", "u1", "u2") and back.output_names == ("z", "rx")
    assert np.array_equal(back.system.delay, tf.delay)
    # against the object written, evaluated from b, a and the delays
    assert np.max(np.abs(back.freqresp(F) - tf.freqresp(F))) <= 1e-12 * np.max(np.abs(tf.freqresp(F)))
    # the split: P1 the a0 column, P2hat the actuators'
    assert np.array_equal(back.p1.freqresp(F), tf.freqresp(F)[:, :1])
    assert np.array_equal(back.p2hat.freqresp(F), tf.freqresp(F)[:, 1:])


@pytest.mark.parametrize("ext", [".toml", ".npz", ".mat"])
def test_state_spaces_round_trip(tmp_path, ext):
    rng = np.random.default_rng(2)
    A = np.diag([0.9, -0.5, 0.3]) + 0.05 * rng.standard_normal((3, 3))
    ss = hm.StateSpace(A, rng.standard_normal((3, 2)), rng.standard_normal((2, 3)), rng.standard_normal((2, 2)),
                       DT, "direct")
    back = hm.load_plant(hm.save_plant(tmp_path / f"s{ext}", ss, n_ref=1))
    assert back.form == "ss" and back.input_names == ("a0_1", "u_1") and back.output_names == ("a1_1", "a1_2")
    z = np.exp(2j * np.pi * F * DT)
    want = np.array([ss.C @ np.linalg.solve(zk * np.eye(3) - ss.A, ss.B) + ss.D for zk in z]).transpose(1, 2, 0)
    assert np.max(np.abs(back.freqresp(F) - want)) <= 1e-12 * np.max(np.abs(want))
    cont = hm.StateSpace(np.array([[-3.0, 40.0], [-40.0, -3.0]]), [[1.0], [0.0]], [[0.0, 2.0]], [[0.1]])
    back = hm.load_plant(hm.save_plant(tmp_path / f"c{ext}", cont))
    assert not back.is_discrete and np.allclose(back.freqresp(F), cont.freqresp(F), rtol=1e-13, atol=0)


@pytest.mark.parametrize("ext", [".toml", ".npz", ".mat"])
def test_measured_responses_are_fitted_and_round_trip(tmp_path, ext):
    tf = _mimo()
    f = np.geomspace(2.0, 900.0, 300)
    H = tf.freqresp(f)
    toml = tmp_path / "m.toml"
    lines = [f"dt = {DT!r}", "n_ref = 1", f"freq_hz = {f.tolist()!r}", f"H_real = {H.real.tolist()!r}",
             f"H_imag = {H.imag.tolist()!r}"]
    toml.write_text("\n".join(lines) + "\n")
    plant = hm.load_plant(toml)
    assert plant.form == "frf" and plant.fit_error < 1e-6
    # a rational plant of 10 poles with delays up to 7 samples: fitted to its own response
    assert np.max(np.abs(plant.freqresp(F) - tf.freqresp(F))) <= 1e-5 * np.max(np.abs(tf.freqresp(F)))
    back = hm.load_plant(hm.save_plant(tmp_path / f"again{ext}", plant))
    assert back.form == "frf" and back.order == plant.order
    assert np.max(np.abs(back.freqresp(F) - plant.freqresp(F))) <= 1e-9 * np.max(np.abs(plant.freqresp(F)))


def _cell(*rows):
    c = np.empty((len(rows), len(rows[0])), dtype=object)
    for i, r in enumerate(rows):
        for j, v in enumerate(r):
            c[i, j] = np.atleast_1d(np.asarray(v, dtype=float))
    return c


def _names(*names):
    c = np.empty((len(names), 1), dtype=object)
    for k, n in enumerate(names):
        c[k, 0] = n
    return c


def test_a_matlab_tf_loads_as_matlab_means_it(tmp_path):
    """num/den in descending powers of z, of unequal lengths (as typed), MIMO as cell arrays,
    with InputDelay, OutputDelay and IODelay, names with MATLAB's '' for an unnamed input:
    H_ij(z) = z^-(in_j + out_i + io_ij) num_ij(z) / den_ij(z), evaluated here with polyval in z."""
    num = _cell([[0.5, 0.2], [1.0, -1.0, 0.0]], [[2.0], [0.0, 0.3, 0.1, 0.05]])
    den = _cell([[1.0, -0.9, 0.2], [1.0, -0.5, 0.1]], [[1.0, 0.4], [1.0, -1.2, 0.61, -0.1]])
    io = np.array([[0, 2], [1, 0]])
    ind, outd = np.array([[1], [0]]), np.array([[0], [3]])
    path = tmp_path / "p.mat"
    scipy.io.savemat(path, {"num": num, "den": den, "Ts": DT, "IODelay": io.astype(float),
                            "InputDelay": ind.astype(float), "OutputDelay": outd.astype(float),
                            "InputName": _names("floor", ""), "OutputName": _names("z", "rx"),
                            "n_ref": 1.0, "P": np.ones(3)})  # P: another workspace variable, ignored
    plant = hm.load_plant(path)
    z = np.exp(2j * np.pi * F * DT)
    want = np.zeros((2, 2, F.size), complex)
    for i in range(2):
        for j in range(2):
            d = ind[j, 0] + outd[i, 0] + io[i, j]
            want[i, j] = z ** -d * np.polyval(num[i, j], z) / np.polyval(den[i, j], z)
    assert np.max(np.abs(plant.freqresp(F) - want)) <= 1e-12 * np.max(np.abs(want))
    assert plant.input_names == ("floor", "u_1") and plant.output_names == ("z", "rx") and plant.n_ref == 1
    # a SISO row vector (tfdata(P, 'v')) and the ss and frd forms
    scipy.io.savemat(path, {"num": np.array([[0.0, 1.0, 0.5]]), "den": np.array([[1.0, -0.9, 0.2]]), "Ts": DT})
    siso = hm.load_plant(path)
    want = (np.polyval([0.0, 1.0, 0.5], z) / np.polyval([1.0, -0.9, 0.2], z))[None, None]
    assert np.max(np.abs(siso.freqresp(F) - want)) <= 1e-12 * np.max(np.abs(want)) and siso.system.delay[0, 0] == 1


def test_matlab_ss_and_frd_load(tmp_path):
    A = np.array([[0.9, 0.2], [-0.2, 0.9]])
    B, C, D = np.array([[1.0, 0.0], [0.5, 1.0]]), np.array([[1.0, -1.0]]), np.array([[0.0, 0.2]])
    scipy.io.savemat(tmp_path / "s.mat", {"A": A, "B": B, "C": C, "D": D, "Ts": DT, "InputDelay": np.zeros((2, 1)),
                                          "n_ref": 1.0})
    s = hm.load_plant(tmp_path / "s.mat")
    z = np.exp(2j * np.pi * F * DT)
    want = np.array([C @ np.linalg.solve(zk * np.eye(2) - A, B) + D for zk in z]).transpose(1, 2, 0)
    assert s.form == "ss" and np.max(np.abs(s.freqresp(F) - want)) <= 1e-13 * np.max(np.abs(want))
    # an frd: Frequency in rad/s (MATLAB's default unit), ResponseData q x p x n_freq
    f = np.geomspace(2.0, 900.0, 200)
    H = np.array([C @ np.linalg.solve(zk * np.eye(2) - A, B) + D for zk in np.exp(2j * np.pi * f * DT)])
    scipy.io.savemat(tmp_path / "g.mat", {"Frequency": 2 * np.pi * f[:, None], "ResponseData": H.transpose(1, 2, 0),
                                          "Ts": DT, "n_ref": 1.0})
    g = hm.load_plant(tmp_path / "g.mat")
    assert g.form == "frf" and g.order == 2
    assert np.max(np.abs(g.freqresp(F) - want)) <= 1e-8 * np.max(np.abs(want))
    scipy.io.savemat(tmp_path / "h.mat", {"Frequency": f, "FrequencyUnit": "Hz", "ResponseData": H.transpose(1, 2, 0),
                                          "Ts": DT, "order": 2.0})
    assert np.max(np.abs(hm.load_plant(tmp_path / "h.mat").freqresp(F) - want)) <= 1e-8 * np.max(np.abs(want))


def test_reference_inputs_by_name_move_first(tmp_path):
    tf = _mimo()
    path = tmp_path / "r.toml"
    hm.save_plant(path, tf, input_names=["u1", "floor", "u2"])
    text = path.read_text().replace("n_ref = 0", 'reference_inputs = ["floor"]')
    path.write_text(text)
    plant = hm.load_plant(path)
    assert plant.n_ref == 1 and plant.input_names == ("floor", "u1", "u2")
    assert np.array_equal(plant.freqresp(F), tf.freqresp(F)[:, [1, 0, 2]])


GOOD = 'dt = 0.0005\nn_ref = 1\nb = [[[0.1], [1.0, 0.5]]]\na = [[[1.0, -0.5], [1.0, -0.5]]]\n'


@pytest.mark.parametrize("text, words", [
    ("dt = 0.0005\n", "no plant in it"),
    (GOOD.replace("dt = 0.0005\n", ""), "needs its sample time"),
    (GOOD.replace("-0.5], [1.0, -0.5]", "-1.5], [1.0, -0.5]"), "element [0][0] is unstable"),
    (GOOD.replace("[[1.0, -0.5], [1.0, -0.5]]", "[[0.0, 1.0], [1.0, -0.5]]"), "a[0][0][0] must be nonzero"),
    (GOOD.replace("[0.1]", "[true]"), "true/false"),
    (GOOD.replace("[0.1]", '["x"]'), "strings"),
    (GOOD + "delay = [[0, -1]]\n", "delay must be whole numbers"),
    (GOOD + "delay = [[0, 1.5]]\n", "delay must be whole numbers"),
    (GOOD + "delay = [[0, 100000]]\n", "from 0 to 65536"),
    (GOOD + "delay = [0, 1, 2]\n", "one number or a 1 x 2 matrix"),
    (GOOD.replace("n_ref = 1", "n_ref = 2"), "at least one input must be an actuator"),
    (GOOD + 'input_names = ["x", "x"]\n', "names 'x' twice"),
    (GOOD + 'input_names = ["x"]\n', "must have 2 names"),
    (GOOD + 'output_names = ["a b,c"]\n', "not a channel name"),
    (GOOD + 'reference_inputs = ["x"]\n', "both n_ref and reference_inputs"),
    (GOOD.replace("n_ref = 1\n", 'reference_inputs = ["x"]\ninput_names = ["f", "u"]\n'), "not an input"),
    (GOOD + "delays = 3\n", "unknown key 'delays'"),
    (GOOD + "A = [[0.5]]\n", "mixes the ss and tf forms"),
    ("A = [[0.5, 0], [0, 1.5]]\nB = [[1], [1]]\nC = [[1, 1]]\nD = [[0]]\ndt = 0.001\n", "plant is unstable"),
    ("A = [[0.5]]\nB = [[1, 2]]\nC = [[1], [2]]\nD = [[0]]\ndt = 0.001\n", "D must have shape (2, 2)"),
    ("A = [[0.5]]\nB = [[1]]\nC = [[1]]\nD = [[0]]\ndt = 0.001\ninput_delay = [2]\n", "delays belong to"),
    ("A = [[-1.0]]\nB = [[1]]\nC = [[1]]\nD = [[0]]\ndt = -1\n", "dt must be the sample time"),
    ("freq_hz = [1, 3, 2, 4]\nH_real = [1, 1, 1, 1]\nH_imag = [0, 0, 0, 0]\n", "strictly increasing"),
    ("freq_hz = [1, 2, 3, 4]\nH_real = [1, 1, 1]\nH_imag = [0, 0, 0]\n", "one response per frequency"),
    ("freq_hz = [1, 2, 3, 600]\nH_real = [1, 1, 1, 1]\nH_imag = [0, 0, 0, 0]\ndt = 0.001\n", "Nyquist"),
    ("freq_hz = [1, 2, 3, 4]\nH_real = [1, 1, 1, 1]\nH_imag = [0, 0, 0]\n", "same shape"),
    ("freq_hz = [1, 2, 3, 4]\nH_real = [1, 1, 1, 1]\nH_imag = [0, 0, 0, 0]\norder = 0\n", "order must be"),
    ("b = [[[1.0]]\n", "not valid TOML"),
])
def test_bad_files_are_refused_in_one_line(tmp_path, text, words):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(PlantError) as err:
        hm.load_plant(path)
    msg = str(err.value)
    assert words in msg and "\n" not in msg and msg.startswith("plant file"), msg


def test_bad_npz_and_mat_files_are_refused_in_one_line(tmp_path):
    cases = {}
    np.savez(tmp_path / "complex.npz", freq_hz=np.arange(1.0, 5.0), H_real=np.ones(4), H_imag=np.ones(4) * 1j)
    cases["complex.npz"] = "H_real and H_imag"
    np.savez(tmp_path / "pickled.npz", b=np.array([[1, "a"]], dtype=object), a=np.ones(1), dt=0.001)
    cases["pickled.npz"] = "without pickles"
    np.savez(tmp_path / "b2d.npz", b=np.ones((2, 2)), a=np.ones((2, 2)), dt=0.001)
    cases["b2d.npz"] = "3-D array (q, p, n_coefficients)"
    scipy.io.savemat(tmp_path / "ts.mat", {"num": np.array([[1.0]]), "den": np.array([[1.0, -0.5]]), "Ts": -1.0})
    cases["ts.mat"] = "unspecified sample time"
    scipy.io.savemat(tmp_path / "improper.mat", {"num": np.array([[1.0, 2.0, 3.0]]), "den": np.array([[1.0, -0.5]]),
                                                 "Ts": 0.001})
    cases["improper.mat"] = "improper"
    scipy.io.savemat(tmp_path / "noden.mat", {"num": np.array([[1.0]]), "Ts": 0.001})
    cases["noden.mat"] = "den is missing"
    scipy.io.savemat(tmp_path / "unit.mat", {"Frequency": np.arange(1.0, 9.0), "FrequencyUnit": "rpm",
                                             "ResponseData": np.ones((1, 1, 8))})
    cases["unit.mat"] = "FrequencyUnit 'rpm'"
    scipy.io.savemat(tmp_path / "logical.mat", {"A": np.ones((1, 1), bool), "B": np.ones((1, 1)),
                                                "C": np.ones((1, 1)), "D": np.ones((1, 1))})
    cases["logical.mat"] = "true/false"
    (tmp_path / "garbage.mat").write_bytes(b"\0garbage" * 40)
    cases["garbage.mat"] = "cannot read the MAT file"
    (tmp_path / "plant.json").write_text("{}")
    cases["plant.json"] = "unknown plant file type"
    for name, words in cases.items():
        with pytest.raises(PlantError) as err:
            hm.load_plant(tmp_path / name)
        assert words in str(err.value) and "\n" not in str(err.value), (name, str(err.value))
    with pytest.raises(PlantError, match="does not exist"):
        hm.load_plant(tmp_path / "missing.toml")


def test_the_docs_list_the_keys_of_the_code():
    text = (Path(__file__).resolve().parents[1] / "docs" / "plant-format.md").read_text()
    table = text[text.index("| key (TOML, NPZ) |"):].split("\n\n")[0].splitlines()[2:]
    rows = []
    for line in table:
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows.append(tuple(re.sub(r"`", "", c) if c != "—" else "" for c in cells[:3]))
    assert rows == [(k.name, k.mat, k.form) for k in KEYS]
    # every key the reader knows is in KEYS (the reader's names come from it)
    from hardmount import plant_file

    assert plant_file._NAMES == {k.name for k in KEYS if k.name}
    assert plant_file._MAT_NAMES == {k.mat for k in KEYS if k.mat}


def test_a_measured_accelerometer_response_keeps_its_zeros_at_one(tmp_path):
    """P2 = z^-3 (1 - z^-1)^2 (...) / a measured at 300 frequencies: with zeros_at_one = 2 the
    fit's actuator column has the factor exactly (a transfer function), the design takes it
    as it takes the true plant (the same update and basis), and the tuned run on the true
    plant is the same."""
    from test_identify import _true

    tf, _ = _true()
    f = np.geomspace(2.0, 990.0, 300)
    H = tf.freqresp(f)
    path = tmp_path / "acc.toml"
    path.write_text(f"dt = {DT!r}\nn_ref = 1\nzeros_at_one = 2\nfreq_hz = {f.tolist()!r}\n"
                    f"H_real = {H.real.tolist()!r}\nH_imag = {H.imag.tolist()!r}\n")
    plant = hm.load_plant(path)
    assert plant.form == "frf" and plant.zeros_at_one == 2 and isinstance(plant.system, hm.DiscreteTf)
    _, rem = np.polydiv(plant.p2hat.elements[0][0].b, [1.0, -2.0, 1.0])
    assert np.max(np.abs(rem)) <= 1e-14 * np.max(np.abs(plant.p2hat.elements[0][0].b))
    assert np.max(np.abs(plant.freqresp(F) - tf.freqresp(F))) <= 1e-8 * np.max(np.abs(tf.freqresp(F)))
    back = hm.load_plant(hm.save_plant(tmp_path / "again.npz", plant))
    assert back.zeros_at_one == 2 and np.allclose(back.freqresp(F), plant.freqresp(F), rtol=1e-9, atol=0)
    from hardmount.plant_file import plant_design

    out = []
    for p2 in (plant, hm.make_plant(tf, n_ref=1)):
        d = plant_design(p2)
        tuned = hm.simulate(d, 10.0, plant=tf, seed=2)
        out.append((d.update, d.basis, float(np.mean(tuned.J[-20:]))))
    assert out[0][:2] == out[1][:2] and out[0][2] == pytest.approx(out[1][2], rel=1e-3)
    path.write_text(path.read_text().replace(f"dt = {DT!r}", "dt = 0"))
    with pytest.raises(PlantError, match="zeros_at_one needs a discrete fit"):
        hm.load_plant(path)


@pytest.mark.parametrize("ext", [".toml", ".npz", ".mat"])
def test_the_writer_writes_only_keys_of_the_table(tmp_path, ext):
    """Every variable save_plant writes is a key of KEYS under the name for its format."""
    import tomllib

    tf = _mimo()
    f = np.geomspace(2.0, 900.0, 60)
    frf = hm.load_plant(hm.save_plant(tmp_path / "m.toml", tf))  # written as tf, read back
    fitted = tmp_path / "f.toml"
    H = tf.freqresp(f)
    fitted.write_text(f"dt = {DT!r}\nn_ref = 1\norder = 10\nfreq_hz = {f.tolist()!r}\nH_real = {H.real.tolist()!r}\n"
                      f"H_imag = {H.imag.tolist()!r}\n")
    names = {k.mat if ext == ".mat" else k.name for k in KEYS} - {""}
    for k, plant in enumerate((frf, hm.make_plant(tf.to_state_space(), n_ref=1), hm.load_plant(fitted))):
        path = hm.save_plant(tmp_path / f"w{k}{ext}", plant)
        if ext == ".toml":
            written = set(tomllib.loads(path.read_text()))
        elif ext == ".npz":
            written = set(np.load(path).files)
        else:
            written = {v for v in scipy.io.loadmat(path) if not v.startswith("__")}
        assert written <= names, written - names
        assert {"dt" if ext != ".mat" else "Ts", "n_ref"} <= written
