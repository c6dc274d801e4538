"""The Foxglove layout shipped with the project (``docs/foxglove/slung-layout.json``): the 3D
scene and the paper's Fig. 2 panels for a flight log or the live view.

In the Foxglove app: *Layouts > Import from file...*, pick the file, then open a log
(``flight_logs/*.mcap``) or connect to the live view (``slung fly --live``: *Open connection >
Foxglove WebSocket*, ``ws://HOST:8765``). The panels:

* **3D**: the world frame with the vehicle (``/tf``), the load, cable and reference marker
  (``/scene``), and the reference and load paths (``/path/reference``, ``/path/load``);
* **load position and reference** per axis (``/estimate`` against ``/reference``: Fig. 2 a-c);
* **tracking error** per axis (``/reference.load_err_m``: Fig. 2 d);
* **cable direction** n per axis (``/estimate.cable_dir``: Fig. 2 e) and the **tension**;
* **disturbance estimate** b_hat (``/controller.b_hat_n``: Fig. 2 f) and the **thrust**;
* **phases and events** (the phase of every tick, ``/controller.phase``, as state
  transitions; ``/events`` as raw messages, ``/log`` in the log panel);
* **link**: the setpoint rate and the mocap rate and age (``/telemetry/link``, ``/telemetry/mocap``).

:func:`layout` builds it from the log's own channel names (:mod:`app.flightlog.schemas`), and a
test checks that every field it plots is in a schema and that the shipped file is this
function's output (``python -m app.flightlog.foxglove_layout > docs/foxglove/slung-layout.json``
writes it again).

What the file follows, from the app's own source (Lichtblick, the open continuation of Foxglove
Studio, ``lichtblick-suite/lichtblick``; and ``foxglove/studio``, the last open Foxglove Studio):

* the import (``packages/suite-base/src/util/layout.ts``, ``validateLayoutData``) requires
  ``configById`` and ``globalVariables`` as objects and ``playbackConfig.speed`` as a number;
  ``userNodes`` must be an object if present and ``layout`` a string or an object
  (``react-mosaic`` split tree: ``first``, ``second``, ``direction``, ``splitPercentage``);
* a panel id is ``TYPE!suffix``; the types used here (``3D``, ``Plot``, ``StateTransitions``,
  ``RawMessages``, ``RosOut`` for the log panel) are in the panel catalogue
  (``packages/suite-base/src/panels/index.ts``);
* a panel's title is not ``title`` (no panel but the pie chart reads that) but the config key
  ``lichtblickPanelTitle`` in Lichtblick and ``foxglovePanelTitle`` in Foxglove Studio
  (``PANEL_TITLE_CONFIG_KEY`` in each one's ``util/layout.ts``): both are written, each app
  ignores the other's;
* a saved config is laid over the panel's default config key by key
  (``packages/suite-base/src/components/Panel.tsx``), so keys left out take their defaults.

The log's side is :func:`foxglove_schema_problems`: Foxglove reads a channel's JSON schema
into its message types and drops a channel whose schema it cannot read.
"""

from __future__ import annotations

import json
import sys

from app.flightlog import schemas as S

#: (panel title, [(message path, legend label)]): the time plots, in the order laid out
PLOTS: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = (
    ("load position and reference [m]", tuple(
        (f"{t}.{f}[{i}]", f"{lab} {ax}") for i, ax in enumerate("xyz")
        for t, f, lab in ((S.TOPIC_ESTIMATE, "load_pos_m", "p"), (S.TOPIC_REFERENCE, "load_ref_m", "p*")))),
    ("tracking error p - p* [m]", tuple((f"{S.TOPIC_REFERENCE}.load_err_m[{i}]", ax) for i, ax in enumerate("xyz"))),
    ("cable direction n [-]", tuple((f"{S.TOPIC_ESTIMATE}.cable_dir[{i}]", f"n {ax}") for i, ax in enumerate("xyz"))),
    ("tension [N]", ((f"{S.TOPIC_ESTIMATE}.tension_est_n", "estimated"), (f"{S.TOPIC_CONTROLLER}.tension_cmd_n",
                                                                           "commanded"))),
    ("disturbance estimate b_hat [N]", ((f"{S.TOPIC_CONTROLLER}.b_hat_n", "b_hat"),)),
    ("thrust [N]", ((f"{S.TOPIC_CONTROLLER}.thrust_n", "thrust"),)),
    ("link: setpoint rate [Hz], mocap rate [Hz] and age [ms]", (
        (f"{S.telemetry_topic('link')}.setpoint_rate_hz", "setpoints"),
        (f"{S.telemetry_topic('mocap')}.rate_hz", "mocap"), (f"{S.telemetry_topic('mocap')}.age_ms", "mocap age"))),
)


#: the config keys of a panel's title: Lichtblick's and Foxglove Studio's (``PANEL_TITLE_CONFIG_KEY``)
TITLE_KEYS = ("lichtblickPanelTitle", "foxglovePanelTitle")


def _title(title: str) -> dict:
    return {k: title for k in TITLE_KEYS}


