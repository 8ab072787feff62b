"""The telemetry schema: every field reaches the ring, the CSV, `ufmd watch` and the document
(the wire batch: tests/test_bus.py), and the PID's terms in it are the output's."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from rig import run_cycles, sim_system
from ufmd.client import TelemetryTally
from ufmd.client_commands import _watch_line
from ufmd.inbox import SetGains
from ufmd.loop import ControlLoop
from ufmd.pid import HEURISTIC_GAINS, PidConfig, PidGains
from ufmd.safety import State
from ufmd.store import Recorder
from ufmd.telemetry import ROW_DTYPE, SharedRing, TelemetryRing, attach, buffer_bytes
from ufmd.telemetry_schema import FIELDS, TELEMETRY_VERSION, Field, markdown_table

REPO = Path(__file__).resolve().parents[1]

#: The wire keys each published telemetry version added. A published field never changes, so a
#: new one takes a new `since` (and with it a new `telemetry_v`); add its version here then.
PUBLISHED = {1: ["t", "r", "y", "u", "accel", "state", "missed"], 2: ["revision", "p", "i", "d", "saturated"],
             3: ["excitation"]}
#: The batch's own keys (ufmd.bus), which no field's key may shadow.
BATCH_KEYS = {"v", "telemetry_v", "rig", "seq", "n", "period_s", "gains", "gains_revision", "fault"}

#: A rig that saturates: the output limits are narrow for the FPA gains' first step.
SATURATING = PidConfig(output_min_volts=-0.5, output_max_volts=0.5, derivative_filter_s=0.0, anti_windup="none")


def test_published_fields_are_kept_and_keys_are_unique():
    for version, keys in PUBLISHED.items():
        assert [f.wire for f in FIELDS if f.since == version] == keys, f"telemetry version {version} changed"
    assert TELEMETRY_VERSION == max(f.since for f in FIELDS) >= max(PUBLISHED)
    assert len({f.name for f in FIELDS}) == len({f.wire for f in FIELDS}) == len(FIELDS)
    assert not {f.wire for f in FIELDS} & BATCH_KEYS


def test_the_document_shows_the_schema():
    text = (REPO / "docs" / "messages.md").read_text()
    begin, end = "<!-- telemetry fields: begin -->\n", "<!-- telemetry fields: end -->"
    block = text[text.index(begin) + len(begin):text.index(end)]
    assert block == markdown_table(), "docs/messages.md: paste `python -m ufmd.telemetry_schema` between the markers"


@pytest.mark.parametrize("name, dtype, error", [("x y", "f8", "identifier"), ("x", "f4", "dtype 'f4'")])
def test_a_malformed_field_is_refused(name, dtype, error):
    with pytest.raises(ValueError, match=error):
        Field(name, dtype, "", "x", "%g", "")


def _saturating_loop() -> ControlLoop:
    return sim_system(running=False, gains=PidGains(6.0, 4.4613, 0.5), pid=SATURATING).loop


def _idle_then_running(loop: ControlLoop, cycles: int, midway: Callable[[], None] = lambda: None) -> None:
    """20 cycles IDLE, then `cycles` RUNNING, with new gains halfway (where `midway` runs)."""
    run_cycles(loop, 20)
    loop.arm_and_start()
    run_cycles(loop, cycles // 2)
    midway()
    loop.inbox.put(SetGains(HEURISTIC_GAINS))
    run_cycles(loop, cycles - cycles // 2)


def test_every_field_is_recorded_in_its_csv_column(tmp_path):
    loop = _saturating_loop()
    recorder = Recorder(tmp_path / "run.csv", loop.telemetry)
    _idle_then_running(loop, 600, midway=recorder.drain)  # a drain during the run, as the daemon does
    assert recorder.finish("test") == (620, 0)
    ring = loop.telemetry.since(0)
    with open(tmp_path / "run.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == [f.name for f in FIELDS]
    for f in FIELDS:
        column = np.array([float(row[f.name]) for row in rows])
        np.testing.assert_allclose(column, ring[f.name].astype(float), rtol=1e-8, atol=1e-12, err_msg=f.name)
    assert set(ring["gains_revision"]) == {0, 1} and set(ring["saturated"]) == {0, 1}


def test_the_pid_terms_sum_to_its_output_before_clipping_and_saturation_is_exactly_the_clipping():
    loop = _saturating_loop()
    _idle_then_running(loop, 800)
    t = loop.telemetry.since(0)
    computed = (t["state"] == State.RUNNING) & (t["missed"] == 0)
    assert computed.sum() == 800 and not np.isfinite(t["p_volts"][~computed]).any()
    assert not t["saturated"][~computed].any()
    p, i, d = (t[name][computed] for name in ("p_volts", "i_volts", "d_volts"))
    total = p + i + d  # in the law's order: (Kp e + I) + Kd d
    lo, hi = SATURATING.output_min_volts, SATURATING.output_max_volts
    np.testing.assert_array_equal(t["u_volts"][computed], np.clip(total, lo, hi))
    clipped = (total < lo) | (total > hi)
    np.testing.assert_array_equal(t["saturated"][computed].astype(bool), clipped)
    assert clipped.any() and not clipped.all()
    # Each term is its own: Kp e; Kd times the unfiltered derivative of -y; Ki h e summed (no anti-windup).
    r, y, revision = t["r_rad"][computed], t["y_rad"][computed], t["gains_revision"][computed]
    kp, ki, kd = (np.where(revision == 0, g0, g1) for g0, g1 in zip((6.0, 4.4613, 0.5), (3.0, 3.0, 0.8)))
    np.testing.assert_array_equal(p, kp * (r - y))
    np.testing.assert_allclose(d[1:], kd[1:] * -np.diff(y) / loop.period_s, rtol=1e-9, atol=1e-12)
    steady = revision[1:] == revision[:-1]  # a gain change shifts the integral (bumpless)
    np.testing.assert_allclose((i[1:] - i[:-1])[steady], (ki[:-1] * loop.period_s * (r - y)[:-1])[steady],
                               rtol=1e-9, atol=1e-15)


def test_a_ring_in_shared_memory_holds_every_field_for_its_reader():
    shared = SharedRing(16)
    try:
        ring = shared.ring
        for k, f in enumerate(FIELDS):
            setattr(ring.row, f.name, k + 1)
        ring.push()
        got = attach(shared.fd, 16).since(0)
        assert {f.name: float(got[f.name][0]) for f in FIELDS} == {f.name: k + 1.0 for k, f in enumerate(FIELDS)}
        with pytest.raises(AttributeError):
            ring.row.y_radians = 0.0  # a misspelt field is refused, not stored where nobody reads
    finally:
        shared.close()


def test_a_reader_refuses_a_ring_written_with_another_schema():
    buffer = bytearray(buffer_bytes(16))
    np.ndarray((3,), dtype=np.int64, buffer=buffer)[1:] = (16, ROW_DTYPE.itemsize - 8)  # a writer with a field less
    with pytest.raises(ValueError, match=f"16 rows of {ROW_DTYPE.itemsize - 8} bytes, not 16 of {ROW_DTYPE.itemsize}"):
        TelemetryRing(16, buffer, reader=True)


def _batch(keys: set[str]) -> dict:
    values = {f.wire: [-1.5 if f.is_float else 1] for f in FIELDS if f.wire in keys}
    return {"seq": 0, "n": 1, "gains": {"kp": 6.0, "ki": 4.4613, "kd": 0.5}, **values, "state": [2], "t": [1.0]}


def test_watch_shows_every_watched_field_and_reads_a_batch_of_the_first_version():
    state = TelemetryTally()
    state.add(_batch({f.wire for f in FIELDS}))
    line = _watch_line(state, 100.0)
    assert line.startswith("t=    1.00 s RUNNING ")
    for f in FIELDS:
        shown = f"{f.wire}={'-1.5000' if f.is_float else '1'} {f.unit}".rstrip()
        assert (shown in line) == f.watch, shown
    state.add(_batch(set(PUBLISHED[1])))
    line = _watch_line(state, 100.0)
    assert "r=-1.5000 rad" in line and "p=   -    V" in line and "saturated=   -" in line
