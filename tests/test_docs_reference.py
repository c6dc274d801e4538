"""The generated documentation pages (app/docs_reference.py) cannot drift from the code.

* the committed files equal a fresh generation;
* every key of the loader's tables, of the mission tables, of the simulated plant and of the lab
  file appears in the configuration reference, every subcommand (and sub-command) in the CLI
  reference, every channel and telemetry kind in the log-channel reference;
* the bounds the key tables state are the ones the parsers enforce: a value just outside each
  stated bound is refused naming the key, the bound itself (or just inside it) is taken;
* the PX4 parameter file has QGroundControl's format and holds the lab profile's values.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import math
import re

import pytest

from app import cli, docs_reference
from app.core import mission as mission_mod
from app.core import px4_lab
from app.core.validation import KeySpec
from app.flightlog import schemas
from app.plumbing import labfile
from app.runtime.app import RuntimeConfig
from sim.physics import params as plant
from sim.scenarios import loader

REPO = docs_reference.REPO


@pytest.fixture(scope="module")
def fresh() -> dict[str, str]:
    return docs_reference.generated()


def test_committed_files_equal_a_fresh_generation(fresh):
    stale = [rel for rel, text in fresh.items()
             if not (REPO / rel).is_file() or (REPO / rel).read_text(encoding="utf-8") != text]
    assert not stale, f"out of date: {stale}; run `python -m app.docs_reference` and commit"
    assert docs_reference.main(["--check"]) == 0


def test_check_mode_names_a_stale_file(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(docs_reference, "REPO", tmp_path)
    assert docs_reference.main(["--check"]) == 1
    assert docs_reference.CONFIGURATION in capsys.readouterr().err
    assert docs_reference.main([]) == 0
    assert docs_reference.main(["--check"]) == 0


def _row_keys(md: str, heading: str) -> set[str]:
    """The first-column keys of the table under ``### heading`` (up to the next heading)."""
    m = re.search(rf"^#+ {re.escape(heading)}\n(.*?)(?=^#+ |\Z)", md, re.S | re.M)
    assert m, f"no section {heading!r}"
    return set(re.findall(r"^\| `([^`]+)` \|", m.group(1), re.M))


SPEC_TABLES = {
    "`[scenario]`": loader.SCENARIO_KEYS, "`[flight]`": loader.FLIGHT_KEYS,
    "`[flight.gains]`": loader.GAIN_KEYS, "`[flight.estimator]`": loader.ESTIMATOR_KEYS,
    "`[flight.limits]`": loader.LIMIT_KEYS, "`[flight.watchdog]`": loader.WATCHDOG_KEYS,
    "`[battery]`": loader.BATTERY_KEYS, "`[link]`": loader.LINK_KEYS, "`[montecarlo]`": loader.MONTECARLO_KEYS,
    "`[mission]`": mission_mod.MISSION_KEYS, "`[mission.reference]`": mission_mod.REFERENCE_KEYS,
    "`[mission.geofence]`": mission_mod.GEOFENCE_KEYS, "`[mission.profile]`": mission_mod.PROFILE_KEYS,
}


def test_every_loader_key_is_in_the_configuration_reference(fresh):
    md = fresh[docs_reference.CONFIGURATION]
    for heading, specs in SPEC_TABLES.items():
        assert _row_keys(md, heading) == set(specs), heading
    # the tables are the parsers' own: the key sets they check against
    assert set(loader.FLIGHT_KEYS) == loader._FLIGHT_KEYS and set(loader.SCENARIO_KEYS) == loader._SCEN_KEYS
    assert set(mission_mod.PROFILE_KEYS) == set(mission_mod.FlightProfile.__dataclass_fields__)
    assert set().union(*mission_mod._REF_KEYS.values()) | {"blend_s"} == set(mission_mod.REFERENCE_KEYS)
    # every top-level table of the format has its section
    for table in loader._TOP - {"dt_s"}:
        assert f"### `[{table}]`" in md, table
    # the simulated plant: every field of every section, and the schedule / occlusion entries
    for section, cls in plant._SECTIONS.items():
        keys = {f.name for f in dataclasses.fields(cls)}
        assert _row_keys(md, f"`[{section}]`") == keys, section
    assert _row_keys(md, "`[[disturbance.schedule]]`") == {f.name for f in dataclasses.fields(plant.ScheduledChange)}
    assert _row_keys(md, "`[[mocap.occlusions]]`") == {f.name for f in dataclasses.fields(plant.Occlusion)}
    assert _row_keys(md, "`dt_s`") == {"dt_s"}
    # the lab file: every key of every table
    for table, keys in labfile.MAP.items():
        assert _row_keys(md, f"`[{table}]` (lab file)") == set(keys), table


