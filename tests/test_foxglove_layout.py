"""The shipped Foxglove layout (app.flightlog.foxglove_layout, docs/foxglove/slung-layout.json):
every plotted path is a field of a log channel's schema, the shipped file is the generator's
output, and a real bench log has data on every plotted channel."""

import json
import re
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


# --------------------------------------------------------------------------------------------
# the layout against the Foxglove app's own source: Lichtblick (lichtblick-suite/lichtblick, the
# open continuation of Foxglove Studio) and the last open Foxglove Studio (foxglove/studio)

#: panel types of the app's catalogue (lichtblick: packages/suite-base/src/panels/index.ts,
#: ``getBuiltin``; the map panel's type is lower-case "map", the log panel's the legacy "RosOut")
PANEL_TYPES = {"3D", "DiagnosticStatusPanel", "DiagnosticSummary", "Image", "Indicator", "Gauge", "Teleop", "map",
               "Parameters", "Plot", "PieChart", "Publish", "CallService", "RawMessages", "RawMessagesVirtual",
               "RosOut", "StateTransitions", "Table", "TopicGraph", "SourceInfo", "GlobalVariableSliderPanel",
               "NodePlayground", "Tab", "PlaybackPerformance"}
TITLE_KEYS = {"lichtblickPanelTitle", "foxglovePanelTitle"}  # PANEL_TITLE_CONFIG_KEY, util/layout.ts of each
#: config keys per panel type (lichtblick: Plot/utils/config.ts PlotConfig, StateTransitions/types.ts
#: StateTransitionConfig, RawMessagesCommon/types.ts RawMessagesPanelConfig, Log/types.ts Config,
#: ThreeDeeRender/IRenderer.ts RendererConfig), plus the title keys
PANEL_KEYS = {
    "Plot": {"paths", "minXValue", "maxXValue", "minYValue", "maxYValue", "showLegend", "legendDisplay",
             "showPlotValuesInLegend", "showXAxisLabels", "showYAxisLabels", "isSynced", "xAxisVal", "xAxisPath",
             "xAxisLabel", "yAxisLabel", "followingViewWidth", "sidebarDimension"},
    "StateTransitions": {"isSynced", "paths", "xAxisMaxValue", "xAxisMinValue", "xAxisRange", "xAxisLabel",
                         "showPoints"},
    "RawMessages": {"diffEnabled", "diffMethod", "diffTopicPath", "expansion", "showFullMessageForDiff", "topicPath",
                    "fontSize"},
    "RosOut": {"searchTerms", "minLogLevel", "topicToRender", "nameFilter"},
    "3D": {"cameraState", "followTf", "followMode", "scene", "publish", "transforms", "topics", "layers", "imageMode"},
}
PLOT_PATH_KEYS = {"value", "enabled", "color", "label", "timestampMethod", "showLine", "lineSize"}
STATE_PATH_KEYS = {"value", "enabled", "color", "label", "timestampMethod"}
TIMESTAMP_METHODS = {"receiveTime", "headerStamp"}  # util/time.ts TimestampMethod
X_AXIS_VALS = {"timestamp", "index", "custom", "currentCustom"}  # PlotXAxisVal
LEGEND_DISPLAYS = {"floating", "top", "left", "none"}  # PlotLegendDisplay
CAMERA_KEYS = {"distance", "perspective", "phi", "target", "targetOffset", "targetOrientation", "thetaOffset", "fovy",
               "near", "far"}  # ThreeDeeRender/camera.ts CameraState
FOLLOW_MODES = {"follow-pose", "follow-position", "follow-none"}  # IRenderer.ts FollowMode
#: a foxglove.PosesInFrame topic's settings (ThreeDeeRender/renderables/PoseArrays.ts
#: LayerSettingsPoseArray, with BaseSettings' visible and frameLocked) and its display types
POSE_ARRAY_KEYS = {"visible", "frameLocked", "type", "axisScale", "arrowScale", "lineWidth", "gradient"}
POSE_ARRAY_TYPES = {"axis", "arrow", "line"}
#: IRenderer.ts RendererConfig scene.transforms
SCENE_TRANSFORM_KEYS = {"editable", "showLabel", "labelSize", "axisScale", "lineWidth", "lineColor", "enablePreloading",
                        "maxPreloadMessages"}
