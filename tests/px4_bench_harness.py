"""Shared harness of the bench-vehicle tests: ``slung sim`` built in-process on free loopback
ports, the real MAVSDK connected to it as the app (offboard port) and optionally as a GCS.

Not a test module (no ``test_`` prefix); imported by ``tests/test_px4_*.py``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import socket
import time

import numpy as np

from sim import cli as sim_cli


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def sim_args(*extra: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    return parser.parse_args(["--mocap", "none", "--mavlink-bind", "127.0.0.1:0", *extra])


class Bench:
    """A running bench (``rt``: :class:`sim.cli.SimRuntime`) and MAVSDK handles."""

    def __init__(self, rt, app_port: int, gcs_port: int | None):
        self.rt = rt
        self.app_port = app_port
        self.gcs_port = gcs_port
        self.texts: list[str] = []
        self._tasks: list[asyncio.Task] = []
        self._vision_stop = asyncio.Event()

    @property
    def snap(self):
        return self.rt.vehicle.snapshot

    @property
    def commander(self):
        return self.rt.vehicle.commander

    async def connect(self, port: int):
        from mavsdk import ComponentType
        from mavsdk.asyncio import Configuration, Mavsdk

        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        ms = Mavsdk(cfg)
        await ms.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await ms.first_autopilot(timeout_s=10.0)
        assert system is not None, f"no autopilot seen on udpin://127.0.0.1:{port}"
        return ms, system

    def collect_status_texts(self, telemetry) -> None:
        async def run():
            async for st in telemetry.subscribe_status_text():
                self.texts.append(st.text)

        self._tasks.append(asyncio.create_task(run()))

    def start_vision(self, mocap, hz: float = 30.0) -> None:
        """Forward the simulator's truth as a vision estimate (as the app forwards mocap):
        MAVSDK set_odometry, estimator VISION, frame LOCAL_FRD (what EKF2 fuses)."""
        from mavsdk.plugins.mocap import Covariance, Odometry, PositionBody, Quaternion

        async def run():
            while not self._vision_stop.is_set():
                s = self.snap
                p, q = s.pos_ned_m, s.quat_ned_frd_wxyz
                odo = Odometry(frame_id=Odometry.MavFrame.LOCAL_FRD, position_body=PositionBody(*map(float, p)),
                               q=Quaternion(*map(float, q)), estimator_type=Odometry.MavEstimatorType.VISION,
                               quality_percent=100, pose_covariance=Covariance([math.nan]),
                               velocity_covariance=Covariance([math.nan]))
                await mocap.set_odometry(odo)
                await asyncio.sleep(1.0 / hz)

        self._tasks.append(asyncio.create_task(run()))

    async def wait_for(self, cond, timeout_s: float, what: str, period_s: float = 0.02):
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            v = cond()
            if v:
                return v
            await asyncio.sleep(period_s)
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; "
                             f"mode {self.commander.nav.name}, armed {self.snap.armed}, "
                             f"pos_ned {np.round(self.snap.pos_ned_m, 3)}, texts {self.texts[-6:]}")

    async def text_seen(self, needle: str, timeout_s: float):
        return await self.wait_for(lambda: any(needle in t for t in self.texts), timeout_s, f"STATUSTEXT {needle!r}")

    async def close(self):
        self._vision_stop.set()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(BaseException):
                await t


@contextlib.asynccontextmanager
async def bench(*extra: str, gcs: bool = False):
    """Start the sim (in-process) and yield a :class:`Bench`; stops everything at exit."""
    app_port = free_udp_port()
    gcs_port = free_udp_port() if gcs else None
    args = sim_args("--mavlink-port", str(app_port), *(("--gcs-port", str(gcs_port)) if gcs else ()), *extra)
    rt = sim_cli.build(args, log=lambda *a, **k: None)
    b = Bench(rt, app_port, gcs_port)
    try:
        yield b
    finally:
        await b.close()
        rt.stop()


async def take_off(b: Bench, action, telemetry, alt_m: float = 1.0) -> None:
    """Arm and fly PX4's Takeoff mode to ``alt_m`` (then Hold), through MAVSDK."""
    await action.set_takeoff_altitude(alt_m)  # MIS_TAKEOFF_ALT over the parameter protocol
    await b.wait_for(lambda: b.snap.vision_ok, 3.0, "vision estimate fused")
    await action.arm()
    await action.takeoff()
    await b.wait_for(lambda: b.commander.nav.name == "HOLD" and -b.snap.pos_ned_m[2] > alt_m - 0.15, 15.0,
                     f"takeoff to {alt_m} m")
