"""The bench vehicle against figures of a real PX4 v1.17 SITL, through the real MAVSDK.

Each figure asserted here is what PX4 itself showed through MAVSDK 4 (the measured values are
in docs/bench.md "The bench vehicle: `slung sim`"), with the tolerance stated at the assertion. The harness
(an in-process ``slung sim`` on free 127.0.0.1 ports, MAVSDK on ``udpin://``) is the one of
``test_px4_mavsdk.py``.
"""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.offboard import AttitudeRate
from mavsdk.plugins.telemetry import FlightMode

from test_px4_mavsdk import _flight_mode_soon, app_link, bench, plugins, take_off

pytestmark = [pytest.mark.realtime, pytest.mark.timeout(90)]


async def _prestream(offboard, thrust: float, span_s: float = 1.0, hz: float = 100.0) -> int:
    """Send zero body rates at ``hz`` for ``span_s`` wall seconds (deadline schedule)."""
    t0 = time.monotonic()
    k = 0
    while True:
        now = time.monotonic()
        if now - t0 >= span_s:
            return k
        await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, thrust))
        k += 1
        await asyncio.sleep(max(0.0, t0 + k / hz - time.monotonic()))


async def _enter_offboard(b, action, tel, mocap, offboard, alt_m: float = 1.5) -> float:
    b.start_vision(mocap)
    await take_off(b, action, tel, alt_m=alt_m)
    hover = b.rt.vehicle.params.get("MPC_THR_HOVER")
    await _prestream(offboard, hover)
    await offboard.start()
    await b.wait_for(lambda: b.commander.nav.name == "OFFBOARD", 1.0, "OFFBOARD")
    return hover


# ---------------------------------------------------------------------------- item 5
async def test_offboard_start_after_a_one_second_prestream_at_100_hz_is_accepted():
    """PX4 v1.17 accepts offboard.start() after 1.0 s of setpoints at 100 Hz."""
    async with app_link() as (b, _, (action, tel, mocap, offboard, _)):
        b.start_vision(mocap)
        await take_off(b, action, tel, alt_m=1.0)
        hover = b.rt.vehicle.params.get("MPC_THR_HOVER")
        sent = await _prestream(offboard, hover, span_s=1.0, hz=100.0)
        assert 70 <= sent <= 101, sent  # 100 Hz on a loaded machine: at least 70 of them
        await offboard.start()  # raises OffboardError(COMMAND_DENIED) if refused
        assert await _flight_mode_soon(tel, FlightMode.OFFBOARD)
        assert not any("Offboard denied" in t for t in b.texts)
        await action.kill()


# ---------------------------------------------------------------------------- item 6
async def test_setpoints_back_during_the_failsafe_return_to_offboard_by_themselves():
    """PX4 v1.17: with COM_OBL_RC_ACT = 4 the vehicle switched OFFBOARD -> LAND after the loss;
    when setpoints came back while the failsafe was active it went back to OFFBOARD by
    itself (no new mode command)."""
    async with bench(gcs=True) as b:
        app_ms, app_sys = await b.connect(b.app_port)
        gcs_ms, gcs_sys = await b.connect(b.gcs_port)
        try:
            action, tel, mocap, offboard, _ = plugins(app_sys)
            gcs_tel, gcs_offboard = TelemetryAsync(gcs_sys), OffboardAsync(gcs_sys)
            await b.collect_status_texts(gcs_tel)
            hover = await _enter_offboard(b, action, tel, mocap, offboard, alt_m=2.0)
            b._vision_stop.set()
            app_ms.destroy()  # the app dies: no more setpoints
            app_ms = None
            await b.text_seen("Offboard lost", 3.0)
            assert await _flight_mode_soon(gcs_tel, FlightMode.LAND)
            assert b.commander.failsafe_active and b.snap.armed and -b.snap.pos_ned_m[2] > 1.0
            # Setpoints come back (from the GCS link): OFFBOARD again, by itself.
            await gcs_offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, hover))
            assert await _flight_mode_soon(gcs_tel, FlightMode.OFFBOARD, 2.0)
            assert not b.commander.failsafe_active and b.snap.armed
        finally:
            if app_ms is not None:
                app_ms.destroy()
            gcs_ms.destroy()


