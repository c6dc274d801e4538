"""``slung paper``: reproduce Sec. VII of the seed paper (Fig. 2) with the real controller.

Runs :func:`sim.paper_model.run_paper` (taut-cable model eqs. 1-3, RK4 with the estimator
integrated with the state), writes ``fig2.png`` (four panels: (a) load trajectory against the
desired circle, (b) position error, (c) n against n*, (d) thrust U, roll and pitch of r, b_hat)
and ``summary.json`` into ``--out``, prints a short summary, and with ``--json FILE`` writes the
summary there too. Exit code 0 when the run completes (the paper's criteria are reported, and
a failed criterion is printed as FAIL, but only a crash of the law gives a non-zero code).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from app.plumbing.jsonsafe import write_json

CHECK_TIMES_S = (5, 10, 20, 60)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--b", type=float, default=0.2, help="thrust disturbance b [N] (default 0.2)")
    parser.add_argument("--no-estimator", action="store_true", help="freeze b_hat at 0 (no disturbance removal)")
    parser.add_argument("--duration", type=float, default=60.0, help="simulated time [s] (default 60)")
    parser.add_argument("--dt", type=float, default=0.01, help="RK4 step [s] (default 0.01)")
    parser.add_argument("--out", default="flight_logs/paper", help="output folder for fig2.png and summary.json")
    parser.add_argument("--json", default=None, metavar="FILE", help="also write the summary to FILE")
    parser.add_argument("--no-plot", action="store_true", help="skip fig2.png")


def roll_pitch_of_r(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roll phi and pitch theta [rad] of thrust directions r (N, 3), with the seed's Fig. 2
    parametrization r = (cos phi sin theta, -sin phi, cos phi cos theta)."""
    r = np.asarray(r, dtype=float)
    roll = -np.arcsin(np.clip(r[:, 1], -1.0, 1.0))
    pitch = np.arctan2(r[:, 0], r[:, 2])
    return roll, pitch


def summarize(run) -> dict:
    """The JSON summary of a :class:`sim.paper_model.PaperRun`."""
    err = np.linalg.norm(run.e_m, axis=1)
    t_end = float(run.t_s[-1])

    def at(series, s):
        if s > t_end + 1e-9:
            return None
        return float(series[int(np.argmin(np.abs(run.t_s - s)))])

    return {
        "scenario": "seed Sec. VII: circle r=1 m, 0.1 rev/s; z(0) load at origin, quadrotor 0.5 m above",
        "duration_s": t_end,
        "dt_s": run.dt_s,
        "b_n": run.b_n,
        "estimator": run.estimator,
        "err_final_m": float(err[-1]),
        "bhat_final_n": float(run.b_hat_n[-1]),
        "tension_min_n": run.tension_min_n,
        "cable_length_drift_m": run.cable_length_drift_m,
        "lyapunov_v0": float(run.lyapunov_v[0]),
        "lyapunov_v_max": run.lyapunov_v_max,
        "thrust_min_n": float(np.min(run.thrust_n)),
        "thrust_max_n": float(np.max(run.thrust_n)),
        "err_at_s": {str(s): at(err, s) for s in CHECK_TIMES_S},
        "bhat_at_s": {str(s): at(run.b_hat_n, s) for s in CHECK_TIMES_S},
    }


def paper_checks(summary: dict) -> list[tuple[str, bool, str]]:
    """The issue's criteria for the paper run: (name, passed, detail)."""
    checks = [
        ("tension positive throughout", summary["tension_min_n"] > 0.0, f"min {summary['tension_min_n']:.4f} N"),
        ("cable-length drift < 1e-6 m", summary["cable_length_drift_m"] < 1e-6,
         f"{summary['cable_length_drift_m']:.3e} m"),
    ]
    if summary["duration_s"] >= 60.0 - 1e-9:
        e60 = summary["err_at_s"]["60"]
        b60 = summary["bhat_at_s"]["60"]
        checks.append(("|e(60 s)| < 1e-6 m", e60 < 1e-6, f"{e60:.3e} m"))
        if summary["estimator"]:
            checks.append(("|b_hat(60 s) - b| < 1e-4 N", abs(b60 - summary["b_n"]) < 1e-4,
                           f"b_hat {b60:.7f} N, b {summary['b_n']} N"))
    return checks


