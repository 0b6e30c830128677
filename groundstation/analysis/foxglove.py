"""Foxglove-ready logs: well-known-schema messages built from our data, checked against the
published Foxglove schema definitions.

The definitions come from the ``foxglove-schemas-protobuf`` package (Foxglove's own generated
protobuf descriptors of every well-known schema: field names, types, repetition, enums), not
from a copy typed here. Our logs are JSON-encoded; Foxglove reads a JSON message of a
well-known schema with the protobuf field names, ``time``/``duration`` as ``{sec, nsec}``,
enums as integers and bytes as base64 strings; :func:`validate` checks a message against the
descriptor with exactly those rules, and :func:`json_schema` derives a JSON Schema from it.

What a log needs so that Foxglove's 3D panel shows the vehicle, reference and tube and a plot
panel the errors (all in the ``world`` frame, ENU); the messages are built by
``core/foxglove_views.py``, and every driver logs them from one tick record
(``core/tick_record.py``):

- ``/mocap/<body>/pose`` (``foxglove.PoseInFrame``) and ``/tf`` (``foxglove.FrameTransforms``,
  world -> <body>);
- ``/scene`` (``foxglove.SceneUpdate``): the tube box around the nominal position and the
  nominal path (entities replaced tick by tick);
- ``/scene/reference`` (``foxglove.SceneUpdate``): the whole reference path and the geofence;
- ``/control/error`` (``groundstation.TrackingError``): the tracking error;
- ``/events`` (``foxglove.Log``).

:func:`foxglove_messages` builds those channels from an existing log and :func:`export_foxglove`
writes a Foxglove-ready copy; :func:`check_mcap` is the structural validation (the mcap
library's seeking reader, summary, chunk and message indexes, CRCs).
"""

from __future__ import annotations

import importlib
import json
import math
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from groundstation.core.foxglove_views import (
    control_scene,
    frame_transforms,
    reference_scene,
    tracking_error,
)
from groundstation.core.missions import Mission
from groundstation.edges.fleet_log import each_vehicle
from groundstation.edges.mcap_log import SCHEMAS, LogData, LogWriter, read_log
from groundstation.errors import LogError

WELL_KNOWN = (
    "foxglove.PoseInFrame",
    "foxglove.FrameTransforms",
    "foxglove.SceneUpdate",
    "foxglove.Log",
)
"""The well-known schemas our logs use."""

EXTENSIONS: Mapping[str, frozenset[str]] = {
    "foxglove.PoseInFrame": frozenset({"t_s", "arrival_t_s"}),
    "foxglove.Log": frozenset({"t_s", "kind"}),
    "foxglove.FrameTransforms": frozenset({"t_s"}),
    "foxglove.SceneUpdate": frozenset({"t_s"}),
}
"""Top-level fields we add to well-known messages (our clock, the event kind, the arrival
time); Foxglove ignores fields its schema does not have."""

_INT_TYPES = {3, 4, 5, 6, 7, 13, 15, 16, 17, 18}
_UNSIGNED = {4, 6, 7, 13}
_FLOAT_TYPES = {1, 2}
_TYPE_BOOL, _TYPE_STRING, _TYPE_MESSAGE, _TYPE_BYTES, _TYPE_ENUM = 8, 9, 11, 12, 14
_TIME_TYPES = ("google.protobuf.Timestamp", "google.protobuf.Duration")


def descriptor(name: str) -> Any:
    """The protobuf descriptor of a Foxglove well-known schema (``foxglove.SceneUpdate``)."""
    if not name.startswith("foxglove."):
        raise ValueError(f"{name!r}: not a Foxglove well-known schema name")
    short = name.split(".", 1)[1]
    try:
        module = importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2")
    except ModuleNotFoundError as exc:
        if exc.name == "foxglove_schemas_protobuf":
            raise LogError(
                "the Foxglove schema definitions need the foxglove-schemas-protobuf package "
                "(pip install foxglove-schemas-protobuf)"
            ) from None
        raise ValueError(f"{name!r}: no such Foxglove schema") from None
    return getattr(module, short).DESCRIPTOR


def _repeated(f: Any) -> bool:
    return bool(f.is_repeated)


def _field_schema(f: Any, defs: dict[str, Any]) -> dict[str, Any]:
    if f.type == _TYPE_MESSAGE:
        item = _message_ref(f.message_type, defs)
    elif f.type == _TYPE_ENUM:
        item = {"type": "integer", "enum": [v.number for v in f.enum_type.values]}
    elif f.type in _FLOAT_TYPES:
        item = {"type": "number"}
    elif f.type in _INT_TYPES:
        item = {"type": "integer", **({"minimum": 0} if f.type in _UNSIGNED else {})}
    elif f.type == _TYPE_BOOL:
        item = {"type": "boolean"}
    elif f.type == _TYPE_BYTES:
        item = {"type": "string", "contentEncoding": "base64"}
    else:
        item = {"type": "string"}
    return {"type": "array", "items": item} if _repeated(f) else item


