"""The Zenoh session configuration every ufmd session uses, the bus process's and the clients'.

A module of its own so that a client needs Zenoh and nothing of the daemon's side.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import zenoh


def session_config(
    mode: str, listen: tuple[str, ...] = (), connect: tuple[str, ...] = (), config_file: str | Path = ""
) -> zenoh.Config:
    """A Zenoh configuration with multicast scouting and gossip off and named endpoints.

    With `config_file` (JSON5: TLS, access control), the file's endpoints are used as they are.
    """
    if config_file:
        try:
            config = zenoh.Config.from_file(str(config_file))
        except Exception as exc:  # zenoh reports file and parse errors as one exception type
            raise ValueError(f"{config_file}: not a usable Zenoh configuration: {exc}") from None
    else:
        config = zenoh.Config()
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    return config


def zenoh_error_text(exc: BaseException) -> str:
    """Zenoh's error for a person: without the Rust source locations it appends (` at …/tcp.rs:61.`)."""
    return re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(exc)).strip()
