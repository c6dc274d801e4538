"""Never zero thrust to an armed vehicle in the air; missions that cannot start are refused
with their reasons (and an airborne vehicle is held, then landed); each integrator steps once
per tick across every phase change; the non-finite fallback is a level hold thrust."""

import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from app.core.flight import FlightComputer, VehicleStatus
from app.core.mission import mission_from_dict
from app.core.params import G_M_S2
from slung_wire.mocap_types import BodySample, MocapFrame
from app.core.phases import SLUNG_PHASES, Action, Phase
from app.core.thrust_model import thrust_norm
from sim.scenarios.runner import run_scenario
from sim.scenarios.loader import SCENARIO_DIR, builtin_names, load_scenario, scenario_from_dict

REPO = Path(__file__).resolve().parents[1]
AIR = VehicleStatus(armed=True, landed=False)
FAST_CIRCLE = {"kind": "circle", "center_m": [0.0, 0.0, 1.5], "radius_m": 1.0, "rev_per_s": 0.6, "duration_s": 10.0}


def _frame(k, t, P, p):
    return MocapFrame(k, int(round(t * 1e6)), 0, (BodySample("vehicle", tuple(P), (1.0, 0.0, 0.0, 0.0), tracked=True),
                                                  BodySample("load", tuple(p), tracked=True)))


# ---- 3. no zero thrust in the air -----------------------------------------------------------

@pytest.mark.parametrize("name", [n for n in builtin_names() if load_scenario(n).initial == "hanging"])
def test_no_zero_thrust_while_airborne_in_preflight(name):
    sc = load_scenario(name)
    res = run_scenario(sc, duration_s=0.6, keep_commands=True)
    pre = [c for c in res.commands if c.phase == Phase.PREFLIGHT]
    assert pre, "the run starts in PREFLIGHT"
    # at least the hold thrust of the vehicle alone (the hover throttle is about 0.5)
    lowest = min(c.thrust_norm for c in res.commands)
    assert lowest > 0.3, (name, lowest)
    assert not res.summary["crash"]
    # PREFLIGHT holds level at the hold thrust until the pose is tracked: no rate demand
    first = pre[0]
    assert first.telemetry["controller"] == "level-hold"


def _infeasible_hanging():
    data = tomllib.loads((SCENARIO_DIR / "hover.toml").read_text())
    data["mission"]["reference"] = dict(FAST_CIRCLE)
    return data


def test_infeasible_mission_with_a_hanging_start_is_held_then_landed_never_dropped():
    sc = scenario_from_dict(_infeasible_hanging(), "hover-fast-circle")
    res = run_scenario(sc, duration_s=25.0, keep_commands=True, record=True)
    s = res.summary
    names = [p["phase"] for p in s["phases"]]
    assert names == ["preflight", "failsafe_land", "done"], names
    assert "mission refused in the air" in s["failsafe"] and "tilt" in s["failsafe"]
    assert s["preflight_failures"] and not s["crash"]
    # held in PREFLIGHT: the load stays near its start height until the refusal (5 s)
    t, load_z = res.log["t"], res.log["load"][:, 2]
    assert np.all(np.abs(load_z[t < 5.0] - 1.5) < 0.1)
    # never a zero thrust while the vehicle is in the air; disarmed after landing
    airborne = res.log["vehicle"][:, 2] > sc.sim.vehicle.leg_height_m + 0.02
    thr = np.array([c.thrust_norm for c in res.commands])
    assert np.all(thr[airborne[: len(thr)]] > 0.2)
    assert res.commands[-1].phase == Phase.DONE and any(c.action == Action.DISARM for c in res.commands)


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(v)


def _write_toml(data: dict, path: Path) -> None:
    lines = []

    def table(prefix, d):
        scalars = {k: v for k, v in d.items() if not isinstance(v, dict)}
        subs = {k: v for k, v in d.items() if isinstance(v, dict)}
        if scalars:
            lines.append(f"[{prefix}]")
            lines.extend(f"{k} = {_toml_value(v)}" for k, v in scalars.items())
        for k, v in subs.items():
            table(f"{prefix}.{k}" if prefix else k, v)

    for k, v in data.items():
        table(k, v)
    path.write_text("\n".join(lines) + "\n")


