"""The ground-station link's counters: the endpoint's (shared with the vehicle side) plus its own."""

from __future__ import annotations

from dataclasses import dataclass

from groundstation.edges.mavlink.udp import EndpointCounts


@dataclass
class LinkCounters(EndpointCounts):
    """What :class:`~groundstation.edges.mavlink.px4_link.Px4Link` has seen and done since start
    (``Px4Link.counters()`` returns a copy; counts only grow)."""

    other_system: int = 0
    """Messages from a system id that is not the vehicle's (a second GCS, ...; dropped)."""
    other_vehicle: int = 0
    """HEARTBEATs of a second autopilot (another sysid; dropped)."""
    other_component: int = 0
    """Messages from the vehicle's sysid but another component (dropped)."""
    wrongly_targeted: int = 0
    """Messages whose target_system/component is neither us nor broadcast (dropped)."""
    before_discovery: int = 0
    """Messages that arrived before any vehicle was found and were not a vehicle HEARTBEAT."""
    peer_changes: int = 0
    """Times the vehicle's address was re-learned after the link had timed out (udpin)."""
    undecoded_messages: int = 0
    """Messages from the vehicle whose id the dialect lacks (PX4 sends newer ones than
    pymavlink knows): counted per id (``Px4Link.undecoded_ids()``), not bad input."""
    unmatched_acks: int = 0
    """COMMAND_ACKs for no command in flight."""
    commands_sent: int = 0
    """COMMAND_LONG/INT transmissions, retransmissions included."""
    command_retransmissions: int = 0
    """Retransmissions (confirmation > 0)."""
    command_timeouts: int = 0
    """Commands that got no ACK after all transmissions."""
    timesync_answered: int = 0
    """TIMESYNC requests of the vehicle answered."""
    timesync_samples: int = 0
    """Answers to our TIMESYNC requests used for the offset estimate."""
    ev_sent: int = 0
    """ODOMETRY (vision) messages sent."""
    ev_stale: int = 0
    """Poses not sent: already sent, older than the last sent, or older than max_age_s."""
    ev_rate_limited: int = 0
    """Poses not sent because the last one was too recent (rate limit)."""
    ev_invalid: int = 0
    """Poses not sent because they were not finite or the quaternion was not unit."""
    setpoints_sent: int = 0
    """SET_ATTITUDE_TARGET and SET_POSITION_TARGET_LOCAL_NED messages sent."""
    setpoints_stale: int = 0
    """Attitude setpoints not sent because they were older than setpoint_max_age_s."""
    not_connected_drops: int = 0
    """Streamed messages (EV, setpoints) dropped because no vehicle was known yet."""