# ---------------------------------------------------------------------------- item 7
async def test_telemetry_rates_on_the_offboard_link_are_px4s():
    """PX4 v1.17 SITL through MAVSDK on the offboard link: attitude (ATTITUDE) ~100 Hz,
    quaternion (ATTITUDE_QUATERNION) ~50 Hz, angular velocity (both) ~150 Hz, position and
    velocity NED ~30 Hz. Tolerance: -25 % / +15 % of the count over 3 s (a loaded 2-core
    machine loses some; a doubled or swapped stream fails)."""
    async with app_link() as (b, _, (_, tel, _, _, _)):
        streams = {
            "attitude_euler": (tel.subscribe_attitude_euler, 100.0),
            "attitude_quaternion": (tel.subscribe_attitude_quaternion, 50.0),
            "attitude_angular_velocity_body": (tel.subscribe_attitude_angular_velocity_body, 150.0),
            "position_velocity_ned": (tel.subscribe_position_velocity_ned, 30.0),
        }
        counts = {k: 0 for k in streams}
        counting = asyncio.Event()

        async def count(name, sub):
            async for _ in sub():
                if counting.is_set():
                    counts[name] += 1

        tasks = [asyncio.create_task(count(k, sub)) for k, (sub, _) in streams.items()]
        try:
            await asyncio.sleep(1.0)  # subscriptions registered, first messages in
            counting.set()
            span = 3.0
            await asyncio.sleep(span)
            counting.clear()
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
        print("telemetry rates through MAVSDK:", {k: round(v / span, 1) for k, v in counts.items()})
        for name, (_, hz) in streams.items():
            assert 0.75 * hz * span <= counts[name] <= 1.15 * hz * span, f"{name}: {counts[name]} in {span} s, PX4 {hz:g} Hz"


# ---------------------------------------------------------------------------- item 8
async def test_land_descends_on_px4s_profile_fast_above_alt1_land_speed_below_alt2():
    """PX4's Land: MPC_Z_V_AUTO_DN (1.5 m/s) above MPC_LAND_ALT1, MPC_LAND_SPEED (0.7 m/s by
    default) below MPC_LAND_ALT2, linear in between. ALT1/ALT2 are lowered to 2.0 / 1.0 m here
    (PX4 defaults 10 / 5 m) so that a lab-height flight crosses all three bands."""
    async with app_link("--px4-param", "MPC_LAND_ALT1=2.0", "--px4-param", "MPC_LAND_ALT2=1.0") as (
        b, _, (action, tel, mocap, _, param)
    ):
        assert await param.get_param_float("MPC_LAND_SPEED") == pytest.approx(0.7)
        assert await param.get_param_float("MPC_Z_V_AUTO_DN") == pytest.approx(1.5)
        b.start_vision(mocap)
        await take_off(b, action, tel, alt_m=4.0)
        home = b.commander._home_z_ned
        samples = []

        def landed():
            s = b.snap
            samples.append((home - float(s.pos_ned_m[2]), float(s.vel_ned_m_s[2])))
            return not s.armed

        await action.land()
        await b.wait_for(landed, 25.0, "landing and disarm", period_s=0.01)
        h = np.array([x[0] for x in samples])
        vz = np.array([x[1] for x in samples])
        high = vz[(h > 2.3) & (h < 3.2)]  # above ALT1 (after the 1 s acceleration from hover)
        low = vz[(h > 0.35) & (h < 0.8)]  # below ALT2, before ground effect of the legs
        assert high.size > 5 and low.size > 5
        print(f"land: {np.median(high):.3f} m/s above ALT1, {np.median(low):.3f} m/s below ALT2, max {vz.max():.3f}")
        # +/- 0.1 m/s: the velocity loop's tracking error (1.53 and 0.71 m/s seen)
        assert float(np.median(high)) == pytest.approx(1.5, abs=0.1)
        assert float(np.median(low)) == pytest.approx(0.7, abs=0.1)
        assert float(vz.max()) < 1.5 * 1.2  # peaks (1.66 m/s seen, flying on the EKF2 model) stay within 20 %
        await b.text_seen("Disarmed by landing", 2.0)


