"""Value types of one motion-capture frame, shared by the bridge's codec, the simulator's
mocap model and QTM server, and the app's state estimator.

A frame carries every configured body from the *same* QTM frame, so the app always sees the
vehicle and the load together. Positions are in the project world frame (z up, metres);
orientations are quaternions ``(w, x, y, z)`` rotating body FLU into world
(:mod:`app.core.frames`). A body that is not tracked has ``tracked = False`` and NaN
position / orientation; it is never dropped from the frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

#: Role names the app understands.
ROLE_VEHICLE = "vehicle"
ROLE_LOAD = "load"

_NAN3 = (math.nan, math.nan, math.nan)
_NAN4 = (math.nan, math.nan, math.nan, math.nan)


@dataclass(frozen=True, slots=True)
class BodySample:
    """One body (6DOF rigid body or labelled 3D marker) in one frame.

    Attributes
    ----------
    role : str
        ``"vehicle"``, ``"load"`` or another configured role.
    pos_world_m : tuple of 3 floats
        Position, world frame z up [m]; NaN when not tracked.
    quat_wxyz : tuple of 4 floats
        Orientation body FLU -> world, ``(w, x, y, z)``; NaN when not tracked or when the body
        is a 3D marker (no orientation).
    residual_mm : float
        QTM's fit residual [mm]; NaN when unknown.
    tracked : bool
        False when QTM lost the body in this frame.
    """

    role: str
    pos_world_m: tuple[float, float, float] = _NAN3
    quat_wxyz: tuple[float, float, float, float] = _NAN4
    residual_mm: float = math.nan
    tracked: bool = False


@dataclass(frozen=True, slots=True)
class MocapFrame:
    """Every configured body from one QTM frame.

    Attributes
    ----------
    frame_number : int
        QTM's frame counter (consecutive at the capture rate; gaps are lost frames).
    capture_time_us : int
        QTM's capture timestamp [microseconds] on QTM's clock.
    bridge_rx_time_ns : int
        Wall-clock time (``time.time_ns()``, CLOCK_REALTIME) at which the bridge received the
        frame [ns]; 0 when not known (e.g. frames made in simulated time).
    bodies : tuple of BodySample
        One entry per configured role, in configuration order.
    """

    frame_number: int
    capture_time_us: int
    bridge_rx_time_ns: int = 0
    bodies: tuple[BodySample, ...] = field(default_factory=tuple)

    def body(self, role: str) -> BodySample | None:
        """The sample of ``role``, or None when the role is not in this frame."""
        for b in self.bodies:
            if b.role == role:
                return b
        return None
