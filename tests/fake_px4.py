"""A stand-in for a PX4 SITL binary on the HIL simulator, for the tests without PX4.

Started as ``px4 -i I -d -w ROOTFS ETC`` (what :func:`sim.px4.sitl.px4_command` gives) through a
small ``bin/px4`` wrapper of a fake build folder (:func:`make_fake_build`), it does what PX4's
``simulator_mavlink`` does on the link, from ``docs/px4-hil.md``: connects as a TCP client to
``4560 + I``, sends its HEARTBEAT and the HIL_STATE_QUATERNION interval request (5000 us),
prints PX4's console lines (``Simulator connected on TCP port N.``, then ``Startup script
returned successfully`` after the first HIL_SENSOR), answers every HIL_SENSOR with one
HIL_ACTUATOR_CONTROLS (lockstep flag set) stamped with the sensor's time: zeros and disarmed
before ``FAKE_PX4_ARM_AT_S`` of simulated time, then armed with every motor at
``FAKE_PX4_MOTOR`` (default 0: the vehicle stays on the floor). It writes its ``PX4_*``
environment and arguments to ``ROOTFS/fake_px4.json``; on SIGTERM it writes a small ULog under
``ROOTFS/log/`` (header, an info message, a logged string, one topic with the last
accelerometer z it was sent) and exits 0. Not PX4: no estimator, no failsafes.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import sys
import time
from pathlib import Path


def make_fake_build(folder: Path) -> Path:
    """A PX4 SITL build folder layout whose ``bin/px4`` runs this module; returns ``bin/px4``."""
    (folder / "bin").mkdir(parents=True, exist_ok=True)
    (folder / "etc" / "init.d-posix" / "airframes").mkdir(parents=True, exist_ok=True)
    (folder / "etc" / "init.d-posix" / "rcS").write_text("# fake\n")
    (folder / "etc" / "init.d-posix" / "airframes" / "10016_none_iris").write_text("# fake\n")
    px4 = folder / "bin" / "px4"
    px4.write_text(f"#!/bin/sh\nexec {sys.executable} {Path(__file__).resolve()} \"$@\"\n")
    px4.chmod(0o755)
    return px4


def write_ulog(path: Path, t_us: int, acc_z: float) -> None:
    """A minimal ULog (PX4's format, ``docs`` of pyulog / PX4 dev guide): header, flag bits,
    an info message, a format + subscription + one data message, a logged string."""
    path.parent.mkdir(parents=True, exist_ok=True)

    def msg(kind: bytes, payload: bytes) -> bytes:
        return struct.pack("<HB", len(payload), kind[0]) + payload

    out = b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0)
    out += msg(b"B", bytes(8) + bytes(8) + struct.pack("<3Q", 0, 0, 0))
    key = b"char[8] sys_name"
    out += msg(b"I", bytes([len(key)]) + key + b"FakePX4\x00")
    out += msg(b"F", b"sensor_test:uint64_t timestamp;float z;uint8_t[4] _padding0")
    out += msg(b"A", struct.pack("<BH", 0, 7) + b"sensor_test")
    out += msg(b"D", struct.pack("<HQf", 7, t_us, acc_z) + bytes(4))
    out += msg(b"L", struct.pack("<BQ", ord("4"), t_us) + b"fake px4 stopped")
    path.write_bytes(out)


def main(argv: list[str]) -> int:
    from pymavlink.dialects.v20 import common as mavlink2

    inst = int(argv[argv.index("-i") + 1])
    rootfs = Path(argv[argv.index("-w") + 1])
    rootfs.mkdir(parents=True, exist_ok=True)
    (rootfs / "fake_px4.json").write_text(json.dumps(
        {"argv": argv, "env": {k: v for k, v in os.environ.items() if k.startswith("PX4_")}}))
    arm_at_us = float(os.environ.get("FAKE_PX4_ARM_AT_S", "1.0")) * 1e6
    motor = float(os.environ.get("FAKE_PX4_MOTOR", "0.0"))
    port = 4560 + inst
    print(f"INFO  [simulator_mavlink] Waiting for simulator to accept connection on TCP port {port}", flush=True)
    state = {"stop": False, "t_us": 0, "acc_z": 0.0}

    def on_term(signum, frame):
        state["stop"] = True

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, on_term)
    deadline = time.monotonic() + 60.0
    while True:
        try:
            sock = socket.create_connection(("127.0.0.1", port), timeout=1.0)
            break
        except OSError:
            if state["stop"] or time.monotonic() > deadline:
                return 1
            time.sleep(0.05)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    print(f"INFO  [simulator_mavlink] Simulator connected on TCP port {port}.", flush=True)
    mav = mavlink2.MAVLink(None, srcSystem=inst + 1, srcComponent=1)
    mav.robust_parsing = True
    sock.sendall(mav.heartbeat_encode(2, 12, 0, 0, 0).pack(mav))
    sock.sendall(mav.command_long_encode(0, 0, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 115, 5000, 0, 0, 0, 0, 0)
                 .pack(mav))
    started = False
    sock.settimeout(0.2)
    while not state["stop"]:
        try:
            data = sock.recv(65536)
        except TimeoutError:
            continue
        except OSError:
            break
        if not data:
            break
        for m in mav.parse_buffer(data) or ():
            if m.get_type() != "HIL_SENSOR":
                continue
            if not started:
                started = True
                print("INFO  [init] Startup script returned successfully", flush=True)
            state["t_us"], state["acc_z"] = m.time_usec, m.zacc
            armed = m.time_usec >= arm_at_us
            controls = [motor if armed else 0.0] * 4 + [0.0] * 12
            try:
                sock.sendall(mav.hil_actuator_controls_encode(m.time_usec, controls, 1 | (128 if armed else 0), 1)
                             .pack(mav))
            except OSError:
                state["stop"] = True
                break
    write_ulog(rootfs / "log" / "2026-01-01" / "00_00_00.ulg", int(state["t_us"]), float(state["acc_z"]))
    print("INFO  [px4] Exiting NOW.", flush=True)
    sock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