def test_every_key_has_a_unit_column_filled_where_its_name_has_one(fresh):
    md = fresh[docs_reference.CONFIGURATION]
    rows = re.findall(r"^\| `([a-z_0-9]+)` \| ([^|]*) \|", md, re.M)
    missing = [k for k, unit in rows if docs_reference.unit_of_name(k) and not unit.strip()]
    assert not missing, f"keys whose name has a unit but whose row has none: {missing}"


def test_every_subcommand_is_in_the_cli_reference(fresh):
    md = fresh[docs_reference.CLI]
    for name in cli.SUBCOMMANDS:
        assert f"## `slung {name}`" in md, name
        parser = docs_reference._parser(name)
        for a in parser._actions:
            if isinstance(a, argparse._SubParsersAction):
                for sub_name, sub in a.choices.items():
                    assert f"### `slung {name} {sub_name}`" in md, (name, sub_name)
                    for sa in sub._actions:
                        if sa.help == argparse.SUPPRESS:
                            continue  # (a test hook, hidden from --help as well)
                        for opt in sa.option_strings:
                            if opt.startswith("--") and opt != "--help":
                                assert f"`{opt}" in md, (name, sub_name, opt)
            for opt in a.option_strings if a.help != argparse.SUPPRESS else ():
                if opt.startswith("--") and opt != "--help":
                    assert f"`{opt}" in md, (name, opt)


def test_every_channel_is_in_the_log_channel_reference(fresh):
    md = fresh[docs_reference.LOG_CHANNELS]
    topics = list(schemas.CHANNELS) + [schemas.TELEMETRY_PREFIX + k for k in schemas.TELEMETRY_FIELDS]
    for topic in topics:
        assert f"### `{topic}`" in md, topic
    for topic, ch in schemas.CHANNELS.items():
        fields = _row_keys(md, f"`{topic}`")
        assert set(ch.schema["properties"]) <= fields, topic
        assert f"`{ch.schema_name}`" in md
    for kind, fields in schemas.TELEMETRY_FIELDS.items():
        assert set(fields) | {"t_ns"} <= _row_keys(md, f"`{schemas.TELEMETRY_PREFIX}{kind}`"), kind
    # units come with the fields: the flight clock and a position
    assert re.search(r"^\| `t_ns` \| integer \| ns \|", md, re.M)
    assert re.search(r"^\| `load_pos_m` \| array\[3\] of number or null \| m \|", md, re.M)


def test_the_mkdocs_nav_lists_the_generated_pages():
    nav = (REPO / "mkdocs.yml").read_text()
    for rel in (docs_reference.CONFIGURATION, docs_reference.CLI, docs_reference.LOG_CHANNELS):
        assert rel.removeprefix("docs/") in nav, rel


# ------------------------------------------------------------------ stated bounds are enforced
def _mission() -> dict:
    return {"mission": {"start": "hanging", "reference": {"kind": "hold", "position_m": [0, 0, 1.5],
                                                          "duration_s": 5.0}}}


def _edge_values(spec: KeySpec) -> list[tuple[float, bool]]:
    """(value, accepted?) just around each stated bound."""
    out = []
    for b, is_lo in ((spec.lo, True), (spec.hi, False)):
        if b is None:
            continue
        step = max(abs(b) * 1e-3, 1e-6) if spec.kind != "integer" else 1
        open_ = spec.lo_open if is_lo else spec.hi_open
        outside = b - step if is_lo else b + step
        inside = b + step if is_lo else b - step
        out += [(outside, False), (b, not open_), (inside, True)]
    return out