# ---------------------------------------------------------------------------- item 9
async def _step_response(b, offboard, hover: float, axis: int, rate_deg_s: float, span_s: float) -> float:
    """Angle [deg] turned about FRD ``axis`` by a ``rate_deg_s`` body-rate command held for
    ``span_s`` of simulated time, from the instant the vehicle applied it (truth, Euler z-y-x)."""
    cmd = [0.0, 0.0, 0.0]
    cmd[axis] = rate_deg_s
    history = []
    t_applied = None

    await offboard.set_attitude_rate(AttitudeRate(*cmd, hover))
    t_end = time.monotonic() + span_s + 3.0
    while time.monotonic() < t_end:
        s = b.snap
        history.append((s.t_s, s.truth_euler_rad[axis]))
        a = s.applied_target
        if t_applied is None and a is not None and abs(a.rate_frd_rad_s[axis] - math.radians(rate_deg_s)) < 1e-6:
            t_applied = a.t_s
        if t_applied is not None and s.t_s >= t_applied + span_s:
            break
        await asyncio.sleep(0.002)
    await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, hover))
    assert t_applied is not None and history[-1][0] >= t_applied + span_s, "step not applied in time"
    t = np.array([x[0] for x in history])
    ang = np.unwrap(np.array([x[1] for x in history]))
    return math.degrees(float(np.interp(t_applied + span_s, t, ang) - np.interp(t_applied, t, ang)))


async def test_body_rate_step_responses_match_px4():
    """PX4 v1.17 SITL (SIH quad, default rate gains): +45 deg/s yaw rate for 1 s turned it
    26 deg; +20 deg/s roll for 0.5 s 9 deg. Tolerances: yaw +/- 3 deg, roll +/- 1.5 deg (the
    bench flies an IRIS-class plant, not SIH's; each was 40 and 9 before the yaw authority
    fix). PX4's pitch figure (6.5 deg) is not reproduced: SIH's quad is symmetric in roll and
    pitch (SIH_IXX = SIH_IYY, SIH_L_ROLL = SIH_L_PITCH) and so is the bench, so pitch is held
    to roll's response within 1 deg instead."""
    async with app_link() as (b, _, (action, tel, mocap, offboard, _)):
        hover = await _enter_offboard(b, action, tel, mocap, offboard, alt_m=2.0)
        await asyncio.sleep(0.5)
        yaw = await _step_response(b, offboard, hover, 2, 45.0, 1.0)
        await asyncio.sleep(0.8)
        roll = await _step_response(b, offboard, hover, 0, 20.0, 0.5)
        await offboard.set_attitude_rate(AttitudeRate(-20.0, 0.0, 0.0, hover))
        await asyncio.sleep(0.45)
        await offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, hover))
        await asyncio.sleep(0.8)
        pitch = await _step_response(b, offboard, hover, 1, 20.0, 0.5)
        await offboard.set_attitude_rate(AttitudeRate(0.0, -20.0, 0.0, hover))
        await asyncio.sleep(0.45)
        await action.kill()
        print(f"step responses: yaw {yaw:.1f} deg (PX4 26), roll {roll:.1f} deg (PX4 9), pitch {pitch:.1f} deg (PX4 6.5)")
        assert yaw == pytest.approx(26.0, abs=3.0), f"yaw {yaw:.1f} deg"
        assert roll == pytest.approx(9.0, abs=1.5), f"roll {roll:.1f} deg"
        assert pitch == pytest.approx(roll, abs=1.0), f"pitch {pitch:.1f} deg, roll {roll:.1f} deg"


