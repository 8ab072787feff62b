"""Persistence off the hot path: the active gains (written atomically), the audit log, the
record of how the last run ended, and the lock that keeps a second daemon out.

An acknowledgement is a promise: a change is on disk before its reply says ok (README, "State
and durability"). The control thread never touches a file and never waits for one: it hands
work to `IoWorker`, one thread with a bounded queue that does I/O and nothing else, and looks at
the `Saving` it got back in later cycles; the reply goes once the write is done. The worker
drains whatever has queued up before each fsync, so a flood of requests costs one fsync per
batch, not one per line (and of gain sets only the last of a batch is written: it is the one a
restart must find).

The run record (`run.json`) is what keeps a restart from moving the arm: it says "running" from
start-up until the daemon ends, and how it ended once it does. A start that finds "running" (the
last run was killed, crashed, or the power went) or an end in FAULT comes up IDLE whatever
`autostart` says, and says why.
"""

from __future__ import annotations

import contextlib
import fcntl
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
LOCK_FILE = "lock"
TORN_SUFFIX = ".torn"  # audit.jsonl.torn: torn last records cut off the audit log at start
LOCK_WAIT_S = 10.0  # how long a start waits for the bus process of a daemon that was killed
LOCK_POLL_S = 0.02
TAIL_BYTES = 1 << 16  # how much of the audit log's end is read to check its last record
GAINS_SCHEMA = 1
RUN_SCHEMA = 1


