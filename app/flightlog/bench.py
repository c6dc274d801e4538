"""Cost of the flight recorder at the control rate (a measurement, not a test)::

    python -m app.flightlog.bench [--seconds 10] [--rate 250] [--work-us 0] [--json FILE]

Ticks recorded from the real loop body (FlightComputer, hanging start, hold) are replayed on a
monotonic deadline schedule, once without and once with a :class:`FlightRecorder` writing to a
temporary file. Prints the caller-side cost of ``tick()`` (p50/p99/max [us]), the writer
thread's CPU share, the file's data rate, and the control thread's wake-up lateness with and
without the recorder (the writer holds the GIL while it serialises, so this is its effect on
the loop). ``--work-us`` spins that long per tick in the control thread, standing in for
``FlightComputer.step``.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from app.core.flight_config import FlightConfig
from app.core.flight import FlightComputer, VehicleStatus
from app.core.mission import mission_from_dict
from app.core.mocap_types import BodySample, MocapFrame
from app.flightlog.writer import FlightRecorder, flight_metadata
from app.plumbing.deadline import DeadlineSchedule
from app.plumbing.measurement import start as start_measurement
from app.plumbing.measurement import write_measurement
from app.plumbing.stats import percentiles
from app.runtime.loop import FlightLoop, ReceivedFrame


class _Capture:
    def __init__(self):
        self.ticks = []

    def tick(self, t_ns, frames, status, command, estimate, sent_ns, **_):
        self.ticks.append((tuple(frames), status, command, estimate))

    def event(self, *a, **k):
        pass

    def telemetry(self, *a, **k):
        pass


class _Link:
    def status(self):
        return VehicleStatus(armed=True, landed=False, attitude_quat_wxyz=(1.0, 0.0, 0.0, 0.0))

    def send_setpoint(self, *a):
        pass

    def request_action(self, *a):
        pass


def recorded_ticks(n: int, rate_hz: float) -> list:
    """``n`` ticks of the real loop body: (frames, status, command, estimate)."""
    mission = mission_from_dict({"start": "hanging",
                                 "reference": {"kind": "hold", "position_m": [0.0, 0.0, 1.0], "duration_s": 2.0}})
    cap = _Capture()
    loop = FlightLoop(FlightComputer(mission, FlightConfig()), _Link(), cap)
    period = int(1e9 / rate_hz)
    fn = 0
    for k in range(n):
        t = k * period
        frames = []
        for j in range(2):
            fn += 1
            frames.append(ReceivedFrame(MocapFrame(fn, (t - period + j * period // 2) // 1000, 0, (
                BodySample("vehicle", (0.001 * math.sin(0.01 * k), 0.0, 1.5), (1.0, 0.0, 0.0, 0.0), 0.5, True),
                BodySample("load", (0.0, 0.001 * math.cos(0.01 * k), 1.0), (math.nan,) * 4, 0.7, True))), t))
        loop.tick(t, frames)
    return cap.ticks


def _spin(us: float) -> None:
    end = time.perf_counter_ns() + int(us * 1000)
    while time.perf_counter_ns() < end:
        pass


def run(seconds: float = 10.0, rate_hz: float = 250.0, work_us: float = 0.0) -> dict:
    n = int(seconds * rate_hz)
    ticks = recorded_ticks(min(n, 2000), rate_hz)
    period = int(1e9 / rate_hz)
    out: dict = {"rate_hz": rate_hz, "seconds": seconds, "work_us": work_us}
    for label, with_rec in (("without", False), ("with", True)):
        tmp = Path(tempfile.mkdtemp()) / "bench.mcap"
        rec = FlightRecorder(tmp, flight_metadata(None, None)) if with_rec else None
        sched = DeadlineSchedule(period)
        call_ns = []
        cpu0, wall0 = time.process_time(), time.monotonic()
        for i in range(n):
            sched.wait()
            now = time.monotonic_ns()
            if work_us:
                _spin(work_us)
            frames, status, cmd, est = ticks[i % len(ticks)]
            if rec is not None:
                c0 = time.perf_counter_ns()
                rec.tick(now, frames, status, cmd, est, now)
                call_ns.append(time.perf_counter_ns() - c0)
            sched.done()
        wall = time.monotonic() - wall0
        cpu = time.process_time() - cpu0
        late = percentiles(np.asarray(sched.late_ns) / 1000.0, (50, 99))
        out[f"lateness_{label}_p50_us"] = late["p50"]
        out[f"lateness_{label}_p99_us"] = late["p99"]
        out[f"lateness_{label}_max_us"] = float(np.max(sched.late_ns)) / 1000.0
        out[f"process_cpu_{label}_pct"] = 100.0 * cpu / wall
        if rec is not None:
            rec.close()
            s = rec.stats()
            c = percentiles(np.asarray(call_ns) / 1000.0, (50, 99))
            out.update({"tick_call_p50_us": c["p50"], "tick_call_p99_us": c["p99"],
                        "tick_call_max_us": float(np.max(call_ns)) / 1000.0,
                        "writer_cpu_pct": 100.0 * s["writer_cpu_s"] / wall,
                        "writer_cpu_per_tick_us": 1e6 * s["writer_cpu_s"] / n,
                        "messages_per_s": s["written"] / wall, "file_kib_per_s": tmp.stat().st_size / 1024 / wall,
                        "dropped": s["dropped"], "write_errors": s["write_errors"], "chunks": s["chunks"]})
        if tmp.exists():
            tmp.unlink()
        tmp.parent.rmdir()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m app.flightlog.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=250.0)
    ap.add_argument("--work-us", type=float, default=0.0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if not (a.seconds > 0 and 1 <= a.rate <= 2000 and a.work_us >= 0):
        print("--seconds must be > 0, --rate 1..2000, --work-us >= 0", file=sys.stderr)
        return 2
    started = start_measurement()
    res = run(a.seconds, a.rate, a.work_us)
    for k, v in res.items():
        print(f"{k:28s} {v:10.2f}" if isinstance(v, float) else f"{k:28s} {v:>10}")
    write_measurement(a.json, res, "flightlog bench", started)
    return 0


if __name__ == "__main__":
    sys.exit(main())
