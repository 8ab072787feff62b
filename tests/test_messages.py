from __future__ import annotations

import math

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ufmd.messages import MessageError, command_request, decode, encode, parse_gains_request
from ufmd.pid import GainBounds

BOUNDS = GainBounds()


json_values = st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers(-(2**63), 2**64 - 1) | st.text(max_size=10),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=5), children, max_size=4),
    max_leaves=20,
)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(["v", "kp", "ki", "kd", "requester", "x"]), json_values, max_size=6))
def test_arbitrary_maps_are_accepted_only_when_valid(message):
    for fmt in ("msgpack",):
        try:
            decoded, _ = decode(encode(message, fmt), 1 << 16)
            request = parse_gains_request(decoded, BOUNDS)
        except MessageError:
            continue
        g = request.gains
        assert all(math.isfinite(x) for x in (g.kp, g.ki, g.kd))
        assert BOUNDS.violation(g) is None
        assert set(message) <= {"v", "kp", "ki", "kd", "requester"}


def test_deeply_nested_json_is_malformed_not_a_crash():
    with pytest.raises(MessageError, match="malformed JSON"):
        decode(b"{" + b'"a":[' * 100000, 1 << 20)


def test_json_and_msgpack_give_the_same_map():
    message = {"v": 1, "kp": 6.0, "ki": 4.4613, "kd": 0.5}
    assert decode(encode(message, "json"), 4096) == (message, "json")
    assert decode(encode(message, "msgpack"), 4096) == (message, "msgpack")


def test_the_size_limit_is_checked_before_decoding():
    with pytest.raises(MessageError, match="payload of 5000 bytes exceeds the limit of 4096"):
        decode(msgpack.packb("x" * 4997), 4096)


def test_a_reference_that_could_overflow_the_law_is_refused():
    with pytest.raises(MessageError, match=r"frequency_hz = 1e\+307: expected > 0 and <= 100 Hz"):
        command_request("reference", {"kind": "sine", "frequency_hz": 1e307})
    with pytest.raises(MessageError, match="start_s = -1.0"):
        command_request("reference", {"kind": "step", "start_s": -1.0})
