"""The MAVLink command protocol: COMMAND_LONG/INT out, COMMAND_ACK matched back, retries.

One transmission, then ``ack_timeout_s`` for its COMMAND_ACK; without one the command is sent
again with ``confirmation`` incremented (0 for the first send, as the protocol asks), up to
``retries`` times, then :class:`CommandTimeoutError`. An IN_PROGRESS ACK stops retransmission
and waits up to ``in_progress_timeout_s`` for the final ACK. Only one command with a given id is
in flight at a time (an ACK names only the command id), so a second caller with the same id
waits for the first to finish.

A TEMPORARILY_REJECTED answer is a final answer of that command; retrying it until a deadline
(PX4 refusing to arm until EKF2 has aligned on vision) is :func:`retry_while_temporarily_rejected`,
and each of its attempts is a new command, so its confirmation starts at 0 again.

Transport-free: the link passes a ``transmit(confirmation)`` callable and feeds ACKs in.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from groundstation.edges.mavlink.wire import MavResult, result_from_code
from groundstation.errors import GroundstationError

__all__ = [
    "CommandAck",
    "CommandTimeoutError",
    "CommandTracker",
    "LinkError",
    "MavResult",
    "NotConnectedError",
    "ParamTimeoutError",
    "retry_while_temporarily_rejected",
]


class LinkError(GroundstationError):
    """Base of the MAVLink link's runtime errors."""


class NotConnectedError(LinkError, ConnectionError):
    """No vehicle has been discovered yet (or the link is closed): nothing to send to."""


class CommandTimeoutError(LinkError, TimeoutError):
    """A command got no final COMMAND_ACK after all its transmissions."""

    def __init__(self, command: int, attempts: int, waited_s: float):
        super().__init__(
            f"MAVLink command {command}: no COMMAND_ACK after {attempts} transmission(s), "
            f"{waited_s:.2f} s"
        )
        self.command = command
        """The MAV_CMD id."""
        self.attempts = attempts
        """Transmissions made."""


class ParamTimeoutError(LinkError, TimeoutError):
    """A parameter read got no PARAM_VALUE after all its requests."""


@dataclass(frozen=True)
class CommandAck:
    """The final answer to one command."""

    command: int
    """MAV_CMD id."""
    result: MavResult
    """The result (UNKNOWN for numbers outside MAV_RESULT)."""
    result_code: int
    """The raw result number."""
    progress: int
    """COMMAND_ACK.progress (percent while IN_PROGRESS; PX4 also uses it on denials)."""
    result_param2: int
    """COMMAND_ACK.result_param2 (command specific)."""
    transmissions: int
    """How many times the command was sent before this ACK (1 = no retransmission)."""
    t_s: float
    """Arrival time of the ACK, link clock, s."""

    @property
    def accepted(self) -> bool:
        """result is ACCEPTED."""
        return self.result is MavResult.ACCEPTED


class CommandTracker:
    """Matches COMMAND_ACKs to in-flight commands; runs the retransmission loop."""

    def __init__(self, clock: Callable[[], float]):
        self._clock = clock
        self._pending: dict[int, asyncio.Queue[CommandAck]] = {}
        self._locks: dict[int, asyncio.Lock] = {}

    def in_flight(self, command: int) -> bool:
        """Whether a command with this id waits for its ACK."""
        return command in self._pending

    def on_ack(self, command: int, result_code: int, progress: int, result_param2: int) -> bool:
        """Feed one COMMAND_ACK (already checked to come from the vehicle, to us).

        Returns False when no command with that id is in flight (a late or foreign ACK).
        """
        queue = self._pending.get(command)
        if queue is None:
            return False
        queue.put_nowait(
            CommandAck(
                command=command,
                result=result_from_code(result_code),
                result_code=result_code,
                progress=progress,
                result_param2=result_param2,
                transmissions=0,
                t_s=self._clock(),
            )
        )
        return True

    async def run(
        self,
        command: int,
        transmit: Callable[[int], None],
        *,
        ack_timeout_s: float,
        retries: int,
        in_progress_timeout_s: float,
        on_retry: Callable[[int], None] | None = None,
    ) -> CommandAck:
        """Send ``command`` via ``transmit(confirmation)`` until its final ACK.

        ``on_retry(confirmation)`` is told about every retransmission (for counters and logs).
        Raises :class:`CommandTimeoutError` when no final ACK arrives.
        """
        lock = self._locks.setdefault(command, asyncio.Lock())
        async with lock:
            queue: asyncio.Queue[CommandAck] = asyncio.Queue()
            self._pending[command] = queue
            started = self._clock()
            transmissions = 0
            try:
                for confirmation in range(retries + 1):
                    if confirmation > 0 and on_retry is not None:
                        on_retry(confirmation)
                    transmit(confirmation)
                    transmissions += 1
                    ack = await self._await_final(queue, ack_timeout_s, in_progress_timeout_s)
                    if ack is not None:
                        return _with_transmissions(ack, transmissions)
            finally:
                del self._pending[command]
            raise CommandTimeoutError(command, transmissions, self._clock() - started)

    @staticmethod
    async def _await_final(
        queue: asyncio.Queue[CommandAck], ack_timeout_s: float, in_progress_timeout_s: float
    ) -> CommandAck | None:
        timeout_s = ack_timeout_s
        while True:
            try:
                ack = await asyncio.wait_for(queue.get(), timeout_s)
            except TimeoutError:
                return None
            if ack.result is not MavResult.IN_PROGRESS:
                return ack
            # The vehicle has it and works on it: no retransmission, wait longer for the end.
            timeout_s = in_progress_timeout_s


def _with_transmissions(ack: CommandAck, transmissions: int) -> CommandAck:
    return CommandAck(
        command=ack.command,
        result=ack.result,
        result_code=ack.result_code,
        progress=ack.progress,
        result_param2=ack.result_param2,
        transmissions=transmissions,
        t_s=ack.t_s,
    )


async def retry_while_temporarily_rejected(
    attempt: Callable[[], Awaitable[CommandAck]],
    *,
    clock: Callable[[], float],
    deadline_s: float,
    interval_s: float,
) -> CommandAck:
    """Repeat ``attempt()`` while it answers TEMPORARILY_REJECTED (or times out) and time remains.

    ``deadline_s`` is on ``clock``. Returns the first ACK that is not TEMPORARILY_REJECTED, or
    the last TEMPORARILY_REJECTED one at the deadline; re-raises the last CommandTimeoutError if
    the deadline passes without any ACK at all.
    """
    last_ack: CommandAck | None = None
    while True:
        try:
            last_ack = await attempt()
        except CommandTimeoutError:
            if clock() + interval_s > deadline_s:
                if last_ack is not None:
                    return last_ack
                raise
        else:
            if last_ack.result is not MavResult.TEMPORARILY_REJECTED:
                return last_ack
            if clock() + interval_s > deadline_s:
                return last_ack
        await asyncio.sleep(interval_s)
