"""`slung benchmark recorder`: the flight recorder's cost at the control rate (a short run)."""

from __future__ import annotations

import json

from helpers import run_cli


def test_recorder_benchmark_writes_its_figures_and_loses_nothing(tmp_path):
    out = tmp_path / "rec.json"
    p = run_cli("benchmark", "recorder", "--seconds", "0.4", "--rate", "100", "--json", str(out), timeout_s=120)
    assert p.returncode == 0, p.stderr
    fig = json.loads(out.read_text())
    assert fig["target"] == "recorder" and fig["rate_hz"] == 100.0 and fig["seconds"] == 0.4
    assert fig["dropped"] == 0 and fig["write_errors"] == 0
    assert fig["messages_per_s"] > 0 and fig["file_kib_per_s"] > 0
    assert 0 < fig["tick_call_p50_us"] <= fig["tick_call_p99_us"] <= fig["tick_call_max_us"]
    assert "tick_call_p50_us" in p.stdout


def test_recorder_benchmark_bad_rate_is_one_line_exit_2():
    p = run_cli("benchmark", "recorder", "--rate", "0", timeout_s=60)
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [
        "slung benchmark: --seconds 10, --rate 0, --work-us 0: --seconds must be > 0, --rate 1..2000, --work-us >= 0"]
