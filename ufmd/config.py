"""The daemon's TOML configuration, into typed, frozen, validated objects.

The generic loader (ufmd.typed.build) turns each TOML table into the frozen dataclass its part
of the system declares; this module only says which table goes where. Every error names the
file, the key, the value and what was expected.
"""

from __future__ import annotations

import dataclasses
import math
import typing
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping

from ufmd.arx import ArxModel
from ufmd.bus_config import BusConfig
from ufmd.textfile import read_text, toml_tables
from ufmd.typed import ConfigError, build

from ufmd.pid import PAPER_FPA_GAINS, GainBounds, PidConfig, PidGains
from ufmd.reference import Disturbance, ExperimentConfig, ReferenceConfig
from ufmd.rt import RtConfig
from ufmd.safety import SafetyConfig, output_violation, reference_violation


@dataclass(frozen=True)
class LoopConfig:
    period_s: float = 0.01
    overrun_policy: Literal["skip", "catch-up"] = "skip"
    telemetry_capacity: int = 1 << 16

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and 1e-5 <= self.period_s <= 1.0):
            raise ValueError(f"period_s = {self.period_s!r}: expected 1e-5 .. 1.0 s")
        if self.telemetry_capacity < 16:
            raise ValueError(f"telemetry_capacity = {self.telemetry_capacity}: expected >= 16")


@dataclass(frozen=True)
class HalConfig:
    backend: str = "sim"


@dataclass(frozen=True)
class DaemonConfig:
    # Arm and start the reference as soon as the loop runs, but only after a clean end of the
    # last run (never after a fault, a crash, a kill or a power cut): a rig must not move by
    # itself at boot unless its operator chose so here.
    autostart: bool = False
    status_interval_s: float = 1.0
    state_dir: str = "/var/lib/ufmd"  # gains, audit log, how the last run ended; "" keeps nothing
    predict_gains: bool = True  # run requested gains on the [sim] twin first and warn of a predicted fault

    def __post_init__(self) -> None:
        if not 0.01 <= self.status_interval_s <= 60:
            raise ValueError(f"status_interval_s = {self.status_interval_s!r}: expected 0.01 .. 60 s")


