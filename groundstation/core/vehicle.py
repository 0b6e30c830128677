"""The simulated vehicle: the paper's model, an attitude loop, disturbances (fast sim and mock).

It plays the part PX4 and the airframe play in the lab: it takes an attitude setpoint with a
normalized thrust (what SET_ATTITUDE_TARGET carries), runs its attitude loop at its own rate, and
integrates the model with RK4 on a fixed physics grid. Time is an argument: the fast sim drives
it on virtual time, the mock on the wall clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.core.attitude.base import AttitudeController, Quat, Vec3
from groundstation.core.disturbance import Disturbance
from groundstation.core.model import INPUT_SIZE, STATE_SIZE, pack_params
from groundstation.core.params import VehicleParams


@dataclass(frozen=True)
class RigidBodyState:
    """True state of the simulated vehicle."""

    t_s: float
    """Simulation time, s."""
    p_world_m: Vec3
    """Position, world ENU, m."""
    v_world_mps: Vec3
    """Velocity, world ENU, m/s."""
    q_world_body: Quat
    """Attitude, body FLU -> world ENU, (w, x, y, z)."""
    w_body_radps: Vec3
    """Angular velocity, body FLU, rad/s."""
    thrust_n: float
    """Actual collective thrust (after the lag), N."""


@dataclass(frozen=True)
class VehicleCommand:
    """An attitude setpoint as PX4 receives it, in our frames."""

    q_world_body_sp: Quat
    """Desired attitude, body FLU -> world ENU, (w, x, y, z)."""
    thrust_normalized: float
    """Collective thrust in [0, 1] (PX4's normalized thrust)."""


DISTURBANCE_HOLD_TICKS = 10
"""Longest stretch (physics ticks) a disturbance value is held: 8.3 ms at 1200 Hz."""

IDLE_COMMAND = VehicleCommand(q_world_body_sp=(1.0, 0.0, 0.0, 0.0), thrust_normalized=0.0)
"""Motors off, level."""


class SimulatedVehicle:
    """Model + attitude loop on a physics grid of ``physics_hz``; the attitude loop runs every
    ``round(physics_hz / attitude.rate_hz)`` physics steps."""

    def __init__(
        self,
        params: VehicleParams,
        attitude: AttitudeController,
        *,
        physics_hz: float = 1200.0,
        disturbance: Disturbance | None = None,
        initial: RigidBodyState | None = None,
    ) -> None:
        if physics_hz < 500.0:
            raise ValueError(f"physics_hz = {physics_hz}: must be >= 500 (RK4 at >= 500 Hz)")
        self._params = params
        self._pp = pack_params(params)
        self._attitude = attitude
        self._dt = 1.0 / physics_hz
        self._att_every = max(1, round(physics_hz / attitude.rate_hz))
        if abs(self._att_every * attitude.rate_hz - physics_hz) > 1e-6 * physics_hz:
            # The attitude loop is discretized at its own rate: it must sit on the physics grid.
            raise ValueError(
                f"attitude rate_hz = {attitude.rate_hz}: must divide physics_hz = {physics_hz} "
                f"(e.g. {physics_hz / 4:g} or {physics_hz / 2:g})"
            )
        self._disturbance = disturbance
        from groundstation.core import kernels  # numba: a start-up cost, paid here, not on import

        kernels.warm_up()
        self._kernels = kernels
        compiled = getattr(attitude, "compiled_arrays", None)
        self._compiled = compiled() if compiled is not None else None
        self._q_sp = np.array([1.0, 0.0, 0.0, 0.0])
        self._command: VehicleCommand | None = None  # the one in _u[0] and _q_sp
        self._x = np.zeros(STATE_SIZE)
        self._u = np.zeros(INPUT_SIZE)
        self._x[6] = 1.0
        self._tick = 0
        self._t0 = 0.0
        self._on_ground = True
        if initial is not None:
            self.reset(initial)

    @property
    def physics_dt_s(self) -> float:
        """Integration step, s."""
        return self._dt

    @property
    def params(self) -> VehicleParams:
        """The vehicle's true parameters."""
        return self._params

    @property
    def t_s(self) -> float:
        """Current simulation time, s."""
        return self._t0 + self._tick * self._dt

    @property
    def on_ground(self) -> bool:
        """True while the vehicle rests on the ground plane z = 0."""
        return self._on_ground

    def reset(self, state: RigidBodyState) -> None:
        """Place the vehicle at ``state`` (time included) and reset the attitude loop."""
        x = self._x
        x[0:3] = state.p_world_m
        x[3:6] = state.v_world_mps
        x[6:10] = state.q_world_body
        x[10:13] = state.w_body_radps
        x[13] = state.thrust_n
        x[14:17] = 0.0
        self._t0 = state.t_s
        self._tick = 0
        self._on_ground = state.p_world_m[2] <= 0.0
        self._attitude.reset()

    @property
    def state(self) -> RigidBodyState:
        """The true state now."""
        # Read on every control tick of the fast sim (the true-state log): one list of floats,
        # tuples of it (no numpy slices), fields by position (keywords cost a frozen dataclass
        # more).
        x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10, x11, x12, x13 = self._x[:14].tolist()
        return RigidBodyState(
            self._t0 + self._tick * self._dt,  # t_s
            (x0, x1, x2),  # p_world_m
            (x3, x4, x5),  # v_world_mps
            (x6, x7, x8, x9),  # q_world_body
            (x10, x11, x12),  # w_body_radps
            x13,  # thrust_n
        )

    def pose(self) -> tuple[float, Vec3, Quat]:
        """The true pose now, (t_s, p_world_m, q_world_body): what a mocap system samples,
        without the rest of :attr:`state` (the fast sim samples it 120 times a second)."""
        x0, x1, x2, _, _, _, x6, x7, x8, x9 = self._x[:10].tolist()
        return self._t0 + self._tick * self._dt, (x0, x1, x2), (x6, x7, x8, x9)

    def advance_to(self, t_s: float, command: VehicleCommand) -> None:
        """Integrate to the physics tick nearest ``t_s`` holding ``command``.

        The disturbance is evaluated at the start of each segment of at most
        ``DISTURBANCE_HOLD_TICKS`` physics ticks and held over it.
        """
        target = round((t_s - self._t0) / self._dt)
        u = self._u
        if command is not self._command:
            # A command is held over several calls (the fast sim advances to every mocap sample,
            # the command changes at the control rate): convert and copy it once.
            self._command = command
            u[0] = self._params.normalized_to_thrust_n(command.thrust_normalized)
            self._q_sp[:] = command.q_world_body_sp
        while self._tick < target:
            n = min(target - self._tick, DISTURBANCE_HOLD_TICKS)
            self._apply_disturbance()
            if self._compiled is not None:
                gains, att_state = self._compiled
                self._on_ground = self._kernels.rk4_steps_px4(
                    self._x,
                    u,
                    self._pp,
                    self._dt,
                    n,
                    self._tick,
                    self._att_every,
                    self._q_sp,
                    gains,
                    att_state,
                    self._on_ground,
                    self._params.hover_thrust_n,
                )
                self._tick += n
            else:
                self._advance_interpreted(n, command)

    def _apply_disturbance(self) -> None:
        u = self._u
        if self._disturbance is None or self._on_ground:
            u[4] = u[5] = u[6] = 0.0
            return
        x0, x1, x2, v0, v1, v2 = self._x[:6].tolist()
        u[4], u[5], u[6] = self._disturbance.accel_world_mps2(
            self._t0 + self._tick * self._dt, (x0, x1, x2), (v0, v1, v2)
        )

    def _advance_interpreted(self, n_ticks: int, command: VehicleCommand) -> None:
        """``n_ticks`` physics ticks with an attitude loop that has no compiled form."""
        x, u = self._x, self._u
        end = self._tick + n_ticks
        while self._tick < end:
            n = min(self._att_every - (self._tick % self._att_every), end - self._tick)
            if self._tick % self._att_every == 0:
                if self._on_ground and u[0] <= self._params.hover_thrust_n:
                    # Sitting on the ground: no attitude to hold, integrators must not wind up.
                    self._attitude.reset()
                    u[1] = u[2] = u[3] = 0.0
                else:
                    xl = x.tolist()
                    u[1], u[2], u[3] = self._attitude.update(
                        self.t_s,
                        (xl[6], xl[7], xl[8], xl[9]),
                        (xl[10], xl[11], xl[12]),
                        command.q_world_body_sp,
                    )
            self._on_ground = self._kernels.rk4_steps(x, u, self._pp, self._dt, n)
            self._tick += n

    def advance(self, dt_s: float, command: VehicleCommand) -> RigidBodyState:
        """Integrate ``dt_s`` more seconds holding ``command``; returns the new state."""
        self.advance_to(self.t_s + dt_s, command)
        return self.state