# ---------------------------------------------------------------------------- item 10
async def _odometry_vs_truth(b, tel, span_s: float):
    """(time [s], MAVSDK odometry position NED, truth position NED at the odometry's time,
    truth velocity NED) over ``span_s``; the truth is interpolated in the snapshots."""
    truth = []
    odo = []
    done = asyncio.Event()

    async def poll():
        while not done.is_set():
            s = b.snap
            if not truth or s.t_s > truth[-1][0]:
                truth.append((s.t_s, np.asarray(s.truth.pos_ned_m), np.asarray(s.truth.vel_ned_m_s)))
            await asyncio.sleep(0.002)

    async def listen():
        async for o in tel.subscribe_odometry():
            odo.append((o.time_usec * 1e-6, np.array([o.position_body.x_m, o.position_body.y_m, o.position_body.z_m])))

    tasks = [asyncio.create_task(poll()), asyncio.create_task(listen())]
    await asyncio.sleep(span_s)
    done.set()
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    tt = np.array([x[0] for x in truth])
    tp = np.array([x[1] for x in truth])
    tv = np.array([x[2] for x in truth])
    rows = [(t, p) for t, p in odo if tt[0] <= t <= tt[-1]]
    t = np.array([r[0] for r in rows])
    p = np.array([r[1] for r in rows])
    p_true = np.column_stack([np.interp(t, tt, tp[:, k]) for k in range(3)])
    v_true = np.column_stack([np.interp(t, tt, tv[:, k]) for k in range(3)])
    return t, p, p_true, v_true


async def test_telemetry_is_an_ekf2_vision_fusion_model_by_default_and_truth_on_request():
    """Default: what MAVSDK receives is the EKF2 model (sim.px4.ekf_model defaults: 10 ms of
    vision age, 1 mm position error): in a climb at ~1 m/s the reported height lags the truth
    by about v * 10 ms, in hover it scatters by about 1 mm. With --telemetry truth it is the
    truth to float32 resolution."""
    from sim.px4.ekf_model import EkfModelParams

    model = EkfModelParams()
    async with app_link() as (b, _, (action, tel, mocap, _, _)):
        assert b.rt.vehicle.estimator is not None
        b.start_vision(mocap)
        await b.wait_for(lambda: b.snap.vision_ok, 3.0, "vision fused")
        await action.set_takeoff_altitude(3.0)
        await action.arm()
        await action.takeoff()
        await b.wait_for(lambda: b.snap.truth.vel_ned_m_s[2] < -0.8, 5.0, "climbing")
        t, p, p_true, v_true = await _odometry_vs_truth(b, tel, 1.0)
        climbing = v_true[:, 2] < -0.8
        assert climbing.sum() >= 15
        err_z = p[climbing, 2] - p_true[climbing, 2]
        lag_s = float(np.mean(-err_z / v_true[climbing, 2]))  # z_est = z(t - lag) -> err = -vz lag
        print(f"ekf model: apparent lag {lag_s * 1e3:.1f} ms in a {-np.mean(v_true[climbing, 2]):.2f} m/s climb")
        # +/- 4 ms: 1 mm of position error on a 1 m/s climb is 1 ms of apparent lag
        assert lag_s == pytest.approx(model.delay_s, abs=0.004), lag_s
        await b.wait_for(lambda: b.commander.nav.name == "HOLD", 10.0, "takeoff done")
        await asyncio.sleep(1.0)
        t, p, p_true, v_true = await _odometry_vs_truth(b, tel, 1.5)
        err = p - p_true
        assert np.all(np.abs(v_true) < 0.2)
        rms = float(np.sqrt(np.mean(err**2)))
        print(f"ekf model: hover position error rms {rms * 1e3:.2f} mm")
        # the Gauss-Markov error (tau 0.25 s) over 1.5 s: a few independent draws, so a wide band
        assert 0.1 * model.pos_sigma_m < rms < 4.0 * model.pos_sigma_m, rms
        await action.kill()

    async with app_link("--telemetry", "truth") as (b, _, (_, tel, _, _, _)):
        assert b.rt.vehicle.estimator is None
        t, p, p_true, _ = await _odometry_vs_truth(b, tel, 1.0)
        assert len(t) >= 15
        np.testing.assert_allclose(p, p_true, atol=1e-6)
