"""A flight's short summary, read back from its log in one pass."""

from __future__ import annotations

import math


def log_summary(path) -> dict:
    """A flight's short summary read back from its log: phases (time since the first, reason),
    load tracking error over the tracking phase (rms, max [m]), the lowest estimated tension in
    the slung-load phases [N] and the final b_hat [N]. A log that does not read gives a note; a
    log that stops early (a failed disk: the recorder's record of it) gives the reader's note.
    The log is read in one pass in constant memory (a long flight's log is hundreds of MB).
    ``slung fly`` itself summarises from the flight's own figures (``app.commands.fly.flight_summary``);
    the fault campaign judges its runs' logs with this."""
    from app.core.phases import SLUNG_PHASES
    from app.flightlog import LogReadError, read_log

    slung = {p.value for p in SLUNG_PHASES}
    phases: list = []
    acc = {"n": 0, "sq": 0.0, "max": None, "tmin": None, "bhat": None}

    def on_record(topic: str, t_ns: int, r: dict) -> None:
        if topic == "/phase":
            phases.append((t_ns, r.get("phase"), r.get("reason", "")))
        elif topic == "/reference":
            e = r.get("load_err_m")
            if r.get("phase") == "track" and e is not None:
                try:
                    v = math.sqrt(sum(float(x) * float(x) for x in e))
                except (TypeError, ValueError):
                    return
                if math.isfinite(v):
                    acc["n"] += 1
                    acc["sq"] += v * v
                    acc["max"] = v if acc["max"] is None else max(acc["max"], v)
        elif topic == "/controller":
            t = r.get("tension_est_n")
            if r.get("phase") in slung and isinstance(t, (int, float)) and math.isfinite(t):
                acc["tmin"] = t if acc["tmin"] is None else min(acc["tmin"], t)
            b = r.get("b_hat_n")
            acc["bhat"] = b if isinstance(b, (int, float)) else None

    try:
        log = read_log(path, topics={"/phase", "/reference", "/controller"}, on_record=on_record)
    except (LogReadError, OSError) as e:
        return {"log_note": f"log not read back: {e}"}
    out: dict = {}
    if phases:
        t0 = int(phases[0][0])
        out["phases"] = [{"t_s": (int(t) - t0) * 1e-9, "phase": ph, "reason": why} for t, ph, why in phases]
        out["duration_s"] = (int(log.end_ns or t0) - t0) * 1e-9
    if acc["n"]:
        out["rms_err_m"], out["max_err_m"] = math.sqrt(acc["sq"] / acc["n"]), float(acc["max"])
    if acc["tmin"] is not None:
        out["min_tension_n"] = float(acc["tmin"])
    if acc["bhat"] is not None:
        out["bhat_final_n"] = float(acc["bhat"])
    if log.truncated:
        out["log_note"] = log.note
    return out