def write_atomically(path: Path, data: bytes) -> None:
    """Write, fsync, rename, fsync the directory: after a crash the file is old or new, never torn.

    The temporary's name is a plain string: pathlib interns every name it parses, and a name
    interned and dropped at each of the daemon's gain saves churned the interpreter's table of
    interned strings until, about 20,000 saves in, it grew by 1.9 MiB at once."""
    directory, name = os.path.split(path)
    tmp = os.path.join(directory, f".{name}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)  # a full disk: leave no half file behind
        exc.filename = str(path)  # the file that could not be written, not its temporary
        raise
    fsync_directory(path.parent)


def fsync_directory(directory: Path) -> None:
    """Make a rename or a removal in `directory` survive a crash."""
    dir_fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def io_error_text(exc: OSError) -> str:
    """One line for a failed write: the file and the system's reason."""
    where = f"{exc.filename}: " if exc.filename else ""
    return f"{where}{exc.strerror or exc}"


def _alive(pid_text: str) -> bool:
    """Whether the process a lock file names runs (a zombie does not; "?", an unreadable pid:
    assume it does)."""
    try:
        stat = Path(f"/proc/{int(pid_text)}/stat").read_text()
    except ValueError:
        return True
    except FileNotFoundError:
        return False
    return stat.rpartition(")")[2].split()[0] != "Z"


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


class StateDirInUse(Exception):
    """Another daemon holds the state directory's lock."""


class StateStore:
    """The state directory: gains.json, audit.jsonl, run.json and the lock file."""

    def __init__(self, state_dir: Path) -> None:
        self.state_dir = Path(state_dir)
        self.gains_path = self.state_dir / GAINS_FILE
        self.audit_path = self.state_dir / AUDIT_FILE
        self.run_path = self.state_dir / RUN_FILE
        self.lock_path = self.state_dir / LOCK_FILE
        self.lock_fd = -1  # held (flock) from `prepare` until this process and its bus process end
        self._started: dict[str, Any] = {}

    def prepare(self, lock_wait_s: float = LOCK_WAIT_S) -> None:
        """Create the directory and take its lock: two daemons writing one gains file and one
        audit log would each make the other's acknowledgements false. A daemon that holds it is
        refused at once; a lock whose daemon is gone is held by its bus process, which is
        finishing its last writes: that is waited for, up to `lock_wait_s`."""
        self.state_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        deadline = time.monotonic() + lock_wait_s
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
                if _alive(holder) or time.monotonic() >= deadline:
                    os.close(fd)
                    raise StateDirInUse(self._in_use(holder)) from None
                time.sleep(LOCK_POLL_S)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self.lock_fd = fd

    def _in_use(self, holder: str) -> str:
        who = f"pid {holder}" if _alive(holder) else f"the bus process of pid {holder}, which has ended"
        return (f"state directory {self.state_dir} is in use by another ufmd ({who}; it holds {self.lock_path}): "
                "stop that daemon first, or give this one another --state-dir")

    def load_gains(self, bounds: GainBounds) -> LoadedGains:
        path = self.gains_path
        if not path.exists():
            return LoadedGains(None, "")
        try:
            data = _read_record(path, GAINS_SCHEMA)
            gains = PidGains(data["kp"], data["ki"], data["kd"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            return LoadedGains(None, f"{path}: unusable, torn or not written by ufmd ({type(exc).__name__}: {exc})")
        problem = bounds.violation(gains)
        if problem:
            return LoadedGains(None, f"{path}: {problem}")
        return LoadedGains(gains, "", f"set {_local_time(data.get('saved_unix_s'))} by {data.get('requester') or '?'}")

    def save_gains(self, gains: PidGains, requester: str = "") -> None:
        """Accepted gains, with who asked for them and when, for the next start to use and say."""
        record = {"v": GAINS_SCHEMA, "kp": gains.kp, "ki": gains.ki, "kd": gains.kd,
                  "saved_unix_s": time.time(), "requester": requester}
        _write_record(self.gains_path, record)

    def forget_gains(self) -> None:
        """No persisted gains: the next start uses the configured ones (`ufmd gains reset`)."""
        self.gains_path.unlink(missing_ok=True)
        fsync_directory(self.state_dir)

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
        """Whole lines, fsync'ed; a write that fails (a full disk) is cut back off, so that it
        leaves no torn record for the next line to follow."""
        data = "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in records).encode()
        fd = os.open(self.audit_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            size = os.fstat(fd).st_size
            try:
                view = memoryview(data)
                while view:
                    view = view[os.write(fd, view):]
                os.fsync(fd)
            except OSError as exc:
                exc.filename = exc.filename or str(self.audit_path)
                _cut(fd, size)
                raise
        finally:
            os.close(fd)

    def cut_torn_audit(self) -> str:
        """At start: a last record a crash cut short (no newline at the end, or a last line that
        is not JSON) is cut off the audit log and kept in audit.jsonl.torn, so that the log holds
        only whole records and the next one starts on a line of its own. Returns what was done,
        for the log ("" when the log was whole)."""
        path = self.audit_path
        try:
            with open(path, "rb") as f:
                size = f.seek(0, os.SEEK_END)
                start = max(0, size - TAIL_BYTES)
                f.seek(start)
                tail = f.read()
        except FileNotFoundError:
            return ""
        keep = _whole_records_end(tail)
        if keep == len(tail):
            return ""
        torn = tail[keep:]
        torn_path = path.with_name(path.name + TORN_SUFFIX)
        with open(torn_path, "ab") as f:
            f.write(torn if torn.endswith(b"\n") else torn + b"\n")
            f.flush()
            os.fsync(f.fileno())
        fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC)
        try:
            _cut(fd, start + keep)
        finally:
            os.close(fd)
        return (f"{path}: the last record was torn ({len(torn)} bytes at byte {start + keep}, a write cut short "
                f"by a crash or a power loss): cut off and kept in {torn_path}; the {start + keep} bytes before it "
                "are whole")


def _cut(fd: int, size: int) -> None:
    os.ftruncate(fd, size)
    os.fsync(fd)


def _whole_records_end(tail: bytes) -> int:
    """Where the whole records of the end of an audit log end: after its last newline, unless
    the line that newline ends is not JSON (then before that line)."""
    end = tail.rfind(b"\n") + 1
    if end < len(tail) or end == 0:
        return end
    start = tail.rfind(b"\n", 0, end - 1) + 1
    try:
        json.loads(tail[start:end])
    except ValueError:
        return start
    return end


def write_recording(path: Path, columns: Any, header: str, metadata: dict[str, str] | None = None) -> int:
    """A run as CSV, a column per telemetry field (ufmd.telemetry_schema) under its name
    (`ufmd identify FILE --input u_volts --output y_rad` reads it); `columns` maps the names to
    arrays (telemetry rows do), `metadata` gives comment lines `# key = value` above the header
    (ufmd.ident.metadata reads them). NaN (no reference, no reading) is written as `nan`.
    Returns the number of rows."""
    import numpy as np

    table = np.column_stack([np.asarray(columns[f.name], dtype=float) for f in FIELDS])
    tmp = path.with_name(f".{path.name}.tmp")
    comments = "".join(f"# {key} = {value}\n" for key, value in (metadata or {}).items())
    np.savetxt(tmp, table, delimiter=",", header=comments + ",".join(f.name for f in FIELDS), comments="",
               fmt=[f.csv_format for f in FIELDS])
    with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)
    log.info("%s: %d samples recorded (%s)", path, len(table), header)
    return len(table)


class Recorder:
    """Every cycle of a run on disk, however long the run: the ring is drained off the hot path
    (by the daemon's main thread, or between cycles in virtual time) into a spool of the ring's
    raw rows, one write per drain, and the spool becomes the CSV when the run ends.

    `first_seq` is the ring's sequence number of the first cycle to keep (default: the next one
    pushed); `rows(until_seq)` keeps no cycle from that one on, even one an earlier drain took.
    A cycle the ring overwrote before a drain took it is counted in `lost`, never silently
    skipped."""

    def __init__(self, path: Path, ring: Any, first_seq: int | None = None) -> None:
        self.path = Path(path)
        self.ring = ring
        self.first_seq = ring.seq if first_seq is None else first_seq
        self.next_seq = self.first_seq
        self.lost = 0
        self._chunks: list[tuple[int, int]] = []  # (first seq, rows) of each drain's write to the spool
        self._spool_path = self.path.with_name(f".{self.path.name}.spool")
        self._spool = open(self._spool_path, "wb")

    def drain(self, until_seq: int | None = None) -> None:
        seqs, rows = self.ring.rows_since(self.next_seq)
        if until_seq is not None:
            keep = seqs < until_seq
            seqs, rows = seqs[keep], rows[keep]
        if len(seqs) == 0:
            if until_seq is not None and until_seq > self.next_seq:  # every one of them overwritten
                self.lost += until_seq - self.next_seq
                self.next_seq = until_seq
            return
        self.lost += int(seqs[0]) - self.next_seq
        self.next_seq = int(seqs[-1]) + 1
        rows.tofile(self._spool)
        self._chunks.append((int(seqs[0]), len(seqs)))

    def drain_when_half_full(self) -> None:
        if self.ring.seq - self.next_seq >= self.ring.capacity // 2:
            self.drain()

    def discard(self) -> None:
        """An interrupted run: no recording, and no spool left behind."""
        self._spool.close()
        self._spool_path.unlink(missing_ok=True)

    def rows(self, until_seq: int | None = None) -> Any:
        """Every row kept before `until_seq`, from the spool (which is then removed), after a
        last drain; `lost` then counts those of that span the ring overwrote."""
        import numpy as np

        self.drain(until_seq)
        self._spool.close()
        rows = np.fromfile(self._spool_path, dtype=self.ring.rows.dtype)
        self._spool_path.unlink()
        if until_seq is None:
            return rows
        kept = sum(min(count, max(0, until_seq - first)) for first, count in self._chunks)
        self.lost = until_seq - self.first_seq - kept
        return rows[:kept]

    def finish(self, header: str) -> tuple[int, int]:
        """Write the CSV; the number of rows and of samples lost (the ring lapped a drain)."""
        count = write_recording(self.path, self.rows(), header)
        return count, self.lost


class Saving:
    """One queued write, for whoever replies once it is done: `done()` once it is on disk or has
    failed, and then `error` ("" when it is kept, else why not)."""

    __slots__ = ("_done", "error")

    def __init__(self) -> None:
        self._done = threading.Event()
        self.error = ""

    def finish(self, error: str = "") -> None:
        self.error = error
        self._done.set()

    def done(self) -> bool:
        return self._done.is_set()

    def wait(self, timeout_s: float) -> bool:
        return self._done.wait(timeout_s)


@dataclass(frozen=True)
class _GainsWrite:
    gains: PidGains | None  # None: forget them (a reset)
    requester: str
    saving: Saving


@dataclass(frozen=True)
class _AuditWrite:
    record: dict[str, Any]
    saving: Saving


class IoWorker:
    """One thread that writes the state directory in the order things were queued, and says
    when each write is on disk (`on_done`, after each batch: the bus wakes on it)."""

    def __init__(self, store: StateStore, depth: int = 4096) -> None:
        self.store = store
        self.depth = depth
        self._queue: queue.Queue[_GainsWrite | _AuditWrite | None] = queue.Queue(maxsize=depth)
        self._thread = threading.Thread(target=self._run, name="ufmd-io", daemon=True)
        self.on_done: Callable[[], None] | None = None
        self.refused = 0  # gain sets refused because the queue was full
        self.failures = 0  # batches whose write failed (each of their requests was told why)

    def start(self) -> None:
        self._thread.start()

    def save_gains(self, gains: PidGains | None, requester: str) -> Saving | None:
        """Queue the gains for gains.json (None: remove it); never blocks (the control thread
        calls it): None when the queue is full, and the request is refused."""
        saving = Saving()
        try:
            self._queue.put_nowait(_GainsWrite(gains, requester, saving))
        except queue.Full:
            self.refused += 1
            return None
        return saving

    def audit(self, record: dict[str, Any]) -> Saving:
        """Queue an audit record; waits while the queue is full (back-pressure on the bus, whose
        requests wait meanwhile, and are refused as busy beyond its own queue)."""
        saving = Saving()
        self._queue.put(_AuditWrite(record, saving))
        return saving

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
            if self.on_done is not None:
                self.on_done()
            if stop:
                return

    def _process(self, batch: list[_GainsWrite | _AuditWrite | None]) -> bool:
        audits = [item for item in batch if isinstance(item, _AuditWrite)]
        gains = [item for item in batch if isinstance(item, _GainsWrite)]
        if audits:
            self._write([a.saving for a in audits], lambda: self.store.append_audit([a.record for a in audits]))
        if gains:
            last = gains[-1]  # the earlier ones of the batch are superseded before any is applied
            if last.gains is None:
                self._write([g.saving for g in gains], self.store.forget_gains)
            else:
                self._write([g.saving for g in gains], lambda: self.store.save_gains(last.gains, last.requester))
        return None in batch

    def _write(self, savings: list[Saving], write: Callable[[], None]) -> None:
        error = ""
        try:
            write()
        except OSError as exc:
            self.failures += 1
            error = io_error_text(exc)
            log.error("state I/O failed: %s", error)
        for saving in savings:
            saving.finish(error)