#: what the 3D panel draws, by schema name (ThreeDeeRender/foxglove.ts): the transforms it always
#: subscribes to (Renderer.ts, shouldSubscribe true), the others when their topic is visible
DRAWN_SCHEMAS = {"foxglove.SceneUpdate", "foxglove.PosesInFrame"}
# a message path: a topic (slash-separated ids), then .field or .field[index] parts
# (packages/message-path/src/grammar.ne, without the slices, filters and variables this layout
# does not use)
_ID = r"[a-zA-Z0-9_-]+"
PATH_RE = re.compile(rf"^(?P<topic>(/{_ID})+)(?P<rest>(\.{_ID}(\[\d+\])?)+)$")


def _channel(topic: str) -> S.ChannelSpec:
    return S.CHANNELS[topic] if topic in S.CHANNELS else S.telemetry_channel(topic[len(S.TELEMETRY_PREFIX):])


def test_the_layout_passes_the_apps_import_check():
    # validateLayoutData (lichtblick packages/suite-base/src/util/layout.ts); LayoutData
    # (context/CurrentLayoutContext/actions.ts) and PlaybackConfig (types/panels.ts, the same in
    # foxglove/studio packages/studio-base/src/types/panels.ts: {speed})
    lay = FL.layout()
    assert isinstance(lay["configById"], dict) and isinstance(lay["globalVariables"], dict)
    assert isinstance(lay["playbackConfig"]["speed"], float) and set(lay["playbackConfig"]) == {"speed"}
    assert isinstance(lay["userNodes"], dict) and isinstance(lay["layout"], dict)
    assert set(lay) <= {"configById", "layout", "globalVariables", "playbackConfig", "userNodes", "version"}


def test_every_panel_is_a_known_type_with_its_own_config_keys_and_a_title():
    for pid, cfg in FL.layout()["configById"].items():
        ptype, _, suffix = pid.partition("!")
        assert ptype in PANEL_TYPES and suffix, pid
        assert set(FL.TITLE_KEYS) == TITLE_KEYS and all(isinstance(cfg[k], str) and cfg[k] for k in TITLE_KEYS), pid
        assert cfg[FL.TITLE_KEYS[0]] == cfg[FL.TITLE_KEYS[1]], pid
        assert "title" not in cfg, pid  # read by no panel used here (only PieChart reads "title")
        assert set(cfg) - TITLE_KEYS <= PANEL_KEYS[ptype], (pid, set(cfg) - TITLE_KEYS - PANEL_KEYS[ptype])


def test_plot_and_state_transition_series_have_the_apps_shape_and_parse_as_message_paths():
    cfg = FL.layout()["configById"]
    n = 0
    for pid, c in cfg.items():
        ptype = pid.split("!")[0]
        if ptype not in ("Plot", "StateTransitions"):
            continue
        assert c["isSynced"] is True
        if ptype == "Plot":
            assert c["xAxisVal"] in X_AXIS_VALS and c["legendDisplay"] in LEGEND_DISPLAYS
        for p in c["paths"]:
            assert set(p) <= (PLOT_PATH_KEYS if ptype == "Plot" else STATE_PATH_KEYS), (pid, p)
            assert p["enabled"] is True and p["timestampMethod"] in TIMESTAMP_METHODS and p["label"], (pid, p)
            # the log's messages have no header stamp: the time is the MCAP log time
            assert p["timestampMethod"] == "receiveTime"
            m = PATH_RE.match(p["value"])
            assert m, (pid, p["value"])
            field = m["rest"][1:].split("[")[0]
            props = _channel(m["topic"]).schema["properties"]
            assert field in props, (pid, p["value"])
            n += 1
    assert n == sum(len(paths) for _, paths in FL.PLOTS) + 1
    # the phase is a string field written on every tick
    (st,) = cfg["StateTransitions!phases"]["paths"]
    topic, field = st["value"].split(".")
    assert _channel(topic).schema["properties"][field] == S.STR and field in _channel(topic).schema["required"]


