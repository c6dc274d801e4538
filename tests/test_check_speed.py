"""The mission checks on arrays (app.core.reference_grid) compute exactly what the checks did
sample by sample: the same values bit for bit, the same worst cases at the same times, the
same reasons. No timing here: `slung benchmark check` prints the wall time."""

from __future__ import annotations

import math
import random
from pathlib import Path

import numpy as np
import pytest

from app.core import reference_grid as rg
from app.core.envelope import tightened_limits
from app.core.feasibility import check_feasibility, equilibrium, law_box_extremes
from app.core.mission import Figure8Ref, LegsRef, check_mission_geometry, mission_from_dict
from app.core.flight_config import FLIGHT_GAINS
from app.core.params import SystemParams, VehicleLimits
from app.core.reference import CircleReference, HoldReference, WaypointReference, sample_times

REPO = Path(__file__).resolve().parents[1]
SYSTEM = SystemParams()


def waypoint_refs():
    rng = random.Random(7)
    pts = [[rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(0.8, 1.6)] for _ in range(9)]
    pts[4] = list(pts[3])  # a leg of length 0
    yield WaypointReference(pts, 0.4, 0.5, 0.0)
    yield WaypointReference(pts, 0.3, 0.4, 0.7)
    yield WaypointReference(pts, 0.3, 0.4, 0.25, leg_speeds_m_s=[rng.uniform(0.05, 0.5) for _ in range(8)])
    yield WaypointReference([[0.0, 0.0, 1.0]], 0.4, 0.5, 1.0)  # one point: no legs
    yield WaypointReference([[0.0, 0.0, 1.0], [1.5, -0.2, 1.1]], 2.0, 3.0, 1.0)


def times_for(ref, dt=0.02):
    end = ref.duration_s if math.isfinite(getattr(ref, "duration_s", math.inf)) else 25.0
    ts = [-0.5, 0.0] + [i * dt for i in range(1, int(end / dt) + 60)] + [end, end + 3.0]
    legs = getattr(ref, "leg_times_s", [])
    ts += [t0 for t0, _ in legs] + [t0 + d for t0, d in legs]  # exactly at the joints
    return ts


def per_sample(ref, ts) -> np.ndarray:
    return np.array([ref.sample(float(t)).floats() for t in ts], dtype=float).reshape(-1, 15)


def grid_array(g) -> np.ndarray:
    return np.hstack([g.pos, g.vel, g.acc, g.jerk, g.snap])


@pytest.mark.parametrize("ref", list(waypoint_refs()), ids=lambda r: f"{len(r.points_m)}pts-stop{r.stop_s:g}-{'legs' if len(set(r.leg_speeds_m_s)) > 1 else 'v'}")
def test_a_waypoint_plan_on_a_grid_is_its_samples_bit_for_bit(ref):
    ts = times_for(ref)
    got = grid_array(rg.sample_grid(ref, ts))
    want = per_sample(ref, ts)
    assert got.tobytes() == want.tobytes()  # every bit, the sign of zero included


def test_other_references_are_sampled_one_by_one_and_kept():
    legs = LegsRef([(CircleReference((0, 0, 1), 0.5, 8.0), 8.0, 0.0),
                    (Figure8Ref((0, 0, 1.2), 0.4, 0.2, 10.0), 10.0, 2.0)])
    for ref in (CircleReference((0.1, 0, 1.0), 0.6, 9.0, 0.3, clockwise=True), legs, HoldReference((0, 0, 1.5))):
        ts = times_for(ref)
        g = rg.sample_grid(ref, ts)
        assert grid_array(g).tobytes() == per_sample(ref, ts).tobytes()
        assert rg.sample_grid(ref, list(ts)) is g  # the same grid again: not sampled twice


def test_the_equilibrium_on_arrays_is_the_per_sample_one():
    refs = list(waypoint_refs())[:3] + [CircleReference((0, 0, 1), 0.7, 4.0), Figure8Ref((0, 0, 1), 0.5, 0.3, 6.0)]
    for ref in refs:
        ts = [t for t in times_for(ref) if t > 0]
        g = rg.sample_grid(ref, ts)
        eq = rg.equilibrium_grid(g.acc, g.jerk, g.snap, SYSTEM)
        for k, t in enumerate(ts):
            e = equilibrium(ref.sample(t), SYSTEM)
            got = (eq.tension_input[k], eq.thrust_n[k], eq.tilt_rad[k], eq.cable_rate_ratio[k])
            want = (e.tension_input, e.thrust_n, e.tilt_rad, e.cable_rate_ratio)
            assert np.array(got).tobytes() == np.array(want, dtype=float).tobytes(), (ref, t, got, want)


