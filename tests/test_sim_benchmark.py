"""`slung benchmark sim` runs and writes its figures (no speed is asserted here)."""

from __future__ import annotations

import json

from app.cli import main


def test_benchmark_sim_single_writes_realtime_factor(tmp_path, capsys):
    out = tmp_path / "sim.json"
    assert main(["benchmark", "sim", "--duration", "2", "--json", str(out)]) == 0
    fig = json.loads(out.read_text())
    assert fig["mode"] == "single" and fig["simulated_s"] == 2.0
    assert fig["realtime_factor"] > 0 and fig["realtime_factor_step1"] > 0
    assert fig["cable_length_error_m"] < 1e-9  # the swinging load stayed on its cable
    out_text = capsys.readouterr().out
    assert "realtime_factor" in out_text and "target >= 200" in out_text
    assert fig["target_realtime_factor"] == 200.0


def test_benchmark_sim_batch_writes_vehicle_steps_per_s(tmp_path):
    out = tmp_path / "batch.json"
    assert main(["benchmark", "sim", "--batch", "16", "--duration", "1", "--json", str(out)]) == 0
    fig = json.loads(out.read_text())
    assert fig["mode"] == "batch" and fig["n_vehicles"] == 16 and fig["steps"] == 1000
    assert fig["vehicle_steps_per_s"] > 0 and fig["all_taut"]
    assert fig["target_vehicle_steps_per_s"] == 200_000.0
