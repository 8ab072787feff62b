"""Persistence off the hot path: the active gains (written atomically), the audit log, and the
record of how the last run ended.

The control thread never touches a file: it hands work to `IoWorker`, one thread with a bounded
queue that does I/O and nothing else, and drains whatever has queued up before each fsync so a
flood of requests costs one fsync per batch, not one per line.

The run record (`run.json`) is what keeps a restart from moving the arm: it says "running" from
start-up until the daemon ends, and how it ended once it does. A start that finds "running" (the
last run was killed, crashed, or the power went) or an end in FAULT comes up IDLE whatever
`autostart` says, and says why.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from ufmd.pid import GainBounds, PidGains
from ufmd.telemetry_schema import FIELDS

log = logging.getLogger("ufmd.store")

GAINS_FILE = "gains.json"
AUDIT_FILE = "audit.jsonl"
RUN_FILE = "run.json"
GAINS_SCHEMA = 1
RUN_SCHEMA = 1


def write_atomically(path: Path, data: bytes) -> None:
    """Write, fsync, rename, fsync the directory: after a crash the file is old or new, never torn."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_directory(path.parent)


def _fsync_directory(directory: Path) -> None:
    """Make a rename or a removal in `directory` survive a crash."""
    dir_fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def _local_time(unix_s: Any) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(unix_s)) if isinstance(unix_s, (int, float)) else "?"


def _read_record(path: Path, schema: int) -> dict[str, Any]:
    """A record file's map; ValueError (JSONDecodeError included) when it is not of `schema`."""
    data = json.loads(path.read_text())
    if not isinstance(data, dict) or data.get("v") != schema:
        raise ValueError(f"expected a map with v = {schema}")
    return data


def _write_record(path: Path, record: dict[str, Any]) -> None:
    write_atomically(path, (json.dumps(record) + "\n").encode())


@dataclass(frozen=True)
class LoadedGains:
    gains: PidGains | None  # None: use the configured gains
    problem: str  # why the file was not used ("" when it was, or when there is none)
    origin: str = ""  # when and by whom they were set: "set 2026-12-16 15:40:12 by alice@rig-pc"


@dataclass(frozen=True)
class LastEnd:
    """How the previous run ended, as its run record says."""

    clean: bool  # a stop that was asked for, with no fault latched: the arm may start by itself
    text: str  # for the log and the status: what happened


