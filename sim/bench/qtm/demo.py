"""A demo QTM stream for bring-up of the bridge without the simulator."""

from __future__ import annotations

import math
import time

from sim.bench.qtm.server import DEFAULT_PORT, QtmServer


def main(argv: list[str] | None = None) -> int:
    """``python -m sim.bench.qtm.demo``: serve a demo stream (a body circling, a marker 0.5 m below).

    For bring-up of the bridge without the simulator: the body flies a 1 m circle at 1.5 m
    height at 0.2 Hz, the marker hangs 0.5 m below it and is occluded 0.1 s every 2 s.
    """
    import argparse

    p = argparse.ArgumentParser(prog="python -m sim.bench.qtm.demo", description=main.__doc__.splitlines()[0])
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=DEFAULT_PORT)
    p.add_argument("--body", default="quad", help="6D body name (default %(default)s)")
    p.add_argument("--marker", default="load", help="labelled 3D marker name (default %(default)s)")
    p.add_argument("--rate", type=float, default=300.0, help="capture rate [Hz]")
    p.add_argument("--password", default=None, help="password takecontrol must give (default: none)")
    a = p.parse_args(argv)
    srv = QtmServer([a.body], [a.marker], host=a.host, port=a.port, capture_rate_hz=a.rate,
                    password=a.password).start_in_thread()
    print(f"QTM RT demo server on {a.host}:{srv.port}: body {a.body!r}, marker {a.marker!r}, {a.rate:g} Hz", flush=True)
    period = 1.0 / a.rate
    t0 = time.monotonic()
    k = 0
    try:
        while True:
            # Deadline schedule on the monotonic clock: no drift from sleep overshoot.
            time.sleep(max(0.0, t0 + k * period - time.monotonic()))
            t = k * period
            th = 2 * math.pi * 0.2 * t
            pos = (math.cos(th), math.sin(th), 1.5)
            yaw = th + math.pi / 2
            marker = (pos[0], pos[1], 1.0) if (t % 2.0) > 0.1 else (math.nan,) * 3
            srv.submit_frame(frame_number=k, capture_time_us=int(t * 1e6), body_pos_world_m=[pos],
                             body_quat_wxyz=[(math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))],
                             body_residual_mm=[0.4], marker_pos_world_m=[marker], marker_residual_mm=[0.3])
            k += 1
    except KeyboardInterrupt:
        return 0
    finally:
        srv.stop_thread()


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
