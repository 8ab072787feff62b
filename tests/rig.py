"""Building a daemon's loop on the simulated rig for tests, stepped cycle by cycle."""

from __future__ import annotations

import dataclasses
import re

from ufmd.config import Config
from ufmd.daemon import System, build_system
from ufmd.loop import ControlLoop


#: The reason of the fault an injected 0.5 rad encoder jump gives on a running rig: the jump plus
#: what the arm itself moved in that cycle (a few mrad), so +0.49.. or +0.50.. rad.
HALF_RADIAN_JUMP = re.compile(r"hub angle jumped \+0\.(49|50)\d* rad")


def sim_system(running: bool = True, **sections) -> System:
    """A virtual-time system on the simulated rig, HAL open, optionally armed and running.

    `sections` replace parts of the default configuration, e.g. safety=SafetyConfig(...).
    """
    system = build_system(dataclasses.replace(Config(), **sections), virtual_time=True)
    system.hal.open()
    if running:
        system.loop.arm_and_start()
    return system


def run_cycles(loop: ControlLoop, count: int) -> None:
    for _ in range(count):
        loop.cycle()