def test_slung_simulate_prints_the_refusal_reasons(tmp_path):
    path = tmp_path / "fast.toml"
    data = _infeasible_hanging()
    data["scenario"]["duration_s"] = 20.0
    _write_toml(data, path)
    assert tomllib.loads(path.read_text())["mission"]["reference"]["rev_per_s"] == 0.6
    p = subprocess.run([sys.executable, "-m", "app.cli", "simulate", str(path)], cwd=REPO, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 1, p.stderr
    out = p.stdout
    assert "mission refused: reference infeasible" in out and "tilt" in out, out
    assert "failsafe: None" not in out
    assert "failsafe: mission refused in the air" in out, out
    assert "crash" not in out.split("completed")[-1].split("\n")[0], out


def test_floor_mission_with_the_vehicle_already_flying_is_held_and_landed():
    m = mission_from_dict({"start": "floor", "reference": {"kind": "hold", "position_m": [0.0, 0.0, 1.0], "duration_s": 5.0}})
    fc = FlightComputer(m)
    cmds = []
    for k in range(100):
        t = k * 0.005
        cmds.append(fc.step(t, [_frame(k, t, (0.0, 0.0, 1.5), (0.0, 0.0, 1.0))], AIR))
    assert all(c.thrust_norm > 0.2 for c in cmds)
    assert cmds[-1].phase == Phase.FAILSAFE_LAND and "already flying" in fc.machine.failsafe
    assert Phase.REFUSED not in {c.phase for c in cmds}


def test_vehicle_starting_50_m_outside_the_geofence_is_refused_in_preflight():
    sc = load_scenario("liftoff", {"scenario": {"vehicle_start_m": [50.0, 0.0], "load_start_m": [50.3, 0.0, 0.0]}})
    res = run_scenario(sc, duration_s=8.0, keep_commands=True)
    s = res.summary
    assert s["final_phase"] == "refused" and "geofence" in s["failsafe"], s["failsafe"]
    assert "50.0" in s["failsafe"]
    assert all(c.action != Action.ARM for c in res.commands)
    assert all(c.thrust_norm == 0.0 for c in res.commands)


# ---- 7. integrators once per tick, real fallback ------------------------------------------

def _b_equiv(c, M, ki_z, m_cfg):
    """The thrust correction the flight code has learned [N]: b_hat in the slung-load
    phases, -M k_i I_z of the vehicle cascade otherwise (the hand-over maps one onto the other)."""
    # against the configured model: both controllers fly the identified load mass from the
    # hand-over on, so their corrections are relative to that mass
    m_id = c.telemetry["load_mass_id_kg"]
    shift = G_M_S2 * (m_id - m_cfg) if np.isfinite(m_id) else 0.0
    if c.phase in SLUNG_PHASES:
        return c.telemetry["b_hat_n"] - shift
    return -M * ki_z * float(c.telemetry["vehicle_integral_m_s"][2]) - shift


def _force_integral_one_step(prev, cur, k_f, dt=0.004) -> bool:
    """The force integral's step on ``cur`` is exactly one integration step, -k_F dt e_xy with
    the tick's load error, or none (frozen): a double integration is neither."""
    t = cur.telemetry
    if t.get("load_ref_m") is None:
        return False
    e = np.asarray(t["load_pos_est_m"], float) - np.asarray(t["load_ref_m"], float)
    d = np.asarray(t["force_integral_n"], float) - np.asarray(prev.telemetry["force_integral_n"], float)
    one = -k_f * dt * e[:2]
    return bool(np.allclose(d[:2], one, rtol=1e-6, atol=1e-15) or np.allclose(d, 0.0, atol=1e-15))


def _check_once_per_tick(x, k, what, trans):
    d = np.abs(np.diff(x[k - 2:k + 2], axis=0))
    d = d if d.ndim == 1 else np.linalg.norm(d, axis=1)
    # d[1] is the transition tick's step; a double integration would be twice its neighbours
    assert d[1] <= 1.5 * max(d[0], d[2]) + 1e-12, (what, trans, d)


@pytest.mark.parametrize("name, kw", [("liftoff", {}), ("paper-circle", {"abort_at_s": 8.0, "duration_s": 20.0})])
def test_integrators_advance_once_per_tick_across_every_transition(name, kw):
    sc = load_scenario(name, {"mission": {"reference": {"duration_s": 8.0}}} if name == "paper-circle" else None)
    res = run_scenario(sc, keep_commands=True, **kw)
    cmds = res.commands
    fc_cfg = FlightComputer(sc.mission).config
    M, ki_z = sc.flight.vehicle_mass_kg, fc_cfg.vehicle_gains.ki_z
    b = np.array([c.telemetry["b_hat_n"] for c in cmds])
    vi = np.array([c.telemetry["vehicle_integral_m_s"] for c in cmds])
    fi = np.array([c.telemetry["force_integral_n"] for c in cmds])
    be = np.array([_b_equiv(c, M, ki_z, sc.flight.load_mass_kg) for c in cmds])
    seen = set()
    for k in range(3, len(cmds) - 3):
        a, z = cmds[k - 1].phase, cmds[k].phase
        if a == z:
            continue
        trans = f"{a.value}->{z.value}"
        seen.add(trans)
        if a in SLUNG_PHASES and z in SLUNG_PHASES:
            _check_once_per_tick(b, k, "b_hat", trans)
            if not _force_integral_one_step(cmds[k - 1], cmds[k], fc_cfg.load_force_integral_n_m_s):
                _check_once_per_tick(fi, k, "force integral", trans)
        if a not in SLUNG_PHASES and z not in SLUNG_PHASES and a != Phase.PREFLIGHT:
            _check_once_per_tick(vi, k, "vehicle integral", trans)
        # continuity of the learned thrust correction through the hand-back and the other
        # transitions; at the hand-over b_hat starts from the thrust measured with the load
        # hanging in SETTLE, which on these nominal vehicles is within 0.1 N of what the
        # cascade's integral had learnt
        step = abs(be[k] - be[k - 1])
        if trans == "settle->handover":
            assert step <= 0.1, (trans, step)
        else:
            assert step <= 2.0 * max(abs(be[k - 1] - be[k - 2]), abs(be[k + 1] - be[k])) + 2e-4, (trans, step)
    expected = {"liftoff": {"takeoff->liftoff", "liftoff->settle", "settle->handover", "handover->track",
                            "track->setdown", "setdown->release", "release->aside", "aside->land"},
                "paper-circle": {"settle->handover", "handover->track", "track->failsafe_land"}}[name]
    assert expected <= seen, seen


def _settled_fc():
    m = mission_from_dict({"start": "hanging", "reference": {"kind": "hold", "position_m": [0.0, 0.0, 1.5], "duration_s": 10.0}})
    fc = FlightComputer(m)
    for k in range(60):
        t = k * 0.005
        fc.step(t, [_frame(k, t, (0, 0, 2.0), (0, 0, 1.5))], AIR)
    assert fc.machine.phase == Phase.SETTLE
    return fc


def test_non_finite_autopilot_attitude_falls_back_to_the_mocap_attitude():
    fc = _settled_fc()
    bad = VehicleStatus(armed=True, landed=False, attitude_quat_wxyz=(math.nan, 0.0, 0.0, 0.0))
    good = _settled_fc()
    for k in range(60, 80):
        t = k * 0.005
        c = fc.step(t, [_frame(k, t, (0, 0, 2.0), (0, 0, 1.5))], bad)
        c_ref = good.step(t, [_frame(k, t, (0, 0, 2.0), (0, 0, 1.5))], VehicleStatus(True, False, (1.0, 0.0, 0.0, 0.0)))
        # the mocap attitude here is the identity: the same command as with a good attitude
        np.testing.assert_allclose(c.rate_sp_frd_rad_s, c_ref.rate_sp_frd_rad_s, atol=1e-12)
        assert c.thrust_norm == pytest.approx(c_ref.thrust_norm, abs=1e-12)
    assert fc.machine.failsafe is None


def test_non_finite_setpoint_is_replaced_by_a_level_hold_thrust(monkeypatch):
    import app.core.flight as flight_mod

    fc = _settled_fc()
    orig = flight_mod.attitude_setpoint

    def nan_attitude(*a, **k):  # an attitude layer that returns NaN rates
        return orig(*a, **k)._replace(rate_sp_frd_rad_s=np.full(3, np.nan))

    monkeypatch.setattr(flight_mod, "attitude_setpoint", nan_attitude)
    t = 60 * 0.005
    cmd = fc.step(t, [_frame(60, t, (0, 0, 2.0), (0, 0, 1.5))], AIR)
    s = fc.config.system
    hold = thrust_norm(s.hover_thrust_n, fc.config.thrust_model)  # (M + m) g: the load hangs
    assert hold > 0.3
    assert np.all(cmd.rate_sp_frd_rad_s == 0.0) and cmd.thrust_norm == pytest.approx(hold, abs=1e-12)
    assert cmd.telemetry["controller"] == "fallback"
    # the machine fails safe on the next tick, still never at zero thrust
    cmd = fc.step(t + 0.005, [_frame(61, t + 0.005, (0, 0, 2.0), (0, 0, 1.5))], AIR)
    assert cmd.phase == Phase.FAILSAFE_LAND and "numerical failure" in fc.machine.failsafe
    assert cmd.thrust_norm == pytest.approx(hold, abs=1e-12)
