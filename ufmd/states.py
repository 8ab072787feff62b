"""The daemon's states, once: the supervisor moves between them (ufmd.safety), telemetry carries
their numbers, status and the clients their names. Imports nothing, so that a client command
names them without loading the supervisor."""

from __future__ import annotations

import enum


class State(enum.IntEnum):
    IDLE = 0
    ARMED = 1
    RUNNING = 2
    FAULT = 3
    STOPPED = 4


STATE_NAMES = tuple(s.name for s in State)