def test_the_3d_panel_shows_topics_of_the_schemas_it_draws():
    c = FL.layout()["configById"]["3D!slung"]
    assert set(c["cameraState"]) == CAMERA_KEYS and c["followMode"] in FOLLOW_MODES
    assert len(c["cameraState"]["target"]) == 3 and len(c["cameraState"]["targetOrientation"]) == 4
    assert c["topics"] and all(v["visible"] is True for v in c["topics"].values())
    for topic, settings in c["topics"].items():
        assert _channel(topic).schema_name in DRAWN_SCHEMAS, topic
        if _channel(topic).schema_name == "foxglove.PosesInFrame":
            # a path is drawn as a line (the app's default for PosesInFrame is a set of axes per
            # pose, a thick ribbon over the scene): LayerSettingsPoseArray (renderables/PoseArrays.ts)
            assert set(settings) <= POSE_ARRAY_KEYS and settings["type"] in POSE_ARRAY_TYPES, (topic, settings)
            assert settings["type"] == "line" and 0 < settings["lineWidth"] <= 0.05, (topic, settings)
            assert len(settings["gradient"]) == 2 and all(re.fullmatch(r"#[0-9a-f]{8}", g)
                                                          for g in settings["gradient"]), settings
        else:
            assert settings == {"visible": True}, (topic, settings)
    assert c["scene"]["transforms"]["enablePreloading"] is True  # IRenderer.ts scene.transforms
    # the frame labels off: the app draws the "world" label over the load near the origin
    assert c["scene"]["transforms"]["showLabel"] is False
    assert set(c["scene"]["transforms"]) <= SCENE_TRANSFORM_KEYS
    assert _channel(S.TOPIC_TF).schema_name == "foxglove.FrameTransform"
    # the frames it names are the ones the log's transforms and entities use (writer: world -> vehicle)
    assert c["followTf"] == "world" and set(c["transforms"]) == {"frame:world", "frame:vehicle"}
    (grid,) = c["layers"].values()
    assert grid["layerId"] == "foxglove.Grid" and grid["frameId"] == "world"


def test_the_log_panel_reads_the_foxglove_log_channel():
    c = FL.layout()["configById"]["RosOut!log"]
    assert c["topicToRender"] == S.TOPIC_LOG and _channel(S.TOPIC_LOG).schema_name == "foxglove.Log"
    assert c["minLogLevel"] == 2  # LogLevel.INFO (Log/types.ts)
    assert FL.layout()["configById"]["RawMessages!events"]["topicPath"] in S.CHANNELS


def test_foxglove_schema_problems_follows_the_apps_json_schema_reader():
    # the cases of packages/mcap-support/src/parseJsonSchema.ts (both apps)
    ok = {"type": "object", "properties": {
        "b": {"type": "boolean"}, "s": {"type": "string"}, "raw": {"type": "string", "contentEncoding": "base64"},
        "x": {"type": "number"}, "i": {"type": "integer", "minimum": 0},
        "lvl": {"oneOf": [{"title": "A", "const": 1}, {"title": "B", "const": 2}]},
        "v": {"type": "array", "items": {"type": "number"}},
        "o": {"type": "object", "properties": {"y": {"type": "number"}}},
        "oo": {"type": "array", "items": {"type": "object", "properties": {"z": {"type": "string"}}}}}}
    assert FL.foxglove_schema_problems(ok, "X") == []
    for bad in ({"type": ["number", "null"]}, {"anyOf": [{"type": "number"}, {"type": "null"}]},
                {"enum": ["a", None]}, {"type": "null"}, {"type": "array", "maxItems": 0},
                {"type": "array", "items": {"type": ["number", "null"]}}, {"oneOf": [{"const": "a"}]},
                {"type": "string", "contentEncoding": "hex"}, {"type": "object"},
                {"type": "object", "properties": {"w": {"type": ["string", "null"]}}}):
        probs = FL.foxglove_schema_problems({"type": "object", "properties": {"f": bad}}, "X")
        assert len(probs) == 1 and probs[0].startswith("X.f"), (bad, probs)
    assert FL.foxglove_schema_problems({"type": "array"}, "X")


