"""A zenoh router as a plain zenoh session in router mode, with the project's safe defaults
(no multicast or gossip discovery, only the listen endpoints configured).

Where the Eclipse ``zenohd`` binary is installed, run that with the same file
(``zenohd -c mocap_bridge/zenoh_configs/router.json5``); this module is the same router for a
machine with only Python::

    python -m mocap_bridge.router -c router.json5 [--listen tls/192.168.1.10:7447]

It prints one line when it is up, routes until SIGINT or SIGTERM, and exits 2 with one line on
a bad configuration or an endpoint it cannot listen on.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from mocap_bridge.zenoh_config import ZenohOpenError, ZenohSettings, open_session


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mocap_bridge.router", description=__doc__.split("\n\n")[0])
    ap.add_argument("-c", "--config", metavar="FILE", help="zenoh JSON5 configuration (e.g. zenoh_configs/router.json5)")
    ap.add_argument("--listen", metavar="ENDPOINT", action="append", default=[],
                    help="endpoint to listen on, overrides the file's (repeatable)")
    args = ap.parse_args(argv)
    if not args.config and not args.listen:
        print("router: give --config FILE or --listen ENDPOINT (a router must listen somewhere)", file=sys.stderr)
        return 2
    try:
        settings = ZenohSettings(listen=tuple(args.listen), config_file=args.config)
        session = open_session(settings, router=True)
    except (ValueError, ZenohOpenError) as e:
        print(f"router: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        print(f"router up: {settings.describe().replace('mode=per file', 'mode=router').replace('mode=peer', 'mode=router')} zid={session.info.zid()}", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
