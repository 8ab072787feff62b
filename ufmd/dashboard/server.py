"""The dashboard's web server: the page and its assets, and one WebSocket per open page.

Everything the daemon says (telemetry frames, status, whether it is reachable) is pushed to
every page as it comes; a page that cannot keep up loses display frames (counted on the page),
never the daemon's telemetry, and never holds up the other pages. A page's requests go to the
daemon through the bridge on a worker thread, so that a slow reply holds up nothing else.
"""

from __future__ import annotations

import asyncio
import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web

from ufmd import __version__
from ufmd.client import ClientError
from ufmd.states import STATE_NAMES
from ufmd.dashboard.bridge import DaemonBridge
from ufmd.dashboard.display import SERIES
from ufmd.dashboard.operate import OperateError, parse_request

log = logging.getLogger("ufmd.dashboard")

STATIC = Path(__file__).resolve().parent / "static"  # package data (pyproject.toml)
PAGE_QUEUE = 256  # frames waiting for one page; beyond it the oldest go (about 2.5 s at 1 kHz)


@dataclass(frozen=True)
class PageSettings:
    """What the page is told when it opens."""
    rig: str
    endpoints: tuple[str, ...]
    window_s: float
    read_only: bool


class Pages:
    """The open pages, and the last word of each kind for a page that opens later."""

    def __init__(self) -> None:
        self._queues: set[asyncio.Queue[str]] = set()
        self._latest: dict[str, str] = {}

    def broadcast(self, message: dict[str, Any]) -> None:
        """On the event loop: queue `message` for every page."""
        try:
            text = json.dumps(message, allow_nan=False, separators=(",", ":"))
        except ValueError as exc:
            log.warning("%s message not sent: %s", message.get("type"), exc)
            return
        if message["type"] in ("link", "status"):
            self._latest[message["type"]] = text
        for queue in self._queues:
            if queue.full():
                queue.get_nowait()
            queue.put_nowait(text)

    def open(self) -> asyncio.Queue[str]:
        queue: asyncio.Queue[str] = asyncio.Queue(PAGE_QUEUE)
        for text in self._latest.values():
            queue.put_nowait(text)
        self._queues.add(queue)
        return queue

    def close(self, queue: asyncio.Queue[str]) -> None:
        self._queues.discard(queue)


def build_app(settings: PageSettings, bridge: DaemonBridge, pages: Pages) -> web.Application:
    app = web.Application()

    async def index(_: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def socket(request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        await ws.send_json(_hello(settings))
        queue = pages.open()
        sender = asyncio.create_task(_send(ws, queue))
        try:
            async for message in ws:
                if message.type == WSMsgType.TEXT:
                    await ws.send_json(await _answer(message.data, settings, bridge))
        finally:
            pages.close(queue)
            sender.cancel()
        return ws

    app.router.add_get("/", index)
    app.router.add_get("/ws", socket)
    app.router.add_static("/static/", str(STATIC))
    return app


def _hello(settings: PageSettings) -> dict[str, Any]:
    return {"type": "hello", "version": __version__, **asdict(settings), "states": list(STATE_NAMES),
            "series": [asdict(s) for s in SERIES]}


async def _send(ws: web.WebSocketResponse, queue: asyncio.Queue[str]) -> None:
    while not ws.closed:
        await ws.send_str(await queue.get())


async def _answer(text: str, settings: PageSettings, bridge: DaemonBridge) -> dict[str, Any]:
    """The reply to one of the page's requests: the daemon's answer, or why there is none."""
    reply: dict[str, Any] = {"type": "reply", "id": None}
    try:
        message = json.loads(text)
        if not isinstance(message, dict):
            raise OperateError("expected a JSON object")
        reply["id"] = message.get("id")
        if settings.read_only:
            raise OperateError("this dashboard is read-only (started with --read-only)")
        request = parse_request(message)
        reply["answer"] = await asyncio.get_running_loop().run_in_executor(None, bridge.call, request)
    except (ValueError, ClientError) as exc:  # OperateError and malformed JSON are ValueErrors
        reply["error"] = str(exc)
    return reply
