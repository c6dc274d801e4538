"""One flight application per vehicle: an exclusive lock per MAVLink link and system id.

While ``slung fly`` runs it holds a lock named from the vehicle's link (the MAVSDK URL, made
canonical by :func:`link_key`) and, when the app is told which one (``--autopilot-sysid``),
the autopilot's MAVLink system id. A second ``slung fly`` for the same vehicle fails to take it
and refuses at once, before it opens the link (nothing is sent to the vehicle), naming the
holder's process id and command line (:class:`VehicleBusy`).

The lock is ``fcntl.flock`` on a file: the kernel drops it with the last descriptor of the
file, so a killed app (SIGKILL, a crash, a power-cut companion computer after reboot) leaves no
stale lock; the file itself stays (its text, the holder's pid and command, is information only
and is rewritten by the next holder).

Two locks, so that "any vehicle on this link" and "vehicle N on this link" exclude each other
exactly as they should:

* without a system id the app flies whichever autopilot answers first: it takes the link's
  lock file ``mavlink-<link>.lock`` exclusively;
* with system id N it takes the link's file shared (other apps flying other system ids on the
  same link, e.g. through a MAVLink router, may run beside it) and ``mavlink-<link>-sys<N>.lock``
  exclusively.

Where: ``$SLUNG_LOCK_DIR`` when set (tests), else ``/tmp/slung-locks`` created world-writable
and sticky like ``/tmp`` itself. Not ``$XDG_RUNTIME_DIR``: that is per user, and two operators
logged in as different users on one companion computer must see each other's lock.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from app.core.errors import SlungError

#: the lock folder when ``SLUNG_LOCK_DIR`` is not set (shared by every user of the computer)
DEFAULT_LOCK_DIR = "/tmp/slung-locks"
LOCK_DIR_ENV = "SLUNG_LOCK_DIR"

_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def lock_dir() -> Path:
    """The folder of the lock files (``$SLUNG_LOCK_DIR`` or :data:`DEFAULT_LOCK_DIR`)."""
    return Path(os.environ.get(LOCK_DIR_ENV) or DEFAULT_LOCK_DIR)


def _host(h: str) -> str:
    h = h.strip().strip("[]").lower()
    return "127.0.0.1" if h in ("localhost", "") else h


def link_key(url: str) -> str:
    """A file-name-safe canonical name of the vehicle link of the MAVSDK URL ``url``: the same
    link however it is written (``udpin://0.0.0.0:14540`` and ``udpin://:14540`` listen on the same
    port; ``serial:///dev/serial/by-id/X:921600`` is the device it links to, at any baud rate)."""
    scheme, sep, rest = str(url).partition("://")
    scheme = scheme.lower() if sep else ""
    if scheme in ("udp", "udpin", "tcpin", "tcpserver", "udpout", "tcp", "tcpout"):
        host, _, port = rest.rpartition(":")
        port = port.strip("/")
        if scheme in ("udp", "udpin", "tcpin", "tcpserver"):
            # a listening link is its local port: two apps cannot share it, whatever host they name
            kind = "udpin" if scheme in ("udp", "udpin") else "tcpin"
            key = f"{kind}-{port}"
        else:
            kind = "udpout" if scheme == "udpout" else "tcpout"
            key = f"{kind}-{_host(host)}-{port}"
    elif scheme == "serial":
        dev = rest
        m = re.match(r"^(.*?)(?::(\d+))?$", dev)
        dev = m.group(1) if m else dev
        try:
            dev = os.path.realpath(dev)
        except (OSError, ValueError):
            pass
        key = f"serial-{dev}"
    else:
        key = f"{scheme or 'link'}-{rest or url}"
    return _SAFE.sub("_", key).strip("_") or "link"


def lock_paths(url: str, sysid: int | None, folder: Path | None = None) -> tuple[Path, Path | None]:
    """(the link's lock file, the link + system id's lock file or None without a system id)."""
    d = folder if folder is not None else lock_dir()
    k = link_key(url)
    return d / f"mavlink-{k}.lock", (d / f"mavlink-{k}-sys{int(sysid)}.lock" if sysid is not None else None)


@dataclass(frozen=True)
class Holder:
    """Who holds a lock, as the holder wrote it (pid, when it took the lock, its command)."""

    pid: int | None
    since: str = ""
    command: str = ""
    path: str = ""

    def describe(self) -> str:
        who = f"pid {self.pid}" if self.pid is not None else "another process (no pid written yet)"
        extra = ", ".join(x for x in (f"since {self.since}" if self.since else "",
                                      f"`{self.command}`" if self.command else "") if x)
        return f"{who}" + (f" ({extra})" if extra else "")


class VehicleBusy(SlungError, RuntimeError):
    """Another process holds the vehicle's lock: ``holders`` says who, ``str()`` what to do."""

    def __init__(self, url: str, sysid: int | None, holders: list[Holder], path: Path):
        self.url, self.sysid, self.holders, self.path = url, sysid, holders, path
        who = "; ".join(h.describe() for h in holders) or "another process"
        pids = [h.pid for h in holders if h.pid is not None]
        stop = (f"Ctrl-C in its terminal or kill -INT {pids[0]} (a flying app then lands the vehicle)"
                if pids else "end that program")
        sys_txt = f"system id {sysid}" if sysid is not None else "any system id"
        super().__init__(
            f"the vehicle on MAVLink {url} ({sys_txt}) is already in use on this computer: {who} holds its lock "
            f"{path}; slung fly sent the vehicle nothing. Wait for that flight to end, or stop it ({stop}), then "
            "run slung fly again; a different vehicle needs its own --mavlink address or --autopilot-sysid")


def _open(path: Path) -> int:
    """Open (creating, mode 0666) ``path`` for locking; the folder made sticky and world-writable."""
    d = path.parent
    if not d.is_dir():
        try:
            d.mkdir(parents=True, exist_ok=True)
            if d == Path(DEFAULT_LOCK_DIR):
                os.chmod(d, 0o1777)
        except OSError:
            pass
    fd = os.open(str(path), os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
    try:
        if os.fstat(fd).st_uid == os.getuid():
            os.fchmod(fd, 0o666)  # another user's app must be able to open it (and fail to lock it)
    except OSError:
        pass
    return fd


def _try_lock(fd: int, exclusive: bool) -> bool:
    try:
        fcntl.flock(fd, (fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH) | fcntl.LOCK_NB)
        return True
    except OSError as e:
        if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            return False
        raise


def read_holder(path: Path) -> Holder:
    """What the holder of ``path`` wrote into it (pid None when nothing readable)."""
    try:
        d = json.loads(Path(path).read_text() or "{}")
    except (OSError, ValueError):
        d = {}
    pid = d.get("pid")
    return Holder(pid if isinstance(pid, int) else None, str(d.get("since", "")), str(d.get("command", "")), str(path))


def _held(path: Path) -> bool:
    """Is ``path`` locked exclusively by someone (a shared probe fails)?"""
    try:
        fd = os.open(str(path), os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        if _try_lock(fd, exclusive=False):
            fcntl.flock(fd, fcntl.LOCK_UN)
            return False
        return True
    finally:
        os.close(fd)


def _write_holder(fd: int, url: str, sysid: int | None) -> None:
    argv = list(sys.argv) or ["?"]
    # `python -m app.cli fly ...` and the `slung` script are both slung
    head = "slung" if os.path.basename(argv[0]) in ("slung", "cli.py", "__main__.py") else os.path.basename(argv[0])
    cmd = " ".join([head, *argv[1:]])[:300]
    text = json.dumps({"pid": os.getpid(), "since": time.strftime("%Y-%m-%d %H:%M:%S"), "command": cmd,
                       "link": url, "sysid": sysid})
    os.ftruncate(fd, 0)
    os.pwrite(fd, text.encode(), 0)


class VehicleLock:
    """The lock of one vehicle (module docstring): :meth:`acquire` or raise :class:`VehicleBusy`,
    :meth:`release` (idempotent; the process's end releases it too)."""

    def __init__(self, url: str, sysid: int | None = None, folder: Path | None = None):
        self.url, self.sysid = url, sysid
        self.link_path, self.sys_path = lock_paths(url, sysid, folder)
        self._fds: list[int] = []

    @property
    def held(self) -> bool:
        return bool(self._fds)

    @property
    def path(self) -> Path:
        """The file that names this app as the holder."""
        return self.sys_path or self.link_path

    def acquire(self) -> VehicleLock:
        if self._fds:
            return self
        link_fd = _open(self.link_path)
        if not _try_lock(link_fd, exclusive=self.sys_path is None):
            os.close(link_fd)
            raise VehicleBusy(self.url, self.sysid, self._link_holders(), self.link_path)
        if self.sys_path is None:
            _write_holder(link_fd, self.url, None)
            self._fds = [link_fd]
            return self
        sys_fd = _open(self.sys_path)
        if not _try_lock(sys_fd, exclusive=True):
            os.close(sys_fd)
            os.close(link_fd)
            raise VehicleBusy(self.url, self.sysid, [read_holder(self.sys_path)], self.sys_path)
        _write_holder(sys_fd, self.url, self.sysid)
        self._fds = [link_fd, sys_fd]
        return self

    def _link_holders(self) -> list[Holder]:
        """Who keeps the link's file from being locked: its exclusive holder (who wrote it), or
        the apps that hold it shared, each named in its own system id file."""
        if _held(self.link_path):
            return [read_holder(self.link_path)]
        stem = self.link_path.stem
        out = []
        for p in sorted(self.link_path.parent.glob(f"{stem}-sys*.lock")):
            if _held(p):
                out.append(read_holder(p))
        return out

    def release(self) -> None:
        fds, self._fds = self._fds, []
        for fd in reversed(fds):
            try:
                fcntl.flock(fd, fcntl.LOCK_UN)
            except OSError:
                pass
            os.close(fd)

    def __enter__(self) -> VehicleLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