def _message_ref(d: Any, defs: dict[str, Any]) -> dict[str, Any]:
    if d.full_name in _TIME_TYPES:
        return {
            "type": "object",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
            },
        }
    if d.full_name not in defs:
        defs[d.full_name] = {}
        defs[d.full_name] = {
            "type": "object",
            "title": d.full_name,
            "properties": {f.name: _field_schema(f, defs) for f in d.fields},
        }
    return {"$ref": f"#/$defs/{d.full_name}"}


def json_schema(name: str) -> dict[str, Any]:
    """A JSON Schema of a well-known schema, derived from Foxglove's descriptor."""
    d = descriptor(name)
    defs: dict[str, Any] = {}
    props = {f.name: _field_schema(f, defs) for f in d.fields}
    defs.pop(d.full_name, None)
    out: dict[str, Any] = {"title": d.full_name, "type": "object", "properties": props}
    if defs:
        out["$defs"] = defs
    return out


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _check_scalar(f: Any, v: Any, path: str, errors: list[str], complete: bool) -> None:
    if f.type == _TYPE_MESSAGE:
        if not isinstance(v, dict):
            errors.append(
                f"{path}: {type(v).__name__}, expected an object ({f.message_type.full_name})"
            )
        elif f.message_type.full_name in _TIME_TYPES:
            sec: Any = v.get("sec")
            nsec: Any = v.get("nsec")
            if not (_is_int(sec) and _is_int(nsec) and sec >= 0 and 0 <= nsec < 1_000_000_000):
                errors.append(f"{path}: {v!r}, expected {{sec: int >= 0, nsec: int in [0, 1e9)}}")
            extra = set(v) - {"sec", "nsec"}
            if extra:
                errors.append(f"{path}: unknown field(s) {sorted(extra)}")
        else:
            _check_message(f.message_type, v, path, errors, frozenset(), complete)
    elif f.type == _TYPE_ENUM:
        allowed = [e.number for e in f.enum_type.values]
        if not _is_int(v) or v not in allowed:
            errors.append(f"{path}: {v!r}, expected one of {allowed} ({f.enum_type.full_name})")
    elif f.type in _FLOAT_TYPES:
        if not (isinstance(v, int | float) and not isinstance(v, bool)) or not math.isfinite(v):
            errors.append(f"{path}: {v!r}, expected a finite number")
    elif f.type in _INT_TYPES:
        if not _is_int(v) or (f.type in _UNSIGNED and v < 0):
            errors.append(
                f"{path}: {v!r}, expected an integer" + (" >= 0" if f.type in _UNSIGNED else "")
            )
    elif f.type == _TYPE_BOOL:
        if not isinstance(v, bool):
            errors.append(f"{path}: {v!r}, expected true or false")
    elif not isinstance(v, str):
        errors.append(f"{path}: {v!r}, expected a string")


def _check_message(
    d: Any,
    msg: Mapping[str, Any],
    path: str,
    errors: list[str],
    extensions: frozenset[str],
    complete: bool,
) -> None:
    fields = d.fields_by_name
    for key, v in msg.items():
        f = fields.get(key)
        p = f"{path}.{key}" if path else key
        if f is None:
            if key not in extensions:
                errors.append(f"{p}: unknown field of {d.full_name}")
            continue
        if _repeated(f):
            if not isinstance(v, list):
                errors.append(f"{p}: {type(v).__name__}, expected an array")
                continue
            for i, item in enumerate(v):
                _check_scalar(f, item, f"{p}[{i}]", errors, complete)
        else:
            _check_scalar(f, v, p, errors, complete)
    if complete:
        missing = [f.name for f in d.fields if f.name not in msg]
        if missing:
            errors.append(f"{path or d.full_name}: missing field(s) {missing}")


def validate(name: str, msg: Mapping[str, Any], *, complete: bool = False) -> list[str]:
    """Problems of JSON message ``msg`` against Foxglove's schema ``name`` (empty = valid).

    Unknown fields are problems except our top-level :data:`EXTENSIONS`; ``complete=True`` also
    requires every field of every (nested) message, as our builders write them.
    """
    errors: list[str] = []
    _check_message(descriptor(name), msg, "", errors, EXTENSIONS.get(name, frozenset()), complete)
    return errors