def _plot(title: str, paths) -> dict:
    return {**_title(title), "paths": [{"value": p, "enabled": True, "timestampMethod": "receiveTime", "label": lab}
                                      for p, lab in paths],
            "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True, "legendDisplay": "floating",
            "showPlotValuesInLegend": False, "isSynced": True, "xAxisVal": "timestamp", "sidebarDimension": 240}


#: the paths' colours, those of the /scene markers they trail (app.flightlog.writer: the load
#: sphere orange, the reference sphere green), as #rrggbb
PATH_COLORS = {"reference": "#1ae64c", "load": "#ff8c00"}
#: the paths' line widths [m]: the reference wider, so that it shows around the load's path
#: where the load tracks it (within a centimetre the two lines would coincide)
PATH_LINE_WIDTH_M = {"reference": 0.035, "load": 0.015}


def _path_line(color: str, width_m: float) -> dict:
    """A foxglove.PosesInFrame topic of the 3D panel drawn as a line (the app draws one as a
    set of axes per pose unless told, ``PoseArrays.ts`` ``LayerSettingsPoseArray``), fading
    from the oldest pose to the newest."""
    return {"visible": True, "type": "line", "lineWidth": width_m, "gradient": [color + "4d", color + "ff"]}


def _column(ids: list[str]):
    """Panels stacked top to bottom in equal shares (Foxglove's binary split tree)."""
    if len(ids) == 1:
        return ids[0]
    return {"first": ids[0], "second": _column(ids[1:]), "direction": "column",
            "splitPercentage": round(100.0 / len(ids), 1)}


def layout() -> dict:
    """The layout (module docstring) as Foxglove's layout JSON."""
    cfg: dict = {
        "3D!slung": {
            # 3.5 m from the world origin: a bench flight (0.5 m circle at 1 m) fills the view
            # and the paper's 1 m circle still fits
            "cameraState": {"distance": 3.5, "perspective": True, "phi": 55.0, "thetaOffset": 45.0,
                            "targetOffset": [0.0, 0.0, 1.0], "target": [0.0, 0.0, 0.0],
                            "targetOrientation": [0.0, 0.0, 0.0, 1.0], "fovy": 45.0, "near": 0.01, "far": 500.0},
            **_title("3D: vehicle, load, cable, reference"),
            "followMode": "follow-none", "followTf": "world",
            # transform preloading: the vehicle's pose at any seek is the one /tf had then (without
            # it the app warns "Transform topics detected" and a seek shows the last one received)
            # no frame labels: the "world" label is drawn over everything near the origin, the
            # load on the floor and at lift-off included
            "scene": {"enableStats": False, "transforms": {"showLabel": False, "enablePreloading": True}},
            "transforms": {"frame:world": {"visible": True}, "frame:vehicle": {"visible": True}},
            "topics": {S.TOPIC_SCENE: {"visible": True},
                       **{t: _path_line(PATH_COLORS[k], PATH_LINE_WIDTH_M[k])
                          for t, k in ((S.TOPIC_PATH_REFERENCE, "reference"), (S.TOPIC_PATH_LOAD, "load"))}},
            "layers": {"grid": {"visible": True, "frameLocked": True, "label": "floor", "instanceId": "grid",
                                "layerId": "foxglove.Grid", "frameId": "world", "size": 6, "divisions": 12, "lineWidth": 1,
                                "color": "#248eff", "position": [0, 0, 0], "rotation": [0, 0, 0], "order": 1}},
        },
        # the phase of every tick (/controller), not the transitions (/phase): the panel draws a
        # state from one message to the next, so the last phase lasts to the end of the log
        "StateTransitions!phases": {**_title("phase"), "paths": [{"value": f"{S.TOPIC_CONTROLLER}.phase",
                                                                  "label": "phase", "enabled": True,
                                                                  "timestampMethod": "receiveTime"}],
                                    "isSynced": True},
        "RawMessages!events": {**_title("events"), "topicPath": S.TOPIC_EVENTS, "diffEnabled": False,
                               "expansion": "all"},
        # foxglove.Log levels: 2 = INFO and above
        "RosOut!log": {**_title("log"), "topicToRender": S.TOPIC_LOG, "searchTerms": [],
                       "minLogLevel": S.LOG_LEVEL["info"]},
    }
    plot_ids = []
    for i, (title, paths) in enumerate(PLOTS):
        pid = f"Plot!fig2{i}"
        cfg[pid] = _plot(title, paths)
        plot_ids.append(pid)
    left = {"first": "3D!slung", "second": {"first": "StateTransitions!phases",
                                            "second": {"first": "RawMessages!events", "second": "RosOut!log",
                                                       "direction": "row", "splitPercentage": 50},
                                            "direction": "column", "splitPercentage": 25},
            "direction": "column", "splitPercentage": 60}
    # (no "linkedGlobalVariables" or playbackConfig "messageOrder": older Studio's keys, which
    # neither app's LayoutData or PlaybackConfig has any more)
    return {"configById": cfg, "globalVariables": {}, "userNodes": {},
            "playbackConfig": {"speed": 1.0},
            "layout": {"first": left, "second": _column(plot_ids), "direction": "row", "splitPercentage": 45}}


