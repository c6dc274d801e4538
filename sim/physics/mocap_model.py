"""What Qualisys (QTM) would report about the simulated vehicle and load.

:class:`MocapModel` turns the simulator's states into :class:`slung_wire.mocap_types.MocapFrame`
values, as QTM streams them:

* Capture times ``t_k = k / rate_hz`` (simulated seconds), frame numbers
  ``first_frame_number + k``, capture timestamps ``clock_offset_us + round(t_k * 1e6)`` [us].
* Each frame samples the truth *at its capture time*: the pose is interpolated linearly
  (positions; normalized-linear for the quaternion) between the two physics states around
  ``t_k``, so the sampling does not depend on the physics step.
* Noise: per-axis Gaussian position noise, small-angle Gaussian attitude noise (vehicle), a
  reported residual around ``residual_mm``.
* Losses: a body is lost with probability ``dropout_prob_<role>`` per frame, or when a scripted
  :class:`sim.physics.params.Occlusion` covers the capture time: it is then in the frame with NaN pose,
  NaN residual and ``tracked = False``. A whole frame is dropped with ``frame_drop_prob`` (its
  frame number is skipped: a gap, as when QTM's real-time stream skips a frame).
* Latency: a frame becomes available at ``t_k + latency_s + U(0, latency_jitter_s)``, never
  before the previous frame (QTM delivers in order).

API: call :meth:`MocapModel.poll` once per physics step with the current state; it returns
the frames that became available up to ``state.t_s`` as ``(available_t_s, MocapFrame)``, in
order. Capture starts at the first capture time not before the first polled state. The load
is a 3D marker (NaN quaternion) unless ``load_is_marker`` is False (then identity). A bare
vehicle (``load.enabled = false``) has no load body: ``roles=mocap_roles(sim_params)``.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from slung_wire.mocap_types import ROLE_LOAD, ROLE_VEHICLE, BodySample, MocapFrame
from app.plumbing.frozen import fast_constructor
from sim.physics.params import MocapParams
from sim.physics.state import SimState

#: BodySample(role, pos_world_m, quat_wxyz, residual_mm, tracked) and MocapFrame(frame_number,
#: capture_time_us, bridge_rx_time_ns, bodies), made 200 times per simulated second
_make_body = fast_constructor(BodySample)
_make_frame = fast_constructor(MocapFrame)
_NAN3 = (math.nan, math.nan, math.nan)
_NAN4 = (math.nan, math.nan, math.nan, math.nan)


def mocap_roles(sim_params) -> tuple[str, ...]:
    """The bodies QTM tracks for a simulated plant: vehicle and load, or the vehicle alone
    for a bare vehicle (``load.enabled = false``)."""
    return (ROLE_VEHICLE, ROLE_LOAD) if sim_params.load.enabled else (ROLE_VEHICLE,)


class MocapModel:
    """QTM-like frames from simulator states (see the module docstring).

    Parameters
    ----------
    params : MocapParams
    seed : int
        Seeds noise, dropouts and latency jitter.
    roles : tuple of str
        Body order in each frame (default: vehicle, load).
    """

    def __init__(self, params: MocapParams | None = None, seed: int = 0, roles=(ROLE_VEHICLE, ROLE_LOAD)):
        self.params = params if params is not None else MocapParams()
        for r in roles:
            if r not in (ROLE_VEHICLE, ROLE_LOAD):
                raise ValueError(f"roles: unknown role {r!r} (known: {ROLE_VEHICLE!r}, {ROLE_LOAD!r})")
        self.roles = tuple(roles)
        self._rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x6D6F6361])
        self._period = 1.0 / self.params.rate_hz
        self._k = 0  # index of the next capture
        self._prev: SimState | None = None
        self._queue: deque[tuple[float, MocapFrame]] = deque()
        self._last_avail = -math.inf
        #: counters: frames captured, frames dropped whole, body losses per role
        self.frames_captured = 0
        self.frames_dropped = 0
        self.body_losses = {r: 0 for r in self.roles}

    def next_capture_t_s(self) -> float:
        return self._k * self._period

    def poll(self, state: SimState, horizon_s: float = 0.0) -> list[tuple[float, MocapFrame]]:
        """Capture every frame due up to ``state.t_s`` and return those available by
        ``state.t_s + horizon_s``.

        ``horizon_s > 0`` is for a real-time consumer that sends each frame at its own
        available time instead of at the physics tick that computed it: with a horizon of one
        tick, every frame that becomes available before the next tick is already in hand
        (capture precedes availability by the latency, which exceeds a tick)."""
        if not (math.isfinite(horizon_s) and horizon_s >= 0.0):
            raise ValueError(f"horizon_s must be finite and >= 0, got {horizon_s!r}")
        t = state.t_s
        if ROLE_LOAD in self.roles and not state.has_load:
            raise ValueError("MocapModel roles include the load but the simulated vehicle has none "
                             "(load.enabled = false): use roles=mocap_roles(sim_params)")
        if self._prev is None:
            # first call: frames start at the first capture time not before this state
            self._k = max(self._k, math.ceil(t / self._period - 1e-9))
        prev = self._prev if self._prev is not None else state
        while self._k * self._period <= t + 1e-12:
            tk = self._k * self._period
            self._capture(tk, prev, state)
            self._k += 1
        self._prev = state
        out = []
        q = self._queue
        while q and q[0][0] <= t + horizon_s + 1e-12:
            out.append(q.popleft())
        return out

    @property
    def pending(self) -> int:
        """Frames captured but not yet available (in flight)."""
        return len(self._queue)

    # ------------------------------------------------------------------------------------------
    def _capture(self, tk: float, a: SimState, b: SimState) -> None:
        # Scalar arithmetic on Python floats, each the same IEEE operation as the numpy array
        # expression it stands for; the dot products stay numpy's (its BLAS rounds them its
        # own way), so the frames are those of the array code bit for bit.
        p = self.params
        rng = self._rng
        self.frames_captured += 1
        # draw every random number for this frame up front: statistics do not depend on roles.
        # The stream is that of one call per number (frame drop, jitter; per role: loss, six
        # noises, residual): random(k) and normal(size=k) give k consecutive draws of it.
        if self.roles:
            u_drop, u_jitter, u_lost0 = rng.random(3).tolist()
        else:
            (u_drop, u_jitter), u_lost0 = rng.random(2).tolist(), math.nan
        drop_frame = u_drop < p.frame_drop_prob
        jitter = u_jitter * p.latency_jitter_s
        span = b.t_s - a.t_s
        s = 0.0 if span <= 0.0 else min(1.0, max(0.0, (tk - a.t_s) / span))
        s1 = 1.0 - s
        sigma = p.pos_noise_m
        bodies = []
        for i, role in enumerate(self.roles):
            lost_draw = u_lost0 if i == 0 else rng.random()
            n0, n1, n2, n3, n4, n5, res_draw = rng.normal(size=7).tolist()  # six noises, the residual's
            if role == ROLE_VEHICLE:
                pa, pb = a.vehicle_pos_m, b.vehicle_pos_m
                prob = p.dropout_prob_vehicle
            else:
                pa, pb = a.load_pos_m, b.load_pos_m
                prob = p.dropout_prob_load
            lost = lost_draw < prob or any(o.role == role and o.t_start_s <= tk < o.t_end_s for o in p.occlusions)
            if lost:
                self.body_losses[role] += 1
                bodies.append(_make_body(role, _NAN3, _NAN4, math.nan, False))
                continue
            # pos = (1 - s) pa + s pb + sigma noise[:3]
            ax, ay, az = pa.tolist()
            bx, by, bz = pb.tolist()
            pos = (s1 * ax + s * bx + sigma * n0, s1 * ay + s * by + sigma * n1, s1 * az + s * bz + sigma * n2)
            if role == ROLE_VEHICLE:
                qa, qb = a.vehicle_quat_wxyz, b.vehicle_quat_wxyz
                aw, ax, ay, az = qa.tolist()
                bw, bx, by, bz = qb.tolist()
                if float(qa.dot(qb)) < 0.0:  # qa @ qb (the same BLAS dot)
                    bw, bx, by, bz = -bw, -bx, -by, -bz
                qt = np.array((s1 * aw + s * bw, s1 * ax + s * bx, s1 * ay + s * by, s1 * az + s * bz))
                r = math.sqrt(float(qt.dot(qt)))
                w, x, y, z = qt.tolist()
                w, x, y, z = w / r, x / r, y / r, z / r
                dw, dx, dy, dz = _small_rotation_floats(p.att_noise_rad, n3, n4, n5)
                # quat_mul(qt, dq), the same expressions
                qw = w * dw - x * dx - y * dy - z * dz
                qx = w * dx + x * dw + y * dz - z * dy
                qy = w * dy - x * dz + y * dw + z * dx
                qz = w * dz + x * dy - y * dx + z * dw
                quat = (-qw, -qx, -qy, -qz) if qw < 0.0 else (qw, qx, qy, qz)
            elif p.load_is_marker:
                quat = _NAN4  # a 3D marker has no orientation
            else:
                quat = (1.0, 0.0, 0.0, 0.0)  # a point-mass load as a rigid body: never rotates
            residual = abs(p.residual_mm * (1.0 + 0.2 * res_draw))
            bodies.append(_make_body(role, pos, quat, residual, True))
        if drop_frame:
            self.frames_dropped += 1
            return
        frame = _make_frame(int(p.first_frame_number + self._k), int(p.clock_offset_us + round(tk * 1e6)), 0,
                            tuple(bodies))
        avail = max(tk + p.latency_s + jitter, self._last_avail)
        self._last_avail = avail
        self._queue.append((avail, frame))


def _small_rotation_floats(scale: float, r0: float, r1: float, r2: float) -> tuple[float, float, float, float]:
    """:func:`_small_rotation` of ``scale * (r0, r1, r2)`` as floats, bit for bit (the norm from
    numpy's dot, as there)."""
    rv = np.array((scale * r0, scale * r1, scale * r2))
    a = math.sqrt(float(rv.dot(rv)))  # np.linalg.norm(rv): sqrt of the same BLAS dot
    if a < 1e-15:
        return 1.0, 0.0, 0.0, 0.0
    x, y, z = rv.tolist()
    h = math.sin(0.5 * a)
    return math.cos(0.5 * a), h * (x / a), h * (y / a), h * (z / a)


def _small_rotation(rv) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of the rotation vector ``rv`` [rad] (axis times angle)."""
    a = float(np.linalg.norm(rv))
    if a < 1e-15:
        return np.array([1.0, 0.0, 0.0, 0.0])
    ax = rv / a
    return np.array([math.cos(0.5 * a), *(math.sin(0.5 * a) * ax)])

