"""Log retention (app.flightlog.retention, slung fly --log-keep-gb): the oldest logs go first,
only *.mcap files of the folder, and only down to the budget."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from app.flightlog.retention import prune

REPO = Path(__file__).resolve().parents[1]


def _log(d: Path, name: str, size: int, age_s: float) -> Path:
    p = d / name
    p.write_bytes(b"x" * size)
    t = 1_800_000_000 - age_s
    os.utime(p, (t, t))
    return p


def test_the_oldest_logs_go_until_the_rest_fits(tmp_path):
    old = _log(tmp_path, "a.mcap", 400, 300)
    mid = _log(tmp_path, "b.mcap", 400, 200)
    new = _log(tmp_path, "c.mcap", 400, 100)
    other = _log(tmp_path, "notes.txt", 10_000, 400)
    (tmp_path / "sub").mkdir()
    deep = _log(tmp_path / "sub", "d.mcap", 10_000, 500)
    assert prune(tmp_path, 1000) == [(old, 400)]
    assert not old.exists() and mid.exists() and new.exists() and other.exists() and deep.exists()
    assert prune(tmp_path, 1000) == []  # within the budget: nothing more
    assert [p for p, _ in prune(tmp_path, 0)] == [mid, new]
    assert prune(tmp_path / "missing", 0) == []
    with pytest.raises(ValueError, match="budget"):
        prune(tmp_path, -1)


def test_a_bad_budget_is_refused_before_anything():
    r = subprocess.run([sys.executable, "-m", "app.cli", "fly", "hover", "--at", "0,0,1", "--duration", "5", "--log-keep-gb", "0"],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2 and "--log-keep-gb 0" in r.stderr, r.stderr
