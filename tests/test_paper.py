"""`slung paper`: the seed's Sec. VII reproduced with the paper's criteria, through the CLI."""

import json

import numpy as np
import pytest

from app.cli import main
from sim.paper_model import paper_rhs, run_paper


@pytest.fixture(scope="module")
def paper_60s(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    rc = main(["paper", "--out", str(out), "--json", str(out / "s.json")])
    assert rc == 0
    return out, json.loads((out / "s.json").read_text())


def test_paper_criteria_at_60_s(paper_60s):
    _, s = paper_60s
    assert s["duration_s"] == pytest.approx(60.0)
    assert s["err_at_s"]["60"] < 1e-6
    assert abs(s["bhat_at_s"]["60"] - 0.2) < 1e-4
    assert s["tension_min_n"] > 0.0
    assert s["cable_length_drift_m"] < 1e-6
    assert s["err_final_m"] == pytest.approx(s["err_at_s"]["60"])
    assert s["bhat_final_n"] == pytest.approx(s["bhat_at_s"]["60"])
    # the error decreases over the run, from the initial 1 m offset
    e = s["err_at_s"]
    assert e["5"] > e["10"] > e["20"] > e["60"]
    assert set(s["bhat_at_s"]) == {"5", "10", "20", "60"}
    # V < v_th keeps xi < 1, hence T > 0 (the ECC 2016 law)
    assert s["lyapunov_v0"] <= s["lyapunov_v_max"] < 50.0


def test_paper_writes_the_figure(paper_60s, capsys):
    out, _ = paper_60s
    png = (out / "fig2.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 50_000
    assert json.loads((out / "summary.json").read_text())["b_n"] == 0.2


def test_without_estimator_the_disturbance_is_not_removed(tmp_path):
    rc = main(["paper", "--no-estimator", "--duration", "30", "--no-plot", "--out", str(tmp_path),
               "--json", str(tmp_path / "s.json")])
    assert rc == 0
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["bhat_final_n"] == 0.0
    assert s["err_final_m"] > 0.05           # 0.2 N uncompensated leaves a large steady offset
    assert s["err_at_s"]["60"] is None        # beyond the run


def test_no_disturbance_no_estimator_converges():
    r = run_paper(duration_s=40.0, dt_s=0.02, b_n=0.0, estimator=False)
    assert np.linalg.norm(r.e_m[-1]) < 1e-4
    assert np.all(r.b_hat_n == 0.0) and r.tension_min_n > 0.0


def test_cable_drift_is_the_integrator_error():
    """|P - p| is not enforced: its drift shrinks with the RK4 step (4th order: /16 per halving)."""
    d1 = run_paper(duration_s=10.0, dt_s=0.04).cable_length_drift_m
    d2 = run_paper(duration_s=10.0, dt_s=0.02).cable_length_drift_m
    assert d1 > 0.0 and d2 > 0.0
    assert 6.0 < d1 / d2 < 40.0


def test_model_rhs_preserves_the_constraint_to_first_order():
    """d/dt (|P-p|^2/2) = (P-p).(V-v) = 0 on Omega_z and its second derivative vanishes too:
    the tension of eq. (3) is exactly the one that keeps the cable length."""
    rng = np.random.default_rng(0)
    M, m, d, g = 1.442, 0.144, 0.5, 9.81
    for _ in range(50):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        w = rng.normal(size=3)
        w -= n * (w @ n)
        p, v = rng.normal(size=3), rng.normal(size=3)
        z = tuple(np.concatenate([p, v, p + d * n, v + d * np.cross(w, n)]).tolist())
        r = rng.normal(size=3)
        r /= np.linalg.norm(r)
        dz, _ = paper_rhs(z, rng.uniform(5, 25), tuple(r), 0.2, M, m, d, g)
        dz = np.array(dz)
        rel_pos, rel_vel, rel_acc = np.array(z[6:9]) - z[0:3], dz[6:9] - dz[0:3], dz[9:12] - dz[3:6]
        assert abs(rel_pos @ rel_vel) < 1e-12
        assert abs(rel_pos @ rel_acc + rel_vel @ rel_vel) < 1e-10


def test_bad_options_are_refused(tmp_path, capsys):
    assert main(["paper", "--dt", "0", "--out", str(tmp_path)]) == 2
    assert "--dt" in capsys.readouterr().out
    with pytest.raises(ValueError, match="duration_s"):
        run_paper(duration_s=-1.0)