def check_embedded_schema(name: str, schema: Mapping[str, Any] | None = None) -> list[str]:
    """Problems of the JSON Schema our logs embed for ``name`` (mcap_log.SCHEMAS) vs Foxglove's.

    Every property it declares must be a field of the descriptor (or one of our extensions)
    with a compatible JSON type; nested objects and array items are checked the same way.
    """
    s = schema if schema is not None else SCHEMAS.get(name)
    if s is None:
        return [f"{name}: not in mcap_log.SCHEMAS"]
    errors: list[str] = []
    _check_schema_node(descriptor(name), s, name, errors, EXTENSIONS.get(name, frozenset()))
    return errors


def _json_type(f: Any) -> set[str]:
    if f.type == _TYPE_MESSAGE:
        return {"object"}
    if f.type in _FLOAT_TYPES:
        return {"number"}
    if f.type in _INT_TYPES or f.type == _TYPE_ENUM:
        return {"integer", "number"}
    if f.type == _TYPE_BOOL:
        return {"boolean"}
    return {"string"}


def _check_schema_node(
    d: Any, node: Mapping[str, Any], path: str, errors: list[str], ext: frozenset[str]
) -> None:
    for key, sub in node.get("properties", {}).items():
        f = d.fields_by_name.get(key)
        p = f"{path}.{key}"
        if f is None:
            if key not in ext:
                errors.append(f"{p}: declared but not a field of {d.full_name}")
            continue
        item = sub
        if _repeated(f):
            if sub.get("type") != "array":
                errors.append(f"{p}: declared {sub.get('type')!r}, Foxglove has a repeated field")
                continue
            item = sub.get("items", {})
        declared = item.get("type")
        if declared is not None:
            types = set(declared) if isinstance(declared, list) else {declared}
            if not types & _json_type(f):
                errors.append(
                    f"{p}: declared {declared!r}, Foxglove's field is {sorted(_json_type(f))}"
                )
        if f.type == _TYPE_MESSAGE and f.message_type.full_name not in _TIME_TYPES:
            _check_schema_node(f.message_type, item, p, errors, frozenset())


# ---------------------------------------------------------------- logs


def _tick(t_s: float) -> int:
    return round(float(t_s) * 1e6)


def foxglove_messages(
    raw: LogData, mission: Mission, frame_prefix: str = ""
) -> Iterator[tuple[str, float, dict[str, Any]]]:
    """The Foxglove channels of a log at full rate, (topic, log time s, message), in time
    order: /tf on every pose, /scene and /control/error on every tick, /scene/reference at 1 Hz
    (``frame_prefix``: before each body frame, ``"<name>/"`` for a fleet log's vehicle)."""
    out: list[tuple[str, float, dict[str, Any]]] = []
    for topic, rec in raw.topics.items():
        if not (topic.startswith("/mocap/") and topic.endswith("/pose")):
            continue
        body = topic[len("/mocap/") : -len("/pose")]
        for ns, m in zip(rec.log_time_ns, rec.messages, strict=True):
            p, q = m["pose"]["position"], m["pose"]["orientation"]
            msg = frame_transforms(
                float(m.get("t_s", ns / 1e9)),
                (p["x"], p["y"], p["z"]),
                (q["w"], q["x"], q["y"], q["z"]),
                frame_prefix + body,
            )
            out.append(("/tf", ns / 1e9, msg))
    # One control tick's messages share its time; keys in microseconds absorb float noise.
    est = {_tick(m["t_s"]): m for m in raw.topic("/estimate")}
    tubes = {_tick(m["t_s"]): m for m in raw.topic("/control/tube")}
    noms = {_tick(m["t_s"]): m for m in raw.topic("/control/nominal")}
    next_ref_t: float | None = None
    for m in raw.topic("/reference"):
        t = float(m["t_s"])
        e = est.get(_tick(t))
        if e is not None:
            out.append(
                (
                    "/control/error",
                    t,
                    tracking_error(t, float(m["mission_t_s"]), e["p_world_m"], m["p_world_m"]),
                )
            )
        tube, nom = tubes.get(_tick(t)), noms.get(_tick(t))
        if tube is not None or nom is not None:
            out.append(
                (
                    "/scene",
                    t,
                    control_scene(
                        t,
                        nominal_p_world_m=nom["p_world_m"] if nom else None,
                        tube_center_world_m=tube["center_world_m"] if tube else None,
                        tube_halfwidth_m=tube["halfwidth_m"] if tube else None,
                    ),
                )
            )
        if next_ref_t is None or t >= next_ref_t:
            out.append(("/scene/reference", t, reference_scene(t, mission)))
            next_ref_t = t + 1.0
    out.sort(key=lambda r: r[1])
    yield from out


