"""The shared telemetry ring is resident from its creation, in the writer and in a reader: the
loop's first pass through it faults no page in, and neither process's memory grows over it."""

from __future__ import annotations

import resource

from ufmd.telemetry import SharedRing, attach, buffer_bytes

CAPACITY = 1 << 14


def _resident_kib(name: str) -> int:
    """The Rss of this process's mappings of a memfd called `name`."""
    total, inside = 0, False
    with open("/proc/self/smaps") as smaps:
        for line in smaps:
            if line[0] in "0123456789abcdef" and "-" in line.split()[0]:
                inside = line.rstrip().endswith(f"/memfd:{name} (deleted)") or line.rstrip().endswith(f"/memfd:{name}")
            elif inside and line.startswith("Rss:"):
                total += int(line.split()[1])
    return total


def test_the_writers_ring_is_resident_before_the_first_row_and_a_pass_faults_nothing():
    shared = SharedRing(CAPACITY)
    try:
        expected_kib = buffer_bytes(CAPACITY) // 1024
        assert _resident_kib("ufmd-telemetry") >= expected_kib
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        ring = shared.ring
        for cycle in range(CAPACITY):
            ring.row.t_s = cycle * 0.01
            ring.push()
        assert resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults < 5  # was one per page: about 1,000
    finally:
        shared.close()


def test_a_readers_mapping_is_resident_at_once():
    shared = SharedRing(CAPACITY)
    try:
        before = _resident_kib("ufmd-telemetry")
        reader = attach(shared.fd, CAPACITY)
        assert _resident_kib("ufmd-telemetry") - before >= buffer_bytes(CAPACITY) // 1024
        assert reader.capacity == CAPACITY
    finally:
        shared.close()
