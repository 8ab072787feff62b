"""Run by tests/test_rt.py in a process of its own (malloc's settings are process-wide): free
chunks whose pages were never written, then the minor page faults of allocations that land in
them, with or without `Libc.touch_free_heap` first. Prints one JSON line."""

import ctypes, json, resource, sys
import numpy as np
from ufmd.rt import Libc
libc = Libc()
libc.mallopt(Libc.M_TRIM_THRESHOLD, -1)
libc.mallopt(Libc.M_MMAP_MAX, 0)
blocks = [np.empty(40_000, dtype=np.uint8) for _ in range(2000)]  # never written: pages untouched
del blocks[::2]  # free chunks between live ones, their pages never touched
touched = libc.touch_free_heap() if sys.argv[1] == "touch" else 0
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
again = [np.empty(40_000, dtype=np.uint8) for _ in range(1000)]
for a in again:
    a.fill(1)
print(json.dumps({"touched": touched, "faults": resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before}))
