"""Tracking metrics, defined once for the daemon's summary, the tuner and the reports.

Per piecewise-constant reference segment with a step S = target - previous target:

- overshoot (%) = 100 · max(0, max over the segment of sign(S) · (y - target)) / |S|;
  undefined (None) where S = 0;
- steady-state error (rad) = |target - mean(y over the last `settle_window_s` of the segment)|
  (the whole segment if it is shorter).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ufmd.reference import Segment

DEFAULT_SETTLE_WINDOW_S = 1.0


@dataclass(frozen=True)
class SegmentMetrics:
    segment: Segment
    overshoot_percent: float | None
    steady_state_error_rad: float


@dataclass(frozen=True)
class TrackingSummary:
    segments: tuple[SegmentMetrics, ...]
    mse_rad2: float

    @property
    def max_overshoot_percent(self) -> float:
        values = [m.overshoot_percent for m in self.segments if m.overshoot_percent is not None]
        return max(values) if values else 0.0

    @property
    def max_steady_state_error_rad(self) -> float:
        return max((m.steady_state_error_rad for m in self.segments), default=0.0)


def last_running_stretch(running: np.ndarray) -> np.ndarray:
    """The cycles of the last stretch of RUNNING in `running` (the reference's last run from its
    start): what the daemon's summary and a run's report measure."""
    ends = np.flatnonzero(running)
    if len(ends) == 0:
        return running
    last = ends[-1]
    stopped_before = np.flatnonzero(~running[:last])
    first = stopped_before[-1] + 1 if len(stopped_before) else 0
    out = np.zeros_like(running)
    out[first:last + 1] = True
    return out


def recorded_segments(t: np.ndarray, r: np.ndarray, period_s: float) -> tuple[Segment, ...]:
    """The piecewise-constant segments of a recorded reference `r` over the times `t`: a new
    segment wherever r changes, each ending a period after its last sample (the reference's own
    segments, for one that switches on the loop's grid)."""
    t, r = np.asarray(t, dtype=float), np.asarray(r, dtype=float)
    if len(t) == 0:
        return ()
    starts = np.concatenate(([0], np.flatnonzero(np.diff(r) != 0.0) + 1))
    ends = np.concatenate((starts[1:], [len(t)]))
    out: list[Segment] = []
    for first, stop in zip(starts, ends):
        target = float(r[first])
        step = 0.0 if not out else target - out[-1].target_rad
        end_s = float(t[stop]) if stop < len(t) else float(t[-1]) + period_s
        out.append(Segment(float(t[first]), end_s, target, step))
    return tuple(out)


def mse(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.mean((a - b) ** 2)) if a.size else float("nan")


def overshoot_percent(y: np.ndarray, target: float, step: float) -> float | None:
    if step == 0.0 or len(y) == 0:
        return None
    excess = float(np.max(np.sign(step) * (np.asarray(y) - target)))
    return 100.0 * max(0.0, excess) / abs(step)


def steady_state_error(t: np.ndarray, y: np.ndarray, segment: Segment, settle_window_s: float) -> float:
    tail = t >= segment.end_s - settle_window_s
    values = y[tail] if np.any(tail) else y
    return abs(segment.target_rad - float(np.mean(values))) if len(values) else float("nan")


def segment_metrics(
    t: np.ndarray, y: np.ndarray, segment: Segment, settle_window_s: float = DEFAULT_SETTLE_WINDOW_S
) -> SegmentMetrics:
    inside = (t >= segment.start_s) & (t < segment.end_s)
    t_seg, y_seg = t[inside], y[inside]
    return SegmentMetrics(
        segment,
        overshoot_percent(y_seg, segment.target_rad, segment.step_rad),
        steady_state_error(t_seg, y_seg, segment, settle_window_s),
    )


def tracking_summary(
    t: np.ndarray,
    r: np.ndarray,
    y: np.ndarray,
    segments: tuple[Segment, ...],
    settle_window_s: float = DEFAULT_SETTLE_WINDOW_S,
) -> TrackingSummary:
    t, r, y = (np.asarray(v, dtype=float) for v in (t, r, y))
    return TrackingSummary(
        tuple(segment_metrics(t, y, s, settle_window_s) for s in segments),
        mse(r, y),
    )


def format_summary(summary: TrackingSummary) -> str:
    lines = ["segment          target    step   overshoot  ss-error"]
    for m in summary.segments:
        s = m.segment
        os_text = "      -" if m.overshoot_percent is None else f"{m.overshoot_percent:6.2f}%"
        lines.append(
            f"{s.start_s:6.2f}-{s.end_s:6.2f} s {s.target_rad:+7.3f} {s.step_rad:+7.3f}   {os_text}"
            f"  {m.steady_state_error_rad:.2e} rad"
        )
    lines.append(
        f"max overshoot {summary.max_overshoot_percent:.2f}%, max ss-error "
        f"{summary.max_steady_state_error_rad:.2e} rad, MSE {summary.mse_rad2:.3e} rad^2"
    )
    return "\n".join(lines)