def _placed(path: tuple[str, ...], key: str, value) -> dict:
    data = _mission()
    node = data
    for p in path:
        node = node.setdefault(p, {})
    node[key] = value
    return data


NUMBER_TABLES = [
    (("scenario",), loader.SCENARIO_KEYS), (("flight",), loader.FLIGHT_KEYS), (("flight", "gains"), loader.GAIN_KEYS),
    (("flight", "estimator"), loader.ESTIMATOR_KEYS), (("flight", "limits"), loader.LIMIT_KEYS),
    (("flight", "watchdog"), loader.WATCHDOG_KEYS), (("battery",), loader.BATTERY_KEYS),
    (("mission",), mission_mod.MISSION_KEYS), (("mission", "profile"), mission_mod.PROFILE_KEYS),
]
#: keys another key bounds too (their ``limits``): the other key's value set beside the edge, and
#: whether the pair holds (battery: start_pct > reserve_pct); an edge where it does not is refused
COUPLED = {("battery", "start_pct"): ({"reserve_pct": 0.0}, lambda v: v > 0.0),
           ("battery", "reserve_pct"): ({"start_pct": 100.0}, lambda v: v < 100.0),
           # (the drag flown must fit under the estimate's bound: with none configured, any bound does)
           ("flight", "vehicle_drag_max_n_s_m"): ({"vehicle_drag_n_s_m": 0.0}, lambda v: True)}


@pytest.mark.parametrize("path,key", [(p, k) for p, specs in NUMBER_TABLES for k, s in specs.items()
                                      if s.kind in ("number", "integer") and (s.lo is not None or s.hi is not None)])
def test_stated_bounds_are_the_parsers(path, key):
    specs = dict(NUMBER_TABLES)[path]
    spec = specs[key]
    name = ".".join(path + (key,))
    for value, accepted in _edge_values(spec):
        if spec.kind == "integer":
            value = int(value)
        data = _placed(path, key, value)
        others, pair_holds = COUPLED.get((path[-1], key), ({}, lambda v: True))
        data[path[0]].update(others)
        accepted = accepted and pair_holds(value)
        if path == ("scenario",) and key == "control_rate_hz":
            data["dt_s"] = 0.001  # (at most 1/dt_s = 1000 Hz: the edge checked here is > 0)
        if accepted:
            try:
                loader.scenario_from_dict(copy.deepcopy(data))
            except ValueError as e:  # a refusal elsewhere is allowed only if it does not name this key
                assert name not in str(e), f"{name} = {value!r} is inside the stated bounds but refused: {e}"
        else:
            with pytest.raises(ValueError, match=re.escape(name)):
                loader.scenario_from_dict(copy.deepcopy(data))


def test_stated_reference_bounds_are_the_parsers():
    for key in ("radius_m", "rev_per_s"):
        spec = mission_mod.REFERENCE_KEYS[key]
        for value, accepted in _edge_values(spec):
            ref = {"kind": "circle", "center_m": [0, 0, 1.5], "radius_m": 0.5, "rev_per_s": 0.1, "duration_s": 5.0,
                   key: value}
            if accepted:
                mission_mod.reference_from_dict(ref)
            else:
                with pytest.raises(ValueError, match=f"mission.reference.{key}"):
                    mission_mod.reference_from_dict(ref)


def test_lab_rules_are_the_lab_files_messages(tmp_path):
    for key, bad in (("mass_kg", -1), ("autopilot_sysid", 0), ("enabled", 1), ("min_m", [0, 0]), ("mass_kg", 1442),
                     ("latency_s", 6.5), ("cable_length_m", 50), ("drag_n_s_m", -0.1)):
        table = next(t for t, keys in labfile.MAP.items() if key in keys)
        p = tmp_path / "slung.toml"
        p.write_text(f"[{table}]\n{key} = {bad!r}\n".replace("'", '"').replace("True", "true"))
        if key == "min_m":
            p.write_text(f"[{table}]\nmin_m = [0, 0]\nmax_m = [1, 1, 1]\n")
        with pytest.raises(ValueError, match=re.escape(f"[{table}] {key} must be {labfile.rule_of(key, table)}")):
            labfile.read_lab(p)