class _Odd:
    """A reference that is not finite for a while and falls faster than g for a while."""

    duration_s = 6.0

    def __init__(self):
        self.base = CircleReference((0, 0, 1), 0.5, 3.0)

    def sample(self, t):
        from app.core.reference import RefSample

        f = list(self.base.sample(t).floats())
        if 2.0 <= t < 2.5:
            f[9] = math.nan
        if 4.0 <= t < 4.3:
            f[8] = -12.0
        return RefSample.from_floats(tuple(f))


def worst_per_sample(reference, ts, system, limits=None, gains=None) -> dict:
    """The per-sample loop of check_feasibility as it was: the specification of feasibility_worst."""
    grav = system.gravity_m_s2
    worst: dict = {}

    def track(name, value, t, high):
        w = worst.get(name)
        if w is None or (value > w[0] if high else value < w[0]) or (math.isnan(value) and not math.isnan(w[0])):
            worst[name] = [value, t]

    for t in ts:
        s = reference.sample(t)
        derivs = np.concatenate([np.asarray(s.acc_m_s2, float), np.asarray(s.jerk_m_s3, float),
                                 np.asarray(s.snap_m_s4, float)])
        track("bounded_derivatives", 0.0 if np.all(np.isfinite(derivs)) else math.inf, t, True)
        if not np.all(np.isfinite(derivs)):
            continue
        track("vertical_acceleration", grav + float(s.acc_m_s2[2]), t, False)
        if grav + float(s.acc_m_s2[2]) <= 0.0:
            continue
        eq = equilibrium(s, system)
        track("cable_rate", eq.cable_rate_ratio, t, True)
        if limits is not None:
            track("thrust_min", eq.thrust_n, t, False)
            track("thrust_max", eq.thrust_n, t, True)
            track("tilt", eq.tilt_rad if math.isfinite(eq.tilt_rad) else math.pi, t, True)
            if gains is not None:
                gv = np.asarray(s.acc_m_s2, float) + np.array([0.0, 0.0, grav])
                hi, lo, tl = law_box_extremes(gv, gains.u_bound_m_s2)
                mt = system.total_mass_kg
                track("law_thrust_max", mt * hi, t, True)
                track("law_thrust_min", mt * lo, t, False)
                track("law_tilt", tl, t, True)
    return worst


def _same(a: dict, b: dict) -> bool:
    if a.keys() != b.keys():
        return False
    for k in a:
        (va, ta), (vb, tb) = a[k], b[k]
        if ta != tb or not (va == vb or (math.isnan(va) and math.isnan(vb))):
            return False
    return True


def test_the_worst_cases_are_those_of_the_per_sample_check():
    limits = VehicleLimits()
    refs = list(waypoint_refs()) + [CircleReference((0, 0, 1), 0.5, 2.0), _Odd(),
                                    Figure8Ref((0, 0, 1), 0.5, 0.3, 5.0), HoldReference((0, 0, 1))]
    for ref in refs:
        end = ref.duration_s if math.isfinite(ref.duration_s) else 10.0
        ts = sample_times(ref, end, 0.05)  # any grid: the vectorised walk must be the loop's on it
        for lim, gains in ((None, None), (limits, None), (limits, FLIGHT_GAINS)):
            got = rg.feasibility_worst(ref, ts, SYSTEM, lim, gains)
            want = worst_per_sample(ref, ts, SYSTEM, lim, gains)
            assert _same(got, want), (ref, got, want)
    # and the report built on them
    rep = check_feasibility(_Odd(), SYSTEM, limits, t_end_s=6.0, dt_s=0.02, gains=FLIGHT_GAINS)
    assert not rep.ok and {f.condition for f in rep.failures} >= {"bounded_derivatives", "vertical_acceleration"}
    assert rep.margins["bounded_derivatives"][2] == 2.0


def peaks_per_sample(ref, T, s, dt=0.02) -> dict:
    """The per-sample loop of reference_peaks as it was."""
    best = {k: (-math.inf, 0.0) for k in ("speed_m_s", "acc_m_s2", "tilt_deg", "tension_n", "thrust_n")}
    thrust_sum, n = 0.0, 0
    ts = [0.0] if getattr(ref, "constant", False) else np.arange(0.0, T + 1e-9, dt)
    for t in ts:
        r = ref.sample(float(t))
        eq = equilibrium(r, s)
        vals = {"speed_m_s": float(np.linalg.norm(r.vel_m_s)), "acc_m_s2": float(np.linalg.norm(r.acc_m_s2)),
                "tilt_deg": math.degrees(eq.tilt_rad), "tension_n": s.load_mass_kg * eq.tension_input,
                "thrust_n": eq.thrust_n}
        for k, v in vals.items():
            if v > best[k][0]:
                best[k] = (v, float(t))
        thrust_sum += eq.thrust_n
        n += 1
    out = {k: v for k, (v, _) in best.items()}
    out.update({f"{k}_at_s": t for k, (_, t) in best.items()})
    out["thrust_mean_n"] = thrust_sum / max(n, 1)
    return out


