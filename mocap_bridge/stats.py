"""The bridge's counters, its per-period status (dict, JSON and the terminal line) and the
frame-number gap accounting."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from mocap_bridge.config import BridgeConfig


@dataclass
class BridgeStats:
    """Counters since start (plain ints/floats, read by the status line and tests)."""

    state: str = "starting"
    detail: str = ""
    connects: int = 0
    reconnects: int = 0
    packets: int = 0
    published: int = 0
    malformed: int = 0
    drops: int = 0
    resets: int = 0
    publish_errors: int = 0
    last_frame_number: int | None = None
    last_error: str = ""
    tracked_counts: dict[str, int] = field(default_factory=dict)
    seen_counts: dict[str, int] = field(default_factory=dict)


class StatusWindow:
    """Figures over one status period."""

    def __init__(self):
        self.t0 = time.monotonic()
        self.frames = 0
        self.drops = 0
        self.proc_ns: list[int] = []
        self.tracked: dict[str, int] = {}
        self.rx_gap_max_ns = 0  # longest time between two packets in this window


@dataclass(frozen=True)
class Gap:
    """What a new frame number says about the stream: frames missed before it, whether QTM
    restarted its numbering, and the expected step from now on."""

    missed: int
    reset: bool
    step: int | None


def frame_gap(last: int | None, frame_number: int, step: int | None) -> Gap:
    """Gap accounting of ``frame_number`` after ``last`` (None: the first frame of a connection).

    ``step`` is the expected frame-number step (1 at ``allframes``, ``round(F / N)`` at
    ``frequency:N``); None takes the first step seen as the expected one. A step of k steps
    misses ``k - 1`` frames; a backwards (or repeated) number is a reset, never a drop."""
    if last is None:
        return Gap(0, False, step)
    delta = frame_number - last
    if delta <= 0:
        return Gap(0, True, step)
    if step is None:
        step = delta
    return Gap(max(0, round(delta / step) - 1), False, step)


def status_dict(cfg: BridgeConfig, s: BridgeStats, w: StatusWindow) -> dict:
    """The status of the window ``w`` that has just ended."""
    dt = max(1e-9, time.monotonic() - w.t0)
    proc = sorted(w.proc_ns)

    def pct(q):
        return proc[min(len(proc) - 1, int(q * len(proc)))] / 1e6 if proc else math.nan

    return {
        "state": s.state, "detail": s.detail, "qtm": f"{cfg.qtm_host}:{cfg.qtm_port}",
        "rate_hz": w.frames / dt, "frames": s.published, "drops": s.drops, "window_drops": w.drops,
        "malformed": s.malformed, "resets": s.resets, "reconnects": s.reconnects,
        "publish_errors": s.publish_errors, "last_frame_number": s.last_frame_number,
        "proc_latency_p50_ms": pct(0.5), "proc_latency_max_ms": proc[-1] / 1e6 if proc else math.nan,
        "rx_gap_max_ms": w.rx_gap_max_ns / 1e6 if w.rx_gap_max_ns else math.nan,
        "tracked_fraction": {b.role: (w.tracked.get(b.role, 0) / w.frames if w.frames else math.nan)
                             for b in cfg.bodies},
        "last_error": s.last_error,
    }


def format_status(st: dict) -> str:
    """The operator's one-line status."""
    track = " ".join(f"{role}={'--' if math.isnan(f) else f'{100 * f:.0f}%'}" for role, f in st["tracked_fraction"].items())
    p50, pmax = st["proc_latency_p50_ms"], st["proc_latency_max_ms"]
    # QTM stamps frames on its own clock: the bridge can only time its own part (packet in ->
    # zenoh put returned); the whole chain's latency is `slung benchmark mocap`'s figure.
    lat = "--" if math.isnan(p50) else f"{p50:.2f}/{pmax:.2f} ms"
    gap = st.get("rx_gap_max_ms", math.nan)
    gap_s = "--" if math.isnan(gap) else f"{gap:.1f} ms"
    line = (f"[bridge] {st['state']:<9} qtm={st['qtm']} rate={st['rate_hz']:6.1f}Hz frames={st['frames']} "
            f"drops={st['drops']} malformed={st['malformed']} reconnects={st['reconnects']} "
            f"bridge latency p50/max={lat} max gap={gap_s} tracked: {track}")
    if st["detail"]:
        line += f" | {st['detail']}"
    return line


def json_safe(obj):
    """``obj`` with non-finite floats as None (JSON has no NaN): the status message's floats and
    dicts only. Not ``app.plumbing.jsonsafe.json_safe`` (which also converts numpy values) because
    the bridge does not import ``app``."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    return obj
