"""The tables a flight flies, put together from what the operator gave: a configuration file's
tables, a mission (or waypoints) file's, the reference the command line's flags describe, and
the start and set-down the flags override. Pure: the files are read, and the lab's tables
merged under these, by the caller (``slung fly``, :func:`app.commands.fly.build_plan`); the
result is the scenario format :func:`sim.scenarios.loader.scenario_from_dict` reads. A table
that cannot be flown as given is a ValueError naming the file it came from.
"""

from __future__ import annotations

#: the missions whose reference comes from a file (the others' from the flags)
FILE_KINDS = ("waypoints", "mission")


def mission_tables(kind: str, *, config: tuple[dict, str] | None, mission_file: tuple[dict, str] | None,
                   reference: dict | None) -> tuple[dict, str]:
    """``(tables, label)``: the ``config`` file's tables ``(tables, label)`` (None: no file) with
    the mission of ``mission_file`` ``(tables, label)`` on top (kinds :data:`FILE_KINDS`; the
    file's other tables too), or, without a mission file, with ``reference`` as the mission's
    reference. ``label`` names where the mission came from (the file, or ``kind``)."""
    data, label = config if config is not None else ({}, kind)
    if mission_file is not None:
        fdata, flabel = mission_file
        if "mission" not in fdata:
            raise ValueError(f"{flabel}: the file has no [mission] table")
        ref = fdata["mission"].get("reference") if isinstance(fdata["mission"], dict) else None
        if kind == "waypoints" and not (isinstance(ref, dict) and ref.get("kind") == "waypoints"):
            got = ref.get("kind") if isinstance(ref, dict) else None
            raise ValueError(f"{flabel}: mission.reference.kind must be \"waypoints\" for `slung fly waypoints`, got {got!r}")
        if config is not None:
            # the file's mission on top of the config's tables
            data = {**data, **{k: v for k, v in fdata.items() if k != "mission"}}
            base = dict(data.get("mission", {}))
            base.update(fdata["mission"])
            data["mission"] = base
        else:
            data = fdata
        label = flabel
    else:
        mission = dict(data.get("mission", {}))
        mission["reference"] = reference
        data = {**data, "mission": mission}
    return data, label


def with_start(data: dict, label: str, *, start: str | None, setdown_xy_m: list | None) -> dict:
    """``data`` with the flags' ``start`` and ``setdown_xy_m`` (None: the file's) in its mission,
    and the plant's initial state following the mission's start (a config written for the other
    start would otherwise be refused for a mismatch the operator did not ask for)."""
    mission = data["mission"]
    if not isinstance(mission, dict):
        raise ValueError(f"{label}: mission must be a table")
    if start is not None:
        mission["start"] = start
    if setdown_xy_m is not None:
        mission["setdown_xy_m"] = setdown_xy_m
    start = mission.get("start", "floor")
    scen = dict(data.get("scenario", {}))
    scen["initial"] = "landed" if start == "floor" else "hanging"
    data["scenario"] = scen
    return data