class StateStore:
    """The state directory: gains.json, audit.jsonl and run.json."""

    def __init__(self, state_dir: Path) -> None:
        self.state_dir = Path(state_dir)
        self.gains_path = self.state_dir / GAINS_FILE
        self.audit_path = self.state_dir / AUDIT_FILE
        self.run_path = self.state_dir / RUN_FILE
        self._started: dict[str, Any] = {}

    def prepare(self) -> None:
        self.state_dir.mkdir(parents=True, exist_ok=True)

    def load_gains(self, bounds: GainBounds) -> LoadedGains:
        path = self.gains_path
        if not path.exists():
            return LoadedGains(None, "")
        try:
            data = _read_record(path, GAINS_SCHEMA)
            gains = PidGains(data["kp"], data["ki"], data["kd"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            return LoadedGains(None, f"{path}: unusable ({type(exc).__name__}: {exc})")
        problem = bounds.violation(gains)
        if problem:
            return LoadedGains(None, f"{path}: {problem}")
        return LoadedGains(gains, "", f"set {_local_time(data.get('saved_unix_s'))} by {data.get('requester') or '?'}")

    def save_gains(self, gains: PidGains, cycle: int, requester: str = "") -> None:
        """Accepted gains, with who asked for them and when, for the next start to use and say."""
        record = {"v": GAINS_SCHEMA, "kp": gains.kp, "ki": gains.ki, "kd": gains.kd, "cycle": cycle,
                  "saved_unix_s": time.time(), "requester": requester}
        _write_record(self.gains_path, record)

    def forget_gains(self) -> None:
        """No persisted gains: the next start uses the configured ones (`ufmd gains reset`)."""
        self.gains_path.unlink(missing_ok=True)
        _fsync_directory(self.state_dir)

    def last_end(self) -> LastEnd:
        path = self.run_path
        if not path.exists():
            return LastEnd(True, "no earlier run recorded")
        try:
            data = _read_record(path, RUN_SCHEMA)
            end, pid, started = data["end"], data.get("pid"), data.get("started_unix_s")
        except (OSError, ValueError, KeyError, TypeError) as exc:
            return LastEnd(False, f"{path} is unreadable ({type(exc).__name__}: {exc}): the last end is unknown")
        when = _local_time(started)
        if end == "running":
            return LastEnd(False, f"the last run (pid {pid}, started {when}) did not end: killed, crashed or power lost")
        if end == "clean":
            return LastEnd(True, f"the last run (pid {pid}, started {when}) ended cleanly")
        return LastEnd(False, f"the last run (pid {pid}, started {when}) ended {end}: {data.get('reason', '')}")

    def record_start(self) -> None:
        """Say "running" before anything can move; `record_end` says how it ended."""
        self._started = {"v": RUN_SCHEMA, "pid": os.getpid(), "started_unix_s": time.time()}
        _write_record(self.run_path, {**self._started, "end": "running"})

    def record_end(self, end: str, reason: str = "") -> None:
        """`end`: "clean", or how else it ended ("in FAULT", "with an error")."""
        _write_record(self.run_path, {**self._started, "end": end, "reason": reason, "ended_unix_s": time.time()})

    def append_audit(self, records: list[dict[str, Any]]) -> None:
        lines = "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in records)
        with open(self.audit_path, "a", encoding="utf-8") as f:
            f.write(lines)
            f.flush()
            os.fsync(f.fileno())


def write_recording(path: Path, columns: Any, header: str) -> int:
    """A run as CSV, a column per telemetry field (ufmd.telemetry_schema) under its name
    (`ufmd identify FILE --input u_volts --output y_rad` reads it); `columns` maps the names to
    arrays (telemetry rows do). NaN (no reference, no reading) is written as `nan`. Returns the
    number of rows."""
    import numpy as np

    table = np.column_stack([np.asarray(columns[f.name], dtype=float) for f in FIELDS])
    tmp = path.with_name(f".{path.name}.tmp")
    np.savetxt(tmp, table, delimiter=",", header=",".join(f.name for f in FIELDS), comments="",
               fmt=[f.csv_format for f in FIELDS])
    with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)
    log.info("%s: %d samples recorded (%s)", path, len(table), header)
    return len(table)


class Recorder:
    """Every cycle of a run on disk, however long the run: the ring is drained off the hot path
    (by the daemon's main thread, or between cycles in virtual time) into a spool of the ring's
    raw rows, one write per drain, and the spool becomes the CSV when the run ends."""

    def __init__(self, path: Path, ring: Any) -> None:
        self.path = Path(path)
        self.ring = ring
        self.next_seq = ring.seq
        self.lost = 0
        self._spool_path = self.path.with_name(f".{self.path.name}.spool")
        self._spool = open(self._spool_path, "wb")

    def drain(self) -> None:
        seqs, rows = self.ring.rows_since(self.next_seq)
        if len(seqs) == 0:
            return
        self.lost += int(seqs[0]) - self.next_seq
        self.next_seq = int(seqs[-1]) + 1
        rows.tofile(self._spool)

    def drain_when_half_full(self) -> None:
        if self.ring.seq - self.next_seq >= self.ring.capacity // 2:
            self.drain()

    def discard(self) -> None:
        """An interrupted run: no recording, and no spool left behind."""
        self._spool.close()
        self._spool_path.unlink(missing_ok=True)

    def finish(self, header: str) -> tuple[int, int]:
        """Write the CSV; the number of rows and of samples lost (the ring lapped a drain)."""
        import numpy as np

        self.drain()
        self._spool.close()
        rows = np.fromfile(self._spool_path, dtype=self.ring.rows.dtype)
        self._spool_path.unlink()
        count = write_recording(self.path, rows, header)
        return count, self.lost


class IoWorker:
    """One thread that runs queued I/O jobs in order; `submit` never blocks the caller."""

    def __init__(self, store: StateStore, depth: int = 4096) -> None:
        self.store = store
        self._queue: queue.Queue[Callable[[], None] | dict[str, Any] | None] = queue.Queue(maxsize=depth)
        self._thread = threading.Thread(target=self._run, name="ufmd-io", daemon=True)
        self.dropped = 0
        self.failures = 0

    def start(self) -> None:
        self._thread.start()

    def submit(self, job: Callable[[], None]) -> bool:
        return self._offer(job)

    def audit(self, record: dict[str, Any]) -> bool:
        return self._offer(record)

    def _offer(self, item: Callable[[], None] | dict[str, Any]) -> bool:
        try:
            self._queue.put_nowait(item)
            return True
        except queue.Full:
            self.dropped += 1
            return False

    def close(self, timeout_s: float = 5.0) -> None:
        """Finish what is queued, then stop."""
        if self._thread.is_alive():
            self._queue.put(None, timeout=timeout_s)
            self._thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            batch = [item]
            while True:
                try:
                    batch.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            stop = self._process(batch)
            if stop:
                return

    def _process(self, batch: list[Any]) -> bool:
        records: list[dict[str, Any]] = []
        stop = False
        for item in batch:
            if item is None:
                stop = True
            elif isinstance(item, dict):
                records.append(item)
            else:
                self._guarded(item)
        if records:
            self._guarded(lambda: self.store.append_audit(records))
        return stop

    def _guarded(self, job: Callable[[], None]) -> None:
        try:
            job()
        except OSError as exc:
            self.failures += 1
            log.error("state I/O failed: %s", exc)
