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
* **phases and events** (``/phase``, ``/events`` as raw messages, ``/log`` in the log panel);
* **link**: the setpoint rate and the mocap rate and age (``/telemetry/link``, ``/telemetry/mocap``).

:func:`layout` builds it from the log's own channel names (:mod:`app.flightlog.schemas`), and a
test checks that every field it plots is in a schema and that the shipped file is this
function's output (``python -m app.flightlog.foxglove_layout > docs/foxglove/slung-layout.json``
writes it again).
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


def _plot(title: str, paths) -> dict:
    return {"title": title, "paths": [{"value": p, "enabled": True, "timestampMethod": "receiveTime", "label": lab}
                                      for p, lab in paths],
            "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True, "legendDisplay": "floating",
            "showPlotValuesInLegend": False, "isSynced": True, "xAxisVal": "timestamp", "sidebarDimension": 240}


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
            "cameraState": {"distance": 6.0, "perspective": True, "phi": 55.0, "thetaOffset": 45.0,
                            "targetOffset": [0.0, 0.0, 1.0], "target": [0.0, 0.0, 0.0],
                            "targetOrientation": [0.0, 0.0, 0.0, 1.0], "fovy": 45.0, "near": 0.01, "far": 500.0},
            "followMode": "follow-none", "followTf": "world",
            "scene": {"enableStats": False, "transforms": {"showLabel": True}},
            "transforms": {"frame:world": {"visible": True}, "frame:vehicle": {"visible": True}},
            "topics": {t: {"visible": True} for t in (S.TOPIC_SCENE, S.TOPIC_PATH_REFERENCE, S.TOPIC_PATH_LOAD)},
            "layers": {"grid": {"visible": True, "frameLocked": True, "label": "floor", "instanceId": "grid",
                                "layerId": "foxglove.Grid", "size": 6, "divisions": 12, "lineWidth": 1,
                                "color": "#248eff", "position": [0, 0, 0], "rotation": [0, 0, 0], "order": 1}},
        },
        "StateTransitions!phases": {"title": "phase", "paths": [{"value": f"{S.TOPIC_PHASE}.phase",
                                                                 "timestampMethod": "receiveTime"}],
                                    "isSynced": True},
        "RawMessages!events": {"topicPath": S.TOPIC_EVENTS, "diffEnabled": False, "expansion": "all"},
        "RosOut!log": {"searchTerms": [], "minLogLevel": 2},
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
    return {"configById": cfg, "globalVariables": {}, "userNodes": {}, "linkedGlobalVariables": [],
            "playbackConfig": {"speed": 1.0, "messageOrder": "receiveTime"},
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


def main() -> int:
    sys.stdout.write(json.dumps(layout(), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
