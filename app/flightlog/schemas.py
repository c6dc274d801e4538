"""The flight log's channels: one topic, one schema each, all JSON (``message_encoding =
"json"``, ``schema encoding = "jsonschema"``).

Conventions of every ``slung.*`` schema:

* ``t_ns``: integer nanoseconds on the *flight clock* (``time.monotonic_ns()`` in real time,
  the simulated clock in simulated time); the MCAP ``log_time`` of a message is its ``t_ns``
  (for mocap frames: the receive time ``recv_ns``) plus the log's
  ``clock.log_minus_flight_ns``, i.e. UTC (:func:`log_offset_ns`; older logs: the flight clock
  itself). Capture times keep their own clock and unit (``capture_time_us``, QTM's clock).
* units and frames in every field name (``pos_world_m``, ``rate_sp_frd_rad_s``); world is
  z up (ENU-like), body FLU unless a name says FRD; quaternions ``(w, x, y, z)`` body -> world.
* JSON has no NaN or infinity: a non-finite or unknown number is ``null`` (the reader turns it
  back into NaN).

The 3D view uses Foxglove's well-known schemas by their exact names (``foxglove.FrameTransform``,
``foxglove.SceneUpdate``, ``foxglove.PosesInFrame``, ``foxglove.Log``); the definitions below
are the subset of their fields this log writes (field names and types as Foxglove defines
them; Foxglove's 3D view is z up, like the project's world frame).

Telemetry (``Recorder.telemetry(t_ns, kind, data)``) goes to ``/telemetry/<kind>``; the kinds
in :data:`TELEMETRY_FIELDS` have documented fields, any other kind gets the generic
``slung.Telemetry`` schema. Extra fields are allowed on telemetry and controller channels
(any JSON value): name them with their unit.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

# --------------------------------------------------------------------------------------------
# building blocks

NUM = {"type": ["number", "null"]}
INT = {"type": "integer"}
T_NS = {"type": "integer", "description": "flight clock [ns]"}
STR = {"type": "string"}
BOOL = {"type": "boolean"}


def _vec(n: int, desc: str = "") -> dict:
    d = {"type": "array", "items": NUM, "minItems": n, "maxItems": n}
    if desc:
        d["description"] = desc
    return d


def _opt(schema: dict) -> dict:
    """``schema`` or null (absent value)."""
    return {"anyOf": [schema, {"type": "null"}]}


VEC3 = _vec(3)
QUAT = _vec(4, "(w, x, y, z), body FLU -> world")
#: value of an extra (undocumented) field of a telemetry or controller message: any JSON value
#: (the documented fields keep their types; an extra field's name carries its unit)
EXTRA = {"description": "undocumented field, any JSON value; its name carries its unit"}


def _obj(title: str, description: str, props: dict, required: list[str] | None = None,
         extra: bool = False) -> dict:
    return {"title": title, "description": description, "type": "object", "properties": props,
            "required": list(props) if required is None else required,
            "additionalProperties": EXTRA if extra else False}


# --------------------------------------------------------------------------------------------
# Foxglove well-known schemas (subset written here)

_TIME = {"type": "object", "title": "time", "properties": {"sec": {"type": "integer", "minimum": 0},
         "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}, "required": ["sec", "nsec"]}
_DURATION = {"type": "object", "title": "duration", "properties": {"sec": {"type": "integer"},
             "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}, "required": ["sec", "nsec"]}
_XYZ = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}, "required": list("xyz")}
_QUAT_XYZW = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}, "required": list("xyzw")}
_COLOR = {"type": "object", "properties": {k: {"type": "number", "minimum": 0, "maximum": 1} for k in "rgba"},
          "required": list("rgba")}
_POSE = {"type": "object", "properties": {"position": _XYZ, "orientation": _QUAT_XYZW},
         "required": ["position", "orientation"]}
_EMPTY_LIST = {"type": "array", "maxItems": 0}

FOXGLOVE_FRAME_TRANSFORM = {
    "title": "foxglove.FrameTransform", "description": "A transform between two reference frames in 3D space",
    "type": "object",
    "properties": {"timestamp": _TIME, "parent_frame_id": STR, "child_frame_id": STR,
                   "translation": _XYZ, "rotation": _QUAT_XYZW},
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
}
FOXGLOVE_POSES_IN_FRAME = {
    "title": "foxglove.PosesInFrame", "description": "An array of timestamped poses for an object or reference frame in 3D space",
    "type": "object",
    "properties": {"timestamp": _TIME, "frame_id": STR, "poses": {"type": "array", "items": _POSE}},
    "required": ["timestamp", "frame_id", "poses"],
}
_SPHERE = {"type": "object", "properties": {"pose": _POSE, "size": _XYZ, "color": _COLOR},
           "required": ["pose", "size", "color"]}
_CUBE = _SPHERE
_LINE = {"type": "object", "properties": {
    "type": {"type": "integer", "enum": [0, 1, 2], "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"},
    "pose": _POSE, "thickness": {"type": "number", "minimum": 0}, "scale_invariant": BOOL,
    "points": {"type": "array", "items": _XYZ}, "color": _COLOR,
    "colors": {"type": "array", "items": _COLOR}, "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}}},
    "required": ["type", "pose", "thickness", "scale_invariant", "points", "color", "colors", "indices"]}
_ENTITY = {"type": "object", "properties": {
    "timestamp": _TIME, "frame_id": STR, "id": STR, "lifetime": _DURATION, "frame_locked": BOOL,
    "metadata": {"type": "array", "items": {"type": "object", "properties": {"key": STR, "value": STR},
                                            "required": ["key", "value"]}},
    "arrows": _EMPTY_LIST, "cubes": {"type": "array", "items": _CUBE}, "spheres": {"type": "array", "items": _SPHERE},
    "cylinders": _EMPTY_LIST, "lines": {"type": "array", "items": _LINE}, "triangles": _EMPTY_LIST,
    "texts": _EMPTY_LIST, "models": _EMPTY_LIST},
    "required": ["timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata", "arrows", "cubes",
                 "spheres", "cylinders", "lines", "triangles", "texts", "models"]}
FOXGLOVE_SCENE_UPDATE = {
    "title": "foxglove.SceneUpdate", "description": "An update to the entities displayed in a 3D scene",
    "type": "object",
    "properties": {"deletions": _EMPTY_LIST, "entities": {"type": "array", "items": _ENTITY}},
    "required": ["deletions", "entities"],
}
#: foxglove.Log levels
LOG_LEVEL = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}
FOXGLOVE_LOG = {
    "title": "foxglove.Log", "description": "A log message", "type": "object",
    "properties": {"timestamp": _TIME, "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5],
                                                 "description": "0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL"},
                   "message": STR, "name": STR, "file": STR, "line": {"type": "integer", "minimum": 0}},
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}

# --------------------------------------------------------------------------------------------
# the project's schemas

_BODY = {"type": "object", "properties": {
    "role": STR, "pos_world_m": _vec(3, "world z up [m]; null when untracked"),
    "quat_wxyz": QUAT, "residual_mm": NUM, "tracked": BOOL},
    "required": ["role", "pos_world_m", "quat_wxyz", "residual_mm", "tracked"], "additionalProperties": False}

MOCAP_FRAME = _obj("slung.MocapFrame", "One mocap frame as received (log_time = recv_ns).", {
    "frame_number": INT, "capture_time_us": {"type": "integer", "description": "QTM capture time [us], QTM clock"},
    "recv_ns": {"type": "integer", "description": "receive time by the app [ns], flight clock"},
    "bridge_rx_time_ns": {"type": "integer", "description": "bridge receive time [ns], wall clock (0 unknown)"},
    "tick_ns": {"type": "integer", "description": "the tick that consumed the frame [ns], flight clock"},
    "bodies": {"type": "array", "items": _BODY}})

#: what starts a tick (``/tick`` ``cause``): a mocap frame, the fallback deadline of a loop that
#: ticks on frames, the fixed-rate grid (:mod:`app.runtime.realtime`)
TICK_CAUSES = ("frame", "deadline", "grid")

TICK = _obj("slung.Tick", "The loop body's inputs of one tick (what replay needs besides the frames).", {
    "t_ns": T_NS, "sent_ns": {"type": "integer", "description": "setpoint handed to the link [ns], flight clock"},
    "frame_numbers": {"type": "array", "items": INT, "description": "mocap frames consumed by this tick, in order"},
    "armed": BOOL, "landed": BOOL, "attitude_quat_wxyz": _opt(QUAT), "phase": STR, "action": STR,
    "abort": {"type": "boolean", "description": "the abort input the tick stepped with (operator, supervisor)"},
    "capture_clock_offset_s": {"type": ["number", "null"], "description": "capture clock offset [s] applied to "
                               "the estimator before this tick's step (real time: the runtime's new estimate), "
                               "null when unchanged"},
    "telemetry_quat_wxyz": {**_opt(QUAT), "description": "the autopilot's attitude telemetry (w, x, y, z), body "
                            "FLU -> world, flown through a mocap pose gap; null: none"},
    "telemetry_t_s": {"type": ["number", "null"], "description": "its time [s], flight clock; null: none"},
    "cause": {"enum": list(TICK_CAUSES) + [None], "description": "what started the tick: 'frame' an accepted "
              "mocap frame (the loop ticks on each frame), 'deadline' the fixed-rate fallback deadline (no frame "
              "came within a period of the previous tick's due time), 'grid' the fixed-rate grid (a loop that does "
              "not tick on frames, or simulated time); null: not known"}},
    # (logs written before abort / capture_clock_offset_s / telemetry_* / cause were recorded lack them)
    required=["t_ns", "sent_ns", "frame_numbers", "armed", "landed", "attitude_quat_wxyz", "phase", "action"])

ESTIMATE = _obj("slung.Estimate", "StateEstimate the tick flew on (world z up, SI).", {
    "t_ns": T_NS, "load_pos_m": VEC3, "load_vel_m_s": VEC3, "load_acc_m_s2": VEC3,
    "vehicle_pos_m": _vec(3, "consistent with the taut cable, p + d n"), "vehicle_vel_m_s": VEC3,
    "vehicle_pos_meas_m": _vec(3, "vehicle filter's own"), "vehicle_vel_meas_m_s": VEC3, "vehicle_acc_m_s2": VEC3,
    "cable_dir": _vec(3, "unit n, load -> vehicle"), "cable_rate_rad_s": VEC3, "cable_dist_m": NUM,
    "tension_est_n": NUM, "vehicle_quat_wxyz": QUAT, "vehicle_age_s": NUM, "load_age_s": NUM,
    "vehicle_ok": BOOL, "load_ok": BOOL})

REFERENCE = _obj("slung.Reference", "Load reference of the slung-load phases, and the tracking error.", {
    "t_ns": T_NS, "phase": STR, "load_ref_m": VEC3, "load_ref_acc_m_s2": _opt(VEC3),
    "load_err_m": _vec(3, "estimated load position - reference [m]")})

#: Command.telemetry fields (app.core.flight.FlightComputer.step); others are allowed (EXTRA)
CONTROLLER_FIELDS = {
    "t_ns": T_NS, "t_s": NUM, "phase": STR, "reason": STR, "controller": STR, "b_hat_n": NUM,
    "load_pos_est_m": _opt(VEC3), "vehicle_pos_est_m": _opt(VEC3), "cable_dist_m": NUM, "tension_est_n": NUM,
    "load_ref_m": _opt(VEC3), "load_ref_acc_m_s2": _opt(VEC3), "thrust_n": NUM, "tension_cmd_n": NUM,
    "ux_norm_n": NUM, "alpha": NUM,
    "vehicle_integral_m_s": _vec(3, "the vehicle-only cascade's position integral"),
    "force_integral_n": _vec(3, "the slung-load law's integral force F_I [N]"),
    "force_hat_n": _vec(3, "the horizontal force estimate d_hat [N, world, z = 0] ([flight] force_estimate)"),
    "drag_v_n_s_m": {**NUM, "description": "the horizontal drag coefficient flown [N s/m]"},
    "drag_vz_n_s_m": {**NUM, "description": "the vertical drag coefficient flown [N s/m]"},
    "path_ff_alpha_n_s_m": NUM, "path_ff_beta_kg": NUM,
    "estimator": {"type": "object", "description": "the state estimator's counters (frames, stale, rejected, "
                  "predicted, ...)"},
    "estimator_events": {"type": "array", "description": "the estimator's and the identifications' events of "
                         "this tick"},
    "b_max_n": {**NUM, "description": "the projection's prior bound on b_hat now [N]"},
    "b_saturated": {**BOOL, "description": "b_hat past b_max this tick"},
    "cable_length_id_m": {**NUM, "description": "the identified cable length [m] (NaN: not yet)"},
    "load_mass_id_kg": {**NUM, "description": "the identified load mass [kg] (NaN: not yet)"},
    "law_length_m": NUM, "law_time_s": NUM, "law_k_th_1_s": NUM, "law_k_om_1_s": NUM,
    "thrust_scale": {**NUM, "description": "the thrust model's factor k flown"},
    "thrust_scale_est": {**NUM, "description": "the hover-thrust measurement's k"}, "thrust_scale_std": NUM,
    "hover_thrust_n": {**NUM, "description": "the force the vehicle makes where the configured model gives "
                       "its weight [N]"},
    "bounds_violation": {**BOOL, "description": "the tracking bound left"},
    "swing_deg": {**NUM, "description": "the health watchdog's swing: from the equilibrium direction in the "
                  "slung-load phases, from the vertical in a failsafe after them (load hanging); NaN elsewhere"},
    "load_err_rms_m": {**NUM, "description": "the load error's rms over the watchdog's window [m]"},
    "health_bounds_left": {**BOOL, "description": "a health bound left so far this flight"},
    "health_events": {"type": "array", "description": "the watchdog's events of this tick: [time s, text]"},
    "attitude_k_rp_1_s": {**NUM, "description": "the attitude gain flown (identified on take-off) [1/s]"},
    "rate_lag_s": {**NUM, "description": "the prediction's attitude-rate lag flown [s]"},
    "vehicle_predicted_s": {**NUM, "description": "how long the vehicle pose has been predicted through a mocap "
                            "gap [s] (0: measured)"},
    "load_predicted_s": {**NUM, "description": "how long the load has been predicted through a mocap gap [s] "
                         "(0: measured)"},
}
CONTROLLER = _obj("slung.Controller", "Controller internals: Command.telemetry as computed, plus phase and "
                  "reason. Extra fields carry their unit in the name.", CONTROLLER_FIELDS,
                  required=["t_ns", "phase", "reason"], extra=True)

SETPOINT = _obj("slung.Setpoint", "The setpoint as handed to the vehicle link.", {
    "t_ns": T_NS, "sent_ns": {"type": "integer", "description": "handed to the link [ns], flight clock"},
    "rate_sp_frd_rad_s": _vec(3, "body FRD [rad/s]"), "thrust_norm": {"type": "number", "minimum": 0, "maximum": 1},
    "action": STR, "mocap_frame_number": _opt(INT),
    "mocap_capture_time_us": _opt(INT), "frames_in_tick": {"type": "integer", "minimum": 0}})

PHASE = _obj("slung.Phase", "A phase transition (seen on the ticks).", {
    "t_ns": T_NS, "phase": STR, "previous": _opt(STR), "reason": STR})

SEVERITIES = ("debug", "info", "warning", "error", "fatal")
EVENT = _obj("slung.Event", "Phase change, failsafe, refused command, status text, operator input.", {
    "t_ns": T_NS, "kind": STR, "text": STR, "severity": {"type": "string", "enum": list(SEVERITIES)}})

RECORDER_STATS = _obj("slung.RecorderStats", "The recorder's own health (about once a second and at close).", {
    "t_ns": T_NS, "enqueued": INT, "dropped": INT, "written": INT, "write_errors": INT,
    "queue_depth": INT, "queue_depth_max": INT, "chunks": INT, "writer_cpu_s": {"type": "number"}})

METADATA = _obj("slung.Metadata", "Configuration and versions (also an MCAP metadata record of the same name).", {
    "t_ns": T_NS, "name": STR, "data": {"type": "object"}})

#: documented fields of the known telemetry kinds (all optional but t_ns)
TELEMETRY_FIELDS: dict[str, dict] = {
    # app.runtime.mavsdk_link: the autopilot's view (about 10 Hz)
    "vehicle": {"armed": BOOL, "landed": BOOL, "flight_mode": STR, "landed_state": STR, "in_air": BOOL,
                "health_ok": BOOL, "attitude_quat_wxyz_enu_flu": QUAT,
                "attitude_quat_wxyz_ned_frd": _vec(4, "(w, x, y, z), body FRD -> NED"),
                "attitude_quat_wxyz": QUAT, "angular_velocity_frd_rad_s": VEC3,
                "position_ned_m": VEC3, "velocity_ned_m_s": VEC3},
    "battery": {"voltage_v": NUM, "current_a": NUM, "remaining_pct": NUM, "remaining_frac": NUM},
    "status_text": {"severity": STR, "text": STR},
    # app.runtime.realtime: once a second
    "loop": {"ticks": INT, "overruns": INT, "resyncs": INT, "max_late_ms": NUM, "rate_hz": NUM,
             "period_ns": INT, "lateness_ns": INT, "work_ns": INT,
             # app.plumbing.gc_watch: the process's garbage collections since the flight began
             "gc_gen0_collections": INT, "gc_gen1_collections": INT, "gc_gen2_collections": INT,
             "gc_gen0_max_ms": NUM, "gc_gen1_max_ms": NUM, "gc_gen2_max_ms": NUM, "gc_total_ms": NUM,
             "gc_long_pauses": INT},
    "mocap_clock": {"capture_clock_offset_s": NUM},
    "link": {"setpoints_sent": INT, "setpoint_rate_hz": NUM, "heartbeat_age_s": NUM, "connected": BOOL,
             "commands_refused": INT},
    "mocap": {"frames_accepted": INT, "frames_stale": INT, "frames_duplicate": INT, "frames_out_of_order": INT,
              "rate_hz": NUM, "age_ms": NUM, "clock_offset_ns": INT, "clock_jumps": INT},
}


def telemetry_schema(kind: str) -> dict:
    """Schema of ``/telemetry/<kind>``."""
    fields = TELEMETRY_FIELDS.get(kind)
    if fields is None:
        return _obj("slung.Telemetry", "Telemetry of a kind without documented fields; names carry units.",
                    {"t_ns": T_NS}, required=["t_ns"], extra=True)
    title = "slung." + "".join(p.capitalize() for p in kind.split("_")) + "Telemetry"
    return _obj(title, f"Telemetry '{kind}'.", {"t_ns": T_NS, **fields}, required=["t_ns"], extra=True)


# --------------------------------------------------------------------------------------------
# the channel table


@dataclass(frozen=True)
class ChannelSpec:
    topic: str
    schema: dict

    @property
    def schema_name(self) -> str:
        return self.schema["title"]

    def schema_bytes(self) -> bytes:
        """The schema as written into the log and announced to the live view: the form the
        Foxglove app can read (:func:`foxglove_readable`)."""
        return json.dumps(foxglove_readable(self.schema), separators=(",", ":")).encode()


def foxglove_readable(schema):
    """``schema`` in the form the Foxglove app (and its open-source continuation Lichtblick)
    turns into message types: it accepts one ``type`` per field (boolean, string, number,
    integer, object or array, arrays with typed ``items``) and drops a channel whose schema has
    anything else (``mcap-support/src/parseJsonSchema.ts``; the channel then shows nothing).
    A nullable number (``"type": ["number", "null"]``, or ``anyOf`` the value or null: the log
    writes null for a non-finite number) becomes that type with ``"nullable": true`` (a keyword
    JSON Schema ignores; the app shows a null as a gap); an ``enum`` without a type gets its
    values' type; an array without ``items`` gets object items; an object without
    ``properties`` gets an empty one. The project's own checks validate messages against the
    canonical schema (:data:`CHANNELS`, :func:`spec_for_topic`), of which this is a lossy copy."""
    if isinstance(schema, list):
        return [foxglove_readable(x) for x in schema]
    if not isinstance(schema, dict):
        return schema
    out = {k: foxglove_readable(v) for k, v in schema.items()}
    alts = out.get("anyOf")
    if isinstance(alts, list):
        real = [a for a in alts if not (isinstance(a, dict) and a.get("type") == "null")]
        if len(real) == 1 and len(real) < len(alts) and isinstance(real[0], dict):
            merged = {k: v for k, v in out.items() if k != "anyOf"}
            merged.update(real[0])
            merged["nullable"] = True
            out = merged
    t = out.get("type")
    if isinstance(t, list):
        real_t = [x for x in t if x != "null"]
        if len(real_t) == 1:
            out["type"] = real_t[0]
            if len(real_t) < len(t):
                out["nullable"] = True
    if "enum" in out and "type" not in out:
        vals = [v for v in out["enum"] if v is not None]
        if len(vals) < len(out["enum"]):
            out["nullable"] = True
        if vals and all(isinstance(v, str) for v in vals):
            out["type"] = "string"
        elif vals and all(isinstance(v, int) and not isinstance(v, bool) for v in vals):
            out["type"] = "integer"
        elif vals and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            out["type"] = "number"
    if out.get("type") == "array" and "items" not in out:
        out["items"] = {"type": "object", "properties": {}}
    if out.get("type") == "object" and "properties" not in out:
        out["properties"] = {}
    return out


TOPIC_MOCAP = "/mocap/frames"
TOPIC_TICK = "/tick"
TOPIC_ESTIMATE = "/estimate"
TOPIC_REFERENCE = "/reference"
TOPIC_CONTROLLER = "/controller"
TOPIC_SETPOINT = "/setpoint"
TOPIC_PHASE = "/phase"
TOPIC_EVENTS = "/events"
TOPIC_LOG = "/log"
TOPIC_TF = "/tf"
TOPIC_SCENE = "/scene"
TOPIC_PATH_REFERENCE = "/path/reference"
TOPIC_PATH_LOAD = "/path/load"
TOPIC_STATS = "/flightlog/stats"
#: the MCAP metadata record (not a channel) in which the recorder says why its log stops early:
#: a failed disk, when, the messages on disk and lost, and (at close) the flight's own figures
#: (:mod:`app.flightlog.writer`; read back as ``FlightLog.loss``)
LOSS_RECORD = "slung_recorder"
#: that record's size in the file [bytes] (padded; with the file's closing records once closed):
#: it is the file's last this many bytes, so a look at the end finds it (``reader.tail_loss_record``)
LOSS_REGION_BYTES = 8192
TOPIC_METADATA = "/metadata"
TELEMETRY_PREFIX = "/telemetry/"

#: every fixed channel (telemetry channels are made per kind, :func:`telemetry_channel`)
CHANNELS: dict[str, ChannelSpec] = {c.topic: c for c in (
    ChannelSpec(TOPIC_MOCAP, MOCAP_FRAME),
    ChannelSpec(TOPIC_TICK, TICK),
    ChannelSpec(TOPIC_ESTIMATE, ESTIMATE),
    ChannelSpec(TOPIC_REFERENCE, REFERENCE),
    ChannelSpec(TOPIC_CONTROLLER, CONTROLLER),
    ChannelSpec(TOPIC_SETPOINT, SETPOINT),
    ChannelSpec(TOPIC_PHASE, PHASE),
    ChannelSpec(TOPIC_EVENTS, EVENT),
    ChannelSpec(TOPIC_LOG, FOXGLOVE_LOG),
    ChannelSpec(TOPIC_TF, FOXGLOVE_FRAME_TRANSFORM),
    ChannelSpec(TOPIC_SCENE, FOXGLOVE_SCENE_UPDATE),
    ChannelSpec(TOPIC_PATH_REFERENCE, FOXGLOVE_POSES_IN_FRAME),
    ChannelSpec(TOPIC_PATH_LOAD, FOXGLOVE_POSES_IN_FRAME),
    ChannelSpec(TOPIC_STATS, RECORDER_STATS),
    ChannelSpec(TOPIC_METADATA, METADATA),
)}

_KIND_RE = re.compile(r"[^a-z0-9_]+")


def telemetry_topic(kind: str) -> str:
    """``/telemetry/<kind>`` with the kind lower-cased and anything but ``[a-z0-9_]`` as ``_``."""
    k = _KIND_RE.sub("_", str(kind).lower()).strip("_") or "unnamed"
    return TELEMETRY_PREFIX + k


def telemetry_channel(kind: str) -> ChannelSpec:
    topic = telemetry_topic(kind)
    return ChannelSpec(topic, telemetry_schema(topic[len(TELEMETRY_PREFIX):]))


def spec_for_topic(topic: str) -> ChannelSpec | None:
    """The canonical channel of a log topic (None: not one this project writes)."""
    if topic in CHANNELS:
        return CHANNELS[topic]
    if topic.startswith(TELEMETRY_PREFIX):
        return telemetry_channel(topic[len(TELEMETRY_PREFIX):])
    return None


def log_offset_ns(metadata: dict) -> int:
    """MCAP log time minus the flight clock [ns] of a log with this ``"slung"`` metadata: its
    clock's ``log_minus_flight_ns`` when the log times are UTC, else 0 (older logs, whose log
    times are the flight clock)."""
    clk = metadata.get("clock") if isinstance(metadata, dict) else None
    if isinstance(clk, dict) and clk.get("log_time") == "utc":
        off = clk.get("log_minus_flight_ns")
        if isinstance(off, int) and not isinstance(off, bool):
            return off
    return 0
