"""Malformed requests to a real daemon over Zenoh (loopback, a free port, multicast scouting off):
every one is answered with a reason, audited where requests are audited, and logged, a flood
of them counted rather than dropped; the daemon goes on as it was."""

from __future__ import annotations

import json
import re

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from daemon_process import running_daemon, wait_for
from fuzzing import fuzz
from test_fuzz import AUDITED, BIG, BOUNDS, KEYS, payloads
from ufmd import messages
from ufmd.bus_config import BusConfig
from ufmd.messages import MessageError
from ufmd.pid import PidGains

PREFIX = "ufm/rig1"
FOUND_FROM_OUTSIDE = [
    f'{{"v":1,"kp":{BIG},"ki":1,"kd":1}}'.encode(),
    f'{{"v":{BIG},"kp":3,"ki":1,"kd":1}}'.encode(),
    f'{{"v":1,"kind":"step","amplitude_rad":{BIG}}}'.encode(),
    b'{"v":1,"kind":"hold","offset_rad":1' + b"0" * 30 + b"}",  # a float, but not an integer msgpack carries
    *(b"\x81\xa1v" + b"\x91" * depth + b"\x01" for depth in (990, 1000, 1023, 1024, 3000)),
    b'{"v":' + b"[" * 1000 + b"]" * 1000 + b"}",
]


class Sent:
    """What the tests sent to the daemon, to hold its audit and its log to."""

    def __init__(self) -> None:
        self.audited = 0
        self.refused: dict[str, int] = {}  # audited key → refusals


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("malformed")
    with running_daemon(tmp_path, state="RUNNING") as process, process.client(timeout_s=5.0) as client:
        before = client.gains()
        sent = Sent()
        yield process, client, sent
        assert client.gains()["gains"] == before["gains"]  # nothing malformed changed them
        assert client.status()["state"] == "RUNNING"
    audit_path = tmp_path / "state" / "audit.jsonl"
    audit = wait_for(lambda: _lines(audit_path) if len(_lines(audit_path)) >= sent.audited else None, 10.0,
                     f"{sent.audited} audit records")
    assert len(audit) == sent.audited and all(json.loads(line)["result"] == "rejected" for line in audit)
    assert _logged_refusals(process.output()) == sent.refused  # each logged, or counted in a summary line


def _lines(path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


def _logged_refusals(log: str) -> dict[str, int]:
    """Refusals in the daemon's log by key: a line each, or a count in a summary line."""
    counts: dict[str, int] = {}
    for key in re.findall(r"WARNING ufmd\.bus: (\S+) from \S+ rejected: ", log):
        counts[key] = counts.get(key, 0) + 1
    for key, more in re.findall(r"WARNING ufmd\.bus: (\S+) rejected: (\d+) more like this", log):
        counts[key] = counts.get(key, 0) + int(more)
    return counts


def ask(daemon, key: str, payload: bytes | None) -> dict:
    _, client, sent = daemon
    full_key = f"{PREFIX}/{key}"
    answer = client.ask(full_key, payload)  # ClientError if no reply came
    if key in AUDITED:
        sent.audited += 1
        sent.refused[full_key] = sent.refused.get(full_key, 0) + 1
    return answer


@pytest.mark.parametrize("key", KEYS)
def test_the_requests_found_from_outside_are_each_answered_with_a_reason(daemon, key):
    for payload in FOUND_FROM_OUTSIDE:
        answer = ask(daemon, key, payload)
        if key == "status":
            assert answer["state"] == "RUNNING"
            continue
        assert answer["ok"] is False and answer["reason"], (key, payload[:40], answer)
        assert "internal error" not in answer["reason"], (key, payload[:40], answer)


def _refused_offline(key: str, payload: bytes) -> bool:
    """Whether the messages module refuses `payload` on `key` (a valid one could stop the daemon)."""
    try:
        message, _ = messages.decode(payload, BusConfig().max_payload_bytes)
        if key == "gains/set":
            messages.parse_gains_request(message, BOUNDS)
        elif key == "gains/reset":
            messages.parse_gains_reset(message, PidGains(6.0, 4.4613, 0.5), BOUNDS)
        elif key.startswith("cmd/"):
            name = key.removeprefix("cmd/")
            messages.command_request(name, messages.parse_command_request(name, message)[0])
    except MessageError:
        return True
    return key == "gains"  # read-only: any payload is refused


@fuzz(0.5)
@given(st.sampled_from(KEYS), payloads)
def test_fuzzed_requests_are_each_answered(daemon, key, payload):
    """Any payload on any key: an answer; a refusal with its reason where it is malformed (the
    ones that happen to be valid are not sent: a valid `stop` would end the daemon)."""
    assume(key == "status" or _refused_offline(key, payload))
    answer = ask(daemon, key, payload)
    if key == "status":
        assert answer["state"] == "RUNNING"
        return
    assert answer["ok"] is False and answer["reason"] and "internal error" not in answer["reason"]