def test_the_peaks_are_those_of_the_per_sample_walk():
    for ref in list(waypoint_refs()) + [CircleReference((0, 0, 1), 0.5, 2.0), HoldReference((0, 0, 1))]:
        T = ref.duration_s if math.isfinite(ref.duration_s) else 7.0
        ts = [0.0] if getattr(ref, "constant", False) else np.arange(0.0, T + 1e-9, 0.05)
        got = rg.peaks(ref, ts, SYSTEM)
        want = peaks_per_sample(ref, T, SYSTEM, 0.05)
        assert got == want, (ref, got, want)


def geometry_per_sample(spec, d, dt=0.05) -> list[str]:
    """The per-sample loop of check_mission_geometry as it was (its first part)."""
    prof = spec.profile
    from app.core.params import G_M_S2

    g = np.array([0.0, 0.0, G_M_S2])
    for t in np.arange(0.0, float(spec.track_duration_s) + 1e-9, dt):
        s = spec.reference.sample(float(t))
        p = np.asarray(s.pos_m)
        gv = g + np.asarray(s.acc_m_s2)
        P = p + d * gv / np.linalg.norm(gv)
        if not spec.geofence.contains(p, 0.1):
            return [f"load reference leaves the geofence (0.1 m margin) at t = {t:.2f} s: {np.round(p, 3).tolist()}"]
        if not spec.geofence.contains(P, 0.1):
            return [f"vehicle equilibrium leaves the geofence (0.1 m margin) at t = {t:.2f} s: {np.round(P, 3).tolist()}"]
        if p[2] < spec.floor_z_m + prof.liftoff_height_m:
            return [f"load reference below lift-off height ({prof.liftoff_height_m} m above the floor) at t = {t:.2f} s"]
    return []


@pytest.mark.parametrize("fence,z", [((-2, 2), 1.2), ((-0.5, 0.5), 1.2), ((-2, 2), 0.05), ((-2, 1.0), 1.2)])
def test_the_geometry_check_finds_the_same_first_breach(fence, z):
    pts = [[0.0, 0.0, z], [0.45, 0.2, z], [0.3, -0.4, z + 0.1], [0.0, 0.0, z]]
    spec = mission_from_dict({"start": "hanging", "geofence": {"min_m": [fence[0], fence[0], -0.2],
                                                              "max_m": [fence[1], fence[1], 2.5]},
                              "reference": {"kind": "waypoints", "points_m": pts, "max_speed_m_s": 0.6,
                                            "max_acc_m_s2": 2.5, "stop_s": 0.3}})
    got = check_mission_geometry(spec, 0.5)
    want = geometry_per_sample(spec, 0.5)
    assert got[:len(want)] == want and (bool(want) or not got or "load reference" not in got[0])


def test_slung_check_of_a_long_waypoint_mission_is_that_of_the_per_sample_walk(tmp_path):
    """The whole check (fields, geometry, the law scales, feasibility, peaks, battery) of a
    300-waypoint plan: the report's figures are those the per-sample walks give."""
    from app.benchmarks.check import waypoint_mission
    from sim.scenarios.loader import load_scenario
    from sim.scenarios.mission_check import check_mission_file
    from sim.scenarios.runner import flight_config_for

    path = tmp_path / "wp.toml"
    path.write_text(waypoint_mission(300))
    mc = check_mission_file(path, "slung")
    sc = load_scenario(path)
    cfg = flight_config_for(sc, "slung")
    ref = sc.mission.reference
    assert mc.peaks == peaks_per_sample(ref, sc.mission.track_duration_s, cfg.system)
    T = sc.mission.track_duration_s
    tight = tightened_limits(cfg.limits, cfg.law_scale_margin)
    want = worst_per_sample(ref, sample_times(ref, T, 0.02), cfg.system, tight)
    rep = check_feasibility(ref, cfg.system, tight, t_end_s=T, dt_s=0.02)
    assert _same({k: [v, t] for k, (v, _, t) in rep.margins.items()}, want)
    assert any("thrust_max fails" in p for p in mc.problems)  # 1 m/s^2 rest-to-rest legs: too much for the load
