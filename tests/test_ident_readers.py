"""Each reader on files written here in its format, as labs publish them: CSV with a quoted
header, a trailing comma and Ts in its first row only; metadata lines and rows; whitespace .dat;
MATLAB v4, v6, v7 (compressed) and v7.3 (HDF5, written with h5py in MATLAB's layout); .npz."""

import h5py
import numpy as np
import pytest
import scipy.io

from ufmd.ident.data import DataError, Selection, load

N = 64
RNG = np.random.default_rng(7)
U = RNG.standard_normal(N).tolist()
Y = RNG.standard_normal(N).tolist()


def _rows(*columns):
    return [",".join(repr(float(v)) for v in row) for row in zip(*columns)]


def test_a_published_benchmark_csv_with_quoted_header_trailing_comma_and_ts_in_the_first_row(tmp_path):
    """The file of the report: `line 2, column '': '' is not a number` before it was read so."""
    path = tmp_path / "benchmark.csv"
    rows = _rows(U, U[::-1], Y, Y[::-1])
    body = [rows[0] + ",4,"] + [row + ",," for row in rows[1:]]
    path.write_text('"uEst","uVal","yEst","yVal","Ts",\n' + "\n".join(body) + "\n")
    record = load(path, Selection(input="uEst", output="yEst"))
    np.testing.assert_array_equal(record.u, U)
    np.testing.assert_array_equal(record.y, Y)
    assert record.ts_s == 4.0 and record.ts_origin == "column 'Ts', line 2"
    validation = load(path, Selection(input="uVal", output="yVal"))
    np.testing.assert_array_equal(validation.y, Y[::-1])


def test_metadata_lines_and_rows_give_the_period_the_columns_the_units_and_the_loop(tmp_path):
    path = tmp_path / "run.csv"
    header = "# ufmd run file\n# ts_s = 0.001\n# input: volts\n# output = angle\n# loop = closed\n"
    path.write_text(header + "# units: volts=V, angle=rad\nt_s;volts;angle\n" + "\n".join(
        f"{0.001 * k};{u!r};{y!r}" for k, (u, y) in enumerate(zip(U, Y))) + "\n")
    record = load(path, ts_s=None)
    np.testing.assert_array_equal(record.u, U)
    assert record.ts_s == pytest.approx(0.001) and record.ts_origin == "time column 't_s'"
    assert (record.input_unit, record.output_unit) == ("V", "rad")
    assert record.output_axis == "angle [rad]"
    assert record.loop == "closed" and "line 5" in record.loop_origin
    rows = tmp_path / "rows.csv"
    rows.write_text("Sampling frequency\nfs,50\nu [N m],y (m/s^2)\n" + "\n".join(_rows(U, Y)) + "\n")
    record = load(rows)
    assert record.ts_s == 0.02 and record.ts_origin == "fs, line 2"
    assert (record.input_unit, record.output_unit) == ("N m", "m/s^2")
    assert load(rows, Selection(input="u", output="y")).input_label == "u [N m]"


def test_a_ufmd_recording_is_closed_loop_with_its_units_from_the_telemetry_schema(tmp_path):
    path = tmp_path / "rec.csv"
    path.write_text("t_s,r_rad,y_rad,u_volts\n" + "\n".join(
        f"{0.01 * k:.2f},0.3,{y!r},{u!r}" for k, (u, y) in enumerate(zip(U, Y))) + "\n")
    record = load(path, Selection(input="u_volts", output="y_rad"))
    assert (record.input_unit, record.output_unit, record.loop) == ("V", "rad", "closed")
    assert "r_rad" in record.loop_origin


def test_whitespace_dat_with_comments_and_a_header_row(tmp_path):
    path = tmp_path / "rec.dat"
    path.write_text("% DaISy-like record\n% Ts = 0.1\n  time  torque  accel\n" + "\n".join(
        f"{0.1 * k:.1f}\t{u!r}   {y!r}" for k, (u, y) in enumerate(zip(U, Y))) + "\n")
    record = load(path, Selection(input="torque", output="accel"))
    np.testing.assert_array_equal(record.y, Y)
    assert record.ts_s == pytest.approx(0.1) and record.ts_origin == "time column 'time'"
    bare = tmp_path / "bare.dat"
    bare.write_text("\n".join(f"{u!r} {y!r}" for u, y in zip(U, Y)))
    record = load(bare, ts_s=0.5)
    np.testing.assert_array_equal(record.u, U)
    assert record.output_axis == "column 1 (no unit given)"


