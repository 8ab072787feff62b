"""Telemetry batches made into what the page draws: fewer points, the same envelope.

At 1 kHz a 10 s window is 10,000 samples a series; the page needs no more points than it has
pixels. Each batch is cut into buckets of `bucket_s` of loop time, and a bucket of several
samples becomes two points, its lowest and its highest value in the order they came (at the
bucket's first and last time): a spike stays visible, at most one bucket early or late. Only the
display is thinned; the daemon's telemetry and any recording of it are untouched. Samples lost on
the way (gaps in the sequence numbers) are counted. Each session to the daemon (`restart`), and a
sequence that starts again, begins a new `epoch`, on which the page clears its plots: a daemon
started again may already be past the last sequence number seen of the one before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ufmd.client import TelemetryTally
from ufmd.telemetry_schema import FIELDS

DISPLAY_BUCKET_S = 0.01  # 100 buckets a second of loop time, at most 200 points a series


@dataclass(frozen=True)
class Series:
    key: str  # in the frames; a telemetry wire key, or "e" for the tracking error
    label: str
    unit: str
    plot: str  # the chart it is drawn on


def _unit(wire: str) -> str:
    return next(f.unit for f in FIELDS if f.wire == wire)


#: What the page plots, one chart each but the reference with the angle it should follow.
SERIES: tuple[Series, ...] = (
    Series("r", "reference", _unit("r"), "angle"),
    Series("y", "hub angle", _unit("y"), "angle"),
    Series("u", "motor voltage", _unit("u"), "voltage"),
    Series("accel", "tip acceleration", _unit("accel"), "accel"),
    Series("e", "tracking error r - y", _unit("y"), "error"),
)


def _finite(value: Any) -> float | None:
    return value if isinstance(value, (int, float)) and math.isfinite(value) else None


def _envelope(values: list[float | None]) -> tuple[float | None, ...]:
    """The bucket's lowest and highest value in the order they came (one value for one sample)."""
    if len(values) == 1:
        return (values[0],)
    present = [(v, k) for k, v in enumerate(values) if v is not None]
    if not present:
        return (None, None)
    low, high = min(present), max(present)
    return (low[0], high[0]) if low[1] <= high[1] else (high[0], low[0])


class Decimator:
    """One per daemon connection; `frame` is called with each batch, in order."""

    def __init__(self, bucket_s: float = DISPLAY_BUCKET_S) -> None:
        self.bucket_s = bucket_s
        self.epoch = 0
        self.tally = TelemetryTally()

    def restart(self) -> None:
        """A new epoch: the counters and the page's plots start again."""
        self.epoch += 1
        self.tally = TelemetryTally()

    def frame(self, batch: dict[str, Any]) -> dict[str, Any]:
        """The page's message for `batch`: its points, its last sample and the counters."""
        if self.tally.next_seq is not None and batch["seq"] < self.tally.next_seq:
            self.restart()  # the sequence started again: another run of the daemon
        self.tally.add(batch)
        n = batch["n"]
        t = batch["t"]
        columns = {s.key: [_finite(v) for v in batch[s.key]] for s in SERIES if s.key != "e"}
        columns["e"] = [None if r is None or y is None else r - y for r, y in zip(columns["r"], columns["y"])]
        per_bucket = max(1, round(self.bucket_s / batch["period_s"]))
        points: dict[str, list[float | None]] = {"t": [], **{s.key: [] for s in SERIES}}
        for first in range(0, n, per_bucket):
            last = min(first + per_bucket, n) - 1
            points["t"].extend((t[first],) if first == last else (t[first], t[last]))
            for key, values in columns.items():
                points[key].extend(_envelope(values[first:last + 1]))
        return {
            "type": "samples", "epoch": self.epoch, **points,
            "seq_last": batch["seq"] + n - 1, "t_last": t[-1], "state": batch["state"][-1],
            "fault": batch.get("fault", ""), "gains": batch["gains"], "revision": batch.get("gains_revision"),
            "period_s": batch["period_s"], "received": self.tally.samples, "lost": self.tally.lost,
        }
