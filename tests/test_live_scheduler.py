"""The tick scheduler's deadline grid on a fake clock."""

from __future__ import annotations

import pytest

from groundstation.live.scheduler import TickScheduler, TickTrigger
from groundstation.live.settings import TickSource

PERIOD = 1.0 / 30.0
MOCAP_HZ = 120.0


def grid(source: TickSource = TickSource.MOCAP, gain: float = 0.2) -> TickScheduler:
    s = TickScheduler(
        source, phase_gain=gain, spin_s=0.0015, period_s=PERIOD, mocap_rate_hz=MOCAP_HZ
    )
    s.deadline_s = 1.0
    return s


def test_the_window_is_half_a_mocap_period_and_only_in_mocap_mode() -> None:
    assert grid().window_s == pytest.approx(0.5 / MOCAP_HZ)
    assert grid(TickSource.CLOCK).window_s == 0.0
    slow = TickScheduler(
        TickSource.MOCAP, phase_gain=0.2, spin_s=0.0, period_s=0.004, mocap_rate_hz=MOCAP_HZ
    )
    assert slow.window_s == pytest.approx(0.002)  # at most half a tick


@pytest.mark.parametrize(
    ("t", "due"),
    [(1.0 - 0.5 / MOCAP_HZ - 1e-6, False), (1.0 - 0.5 / MOCAP_HZ, True), (1.01, True)],
)
def test_a_pose_in_the_window_starts_the_tick(t: float, due: bool) -> None:
    assert grid().due_on_pose(t) is due
    assert grid(TickSource.CLOCK).due_on_pose(t) is False


def test_the_grid_is_pulled_towards_the_pose_arrivals() -> None:
    s = grid()
    slot = s.begin(1.002, TickTrigger.MOCAP)
    assert slot.deadline_s == 1.0
    assert s.end(slot, 1.003) == 0
    assert s.deadline_s == pytest.approx(1.0 + PERIOD + 0.2 * 0.002)
    # An offset beyond the window moves the grid by at most gain * window.
    s = grid()
    assert s.end(s.begin(1.02, TickTrigger.MOCAP), 1.021) == 0
    assert s.deadline_s == pytest.approx(1.0 + PERIOD + 0.2 * s.window_s)
    # Clock ticks do not move it.
    s = grid()
    s.end(s.begin(1.004, TickTrigger.CLOCK), 1.005)
    assert s.deadline_s == pytest.approx(1.0 + PERIOD)


def test_a_tick_that_ends_past_the_next_window_skips_deadlines() -> None:
    s = grid(TickSource.CLOCK)
    slot = s.begin(1.0, TickTrigger.CLOCK)
    assert s.end(slot, 1.0 + 2.5 * PERIOD) == 2
    assert s.deadline_s == pytest.approx(1.0 + 3 * PERIOD)


def test_a_new_rate_restarts_a_running_grid() -> None:
    s = grid()
    s.set_rate(0.025, MOCAP_HZ, now_s=5.0)
    assert s.deadline_s == pytest.approx(5.025) and s.period_s == 0.025
    s.set_rate(0.025, MOCAP_HZ, now_s=6.0)  # same rate: grid untouched
    assert s.deadline_s == pytest.approx(5.025)


def test_a_late_pose_costs_no_deadline_the_window_end_runs_the_tick() -> None:
    # 120 Hz ticks on 120 Hz mocap: the window is half a period either side of the deadline.
    period = 1.0 / 120.0
    s = TickScheduler(
        TickSource.MOCAP, phase_gain=0.2, spin_s=0.0, period_s=period, mocap_rate_hz=120.0
    )
    s.deadline_s = 1.0
    w = s.window_s
    early = s.begin(1.0 - 0.9 * w, TickTrigger.MOCAP)  # a pose early in the window
    assert s.end(early, early.start_s + 0.002) == 0
    nxt = s.deadline_s
    assert nxt is not None
    assert not s.due_on_pose(nxt - w - 1e-6)  # the next pose is late: nothing before the window
    fallback = s.begin(nxt + w, TickTrigger.CLOCK)  # the window's end runs it on the prediction
    assert fallback.deadline_s == nxt
    assert s.end(fallback, fallback.start_s + 0.002) == 0
    # The two ticks are more than 1.5 periods apart, which a count of gaps takes for a miss.
    assert fallback.start_s - early.start_s > 1.5 * period
    # The late pose, arriving now, is in the next deadline's window and runs that tick at once.
    assert s.due_on_pose(fallback.start_s + 0.003)
