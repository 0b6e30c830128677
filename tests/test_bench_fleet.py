"""The vehicle-count bench's pieces that need no flight: its missions load (separation and
geofence checked by the loader), its counts are checked, its verdict is the stated bound."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from groundstation.bench.fleet import (
    SPACING_M,
    VEHICLE_COUNTS,
    _combined,
    hover_formation_text,
    hover_single_text,
    parse_counts,
    within_bound,
)
from groundstation.config.mission_loader import load_mission
from groundstation.core.formation import start_points_m
from groundstation.errors import UsageError


@pytest.mark.parametrize("count", [n for n in VEHICLE_COUNTS if n > 1])
def test_hover_formations_load_and_stand_in_a_row(tmp_path: Path, count: int) -> None:
    path = tmp_path / "m.toml"
    path.write_text(hover_formation_text("bench", count, 30.0, 20.0))
    mission = load_mission(path)
    assert mission.formation is not None and len(mission.formation.vehicles) == count
    starts = start_points_m(mission)
    xs = sorted(float(p[0]) for p in starts.values())
    assert [b - a for a, b in itertools.pairwise(xs)] == pytest.approx(
        [SPACING_M] * (count - 1), abs=1e-9
    )
    assert sum(xs) == pytest.approx(0.0, abs=1e-9)  # centred on the shared hover point
    assert all(float(p[2]) == pytest.approx(1.0) for p in starts.values())


def test_the_single_vehicle_case_is_the_same_hover_without_a_formation(tmp_path: Path) -> None:
    path = tmp_path / "m.toml"
    path.write_text(hover_single_text("bench", 30.0, 20.0))
    mission = load_mission(path)
    assert mission.formation is None and mission.rate_hz == 30.0


def test_counts_are_checked() -> None:
    assert parse_counts("1,2,10") == (1, 2, 10)
    for bad in ("0", "11", "2,x", ""):
        with pytest.raises(UsageError, match="--vehicle-counts"):
            parse_counts(bad)


def test_the_bound_is_p99_within_5_ms_and_no_missed_tick() -> None:
    run = {"step_p99_ms": 5.0, "missed_ticks": 0, "fly_missed_ticks": 0}
    assert within_bound(run)
    assert not within_bound({**run, "step_p99_ms": 5.01})
    assert not within_bound({**run, "missed_ticks": 1})
    assert not within_bound({**run, "fly_missed_ticks": 1})
    assert not within_bound({**run, "step_p99_ms": None})


def test_repeated_flights_combine_into_medians_and_summed_misses() -> None:
    def flight(p99: float, missed: int) -> dict[str, object]:
        return {
            "ticks": 600,
            "step_p50_ms": 1.0,
            "step_p99_ms": p99,
            "step_max_ms": 2 * p99,
            "compute_p99_ms_worst_vehicle": 1.5,
            "missed_ticks": missed,
            "fly_missed_ticks": 0,
            "exit_code": 0,
        }

    run = _combined(4, [flight(4.0, 0), flight(9.0, 0), flight(3.0, 0)])
    assert run["step_p99_ms"] == pytest.approx(4.0) and run["step_max_ms"] == pytest.approx(18.0)
    assert run["ticks"] == 1800 and run["within_bound"]
    run = _combined(4, [flight(4.0, 0), flight(3.0, 1)])
    assert run["missed_ticks"] == 1 and not run["within_bound"]
