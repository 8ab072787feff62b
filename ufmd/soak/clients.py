"""The real-time soak's clients, in a process of their own (`python -m ufmd.soak.clients`): an
operator that sets gains over Zenoh at 10 Hz (a tenth of them invalid), changes the reference,
keeps the arm running and resets it after each fault once the arm is at rest; visitors that
attach, ask for the status and leave; a telemetry subscriber that counts what it lost.

Zenoh and the decoding stay out of the control process, as the bus does (docs/architecture.md).
Each accepted request goes to the control process as a JSON line on stdout (`{"accepted":
"gains", "revision": r, "cycle": c, "gains": {kp, ki, kd}}` or `{"accepted": "<command>",
"cycle": c}`), for its checker to match against the rows; the last line is `{"summary": ...}`.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import threading
import time
from typing import Any

from ufmd import messages
from ufmd.client import Client, ClientError, TelemetryTally
from ufmd.pid import GainBounds
from ufmd.safety import State
from ufmd.soak.report import RequestTally
from ufmd.soak.scenario import REST_ANGLE_RAD, REST_DRIFT_RAD, Request, command_request, gains_request, reference_request

GAINS_PERIOD_S = 0.1  # 10 Hz
STATUS_PERIOD_S = 0.5
VISIT_PERIOD_S = 5.0
REFERENCE_PERIOD_S = 20.0
CONNECT_WITHIN_S = 20.0


def _emit(line: dict[str, Any]) -> None:
    print(json.dumps(line), flush=True)


class Operator:
    def __init__(self, client: Client, rng: random.Random, bounds: GainBounds) -> None:
        self.client = client
        self.rng = rng
        self.bounds = bounds
        self.tally = RequestTally()
        self.telemetry = TelemetryTally()
        self._lock = threading.Lock()
        self._rest_since_y: float | None = None
        self.errors: list[str] = []

    def on_telemetry(self, sample: Any) -> None:
        """On Zenoh's thread: count the batch and its gaps."""
        batch = Client.decode_sample(sample)
        with self._lock:
            self.telemetry.add(batch)

    def telemetry_counts(self) -> tuple[int, int]:
        """Samples received and lost so far."""
        with self._lock:
            return self.telemetry.samples, self.telemetry.lost

    def last_y(self) -> float | None:
        with self._lock:
            values = self.telemetry.last.get("y") or [None]
        return values[-1]

    def send(self, request: Request) -> None:
        key = {"gains": self.client.keys.gains_set, "gains-reset": self.client.keys.gains_reset}.get(
            request.what, self.client.keys.command(request.what))
        try:
            reply = self.client.ask(key, messages.encode(request.message, "msgpack"))
        except ClientError as exc:
            self.tally.unanswered += 1
            if len(self.errors) < 5:
                self.errors.append(f"{request.what}: {exc}")
            return
        ok = bool(reply.get("ok"))
        self.tally.add(request, ok, str(reply.get("reason", "")))
        if ok and request.what.startswith("gains"):
            _emit({"accepted": "gains", "revision": reply["revision"], "cycle": reply["cycle"], "gains": reply["gains"]})
        elif ok:
            _emit({"accepted": request.what, "cycle": reply["cycle"]})

    def push_gains(self) -> None:
        self.send(gains_request(self.rng, self.bounds, valid=self.rng.random() >= 0.1))

    def keep_running(self) -> None:
        """Back to RUNNING from wherever a fault or a command left it: after a fault, only once
        the arm is at rest near the middle (ufmd.soak.virtual's operator does the same)."""
        state = State[self.client.status()["state"]]
        if state is State.FAULT:
            y = self.last_y()
            previous, self._rest_since_y = self._rest_since_y, y
            if y is None or previous is None or abs(y) >= REST_ANGLE_RAD or abs(y - previous) >= REST_DRIFT_RAD / 2:
                return
            self._rest_since_y = None
            self.send(command_request("reset", state))
            state = State[self.client.status()["state"]]
        if state is State.IDLE:
            self.send(command_request("arm", state))
            state = State[self.client.status()["state"]]
        if state is State.ARMED:
            self.send(command_request("start", state))


def visit(connect: str, prefix: str) -> str:
    """A client that attaches, asks for the status and leaves; what went wrong, or ""."""
    try:
        with Client((connect,), prefix, timeout_s=5.0) as visitor:
            visitor.status()
    except ClientError as exc:
        return f"visit: {exc}"
    return ""


def _connected(connect: str, prefix: str) -> Client:
    """A session, once the daemon answers on it."""
    deadline = time.monotonic() + CONNECT_WITHIN_S
    while True:
        client = None
        try:
            client = Client((connect,), prefix, timeout_s=5.0)
            client.status()
            return client
        except ClientError:
            if client is not None:
                client.close()
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ufmd.soak.clients")
    parser.add_argument("--connect", required=True)
    parser.add_argument("--prefix", required=True)
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--until", type=float, required=True, help="when to end, on CLOCK_MONOTONIC (time.monotonic)")
    parser.add_argument("--bounds", required=True, help="the daemon's [gain_bounds] as JSON")
    args = parser.parse_args(argv)
    rng = random.Random(args.seed)
    bounds = GainBounds(**{k: tuple(v) for k, v in json.loads(args.bounds).items()})
    end = args.until
    client = _connected(args.connect, args.prefix)
    operator = Operator(client, rng, bounds)
    subscriber = client.subscribe_telemetry(callback=operator.on_telemetry)
    visits = 0
    now = time.monotonic()
    next_gains, next_status, next_visit, next_reference = now, now, now + VISIT_PERIOD_S, now + REFERENCE_PERIOD_S
    try:
        while (now := time.monotonic()) < end:
            if now >= next_status:
                next_status = now + STATUS_PERIOD_S
                operator.keep_running()
            if now >= next_reference:
                next_reference = now + REFERENCE_PERIOD_S
                operator.send(reference_request(rng, valid=rng.random() >= 0.2))
            if now >= next_visit:
                next_visit = now + VISIT_PERIOD_S
                problem = visit(args.connect, args.prefix)
                visits += not problem
                if problem and len(operator.errors) < 5:
                    operator.errors.append(problem)
            if now >= next_gains:
                next_gains = max(next_gains + GAINS_PERIOD_S, now)  # no burst after a slow visit
                operator.push_gains()
            time.sleep(max(0.0, min(next_gains, next_status) - time.monotonic()))
    finally:
        subscriber.undeclare()
        telemetry = operator.telemetry_counts()
        client.close()
    _emit({"summary": {"requests": operator.tally.as_map(), "telemetry": telemetry, "visits": visits,
                       "errors": operator.errors}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
