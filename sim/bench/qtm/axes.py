"""Which axis of its calibrated world a QTM reports as up (``<The_3D><AxisUpwards>``).

The project's world is z up (:mod:`mocap_bridge.qtm_frames`), and a lab's QTM must be set up
so. QTM can also be calibrated with its y axis up (``+Y``, an option of QTM's calibration
dialog): its global frame is then the project's turned -90 deg about x, a right-handed frame
with y up and z pointing to the project's -y,

    x_qtm = x,   y_qtm = z,   z_qtm = -y,        R_qtm_body = Rx(-90 deg) R_world_body,

so heights arrive in y, the horizontal y (with its sign turned) in z, and every attitude is
turned 90 deg about x. The bench's QTM server can be set up either way
(:attr:`sim.bench.qtm.server.QtmServer.axis_upwards`) to show what a y-up QTM gives the
bridge and the app: the bridge warns (it expects +Z) and passes the frames on as they are.
"""

from __future__ import annotations

import math

#: The settings the bench's QTM server offers: z up (the project's world, QTM's default) or y up.
AXES_UPWARDS = ("+Z", "+Y")

_H = math.sqrt(0.5)
#: Rx(-90 deg) as a quaternion (w, x, y, z): project world -> a y-up QTM's world.
_Q_Y_UP = (_H, -_H, 0.0, 0.0)


def check_axis(axis: str) -> str:
    """``axis`` if the server offers it, else ValueError naming the choices."""
    if axis not in AXES_UPWARDS:
        raise ValueError(f"axis_upwards: one of {', '.join(AXES_UPWARDS)}, got {axis!r}")
    return axis


def position_to_axes(axis: str, p) -> tuple[float, float, float]:
    """A project-world position (z up) in the world of a QTM set up with ``axis`` up (NaN stays NaN)."""
    x, y, z = (float(v) for v in p)
    if axis == "+Z":
        return (x, y, z)
    return (x, z, -y)


def quat_to_axes(axis: str, q) -> tuple[float, float, float, float]:
    """A body -> project-world quaternion (w, x, y, z) as body -> the world of a QTM set up
    with ``axis`` up: ``q_axes = q_turn * q`` (NaN stays NaN)."""
    w, x, y, z = (float(v) for v in q)
    if axis == "+Z":
        return (w, x, y, z)
    a, b, c, d = _Q_Y_UP
    return (a * w - b * x - c * y - d * z,
            a * x + b * w + c * z - d * y,
            a * y - b * z + c * w + d * x,
            a * z + b * y - c * x + d * w)