@pytest.mark.parametrize("version, compress", [("4", False), ("5", False), ("5", True)], ids=["v4", "v6", "v7"])
def test_mat_files_v4_to_v7(tmp_path, version, compress):
    path = tmp_path / "rec.mat"
    scipy.io.savemat(path, {"u": np.array(U)[:, None], "y": np.array(Y)[:, None], "Ts": np.array([[0.01]])}, format=version,
                     do_compression=compress)
    record = load(path, Selection(input="u", output="y"))
    np.testing.assert_array_equal(record.u, U)
    np.testing.assert_array_equal(record.y, Y)
    assert record.ts_s == 0.01 and record.ts_origin == "variable 'Ts'"


def _matlab_v73(path, variables):
    """What MATLAB's `save -v7.3` writes: a 512-byte user block with the MAT header, then HDF5
    datasets transposed and tagged with their class; char arrays as UTF-16 code units."""
    with h5py.File(path, "w", userblock_size=512) as f:
        for name, value in variables.items():
            if isinstance(value, str):
                data = f.create_dataset(name, data=np.array([[ord(c)] for c in value], dtype=np.uint16))
                data.attrs["MATLAB_class"] = np.bytes_("char")
                data.attrs["MATLAB_int_decode"] = np.int32(2)
            else:
                data = f.create_dataset(name, data=np.atleast_2d(np.asarray(value, dtype=float)).T)
                data.attrs["MATLAB_class"] = np.bytes_("double")
        cell = f.create_group("notes")
        cell.attrs["MATLAB_class"] = np.bytes_("struct")
    text = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Wed Dec 16 18:00:00 2026 HDF5 schema 1.00 ."
    with open(path, "r+b") as f:
        f.write(text.ljust(116) + b" " * 8 + b"\x00\x02IM")


def test_mat_v73_through_h5py(tmp_path):
    path = tmp_path / "rec73.mat"
    _matlab_v73(path, {"data": np.column_stack([U, Y]), "Ts": 0.002})
    record = load(path, Selection(input=0, output=1))
    np.testing.assert_array_equal(record.u, U)
    np.testing.assert_array_equal(record.y, Y)
    assert record.ts_s == 0.002 and (record.input_unit, record.output_unit) == ("", "")
    vectors = tmp_path / "vectors73.mat"
    _matlab_v73(vectors, {"volts": np.array(U)[:, None], "angle": np.array(Y)[:, None], "fs": 500.0, "units": "volts=V,angle=rad"})
    record = load(vectors, Selection(input="volts", output="angle"))
    np.testing.assert_array_equal(record.y, Y)
    assert record.ts_s == pytest.approx(0.002) and record.output_unit == "rad"
    with pytest.raises(DataError, match="variable 'notes' is not a numeric matrix: it is a MATLAB object, cell or"):
        load(vectors, Selection(variable="notes"), 0.01)


def test_npz_with_metadata_variables(tmp_path):
    path = tmp_path / "rec.npz"
    np.savez(path, u=U, y=Y, ts_s=np.array(0.01), input=np.array("u"), output=np.array("y"), loop=np.array("open"))
    record = load(path)
    np.testing.assert_array_equal(record.u, U)
    assert record.ts_s == 0.01 and record.loop == "open"


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("a.csv", b"u,y\n1,2\n3,4\n", r"no sampling period"),
        ("b.csv", b"# ts_s = fast\nu,y\n1,2\n", r"line 1: ts_s = 'fast' is not a number"),
        ("c.csv", b"# Ts = -1\nu,y\n1,2\n", r"line 1: Ts = -1.0 is not a sampling period > 0 s"),
        ("d.csv", b"# loop = maybe\nu,y\n1,2\n", r"loop = 'maybe': expected one of open, closed"),
        ("e.csv", b"# units: u V\nu,y\n1,2\n", r"expected name=unit pairs"),
        ("f.csv", b"u,y\n1,2,3\n", r"line 2 has 3 fields, the header 2"),
        ("g.csv", b'"u","y",\n1,2,\n3,oops,\n', r"line 3, column 'y': 'oops' is not a number"),
        ("h.csv", b'"u,y\n1,2\n', r"no data rows"),
        ("i.mat", b"MATLAB 5.0 MAT-file" + b"\x00" * 200, r"not a MATLAB file scipy can read"),
        ("j.mat", b"\x89HDF\r\n\x1a\n" + b"\x00" * 100, r"not a MATLAB v7.3 \(HDF5\) file h5py can read"),
        ("k.npz", b"PK\x03\x04" + b"\x00" * 40, r"not a NumPy .npz archive"),
        ("l.dat", b"\xff\xfe\x00\x81", r"not a text file"),
    ],
)
def test_malformed_files_give_a_data_error_naming_the_file_and_place(tmp_path, name, content, message):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(DataError, match=message) as caught:
        load(path, Selection(input=0, output=1) if name.endswith("mat") else Selection())
    assert str(path) in str(caught.value)
