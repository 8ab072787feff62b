"""`ufmd identify` end to end, into a temporary folder."""

import json
import shutil

import numpy as np
import pytest

from conftest import TEST_DATA
from ufmd.arx import load_model
from ufmd.cli import main


def test_identify_writes_summaries_models_and_figures(tmp_path, capsys):
    out = tmp_path / "out"
    code = main([
        "identify", str(TEST_DATA / "robot_arm_dat.mat"), "--ts", "0.01", "--orders", "2-5",
        "--methods", "ls,csa,fpa", "--generations", "100", "--out", str(out), "--figures", "--progress",
    ])
    captured = capsys.readouterr()
    assert code == 0
    assert "Cuckoo Search (csa): N=20, G=100" in captured.out
    assert "best fpa: ARX(" in captured.out
    assert "12/12" in captured.err  # the progress bar reached the end
    summary = json.loads((out / "summary.json").read_text())
    assert summary["data"]["ts_s"] == 0.01 and summary["data"]["split"] == 400
    assert len(summary["rows"]) == 12
    five = next(r for r in summary["rows"] if r["method"] == "ls" and r["order"] == 5)
    assert five["stability"] == "unstable" and "UNSTABLE although" in five["notes"][0]
    assert summary["warnings"] == [] and summary["feedback_test"]["feedback"] is False
    assert five["free_run_fit_percent"] is None or five["free_run_fit_percent"] < 0
    lines = (out / "summary.csv").read_text().splitlines()
    assert lines[0].startswith("method,order,na,nb,nk,modelling_mse,validation_mse,correlation,stability")
    assert len(lines) == 13
    assert "| order | modelling MSE | validation MSE | residuals | stability |" in (out / "summary.md").read_text()
    for method in ("ls", "csa", "fpa"):
        model = load_model(out / f"best_{method}.toml")
        assert model.is_stable() and model.ts_s == 0.01
        for figure in ("fit", "error", "residuals", "poles"):
            assert (out / f"{method}_{figure}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "convergence.png").exists() and (out / "mse_by_order.png").exists()
    assert len(list(out.glob("*.png"))) == 14


def test_identify_from_a_csv_with_named_columns_without_figures(tmp_path, capsys):
    source = (TEST_DATA / "robot_arm.dat").read_text().split()
    rows = [f"{0.01 * k:.2f},{source[2 * k]},{source[2 * k + 1]}" for k in range(len(source) // 2)]
    data = tmp_path / "run.csv"
    data.write_text("t,torque,accel\n" + "\n".join(rows) + "\n")
    out = tmp_path / "csv"
    code = main(["identify", str(data), "--input", "torque", "--output", "accel", "--orders", "2",
                 "--methods", "ls", "--split", "0.5", "--out", str(out)])
    text = capsys.readouterr().out
    assert code == 0 and "Ts = 0.01 s (time column 't')" in text and "validation from 512" in text
    assert not list(out.glob("*.png")) and (out / "best_ls.toml").exists()  # figures only with --figures


def test_identify_with_a_separate_validation_record_and_the_mean_removed(tmp_path, capsys):
    columns = np.loadtxt(TEST_DATA / "robot_arm.dat")
    data, validation = tmp_path / "est.csv", tmp_path / "val.csv"
    for path, rows in ((data, columns[:600]), (validation, columns[600:])):
        path.write_text("# units: u=N m, y=m/s^2\nu,y\n" + "\n".join(f"{u + 5.0:.9g},{y - 2.0:.9g}" for u, y in rows) + "\n")
    out = tmp_path / "out"
    code = main(["identify", str(data), "--ts", "0.01", "--validate", str(validation), "--detrend", "mean",
                 "--orders", "2-4", "--methods", "ls", "--out", str(out), "--figures"])
    text = capsys.readouterr().out
    assert code == 0
    assert "u = u [N m], y = y [m/s^2]" in text and "mean removed" in text
    assert f"validation on {validation} (424 samples)" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["data"]["validation"] == {"source": str(validation), "samples": 424}
    assert summary["data"]["treatment"] == "mean removed" and summary["data"]["split"] == 600
    assert (out / "ls_fit.png").exists()


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--split", "1.0"], "a fraction of the record, in (0, 1); to split at a sample, use --split-at"),
        (["--split", "400"], "use --split-at"),
        (["--split-at", "0.5"], "expected a sample index"),
        (["--split", "0.5", "--split-at", "400"], "not allowed with argument"),
    ],
)
def test_a_split_is_given_unambiguously(capsys, arguments, message):
    with pytest.raises(SystemExit) as caught:
        main(["identify", str(TEST_DATA / "robot_arm.dat"), "--ts", "0.01", *arguments])
    assert caught.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--ts", "0.01", "--output", "7", "--input", "0"], "output column 7 does not exist"),
        ([], "no sampling period"),
        (["--ts", "0.01", "--split-at", "5000"], "leaves no validation data"),
        (["--ts", "0.01", "--figures"], "--figures needs --out DIR"),
        (["--ts", "0.01", "--near-unit", "1.2"], "near-unit radius 1.2: expected a pole magnitude in (0, 1)"),
        (["--ts", "0.01", "--validate", "x.csv", "--split", "0.5"], "--validate gives the validation record"),
        (["--ts", "0.01", "--validate-input", "0"], "choose the columns of --validate FILE"),
    ],
)
def test_identify_reports_bad_input_with_exit_status_two(tmp_path, capsys, arguments, message):
    data = tmp_path / "robot_arm.dat"
    shutil.copy(TEST_DATA / "robot_arm.dat", data)
    assert main(["identify", str(data), "--orders", "2", "--methods", "ls", *arguments]) == 2
    assert message in capsys.readouterr().err


def test_identify_rejects_bad_orders_and_methods(capsys):
    for bad in (["--orders", "two"], ["--methods", "ls,pso"]):
        with pytest.raises(SystemExit) as caught:
            main(["identify", "x.dat", *bad])
        assert caught.value.code == 2
    assert "methods 'ls,pso'" in capsys.readouterr().err
