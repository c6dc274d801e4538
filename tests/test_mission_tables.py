"""app.core.mission_tables: the tables `slung fly` flies, put together from its files and flags."""

from __future__ import annotations

import pytest

from app.core.mission_tables import mission_tables, with_start

HOLD = {"kind": "hold", "position_m": [0.0, 0.0, 1.0], "duration_s": 5.0}
WAYPOINTS = {"kind": "waypoints", "points_m": [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]]}


def test_the_flags_reference_goes_into_the_configs_mission():
    config = ({"flight": {"load_mass_kg": 0.2}, "mission": {"start": "hanging"}}, "lab.toml")
    data, label = mission_tables("hover", config=config, mission_file=None, reference=HOLD)
    assert label == "lab.toml"
    assert data == {"flight": {"load_mass_kg": 0.2}, "mission": {"start": "hanging", "reference": HOLD}}
    assert config[0]["mission"] == {"start": "hanging"}  # the config's tables are not changed
    data, label = mission_tables("circle", config=None, mission_file=None, reference=HOLD)
    assert (data, label) == ({"mission": {"reference": HOLD}}, "circle")


def test_a_mission_file_goes_on_top_of_the_config_table_by_table():
    config = ({"flight": {"load_mass_kg": 0.2}, "mission": {"start": "hanging", "land_after": False}}, "c.toml")
    mfile = ({"mission": {"reference": WAYPOINTS, "land_after": True}, "vehicle": {"mass_kg": 1.5}}, "m.toml")
    data, label = mission_tables("waypoints", config=config, mission_file=mfile, reference=None)
    assert label == "m.toml"
    assert data["mission"] == {"start": "hanging", "land_after": True, "reference": WAYPOINTS}
    assert data["flight"] == {"load_mass_kg": 0.2} and data["vehicle"] == {"mass_kg": 1.5}
    alone, _ = mission_tables("mission", config=None, mission_file=mfile, reference=None)
    assert alone is mfile[0]


def test_a_file_that_cannot_be_flown_as_asked_names_itself():
    with pytest.raises(ValueError, match=r"^m.toml: the file has no \[mission\] table$"):
        mission_tables("mission", config=None, mission_file=({"flight": {}}, "m.toml"), reference=None)
    with pytest.raises(ValueError, match=r"m.toml: mission.reference.kind must be \"waypoints\".*got 'hold'"):
        mission_tables("waypoints", config=None, mission_file=({"mission": {"reference": HOLD}}, "m.toml"),
                       reference=None)
    with pytest.raises(ValueError, match=r"^x.toml: mission must be a table$"):
        with_start({"mission": "hover"}, "x.toml", start=None, setdown_xy_m=None)


@pytest.mark.parametrize("start, initial", [(None, "landed"), ("floor", "landed"), ("hanging", "hanging")])
def test_the_plant_starts_as_the_mission_does(start, initial):
    data = with_start({"mission": {"reference": HOLD}, "scenario": {"duration_s": 9.0}}, "x", start=start,
                      setdown_xy_m=[0.5, -0.5] if start else None)
    assert data["scenario"] == {"duration_s": 9.0, "initial": initial}
    assert data["mission"].get("start") == start
    assert data["mission"].get("setdown_xy_m") == ([0.5, -0.5] if start else None)
