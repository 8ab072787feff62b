"""ufmd soak in real time: the daemon itself (its control thread at SCHED_FIFO where allowed, its
bus process, its state directory) with a client process setting gains over Zenoh at 10 Hz, a
telemetry subscriber and visitors, faults injected every few seconds: the soak passes. (Apart
from tests/test_soak.py, whose tests run in process.)"""

from __future__ import annotations

from ufmd.config import Config
from ufmd.soak.realtime import run_real_time


def test_a_short_real_time_soak_with_the_bus_passes():
    report = run_real_time(Config(), seed=1, duration_s=12.0, fault_every_s=(2.0, 3.0))
    assert not report.failed, report.text()
    assert report.checker.rows == report.loop.cycles >= 1100
    assert report.requests.accepted > 40 and report.requests.rejected > 0, report.text()
    assert report.faults.injected >= 2 and report.faults.detected >= 1, report.text()
    assert report.telemetry is not None and report.telemetry[0] > 500, report.text()
