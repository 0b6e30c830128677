"""PX4 requests in flight: one task per kind, the arm result kept for the preflight that asked."""

from __future__ import annotations

import asyncio
from collections.abc import Callable

from groundstation.core.flight_fsm import Px4Request
from groundstation.edges.mavlink.commands import CommandAck, MavResult
from groundstation.edges.mavlink.px4_link import Px4Link
from groundstation.live.events import Event


class Px4Requests:
    """Issues :class:`Px4Request` s on a link, at most one of each kind at a time."""

    def __init__(
        self,
        link: Px4Link,
        *,
        clock: Callable[[], float],
        arm_deadline_s: float,
        on_event: Callable[[Event], None],
    ) -> None:
        self._link = link
        self._clock = clock
        self._arm_deadline_s = arm_deadline_s
        self._on_event = on_event
        self._inflight: dict[Px4Request, asyncio.Task[None]] = {}
        self._epoch = 0
        self.arm_result = ""
        """This preflight's arm answer: '', 'accepted', 'rejected:<reason>'."""

    def new_preflight(self, cancel_arm: bool) -> None:
        """A preflight begins or ends: forget the arm answer (``cancel_arm``: and stop waiting
        for one, since it would belong to a preflight that is over)."""
        self.arm_result = ""
        self._epoch += 1
        arming = self._inflight.get(Px4Request.ARM)
        if cancel_arm and arming is not None:
            arming.cancel()

    def issue(self, request: Px4Request) -> None:
        """Send ``request`` unless one of its kind is still waiting for its answer."""
        request = Px4Request(request)  # an unknown request raises ValueError here
        if request in self._inflight:
            return
        task = asyncio.create_task(self._run(request), name=f"px4-{request}")
        self._inflight[request] = task
        task.add_done_callback(lambda _t: self._inflight.pop(request, None))

    async def _run(self, request: Px4Request) -> None:
        epoch = self._epoch
        try:
            ack = await self._send(request, epoch)
        except (TimeoutError, ConnectionError) as exc:
            if request is Px4Request.ARM and epoch == self._epoch:
                self.arm_result = f"rejected:{exc}"
            self._on_event(Event("command_failed", f"{request}: {exc}", 4))
            return
        ok = ack.result == MavResult.ACCEPTED
        self._on_event(Event("command", f"{request}: {ack.result.name}", 2 if ok else 3))

    async def _send(self, request: Px4Request, epoch: int) -> CommandAck:
        link = self._link
        match request:
            case Px4Request.OFFBOARD:
                return await link.set_offboard()
            case Px4Request.ARM:
                ack = await link.arm_until(self._clock() + self._arm_deadline_s)
                if epoch == self._epoch:
                    self.arm_result = (
                        "accepted"
                        if ack.result == MavResult.ACCEPTED
                        else f"rejected:{ack.result.name}"
                    )
                return ack
            case Px4Request.DISARM:
                # Never forced: PX4 denies a normal disarm until its land detector reports
                # landed, and the state machine asks only then (and again while PX4 is armed).
                return await link.disarm()
            case Px4Request.PX4_LAND:
                return await link.set_mode_land()