# ------------------------------------------------------------------ the PX4 parameter file
def test_px4_params_file_is_qgroundcontrols_format_with_the_lab_profile(fresh):
    text = fresh[docs_reference.PX4_PARAMS]
    lines = text.splitlines()
    assert lines[0] == "# Onboard parameters for Vehicle 1"
    assert "# Vehicle-Id Component-Id Name Value Type" in lines
    rows = [ln.split("\t") for ln in lines if ln and not ln.startswith("#")]
    assert all(len(r) == 5 for r in rows), rows
    got = {r[2]: (r[0], r[1], r[3], int(r[4])) for r in rows}
    want = {r.name: r for r in px4_lab.LAB_PROFILE}
    rt = RuntimeConfig()
    assert set(got) == set(want) | {"COM_OF_LOSS_T", "COM_OBL_RC_ACT"}
    for name, (sysid, compid, value, ptype) in got.items():
        assert (sysid, compid) == ("1", "1")
        if name in want:
            r = want[name]
            assert ptype == (6 if r.is_int else 9), name
            assert r.fits(float(value), mocap_latency_ms=0.0), (name, value)
            assert float(value) == float(r.want)
    assert float(got["COM_OF_LOSS_T"][2]) == rt.offboard_loss_timeout_s and got["COM_OF_LOSS_T"][3] == 9
    assert int(got["COM_OBL_RC_ACT"][2]) == rt.offboard_loss_action and got["COM_OBL_RC_ACT"][3] == 6
    # the check the app makes before arming passes on the file's values
    checks = px4_lab.check_profile({n: float(v[2]) for n, v in got.items()}, mocap_latency_ms=0.0)
    assert all(c.ok for c in checks), [c.text for c in checks if not c.ok]
    assert math.isfinite(float(got["EKF2_EV_DELAY"][2]))


def test_lab_setup_links_the_params_file():
    assert "px4/slung-lab.params" in (REPO / "docs/lab-setup.md").read_text()


def test_lab_setup_names_every_parameter_of_the_profile():
    text = (REPO / "docs/lab-setup.md").read_text()
    for name in [r.name for r in px4_lab.LAB_PROFILE] + ["COM_OF_LOSS_T", "COM_OBL_RC_ACT"]:
        assert f"`{name}`" in text, name


# ------------------------------------------------------------------ the layer picture of Design
def test_the_design_pages_layer_picture_is_the_import_direction_tests_table():
    import test_import_direction as imports

    text = (REPO / "docs/design.md").read_text()
    block = text.split("## The layers and their one-way imports", 1)[1].split("```text", 1)[1].split("```", 1)[0]
    rows = re.findall(r"^ │ ([a-z0-9_.]+)\s*│(?:──►|   ) ([^\n]*)", block, re.M)
    order = [name for name, _ in rows]
    assert sorted(order) == sorted(imports.ALLOWED), "every layer once in the picture"
    for i, (name, targets) in enumerate(rows):
        drawn = {t.strip() for t in targets.split(",") if t.strip() and t.strip() != "nothing of the project"}
        assert drawn == imports.ALLOWED[name] - {name}, (name, sorted(drawn), sorted(imports.ALLOWED[name]))
        assert all(order.index(t) > i for t in drawn), f"{name}: an arrow points up the stack"


def test_the_readmes_links_into_the_docs_exist_and_it_stays_short():
    text = (REPO / "README.md").read_text()
    assert len(text.encode()) <= 15_000
    links = re.findall(r"\]\(((?:docs/)[^)#]+)(?:#[^)]*)?\)", text)
    assert links, "the README links into the docs"
    missing = [p for p in links if not (REPO / p).exists()]
    assert not missing, missing


def test_the_pages_read_the_same_from_any_checkout(fresh, monkeypatch):
    for rel, text in fresh.items():
        assert str(REPO) not in text, f"{rel} holds this checkout's path"
    # and from any terminal: the CLI's usage lines are formatted at one width
    monkeypatch.setenv("COLUMNS", "40")
    assert docs_reference.cli_md() == fresh[docs_reference.CLI]
