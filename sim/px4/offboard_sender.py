"""A second offboard source for the bench vehicle: another program streaming SET_ATTITUDE_TARGET.

What a lab meets when a forgotten MAVSDK script, a ground station's offboard widget or another
companion-computer program streams setpoints to the vehicle the app is about to fly. It sends
from its own UDP port, as its own MAVLink system (default system id 77, component 191), to the
vehicle's MAVLink port: a HEARTBEAT at 1 Hz (as every MAVLink program does) and
SET_ATTITUDE_TARGET at ``rate_hz`` (body rates FRD [rad/s] + thrust, type_mask 128: attitude
ignored, as MAVSDK's ``set_attitude_rate``). With ``set_offboard`` it also asks the vehicle for
OFFBOARD (MAV_CMD_DO_SET_MODE) once its stream runs, as a program that flies it would.
``forward_heartbeat_to`` also sends its HEARTBEAT there (the app's MAVLink port): what a PX4 with
MAV_HB_FORW_EN forwards, so the app's link sees the other system's id.

The bench vehicle takes messages only from system id 245 unless told otherwise:
``slung sim --mavlink-allow-sysid 245 --mavlink-allow-sysid 77``.

    python -m sim.px4.offboard_sender --vehicle 127.0.0.1:PORT [--sysid 77] [--rate 50]
        [--rates 0.3,0,0] [--thrust 0] [--set-offboard] [--duration S]

or in a test: ``with OffboardSender(("127.0.0.1", port)) as s: ...``.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2

import argparse
import socket
import sys
import threading
import time

from pymavlink.dialects.v20 import common as mavlink

from slung_wire.checks import parse_host_port

#: MAVSDK's set_attitude_rate: attitude ignored, body rates + thrust
TYPE_MASK_BODY_RATES = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE


class OffboardSender:
    """Streams SET_ATTITUDE_TARGET (and a 1 Hz HEARTBEAT) to ``vehicle`` from its own port in a
    thread (module docstring); :meth:`start` / :meth:`stop`, or a context manager."""

    def __init__(self, vehicle: tuple[str, int], *, sysid: int = 77, compid: int = 191, rate_hz: float = 50.0,
                 rates_rad_s=(0.3, 0.0, 0.0), thrust: float = 0.0, type_mask: int = TYPE_MASK_BODY_RATES,
                 set_offboard: bool = False, forward_heartbeat_to: tuple[str, int] | None = None,
                 target: tuple[int, int] = (1, 1)):
        if not 1 <= int(sysid) <= 255 or not 0 <= int(compid) <= 255:
            raise ValueError(f"sysid 1..255 and compid 0..255, got {sysid}, {compid}")
        if not 0.5 <= float(rate_hz) <= 500.0:
            raise ValueError(f"rate_hz must be within 0.5..500, got {rate_hz}")
        self.vehicle = (str(vehicle[0]), int(vehicle[1]))
        self.sysid, self.compid = int(sysid), int(compid)
        self.period_s = 1.0 / float(rate_hz)
        self.rates = tuple(float(r) for r in rates_rad_s)
        self.thrust = float(thrust)
        self.type_mask = int(type_mask)
        self.set_offboard = bool(set_offboard)
        self.forward_heartbeat_to = forward_heartbeat_to
        self.target = target
        self.mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sent = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def _send(self, msg, addr=None) -> None:
        try:
            self.sock.sendto(msg.pack(self.mav), addr or self.vehicle)
        except OSError:
            pass

    def _heartbeat(self) -> None:
        hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                               mavlink.MAV_STATE_ACTIVE, 3)
        self._send(hb)
        if self.forward_heartbeat_to is not None:
            self._send(hb, self.forward_heartbeat_to)

    def _run(self) -> None:
        t_next = time.monotonic()
        t_hb = t_next
        t_mode = t_next + 1.2 if self.set_offboard else None  # OFFBOARD wants a stream first
        ts, tc = self.target
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= t_hb:
                self._heartbeat()
                t_hb += 1.0
            self._send(mavlink.MAVLink_set_attitude_target_message(
                int(now * 1000) & 0xFFFFFFFF, ts, tc, self.type_mask, [1.0, 0.0, 0.0, 0.0],
                self.rates[0], self.rates[1], self.rates[2], self.thrust))
            self.sent += 1
            if t_mode is not None and now >= t_mode:
                t_mode = None
                self._send(mavlink.MAVLink_command_long_message(ts, tc, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                                                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0, 0, 0, 0, 0))
            t_next += self.period_s
            self._stop.wait(max(0.0, t_next - time.monotonic()))

    def start(self) -> OffboardSender:
        self._thread = threading.Thread(target=self._run, name="offboard-sender", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        self.sock.close()

    def __enter__(self) -> OffboardSender:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim.px4.offboard_sender", description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicle", required=True, metavar="HOST:PORT", help="the bench vehicle's MAVLink address")
    ap.add_argument("--sysid", type=int, default=77)
    ap.add_argument("--compid", type=int, default=191)
    ap.add_argument("--rate", type=float, default=50.0, metavar="HZ")
    ap.add_argument("--rates", default="0.3,0,0", metavar="R,P,Y", help="body rates FRD [rad/s]")
    ap.add_argument("--thrust", type=float, default=0.0)
    ap.add_argument("--set-offboard", action="store_true", help="ask the vehicle for OFFBOARD once streaming")
    ap.add_argument("--forward-heartbeat-to", default=None, metavar="HOST:PORT",
                    help="also send the HEARTBEAT there (a PX4 forwarding heartbeats to the app's link)")
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (default: SIGINT)")
    a = ap.parse_args(argv)
    try:
        vehicle = parse_host_port(a.vehicle, "--vehicle", min_port=1)
        fwd = parse_host_port(a.forward_heartbeat_to, "--forward-heartbeat-to", min_port=1) \
            if a.forward_heartbeat_to else None
        rates = tuple(float(x) for x in a.rates.split(","))
        if len(rates) != 3:
            raise ValueError(f"--rates {a.rates!r}: expected R,P,Y")
        s = OffboardSender(vehicle, sysid=a.sysid, compid=a.compid, rate_hz=a.rate, rates_rad_s=rates,
                           thrust=a.thrust, set_offboard=a.set_offboard, forward_heartbeat_to=fwd)
    except ValueError as e:
        print(f"offboard sender: {e}", file=sys.stderr)
        return 2
    s.start()
    print(f"offboard sender: streaming SET_ATTITUDE_TARGET at {1.0 / s.period_s:g} Hz as MAVLink system {s.sysid} "
          f"component {s.compid} from udp {s.local_address[0]}:{s.local_address[1]} to {vehicle[0]}:{vehicle[1]}",
          flush=True)
    try:
        if a.duration is None:
            while True:
                time.sleep(1.0)
        time.sleep(a.duration)
    except KeyboardInterrupt:
        pass
    finally:
        s.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