def plot_fig2(run, path: Path) -> None:
    """Fig. 2 of the seed: (a) 3D load trajectory and the desired circle, (b) e, (c) n and n*,
    (d) U, roll/pitch of r, b_hat."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = run.t_s
    fig = plt.figure(figsize=(13, 9.5))
    gs = fig.add_gridspec(2, 2, hspace=0.3, wspace=0.25)
    ax = fig.add_subplot(gs[0, 0], projection="3d")
    th = np.linspace(0.0, 2.0 * math.pi, 400)
    ax.plot(np.cos(th), np.sin(th), np.zeros_like(th), "b-", lw=1.5, label="desired p*")
    ax.plot(*run.load_pos_m.T, "k-", lw=0.9, label="load p")
    ax.plot(*run.vehicle_pos_m.T, color="0.6", lw=0.6, label="quadrotor P")
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.set_title("(a) load trajectory against the desired circle")
    ax.legend(loc="upper left", fontsize=8)

    ax = fig.add_subplot(gs[0, 1])
    for i, c in enumerate("xyz"):
        ax.plot(t, run.e_m[:, i], label=f"e_{c}")
    ax.plot(t, np.linalg.norm(run.e_m, axis=1), "k--", lw=0.8, label="|e|")
    ax.set_xlabel("t [s]"), ax.set_ylabel("position error [m]")
    ax.set_title("(b) load position error e = p - p*")
    ax.grid(alpha=0.3), ax.legend(fontsize=8)

    ax = fig.add_subplot(gs[1, 0])
    for i, (c, col) in enumerate(zip("xyz", ("C0", "C1", "C2"), strict=True)):
        ax.plot(t, run.n[:, i], color=col, label=f"n_{c}")
        ax.plot(t, run.n_star[:, i], color=col, ls="--", lw=0.9, label=f"n*_{c}")
    ax.set_xlabel("t [s]"), ax.set_ylabel("cable unit vector [-]")
    ax.set_title("(c) cable direction n against its equilibrium n*")
    ax.grid(alpha=0.3), ax.legend(fontsize=8, ncol=3)

    sub = gs[1, 1].subgridspec(3, 1, hspace=0.12)
    a1 = fig.add_subplot(sub[0])
    a1.plot(t, run.thrust_n, "k-")
    a1.set_ylabel("U [N]")
    a1.set_title("(d) thrust U, roll/pitch of r, disturbance estimate")
    roll, pitch = roll_pitch_of_r(run.thrust_dir)
    a2 = fig.add_subplot(sub[1], sharex=a1)
    a2.plot(t, np.degrees(roll), label="roll phi")
    a2.plot(t, np.degrees(pitch), label="pitch theta")
    a2.set_ylabel("[deg]"), a2.legend(fontsize=8, loc="upper right")
    a3 = fig.add_subplot(sub[2], sharex=a1)
    a3.plot(t, run.b_hat_n, "C3-", label="b_hat")
    a3.axhline(run.b_n, color="k", ls=":", lw=0.8, label="b")
    a3.set_ylabel("[N]"), a3.set_xlabel("t [s]"), a3.legend(fontsize=8, loc="lower right")
    for a in (a1, a2, a3):
        a.grid(alpha=0.3)
    for a in (a1, a2):
        plt.setp(a.get_xticklabels(), visible=False)
    fig.suptitle(f"Slung load, seed Sec. VII: b = {run.b_n} N, estimator {'on' if run.estimator else 'off'}, "
                 f"RK4 dt = {run.dt_s} s")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    from sim.paper_model import run_paper

    for opt, value, ok in (("--dt", args.dt, 0.0 < args.dt <= 0.1), ("--duration", args.duration, args.duration > 0.0),
                           ("--b", args.b, math.isfinite(args.b))):
        if not (ok and math.isfinite(value)):
            print(f"slung paper: {opt} {value!r} is out of range (--dt in (0, 0.1] s, --duration > 0 s, --b finite N)")
            return 2
    try:
        result = run_paper(duration_s=args.duration, dt_s=args.dt, b_n=args.b, estimator=not args.no_estimator)
    except ValueError as exc:  # bad option values, or a ControllerFault
        print(f"slung paper: {exc}")
        return 2
    summary = summarize(result)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "summary.json", summary)
    if args.json:
        write_json(args.json, summary)
    if not args.no_plot:
        plot_fig2(result, out / "fig2.png")
    print(f"paper run: {summary['duration_s']:.1f} s, RK4 dt {summary['dt_s']} s, b = {summary['b_n']} N, "
          f"estimator {'on' if summary['estimator'] else 'off'}")
    print(f"  |e| final        {summary['err_final_m']:.3e} m")
    print(f"  b_hat final      {summary['bhat_final_n']:.7f} N")
    print(f"  tension min      {summary['tension_min_n']:.4f} N")
    print(f"  cable drift max  {summary['cable_length_drift_m']:.3e} m")
    print("  |e| at " + ", ".join(f"{k} s: {v:.3e} m" for k, v in summary["err_at_s"].items() if v is not None))
    for name, ok, detail in paper_checks(summary):
        print(f"  [{'ok' if ok else 'FAIL'}] {name}: {detail}")
    print(f"  wrote {out / 'summary.json'}" + ("" if args.no_plot else f", {out / 'fig2.png'}"))
    return 0
