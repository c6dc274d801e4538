"""A flight's short summary, read back from its log in one pass."""

from __future__ import annotations

import math


def _finite(v) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


class FlightFigures:
    """A flight's own figures, accumulated record by record: by the flight recorder from the
    ticks it takes (:meth:`app.flightlog.writer.FlightRecorder.flight_figures`) and by
    :func:`log_summary` from a log read back. :meth:`figures` gives ``phases`` (``t_s`` since
    the first change [s], ``phase``, ``reason``), ``rms_err_m`` / ``max_err_m`` (the load's
    tracking error in TRACK [m]), ``min_tension_n`` (the lowest estimated tension in the
    slung-load phases [N]), ``bhat_final_n`` [N], ``drag_v_final_n_s_m`` and
    ``drag_vz_final_n_s_m`` (the vehicle drag flown at the end, horizontal and vertical
    [N s/m]); keys without data are left out."""

    __slots__ = ("phases", "n", "sq", "max", "tmin", "bhat", "drag", "drag_z")

    def __init__(self) -> None:
        self.phases: list[tuple[int, str, str]] = []
        self.n, self.sq = 0, 0.0
        self.max: float | None = None
        self.tmin: float | None = None
        self.bhat: float | None = None
        self.drag: float | None = None
        self.drag_z: float | None = None

    def phase(self, t_ns: int, phase: str, reason: str) -> None:
        self.phases.append((int(t_ns), phase, reason))

    def track_error(self, e_m: float) -> None:
        """One sample of the load's tracking error in TRACK [m] (a non-finite one is skipped)."""
        if math.isfinite(e_m):
            self.n += 1
            self.sq += e_m * e_m
            self.max = e_m if self.max is None else max(self.max, e_m)

    def controller(self, slung_phase: bool, tension_n, b_hat_n, drag_n_s_m, drag_z_n_s_m=None) -> None:
        """One controller record: the estimated tension [N] (counted in a slung-load phase),
        b_hat [N] and the vehicle drag flown, horizontal and vertical [N s/m] (the latest finite
        one is kept)."""
        t = _finite(tension_n)
        if slung_phase and t is not None:
            self.tmin = t if self.tmin is None else min(self.tmin, t)
        self.bhat = _finite(b_hat_n)
        d = _finite(drag_n_s_m)
        if d is not None:
            self.drag = d
        dz = _finite(drag_z_n_s_m)
        if dz is not None:
            self.drag_z = dz

    def figures(self) -> dict:
        out: dict = {}
        if self.phases:
            t0 = self.phases[0][0]
            out["phases"] = [{"t_s": (t - t0) * 1e-9, "phase": ph, "reason": why} for t, ph, why in self.phases]
        if self.n:
            out["rms_err_m"], out["max_err_m"] = math.sqrt(self.sq / self.n), float(self.max)
        if self.tmin is not None:
            out["min_tension_n"] = self.tmin
        if self.bhat is not None:
            out["bhat_final_n"] = self.bhat
        if self.drag is not None:
            out["drag_v_final_n_s_m"] = self.drag
        if self.drag_z is not None:
            out["drag_vz_final_n_s_m"] = self.drag_z
        return out


def log_summary(path) -> dict:
    """A flight's short summary read back from its log: phases (time since the first, reason),
    load tracking error over the tracking phase (rms, max [m]), the lowest estimated tension in
    the slung-load phases [N], the final b_hat [N] and vehicle drag flown [N s/m]
    (:class:`FlightFigures`). A log that does not read gives a note; a
    log that stops early (a failed disk: the recorder's record of it) gives the reader's note.
    The log is read in one pass in constant memory (a long flight's log is hundreds of MB).
    ``slung fly`` itself summarises from the flight's own figures (``app.commands.fly.flight_summary``);
    the fault campaign judges its runs' logs with this."""
    from app.core.phases import SLUNG_PHASES
    from app.flightlog import LogReadError, read_log

    slung = {p.value for p in SLUNG_PHASES}
    fig = FlightFigures()

    def on_record(topic: str, t_ns: int, r: dict) -> None:
        if topic == "/phase":
            fig.phase(t_ns, r.get("phase"), r.get("reason", ""))
        elif topic == "/reference":
            e = r.get("load_err_m")
            if r.get("phase") == "track" and e is not None:
                try:
                    v = math.sqrt(sum(float(x) * float(x) for x in e))
                except (TypeError, ValueError):
                    return
                fig.track_error(v)
        elif topic == "/controller":
            fig.controller(r.get("phase") in slung, r.get("tension_est_n"), r.get("b_hat_n"), r.get("drag_v_n_s_m"),
                           r.get("drag_vz_n_s_m"))

    try:
        log = read_log(path, topics={"/phase", "/reference", "/controller"}, on_record=on_record)
    except (LogReadError, OSError) as e:
        return {"log_note": f"log not read back: {e}"}
    out = fig.figures()
    if fig.phases:
        t0 = fig.phases[0][0]
        out["duration_s"] = (int(log.end_ns or t0) - t0) * 1e-9
    if log.truncated:
        out["log_note"] = log.note
    return out
