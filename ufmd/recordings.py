"""Run files: every cycle of a recorded run and what the run was, kept in the state directory.

`ufmd cmd record start` and `stop` reach the control thread like any command; it notes the
telemetry ring's sequence number at that cycle and hands the request to the daemon's main
thread (`RunRecordings.submit`, which never blocks), the one that owns the recordings: it
drains the ring into the run's spool (ufmd.store.Recorder) once a status interval, off the hot
path, and writes the run's files when it ends. The recording starts and stops at the cycle the
loop took the request, however late the main thread serves it (the ring holds
`[loop] telemetry_capacity` cycles); a cycle the ring overwrote before a drain is counted as
lost, never skipped without a word.

The run folders themselves, and reading them: ufmd.run_files.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import secrets
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ufmd.inbox import Command, Reply
from ufmd.run_files import DATA_FILE, INPUT_FIELD, META_FILE, OUTPUT_FIELD, PARTIAL_SUFFIX, RUN_SCHEMA, units_text
from ufmd.safety import State
from ufmd.store import Recorder, fsync_directory, io_error_text, write_atomically
from ufmd.telemetry_schema import FIELDS

log = logging.getLogger("ufmd.recordings")

class RecordReply(Reply):
    """A recording request's reply: the run it started or finished, for the client."""

    __slots__ = ("run",)

    def __init__(self) -> None:
        super().__init__()
        self.run: dict[str, Any] = {}


@dataclass(frozen=True)
class RecordRequest(Command):
    """`cmd record start|stop`, as the control thread took it: `seq` is the telemetry ring's
    sequence number at that cycle (a start keeps the cycles from it on, a stop those before)."""

    action: str
    label: str
    requester: str
    seq: int
    cycle: int
    reply: RecordReply = field(default_factory=RecordReply, compare=False, kw_only=True)


def new_run_id(now_s: float) -> str:
    return f"{time.strftime('%Y%m%d-%H%M%S', time.gmtime(now_s))}-{secrets.token_hex(3)}"


class Recording:
    """One run being recorded: its partial folder, its spool, and its files at the end."""

    def __init__(self, runs_dir: Path, ring: Any, request: RecordRequest, metadata: dict[str, Any]) -> None:
        now = time.time()
        self.run_id = new_run_id(now)
        self.runs_dir = runs_dir
        self.final_path = runs_dir / self.run_id
        self.path = runs_dir / f".{self.run_id}{PARTIAL_SUFFIX}"
        self.error = ""  # why the recording failed ("" while it goes well)
        self.meta: dict[str, Any] = {
            "v": RUN_SCHEMA, "id": self.run_id, "label": request.label, "requester": request.requester,
            "started_unix_s": now, "started_utc": _utc(now), "first_cycle": request.cycle, "end": "recording",
            **metadata,
        }
        runs_dir.mkdir(parents=True, exist_ok=True)
        self.path.mkdir()
        write_atomically(self.path / META_FILE, _json(self.meta))
        fsync_directory(runs_dir)
        self.recorder = Recorder(self.path / DATA_FILE, ring, first_seq=request.seq)

    def drain(self) -> None:
        if self.error:
            return
        try:
            self.recorder.drain()
        except OSError as exc:  # a full disk: the run is abandoned, the daemon goes on
            self._fail(exc)

    def finish(self, until_seq: int | None, end: str, metadata: dict[str, Any]) -> dict[str, Any]:
        """Write the run's files and give the folder its final name; returns its metadata (with
        "path"). An OSError leaves the partial folder, which says it failed and why."""
        if self.error:
            raise OSError(self.error)
        try:
            rows = self.recorder.rows(until_seq)
            columns = {f.name: rows[f.name] for f in FIELDS}
            self.meta.update({
                "end": end, "ended_unix_s": time.time(), "samples": len(rows), "lost": self.recorder.lost,
                "t_first_s": float(rows["t_s"][0]) if len(rows) else None,
                "t_last_s": float(rows["t_s"][-1]) if len(rows) else None,
                "faults": fault_count(columns["state"]),
                "at_end": {k: v for k, v in metadata.items() if self.meta.get(k) != v},
            })
            self.meta["ended_utc"] = _utc(self.meta["ended_unix_s"])
            _write_data(self.path / DATA_FILE, columns, self.meta)
            write_atomically(self.path / META_FILE, _json(self.meta))
            os.rename(self.path, self.final_path)
            fsync_directory(self.runs_dir)
        except OSError as exc:
            self._fail(exc)
            raise
        log.info("run %s: %d samples recorded (%d lost), %s: %s", self.run_id, self.meta["samples"],
                 self.meta["lost"], end, self.final_path)
        return {**self.meta, "path": str(self.final_path)}

    def _fail(self, exc: OSError) -> None:
        self.error = io_error_text(exc)
        log.error("run %s: recording failed: %s", self.run_id, self.error)
        self.recorder.discard()
        try:
            write_atomically(self.path / META_FILE, _json({**self.meta, "end": f"failed: {self.error}"}))
        except OSError:
            pass  # the disk that failed the spool: the folder stays partial either way


