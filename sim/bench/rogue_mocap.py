"""A rogue mocap publisher for the bench: a second source on the bench's zenoh endpoint and
prefix, as a lab can get one by mistake (a second bridge left running, a replay tool, a
publisher with another calibration), to check that the app does not take it silently.

    python -m sim.bench.rogue_mocap --connect tcp/127.0.0.1:PORT [--prefix slung]
        [--mode offset|replay] [--offset 1,0,0] [--capture 1] [--duration S]
        [--identity own|copy|none] [--frame-offset N]

It joins the bench's zenoh network as a client of the endpoint (the bridge's listener: the
bridge's session routes its samples to the app), reads the live frames on
``PREFIX/mocap/frame`` and publishes on the same key, with the bridge's encoding and QoS:

* ``offset`` (default): every live frame again, at once, with the vehicle moved by ``--offset``
  (x, y, z [m], default 1 m along x), the same frame number (``--frame-offset`` adds to it) and
  capture time; for ``--duration`` s (0, the default: until stopped);
* ``replay``: records ``--capture`` s (default 1 s) of live frames, then publishes them again at
  their own pace with *fresh* stamps (capture times moved to now on the capture clock, so they
  are neither stale nor a clock jump; the frame numbers are the recorded ones, ``--frame-offset``
  added); once, or over and over for ``--duration`` s.

``--identity``: ``own`` (the offset default: the rogue's own zenoh source info, as a second
bridge has), ``copy`` (the replay default: each recorded sample's source info again, the
bridge's id with its old sequence numbers, as a replay of recorded samples has; in offset mode
the live frame's), ``none`` (no source info, as a publisher outside the project). Its own
samples are never delivered back to it (publisher locality REMOTE), so it republishes only the
real stream.

Library use: :class:`RogueMocap` (``start()``, ``stop()``, ``wait()``, ``figures()``), or
:func:`start_rogue` from a fault injector (a daemon thread; stops by itself after
``duration_s``). Lines it prints: ``[rogue] connected ... as source ID``, ``[rogue] publishing``
at its first frame, ``[rogue] done: N frames``.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import time
from collections.abc import Callable

from slung_wire.mocap_types import ROLE_VEHICLE, BodySample, MocapFrame

MODES = ("offset", "replay")
IDENTITIES = ("own", "copy", "none")


def shifted(frame: MocapFrame, offset_m, frame_offset: int = 0, role: str = ROLE_VEHICLE) -> MocapFrame:
    """``frame`` with ``role`` moved by ``offset_m`` (untracked bodies stay NaN), the frame
    number moved by ``frame_offset``, stamped received now (wall clock)."""
    dx, dy, dz = offset_m
    bodies = tuple(BodySample(b.role, (b.pos_world_m[0] + dx, b.pos_world_m[1] + dy, b.pos_world_m[2] + dz),
                              b.quat_wxyz, b.residual_mm, b.tracked) if b.role == role and b.tracked else b
                   for b in frame.bodies)
    return MocapFrame(frame.frame_number + frame_offset, frame.capture_time_us, time.time_ns(), bodies)


def restamped(frame: MocapFrame, capture_us: int, frame_offset: int = 0) -> MocapFrame:
    """A recorded ``frame`` with a fresh capture time (and bridge receive time)."""
    return MocapFrame(frame.frame_number + frame_offset, int(capture_us), time.time_ns(), frame.bodies)


class RogueMocap:
    """The rogue publisher (module docstring). ``echo`` receives its status lines."""

    def __init__(self, endpoint: str, prefix: str = "slung", mode: str = "offset", *,
                 offset_m=(1.0, 0.0, 0.0), capture_s: float = 1.0, duration_s: float = 0.0,
                 identity: str | None = None, frame_offset: int = 0, capture_timeout_s: float = 10.0,
                 echo: Callable[[str], None] | None = None):
        from slung_wire.keys import frame_key
        from mocap_bridge.zenoh_config import ZenohSettings

        if mode not in MODES:
            raise ValueError(f"mode {mode!r}: one of {', '.join(MODES)}")
        identity = identity or ("own" if mode == "offset" else "copy")
        if identity not in IDENTITIES:
            raise ValueError(f"identity {identity!r}: one of {', '.join(IDENTITIES)}")
        offset_m = tuple(float(v) for v in offset_m)
        if len(offset_m) != 3 or not all(math.isfinite(v) for v in offset_m):
            raise ValueError(f"offset {offset_m!r}: three finite numbers [m]")
        for name, v in (("capture_s", capture_s), ("duration_s", duration_s)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} {v!r}: a finite number >= 0")
        if mode == "replay" and capture_s <= 0.0:
            raise ValueError("capture_s: a replay needs a recording longer than 0 s")
        self.settings = ZenohSettings(mode="client", connect=(endpoint,))  # ValueError names a bad endpoint
        self.key = frame_key(prefix)
        self.prefix = prefix
        self.mode = mode
        self.identity = identity
        self.offset_m = offset_m
        self.capture_s = float(capture_s)
        self.duration_s = float(duration_s)
        self.frame_offset = int(frame_offset)
        self.capture_timeout_s = float(capture_timeout_s)
        self._echo = echo or (lambda line: print(line, flush=True))
        self.source_id: str | None = None
        self.published = 0
        self.received = 0
        self.recorded: list[tuple[int, MocapFrame, object]] = []  # (recv monotonic ns, frame, source info)
        self.error: str | None = None
        self.state = "new"
        self._session = None
        self._pub = None        # FramePublisher (own) or the raw zenoh publisher (copy, none)
        self._sub = None
        self._lock = threading.Lock()
        self._live: tuple[int, int] | None = None   # (newest live capture [us], its receive time [monotonic ns])
        self._recorded_enough = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._started_publishing = False

    # ------------------------------------------------------------------ set-up
    def start(self) -> RogueMocap:
        """Open the session, subscribe, declare the publisher and start the worker thread."""
        import zenoh

        from slung_wire import codec
        from mocap_bridge.publisher import FramePublisher, have_source_info
        from slung_wire.sources import entity_id
        from mocap_bridge.zenoh_config import open_session

        self._session = open_session(self.settings)
        raw = self._session.declare_publisher(
            self.key, encoding=zenoh.Encoding(codec.ENCODING), congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME, express=True, allowed_destination=zenoh.Locality.REMOTE)
        if self.identity == "own":
            self._pub = FramePublisher(raw)
            self.source_id = self._pub.source_id
        else:
            self._pub = raw
            if self.identity == "copy" and not have_source_info():
                raise RuntimeError("identity copy: this zenoh has no source info to copy")
        who = {"own": f"source {self.source_id or entity_id(raw)}", "copy": "the recorded samples' source (copied)",
               "none": "no source info"}[self.identity]
        self._sub = self._session.declare_subscriber(self.key, self._on_sample)
        self.state = "recording" if self.mode == "replay" else "waiting for frames"
        self._echo(f"[rogue] connected to {', '.join(self.settings.connect)}: {self.mode} on {self.key} as {who}"
                   + (f", vehicle moved by {self.offset_m} m" if self.mode == "offset" else
                      f", replaying {self.capture_s:g} s of recorded frames with fresh stamps"))
        self._thread = threading.Thread(target=self._run, name="rogue-mocap", daemon=True)
        self._thread.start()
        return self

    # ------------------------------------------------------------------ zenoh's thread
    def _on_sample(self, sample) -> None:
        from slung_wire import codec

        try:
            frame = codec.decode_frame(sample.payload.to_bytes())
        except codec.CodecError:
            return
        now = time.monotonic_ns()
        self.received += 1
        with self._lock:
            self._live = (frame.capture_time_us, now)
        if self._stop.is_set():
            return
        if self.mode == "offset":
            if self.state != "stopped":
                self._put(shifted(frame, self.offset_m, self.frame_offset), getattr(sample, "source_info", None))
        elif not self._recorded_enough.is_set():
            rec = self.recorded
            rec.append((now, frame, getattr(sample, "source_info", None)))
            if (now - rec[0][0]) * 1e-9 >= self.capture_s:
                self._recorded_enough.set()

    def _put(self, frame: MocapFrame, source_info) -> None:
        from slung_wire import codec

        payload = codec.encode_frame(frame)
        try:
            if self.identity == "copy" and source_info is not None:
                self._pub.put(payload, source_info=source_info)
            else:
                self._pub.put(payload)
        except Exception as e:  # noqa: BLE001 - the session closing under a last put
            self.error = f"put failed: {e}"
            return
        self.published += 1
        if not self._started_publishing:
            self._started_publishing = True
            self.state = "publishing"
            self._echo(f"[rogue] publishing: first frame {frame.frame_number}")

    # ------------------------------------------------------------------ the worker
    def _run(self) -> None:
        try:
            if self.mode == "offset":
                self._stop.wait(self.duration_s if self.duration_s > 0 else None)
            else:
                self._replay()
        except Exception as e:  # noqa: BLE001 - reported, not raised on a daemon thread
            self.error = repr(e)
        finally:
            self.state = "stopped"
            self._echo(f"[rogue] done: {self.published} frames published" + (f" ({self.error})" if self.error else ""))
            self._stop.set()

    def _replay(self) -> None:
        if not self._recorded_enough.wait(self.capture_timeout_s) and not self._stop.is_set():
            raise RuntimeError(f"no {self.capture_s:g} s of live frames to record within {self.capture_timeout_s:g} s "
                               f"({len(self.recorded)} frames)")
        rec = list(self.recorded)
        if not rec or self._stop.is_set():
            return
        self.state = "replaying"
        t_rec0, f0 = rec[0][0], rec[0][1]
        span_ns = rec[-1][0] - t_rec0 + (rec[-1][0] - rec[-2][0] if len(rec) > 1 else 5_000_000)
        t_end = time.monotonic() + self.duration_s if self.duration_s > 0 else None
        while not self._stop.is_set():
            start_ns = time.monotonic_ns()
            with self._lock:
                live_us, live_ns = self._live
            # the capture clock now, from the newest live frame: the replay's first frame is captured now
            shift_us = live_us + (start_ns - live_ns) // 1000 - f0.capture_time_us
            for t_rec, frame, si in rec:
                due = start_ns + (t_rec - t_rec0)
                delay = (due - time.monotonic_ns()) * 1e-9
                if delay > 0 and self._stop.wait(delay):
                    return
                self._put(restamped(frame, frame.capture_time_us + shift_us, self.frame_offset), si)
            if t_end is None or time.monotonic() >= t_end:
                return
            if self._stop.wait(max(0.0, (start_ns + span_ns - time.monotonic_ns()) * 1e-9)):
                return

    # ------------------------------------------------------------------ ends
    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait for the rogue to end by itself (its duration, a replay done); True if it has."""
        return self._stop.wait(timeout_s)

    def stop(self) -> None:
        """Stop publishing and close the session (idempotent)."""
        self._stop.set()
        self._recorded_enough.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5.0)
        for x in (self._sub, self._pub):
            try:
                if x is not None:
                    x.undeclare()
            except Exception:  # noqa: BLE001 - already gone
                pass
        self._sub = self._pub = None
        if self._session is not None:
            try:
                self._session.close()
            except Exception:  # noqa: BLE001 - shutdown: the session is gone either way
                pass
            self._session = None

    def figures(self) -> dict:
        return {"mode": self.mode, "identity": self.identity, "source_id": self.source_id, "state": self.state,
                "received": self.received, "recorded": len(self.recorded), "published": self.published,
                "error": self.error}


