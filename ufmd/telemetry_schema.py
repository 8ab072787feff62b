"""The telemetry schema: every field of a cycle's record, defined once.

The ring's layout (ufmd.telemetry), the row the loop fills each cycle, the bus's telemetry batch,
the CSV of `--record`, the line of `ufmd watch` and the per-sample table of docs/messages.md are
all read from FIELDS. A new field is one row here and the line of ufmd.loop that sets it; the
tests check that every field reaches the wire, the CSV and the document.

A field never changes its meaning, type or keys once published: a new one takes the next
`since`, and the batch's `telemetry_v` (the highest `since`) tells a reader what to expect.
This module imports nothing, so that clients and documents can read it cheaply.
"""

from __future__ import annotations

from dataclasses import dataclass

from ufmd.states import State

#: The numpy dtype codes a field may have: floats travel with NaN as nil, integers as they are.
DTYPES = ("f8", "i1", "i4")


@dataclass(frozen=True)
class Field:
    name: str  # in the ring, the loop's row and the CSV header; ends with its unit (y_rad)
    dtype: str  # the numpy dtype code in the ring, one of DTYPES
    unit: str  # "" for a flag, a code or a count
    wire: str  # the key of its list in the telemetry batch
    csv_format: str  # printf format of its CSV column
    doc: str  # one line for docs/messages.md
    since: int = 1  # the telemetry version that added it
    watch: bool = True  # shown as `wire=value unit` on `ufmd watch`'s line

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"telemetry field {self.name!r}: the name must be an identifier")
        if self.dtype not in DTYPES:
            raise ValueError(f"telemetry field {self.name!r}: dtype {self.dtype!r}, expected one of {DTYPES}")

    @property
    def is_float(self) -> bool:
        return self.dtype.startswith("f")


FIELDS: tuple[Field, ...] = (
    Field("t_s", "f8", "s", "t", "%.6f", "loop time of the cycle (its grid time since the loop started)", watch=False),
    Field("r_rad", "f8", "rad", "r", "%.9g", "the reference; nil when not running"),
    Field("y_rad", "f8", "rad", "y", "%.9g", "the measured hub angle; nil when no sample came"),
    Field("u_volts", "f8", "V", "u", "%.9g", "the motor voltage written (the safe value when not running)"),
    Field("accel_mps2", "f8", "m/s^2", "accel", "%.9g", "the tip acceleration; nil when no sample came"),
    Field("state", "i1", "", "state", "%d", ", ".join(f"{s.value} {s.name}" for s in State), watch=False),
    Field("missed", "i1", "", "missed", "%d", "1 where the cycle had no usable sample (a timeout, a damaged frame: "
          "counted against `[safety]`'s miss budget)", watch=False),
    Field("gains_revision", "i4", "", "revision", "%d", "the gain set active in the cycle (as `revision` in the gains "
          "reply)", since=2, watch=False),
    Field("p_volts", "f8", "V", "p", "%.9g", "the PID's proportional term Kp e; nil when the PID did not compute",
          since=2),
    Field("i_volts", "f8", "V", "i", "%.9g", "its integral term (the integral the output used); nil likewise", since=2),
    Field("d_volts", "f8", "V", "d", "%.9g", "its derivative term Kd d (d filtered); nil likewise", since=2),
    Field("saturated", "i1", "", "saturated", "%d", "1 where the PID's output p + i + d was clipped to the `[pid]` "
          "output limits (then u is the limit)", since=2),
    Field("excitation_volts", "f8", "V", "excitation", "%.9g", "the identification experiment's excitation in the "
          "cycle (open loop it is u, and r is nil; closed loop it is added to the PID's output); nil when none plays",
          since=3),
)

TELEMETRY_VERSION = max(f.since for f in FIELDS)


def markdown_table() -> str:
    """The per-sample table of docs/messages.md (`python -m ufmd.telemetry_schema` prints it)."""
    lines = ["| key | CSV column | type | unit | | since |", "|---|---|---|---|---|---|"]
    for f in FIELDS:
        kind = "list of float or nil" if f.is_float else "list of int"
        lines.append(f"| `{f.wire}` | `{f.name}` | {kind} | {f.unit} | {f.doc} | {f.since} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(markdown_table(), end="")