@dataclass(frozen=True)
class Config:
    source: str = field(default="<defaults>", compare=False)
    daemon: DaemonConfig = field(default_factory=DaemonConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    hal: HalConfig = field(default_factory=HalConfig)
    gains: PidGains = PAPER_FPA_GAINS
    gain_bounds: GainBounds = field(default_factory=GainBounds)
    pid: PidConfig = field(default_factory=PidConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    experiment: ExperimentConfig = field(default_factory=ExperimentConfig)
    bus: BusConfig = field(default_factory=BusConfig)
    rt: RtConfig = field(default_factory=RtConfig)
    backend_tables: Mapping[str, Any] = field(default_factory=dict, compare=False)


_SECTIONS = ("daemon", "loop", "hal", "gains", "gain_bounds", "pid", "safety", "reference", "experiment", "bus", "rt")


def parse(text: str, source: str) -> Config:
    return from_data(toml_tables(text, source, ConfigError), source)


def from_data(data: Mapping[str, Any], source: str) -> Config:
    """A configuration from its tables as maps (TOML, or what `to_data` wrote), checked whole."""
    backend_names = set(_backend_names())
    unknown = sorted(set(data) - set(_SECTIONS) - backend_names)
    if unknown:
        raise ConfigError(
            f"{source}: unknown section(s) [{'], ['.join(unknown)}]; known: "
            f"[{'], ['.join(_SECTIONS + tuple(sorted(backend_names)))}]"
        )
    hints = typing.get_type_hints(Config)
    sections = {name: build(hints[name], data[name], f"{source}: [{name}]") for name in _SECTIONS if name in data}
    backend_tables = {name: _plain(_backend_table(name, data[name], source)) for name in backend_names if name in data}
    config = Config(source=source, backend_tables=backend_tables, **sections)
    problem = config.gain_bounds.violation(config.gains)
    if problem:
        raise ConfigError(f"{source}: [gains] {problem} of [gain_bounds]")
    reference = config.reference.build()
    refused = reference_violation(reference.extent(), reference.name, config.safety)
    if refused:
        raise ConfigError(f"{source}: [reference] {refused} of [safety]")
    refused = experiment_violation(config)
    if refused:
        raise ConfigError(f"{source}: [experiment] {refused}")
    backend_config(config)  # validate the chosen backend's table now, not at start-up
    return config


def experiment_violation(config: Config) -> str | None:
    """Why the configured experiment cannot be played at the loop's period within the output
    limits (None if it can, or if there is none); what its model predicts is judged at start-up
    (ufmd.excitation)."""
    experiment = config.experiment
    try:
        experiment.volts(config.loop.period_s)
    except ValueError as exc:
        return str(exc)
    limits = (config.pid.output_min_volts, config.pid.output_max_volts)
    return output_violation(experiment.extent(), experiment.describe(), limits)


def twin(config: Config) -> Config:
    """The simulated twin of the rig, which predictions run on: the [sim] table (its model,
    sensors, flexible mode and disturbance) without its scheduled faults, and no experiment."""
    sim = {k: v for k, v in config.backend_tables.get("sim", {}).items() if k != "faults"}
    return dataclasses.replace(config, hal=HalConfig(backend="sim"), backend_tables={"sim": sim},
                               experiment=ExperimentConfig())


def twin_plant(config: Config) -> tuple[ArxModel, Disturbance]:
    """The twin's model at the loop's period and its disturbance."""
    from ufmd.arx import ModelWarning
    from ufmd.hal import backend_class

    with warnings.catch_warnings():  # the daemon has said what it had to say of the model
        warnings.simplefilter("ignore", ModelWarning)
        hal = backend_class("sim").from_config(backend_config(twin(config)), period_s=config.loop.period_s)
    return hal.model, hal.config.disturbance  # type: ignore[attr-defined]


def to_data(config: Config) -> dict[str, Any]:
    """The configuration as plain maps, as `from_data` reads them (for the bus process)."""
    data: dict[str, Any] = {name: _plain(getattr(config, name)) for name in _SECTIONS}
    data.update(config.backend_tables)
    return data


def _plain(value: Any) -> Any:
    """A built table as TOML would give it: maps, lists and the coerced values (a float field
    written as an integer becomes a float, which msgpack can carry to the bus process whatever
    its size)."""
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value


def load(path: str | Path) -> Config:
    path = Path(path)
    return parse(read_text(path, ConfigError), str(path))


def check_on_this_machine(config: Config) -> None:
    """What only the machine the daemon runs on can say: that its operator group exists
    (refused before the rig is touched, and by `ufmd check-config` on the rig PC)."""
    if not config.bus.enabled:
        return
    try:
        config.bus.operator_gid()
    except ValueError as exc:
        raise ConfigError(f"{config.source}: {exc}") from None


def load_gains_file(path: str | Path) -> PidGains:
    """The [gains] table of a file (a gains file from `ufmd tune`, or a whole configuration)."""
    path = Path(path)
    data = toml_tables(read_text(path, ConfigError), str(path), ConfigError)
    if "gains" not in data:
        raise ConfigError(f"{path}: no [gains] table")
    return build(PidGains, data["gains"], f"{path}: [gains]")


def _backend_names() -> tuple[str, ...]:
    from ufmd.hal import BACKENDS

    return tuple(BACKENDS)


def backend_config(config: Config) -> Any:
    """The chosen backend's own configuration object, built from its table (e.g. [sim])."""
    from ufmd.hal import backend_class

    name = config.hal.backend
    try:
        cls = backend_class(name)
    except ValueError as exc:
        raise ConfigError(f"{config.source}: [hal] backend = {name!r}: {exc}") from None
    return build(cls.config_type, config.backend_tables.get(name, {}), f"{config.source}: [{name}]")


def _backend_table(name: str, table: Any, source: str) -> Any:
    """A backend's table built, whichever backend is chosen: [sim] is the twin's too, and a table
    that cannot be used is refused now rather than when its backend is chosen."""
    from ufmd.hal import backend_class

    return build(backend_class(name).config_type, table, f"{source}: [{name}]")
