"""`slung benchmark closedloop`: its figures are what they say they are (no speed is asserted
here: the speed is measured by the benchmark itself)."""

from __future__ import annotations

import json
import re

import pytest

from app.cli import main


def test_closedloop_figures_are_simulated_over_wall_and_cpu_time(tmp_path, capsys):
    out = tmp_path / "cl.json"
    assert main(["benchmark", "closedloop", "--scenario", "hover", "--scenario", "liftoff", "--duration", "1",
                 "--warmup-s", "0.2", "--json", str(out)]) == 0
    fig = json.loads(out.read_text())
    text = capsys.readouterr().out
    assert fig["target"] == "closedloop" and fig["target_realtime_factor"] == 60.0
    assert set(fig["scenarios"]) == {"hover", "liftoff"}
    for name, s in fig["scenarios"].items():
        assert s["simulated_s"] == pytest.approx(1.0, abs=0.005)  # one control tick at most past the limit
        assert s["wall_s"] > 0 and s["cpu_s"] > 0
        assert s["realtime_factor_wall"] == pytest.approx(s["simulated_s"] / s["wall_s"], rel=1e-12)
        assert s["realtime_factor_cpu"] == pytest.approx(s["simulated_s"] / s["cpu_s"], rel=1e-12)
        assert s["ok"] == (s["realtime_factor_cpu"] >= 60.0)
        assert s["end"] == "time limit" and s["completed"] is False  # stopped after 1 s, not flown to its end
        # the printed line carries the same figures and the verdict of the CPU factor
        m = re.search(rf"{name}\s+([\d.]+) s simulated .* ([\d.]+)x CPU  \(target >= 60x  (ok|BELOW TARGET)", text)
        assert m, text
        assert float(m.group(1)) == pytest.approx(s["simulated_s"], abs=0.01)
        assert (m.group(3) == "ok") == s["ok"]
    tot = sum(s["simulated_s"] for s in fig["scenarios"].values())
    assert fig["simulated_s"] == pytest.approx(tot, rel=1e-12)
    assert fig["realtime_factor_cpu"] == pytest.approx(tot / sum(s["cpu_s"] for s in fig["scenarios"].values()),
                                                       rel=1e-12)
    assert fig["campaign_minutes_at_cpu_factor"] == pytest.approx(
        1000 * 60.0 / (fig["realtime_factor_cpu"] * fig["cpu_count"]) / 60.0, rel=1e-12)


@pytest.mark.parametrize("argv, text", [(["--scenario", "nope"], "--scenario"), (["--repeat", "0"], "--repeat"),
                                        (["--duration", "-1"], "--duration"), (["--warmup-s", "nan"], "--warmup-s")])
def test_closedloop_bad_option_exits_2_naming_it(argv, text, capsys):
    assert main(["benchmark", "closedloop", *argv]) == 2
    assert text in capsys.readouterr().err
