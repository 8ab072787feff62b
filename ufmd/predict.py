"""What the configured model says a gain set would do on the rig: the daemon's own loop (the
same composition, PID, supervisor and reference) on the simulated twin of the rig ([sim]: its
model, sensors, flexible mode and disturbance, but none of its scheduled faults), run in virtual
time over the configured reference. The bus process asks it about every accepted gain set and
puts what it finds in the reply, as a warning when it faulted; the gains are applied all the same,
at once (the operator decides).

A run of the study's 21 s reference at 100 Hz takes a few tens of milliseconds.
"""

from __future__ import annotations

import dataclasses
import math
import queue
import threading
import warnings
from dataclasses import dataclass
from typing import Callable

from ufmd.arx import ModelWarning
from ufmd.config import Config, twin
from ufmd.loop import VirtualClock
from ufmd.pid import PidGains
from ufmd.safety import State

DEFAULT_HORIZON_S = 21.0  # for a reference without a length of its own: the study's run


@dataclass(frozen=True)
class Prediction:
    warning: str = ""  # the fault the model predicts, "" when it predicts none
    note: str = ""  # what was run, or why nothing was


SKIPPED = Prediction(note="no prediction: the predictor is busy with earlier requests")
LATE = Prediction(note="no prediction yet: it takes longer than the reply may wait on this host")


class TripPredictor:
    def __init__(self, config: Config) -> None:
        self.twin = twin(config)
        reference = config.reference.build()
        self.horizon_s = reference.duration_s or DEFAULT_HORIZON_S
        self.cycles = math.ceil(self.horizon_s / config.loop.period_s)

    def __call__(self, gains: PidGains) -> Prediction:
        """Whether, and why, the supervisor would trip with `gains`."""
        from ufmd.daemon import build_system  # the composition root, which imports this module's importers

        with warnings.catch_warnings():  # the daemon has said what it had to say of the model
            warnings.simplefilter("ignore", ModelWarning)
            system = build_system(dataclasses.replace(self.twin, gains=gains), virtual_time=True)
        loop = system.loop
        system.hal.open()
        try:
            loop.arm_and_start()
            loop.run(VirtualClock(), lambda: loop.supervisor.state is State.FAULT, self.cycles)
        finally:
            system.hal.close()
        model = system.hal.model.name or "configured"  # type: ignore[attr-defined]
        ran = f"{self.horizon_s:g} s of the {loop.reference.name} reference on the {model} model"
        if loop.supervisor.state is not State.FAULT:
            return Prediction(note=f"no fault in {ran}")
        return Prediction(
            warning=(f"the {model} model predicts a fault {loop.timebase.now_s:.2f} s into the "
                     f"{loop.reference.name} reference with these gains: {loop.supervisor.fault_reason}"),
            note=f"a fault in {ran}",
        )


class PredictionWorker:
    """Predictions one at a time in a thread of their own, so that the bus keeps serving while
    one runs; results are kept by gain set, and a full queue skips rather than waits."""

    def __init__(
        self, predict: Callable[[PidGains], Prediction], depth: int = 4, cache_size: int = 256,
    ) -> None:
        self._predict = predict
        self.on_done: Callable[[], None] = lambda: None  # told (on the worker's thread) when a result is in
        self._queue: queue.Queue[PidGains | None] = queue.Queue(maxsize=depth)
        self._done: queue.SimpleQueue[tuple[PidGains, Prediction]] = queue.SimpleQueue()
        self._cache: dict[PidGains, Prediction] = {}
        self._cache_size = cache_size
        self._thread = threading.Thread(target=self._run, name="ufmd-predict", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join(5.0)

    def lookup(self, gains: PidGains) -> Prediction | None:
        return self._cache.get(gains)

    def submit(self, gains: PidGains) -> bool:
        try:
            self._queue.put_nowait(gains)
        except queue.Full:
            return False
        return True

    def done(self) -> list[tuple[PidGains, Prediction]]:
        finished = []
        while not self._done.empty():
            finished.append(self._done.get_nowait())
        return finished

    def _run(self) -> None:
        while (gains := self._queue.get()) is not None:
            try:
                result = self._predict(gains)
            except Exception as exc:  # a model the twin cannot run must not take the bus down
                result = Prediction(note=f"no prediction: {type(exc).__name__}: {exc}")
            if len(self._cache) >= self._cache_size:
                self._cache.pop(next(iter(self._cache)))
            self._cache[gains] = result
            self._done.put((gains, result))
            self.on_done()
