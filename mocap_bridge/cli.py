"""``slung bridge``: stream Qualisys (QTM) 6D/3D data onto zenoh.

Example::

    slung bridge --qtm 192.168.1.20 --body vehicle=quad1 --body load=ball --rate 200
    slung bridge --qtm 127.0.0.1:22223 --body vehicle=quad --body load=load_marker \\
                 --listen tcp/127.0.0.1:7447 --prefix slung

Exit codes: 0 stopped by SIGINT/SIGTERM, 2 configuration error (bad flag, a configured body
that QTM does not serve, or a protocol version QTM refuses), 1 unexpected failure.
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import logging
import signal
import sys

from slung_wire.checks import parse_host_port
from mocap_bridge import zenoh_config
from slung_wire import keys
from mocap_bridge.bridge import Bridge
from mocap_bridge.config import BridgeConfig, parse_body_spec
from mocap_bridge.errors import BridgeError


#: QTM's little-endian RT port, the bridge's default.
QTM_DEFAULT_PORT = 22223


def parse_qtm_address(text: str) -> tuple[str, int]:
    """``--qtm HOST[:PORT]`` -> (host, port); default port 22223 (QTM's little-endian RT port)."""
    return parse_host_port(text, "--qtm", default_port=QTM_DEFAULT_PORT, min_port=1)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--qtm", required=True, metavar="HOST[:PORT]", help="QTM address (port default 22223)")
    parser.add_argument("--body", action="append", default=[], metavar="ROLE=NAME", required=True,
                        help="map a role to a QTM 6D body or labelled 3D marker name, e.g. vehicle=quad1 (repeatable)")
    parser.add_argument("--prefix", default=keys.DEFAULT_PREFIX, help="zenoh key prefix (default %(default)s): "
                        "frames on PREFIX/mocap/frame, status on PREFIX/mocap/status")
    parser.add_argument("--rate", type=float, default=None, metavar="HZ",
                        help="stream rate asked of QTM (frequency:HZ); default every frame (allframes)")
    parser.add_argument("--protocol-version", default="1.25", help="QTM RT protocol version (default %(default)s)")
    parser.add_argument("--connect-timeout", type=float, default=3.0, metavar="S", help="per connection attempt [s] (default %(default)s)")
    parser.add_argument("--backoff-max", type=float, default=5.0, metavar="S", help="longest wait between retries [s] (default %(default)s)")
    parser.add_argument("--stall-timeout", type=float, default=3.0, metavar="S",
                        help="reconnect when no frame came for this long [s] (default %(default)s)")
    parser.add_argument("--status-period", type=float, default=1.0, metavar="S", help="status line period [s] (default %(default)s)")
    parser.add_argument("--quiet", action="store_true", help="no start-up or status lines on the terminal (errors only)")
    parser.add_argument("--log-level", default="WARNING", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    zenoh_config.add_arguments(parser)


def build_config(args: argparse.Namespace) -> BridgeConfig:
    host, port = parse_qtm_address(args.qtm)
    return BridgeConfig(
        qtm_host=host, qtm_port=port, bodies=tuple(parse_body_spec(b) for b in args.body), prefix=args.prefix,
        rate_hz=args.rate, protocol_version=args.protocol_version, connect_timeout_s=args.connect_timeout,
        backoff_max_s=max(args.backoff_max, 0.2), stall_timeout_s=args.stall_timeout,
        status_period_s=args.status_period)


async def _main(cfg: BridgeConfig, settings: zenoh_config.ZenohSettings, quiet: bool) -> int:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    session = zenoh_config.open_session(settings)
    bridge = None
    try:
        bridge = Bridge(cfg, session, status_stream=None if quiet else sys.stderr)
        if not quiet:
            print(f"[bridge] zenoh {settings.describe()}; frames on {keys.frame_key(cfg.prefix)} as source "
                  f"{bridge.source_id or 'unidentified (this zenoh has no source info)'}", file=sys.stderr, flush=True)
        # what is built so far lives until exit: full collections need not walk it (they stop
        # the frame path while they run); app.plumbing.gc_watch.freeze_startup_objects, which the
        # bridge cannot import (it runs without the flight application)
        gc.collect()
        gc.freeze()
        await bridge.run(stop)
        return 0
    finally:
        if bridge is not None:
            bridge.close()
        session.close()


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    # qtm-rt logs every refused connection at ERROR; the bridge's status line says it better.
    logging.getLogger("qtm_rt").setLevel(logging.DEBUG if args.log_level == "DEBUG" else logging.CRITICAL)
    try:
        cfg = build_config(args)
        settings = zenoh_config.settings_from_args(args, default_role="listen")
    except ValueError as e:
        print(f"slung bridge: error: {e}", file=sys.stderr)
        return 2
    try:
        return asyncio.run(_main(cfg, settings, args.quiet))
    except BridgeError as e:  # a BridgeConfigError or a ZenohOpenError
        print(f"slung bridge: error: {e}", file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="slung bridge", description="stream Qualisys (QTM) data onto zenoh")
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
