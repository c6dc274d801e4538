"""Zenoh session configuration from a file and/or command-line flags.

Safe defaults for a flight lab: **no multicast scouting** (nothing is discovered by
accident on the lab network) and explicit endpoints only. Without any endpoint flag or file,
the bridge *listens* on :data:`DEFAULT_ENDPOINT` and subscribers (the app, ``slung sim``)
*connect* to it, so both ends meet on the loopback interface of the flight computer.

Precedence: the JSON5 file given by ``--zenoh-config`` is loaded first, then the flags
override it. ``scouting/multicast/enabled`` and ``scouting/gossip/enabled`` are always written
from the settings (False unless ``--multicast-scouting``), so a file copied from the zenoh
examples cannot silently turn discovery back on. A file that names no listen endpoint listens
on none (zenoh's own default would be every interface, ``tcp/[::]:0``).

TLS and user/password authentication come from zenoh's own keys in the file
(``transport/link/tls``, ``transport/auth/usrpwd``, endpoints ``tls/HOST:PORT``); the lab
set-up's files are in ``mocap_bridge/zenoh_configs`` (see the docs/lab-setup.md, "Trust model").
"""

from __future__ import annotations

import argparse
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported where a session is opened: the settings are read without zenoh
    import zenoh

from mocap_bridge.errors import BridgeError

#: Where the bridge listens and subscribers connect when nothing else is configured.
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
_MODES = ("peer", "client")
#: Where the example configurations of the lab set-up live (package data).
CONFIG_DIR = Path(__file__).resolve().parent / "zenoh_configs"
_ENDPOINT_RE = re.compile(r"^[a-z][a-z0-9]*/\S+$")


@dataclass(frozen=True)
class ZenohSettings:
    """Validated zenoh session settings.

    Attributes
    ----------
    mode : str
        ``"peer"`` (default) or ``"client"`` (needs a router to connect to).
    connect : tuple of str
        Endpoints to connect to, e.g. ``"tcp/192.168.1.10:7447"``.
    listen : tuple of str
        Endpoints to listen on.
    multicast_scouting : bool
        Enable zenoh multicast scouting (default False).
    config_file : str or None
        JSON5 zenoh configuration file loaded before the other settings apply.
    """

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = False
    config_file: str | None = None

    def __post_init__(self):
        if self.mode not in _MODES:
            raise ValueError(f"mode: must be one of {_MODES}, got {self.mode!r}")
        for name in ("connect", "listen"):
            eps = getattr(self, name)
            if isinstance(eps, str) or not isinstance(eps, tuple):
                raise ValueError(f"{name}: must be a tuple of endpoint strings, got {eps!r}")
            for ep in eps:
                if not isinstance(ep, str) or not _ENDPOINT_RE.match(ep):
                    raise ValueError(f"{name}: endpoint {ep!r} is not of the form PROTO/ADDRESS (e.g. tcp/127.0.0.1:7447)")
        if self.config_file is not None and not Path(self.config_file).is_file():
            raise ValueError(f"config_file: {self.config_file!r} is not a readable file")
        if self.mode == "client" and not self.connect and self.config_file is None:
            raise ValueError("connect: client mode needs at least one endpoint to connect to")

    def to_config(self):
        """Build a ``zenoh.Config`` (imports zenoh lazily)."""
        import zenoh

        try:
            conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        except zenoh.ZError as e:
            raise ValueError(f"config_file: {self.config_file!r} is not a valid zenoh configuration: "
                             f"{str(e).split(' at /', 1)[0]}") from None
        # the default mode (peer) does not override a mode the file sets (the lab files are clients)
        if self.mode != "peer" or self.config_file is None or conf.get_json("mode") in ("null", '"peer"'):
            conf.insert_json5("mode", json.dumps(self.mode))
        discovery = json.dumps(bool(self.multicast_scouting))
        conf.insert_json5("scouting/multicast/enabled", discovery)
        conf.insert_json5("scouting/gossip/enabled", discovery)
        if self.connect or self.config_file is None:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.listen or self.config_file is None or _default_listen(conf):
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        return conf

    def open(self, *, router: bool = False):
        """:func:`open_session` with these settings (what ``app.runtime.app.FlightApp`` calls)."""
        return open_session(self, router=router)

    def describe(self) -> str:
        """One line for logs and status output."""
        # the default mode does not override a file's mode (see to_config): do not claim it
        parts = [f"mode={self.mode}" if self.mode != "peer" or not self.config_file else "mode=per file"]
        if self.listen:
            parts.append("listen=" + ",".join(self.listen))
        if self.connect:
            parts.append("connect=" + ",".join(self.connect))
        if self.config_file:
            parts.append(f"file={self.config_file}")
        parts.append(f"multicast={'on' if self.multicast_scouting else 'off'}")
        return " ".join(parts)


