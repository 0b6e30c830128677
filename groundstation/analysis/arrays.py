"""A log as numpy arrays, one call: ``load_log(path)["/estimate"]["p_world_m"]`` is (N, 3).

Example (a notebook)::

    from groundstation.analysis.arrays import load_log

    log = load_log("logs/circle-lqr-s1.mcap")
    est = log["/estimate"]
    t, p = est.t_s, est["p_world_m"]          # (N,), (N, 3); t in s on the driver clock
    pose = log["/mocap/quad/pose"]
    pose["p_world_m"], pose["q_world_body"]   # derived from the PoseInFrame layout, (w, x, y, z)
    log.metadata["mission"]["name"], log.complete, log.damage, log.end_t_s

Every channel gives its messages' fields flattened with dots (``pose.position.x``), numbers as
float arrays (JSON null -> NaN), number lists as (N, k) arrays, lists of vectors as (N, a, b)
arrays, strings as str arrays. ``t_s`` is the message's own time field (the driver clock; for
mocap poses the exposure stamp), ``log_t_s`` the MCAP log time (when it was recorded).

The log is read by :func:`groundstation.edges.mcap_log.read_log` (the ``mcap`` library, every
CRC checked); a topic's JSON is decoded in one call when first read, and each field is built
when first read. ``log.complete`` is true only for a closed, intact file; ``log.damage`` says
what a damaged one lost. No pandas: numpy arrays per field are what the analysis needs, and
``pandas.DataFrame(dict(log[topic].fields))`` is one line away for those who want it.

A fleet log (one MCAP for N vehicles, each vehicle's channels under ``/<name>``)::

    log_vehicles("logs/fleet.mcap")                   # ("quad1", "quad2", "quad3")
    q2 = load_log("logs/fleet.mcap", vehicle="quad2")
    q2["/estimate"]                                   # the file's /quad2/estimate

``vehicle=None`` (the default) reads the file as it is: a single-vehicle log, or a fleet log's
every channel with its prefix (``/formation/separation``, ``/quad2/estimate``, ...).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from groundstation.edges.fleet_log import vehicle_view, vehicles
from groundstation.edges.mcap_log import read_log
from groundstation.edges.mcap_read import LogDamage, LogData, TopicRecords


def _column(values: Sequence[Any]) -> npt.NDArray[Any]:
    """One field over all messages -> an array (see the module docstring for the rules)."""
    first = next((v for v in values if v is not None), None)
    if first is None:
        return np.full(len(values), np.nan)
    if isinstance(first, bool):
        return np.array([bool(v) for v in values])
    if isinstance(first, int | float):
        if all(type(v) is int for v in values):
            return np.array(values, dtype=np.int64)
        return np.array([np.nan if v is None else v for v in values], dtype=np.float64)
    if isinstance(first, str):
        return np.array(["" if v is None else v for v in values], dtype=str)
    if isinstance(first, list):
        try:
            return np.array([np.nan if v is None else v for v in values], dtype=np.float64)
        except (ValueError, TypeError):
            pass
        arr = np.empty(len(values), dtype=object)
        try:
            # Ragged number lists (e.g. nominal plans of varying length): one array each.
            arr[:] = [None if v is None else np.asarray(v, dtype=np.float64) for v in values]
        except (ValueError, TypeError):
            # Lists of objects (Foxglove transforms, scene entities): kept as decoded.
            arr[:] = list(values)
        return arr
    arr = np.empty(len(values), dtype=object)
    arr[:] = list(values)
    return arr


def _field_names(
    msgs: Sequence[Mapping[str, Any]], prefix: str, out: dict[str, tuple[str, ...]]
) -> None:
    """Dotted names of the leaf fields -> their key path (keys: union over the messages;
    inside nested objects, over a sample of them, as our layouts are fixed)."""
    keys: dict[str, None] = dict.fromkeys(msgs[0]) if msgs else {}
    if set().union(*msgs) != keys.keys():  # a message with a key the first lacks: rare
        for m in msgs:
            keys.update(dict.fromkeys(m))
    step = max(1, len(msgs) // 200)
    for k in keys:
        first = next((v for m in msgs if (v := m.get(k)) is not None), None)
        name = f"{prefix}{k}"
        if isinstance(first, dict):
            sub = [v for m in msgs[::step] if isinstance(v := m.get(k), dict)] or [first]
            inner: dict[str, tuple[str, ...]] = {}
            _field_names(sub, "", inner)
            for n, path in inner.items():
                out[f"{name}.{n}"] = (k, *path)
        else:
            out[name] = (k,)


def _dig(m: Any, path: tuple[str, ...]) -> Any:
    for k in path:
        if not isinstance(m, dict):
            return None
        m = m.get(k)
    return m


def _values(msgs: Sequence[dict[str, Any]], path: tuple[str, ...]) -> list[Any]:
    """The value at ``path`` in each message (None where a message lacks it)."""
    if len(path) == 1:
        (a,) = path
        return [m.get(a) for m in msgs]
    try:
        # Our layouts are fixed: a direct lookup per message, unless one lacks the path.
        if len(path) == 2:
            a, b = path
            return [m[a][b] for m in msgs]
        if len(path) == 3:
            a, b, c = path
            return [m[a][b][c] for m in msgs]
    except (KeyError, TypeError):
        pass
    return [_dig(m, path) for m in msgs]


class _LazyFields(Mapping[str, npt.NDArray[Any]]):
    """Flattened fields, each built from the messages on first access (a report reads few)."""

    def __init__(self, msgs: list[dict[str, Any]], schema: str) -> None:
        self._msgs = msgs
        self._paths: dict[str, tuple[str, ...]] = {}
        _field_names(msgs, "", self._paths)
        self._derived: dict[str, tuple[str, ...]] = {}
        if schema == "foxglove.PoseInFrame" and "pose.position.x" in self._paths:
            self._derived["p_world_m"] = tuple(f"pose.position.{k}" for k in "xyz")
            if "pose.orientation.w" in self._paths:
                self._derived["q_world_body"] = tuple(f"pose.orientation.{k}" for k in "wxyz")
        self._cache: dict[str, npt.NDArray[Any]] = {}

    def __getitem__(self, name: str) -> npt.NDArray[Any]:
        arr = self._cache.get(name)
        if arr is not None:
            return arr
        if name in self._derived:
            arr = np.column_stack([self[n] for n in self._derived[name]])
        elif name in self._paths:
            arr = _column(_values(self._msgs, self._paths[name]))
        else:
            raise KeyError(name)
        self._cache[name] = arr
        return arr

    def __iter__(self) -> Iterator[str]:
        return iter([*self._paths, *self._derived])

    def __len__(self) -> int:
        return len(self._paths) + len(self._derived)

    def __contains__(self, name: object) -> bool:
        return name in self._paths or name in self._derived


@dataclass(frozen=True)
class ChannelArrays:
    """One channel as arrays: ``ch["p_world_m"]``, ``ch.t_s``, ``len(ch)``."""

    topic: str
    """The channel."""
    schema: str
    """Its schema name (``groundstation.Estimate``, ``foxglove.PoseInFrame``, ...)."""
    log_t_s: npt.NDArray[np.float64]
    """MCAP log time of each message, s (driver clock)."""
    fields: Mapping[str, npt.NDArray[Any]]
    """Flattened fields by dotted name."""

    @property
    def t_s(self) -> npt.NDArray[np.float64]:
        """The messages' own ``t_s`` field, s (log time where a channel has none)."""
        t = self.fields.get("t_s")
        return self.log_t_s if t is None else np.asarray(t, dtype=np.float64)

    @property
    def names(self) -> list[str]:
        """Field names."""
        return list(self.fields)

    def __getitem__(self, name: str) -> npt.NDArray[Any]:
        try:
            return self.fields[name]
        except KeyError:
            raise KeyError(
                f"{self.topic}: no field {name!r} (fields: {', '.join(self.fields)})"
            ) from None

    def __contains__(self, name: object) -> bool:
        return name in self.fields

    def __len__(self) -> int:
        return int(self.log_t_s.shape[0])


