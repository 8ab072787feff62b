"""Building a daemon's loop on the simulated rig for tests, stepped cycle by cycle."""

from __future__ import annotations

import dataclasses

from ufmd.config import Config
from ufmd.daemon import System, build_system
from ufmd.loop import ControlLoop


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