def plotted_fields() -> list[tuple[str, str, int | None]]:
    """(topic, field, index or None) of every plotted path: what the layout needs the log to have."""
    out = []
    for _, paths in PLOTS:
        for p, _lab in paths:
            topic, rest = p.split(".", 1)
            field, idx = (rest[:-1].split("[") if rest.endswith("]") else (rest, None))
            out.append((topic, field, None if idx is None else int(idx)))
    return out


#: JSON-schema ``type`` values Foxglove reads as a scalar field (anything else, a list of types
#: such as ``["number", "null"]`` included, is refused)
_FOXGLOVE_SCALARS = ("boolean", "string", "number", "integer")


def foxglove_schema_problems(schema: dict, name: str = "") -> list[str]:
    """Why Foxglove cannot read ``schema`` (a channel's JSON schema), one line per field; empty
    when it can.

    Foxglove turns a ``jsonschema`` channel's schema into its message types when it opens the
    log or the live view (``parseJsonSchema`` in ``packages/mcap-support/src/parseJsonSchema.ts``,
    the same in ``lichtblick-suite/lichtblick`` and ``foxglove/studio``); if that fails, the
    channel is left out of the data source with an error alert
    (``McapIndexedIterableSource.ts``, ``FoxgloveWebSocketPlayer/index.ts``) and no panel can
    show it. Its rules: the root and every nested schema is ``"type": "object"`` (Foxglove
    Studio also needs its ``properties``); every property has one ``type`` of ``boolean``,
    ``string`` (``contentEncoding`` none or ``base64``), ``number``, ``integer``, ``object`` or
    ``array``, or is a ``oneOf`` of numeric ``const`` values; an array has ``items`` whose
    ``type`` is one of those scalars (a string without ``contentEncoding``) or ``object``. So no
    ``anyOf``, no ``enum`` without a ``type``, no list of types, no ``"null"``."""
    where = name or str(schema.get("title", "schema"))
    if schema.get("type") != "object":
        return [f"{where}: \"type\" is {schema.get('type')!r}, Foxglove needs \"object\""]
    props = schema.get("properties")
    if not isinstance(props, dict):
        return [f"{where}: an object without \"properties\" (Foxglove Studio cannot read it)"]
    out: list[str] = []
    for field, fs in props.items():
        at = f"{where}.{field}"
        if not isinstance(fs, dict):
            out.append(f"{at}: not a schema")
            continue
        if "oneOf" in fs:
            alts = fs["oneOf"]
            if not (isinstance(alts, list) and all(isinstance(a, dict) and isinstance(a.get("const"), (int, float))
                                                   and not isinstance(a.get("const"), bool) for a in alts)):
                out.append(f"{at}: oneOf whose alternatives are not all numeric const values")
            continue
        t = fs.get("type")
        if t == "string":
            if fs.get("contentEncoding") not in (None, "base64"):
                out.append(f"{at}: contentEncoding {fs.get('contentEncoding')!r}")
        elif t in _FOXGLOVE_SCALARS:
            pass
        elif t == "object":
            out += foxglove_schema_problems(fs, at)
        elif t == "array":
            items = fs.get("items")
            if not isinstance(items, dict):
                out.append(f"{at}: an array without \"items\"")
            elif items.get("type") == "object":
                out += foxglove_schema_problems(items, at + "[]")
            elif items.get("type") not in _FOXGLOVE_SCALARS:
                out.append(f"{at}[]: items \"type\" {items.get('type')!r} (Foxglove needs one of "
                           f"{', '.join(_FOXGLOVE_SCALARS)} or object)")
            elif items.get("type") == "string" and items.get("contentEncoding") is not None:
                out.append(f"{at}[]: contentEncoding on array items")
        else:
            kind = ("a list of types" if isinstance(t, list) else "anyOf" if "anyOf" in fs else
                    "enum without a type" if "enum" in fs else "no type" if t is None else "unknown type")
            out.append(f"{at}: \"type\" {t!r} ({kind}; Foxglove needs one of {', '.join(_FOXGLOVE_SCALARS)}, "
                       "object or array)")
    return out


def layout_topics() -> list[str]:
    """Every topic a panel of :func:`layout` reads (plotted paths, state transitions, raw
    messages, the log panel, and the 3D panel's topics with its transforms), sorted."""
    cfg = layout()["configById"]
    out = {t for t, _f, _i in plotted_fields()} | {S.TOPIC_TF, S.TOPIC_LOG}
    out |= set(cfg["3D!slung"]["topics"])
    out |= {p["value"].split(".", 1)[0] for p in cfg["StateTransitions!phases"]["paths"]}
    out.add(cfg["RawMessages!events"]["topicPath"])
    out.add(cfg["RosOut!log"]["topicToRender"])
    return sorted(out)


def main() -> int:
    sys.stdout.write(json.dumps(layout(), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
