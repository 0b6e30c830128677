"""MCAP log format and writer: one format for every driver (fast sim, live service, mock).

Messages are JSON with a JSON schema per channel; where a Foxglove well-known schema fits the
message uses its layout (``foxglove.PoseInFrame`` for mocap poses, ``foxglove.Log`` for events),
so Foxglove shows them without a converter. Every message also carries ``t_s``: the driver's
clock in seconds (the fast sim's virtual time; the live service's monotonic clock).

Writing goes through the Foxglove SDK's MCAP writer (Rust, ``foxglove-sdk``), fast enough for
the fast sim to log every channel (``groundstation bench --only sim`` has the figures). Each
:class:`LogWriter` has its own ``foxglove.Context``, never the SDK's global one, so two writers
in one process (a campaign, the tests) cannot see each other's channels. A message is encoded
when it is written (so the caller may reuse or change it afterwards) and handed to the SDK in
bursts, at every flush and whenever :data:`HAND_OVER_BYTES` (or ``chunk_size``, if smaller) are
waiting, because one SDK call per message between the simulator's steps runs on cold caches.

Chunk size: the SDK keeps each finished chunk's index entry (a few hundred bytes) in memory
until the file is closed, so a log's writer grows by one entry per chunk. Chunks of
:data:`CHUNK_BYTES` outlast the 0.5 s flush interval at a live flight's data rate (~270 kB/s at
120 Hz mocap), so a chunk is finished by the flush, twice a second, not by filling up four times
a second.

Live view: given a :class:`~groundstation.edges.foxglove_live.LiveViewConfig`, the writer also
serves its channels to Foxglove over the SDK's WebSocket server, a second sink on the same
context (:mod:`groundstation.edges.foxglove_live`), and hands its messages over at least every
``hand_over_interval_s`` of log time so the view stays fresh.

Reading (:func:`read_log`) is :func:`groundstation.edges.mcap_read.read_mcap`, the ``mcap``
library with every CRC checked, plus the checks that the file is a groundstation log.

Crash safety: the SDK writer streams the open chunk into the file (its header carries a
placeholder length until the chunk is finished) and finishes a chunk when it reaches
``chunk_size``; :meth:`LogWriter.maybe_flush` hands over what waits, finishes the open chunk and
flushes the file at least every ``flush_interval_s`` of log time. A killed process leaves a file
that has no summary but that :func:`read_log` reads up to its last finished chunk, as
incomplete, not damaged: everything up to the last flush, and every chunk that filled since
(tests/test_mcap_log.py kills a writer and the simulator with SIGKILL and reads what they left).
The metadata of such a file is checked too: the digest attachment ahead of it is on disk, with
it, before the first message is written.
"""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import orjson

from groundstation.core.log_time import stamp
from groundstation.edges.foxglove_live import LiveView, LiveViewConfig
from groundstation.edges.mcap_read import (
    METADATA_DIGEST_ATTACHMENT,
    METADATA_DIGEST_MEDIA_TYPE,
    LogData,
    metadata_digest,
    read_mcap,
)
from groundstation.errors import LogError

if TYPE_CHECKING:
    import foxglove

LOG_FORMAT_VERSION = "1"
"""Version of our channel layout; recorded in the ``run`` metadata and checked on read."""

PROFILE = "groundstation"

CHUNK_BYTES = 256 * 1024
"""Default chunk size, bytes: more than a flush interval of a live flight's messages."""
HAND_OVER_BYTES = 64 * 1024
"""Encoded messages waiting, bytes, at which they are handed to the SDK between flushes (a
burst this size is what a control tick may meet)."""

_LogFn = Callable[[bytes, int], None]
"""A channel's log function: the encoded message and its log time, ns."""

# orjson: numpy arrays as lists, NaN/inf as null, and faster than json.
_dumps = orjson.dumps
_NUMPY = orjson.OPT_SERIALIZE_NUMPY

_NUM = {"type": "number"}
_VEC3 = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}
_QUAT = {
    "type": "array",
    "items": _NUM,
    "minItems": 4,
    "maxItems": 4,
    "description": "(w, x, y, z)",
}
_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}

SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "pose": {
                "type": "object",
                "properties": {
                    "position": {"type": "object", "properties": {k: _NUM for k in "xyz"}},
                    "orientation": {"type": "object", "properties": {k: _NUM for k in "xyzw"}},
                },
            },
            "t_s": _NUM,
        },
    },
    "foxglove.Log": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "level": {"type": "integer"},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer"},
            "t_s": _NUM,
            "kind": {"type": "string"},
        },
    },
    "groundstation.Estimate": {
        "type": "object",
        "properties": {
            "t_s": _NUM,
            "p_world_m": _VEC3,
            "v_world_mps": _VEC3,
            "q_world_body": _QUAT,
        },
    },
    "groundstation.Reference": {
        "type": "object",
        "properties": {
            "t_s": _NUM,
            "mission_t_s": _NUM,
            "p_world_m": _VEC3,
            "v_world_mps": _VEC3,
            "a_world_mps2": _VEC3,
            "yaw_rad": _NUM,
        },
    },
    "groundstation.Setpoint": {
        "type": "object",
        "properties": {
            "t_s": _NUM,
            "a_world_mps2": _VEC3,
            "q_world_body": _QUAT,
            "thrust_n": _NUM,
            "thrust_normalized": _NUM,
        },
    },
    "groundstation.Nominal": {
        "type": "object",
        "properties": {
            "t_s": _NUM,
            "p_world_m": {"type": "array", "items": _VEC3},
            "v_world_mps": {"type": "array", "items": _VEC3},
        },
    },
    "groundstation.Tube": {
        "type": "object",
        "properties": {"t_s": _NUM, "halfwidth_m": _VEC3, "center_world_m": _VEC3},
    },
    "groundstation.Diagnostics": {
        "type": "object",
        "properties": {
            "t_s": _NUM,
            "controller": {"type": "string"},
            "status": {"type": "string"},
            "cost": {"type": ["number", "null"]},
            "iterations": {"type": ["integer", "null"]},
            "solve_time_s": {"type": ["number", "null"]},
            "fallback_count": {"type": "integer"},
            "step_latency_s": {"type": ["number", "null"]},
        },
    },
    "groundstation.TrueState": {
        "type": "object",
        "properties": {
            "t_s": _NUM,
            "p_world_m": _VEC3,
            "v_world_mps": _VEC3,
            "q_world_body": _QUAT,
            "w_body_radps": _VEC3,
            "thrust_n": _NUM,
            "disturbance_accel_world_mps2": _VEC3,
        },
    },
    "groundstation.Telemetry": {
        "type": "object",
        "properties": {"t_s": _NUM, "name": {"type": "string"}},
    },
    # Foxglove 3D-panel channels; checked against Foxglove's published definitions by
    # groundstation/analysis/foxglove.py (check_embedded_schema), which also builds the messages.
    "foxglove.FrameTransforms": {
        "type": "object",
        "properties": {
            "transforms": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "timestamp": _TIME,
                        "parent_frame_id": {"type": "string"},
                        "child_frame_id": {"type": "string"},
                        "translation": {"type": "object", "properties": {k: _NUM for k in "xyz"}},
                        "rotation": {"type": "object", "properties": {k: _NUM for k in "xyzw"}},
                    },
                },
            },
            "t_s": _NUM,
        },
    },
    "foxglove.SceneUpdate": {
        "type": "object",
        "properties": {
            "deletions": {"type": "array", "items": {"type": "object"}},
            "entities": {
                "type": "array",
                "items": {
                    "type": "object",
                    "properties": {
                        "timestamp": _TIME,
                        "frame_id": {"type": "string"},
                        "id": {"type": "string"},
                        "lifetime": _TIME,
                        "frame_locked": {"type": "boolean"},
                        "cubes": {"type": "array", "items": {"type": "object"}},
                        "lines": {"type": "array", "items": {"type": "object"}},
                    },
                },
            },
            "t_s": _NUM,
        },
    },
    "groundstation.TrackingError": {
        "type": "object",
        "properties": {
            "t_s": _NUM,
            "mission_t_s": _NUM,
            "e_world_m": _VEC3,
            "e_norm_m": _NUM,
        },
    },
    # A formation's closest pair at t_s: min_m their distance (world ENU positions, m), a < b
    # their names.
    "groundstation.Separation": {
        "type": "object",
        "properties": {
            "t_s": _NUM,
            "min_m": _NUM,
            "a": {"type": "string"},
            "b": {"type": "string"},
        },
    },
}

CHANNEL_SCHEMAS: dict[str, str] = {
    "/estimate": "groundstation.Estimate",
    "/reference": "groundstation.Reference",
    "/control/setpoint": "groundstation.Setpoint",
    "/control/nominal": "groundstation.Nominal",
    "/control/tube": "groundstation.Tube",
    "/control/diagnostics": "groundstation.Diagnostics",
    "/vehicle/telemetry": "groundstation.Telemetry",
    "/vehicle/true_state": "groundstation.TrueState",
    "/events": "foxglove.Log",
    "/tf": "foxglove.FrameTransforms",
    "/scene": "foxglove.SceneUpdate",
    "/scene/reference": "foxglove.SceneUpdate",
    "/control/error": "groundstation.TrackingError",
    "/formation/separation": "groundstation.Separation",
}
"""Fixed channels; ``/mocap/<body>/pose`` channels use foxglove.PoseInFrame. A fleet log has each
vehicle's channels under ``/<vehicle>`` (``/quad2/estimate``), with the same schemas."""