def _default_listen(conf) -> bool:
    """True when ``listen/endpoints`` is zenoh's built-in per-mode default (every interface)."""
    v = json.loads(conf.get_json("listen/endpoints"))
    return isinstance(v, dict) and any("[::]" in ep or "0.0.0.0" in ep for eps in v.values() for ep in (eps or []))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--zenoh-config --connect --listen --zenoh-mode --multicast-scouting``."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 configuration file (flags override it)")
    g.add_argument("--connect", metavar="ENDPOINT", action="append", default=[],
                   help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--listen", metavar="ENDPOINT", action="append", default=[],
                   help="zenoh endpoint to listen on (repeatable)")
    g.add_argument("--zenoh-mode", choices=_MODES, default="peer", help="zenoh session mode (default peer)")
    g.add_argument("--multicast-scouting", action="store_true",
                   help="enable zenoh multicast scouting (off by default: explicit endpoints only)")


def settings_from_args(args: argparse.Namespace, *, default_role: str) -> ZenohSettings:
    """Settings from parsed flags; without endpoints or file, ``default_role`` decides
    (``"listen"`` for the bridge, ``"connect"`` for subscribers) on :data:`DEFAULT_ENDPOINT`."""
    if default_role not in ("listen", "connect"):
        raise ValueError(f"default_role: must be 'listen' or 'connect', got {default_role!r}")
    connect, listen = tuple(args.connect), tuple(args.listen)
    if not connect and not listen and not args.zenoh_config:
        if default_role == "listen":
            listen = (DEFAULT_ENDPOINT,)
        else:
            connect = (DEFAULT_ENDPOINT,)
    return ZenohSettings(mode=args.zenoh_mode, connect=connect, listen=listen,
                         multicast_scouting=args.multicast_scouting, config_file=args.zenoh_config)


class ZenohOpenError(BridgeError, OSError):
    """The zenoh session could not be opened (an endpoint in use or unreachable, a bad
    configuration): the message names the settings and zenoh's reason."""


def open_session(settings: ZenohSettings, *, router: bool = False) -> zenoh.Session:
    """Open a zenoh session (caller closes it: ``session.close()`` in ``finally``).

    ``router=True`` opens it in zenoh's router mode (the file's mode is ignored).

    Raises :class:`ZenohOpenError` (an ``OSError``) instead of zenoh's bare ``ZError``, so a
    command can exit with one clear line instead of a traceback."""
    import zenoh

    try:
        conf = settings.to_config()
    except ValueError as e:  # a configuration file zenoh cannot read
        raise ZenohOpenError(f"zenoh session could not open: {e}") from None
    if router:  # a zenoh router (mocap_bridge.router): same endpoint and discovery rules
        conf.insert_json5("mode", json.dumps("router"))
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        why = str(e).split(" at /", 1)[0]  # drop the Rust source locations
        raise ZenohOpenError(f"zenoh session ({settings.describe()}) could not open: {why}"
                             " (another bridge, or slung sim --mocap zenoh, on that endpoint? "
                             "choose another with --listen / --connect)") from None
