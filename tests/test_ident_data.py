import numpy as np
import pytest
import scipy.io

from conftest import TEST_DATA
from ufmd.ident.data import DataError, Selection, load, parse_column

U = np.array([0.1, -0.2, 0.3, 0.0, 0.5])
Y = np.array([1.0, 1.5, 1.25, 1.0, 0.5])


def test_csv_columns_are_chosen_by_name_and_ts_read_from_the_time_column(tmp_path):
    path = tmp_path / "run.csv"
    rows = "\n".join(f"{0.02 * k:.2f},{u},{9.0},{y}" for k, (u, y) in enumerate(zip(U, Y)))
    path.write_text("t,u_volts,accel,y_rad\n" + rows + "\n")
    record = load(path, Selection(input="u_volts", output="y_rad"))
    np.testing.assert_array_equal(record.u, U)
    np.testing.assert_array_equal(record.y, Y)
    assert record.ts_s == pytest.approx(0.02) and record.ts_origin == "time column 't'"
    assert (record.input_label, record.output_label) == ("u_volts", "y_rad")


def test_a_two_signal_csv_needs_no_choice_and_ts_flag_wins(tmp_path):
    path = tmp_path / "uy.csv"
    path.write_text("u;y\n" + "\n".join(f"{u};{y}" for u, y in zip(U, Y)))
    record = load(path, ts_s=0.05)
    np.testing.assert_array_equal(record.y, Y)
    assert record.ts_s == 0.05 and record.ts_origin == "--ts"


def test_whitespace_text_by_position(tmp_path):
    path = tmp_path / "rec.txt"
    path.write_text("# t u y\n" + "\n".join(f"{k}  {u}\t{y}  7" for k, (u, y) in enumerate(zip(U, Y))))
    record = load(path, Selection(input=1, output=2), ts_s=0.01)
    np.testing.assert_array_equal(record.u, U)
    np.testing.assert_array_equal(record.y, Y)


def test_mat_matrix_and_vector_variables(tmp_path):
    matrix = tmp_path / "m.mat"
    scipy.io.savemat(matrix, {"data": np.column_stack([Y, U]), "Ts": 0.005})
    record = load(matrix, Selection(input=1, output=0))
    np.testing.assert_array_equal(record.u, U)
    assert record.ts_s == 0.005 and record.ts_origin == "variable 'Ts'"
    vectors = tmp_path / "v.mat"
    scipy.io.savemat(vectors, {"volts": U, "angle": Y, "t": 0.1 * np.arange(5)})
    record = load(vectors, Selection(input="volts", output="angle"))
    np.testing.assert_array_equal(record.y, Y)
    assert record.ts_s == pytest.approx(0.1)


def test_npz_vectors_by_name(tmp_path):
    path = tmp_path / "r.npz"
    np.savez(path, u=U, y=Y, ts_s=np.array(0.01))
    record = load(path)
    np.testing.assert_array_equal(record.u, U)
    assert record.ts_s == 0.01


def test_daisy_dat_and_mat_hold_the_same_record():
    dat = load(TEST_DATA / "robot_arm.dat", ts_s=0.01)
    mat = load(TEST_DATA / "robot_arm_dat.mat", ts_s=0.01)
    assert dat.samples == mat.samples == 1024
    np.testing.assert_array_equal(dat.u, mat.u)
    np.testing.assert_array_equal(dat.y, mat.y)
    assert np.std(dat.u) == pytest.approx(0.164, abs=0.005) and np.std(dat.y) == pytest.approx(0.275, abs=0.005)


def test_parse_column():
    assert parse_column("2") == 2 and parse_column(" y_rad ") == "y_rad"


def _csv(tmp_path, text, name="bad.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "text, selection, ts, message",
    [
        ("u,y\n1,2\n3,4\n", Selection(input="u", output="angle"), 0.01, r"no output column named 'angle'; there are 0: 'u', 1: 'y'"),
        ("u,y\n1,2\n3,4\n", Selection(input=0, output=2), 0.01, r"output column 2 does not exist: the file has 2 column\(s\)"),
        ("u,y\n1,2\n3,x\n", Selection(), 0.01, r"line 3, column 'y': 'x' is not a number"),
        ("u,y\n1,2\n3\n", Selection(), 0.01, r"line 3, column 'y': missing \(the line has 1 field\(s\)\)"),
        ("u,y\n1,2\n3,nan\n", Selection(), 0.01, r"column 'y' has 1 non-finite value\(s\), the first at sample 1"),
        ("u,y\n1,2\n3,4\n", Selection(), None, r"no sampling period.*--ts"),
        ("t,u,y\n0,1,2\n0.01,3,4\n0.05,3,4\n", Selection(), None, r"time column 't' is not uniformly sampled"),
        ("a,b,c\n1,2,3\n", Selection(), 0.01, r"3 signal columns.*--input and --output"),
        ("u,y\n1,2\n", Selection(input="u"), 0.01, r"give both --input and --output"),
        ("u,u\n1,2\n", Selection(), 0.01, r"header names column\(s\) \['u'\] more than once"),
        ("u,y\n", Selection(), 0.01, r"a header but no data rows"),
    ],
)
def test_bad_csv_files_and_choices_give_clear_errors(tmp_path, text, selection, ts, message):
    path = _csv(tmp_path, text)
    with pytest.raises(DataError, match=message) as caught:
        load(path, selection, ts)
    assert str(path) in str(caught.value)


def test_bad_container_files_give_clear_errors(tmp_path):
    with pytest.raises(DataError, match="no such file"):
        load(tmp_path / "missing.csv")
    mat = tmp_path / "two.mat"
    scipy.io.savemat(mat, {"a": np.ones((5, 2)), "b": np.ones((5, 3))})
    with pytest.raises(DataError, match=r"choose the matrix with --var.*'a' \(5, 2\), 'b' \(5, 3\)"):
        load(mat, ts_s=0.01)
    with pytest.raises(DataError, match=r"no variable 'c'"):
        load(mat, Selection(variable="c"), 0.01)
    with pytest.raises(DataError, match=r"no vector variable\(s\) \['volts', 'angle'\]"):
        load(mat, Selection(input="volts", output="angle"), 0.01)
    cells = tmp_path / "cell.mat"
    scipy.io.savemat(cells, {"c": np.array([[np.ones(3), np.ones(2)]], dtype=object)})
    with pytest.raises(DataError, match="is not a numeric matrix: it is a MATLAB object, cell or struct"):
        load(cells, Selection(variable="c"), 0.01)
    fake = tmp_path / "fake.mat"
    fake.write_text("not matlab")
    with pytest.raises(DataError, match="not a MATLAB file"):
        load(fake, ts_s=0.01)
    npz = tmp_path / "fake.npz"
    npz.write_bytes(b"\x00\x01")
    with pytest.raises(DataError, match="not a NumPy .npz archive"):
        load(npz, ts_s=0.01)
    binary = tmp_path / "b.dat"
    binary.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(DataError, match="not a text file"):
        load(binary, ts_s=0.01)