def test_the_well_known_channels_foxglove_reads_as_is():
    for topic in (S.TOPIC_TF, S.TOPIC_PATH_REFERENCE, S.TOPIC_PATH_LOAD, S.TOPIC_LOG, S.TOPIC_EVENTS):
        assert FL.foxglove_schema_problems(S.CHANNELS[topic].schema) == [], topic


def test_foxglove_can_read_every_channel_the_layout_shows():
    # what the log stores (ChannelSpec.schema_bytes: the Foxglove-readable copy), for every
    # channel the layout shows and every other channel the writer makes
    import json

    topics = set(FL.layout_topics()) | set(S.CHANNELS) | {S.telemetry_topic(k) for k in (
        "vehicle", "battery", "loop", "link", "mocap", "mocap_clock", "status_text", "loop_summary")}
    bad = {t: FL.foxglove_schema_problems(json.loads(S.spec_for_topic(t).schema_bytes())) for t in topics}
    assert not {t: p for t, p in bad.items() if p}


def test_the_readable_copy_keeps_every_field_and_marks_the_nullable_ones():
    sch = S.CHANNELS[S.TOPIC_ESTIMATE].schema
    fx = S.foxglove_readable(sch)
    assert set(fx["properties"]) == set(sch["properties"]) and fx["required"] == sch["required"]
    assert fx["properties"]["cable_dist_m"] == {"type": "number", "nullable": True}
    v = fx["properties"]["load_pos_m"]
    assert v["type"] == "array" and v["items"] == {"type": "number", "nullable": True} and v["maxItems"] == 3
    opt = S.foxglove_readable({"anyOf": [{"type": "integer"}, {"type": "null"}], "description": "d"})
    assert opt == {"type": "integer", "description": "d", "nullable": True}
    assert S.foxglove_readable({"enum": ["frame", "deadline"]}) == {"enum": ["frame", "deadline"], "type": "string"}
    assert S.foxglove_readable({"type": "array"}) == {"type": "array", "items": {"type": "object", "properties": {}}}
    assert S.foxglove_readable({"enum": ["a", None]}) == {"enum": ["a", None], "type": "string", "nullable": True}
    assert S.CHANNELS[S.TOPIC_ESTIMATE].schema == sch  # the canonical schema is untouched


def test_the_paths_have_the_colours_of_the_markers_they_trail():
    # the /scene spheres of the load and the reference (app.flightlog.writer) and the paths'
    # line colours (the newest end of the gradient) are the same colour
    log = read_log(REPO / "tests" / "data" / "review_bench.mcap")
    seen = {}
    for rec in log[S.TOPIC_SCENE].records:
        for ent in rec["entities"]:
            for sph in ent["spheres"]:
                c = sph["color"]
                seen[ent["id"]] = "#" + "".join(f"{round(255 * c[k]):02x}" for k in "rgb")
    assert seen["load"] == FL.PATH_COLORS["load"] and seen["load_reference"] == FL.PATH_COLORS["reference"], seen
    topics = FL.layout()["configById"]["3D!slung"]["topics"]
    assert topics[S.TOPIC_PATH_LOAD]["gradient"][1] == FL.PATH_COLORS["load"] + "ff"
    assert topics[S.TOPIC_PATH_REFERENCE]["gradient"][1] == FL.PATH_COLORS["reference"] + "ff"
    # the reference drawn wider than the load's path, so it shows where the load tracks it
    assert topics[S.TOPIC_PATH_REFERENCE]["lineWidth"] >= 2 * topics[S.TOPIC_PATH_LOAD]["lineWidth"]
