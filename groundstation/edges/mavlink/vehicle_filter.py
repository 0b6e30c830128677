"""Which inbound messages the ground station acts on: vehicle discovery and source filtering.

The vehicle is the first autopilot whose HEARTBEAT arrives (optionally only a given sysid; with
``udpout`` only from the configured address). After that, only messages from its address, its
system and component, addressed to us or broadcast, pass; everything else is counted and
dropped. With ``udpin`` a vehicle that comes back from another address after the link timed out
is re-learned.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from groundstation.edges.mavlink.counters import LinkCounters
from groundstation.edges.mavlink.telemetry import VehicleInfo
from groundstation.edges.mavlink.udp import Address, RateLimitedLog
from groundstation.edges.mavlink.wire import dialect as mavlink2

log = logging.getLogger(__name__)

_NOT_AUTOPILOT_TYPES = frozenset(
    {
        mavlink2.MAV_TYPE_GCS,
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink2.MAV_TYPE_GIMBAL,
        mavlink2.MAV_TYPE_CAMERA,
        mavlink2.MAV_TYPE_ADSB,
    }
)


def is_autopilot_heartbeat(msg: Any) -> bool:
    """A HEARTBEAT of a flight controller (not of a GCS, companion, gimbal, camera, ...)."""
    return msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID and msg.type not in _NOT_AUTOPILOT_TYPES


class VehicleFilter:
    """Discovery and filtering state of one link."""

    def __init__(
        self,
        *,
        our_ids: tuple[int, int],
        vehicle_system_id: int | None,
        udpin: bool,
        peer: Address | None,
        counts: LinkCounters,
        log_bad: RateLimitedLog,
        link_up: Callable[[], bool],
        on_discovered: Callable[[VehicleInfo], None],
    ) -> None:
        self._our_ids = our_ids
        self._want_sysid = vehicle_system_id
        self._udpin = udpin
        self._counts = counts
        self._log_bad = log_bad
        self._link_up = link_up
        self._on_discovered = on_discovered
        self.peer = peer
        """Where we send: the vehicle's address (udpin, once found) or the configured one."""
        self.vehicle: VehicleInfo | None = None
        """The discovered vehicle, or None."""

    def accept(self, msg: Any, addr: Address, t_s: float) -> bool:
        """Whether the link should act on ``msg`` (a valid message from ``addr``)."""
        c = self._counts
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        is_heartbeat = msg.get_msgId() == mavlink2.MAVLINK_MSG_ID_HEARTBEAT
        vehicle = self.vehicle
        if vehicle is None:
            if not (
                is_heartbeat and self._is_vehicle_heartbeat(msg, sysid) and self._may_discover(addr)
            ):
                c.before_discovery += 1
                return False
            vehicle = self._discover(msg, addr, t_s)
        if addr != vehicle.address:
            same_vehicle = sysid == vehicle.system_id and compid == vehicle.component_id
            if is_heartbeat and self._udpin and same_vehicle and not self._link_up():
                c.peer_changes += 1
                log.warning("vehicle %d now sends from %s (was %s)", sysid, addr, vehicle.address)
                vehicle = self._discover(msg, addr, t_s)
            else:
                c.foreign_address += 1
                self._log_bad("foreign", "MAVLink %s from foreign address %s", msg.get_type(), addr)
                return False
        if sysid != vehicle.system_id:
            if is_heartbeat and is_autopilot_heartbeat(msg):
                c.other_vehicle += 1
                self._log_bad("other_vehicle", "a second vehicle (sysid %d) at %s", sysid, addr)
            else:
                c.other_system += 1
                self._log_bad("other_system", "MAVLink %s from sysid %d", msg.get_type(), sysid)
            return False
        if compid != vehicle.component_id:
            c.other_component += 1
            return False
        if not self._targets_us(msg):
            c.wrongly_targeted += 1
            self._log_bad(
                "wrongly_targeted",
                "MAVLink %s targeted at %s/%s, not us",
                msg.get_type(),
                getattr(msg, "target_system", None),
                getattr(msg, "target_component", None),
            )
            return False
        return True

    def _is_vehicle_heartbeat(self, msg: Any, sysid: int) -> bool:
        want = self._want_sysid
        return is_autopilot_heartbeat(msg) and (want is None or sysid == want)

    def _may_discover(self, addr: Address) -> bool:
        return self._udpin or addr == self.peer

    def _discover(self, msg: Any, addr: Address, t_s: float) -> VehicleInfo:
        vehicle = VehicleInfo(
            system_id=msg.get_srcSystem(),
            component_id=msg.get_srcComponent(),
            autopilot=int(msg.autopilot),
            vehicle_type=int(msg.type),
            address=addr,
            t_s=t_s,
        )
        self.vehicle = vehicle
        self.peer = addr
        log.info("vehicle sysid %d compid %d at %s", vehicle.system_id, vehicle.component_id, addr)
        self._on_discovered(vehicle)
        return vehicle

    def _targets_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self._our_ids[0]) and tc in (0, self._our_ids[1])
