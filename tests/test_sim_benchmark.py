"""`slung benchmark sim`: its figures are what they say they are (no speed is asserted here)."""

from __future__ import annotations

import json
import re

import pytest

from app.cli import main


def _verdict_ok(text: str, name: str) -> bool:
    m = re.search(rf"{name} = [\d,]+ \(target >= [\d,]+  (ok|BELOW TARGET)", text)
    assert m, text
    return m.group(1) == "ok"


def test_benchmark_sim_single_figures_are_simulated_over_wall_time(tmp_path, capsys):
    out = tmp_path / "sim.json"
    assert main(["benchmark", "sim", "--duration", "2", "--json", str(out)]) == 0
    fig = json.loads(out.read_text())
    assert fig["mode"] == "single"
    assert fig["simulated_s"] == pytest.approx(2.0, abs=0.5 * fig["dt_s"])
    assert fig["realtime_factor"] == pytest.approx(fig["simulated_s"] / fig["wall_s"], rel=1e-12)
    assert fig["steps_per_s"] == pytest.approx(fig["simulated_s"] / fig["dt_s"] / fig["wall_s"], rel=1e-9)
    assert fig["realtime_factor_step1"] == pytest.approx(fig["simulated_s"] / fig["wall_s_step1"], rel=1e-12)
    assert fig["us_per_step_call"] == pytest.approx(fig["wall_s_step1"] / (fig["simulated_s"] / fig["dt_s"]) * 1e6,
                                                    rel=1e-9)
    assert fig["cable_length_error_m"] < 1e-9  # the swinging load stayed on its cable
    # the printed verdict is the figure against the printed target
    assert _verdict_ok(capsys.readouterr().out, "realtime_factor") == (
        fig["realtime_factor"] >= fig["target_realtime_factor"])


def test_benchmark_sim_batch_figures_count_every_vehicle_step(tmp_path, capsys):
    out = tmp_path / "batch.json"
    assert main(["benchmark", "sim", "--batch", "16", "--duration", "1", "--json", str(out)]) == 0
    fig = json.loads(out.read_text())
    assert fig["mode"] == "batch" and fig["n_vehicles"] == 16 and fig["all_taut"]
    assert fig["steps"] * fig["dt_s"] == pytest.approx(1.0, abs=0.5 * fig["dt_s"])
    assert fig["simulated_s_per_vehicle"] == pytest.approx(fig["steps"] * fig["dt_s"], rel=1e-12)
    assert fig["vehicle_steps_per_s"] == pytest.approx(16 * fig["steps"] / fig["wall_s"], rel=1e-12)
    assert _verdict_ok(capsys.readouterr().out, "vehicle_steps_per_s") == (
        fig["vehicle_steps_per_s"] >= fig["target_vehicle_steps_per_s"])


@pytest.mark.parametrize("argv, text", [(["--batch", "0"], "--batch"), (["--duration", "-1"], "--duration")])
def test_benchmark_sim_bad_option_exits_2_naming_it(argv, text, capsys):
    assert main(["benchmark", "sim", *argv]) == 2
    assert text in capsys.readouterr().err
