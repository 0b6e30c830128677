"""The supervisor task: PX4's global origin, its parameter read-back, and the link and mocap
counters to the log (growth of a bad-input counter is also a ``bad_input`` event)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

from groundstation.core.flight_fsm import FlightState
from groundstation.core.mocap_gate import MocapSample
from groundstation.edges.mavlink.px4_link import Px4Link
from groundstation.edges.mavlink.telemetry import GlobalOrigin
from groundstation.edges.mavlink.wire import DIALECT_NAME
from groundstation.edges.mocap_zenoh import MocapSubscriber
from groundstation.live.events import Event
from groundstation.live.preflight import PX4_PARAMS, PreflightFacts, px4_param_findings
from groundstation.live.records import LogSink
from groundstation.live.settings import LiveSettings
from groundstation.live.stats import BAD_LINK_COUNTERS, BAD_MOCAP_COUNTERS, GrowthWatch

POLL_S = 0.2
"""How often the supervisor looks at the link, s."""
ORIGIN_RESEND_S = 1.0
"""SET_GPS_GLOBAL_ORIGIN has no ACK: it is sent again this often until PX4's GPS_GLOBAL_ORIGIN
confirms it (a lost datagram must not leave PX4 without an origin and arming refused), s."""


class Supervisor:
    """Origin, parameters and counters of one run."""

    def __init__(
        self,
        settings: LiveSettings,
        link: Px4Link,
        mocap: MocapSubscriber,
        log: LogSink,
        *,
        clock: Callable[[], float],
        on_event: Callable[[Event], None],
    ) -> None:
        self.s = settings
        self._link = link
        self._mocap = mocap
        self._log = log
        self._clock = clock
        self._on_event = on_event
        self._watch = GrowthWatch()
        self._undecoded_said: set[int] = set()
        self.origin_sent = False
        """PX4 confirmed the global origin (its GPS_GLOBAL_ORIGIN)."""
        self._origin_sent_t: float | None = None
        self.params_done = False
        """The PX4 parameters have been read (or failed to be)."""
        self.params: dict[str, float] = {}
        """The values read, by name."""
        self.param_refusal = ""
        """Why the values read make flight unsafe ('' if they do not)."""

    async def run(self) -> None:
        """Until cancelled."""
        link = self._link
        next_counters = self._clock() + self.s.counters_interval_s
        while True:
            if link.vehicle is not None and not self.origin_sent:
                if link.telemetry().global_origin is not None and self._origin_sent_t is not None:
                    self._origin_confirmed()
                elif (
                    self._origin_sent_t is None
                    or self._clock() - self._origin_sent_t >= ORIGIN_RESEND_S
                ):
                    await self._set_origin()
            if link.vehicle is not None and not self.params_done:
                await self._read_params()
            now = self._clock()
            if now >= next_counters:
                self.log_counters(now)
                next_counters = now + self.s.counters_interval_s
            await asyncio.sleep(POLL_S)

    async def _set_origin(self) -> None:
        o = self.s.mocap.origin
        try:
            await self._link.set_global_origin(GlobalOrigin(o.lat_deg, o.lon_deg, o.alt_m))
        except (TimeoutError, ConnectionError) as exc:
            self._on_event(Event("origin_failed", f"global origin: {exc}", 3))
            return
        self._origin_sent_t = self._clock()

    def _origin_confirmed(self) -> None:
        o = self.s.mocap.origin
        self.origin_sent = True
        self._on_event(
            Event("origin", f"global origin set: {o.lat_deg:.6f}, {o.lon_deg:.6f}, {o.alt_m:.1f} m")
        )

    async def _read_params(self) -> None:
        warnings = []
        for name in PX4_PARAMS:
            if name in self.params:
                continue
            try:
                pv = await self._link.read_param(name)
                self.params[name] = float(pv.value)
            except (TimeoutError, ConnectionError) as exc:
                warnings.append(f"{name}: not read ({exc})")
        found = px4_param_findings(self.params)
        self.param_refusal = "; ".join(found.refusals)
        self.params_done = True
        self._on_event(Event("params", ", ".join(f"{k}={v:g}" for k, v in self.params.items())))
        for r in found.refusals:
            self._on_event(Event("param_refused", f"arming refused: {r}", 4))
        for w in [*warnings, *found.warnings]:
            self._on_event(Event("param_warning", w, 3))

    def preflight_facts(
        self, now: float, pose: MocapSample | None, state: FlightState = FlightState.IDLE
    ) -> PreflightFacts:
        """What arming depends on at ``now``, with ``pose`` the newest pose and ``state`` the
        flight state (PX4 armed in IDLE or LANDED was not armed by this run)."""
        link, s = self._link, self.s
        st = self._mocap.status(s.mocap.bodies[0])
        tel = link.telemetry()
        lp, bat = tel.local_position, tel.battery
        hb = tel.heartbeat
        return PreflightFacts(
            link_up=link.link_up(),
            armed_elsewhere=hb is not None
            and hb.armed
            and state in (FlightState.IDLE, FlightState.LANDED),
            mocap_fresh=pose is not None and pose.fresh(now, s.mocap_stale_s),
            mocap_window_full=st.window_full,
            mocap_rate_ok=st.rate_ok,
            mocap_rate_hz=st.rate_hz,
            mocap_min_rate_hz=s.mocap.gate.min_rate_hz,
            origin_sent=self.origin_sent,
            params_done=self.params_done,
            param_refusal=self.param_refusal,
            local_position_t_s=lp.t_s if lp is not None else None,
            local_position_xy_m=lp.p_world_m[:2] if lp is not None else None,
            mocap_xy_m=pose.p_world_m[:2] if pose is not None else None,
            battery_fraction=bat.remaining_fraction if bat is not None else None,
        )

    def log_counters(self, now: float) -> None:
        """Link and mocap-gate counters as telemetry records; growth of a bad-input counter is
        also an event, so bad input is both counted and logged."""
        link = asdict(self._link.counters())
        undecoded = self._link.undecoded_ids()
        link["undecoded_ids"] = {str(k): n for k, n in sorted(undecoded.items())}
        for msg_id in sorted(set(undecoded) - self._undecoded_said):
            self._undecoded_said.add(msg_id)
            self._on_event(
                Event(
                    "undecoded_message",
                    f"PX4 sends MAVLink message id {msg_id}, not in the {DIALECT_NAME} dialect: "
                    "counted (LINK_COUNTERS undecoded_ids), not decoded",
                )
            )
        self._log.write(
            "/vehicle/telemetry",
            now,
            {"t_s": now, "name": "LINK_COUNTERS", "direction": "local", "fields": link},
        )
        grown = self._watch.grown("link", link, BAD_LINK_COUNTERS)
        for body in self.s.mocap.bodies:
            st = self._mocap.status(body)
            gate: dict[str, Any] = asdict(st.counters)
            gate.update(body=body, rate_hz=st.rate_hz, callback_errors=self._mocap.callback_errors)
            self._log.write(
                "/vehicle/telemetry",
                now,
                {"t_s": now, "name": "MOCAP_GATE", "direction": "local", "fields": gate},
            )
            grown += self._watch.grown(f"mocap {body}", gate, BAD_MOCAP_COUNTERS)
        if grown:
            self._on_event(Event("bad_input", "counted and dropped: " + ", ".join(grown), 3))
