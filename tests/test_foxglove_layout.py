"""The shipped Foxglove layout (app.flightlog.foxglove_layout, docs/foxglove/slung-layout.json):
every plotted path is a field of a log channel's schema, the shipped file is the generator's
output, and a real bench log has data on every plotted channel."""

import json
from pathlib import Path

from app.flightlog import foxglove_layout as FL
from app.flightlog import schemas as S
from app.flightlog.reader import read_log

REPO = Path(__file__).resolve().parents[1]


def _schema_props(topic: str) -> dict:
    if topic in S.CHANNELS:
        return S.CHANNELS[topic].schema["properties"]
    assert topic.startswith(S.TELEMETRY_PREFIX), topic
    return S.telemetry_schema(topic[len(S.TELEMETRY_PREFIX):])["properties"]


def test_every_plotted_path_is_a_field_of_its_channel():
    for topic, field, idx in FL.plotted_fields():
        props = _schema_props(topic)
        assert field in props, (topic, field)
        if idx is not None:
            sch = props[field]
            alts = sch.get("anyOf") or sch.get("oneOf") or [sch]
            arr = next(a for a in alts if a.get("type") == "array" or "array" in (a.get("type") or []))
            assert idx < arr.get("maxItems", arr.get("minItems", 0)), (topic, field, idx)


def test_the_shipped_layout_is_the_generators_output():
    shipped = json.loads((REPO / "docs" / "foxglove" / "slung-layout.json").read_text())
    assert shipped == FL.layout(), "regenerate: python -m app.flightlog.foxglove_layout > docs/foxglove/slung-layout.json"
    # every panel the layout tree names is configured, and every configured panel is placed
    placed = []

    def walk(node):
        if isinstance(node, str):
            placed.append(node)
        else:
            assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
            walk(node["first"])
            walk(node["second"])

    walk(shipped["layout"])
    assert sorted(placed) == sorted(shipped["configById"])


def test_the_committed_bench_log_has_data_on_every_plotted_flight_channel():
    # (the link and mocap rates, /telemetry/link and /telemetry/mocap, are newer than this log:
    # tests/test_bench_e2e.py checks every panel on a fresh bench flight's log)
    log = read_log(REPO / "tests" / "data" / "review_bench.mcap")
    for topic, field, _idx in FL.plotted_fields():
        if topic.startswith(S.TELEMETRY_PREFIX):
            continue
        ch = log.get(topic)
        assert ch is not None and len(ch), topic
        assert any(r.get(field) is not None for r in ch.records), (topic, field)
