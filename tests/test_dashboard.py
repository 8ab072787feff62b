"""The dashboard's parts without a browser: what the plots are given, the page's requests, the
bind check, and the web server's socket (tests/test_dashboard_browser.py drives the real page)."""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys

import pytest
from aiohttp.test_utils import TestClient, TestServer

from ufmd.client import ClientError
from ufmd.dashboard.command import check_bind
from ufmd.dashboard.display import Decimator
from ufmd.dashboard.operate import OperateError, parse_request
from ufmd.dashboard.server import PAGE_QUEUE, PageSettings, Pages, build_app
from ufmd.pid import PidGains
from ufmd.typed import ConfigError

from daemon_process import REPO


def batch(seq: int, n: int, period_s: float, y: list | None = None, **columns) -> dict:
    values = {key: [0.0] * n for key in ("r", "u", "accel")}
    values.update(columns)
    return {"seq": seq, "n": n, "period_s": period_s, "t": [(seq + k) * period_s for k in range(n)],
            "y": y if y is not None else [0.0] * n, "state": [2] * n, "fault": "", "gains": {"kp": 6, "ki": 4, "kd": 0.5},
            "gains_revision": 0, **values}


def test_at_1_khz_a_bucket_is_two_points_that_keep_its_extremes_in_order():
    y = [0.0, 0.1, 0.9, 0.2, 0.0, -0.4, 0.1, 0.0, 0.0, 0.0]  # the peak before the trough
    frame = Decimator().frame(batch(0, 10, 0.001, y=y))
    assert frame["t"] == pytest.approx([0.0, 0.009]) and frame["y"] == [0.9, -0.4]
    frame = Decimator().frame(batch(0, 10, 0.001, y=y[::-1]))
    assert frame["y"] == [-0.4, 0.9]
    assert frame["seq_last"] == 9 and frame["t_last"] == pytest.approx(0.009) and frame["received"] == 10


def test_at_100_hz_every_sample_is_a_point_and_nil_stays_a_gap():
    frame = Decimator().frame(batch(0, 10, 0.01, y=[0.1] * 9 + [None], r=[None] + [0.3] * 9))
    assert len(frame["t"]) == 10 and frame["y"][-1] is None and frame["r"][0] is None
    assert frame["e"][0] is None and frame["e"][1] == pytest.approx(0.2) and frame["e"][-1] is None


def test_lost_samples_are_counted_and_a_restarted_sequence_is_a_new_epoch():
    decimator = Decimator()
    decimator.frame(batch(0, 10, 0.01))
    assert decimator.frame(batch(30, 10, 0.01))["lost"] == 20
    restarted = decimator.frame(batch(0, 10, 0.01))
    assert restarted["epoch"] == 1 and restarted["lost"] == 0 and restarted["received"] == 10
    decimator.restart()  # a new session: a daemon started again may be past the last seq seen
    later = decimator.frame(batch(500, 10, 0.01))
    assert later["epoch"] == 2 and later["lost"] == 0 and later["received"] == 10


class FakeClient:
    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def set_gains(self, gains, requester):
        self.calls.append(("set_gains", gains, requester))
        return {"ok": True}

    def reset_gains(self, requester):
        self.calls.append(("reset_gains", requester))
        return {"ok": True}

    def command(self, name, arguments, requester):
        self.calls.append(("command", name, arguments, requester))
        return {"ok": True}


def test_the_pages_requests_become_the_client_calls_of_ufmd_gains_and_cmd():
    client = FakeClient()
    parse_request({"op": "gains_set", "kp": "5", "ki": 4, "kd": 0.6})(client)
    parse_request({"op": "gains_reset"})(client)
    parse_request({"op": "cmd", "name": "reference", "args": {"kind": "step", "amplitude_rad": "0.2"}})(client)
    parse_request({"op": "cmd", "name": "arm"})(client)
    assert client.calls[0][:2] == ("set_gains", PidGains(5.0, 4.0, 0.6)) and client.calls[0][2].endswith("(dashboard)")
    assert client.calls[2][1:3] == ("reference", {"kind": "step", "amplitude_rad": 0.2})
    assert client.calls[3][1:3] == ("arm", {})


@pytest.mark.parametrize("message, says", [
    ({"op": "gains_set", "kp": "x", "ki": 1, "kd": 1}, "kp = 'x': expected a number"),
    ({"op": "gains_set", "kp": 1, "ki": 1}, "kd = None: expected a number"),
    ({"op": "gains_set", "kp": "nan", "ki": 1, "kd": 1}, "kp = nan: expected a finite number"),
    ({"op": "cmd", "name": "launch"}, "command 'launch': expected one of arm, start"),
    ({"op": "cmd", "name": "arm", "args": {"kind": "step"}}, "arm: unexpected field(s) kind"),
    ({"op": "cmd", "name": "reference", "args": {"kind": "step", "speed": 1}}, "reference: unexpected field(s) speed"),
    ({"op": "delete"}, "op = 'delete': expected gains_set, gains_reset or cmd"),
])
def test_a_malformed_request_from_the_page_says_what_is_wrong(message, says):
    with pytest.raises(OperateError) as caught:
        parse_request(message)
    assert str(caught.value).startswith(says)


