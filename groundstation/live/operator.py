"""The command sequences that play the operator: "arm, then take off once armed".

One :class:`TakeoffSequence` serves both who use it: :class:`AutoOperator` (``fly`` without an
operator: arm once preflight passes, take off, give up if preflight never passes) and
:class:`OneClickStart` (the dashboard's "Start trial" on the ground means the whole flight).
Every step is still a request the state machine may refuse, with its reason shown. The state
machine starts the trial at the start point and lands after it; with
``FsmConfig.start_on_command`` it waits there, ready, for a ``start_trial`` that neither sequence
sends (the operator's second "Start trial", or a fleet's operator, which runs its services with
``auto=False``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from groundstation.core.flight_fsm import GROUND_STATES, FlightState
from groundstation.core.live_view import CommandKind, LiveSnapshot, OperatorCommand
from groundstation.live.events import Event
from groundstation.live.preflight import PreflightCondition, PreflightRefusal


class TakeoffSequence:
    """A take-off that waits for its arm.

    The pending take-off is dropped when its arm is refused (a refusal newer than the start:
    the last result may still show an earlier refusal), on :meth:`cancel`, or when the vehicle
    has not left the ground states within ``PENDING_TAKEOFF_S`` of the start, so that a later
    arm by other means never takes off.
    """

    PENDING_TAKEOFF_S = 20.0
    """How long a take-off waits for its arm to get under way, s."""

    def __init__(self) -> None:
        self.pending: OperatorCommand | None = None
        """The take-off waiting for the arm (None: none)."""
        self._since_s = 0.0
        self._result_at_start = ""

    def start(self, now_s: float, last_result: str, client_id: int = -1) -> OperatorCommand:
        """Begin at ``now_s`` (``last_result``: the service's last command result then); returns
        the arm command to send."""
        self._result_at_start = last_result
        self._since_s = now_s
        self.pending = OperatorCommand(CommandKind.TAKEOFF, client_id=client_id)
        return OperatorCommand(CommandKind.ARM, client_id=client_id)

    def cancel(self) -> None:
        """Drop the pending take-off."""
        self.pending = None

    def on_state(self, state: str, last_result: str, now_s: float) -> OperatorCommand | None:
        """The take-off to send now that the flight state is ``state`` (None: nothing to send)."""
        if self.pending is None:
            return None
        if state == FlightState.ARMED:
            cmd, self.pending = self.pending, None
            return cmd
        refused = last_result.startswith("arm: refused") and last_result != self._result_at_start
        stale = state in GROUND_STATES and now_s - self._since_s > self.PENDING_TAKEOFF_S
        if refused or stale:
            self.pending = None
        return None


@dataclass(frozen=True)
class AutoStep:
    """What the automatic operator does at one tick."""

    command: OperatorCommand | None = None
    """The command to hand to the state machine now (None: none)."""
    event: Event | None = None
    """An event to log (None: none)."""
    give_up: bool = False
    """Not armed in time: end the run (exit code NOT_ARMED)."""


class AutoOperator:
    """``fly`` without an operator: arm as soon as preflight passes, take off once armed; give up
    if the vehicle is not armed within ``arm_timeout_s`` of the first tick.

    While it waits it says what for, once per change of the failing check (its
    :class:`PreflightCondition`, not its text, which may carry a changing number), with the
    time waited so far.
    """

    def __init__(self, arm_timeout_s: float) -> None:
        self.arm_timeout_s = arm_timeout_s
        self._sequence = TakeoffSequence()
        self._t0_s: float | None = None
        self._waiting_for: PreflightCondition | None = None
        self._last_text = ""

    def step(
        self,
        now_s: float,
        state: str,
        preflight: PreflightRefusal | None,
        last_result: str,
    ) -> AutoStep:
        """The command for this tick in ``state``; ``preflight`` is why arming must wait (None
        if it need not)."""
        if self._t0_s is None:
            self._t0_s = now_s
        waited = now_s - self._t0_s
        takeoff = self._sequence.on_state(state, last_result, now_s)
        if takeoff is not None:
            return AutoStep(command=takeoff)
        if state != FlightState.IDLE:
            return AutoStep()
        if waited > self.arm_timeout_s:
            why = (preflight.text if preflight is not None else "") or last_result
            why = why or self._last_text or "preflight failing"
            return AutoStep(
                event=Event(
                    "auto_gave_up",
                    f"could not arm within {self.arm_timeout_s:g} s (fly --arm-timeout): {why}",
                    4,
                ),
                give_up=True,
            )
        condition = preflight.condition if preflight is not None else None
        event = None
        if preflight is not None and condition != self._waiting_for:
            event = Event(
                "preflight_wait", f"waiting to arm: {preflight.text} ({waited:.1f} s so far)"
            )
            self._last_text = preflight.text
        self._waiting_for = condition
        if preflight is not None:
            return AutoStep(event=event)
        return AutoStep(command=self._sequence.start(now_s, last_result))


class OneClickStart:
    """Makes "Start trial" on the ground mean the whole flight (a :class:`TakeoffSequence`);
    an arm, land, abort or hold by hand drops the pending take-off. In the air every command
    (a "Start trial" while ready at the start, a hold) goes to the state machine as it is.

    :meth:`submit` is called on the dashboard's threads and only posts commands; :meth:`update`
    is a view on the service's loop.
    """

    PENDING_TAKEOFF_S = TakeoffSequence.PENDING_TAKEOFF_S

    def __init__(
        self, submit: Callable[[OperatorCommand], None], clock: Callable[[], float] = time.monotonic
    ) -> None:
        self._submit = submit
        self._clock = clock
        self._state = "idle"
        self._last_result = ""
        self._sequence = TakeoffSequence()

    def submit(self, cmd: OperatorCommand) -> None:
        """An operator command from the dashboard."""
        if cmd.kind == CommandKind.START_TRIAL and self._state in GROUND_STATES:
            self._submit(self._sequence.start(self._clock(), self._last_result, cmd.client_id))
            return
        if cmd.kind in (CommandKind.ABORT, CommandKind.LAND, CommandKind.ARM, CommandKind.HOLD):
            self._sequence.cancel()
        self._submit(cmd)

    def update(self, snap: LiveSnapshot) -> None:
        """Sends the take-off once armed."""
        self._state = snap.flight_state
        self._last_result = snap.last_command_result
        takeoff = self._sequence.on_state(
            snap.flight_state, snap.last_command_result, self._clock()
        )
        if takeoff is not None:
            self._submit(takeoff)
