"""``slung faults [--json FILE] [--only NAME[,NAME]] [--list]``: the fault campaign on the bench.

Each fault flies the bench mission once on a fresh bench (``slung sim --mocap qtm``, ``slung
bridge``, ``slung fly`` as separate processes, real MAVSDK, zenoh and qtm-rt client) and injects
the fault where it happens, never inside the app:

* the simulator and its QTM server (``slung sim --fault-port``, :mod:`sim.bench.faults`): occlusions,
  latency, QTM restarts, duplicated / out-of-order frames, a marker swap, thrust steps, gusts,
  battery sag;
* the plant differs from the configuration (``slung sim --param``; the app is told the nominal);
* the network (:mod:`sim.bench.relays`): a TCP relay between the app and the bridge's zenoh endpoint
  that stops carrying bytes, a UDP relay between the vehicle and the app that drops packets;
* processes: the bridge killed, the app stopped (SIGSTOP / SIGCONT) or killed (SIGKILL).

Each fault is injected once the app flies the mission in the air, a fixed time into tracking.
Its expected outcome is written next to it: ``ride`` (the mission completes, the load's
tracking error stays under the bound) or ``failsafe`` (the flight ends not completed, the
reason named in the log contains the expected words, the vehicle ends disarmed on the floor).
Every run also checks, from the outside: the app did not crash (exit code 0 or 1, or the
kill itself), the flight log reads back (complete, or up to the kill), the vehicle and the
load stayed inside the mission's geofence (the simulator's truth track), the load touched
the floor at most once after it was lifted (its set-down).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from app.plumbing.net import free_local_port

from app.plumbing.options import UsageError
from sim.bench.rig import REPO, Bench, BenchError

#: an app status line with the vehicle tracking the reference in the air
TRACKING = r"s track\s.*link=armed OFFBOARD IN_AIR"
#: ride-through: the tracking error of the load [m] stays below this (the bench mission's own
#: is about a tenth of it)
RIDE_MAX_ERR_M = 0.30
#: a simulator missing more of its physics deadlines than this [%] is not running in real time
#: (the machine is swamped): a failed run is flown once more, and both are reported
SWAMPED_MISS_PCT = 2.0


@dataclass(frozen=True)
class FaultCase:
    name: str
    what: str                       # the fault, in words
    expected: str                   # "ride" or "failsafe"
    expect_text: str                # the expected outcome, in words
    inject: Callable                # inject(ctx) after the app tracks for ``at_s``
    reason_words: tuple[str, ...] = ()   # failsafe: any of these in the log's reasons
    sim_args: tuple[str, ...] = ()
    mav_relay: bool = False
    zenoh_relay: bool = False
    at_s: float = 2.0
    max_err_m: float = RIDE_MAX_ERR_M
    killed: bool = False            # the app is killed: its exit code is the kill's
    no_action_after: str | None = None  # an event kind after which the app must send no action


@dataclass
class Ctx:
    bench: Bench
    fault_port: int
    mav: object = None
    tcp: object = None
    notes: list[str] = field(default_factory=list)


def _sim_fault(kind: str, duration_s: float = 0.0, value: float = 0.0):
    def inject(ctx: Ctx) -> None:
        from sim.bench.faults import send_fault

        r = send_fault(ctx.fault_port, kind, duration_s, value)
        if not r.get("ok"):
            raise BenchError(f"the simulator refused the fault: {r.get('error')}")
        ctx.notes.append(f"{kind} at simulated t = {r['t_s']:.2f} s")
    return inject


def _mav_loss(p: float, window_s: float):
    def inject(ctx: Ctx) -> None:
        ctx.mav.loss = p
        time.sleep(window_s)
        ctx.mav.loss = 0.0
        ctx.notes.append(f"MAVLink relay dropped {ctx.mav.dropped} of {ctx.mav.dropped + ctx.mav.passed} packets")
    return inject


def _mav_cut(ctx: Ctx) -> None:
    ctx.mav.cut.set()


def _zenoh_cut(ctx: Ctx) -> None:
    ctx.tcp.cut.set()
    time.sleep(1.0)
    ctx.tcp.cut.clear()


def _kill_bridge(ctx: Ctx) -> None:
    ctx.bench.bridge.stop(signal.SIGKILL)


def _stall_app(ctx: Ctx, seconds: float = 0.2) -> None:
    os.killpg(ctx.bench.app.pid, signal.SIGSTOP)
    t0 = time.monotonic()
    time.sleep(seconds)
    os.killpg(ctx.bench.app.pid, signal.SIGCONT)
    ctx.notes.append(f"app stopped for {time.monotonic() - t0:.3f} s")


def _kill_app(ctx: Ctx) -> None:
    os.killpg(ctx.bench.app.pid, signal.SIGKILL)


def _pilot(main: int, sub: int, land_after_s: float | None):
    """A safety pilot's mode switch, sent as a ground station does (MAV_CMD_DO_SET_MODE from
    system id 255 to the vehicle's MAVLink port); with ``land_after_s`` the pilot lands after
    that long (a Position hold would otherwise last until the battery ends)."""
    def inject(ctx: Ctx) -> None:
        import re

        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink.dialects.v20 import common as mavlink

        m = next(re.search(r"MAVLink udp ([\d.]+):(\d+)", ln) for ln in ctx.bench.sim.lines if "MAVLink udp" in ln)
        addr = (m.group(1), int(m.group(2)))
        gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(gcs.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, main, sub, 0, 0, 0, 0).pack(gcs),
                     addr)
            ctx.notes.append(f"pilot switched to custom mode {main}/{sub}")
            if land_after_s is not None:
                time.sleep(land_after_s)
                s.sendto(gcs.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 6, 0, 0, 0, 0).pack(gcs),
                         addr)
                ctx.notes.append(f"pilot switched to Land {land_after_s:g} s later")
    return inject


RIDE = "rides through: mission completed, load tracking error < {:.2f} m"
LAND_LOAD = "failsafe: load lost -> HOLD, then land (not completed), vehicle disarmed on the floor"
LAND_VEH = "failsafe: vehicle pose lost -> autopilot LAND, vehicle disarmed on the floor"
LAND_MOCAP = "failsafe: mocap lost (supervisor) -> LAND, vehicle disarmed on the floor"
LAND_PX4 = "failsafe: the vehicle's own offboard-loss failsafe lands it, app ends not completed"
TAKEN = ("the pilot has the vehicle: the app stops its setpoints and sends no command, logs until the disarm, "
         "ends not completed naming the takeover")
#: a ground station's system id may command the bench vehicle (the app's too)
_GCS_ALLOWED = ("--mavlink-allow-sysid", "245", "--mavlink-allow-sysid", "255")
LAND_SAT = ("failsafe: disturbance beyond b_max -> estimator saturated -> HOLD, then land (not completed), "
            "vehicle disarmed on the floor")


def _ride(e=RIDE_MAX_ERR_M):
    return RIDE.format(e)


FAULTS: list[FaultCase] = [
    FaultCase("none", "no fault: the reference flight", "ride", _ride(), lambda ctx: None),
    FaultCase("load_occluded_0.1s", "load marker occluded 0.1 s", "ride", _ride(), _sim_fault("occlude_load", 0.1)),
    FaultCase("load_occluded_0.5s", "load marker occluded 0.5 s", "failsafe", LAND_LOAD, _sim_fault("occlude_load", 0.5),
              reason_words=("load",)),
    FaultCase("load_occluded_3s", "load marker occluded 3 s", "failsafe", LAND_LOAD, _sim_fault("occlude_load", 3.0),
              reason_words=("load",)),
    FaultCase("vehicle_lost_0.05s", "vehicle body lost 0.05 s", "ride", _ride(), _sim_fault("occlude_vehicle", 0.05)),
    FaultCase("vehicle_lost_1s", "vehicle body lost 1 s", "failsafe", LAND_VEH, _sim_fault("occlude_vehicle", 1.0),
              reason_words=("vehicle pose", "mocap lost")),
    FaultCase("latency_spike_50ms", "mocap stream held 50 ms once", "ride", _ride(), _sim_fault("latency_spike", 0.0, 0.05)),
    FaultCase("qtm_restart", "QTM new measurement mid-flight: frame numbers and capture clock restart", "ride", _ride(),
              _sim_fault("qtm_restart", 0.0)),
    FaultCase("frames_duplicated", "every frame sent twice for 1 s", "ride", _ride(), _sim_fault("duplicate", 1.0)),
    FaultCase("frames_out_of_order", "frames swapped in pairs for 1 s", "ride", _ride(), _sim_fault("reorder", 1.0)),
    FaultCase("marker_swap_2m", "one frame with the vehicle 2 m off", "ride", _ride(), _sim_fault("marker_swap", 0.0, 2.0)),
    # +0.5 N on the bench's +0.1 N is 0.6 N against b_max = 0.39 N (the bound the flight
    # configuration derives from the stated uncertainties): beyond what the law's estimator is
    # stated to handle, so the flight code's estimator-saturation check (b_hat past b_max for
    # saturation_persist_s) is the designed outcome: HOLD, then land, named in the log. A
    # ride-through would mean the check failed to see a disturbance outside its bound.
    FaultCase("thrust_step_0.5N", "thrust disturbance steps by +0.5 N (above b_max) for good", "failsafe", LAND_SAT,
              _sim_fault("thrust_step", 0.0, 0.5), reason_words=("estimator saturated",)),
    FaultCase("gust", "a 3 m/s gust along x for 2 s", "ride", _ride(), _sim_fault("gust", 2.0, 3.0)),
    FaultCase("battery_sag", "thrust lost 0.4 N over 5 s (battery sag)", "ride", _ride(), _sim_fault("battery_sag", 5.0, 0.4)),
    FaultCase("load_30pct_heavier", "the load 30 % heavier than configured", "ride", _ride(), lambda ctx: None,
              sim_args=("--param", "load.mass_kg=@1.3",)),
    FaultCase("cable_20pct_longer", "the cable 20 % longer than configured", "ride", _ride(), lambda ctx: None,
              sim_args=("--param", "load.cable_length_m=@1.2",)),
    FaultCase("zenoh_cut_1s", "the zenoh path (bridge -> app) carries nothing for 1 s", "failsafe", LAND_MOCAP, _zenoh_cut,
              reason_words=("mocap lost", "vehicle pose"), zenoh_relay=True),
    FaultCase("bridge_killed", "the bridge process killed (SIGKILL)", "failsafe", LAND_MOCAP, _kill_bridge,
              reason_words=("mocap lost", "vehicle pose")),
    FaultCase("mavlink_loss_10pct", "MAVLink 10 % packet loss both ways for 6 s", "ride", _ride(), _mav_loss(0.10, 6.0),
              mav_relay=True),
    # 50 % loss: PX4 stays in OFFBOARD (the 250 Hz setpoints still arrive at ~125 Hz, far above
    # the 2 Hz it needs; COM_OF_LOSS_T = 1 s would take 250 losses in a row), so the vehicle's
    # own failsafe must not trigger and the app has no reason to end the mission. MAVSDK may
    # report the heartbeat lost (1 Hz HEARTBEATs, its 3 s timeout: 3 losses in a row, 1 in 8
    # per 3 s); the supervisor notes it and can do nothing else (no action reaches a vehicle it
    # does not hear). What the loss costs is the setpoints' age: each is held one period more
    # on average, tens of milliseconds at the tail, against the pitch loop's delay margin. The
    # expectation stays a ride-through with the nominal bound: a lab flies through a lossy radio
    # only if the error stays bounded as stated, and a failure here says the loop's delay
    # margin, not the expectation, is what to fix.
    FaultCase("mavlink_loss_50pct", "MAVLink 50 % packet loss both ways for 6 s", "ride", _ride(), _mav_loss(0.50, 6.0),
              mav_relay=True),
    FaultCase("mavlink_cut", "MAVLink link cut both ways for good", "failsafe", LAND_PX4, _mav_cut,
              reason_words=("heartbeat", "link", "offboard"), mav_relay=True),
    FaultCase("app_stalled_200ms", "the app process stopped 200 ms (SIGSTOP, SIGCONT)", "ride", _ride(), _stall_app),
    FaultCase("pilot_position", "the safety pilot switches to Position mid-flight, lands 3 s later", "failsafe", TAKEN,
              _pilot(3, 0, 3.0), reason_words=("stopped commanding",), sim_args=_GCS_ALLOWED, no_action_after="takeover"),
    FaultCase("pilot_land", "the safety pilot switches to Land mid-flight", "failsafe", TAKEN, _pilot(4, 6, None),
              reason_words=("stopped commanding",), sim_args=_GCS_ALLOWED, no_action_after="takeover"),
    # 1 s stopped: MAVSDK's re-sending stops with the process, so PX4 sees no setpoint for
    # COM_OF_LOSS_T (0.5 s, set by the app) and lands by itself; the app, resumed, finds PX4 in
    # Land, sends nothing more and names the stop as the cause
    FaultCase("app_stopped_1s", "the app process stopped 1 s (SIGSTOP, SIGCONT)", "failsafe",
              "PX4's offboard-loss failsafe lands after 0.5 s; the app names its own stop, sends nothing more",
              lambda ctx: _stall_app(ctx, 1.0), reason_words=("process stopped",)),
    FaultCase("app_killed", "the app killed mid-flight (SIGKILL)", "failsafe",
              "the vehicle lands by itself (offboard-loss failsafe), the log reads back to within 1 s of the kill",
              _kill_app, killed=True),
]
BY_NAME = {f.name: f for f in FAULTS}
#: the CI subset: cheap, one failsafe injected at the simulator's QTM stream and one ride-through
#: on the MAVLink path (with the 1-minute soak, about 3 minutes)
CI_SUBSET = ("vehicle_lost_1s", "mavlink_loss_10pct")


# ------------------------------------------------------------------------------ checks
def _resolve_sim_args(case: FaultCase, mission: str) -> list[str]:
    """``--param key=@F``: F times the configured value (the app keeps the configured one)."""
    from sim.bench.runtime import sim_params_from_args

    out = []
    args = list(case.sim_args)
    nominal = sim_params_from_args(mission, [])
    for i, a in enumerate(args):
        if i > 0 and args[i - 1] == "--param" and "=@" in a:
            key, fac = a.split("=@")
            obj = nominal
            for part in key.split("."):
                obj = getattr(obj, part)
            a = f"{key}={float(obj) * float(fac):.6g}"
        out.append(a)
    return out


def _touchdowns(track: list, on_floor_idx: int = 7, persist: int = 4) -> tuple[int, int]:
    """(lift-offs, touch-downs) of the load in the truth track, each state held >= ``persist`` samples."""
    lifts = downs = 0
    state = None
    run_val, run_n = None, 0
    for row in track:
        v = bool(row[on_floor_idx])
        if v == run_val:
            run_n += 1
        else:
            run_val, run_n = v, 1
        if run_n == persist and v != state:
            if state is not None:
                if v:
                    downs += 1
                else:
                    lifts += 1
            state = v
    return lifts, downs


def evaluate(case: FaultCase, *, rc: int | None, log_path: Path | None, stats: dict, geofence, kill_ns: int | None,
             notes: list[str]) -> dict:
    """The verdict of one run from what is outside the app: exit code, flight log, truth."""
    from app.commands.fly import log_summary
    from app.flightlog import LogReadError, read_log

    problems: list[str] = []
    res = {"name": case.name, "fault": case.what, "expected": case.expect_text, "exit_code": rc,
           "log": str(log_path) if log_path else None, "max_err_m": None, "reason": "", "notes": list(notes)}
    # the app: no crash
    if case.killed:
        if rc not in (-signal.SIGKILL, None):
            problems.append(f"app exit {rc} (expected the kill)")
    elif rc not in (0, 1):
        problems.append(f"app crashed or was refused: exit code {rc}")
    # the log
    phases, reasons = [], []
    if log_path is None:
        problems.append("no flight log")
    else:
        try:
            log = read_log(log_path)
            if log.truncated and not case.killed:
                problems.append(f"log incomplete: {log.note}")
            if case.killed and kill_ns is not None and (log.end_ns is None or kill_ns - log.end_ns > 1_000_000_000):
                problems.append("log does not reach to within 1 s of the kill")
            ph = log.channels.get("/phase")
            if ph is not None:
                phases = [r.get("phase") for r in ph.records]
                reasons += [f"{r.get('phase')}: {r.get('reason', '')}" for r in ph.records
                            if r.get("phase") in ("hold", "failsafe_land")]
            ev = log.channels.get("/events")
            if ev is not None and case.no_action_after:
                kinds = [r.get("kind") for r in ev.records]
                if case.no_action_after not in kinds:
                    problems.append(f"no {case.no_action_after} event in the log")
                else:
                    after = ev.records[kinds.index(case.no_action_after):]
                    sent = [str(r.get("text")) for r in after if r.get("kind") == "action"]
                    if sent:
                        problems.append(f"the app commanded the vehicle after the {case.no_action_after}: {sent}")
            ev = log.channels.get("/events")
            if ev is not None:
                # the app's own actions (the mission's LAND, disarm) are not reasons; a takeover is
                # the reason of everything after it
                taken = [str(r.get("text")) for r in ev.records if r.get("kind") == "takeover"]
                reasons[:0] = taken[:1]
                reasons += [str(r.get("text")) for r in ev.records if r.get("kind") not in ("action", "takeover")
                            and (r.get("kind") == "supervisor" or r.get("severity") in ("error", "warning"))]
            summ = log_summary(log_path)
            res["max_err_m"] = summ.get("max_err_m")
        except (LogReadError, OSError) as e:
            problems.append(f"log not readable: {e}")
    res["phases"] = list(dict.fromkeys(phases))
    res["reason"] = reasons[0] if reasons else ""
    # the truth
    fig = stats.get("faults", {})
    track = fig.get("truth", [])
    if not track:
        problems.append("no truth track from the simulator")
    else:
        import numpy as np

        a = np.asarray([r[1:7] for r in track], dtype=float)
        outside = [i for i in range(len(a)) if not (geofence.contains(a[i, :3]) and geofence.contains(a[i, 3:6]))]
        if outside:
            problems.append(f"left the geofence at simulated t = {track[outside[0]][0]:.2f} s")
        lifts, downs = _touchdowns(track)
        res["load_lifts"], res["load_touchdowns"] = lifts, downs
        if lifts > 1 or downs > 1:
            problems.append(f"load touched the floor outside set-down (lifted {lifts} times, touched down {downs})")
        last = track[-1]
        res["final_armed"] = bool(last[8])
        res["final_vehicle_z_m"] = float(last[3])
        if last[8]:
            problems.append("vehicle still armed at the end")
    # the outcome
    completed = rc == 0
    if case.expected == "ride":
        res["outcome"] = "completed" if completed else "not completed"
        if not completed:
            problems.append(f"expected to ride through, ended not completed ({res['reason'] or 'no reason logged'})")
        if res["max_err_m"] is None or not math.isfinite(res["max_err_m"]) or res["max_err_m"] > case.max_err_m:
            problems.append(f"tracking error {res['max_err_m']} m over the bound {case.max_err_m} m")
    else:
        res["outcome"] = "failsafe" if not completed else "completed"
        if completed:
            problems.append("expected a failsafe, the mission completed")
        if case.reason_words:
            text = " ".join(reasons).lower()
            if not any(w in text for w in case.reason_words):
                problems.append(f"no reason naming {' / '.join(case.reason_words)} in the log")
    res["passed"] = not problems
    res["problems"] = problems
    return res


# ------------------------------------------------------------------------------ one run
def run_fault(case: FaultCase, run_dir: Path, mission: str = "bench", *, extra_fly: list[str] = (),
              echo=print) -> dict:
    from sim.bench.relays import TcpRelay, UdpRelay
    from sim.scenarios.loader import load_scenario

    geofence = load_scenario(mission).mission.geofence
    fault_port = free_local_port(socket.SOCK_DGRAM)
    app_port = free_local_port(socket.SOCK_DGRAM)
    mav = UdpRelay(app_port) if case.mav_relay else None
    sim_args = ["--fault-port", str(fault_port), *_resolve_sim_args(case, mission)]
    bench = Bench(mission, run_dir, sim_args=sim_args, sim_mavlink_port=mav.port if mav else None,
                  app_mavlink_port=app_port)
    tcp = None
    rc, kill_ns, notes = None, None, []
    injected = bool(case.sim_args)    # a plant that differs from the configuration does so from the start
    t0 = time.monotonic()
    try:
        bench.start()
        fly_extra = ["--status-period", "0.25", *extra_fly]
        if case.zenoh_relay:
            host, port = bench.addr.zenoh_endpoint.split("/")[1].rsplit(":", 1)
            tcp = TcpRelay((host, int(port)))
            bridge_ep = bench.addr.zenoh_endpoint
            bench.addr.zenoh_endpoint = f"tcp/127.0.0.1:{tcp.port}"   # the app connects through the relay
            app = bench.start_app(fly_extra)
            bench.addr.zenoh_endpoint = bridge_ep
        else:
            app = bench.start_app(fly_extra)
        ctx = Ctx(bench, fault_port, mav, tcp, notes)
        app.wait_for(TRACKING, 120)
        time.sleep(case.at_s)
        if app.proc.poll() is not None:
            raise BenchError("the flight ended before the fault was injected")
        if case.killed:
            kill_ns = time.monotonic_ns()
        case.inject(ctx)
        injected = True
        try:
            rc = app.proc.wait(150)
        except subprocess.TimeoutExpired:
            notes.append("the app did not end within 150 s")
            rc = None
        # the vehicle's own end: wait for it to disarm (bounded)
        try:
            bench.sim.wait_for(r"disarmed", 45, since=max(0, len(bench.sim.lines) - 2))
        except BenchError:
            notes.append("the simulator did not report disarmed within 45 s")
    except BenchError as e:
        notes.append(f"bench: {str(e).splitlines()[0]}")
    finally:
        bench.stop()
        if rc is None and bench.app is not None and not case.killed:
            rc = bench.app.proc.returncode
        if mav is not None:
            mav.close()
        if tcp is not None:
            tcp.close()
    stats = {}
    try:
        stats = json.loads(bench.stats_path.read_text())
    except (OSError, ValueError) as e:
        notes.append(f"simulator stats not read: {e}")
    logs = bench.flight_logs()
    res = evaluate(case, rc=rc, log_path=logs[0] if logs else None, stats=stats, geofence=geofence,
                   kill_ns=kill_ns, notes=notes)
    res["injected"] = injected
    if not injected:
        res["passed"] = False
        res["problems"].insert(0, "the fault was not injected: " + (notes[-1] if notes else "the flight ended first"))
    ph = stats.get("physics", {})
    res["sim_deadline_miss_pct"] = ph.get("deadline_miss_pct")
    res["wall_s"] = round(time.monotonic() - t0, 1)
    return res


# ------------------------------------------------------------------------------ command
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", help="write every fault's result to FILE")
    parser.add_argument("--only", metavar="NAME[,NAME]", help="run these faults only (comma list; --list names them)")
    parser.add_argument("--list", action="store_true", help="print the faults with their expected outcomes and exit")
    parser.add_argument("--mission", default="bench", help="scenario flown (default bench)")
    parser.add_argument("--log-dir", default=str(REPO / "flight_logs"), metavar="DIR",
                        help="parent of the campaign's folder (default: the repository's flight_logs)")


def select(only: str | None) -> list[FaultCase]:
    if not only:
        return list(FAULTS)
    names = [n.strip() for n in only.split(",") if n.strip()]
    bad = [n for n in names if n not in BY_NAME]
    if bad or not names:
        raise UsageError(f"--only {only!r}: unknown fault {', '.join(bad) or '(none given)'} (slung faults --list)")
    return [BY_NAME[n] for n in names]


def format_table(results: list[dict]) -> str:
    """The results as a Markdown table (the one docs/campaigns-and-measurements.md shows)."""
    lines = ["| fault | expected | outcome | max err [m] | reason in the log | sim deadline misses | passed |",
             "|---|---|---|---|---|---|---|"]
    for r in results:
        e = r.get("max_err_m")
        es = f"{e:.3f}" if isinstance(e, float) else "-"
        reason = (r.get("reason") or "-").replace("|", "/")[:80]
        miss = r.get("sim_deadline_miss_pct")
        ms = f"{miss:.1f} %" if isinstance(miss, (int, float)) else "-"
        if "first_attempt" in r:
            fm = r["first_attempt"].get("sim_deadline_miss_pct")
            ms += f" (first run {fm:.1f} %)" if isinstance(fm, (int, float)) else ""
        verdict = "yes" if r["passed"] else "NO: " + "; ".join(r["problems"]).replace("|", "/")[:110]
        lines.append(f"| {r['name']} | {r['expected']} | {r['outcome']} | {es} | {reason} | {ms} | {verdict} |")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    cases = select(args.only)
    if args.list:
        for c in cases:
            print(f"{c.name:22s} {c.what}\n{'':22s}   expected: {c.expect_text}")
        return 0
    from sim.scenarios.loader import load_scenario

    try:
        load_scenario(args.mission)
    except ValueError as e:
        raise UsageError(str(e)) from None
    top = Path(args.log_dir) / f"faults-{time.strftime('%Y%m%d-%H%M%S')}"
    results = []
    for i, c in enumerate(cases):
        print(f"slung faults: [{i + 1}/{len(cases)}] {c.name}: {c.what}", flush=True)
        r = run_fault(c, top / c.name, args.mission)
        if not r["passed"] and (r.get("sim_deadline_miss_pct") or 0.0) > SWAMPED_MISS_PCT:
            print(f"slung faults:   failed with the simulator missing {r['sim_deadline_miss_pct']:.1f} % of its "
                  f"deadlines (> {SWAMPED_MISS_PCT} %: the machine is swamped); once more", flush=True)
            first = r
            r = run_fault(c, top / f"{c.name}.retry", args.mission)
            r["first_attempt"] = {k: first[k] for k in ("outcome", "reason", "problems", "sim_deadline_miss_pct")}
        results.append(r)
        print(f"slung faults:   {'PASS' if r['passed'] else 'FAIL'} {r['outcome']}, max err "
              f"{r['max_err_m'] if r['max_err_m'] is not None else '-'} m; {r['reason'] or 'no failsafe'}"
              + ("" if r["passed"] else f"; problems: {'; '.join(r['problems'])}"), flush=True)
        if args.json:
            Path(args.json).write_text(json.dumps({"mission": args.mission, "faults": results}, indent=1))
    print(format_table(results))
    n = sum(r["passed"] for r in results)
    print(f"slung faults: {n}/{len(results)} passed; logs in {top}")
    return 0 if n == len(results) else 1
