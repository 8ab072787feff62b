"""`ufmd dashboard`: the live operator page, served by a Zenoh client of the daemon.

It binds 127.0.0.1 unless told otherwise. The page has no log-in of its own: whoever reaches it
acts with the dashboard's Zenoh identity (its `--zenoh-config`, the TLS certificate the
daemon's access-control list judges), so a bind beyond loopback needs `--allow-remote`, and
`--read-only` serves the views without the controls.
"""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import sys

from aiohttp import web

from ufmd.client_commands import client_from_args, client_options
from ufmd.dashboard.bridge import DaemonBridge
from ufmd.dashboard.server import PageSettings, Pages, build_app
from ufmd.options import positive_number
from ufmd.typed import ConfigError

DEFAULT_PORT = 8470
LOOPBACK_NAMES = ("localhost",)

DESCRIPTION = """\
A live page for the daemon in a browser: plots of the hub angle and its reference,
the motor voltage, the tip acceleration and the tracking error; the state, the
fault and the loop statistics; the gains form and the commands. It is a Zenoh
client of the daemon like `ufmd status`: the same keys, checks and access control.
It keeps trying while no daemon answers, and finds a restarted one by itself."""

EPILOG = """\
remote access: --bind 0.0.0.0 --allow-remote serves the page to the network. The
page has no log-in: anyone who reaches the port can set gains and move the arm
with this dashboard's Zenoh identity (--zenoh-config: an operator's certificate
lets them operate, a viewer's only watch). Add --read-only to serve the views alone."""


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("dashboard", parents=[client_options()], description=DESCRIPTION, epilog=EPILOG,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bind", default="127.0.0.1", metavar="ADDRESS",
                        help="the address to serve the page on (default 127.0.0.1, this machine only)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"its port (default {DEFAULT_PORT}; 0: any free one)")
    parser.add_argument("--allow-remote", action="store_true",
                        help="allow a --bind beyond loopback (see 'remote access' below)")
    parser.add_argument("--read-only", action="store_true", help="serve the views without the gains and commands")
    parser.add_argument("--window", type=positive_number, default=10.0, metavar="S",
                        help="the plots' initial time window (default 10 s; the page can change it)")
    parser.set_defaults(handler=_dashboard)


def check_bind(address: str, allow_remote: bool) -> None:
    """A bind beyond loopback only when asked for with --allow-remote."""
    try:
        loopback = address in LOOPBACK_NAMES or ipaddress.ip_address(address).is_loopback
    except ValueError:
        raise ConfigError(f"--bind {address}: expected an IP address or localhost") from None
    if not loopback and not allow_remote:
        raise ConfigError(
            f"--bind {address}: not a loopback address; anyone who reaches it could operate the rig with this "
            "dashboard's Zenoh identity: add --allow-remote to mean it (and --read-only to serve the views alone)")


def _dashboard(args: argparse.Namespace) -> int:
    check_bind(args.bind, args.allow_remote)
    if not 0 <= args.port <= 65535:
        raise ConfigError(f"--port {args.port}: expected 0..65535")
    settings = PageSettings(rig=args.prefix or f"ufm/{args.rig}", endpoints=tuple(args.connect or ()),
                            window_s=args.window, read_only=args.read_only)
    asyncio.run(_serve(args, settings))
    return 0


async def _serve(args: argparse.Namespace, settings: PageSettings) -> None:
    loop = asyncio.get_running_loop()
    pages = Pages()
    bridge = DaemonBridge(lambda: client_from_args(args), lambda m: loop.call_soon_threadsafe(pages.broadcast, m))
    runner = web.AppRunner(build_app(settings, bridge, pages), access_log=None)
    await runner.setup()
    try:
        site = web.TCPSite(runner, args.bind, args.port)
        try:
            await site.start()
        except OSError as exc:  # the port in use, an address not on this machine
            raise ConfigError(f"--bind {args.bind} --port {args.port}: cannot serve there: "
                              f"{exc.strerror or exc}") from None
        port = runner.addresses[0][1]  # the one chosen, for --port 0
        host = f"[{args.bind}]" if ":" in args.bind else args.bind
        print(f"ufmd dashboard: http://{host}:{port}/ (Ctrl-C ends it)", flush=True)
        if args.allow_remote:
            print("ufmd dashboard: WARNING: served beyond loopback; anyone who reaches it acts with this "
                  "dashboard's Zenoh identity" + (" (read-only)" if args.read_only else ""), file=sys.stderr)
        bridge.start()
        try:
            await asyncio.Event().wait()  # until Ctrl-C or SIGTERM
        finally:
            bridge.stop()
    finally:
        await runner.cleanup()
