"""The bus's last resorts: a bug met while serving a request, and a reply that cannot be encoded,
still end in an answer (and an audit record for a request that is audited)."""

from __future__ import annotations

import json
import math

import msgpack
import pytest

from test_fuzz import BusUnderTest, FakeQuery
from ufmd import messages


@pytest.fixture
def under_test():
    bus = BusUnderTest()
    yield bus
    bus.close()


def reply_of(query: FakeQuery) -> dict:
    assert len(query.replies) == 1 and query.dropped
    _, payload, encoding = query.replies[0]
    return json.loads(payload) if encoding == "application/json" else msgpack.unpackb(payload)


def test_a_bug_met_while_serving_a_request_is_answered_audited_and_logged(under_test, monkeypatch, caplog):
    def broken(*args, **kwargs):
        raise KeyError("a bug")

    monkeypatch.setattr(messages, "parse_gains_request", broken)
    query = FakeQuery("ufm/rig1/gains/set", msgpack.packb({"v": 1, "kp": 5.0, "ki": 4.0, "kd": 0.6}), {})
    under_test.ask(query)
    answer = reply_of(query)
    assert answer["ok"] is False
    assert answer["reason"] == "internal error: KeyError (in the daemon's log); the request was not applied"
    assert [(r["key"], r["result"], r["reason"]) for r in under_test.audit] == [
        ("ufm/rig1/gains/set", "rejected", answer["reason"])]
    assert "request on ufm/rig1/gains/set failed" in caplog.text and "KeyError: 'a bug'" in caplog.text
    assert not under_test.bus._pending


def test_a_reply_that_cannot_be_encoded_becomes_a_refusal_that_says_so(under_test):
    under_test.bus.status_snapshot["output_volts"] = math.nan  # JSON cannot carry it
    query = FakeQuery("ufm/rig1/status", None, {"format": "json"})
    under_test.ask(query)
    answer = reply_of(query)
    assert answer == {"v": messages.SCHEMA_VERSION, "ok": False,
                      "reason": "internal error: the reply cannot be encoded in json (ValueError); ask for the status"}


def test_a_request_refused_for_a_full_queue_is_answered_audited_and_counted_in_the_log(under_test, caplog):
    depth = under_test.bus.config.queue_depth
    waiting = [FakeQuery("ufm/rig1/cmd/arm", b"\x80", {}) for _ in range(depth)]
    for query in waiting:
        under_test.session.deliver(query)
    refused = FakeQuery("ufm/rig1/cmd/arm", b"\x80", {})
    under_test.session.deliver(refused)
    assert reply_of(refused)["reason"] == f"the daemon's bus has {depth} requests waiting; try again"
    assert under_test.audit[-1]["reason"] == reply_of(refused)["reason"]
    under_test.bus.step()
    assert "1 request(s) refused: the bus's queue was full" in caplog.text
