"""Fleet logs: one MCAP for N vehicles, each vehicle's channels under ``/<name>``.

A fleet flight writes ``/quad2/control/setpoint``, ``/quad2/estimate``, ``/quad2/events``,
``/quad2/mocap/quad2/pose``, ... for every vehicle, beside fleet-level channels (``/events``,
``/formation/separation``), and the metadata of a single-vehicle log plus a ``formation`` record.
This module names the vehicles of such a log and gives one vehicle's view of it: a
:class:`~groundstation.edges.mcap_read.LogData` whose channels are un-prefixed, as the vehicle's
own single-vehicle log would hold them, so every reader of a single-vehicle log (arrays, trial
metrics, segments, report, replay) reads it unchanged::

    log = read_log(path)
    vehicles(log)                       # ("quad1", "quad2", "quad3"); () for a single vehicle
    v = vehicle_view(log, "quad2")      # v.topics["/estimate"] is /quad2/estimate's records
    each_vehicle(log)                   # [quad1's view, quad2's, quad3's]; [log] for a single one

Views share the file's records (nothing is copied or decoded twice).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import replace
from typing import Any

import orjson

from groundstation.edges.mcap_read import LogData
from groundstation.errors import LogError

VEHICLE_MARKER_CHANNEL = "/control/setpoint"
"""A fleet log's ``/<name>/control/setpoint`` channel marks vehicle ``name``."""
FORMATION_RECORD = "formation"
"""The fleet log's metadata record that lists the formation's vehicles."""


def _names_in(value: Any) -> list[str]:
    """Vehicle names in one decoded field of the ``formation`` record: a list of names or of
    objects with a ``name``, or an object holding such a list as ``vehicles``."""
    if isinstance(value, dict):
        value = value.get("vehicles")
    if not isinstance(value, list):
        return []
    names = [v.get("name") if isinstance(v, dict) else v for v in value]
    return [n for n in names if isinstance(n, str)]


def vehicles_of(
    metadata: Mapping[str, Mapping[str, str]], channels: Iterable[str]
) -> tuple[str, ...]:
    """The vehicles a log holds: those its ``formation`` metadata record lists (fields read as
    JSON) that have a ``/<name>/...`` channel, in its order (the instance order), then any other
    with a ``/<name>/control/setpoint`` channel, in ``channels``' order. () for a single-vehicle
    log."""
    channels = list(channels)
    listed: list[str] = []
    for text in metadata.get(FORMATION_RECORD, {}).values():
        try:
            listed += _names_in(orjson.loads(text))
        except orjson.JSONDecodeError:
            continue
    # A listed vehicle without a channel has nothing to read (and a vehicle's view written back
    # as a log of its own keeps the record with un-prefixed channels: no vehicles).
    prefixes = {t[1:].split("/", 1)[0] for t in channels if t.count("/") >= 2}
    names = [n for n in listed if n in prefixes]
    for topic in channels:
        if topic.endswith(VEHICLE_MARKER_CHANNEL) and topic.count("/") == 3:
            names.append(topic[1 : -len(VEHICLE_MARKER_CHANNEL)])
    return tuple(dict.fromkeys(n for n in names if n and "/" not in n))


def vehicles(log: LogData) -> tuple[str, ...]:
    """The vehicles of a fleet log (:func:`vehicles_of`); () for a single-vehicle log and for a
    vehicle's view."""
    if log.vehicle is not None:
        return ()
    return vehicles_of(log.metadata, [*log.schemas, *log.topics])


def vehicle_view(log: LogData, name: str) -> LogData:
    """Vehicle ``name``'s view of a fleet log.

    - channels: its ``/<name>/...`` channels as ``/...`` (fleet-level ones left out);
    - metadata: the file's, with the vehicle's own records (``<name>/<record>`` or
      ``/<name>/<record>``) in place of the shared ones, and the ``mission`` record named
      ``"<mission>/<name>"`` (a formation's vehicle: readers judge it on its own shifted
      mission, :func:`groundstation.analysis.trial.own_mission`);
    - ``end_t_s``: the log time of the vehicle's last message, s;
    - ``complete``, ``damage``, ``metadata_checked``: the file's.

    LogError naming the log's vehicles if ``name`` is not one of them.
    """
    names = vehicles(log)
    if name not in names:
        have = f"vehicles: {', '.join(names)}" if names else "a single-vehicle log: no vehicles"
        raise LogError(f"{log.path}: no vehicle {name!r} in this log ({have})")
    return _view(log, name)


def _view(log: LogData, name: str) -> LogData:
    """:func:`vehicle_view` of a ``name`` known to be one of ``vehicles(log)``."""
    prefix = f"/{name}"
    n = len(prefix)
    metadata = dict(log.metadata)
    for key, record in log.metadata.items():
        for own in (f"{name}/", f"{prefix}/"):
            if key.startswith(own) and len(key) > len(own):
                metadata[key[len(own) :]] = record
    mission = metadata.get("mission")
    if mission is not None and "name" in mission and not mission["name"].endswith(prefix):
        metadata["mission"] = {**mission, "name": mission["name"] + prefix}
    topics = {t[n:]: rec for t, rec in log.topics.items() if t.startswith(prefix + "/")}
    last_ns = [rec.log_time_ns[-1] for rec in topics.values() if rec.log_time_ns]
    return replace(
        log,
        topics=topics,
        schemas={t[n:]: sc for t, sc in log.schemas.items() if t.startswith(prefix + "/")},
        metadata=metadata,
        end_t_s=max(last_ns) / 1e9 if last_ns else None,
        vehicle=name,
    )


def select_vehicle(log: LogData, vehicle: str | None) -> LogData:
    """``log`` itself (``vehicle`` None on a single-vehicle log) or a vehicle's view; LogError in
    one line for a fleet log without a vehicle (naming its vehicles) and for an unknown one."""
    if vehicle is not None:
        return vehicle_view(log, vehicle)
    names = vehicles(log)
    if names:
        raise LogError(
            f"{log.path}: a fleet log of {len(names)} vehicles ({', '.join(names)}): name one "
            "(analyze --vehicle NAME, vehicle=...)"
        )
    return log


def each_vehicle(log: LogData, vehicle: str | None = None) -> list[LogData]:
    """What a reader measures of ``log``, one entry per vehicle: ``vehicle``'s view (LogError
    naming the log's vehicles if it has none of that name), else every vehicle's view of a fleet
    log in instance order, else ``[log]`` for a single-vehicle log."""
    if vehicle is not None:
        return [vehicle_view(log, vehicle)]
    return [_view(log, name) for name in vehicles(log)] or [log]
