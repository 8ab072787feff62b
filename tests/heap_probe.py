"""Run by tests/test_rt.py in a process of its own (memory locks are process-wide): heap
blocks allocated and never written, then the minor page faults of writing them, with or
without `lock_main_heap` first. Prints one JSON line."""

import json
import resource
import sys

import numpy as np

from ufmd.rt import Libc, RtConfig, lock_main_heap

libc = Libc()
libc.mallopt(Libc.M_MMAP_MAX, 0)  # as the daemon's set-up: every block from the heap
blocks = [np.empty(40_000, dtype=np.uint8) for _ in range(1000)]  # never written: their pages untouched
done = lock_main_heap(RtConfig(), libc) if sys.argv[1] == "lock" else "not asked"
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for block in blocks:
    block.fill(1)
print(json.dumps({"done": done, "faults": resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before}))
