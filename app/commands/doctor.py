"""``slung doctor``: is this computer ready to fly? One table, each row with what to change.

Checks the companion computer (or any machine the app runs on), without sending anything that
moves a vehicle:

* **software**: Python, every dependency against the project's requirements (installed, and
  within the pinned range), this package's version and commit, the platform (an aarch64
  companion computer such as a Raspberry Pi 5 or a Jetson is supported: every dependency has
  a wheel there);
* **numba cache**: the kernels' cache folder is writable (else every start compiles, 10-30 s);
* **clock**: the system clock synchronised (NTP/chrony: the QTM PC and the companion computer
  on one time base keeps the capture-to-app latency readable; the app's own clock-offset
  estimate does not need it, the operator's reading of logs does);
* **real time**: CPU frequency governor (``performance`` keeps the loop's timing), whether the
  process may use SCHED_FIFO (``slung fly --rt-priority``), the kernel's RT throttling;
* **logs**: free space in the log folder, and for how many hours of flight at the recorder's
  rate (about 0.8 GB an hour);
* **network** (each only when its address is given or configured): PX4's MAVLink heartbeat on
  ``--mavlink`` (a UDP URL as ``slung fly`` takes; pymavlink listens for
  ``--timeout`` seconds), then PX4's parameters of a vision-only lab (EKF2, COM_*, read with
  PARAM_REQUEST_READ), the zenoh router's TCP endpoint (``--connect``), the QTM PC's RT port
  (``--qtm HOST[:PORT]``, 22223).

Exit code 0 when no row FAILs (a warning is a row marked ``warn``), 1 otherwise, 2 bad input.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

#: The recorder's rate on the bench [bytes per hour of flight]: 797 MB/h measured by
#: ``slung soak --minutes 1`` (zstd chunks; docs/measurements/soak.md), rounded up.
LOG_BYTES_PER_HOUR = 0.9e9
#: Free space below this many hours of logs is a warning, below one flight of 10 min a failure.
LOG_WARN_HOURS = 2.0
QTM_RT_PORT = 22223


@dataclass(frozen=True)
class Row:
    group: str
    item: str
    value: str
    status: str  # "ok", "warn", "FAIL", "" (information)
    note: str = ""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mavlink", default=None, metavar="URL",
                        help="listen for PX4's heartbeat here and read its lab parameters (e.g. udpin://0.0.0.0:14540)")
    parser.add_argument("--connect", default=None, metavar="ENDPOINT",
                        help="the zenoh router to reach (e.g. tcp/192.168.1.10:7447)")
    parser.add_argument("--qtm", default=None, metavar="HOST[:PORT]", help="the QTM PC's RT port to reach (22223)")
    parser.add_argument("--log-dir", default="flight_logs", help="the flight-log folder (default %(default)s)")
    parser.add_argument("--timeout", type=float, default=5.0, metavar="S",
                        help="how long each network check waits [s] (default %(default)s)")
    parser.add_argument("--json", default=None, metavar="FILE", help="write the rows as JSON")


# ------------------------------------------------------------------------------ software
def _requirements() -> list[str]:
    import importlib.metadata as im

    try:
        reqs = im.requires("slung") or []
    except im.PackageNotFoundError:
        return []
    return [r for r in reqs if "extra ==" not in r]


def software_rows() -> list[Row]:
    import importlib.metadata as im

    from app.plumbing.version import version_line

    rows = [Row("software", "slung", version_line(), "")]
    py = sys.version_info
    rows.append(Row("software", "python", platform.python_version(), "ok" if py >= (3, 11) else "FAIL",
                    "" if py >= (3, 11) else "needs Python >= 3.11"))
    try:
        from packaging.requirements import Requirement
    except ImportError:  # pip vendors it; a bare interpreter may not have it
        Requirement = None
    for text in _requirements():
        name = text.split(";")[0]
        req = Requirement(name) if Requirement else None
        dist = req.name if req else name.split("<")[0].split(">")[0].split("=")[0].strip()
        try:
            have = im.version(dist)
        except im.PackageNotFoundError:
            rows.append(Row("software", dist, "not installed", "FAIL", f"pip install -e . (needs {name})"))
            continue
        ok = req is None or req.specifier.contains(have, prereleases=True)
        rows.append(Row("software", dist, have, "ok" if ok else "FAIL", "" if ok else f"needs {name}"))
    m = platform.machine()
    rows.append(Row("software", "platform", f"{platform.system()} {m}", "ok",
                    "aarch64: supported (every dependency ships a wheel)" if m in ("aarch64", "arm64") else ""))
    return rows


def numba_rows() -> list[Row]:
    from app.plumbing.numba_cache import cache_dirs

    root = Path(__file__).resolve().parents[1] / "core"
    out = []
    for d in cache_dirs(root):
        probe = d if d.exists() else d.parent
        ok = os.access(probe, os.W_OK)
        n = len(list(d.glob("*.nbc"))) if d.exists() else 0
        out.append(Row("numba", "kernel cache", f"{d} ({n} compiled kernels)", "ok" if ok else "warn",
                       "" if ok else "not writable: every start compiles the kernels (set NUMBA_CACHE_DIR to a "
                                     "writable folder)"))
    return out


# ------------------------------------------------------------------------------ clock, real time
def _run(argv: list[str]) -> str | None:
    try:
        out = subprocess.run(argv, capture_output=True, text=True, timeout=3)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def clock_rows() -> list[Row]:
    text = _run(["timedatectl", "show", "-p", "NTPSynchronized", "--value"])
    if text is not None and text.strip() in ("yes", "no"):
        ok = text.strip() == "yes"
        return [Row("clock", "system clock", "synchronised (NTP)" if ok else "NOT synchronised", "ok" if ok else "warn",
                    "" if ok else "enable NTP/chrony on this computer and the QTM PC (one time server for both)")]
    text = _run(["chronyc", "tracking"])
    if text:
        off = next((ln.split(":", 1)[1].strip() for ln in text.splitlines() if ln.startswith("System time")), "?")
        return [Row("clock", "system clock", f"chrony: {off}", "ok")]
    return [Row("clock", "system clock", "synchronisation not known (no timedatectl or chronyc)", "warn",
                "check that NTP or chrony runs on this computer and on the QTM PC")]


def realtime_rows() -> list[Row]:
    from app.plumbing.rtsched import rt_throttle

    out = []
    govs = sorted({Path(p).read_text().strip() for p in
                   map(str, Path("/sys/devices/system/cpu").glob("cpu[0-9]*/cpufreq/scaling_governor"))})
    if govs:
        ok = govs == ["performance"]
        out.append(Row("real time", "CPU governor", ", ".join(govs), "ok" if ok else "warn",
                       "" if ok else "performance keeps the loop's timing: "
                                     "echo performance | sudo tee /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor"))
    else:
        out.append(Row("real time", "CPU governor", "not exposed (a VM or a fixed-frequency CPU)", ""))
    try:
        import resource

        soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
        can = os.geteuid() == 0 or soft > 0
        out.append(Row("real time", "SCHED_FIFO", f"allowed up to priority {99 if os.geteuid() == 0 else soft}"
                       if can else "not allowed", "ok" if can else "warn",
                       "" if can else "for slung fly --rt-priority: a limits.d rtprio entry or CAP_SYS_NICE "
                                      "(the systemd unit's LimitRTPRIO=)"))
    except (ImportError, AttributeError, OSError):
        out.append(Row("real time", "SCHED_FIFO", "not known on this system", ""))
    out.append(Row("real time", "RT throttling", rt_throttle(), ""))
    out.append(Row("real time", "CPUs", str(os.cpu_count()), "ok" if (os.cpu_count() or 1) >= 2 else "warn",
                   "" if (os.cpu_count() or 1) >= 2 else "one core: the app, its recorder and the bridge share it"))
    return out


def log_rows(log_dir: str) -> list[Row]:
    p = Path(log_dir)
    probe = p
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    try:
        free = shutil.disk_usage(probe).free
    except OSError as e:
        return [Row("logs", "free space", f"{log_dir}: {e.strerror or e}", "FAIL", "choose a folder with --log-dir")]
    hours = free / LOG_BYTES_PER_HOUR
    writable = os.access(probe, os.W_OK)
    status = "FAIL" if not writable or hours < 1.0 / 6.0 else "warn" if hours < LOG_WARN_HOURS else "ok"
    note = ("not writable" if not writable else
            "less than one 10 min flight of logs: free space or move --log-dir" if hours < 1.0 / 6.0 else
            f"below {LOG_WARN_HOURS:g} h of logs: old logs can go (see the operator guide)" if status == "warn" else "")
    return [Row("logs", "free space", f"{free / 1e9:.1f} GB in {probe}: {hours:.1f} h of flight at "
                f"{LOG_BYTES_PER_HOUR / 1e9:.1f} GB/h", status, note)]


# ------------------------------------------------------------------------------ network
def _tcp(host: str, port: int, timeout_s: float) -> str | None:
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return None
    except OSError as e:
        return e.strerror or str(e)


def zenoh_rows(endpoint: str | None, timeout_s: float) -> list[Row]:
    if not endpoint:
        return [Row("network", "zenoh router", "not checked (give --connect tcp/HOST:PORT)", "")]
    proto, _, hp = endpoint.partition("/")
    host, _, port = hp.rpartition(":")
    if proto not in ("tcp", "tls") or not host or not port.isdigit():
        raise ValueError(f"--connect {endpoint!r}: expected tcp/HOST:PORT or tls/HOST:PORT")
    err = _tcp(host, int(port), timeout_s)
    return [Row("network", "zenoh router", f"{endpoint}: " + ("reachable" if err is None else err),
                "ok" if err is None else "FAIL", "" if err is None else "start the router (zenohd) or fix --connect")]


def qtm_rows(qtm: str | None, timeout_s: float) -> list[Row]:
    if not qtm:
        return [Row("network", "QTM RT port", "not checked (give --qtm HOST)", "")]
    host, _, port = qtm.partition(":")
    if port and not port.isdigit():
        raise ValueError(f"--qtm {qtm!r}: expected HOST or HOST:PORT")
    err = _tcp(host, int(port or QTM_RT_PORT), timeout_s)
    return [Row("network", "QTM RT port", f"{host}:{port or QTM_RT_PORT}: " + ("reachable" if err is None else err),
                "ok" if err is None else "FAIL",
                "" if err is None else "QTM running, real-time output enabled, the PC's firewall open for the RT port")]


def px4_rows(url: str | None, timeout_s: float) -> list[Row]:
    if not url:
        return [Row("px4", "heartbeat", "not checked (give --mavlink URL)", "")]
    from app.core import px4_lab

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    kind, _, hp = url.partition("://")
    if kind not in ("udpin", "udpout", "udp", "tcp", "tcpin") or ":" not in hp:
        raise ValueError(f"--mavlink {url!r}: expected udpin://HOST:PORT, udpout://HOST:PORT or tcp://HOST:PORT")
    dev = f"{'udpin' if kind in ('udpin', 'udp') else kind}:{hp}"
    try:
        m = mavutil.mavlink_connection(dev, source_system=245, source_component=191, autoreconnect=False)
    except OSError as e:
        return [Row("px4", "heartbeat", f"{url}: {e.strerror or e}", "FAIL", "is another program using the port?")]
    try:
        hb = m.wait_heartbeat(timeout=timeout_s)
        if hb is None or hb.get_srcSystem() == 0:
            return [Row("px4", "heartbeat", f"none on {url} within {timeout_s:g} s", "FAIL",
                        "PX4 running and its MAVLink instance sending to this computer (MAV_n_REMOTE_PRT / the "
                        "router); the URL as slung fly takes it")]
        sysid, comp = hb.get_srcSystem(), hb.get_srcComponent()
        rows = [Row("px4", "heartbeat", f"system {sysid} component {comp} on {url}", "ok")]
        values: dict[str, float] = {}
        for r in px4_lab.LAB_PROFILE:
            m.mav.param_request_read_send(sysid, comp, r.name.encode(), -1)
            t_end = time.monotonic() + min(timeout_s, 2.0)
            while time.monotonic() < t_end:
                msg = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
                if msg is not None and msg.param_id.rstrip("\x00") == r.name:
                    values[r.name] = _param_value(msg)
                    break
        for c in px4_lab.check_profile(values):
            rows.append(Row("px4", c.name, c.text, "ok" if c.ok else "FAIL" if math.isfinite(c.have) else "warn",
                            "" if c.ok else "slung fly --set-px4-params sets the lab profile"))
        return rows
    finally:
        m.close()


def _param_value(msg) -> float:
    """PARAM_VALUE's value: PX4 sends integers bytewise in the float (MAV_PARAM_TYPE_INT32)."""
    import struct

    if msg.param_type in (5, 6):  # INT32 / UINT32, bytewise
        return float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
    return float(msg.param_value)


