"""The dashboard's session to the daemon, kept open for as long as the dashboard runs.

A thread opens a `Client` (the same session, keys and identity as `ufmd status`), subscribes
to telemetry and status with callbacks (Zenoh's threads hand each message over as it comes: no
polling), and watches the daemon's liveliness token: its withdrawal (a daemon that stopped or
died) closes the session at once. A daemon that says nothing for `stale_s` (it publishes its
status every second) is asked once, and no answer closes the session too. While no daemon
answers, the page is told why and a session is opened again every `retry_s`: a daemon absent
at the start, stopped or restarted is found again without the operator doing anything.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable

import zenoh

from ufmd.client import Client, ClientError
from ufmd.dashboard.display import Decimator

log = logging.getLogger("ufmd.dashboard")

Publish = Callable[[dict[str, Any]], None]


class NotConnected(ClientError):
    """A request while no daemon answers."""


class DaemonBridge:
    def __init__(self, open_client: Callable[[], Client], publish: Publish, retry_s: float = 1.0,
                 stale_s: float = 3.0) -> None:
        self._open_client = open_client
        self._publish = publish
        self.retry_s = retry_s
        self.stale_s = stale_s
        self._stop = threading.Event()
        self._lock = threading.Lock()  # the client in use, and the decimator the callbacks share
        self._client: Client | None = None
        self._decimator = Decimator()
        self._heard_s = 0.0
        self._gone = threading.Event()  # the daemon's liveliness token withdrawn
        self._thread = threading.Thread(target=self._run, name="ufmd-dashboard-bridge", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)

    def call(self, request: Callable[[Client], dict[str, Any]]) -> dict[str, Any]:
        """`request(client)` on the open session (blocking: run it off the event loop)."""
        with self._lock:
            client = self._client
        if client is None:
            raise NotConnected("daemon not reachable: the request was not sent")
        return request(client)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                client = self._open_client()
            except ClientError as exc:
                self._link(False, str(exc))
                self._stop.wait(self.retry_s)
                continue
            try:
                self._serve(client)
            finally:
                with self._lock:
                    self._client = None
                client.close()

    def _serve(self, client: Client) -> None:
        """Until the daemon stops answering (or the dashboard stops)."""
        self._gone.clear()
        with self._lock:
            self._decimator.restart()  # maybe another daemon, maybe samples missed: the plots start again
        subscribers = (
            client.session.liveliness().declare_subscriber(client.keys.alive, self._on_alive),
            client.subscribe_telemetry(callback=self._on_telemetry),
            client.session.declare_subscriber(client.keys.status, self._on_status),
        )
        try:
            if not self._ask_status(client):
                return
            with self._lock:
                self._client = client
            self._link(True, f"connected to {', '.join(client.endpoints)}")
            while not self._stop.wait(0.1):
                if self._gone.is_set():
                    self._link(False, "the daemon went away (it withdrew its liveliness token)")
                    return
                if time.monotonic() - self._heard_s > self.stale_s and not self._ask_status(client):
                    return
        finally:
            for subscriber in subscribers:
                subscriber.undeclare()

    def _ask_status(self, client: Client) -> bool:
        try:
            self._on_status_message(client.status())
            return True
        except ClientError as exc:
            self._link(False, str(exc))
            return False

    def _link(self, reachable: bool, detail: str) -> None:
        self._publish({"type": "link", "reachable": reachable, "detail": detail})

    def _on_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            self._gone.set()

    def _on_telemetry(self, sample: zenoh.Sample) -> None:
        try:
            batch = Client.decode_sample(sample)
            with self._lock:
                frame = self._decimator.frame(batch)
        except (ValueError, KeyError, TypeError) as exc:  # a batch not as docs/messages.md says
            log.warning("telemetry batch skipped: %s", exc)
            return
        self._heard_s = time.monotonic()
        self._publish(frame)

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            self._on_status_message(Client.decode_sample(sample))
        except ValueError as exc:
            log.warning("status message skipped: %s", exc)

    def _on_status_message(self, status: dict[str, Any]) -> None:
        self._heard_s = time.monotonic()
        self._publish({"type": "status", "status": status})
