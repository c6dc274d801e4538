"""Another program streaming offboard setpoints to the vehicle: how PX4 shows it over MAVLink,
and the pre-flight's verdict (pure: no I/O, no clock; the runtime records what it heard).

Facts from PX4's source (main after v1.17.0-beta1):

* ``MavlinkReceiver::handle_message_set_attitude_target``: a SET_ATTITUDE_TARGET for this
  vehicle (target system / component or 0) from *any* source publishes
  ``offboard_control_mode`` (the offboard signal: ``OffboardChecks`` finds it younger than
  COM_OF_LOSS_T) in every mode, armed or not; its attitude (``vehicle_attitude_setpoint``)
  and body rates (``vehicle_rates_setpoint``) are published only while ``nav_state`` is
  OFFBOARD, armed or not. PX4 does not record who sent them.
* ``streams/ATTITUDE_TARGET.hpp`` sends ATTITUDE_TARGET only when one of those topics was
  published since the last message (``_att_sp_sub.update`` / ``_att_rates_sp_sub.updated``):
  body rates from the newest rate setpoint, quaternion and thrust from the newest attitude
  setpoint, ``type_mask`` left 0. ``streams/POSITION_TARGET_LOCAL_NED.hpp`` likewise sends
  only on a new ``vehicle_local_position_setpoint`` (the position controller's, which runs in
  OFFBOARD only for position / velocity / acceleration setpoints). On an onboard link both are
  streamed at 10 Hz, on a normal link at 2 and 1.5 Hz (``configure_streams_to_default``).
* In OFFBOARD with body-rate setpoints (``control_mode.cpp``: rates only, attitude control
  off) nothing else publishes a rate or attitude setpoint: a PX4 left in OFFBOARD by the last
  flight, disarmed, with no stream, sends no ATTITUDE_TARGET at all.
* Another link's messages reach this link only with MAVLink forwarding (``MAV_x_FORWARD``), a
  message addressed to PX4 itself is never forwarded (``Mavlink::forward_message``), and
  heartbeats only with ``MAV_HB_FORW_EN``: the sender's system id is usually not visible.

So before the app streams anything, PX4 in OFFBOARD echoing setpoints (ATTITUDE_TARGET /
POSITION_TARGET_LOCAL_NED arriving) means another program streams them
(:func:`foreign_before_stream`). A PX4 in another mode shows nothing until the app has put it
in OFFBOARD with its own idle stream; from then on the echoed body rates must be the app's
(zero), else someone else's setpoints are interleaved with the app's
(:func:`foreign_after_stream`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

ATTITUDE_TARGET = "ATTITUDE_TARGET"
POSITION_TARGET_LOCAL_NED = "POSITION_TARGET_LOCAL_NED"
#: The fewest echoes that make a stream (one stale echo right after a mode change is not one).
MIN_ECHOES = 2
#: An echoed body rate differing from the app's own by more than this [rad/s] is not the app's
#: (float32 on the wire carries the app's values to 1e-7).
RATE_TOL_RAD_S = 1e-3
#: SET_ATTITUDE_TARGET type_mask of MAVSDK's ``set_attitude_rate`` (attitude ignored): what a
#: bench vehicle echoes of the app's setpoints; PX4 echoes 0 whatever was sent.
APP_TYPE_MASK = 128
#: The periods [s] of the app's idle setpoints while the echoes are watched, drawn at random
#: within this range. PX4 echoes only the newest setpoint at each tick of its ATTITUDE_TARGET
#: stream, so another program's setpoint followed within one tick (4 ms at the watch rate) by the
#: app's is never echoed. MAVSDK's own repeat of the idle setpoint is a fixed 20 Hz: a stream
#: locked to that phase hides behind it for as long as the two clocks stay together. A random
#: period puts the app's setpoints at a new phase every time, and staying below MAVSDK's 50 ms
#: keeps its fixed repeat from firing (``set_attitude_rate`` re-schedules it).
IDLE_PERIOD_S = (0.020, 0.045)


def idle_periods(rng, n: int) -> list[float]:
    """``n`` idle-setpoint periods [s], uniform in :data:`IDLE_PERIOD_S`, from ``rng``
    (a :class:`random.Random`)."""
    lo, hi = IDLE_PERIOD_S
    return [rng.uniform(lo, hi) for _ in range(int(n))]


@dataclass(frozen=True, slots=True)
class Echo:
    """One setpoint echo heard from the autopilot: when [s, the app's clock], which message,
    the vehicle's flight mode and armed state then, the body rates [rad/s] and type_mask
    (ATTITUDE_TARGET; NaN / 0 otherwise)."""

    t_s: float
    message: str
    mode: str
    armed: bool
    rates_rad_s: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    type_mask: int = 0


@dataclass(frozen=True, slots=True)
class OtherSystem:
    """A MAVLink system on the app's link besides the autopilot (a forwarded ground station,
    a program on the same network): its system id and component ids."""

    sysid: int
    compids: tuple[int, ...] = ()

    def describe(self) -> str:
        c = ", ".join(str(x) for x in self.compids)
        return f"system id {self.sysid}" + (f" component{'s' if len(self.compids) > 1 else ''} {c}" if c else "")


def source_text(others) -> str:
    """Who the other sender may be, from what the link sees."""
    others = list(others or ())
    if others:
        return ("on this link besides the autopilot: MAVLink " + "; ".join(o.describe() for o in others)
                + " (the likely source)")
    return ("its MAVLink system id is not visible on this link (PX4 does not forward setpoints sent to it, and "
            "forwards heartbeats only with MAV_HB_FORW_EN): look for a ground station, companion-computer program or "
            "MAVLink-router client streaming SET_ATTITUDE_TARGET or SET_POSITION_TARGET_* to this vehicle")


def _count(echoes) -> str:
    n_att = sum(1 for e in echoes if e.message == ATTITUDE_TARGET)
    n_pos = len(echoes) - n_att
    parts = ([f"{n_att} ATTITUDE_TARGET"] if n_att else []) + ([f"{n_pos} POSITION_TARGET_LOCAL_NED"] if n_pos else [])
    return " and ".join(parts)


def foreign_before_stream(echoes, t0_s: float, t1_s: float, others=()) -> str | None:
    """The reason to refuse when, between ``t0_s`` and ``t1_s`` (before the app sent any
    setpoint), PX4 echoed setpoints while in OFFBOARD; None otherwise."""
    seen = [e for e in echoes if t0_s <= e.t_s <= t1_s and e.mode == "OFFBOARD"]
    if len(seen) < MIN_ECHOES:
        return None
    armed = any(e.armed for e in seen)
    return (f"another program is streaming offboard setpoints to the vehicle: PX4 is in OFFBOARD "
            f"({'armed' if armed else 'disarmed'}) and echoed {_count(seen)} setpoints in {t1_s - t0_s:.1f} s before "
            f"this app sent any; {source_text(others)}. slung fly sent the vehicle no setpoint and no command: stop "
            "that program, then run slung fly again")


def foreign_after_stream(echoes, t0_s: float, t1_s: float, app_rates_rad_s=(0.0, 0.0, 0.0), others=()) -> str | None:
    """The reason to refuse when, between ``t0_s`` and ``t1_s`` (PX4 in OFFBOARD on the app's
    own idle stream of body rates ``app_rates_rad_s``), PX4 echoed setpoints that are not the
    app's: other body rates, an attitude setpoint's type_mask, or a position setpoint; None otherwise."""
    seen = [e for e in echoes if t0_s <= e.t_s <= t1_s and e.mode == "OFFBOARD"]
    odd = []
    for e in seen:
        if e.message != ATTITUDE_TARGET:
            odd.append(e)
            continue
        r = e.rates_rad_s
        if e.type_mask not in (0, APP_TYPE_MASK) or not all(
                math.isfinite(a) and abs(a - b) <= RATE_TOL_RAD_S for a, b in zip(r, app_rates_rad_s, strict=False)):
            odd.append(e)
    if len(odd) < MIN_ECHOES:
        return None
    worst = max((e for e in odd if e.message == ATTITUDE_TARGET),
                key=lambda e: max(abs(a - b) if math.isfinite(a) else math.inf for a, b in zip(e.rates_rad_s, app_rates_rad_s, strict=False)),
                default=None)
    shown = ("" if worst is None else
             f", e.g. body rates ({', '.join(f'{a:.3f}' for a in worst.rates_rad_s)}) rad/s, type_mask {worst.type_mask}")
    app = ", ".join(f"{a:g}" for a in app_rates_rad_s)
    return (f"another program is streaming offboard setpoints to the vehicle: in OFFBOARD PX4 echoed {len(odd)} of "
            f"{len(seen)} setpoints in {t1_s - t0_s:.1f} s that this app did not send{shown} (this app streams only its "
            f"idle setpoint, body rates ({app}) rad/s); {source_text(others)}. Nothing was armed (the app sent only its "
            "idle setpoint stream and the OFFBOARD request): stop that program, then run slung fly again")
