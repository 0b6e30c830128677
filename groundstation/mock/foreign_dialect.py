"""Messages PX4 v1.15 sends that are outside the dialect of the link (pymavlink's ``common`` /
``development`` know none of them), built as raw MAVLink 2 frames.

Seen from PX4 v1.15.2 SITL on the offboard link, each about once a second: LINK_NODE_STATUS (8,
``src/modules/mavlink/streams/LINK_NODE_STATUS.hpp``), TIME_ESTIMATE_TO_TARGET (380, ``streams/
TIME_ESTIMATE_TO_TARGET.hpp``) and CURRENT_EVENT_SEQUENCE (411, the events interface,
``src/modules/mavlink/mavlink_events.cpp``). Lengths and CRC extras are those of the MAVLink
XML's generated C headers (MAVLINK_MSG_ID_<NAME>_LEN / _CRC), so a client that knows the
messages (MAVSDK) checks them as valid; one that does not sees a well-formed unknown id.

They are framed by pymavlink's own MAVLink 2 framing (:class:`ForeignMavlinkMessage`), so the
endpoint that sends everything else packs them too: the same sequence numbers, and signed with
the link's key when signing is on, as PX4 signs every message it sends.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import development as mavlink2


@dataclass(frozen=True)
class ForeignMessage:
    """One message outside the link's dialect."""

    msg_id: int
    """MAVLink message id."""
    name: str
    """MAVLink name."""
    crc_extra: int
    """CRC_EXTRA seed of its definition."""
    payload: bytes
    """Payload in wire order (fields by size, then as defined)."""


def link_node_status(t_boot_ms: int, messages_sent: int, messages_received: int) -> ForeignMessage:
    """LINK_NODE_STATUS (8, 36 bytes, CRC extra 117): timestamp uint64, tx_rate, rx_rate,
    messages_sent, messages_received, messages_lost uint32, rx_parse_err, tx_overflows,
    rx_overflows uint16, tx_buf, rx_buf uint8."""
    payload = struct.pack(
        "<QIIIIIHHHBB",
        t_boot_ms,
        0,
        0,
        messages_sent & 0xFFFFFFFF,
        messages_received & 0xFFFFFFFF,
        0,
        0,
        0,
        0,
        0,
        0,
    )
    return ForeignMessage(8, "LINK_NODE_STATUS", 117, payload)


def time_estimate_to_target() -> ForeignMessage:
    """TIME_ESTIMATE_TO_TARGET (380, 20 bytes, CRC extra 232): safe_return, land,
    mission_next_item, mission_end, commanded_action int32 s; -1 = not available (no mission,
    no RTL estimate in a mocap lab)."""
    return ForeignMessage(380, "TIME_ESTIMATE_TO_TARGET", 232, struct.pack("<iiiii", *([-1] * 5)))


def current_event_sequence(sequence: int) -> ForeignMessage:
    """CURRENT_EVENT_SEQUENCE (411, 3 bytes, CRC extra 106): sequence uint16, flags uint8."""
    return ForeignMessage(
        411, "CURRENT_EVENT_SEQUENCE", 106, struct.pack("<HB", sequence & 0xFFFF, 0)
    )


class ForeignMavlinkMessage(mavlink2.MAVLink_message):
    """A :class:`ForeignMessage` as a pymavlink message: ``pack(mav)`` frames it as pymavlink
    frames the messages it knows (trailing zero bytes of the payload truncated, CRC extra, and
    signed when ``mav`` signs), so ``MavlinkUdpEndpoint.pack`` sends it like any other."""

    def __init__(self, msg: ForeignMessage) -> None:
        super().__init__(msg.msg_id, msg.name)
        self._foreign = msg

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        """The MAVLink 2 frame, stamped with ``mav``'s ids and sequence number."""
        return bytes(self._pack(mav, self._foreign.crc_extra, self._foreign.payload))


def frame(msg: ForeignMessage, seq: int, system_id: int, component_id: int) -> bytes:
    """The unsigned MAVLink 2 frame of ``msg`` with sequence number ``seq``."""
    mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    mav.seq = seq & 0xFF
    return ForeignMavlinkMessage(msg).pack(mav)
