"""Messages PX4 v1.15 sends that are outside the dialect of the link (pymavlink's ``common`` /
``development`` know none of them), built as raw MAVLink 2 frames.

Seen from PX4 v1.15.2 SITL on the offboard link, each about once a second: LINK_NODE_STATUS (8,
``src/modules/mavlink/streams/LINK_NODE_STATUS.hpp``), TIME_ESTIMATE_TO_TARGET (380, ``streams/
TIME_ESTIMATE_TO_TARGET.hpp``) and CURRENT_EVENT_SEQUENCE (411, the events interface,
``src/modules/mavlink/mavlink_events.cpp``). Lengths and CRC extras are those of the MAVLink
XML's generated C headers (MAVLINK_MSG_ID_<NAME>_LEN / _CRC), so a client that knows the
messages (MAVSDK) checks them as valid; one that does not sees a well-formed unknown id.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from pymavlink.generator.mavcrc import x25crc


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


def frame(msg: ForeignMessage, seq: int, system_id: int, component_id: int) -> bytes:
    """The MAVLink 2 frame (unsigned; trailing zero bytes of the payload truncated, as MAVLink 2
    senders do)."""
    payload = msg.payload
    n = len(payload)
    while n > 1 and payload[n - 1] == 0:
        n -= 1
    payload = payload[:n]
    header = struct.pack(
        "<BBBBBBBHB",
        0xFD,
        len(payload),
        0,
        0,
        seq & 0xFF,
        system_id,
        component_id,
        msg.msg_id & 0xFFFF,
        msg.msg_id >> 16,
    )
    crc = x25crc(header[1:] + payload)
    crc.accumulate(bytes([msg.crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)
