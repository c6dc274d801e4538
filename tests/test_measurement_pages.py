"""docs/measurements: the committed pages are the generator's output from the committed
records, every record says when, on which code and on which machine it was measured, and what
the measuring commands write with ``--json`` is a record the generator takes."""

from __future__ import annotations

import datetime as dt
import json
import os
import re
import shutil

import pytest

from app.benchmarks import measurement_pages as mp
from app.cli import main
from app.plumbing.measurement import META_FIELDS, stamp


def test_committed_pages_equal_a_fresh_regeneration():
    records = mp.load_records()
    pages = mp.render_all(records)
    for name, text in pages.items():
        committed = (mp.OUT_DIR / name).read_text()
        assert committed == text, f"docs/measurements/{name} is stale: run python -m app.benchmarks.measurement_pages"
    on_disk = {p.name for p in mp.OUT_DIR.glob("*.md")}
    assert on_disk == set(pages), f"pages not made by the generator: {sorted(on_disk - set(pages))}"
    assert mp.main(["--check"]) == 0


def test_every_record_has_its_date_commit_machine_and_source():
    files = sorted(mp.DATA_DIR.glob("*.json"))
    assert len(files) >= 100
    for p in files:
        rec = json.loads(p.read_text())
        for k in ("kind", "date", "commit", "machine"):
            assert rec.get(k) not in (None, "", {}), f"{p.name}: no {k}"
        assert isinstance(rec["machine"], dict) and (rec["machine"].get("cores") or rec["machine"].get("description"))
        date = str(rec["date"])
        assert date == "undated" or re.match(r"^\d{4}-\d{2}-\d{2}(T\d{2}:\d{2}(:\d{2})?Z)?$", date), (p.name, date)
        # a record is either transcribed from the notes or written by a command's --json (with its load)
        if "transcribed" not in str(rec.get("source")):
            assert rec["machine"].get("cpu_model") and rec["machine"].get("load_average"), p.name
            assert re.match(r"^[0-9a-f]{40}(-dirty)?$", str(rec["commit"])), p.name
        assert rec["kind"] in mp.KIND_PAGE, p.name


def test_a_commands_json_is_a_record_the_generator_puts_on_its_page(tmp_path):
    out = tmp_path / "data" / "ctrl.json"
    assert main(["benchmark", "controller", "--steps", "200", "--json", str(out)]) == 0
    rec = json.loads(out.read_text())
    for k in META_FIELDS:
        assert rec[k], k
    assert rec["kind"] == "benchmark controller"
    start = dt.datetime.strptime(rec["date"], "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=dt.UTC)
    end = dt.datetime.strptime(rec["finished"], "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=dt.UTC)
    now = dt.datetime.now(dt.UTC)
    assert start <= end <= now and (now - start).total_seconds() < 600
    assert rec["machine"]["cores"] == os.cpu_count()
    assert len(rec["machine"]["load_average"]) == 3 and len(rec["machine"]["load_average_start"]) == 3
    pages_dir = tmp_path / "pages"
    assert mp.main(["--data", str(out.parent), "--out", str(pages_dir)]) == 0
    page = (pages_dir / "kernels.md").read_text()
    row = next(line for line in page.splitlines() if "`ctrl.json`" in line and line.startswith("|"))
    assert mp.fmt(rec["median_us"]) in row and mp.fmt(rec["p99_us"]) in row
    assert f"{os.cpu_count()} cores" in row
    assert "| 1 |" in (pages_dir / "index.md").read_text()  # the kernels page counts the one run


def test_check_names_a_stale_page(tmp_path, capsys):
    data = tmp_path / "data"
    shutil.copytree(mp.DATA_DIR, data)
    pages = tmp_path / "pages"
    assert mp.main(["--data", str(data), "--out", str(pages)]) == 0
    assert mp.main(["--data", str(data), "--out", str(pages), "--check"]) == 0
    (pages / "soak.md").write_text("edited by hand\n")
    assert mp.main(["--data", str(data), "--out", str(pages), "--check"]) == 1
    assert "soak.md" in capsys.readouterr().err


@pytest.mark.parametrize("record, words", [
    ({"kind": "soak", "date": "2026-12-24", "machine": {"cores": 2}}, "missing commit"),
    ({"kind": "benchmark nope", "date": "2026-12-24", "commit": "abc", "machine": {"cores": 2}}, "has no page"),
    ({"kind": "soak", "date": "2026-12-24", "commit": "abc", "machine": {"cores": 2},
      "tables": [{"columns": ["a", "b"], "rows": [[1]]}]}, "1 cells for 2 columns"),
])
def test_a_bad_record_is_refused_naming_the_file_and_the_fault(tmp_path, capsys, record, words):
    (tmp_path / "bad.json").write_text(json.dumps(record))
    assert mp.main(["--data", str(tmp_path), "--out", str(tmp_path / "pages")]) == 2
    err = capsys.readouterr().err
    assert "bad.json" in err and words in err
    assert not (tmp_path / "pages").exists()


def test_stamp_refuses_figures_that_would_hide_their_metadata():
    with pytest.raises(ValueError, match="commit"):
        stamp({"commit": "mine"}, "benchmark tick")
    s = stamp({"median_us": 1.0}, "benchmark tick")
    assert s["median_us"] == 1.0 and s["kind"] == "benchmark tick" and s["machine"]["cores"] == os.cpu_count()


def test_figures_keep_how_they_were_written():
    assert mp.fmt(18.0) == "18.0" and mp.fmt(0.096) == "0.096" and mp.fmt("13.4-14.5") == "13.4-14.5"
    assert mp.fmt(144.79123456) == "144.8" and mp.fmt(667970.3) == "667,970" and mp.fmt(None) == "-"
    assert mp.fmt(True) == "yes" and mp.fmt("a | b") == "a / b"


def test_every_measuring_command_writes_its_json_with_the_metadata():
    # each writes --json through write_measurement (kind, date, commit, machine), none by hand
    from app.commands.benchmark import TARGETS

    root = mp.REPO
    sources = [root / "app" / "benchmarks" / f"{t}.py" for t in TARGETS]
    sources += [root / "app" / "commands" / f"{c}.py" for c in ("faults", "soak", "montecarlo")]
    sources.append(root / "app" / "flightlog" / "bench.py")
    for path in sources:
        text = path.read_text()
        assert "write_measurement(" in text, f"{path.name}: --json without the measurement metadata"
        assert not re.search(r"write_json\((args|a)\.json", text), path.name
        assert not re.search(r"Path\((args|a)\.json\)\.write_text", text), path.name