def test_a_bind_beyond_loopback_needs_allow_remote():
    for address in ("127.0.0.1", "::1", "localhost", "127.0.0.2"):
        check_bind(address, allow_remote=False)
    with pytest.raises(ConfigError, match="0.0.0.0: not a loopback address.*add --allow-remote"):
        check_bind("0.0.0.0", allow_remote=False)
    check_bind("0.0.0.0", allow_remote=True)
    with pytest.raises(ConfigError, match="expected an IP address or localhost"):
        check_bind("rig-pc", allow_remote=True)


def test_the_command_refuses_a_remote_bind_in_one_line():
    result = subprocess.run([sys.executable, "-m", "ufmd", "dashboard", "--bind", "0.0.0.0"],
                            capture_output=True, text=True, timeout=30, cwd=REPO)
    assert result.returncode == 2
    assert result.stderr.startswith("ufmd: error: --bind 0.0.0.0: not a loopback address") and result.stdout == ""


def test_a_port_in_use_is_one_line_naming_it():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = subprocess.run([sys.executable, "-m", "ufmd", "dashboard", "--port", str(port)],
                                capture_output=True, text=True, timeout=30, cwd=REPO)
    assert result.returncode == 2
    assert result.stderr.startswith(f"ufmd: error: --bind 127.0.0.1 --port {port}: cannot serve there: ")
    assert "address already in use" in result.stderr.lower()


class FakeBridge:
    def __init__(self) -> None:
        self.client = FakeClient()

    def call(self, request):
        if self.client is None:
            raise ClientError("daemon not reachable: the request was not sent")
        return request(self.client)


def socket_exchange(read_only: bool, bridge: FakeBridge, requests: list[dict]) -> list[dict]:
    """What a page receives: the hello, the latest link word, then a reply per request."""
    async def exchange() -> list[dict]:
        pages = Pages()
        app = build_app(PageSettings("ufm/rig1", ("tcp/127.0.0.1:7447",), 10.0, read_only), bridge, pages)
        async with TestClient(TestServer(app)) as client:
            pages.broadcast({"type": "link", "reachable": True, "detail": "connected"})
            ws = await client.ws_connect("/ws")
            received = [await ws.receive_json(timeout=5), await ws.receive_json(timeout=5)]
            for request in requests:
                await ws.send_json(request)
                received.append(await ws.receive_json(timeout=5))
            await ws.close()
            page = await client.get("/")
            assert page.status == 200 and "uPlot.iife.min.js" in await page.text()
            assert (await client.get("/static/vendor/uPlot.iife.min.js")).status == 200
        return received

    return asyncio.run(exchange())


def test_the_socket_says_hello_replays_the_link_and_answers_requests():
    bridge = FakeBridge()
    hello, link, reply, bad = socket_exchange(False, bridge, [
        {"id": 7, "op": "gains_set", "kp": 5, "ki": 4, "kd": 0.6}, {"id": 8, "op": "cmd", "name": "x"}])
    assert hello["type"] == "hello" and hello["states"][3] == "FAULT" and [s["key"] for s in hello["series"]][:2] == ["r", "y"]
    assert link == {"type": "link", "reachable": True, "detail": "connected"}
    assert reply == {"type": "reply", "id": 7, "answer": {"ok": True}} and bridge.client.calls[0][0] == "set_gains"
    assert bad["id"] == 8 and bad["error"].startswith("command 'x'")


def test_a_read_only_dashboard_sends_nothing_to_the_daemon():
    bridge = FakeBridge()
    _, _, reply = socket_exchange(True, bridge, [{"id": 1, "op": "cmd", "name": "arm"}])
    assert reply["error"] == "this dashboard is read-only (started with --read-only)" and bridge.client.calls == []


def test_a_request_without_a_daemon_says_it_was_not_sent():
    bridge = FakeBridge()
    bridge.client = None
    _, _, reply = socket_exchange(False, bridge, [{"id": 1, "op": "cmd", "name": "arm"}])
    assert reply["error"] == "daemon not reachable: the request was not sent"


def test_a_page_that_does_not_keep_up_loses_its_oldest_frames_only():
    async def fill() -> tuple[int, dict]:
        pages = Pages()
        queue = pages.open()
        for k in range(PAGE_QUEUE + 5):
            pages.broadcast({"type": "samples", "k": k})
        return queue.qsize(), queue.get_nowait()

    size, oldest = asyncio.run(fill())
    assert size == PAGE_QUEUE and '"k":5' in oldest


def test_the_page_and_its_vendored_chart_library_are_in_the_package():
    """tests/test_packaging.py checks that every such file is package data, so the wheel ships it."""
    package = REPO / "ufmd" / "dashboard"
    assets = {p.relative_to(package).as_posix() for p in (package / "static").rglob("*") if p.is_file()}
    assert {"static/index.html", "static/vendor/uPlot.iife.min.js", "static/vendor/LICENSE-uPlot"} <= assets