def export_foxglove(src: str | Path, dst: str | Path) -> Path:
    """Write a Foxglove-ready copy of log ``src``: every channel, with /tf on every pose,
    /scene and /control/error on every tick and /scene/reference at 1 Hz (replacing the
    lower-rate copies the drivers log, see ``core/tick_record.py``). A fleet log: each vehicle's
    under ``/<name>``, its body frame ``<name>/<body>``, its reference its own mission's."""
    from groundstation.analysis.arrays import LogArrays
    from groundstation.analysis.segment import mission_of_log

    raw = read_log(src)
    merged = raw.merged()
    extra: list[tuple[str, float, dict[str, Any]]] = []
    for view in each_vehicle(raw):
        mission = mission_of_log(LogArrays(view))
        if view.vehicle is None:
            extra += foxglove_messages(view, mission)
        else:
            own = foxglove_messages(view, mission, f"{view.vehicle}/")
            extra += [(f"/{view.vehicle}{topic}", t, m) for topic, t, m in own]
    regenerated = {topic for topic, _, _ in extra}
    rows = sorted(
        [(t, 0, topic, m) for t, topic, m in merged if topic not in regenerated]
        + [(t, 1, topic, m) for topic, t, m in extra],
        key=lambda r: (r[0], r[1]),
    )
    out = Path(dst)
    with LogWriter(out, raw.metadata) as w:
        for t, _, topic, m in rows:
            w.write(topic, t, m)
    return out


# ---------------------------------------------------------------- structure


@dataclass(frozen=True)
class McapCheck:
    """What the structural validation found."""

    messages: int
    """Messages read through the indexed reader."""
    channels: dict[str, str]
    """Topic -> schema name."""
    chunks: int
    """Chunk indexes in the summary."""
    problems: tuple[str, ...]
    """Everything wrong (empty = valid)."""


def check_mcap(path: str | Path, *, validate_messages: bool = True) -> McapCheck:
    """Structural validation with the ``mcap`` library.

    Checks: the seeking reader opens the file and finds a summary; every chunk index points at a
    chunk whose CRC matches (messages read with ``validate_crcs``); the statistics' message count
    equals the messages read, per channel too; every chunk has message indexes; the data
    section CRC (DataEnd) matches; every channel has a schema; with ``validate_messages``,
    every message of a Foxglove well-known schema passes :func:`validate`.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader

    p = Path(path)
    problems: list[str] = []
    with open(p, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        try:
            summary = reader.get_summary()
        except (McapError, ValueError, EOFError, struct.error) as exc:
            summary = None
            why = f" ({type(exc).__name__}: {exc})"
        else:
            why = ""
        if summary is None:
            return McapCheck(0, {}, 0, (f"{p}: no summary section (file not closed){why}",))
        schemas = {sid: s.name for sid, s in summary.schemas.items()}
        channels: dict[str, str] = {}
        for ch in summary.channels.values():
            if ch.schema_id not in schemas:
                problems.append(f"{p}: channel {ch.topic} has no schema")
            channels[ch.topic] = schemas.get(ch.schema_id, "")
        counts: dict[int, int] = {}
        n = 0
        try:
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                n += 1
                counts[channel.id] = counts.get(channel.id, 0) + 1
                name = channels.get(channel.topic, "")
                if validate_messages and name in WELL_KNOWN:
                    errs = validate(name, json.loads(message.data))
                    if errs:
                        problems.append(f"{p}: {channel.topic} message {n}: {errs[0]}")
        except (McapError, ValueError, EOFError, struct.error) as exc:
            problems.append(f"{p}: reading messages failed: {type(exc).__name__}: {exc}")
        stats = summary.statistics
        if stats is None:
            problems.append(f"{p}: no statistics record")
        else:
            if stats.message_count != n:
                problems.append(f"{p}: statistics count {stats.message_count} messages, read {n}")
            for cid, c in stats.channel_message_counts.items():
                if counts.get(cid, 0) != c:
                    problems.append(
                        f"{p}: channel {cid}: statistics {c}, read {counts.get(cid, 0)}"
                    )
        for ci in summary.chunk_indexes:
            if not ci.message_index_offsets:
                problems.append(f"{p}: chunk at {ci.chunk_start_offset} has no message index")
    # The stream reader checks every chunk CRC and the data section CRC (DataEnd) on the way.
    try:
        with open(p, "rb") as f:
            for _ in StreamReader(f, validate_crcs=True).records:
                pass
    except (McapError, ValueError, EOFError, struct.error) as exc:
        problems.append(f"{p}: sequential read with CRC checks failed: {type(exc).__name__}: {exc}")
    return McapCheck(n, channels, len(summary.chunk_indexes), tuple(problems))