def _unprefixed_schema(topic: str) -> str | None:
    if topic.startswith("/mocap/") and topic.endswith("/pose"):
        return "foxglove.PoseInFrame"
    return CHANNEL_SCHEMAS.get(topic)


def schema_for_topic(topic: str) -> str:
    """The schema name a topic uses (a vehicle's ``/<name>/...`` as its un-prefixed channel)."""
    schema = _unprefixed_schema(topic)
    if schema is None and topic.count("/") >= 2:
        schema = _unprefixed_schema(topic[topic.index("/", 1) :])
    if schema is None:
        raise LogError(
            f"topic {topic!r}: unknown channel (allowed: {', '.join(CHANNEL_SCHEMAS)}, "
            "/mocap/<body>/pose, each also under /<vehicle>)"
        )
    return schema


class LogWriter:
    """Writes one MCAP file. Use as a context manager, or call :meth:`close` on every path.

    A write that fails (a full disk) stops the log: the file keeps what was flushed, later
    writes are dropped, and the failure is raised once as LogError from whichever call met it,
    or, given ``on_error``, handed to it instead (a live flight must not have a log failure
    surface inside its control tick or its callbacks). Creating the file and writing its
    metadata raise in either case.

    Metadata records are written first, in the order given (the SDK skips an empty record, so a
    name whose mapping is empty is absent from the file), after an attachment that holds their
    digest (:func:`~groundstation.edges.mcap_read.metadata_digest`): MCAP protects metadata only
    by the data section's CRC, which a file cut short lacks, and the digest, ahead of the
    records it covers and flushed with them, is in every file that holds any of them. Channels
    are created on their first message; each has its sequence numbers from 1, and publish time
    equals log time.
    """

    def __init__(
        self,
        path: str | Path,
        metadata: Mapping[str, Mapping[str, str]],
        *,
        chunk_size: int = CHUNK_BYTES,
        flush_interval_s: float = 0.5,
        live: LiveViewConfig | None = None,
        on_error: Callable[[LogError], None] | None = None,
    ) -> None:
        # Imported here, not with the module: readers (analysis, reports) never load the SDK,
        # which registers an exit hook when it is imported.
        import foxglove
        from foxglove.mcap import MCAPWriteOptions

        self.path = Path(path)
        self._context = foxglove.Context()
        # Before the file: a port in use fails (UsageError) without leaving an empty log.
        self.live = None if live is None else LiveView(self._context, live)
        """The live view, if one was asked for (stopped by :meth:`close`)."""
        options = MCAPWriteOptions(compression=None, profile=PROFILE, chunk_size=chunk_size)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = foxglove.open_mcap(
                self.path, allow_overwrite=True, context=self._context, writer_options=options
            )
        except OSError as exc:
            self._stop_live()
            raise LogError(f"{self.path}: cannot create log ({exc.strerror or exc})") from None
        self._schemas: dict[str, foxglove.Schema] = {}
        self._log: dict[str, _LogFn] = {}
        # Encoded messages not yet handed to the SDK: (channel's log function, JSON, log time ns).
        self._pending: list[tuple[_LogFn, bytes, int]] = []
        self._pending_bytes = 0
        self._hand_over_bytes = min(chunk_size, HAND_OVER_BYTES)
        self._flush_interval_s = flush_interval_s
        # Log time at which the next message flushes; -inf until the first message sets the
        # interval's start (a float compare per message, not a None check and a subtraction).
        self._next_flush_t = -math.inf
        # With a live view, log time at which the waiting messages are handed over next.
        self._live_interval_s = math.inf if live is None else live.hand_over_interval_s
        self._next_live_t = math.inf if live is None else -math.inf
        self._closed = False
        self._on_error = on_error
        records = {name: dict(data) for name, data in metadata.items() if data}
        try:
            self._writer.attach(
                log_time=0,
                create_time=0,
                name=METADATA_DIGEST_ATTACHMENT,
                media_type=METADATA_DIGEST_MEDIA_TYPE,
                data=metadata_digest(records),
            )
            for name, data in records.items():
                self._writer.write_metadata(name, data)
            self._writer.flush()
        except RuntimeError as exc:  # the SDK's FoxgloveError, e.g. the disk is full
            self._closed = True
            with contextlib.suppress(RuntimeError):
                self._writer.close()
            self._stop_live()
            raise LogError(f"{self.path}: cannot write log metadata ({exc})") from None

    def _channel(self, topic: str) -> _LogFn:
        """The log function of ``topic``'s channel, created on first use."""
        from foxglove import Schema as SdkSchema  # loaded by __init__ already

        schema_name = schema_for_topic(topic)
        schema = self._schemas.get(schema_name)
        if schema is None:
            schema = SdkSchema(
                name=schema_name,
                encoding="jsonschema",
                data=json.dumps(SCHEMAS[schema_name]).encode(),
            )
            self._schemas[schema_name] = schema
        # Context._create_channel is what foxglove.Channel(..., context=) calls; Channel itself
        # also files every channel in a module-level registry that is never emptied (~14 kB per
        # writer kept for the life of the process), and its log() re-checks each message's type.
        log = self._context._create_channel(topic, message_encoding="json", schema=schema).log
        self._log[topic] = log
        return log

    def write(self, topic: str, t_s: float, message: Mapping[str, Any]) -> None:
        """Log ``message`` (JSON-able; it should carry ``t_s``) on ``topic`` at driver time t_s.

        The message is encoded before this returns: the caller may reuse or change it.
        """
        if self._closed:
            return
        log = self._log.get(topic) or self._channel(topic)
        data = _dumps(message, option=_NUMPY)
        self._pending.append((log, data, round(t_s * 1e9) if t_s > 0.0 else 0))
        self._pending_bytes += len(data)
        if t_s >= self._next_flush_t:
            self.maybe_flush(t_s)
        elif self._pending_bytes >= self._hand_over_bytes:
            self._hand_over()
        elif t_s >= self._next_live_t:
            self._next_live_t = t_s + self._live_interval_s
            self._hand_over()

    def _hand_over(self) -> None:
        """Give the waiting messages to the SDK writer, in order (a full chunk goes to the file)."""
        pending = self._pending
        self._pending = []
        self._pending_bytes = 0
        for log, data, ns in pending:
            log(data, ns)

    def event(
        self, t_s: float, kind: str, message: str, level: int = 2, topic: str = "/events"
    ) -> None:
        """An event on ``topic`` (foxglove.Log layout; level 2 = INFO, 3 = WARNING, 4 = ERROR)."""
        self.write(
            topic,
            t_s,
            {
                "timestamp": stamp(t_s),
                "level": level,
                "message": message,
                "name": "groundstation",
                "file": "",
                "line": 0,
                "t_s": t_s,
                "kind": kind,
            },
        )

    def maybe_flush(self, t_s: float) -> None:
        """Finish the open chunk and flush the file if ``flush_interval_s`` of log time passed."""
        if self._next_flush_t == -math.inf:
            self._next_flush_t = t_s + self._flush_interval_s
        elif t_s >= self._next_flush_t:
            self.flush()
            self._next_flush_t = t_s + self._flush_interval_s

    def flush(self) -> None:
        """Finish the open chunk and write it to the OS (a killed process keeps it)."""
        if self._closed:
            return
        self._hand_over()
        try:
            self._writer.flush()
        except RuntimeError as exc:
            # A full disk fails every later write too: stop writing (the file keeps what was
            # flushed, read as incomplete) and report once, so the flight goes on without a log.
            self._closed = True
            self._failed(LogError(f"{self.path}: cannot write log ({exc}): logging stopped"))

    def _failed(self, error: LogError) -> None:
        if self._on_error is None:
            raise error from None
        self._on_error(error)

    def close(self) -> None:
        """Write the summary and close the file (idempotent)."""
        if self._closed:
            self._stop_live()
            return
        self._hand_over()
        self._closed = True
        try:
            self._writer.close()
        except RuntimeError as exc:
            self._failed(LogError(f"{self.path}: cannot finish log ({exc})"))
        finally:
            self._stop_live()

    def _stop_live(self) -> None:
        if self.live is not None:
            self.live.stop()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_log(path: str | Path) -> LogData:
    """Read a whole groundstation log (closed, cut short by a crash, or damaged: see
    :mod:`groundstation.edges.mcap_read`). Not an MCAP file, or not ours -> LogError."""
    log = read_mcap(path)
    run = log.metadata.get("run")
    if run is None:
        damaged = f" (damaged: {log.damage.describe()})" if log.damage else ""
        raise LogError(f"{log.path}: no 'run' metadata: not a groundstation log{damaged}")
    version = run.get("log_format_version")
    if version != LOG_FORMAT_VERSION:
        raise LogError(
            f"{log.path}: log format version {version!r}: this groundstation reads version {LOG_FORMAT_VERSION}"
        )
    return log