def collect(args) -> list[Row]:
    if not (math.isfinite(args.timeout) and 0.1 <= args.timeout <= 60.0):
        raise ValueError(f"--timeout {args.timeout!r}: must be within 0.1..60 s")
    rows = software_rows() + numba_rows() + clock_rows() + realtime_rows() + log_rows(args.log_dir)
    rows += zenoh_rows(args.connect, args.timeout) + qtm_rows(args.qtm, args.timeout)
    rows += px4_rows(args.mavlink, args.timeout)
    return rows


def format_rows(rows: list[Row]) -> str:
    cols = [("check", [r.group for r in rows]), ("item", [r.item for r in rows]), ("value", [r.value for r in rows]),
            ("status", [r.status for r in rows]), ("note", [r.note for r in rows])]
    widths = [max(len(h), *(len(v) for v in vals)) for h, vals in cols]
    widths[-1] = 0

    def line(cells):
        return "  ".join(c.ljust(w) for c, w in zip(cells, widths, strict=False)).rstrip()

    out = [line([h for h, _ in cols]), line(["-" * w if w else "----" for w in widths])]
    prev = None
    for r in rows:
        out.append(line([r.group if r.group != prev else "", r.item, r.value, r.status, r.note]))
        prev = r.group
    return "\n".join(out)


def run(args) -> int:
    try:
        rows = collect(args)
    except ValueError as e:
        print(f"slung doctor: {e}", file=sys.stderr)
        return 2
    print(format_rows(rows))
    bad = [r for r in rows if r.status == "FAIL"]
    warn = [r for r in rows if r.status == "warn"]
    print(f"\n{len(bad)} failed, {len(warn)} warnings" + (": not ready to fly" if bad else ""))
    if args.json:
        from app.plumbing.jsonsafe import write_json

        write_json(args.json, {"rows": [r.__dict__ for r in rows], "failed": len(bad), "warnings": len(warn)})
    return 1 if bad else 0