def fault_count(state: np.ndarray) -> int:
    """How many times the loop went into FAULT in these cycles."""
    faulted = np.asarray(state) == State.FAULT
    return int(np.count_nonzero(faulted[1:] & ~faulted[:-1]) + (1 if len(faulted) and faulted[0] else 0))


def _write_data(path: Path, columns: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """The columns and what `ufmd identify` needs to read them alone; fsync'ed."""
    with open(path, "wb") as f:
        np.savez(f, **columns, ts_s=np.float64(meta["ts_s"]), input=np.str_(INPUT_FIELD),
                 output=np.str_(OUTPUT_FIELD), units=np.str_(units_text()))
        f.flush()
        os.fsync(f.fileno())


def _json(data: dict[str, Any]) -> bytes:
    return (json.dumps(data, indent=2, allow_nan=False) + "\n").encode()


def _utc(unix_s: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(unix_s))


Describe = Callable[[], dict[str, Any]]


class RunRecordings:
    """The daemon's recordings, served by its main thread: requests in (from the control
    thread), at most one run at a time, its drains, and its end when the daemon ends.

    `describe()` gives what the run is at the moment (gains, model, reference, ts_s, ...): taken
    when the run starts, and again when it ends, where `at_end` keeps what changed meanwhile
    (the gains, the reference, a latched fault)."""

    def __init__(self, runs_dir: Path, ring: Any, describe: Describe) -> None:
        self.runs_dir = runs_dir
        self.ring = ring
        self.describe = describe
        self.active: Recording | None = None
        self._requests: queue.SimpleQueue[RecordRequest] = queue.SimpleQueue()

    def submit(self, request: RecordRequest) -> None:
        """The control thread's call: queued for `serve`, never waits."""
        self._requests.put(request)

    def serve(self) -> None:
        """Answer what the control thread handed over (the main thread's call)."""
        while True:
            try:
                request = self._requests.get_nowait()
            except queue.Empty:
                return
            if request.action == "start":
                self._start(request)
            else:
                self._stop(request)

    def drain(self) -> None:
        if self.active is not None:
            self.active.drain()

    def status(self) -> str:
        """The run being recorded, for the daemon's status ("" when none)."""
        active = self.active
        if active is None:
            return ""
        failed = f", FAILED: {active.error}" if active.error else ""
        return f"run {active.run_id} from cycle {active.meta['first_cycle']}{failed}"

    def close(self, end: str) -> None:
        """The daemon ends: the run being recorded ends with it, with how the daemon ended; a
        request still waiting is refused."""
        while True:
            try:
                request = self._requests.get_nowait()
            except queue.Empty:
                break
            request.reply.complete(False, "the daemon is stopping", request.cycle)
        if self.active is not None:
            recording, self.active = self.active, None
            try:
                recording.finish(None, end, self.describe())
            except OSError:
                pass  # logged; the partial folder says it failed

    def _start(self, request: RecordRequest) -> None:
        if self.active is not None:
            request.reply.complete(False, f"already recording run {self.active.run_id} (from cycle "
                                   f"{self.active.meta['first_cycle']}): ufmd cmd record stop first", request.cycle)
            return
        try:
            recording = Recording(self.runs_dir, self.ring, request, self.describe())
        except OSError as exc:
            request.reply.complete(False, f"not recording: {io_error_text(exc)}", request.cycle)
            return
        self.active = recording
        request.reply.run = {"id": recording.run_id, "path": str(recording.final_path)}
        request.reply.complete(True, f"recording run {recording.run_id} from cycle {request.cycle} "
                               f"(its files: {recording.final_path}, once stopped)", request.cycle)

    def _stop(self, request: RecordRequest) -> None:
        recording = self.active
        if recording is None:
            request.reply.complete(False, "not recording (ufmd cmd record start begins a run)", request.cycle)
            return
        self.active = None
        try:
            meta = recording.finish(request.seq, f"stopped by request of {request.requester or '?'}", self.describe())
        except OSError:
            request.reply.complete(False, f"run {recording.run_id} failed: {recording.error}; what was recorded is "
                                   f"in {recording.path}", request.cycle)
            return
        request.reply.run = {k: meta[k] for k in ("id", "path", "samples", "lost")}
        lost = f", {meta['lost']} LOST (the ring was overwritten before a drain)" if meta["lost"] else ", none lost"
        request.reply.complete(True, f"run {meta['id']}: {meta['samples']} samples{lost}; {meta['path']}",
                               request.cycle)