def channel_arrays(topic: str, schema: str, rec: TopicRecords) -> ChannelArrays:
    """Arrays of one topic's messages (each field built when first read)."""
    return ChannelArrays(
        topic=topic,
        schema=schema,
        log_t_s=np.array(rec.log_time_ns, dtype=np.float64) / 1e9,
        fields=_LazyFields(rec.messages, schema),
    )


class LogArrays(Mapping[str, ChannelArrays]):
    """A log as a mapping topic -> :class:`ChannelArrays` (built on first access)."""

    def __init__(self, raw: LogData) -> None:
        self.raw = raw
        self._cache: dict[str, ChannelArrays] = {}

    @property
    def path(self) -> Path:
        """The file."""
        return self.raw.path

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (run, mission, calibration, controller)."""
        return self.raw.metadata

    @property
    def complete(self) -> bool:
        """True if the log was closed and nothing in it is damaged."""
        return self.raw.complete

    @property
    def end_t_s(self) -> float | None:
        """Log time of the last message, s."""
        return self.raw.end_t_s

    @property
    def damage(self) -> LogDamage | None:
        """What is damaged and what was lost (None if nothing read is damaged)."""
        return self.raw.damage

    def __getitem__(self, topic: str) -> ChannelArrays:
        ch = self._cache.get(topic)
        if ch is None:
            rec = self.raw.topics.get(topic)
            if rec is None:
                raise KeyError(
                    f"{self.raw.path}: no channel {topic!r} (channels: {', '.join(self.raw.topics)})"
                )
            ch = channel_arrays(topic, self.raw.schemas.get(topic, ""), rec)
            self._cache[topic] = ch
        return ch

    def __iter__(self) -> Iterator[str]:
        return iter(self.raw.topics)

    def __len__(self) -> int:
        return len(self.raw.topics)

    @property
    def vehicle(self) -> str | None:
        """The fleet log's vehicle this is the view of (None: the whole file)."""
        return self.raw.vehicle

    @property
    def vehicles(self) -> tuple[str, ...]:
        """The vehicles of a fleet log; () for a single-vehicle log and a vehicle's view."""
        return vehicles(self.raw)

    def pose_topics(self) -> list[str]:
        """The ``/mocap/<body>/pose`` channels, sorted."""
        return sorted(t for t in self.raw.topics if t.startswith("/mocap/") and t.endswith("/pose"))


def load_log(path: str | Path, vehicle: str | None = None) -> LogArrays:
    """Read a log into arrays per channel (closed, truncated or damaged: see ``complete`` and
    ``damage``); files that are not groundstation logs raise LogError.

    ``vehicle``: one vehicle of a fleet log, its channels un-prefixed (LogError naming the log's
    vehicles if it holds no such vehicle); None: the file as it is."""
    raw = read_log(path)
    return LogArrays(raw if vehicle is None else vehicle_view(raw, vehicle))


def log_vehicles(path: str | Path) -> tuple[str, ...]:
    """The vehicles of a fleet log, in instance order; () for a single-vehicle log."""
    return vehicles(read_log(path))