def start_rogue(endpoint: str, prefix: str = "slung", mode: str = "offset", **kw) -> RogueMocap:
    """A started :class:`RogueMocap` (for a fault injector): it publishes on its own thread and
    ends by itself after ``duration_s`` (offset) or its replay; ``stop()`` it in any case."""
    return RogueMocap(endpoint, prefix, mode, **kw).start()


# ------------------------------------------------------------------------------ command line
def _triple(text: str) -> tuple[float, float, float]:
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected X,Y,Z in metres") from None
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise argparse.ArgumentTypeError(f"{text!r}: expected X,Y,Z in metres")
    return v


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.bench.rogue_mocap",
                                description="a second mocap publisher on the bench (a fault to inject)")
    p.add_argument("--connect", required=True, metavar="ENDPOINT", help="the bench's zenoh endpoint (the bridge's "
                   "--listen), e.g. tcp/127.0.0.1:7447")
    p.add_argument("--prefix", default="slung", help="zenoh key prefix (default %(default)s)")
    p.add_argument("--mode", choices=MODES, default="offset", help="offset: the live frames with the vehicle moved; "
                   "replay: recorded frames again with fresh stamps (default %(default)s)")
    p.add_argument("--offset", type=_triple, default=(1.0, 0.0, 0.0), metavar="X,Y,Z",
                   help="offset mode: the vehicle moved by this [m] (default 1,0,0)")
    p.add_argument("--capture", type=float, default=1.0, metavar="S", help="replay: seconds recorded (default 1)")
    p.add_argument("--duration", type=float, default=0.0, metavar="S",
                   help="offset: publish this long (0: until stopped); replay: replay over and over this long "
                   "(0: once)")
    p.add_argument("--identity", choices=IDENTITIES, default=None,
                   help="own source info, the recorded samples' (copy), or none (default: own for offset, copy for "
                   "replay)")
    p.add_argument("--frame-offset", type=int, default=0, metavar="N", help="added to every frame number (default 0)")
    args = p.parse_args(argv)
    try:
        rogue = RogueMocap(args.connect, args.prefix, args.mode, offset_m=args.offset, capture_s=args.capture,
                           duration_s=args.duration, identity=args.identity, frame_offset=args.frame_offset)
    except ValueError as e:
        print(f"rogue_mocap: error: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        rogue.start()
    except (OSError, RuntimeError) as e:
        print(f"rogue_mocap: error: {e}", file=sys.stderr)
        rogue.stop()
        return 2
    try:
        while not stop.is_set() and not rogue.wait(0.2):
            pass
    finally:
        rogue.stop()
    return 1 if rogue.error else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
