"""The router bench's pieces that need no namespace or flight: the latency of each setpoint
from a log's records (the definition the namespace test bounds too), the distributions, the
medians over runs and the ratio, its mission, and the one-line refusal without root."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from groundstation.bench import netns, router_latency
from groundstation.bench.router_latency import (
    circle_text,
    compare,
    distribution_ms,
    trial_latencies_ms,
)
from groundstation.cli.main import main
from groundstation.config.mission_loader import load_mission
from groundstation.errors import BenchError

MOCK_LATENCY_S = 0.005


def _pose(seq: int, latency_s: float, arrival_t_s: float) -> dict[str, Any]:
    return {"seq": seq, "latency_s": latency_s, "arrival_t_s": arrival_t_s}


def _diag(t_s: float, seq: int | None, sent_t_s: float) -> dict[str, Any]:
    return {"t_s": t_s, "pose_seq": seq, "sent_t_s": sent_t_s}


def test_latency_is_publish_to_arrival_plus_arrival_to_sent_inside_the_trial() -> None:
    events = [
        {"t_s": 9.0, "kind": "state:takeoff"},
        {"t_s": 10.0, "kind": "trial_start"},
        {"t_s": 12.0, "kind": "trial_end"},
    ]
    poses = [
        _pose(1, 0.0060, 9.50),  # its setpoint is before the trial
        _pose(2, 0.0065, 10.50),  # publish -> arrival 1.5 ms
        _pose(3, 0.0052, 11.00),  # 0.2 ms
        {"seq": None, "latency_s": 0.0, "arrival_t_s": 0.0},  # an unnumbered pose: never used
    ]
    diags = [
        _diag(9.5, 1, 9.501),
        _diag(10.5, 2, 10.5025),  # + 2.5 ms in fly: 4.0 ms
        _diag(11.0, 3, 11.0008),  # + 0.8 ms: 1.0 ms
        _diag(11.5, 7, 11.501),  # its pose was not logged
        _diag(11.6, None, 11.601),  # no pose
        _diag(12.5, 3, 12.501),  # after the trial
    ]
    e2e, hop = trial_latencies_ms(events, poses, diags, 20.0, MOCK_LATENCY_S)
    np.testing.assert_allclose(e2e, [4.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(hop, [1.5, 0.2], atol=1e-9)


def test_a_trial_without_its_end_runs_to_the_log_end_and_one_never_started_is_refused() -> None:
    poses = [_pose(1, 0.006, 10.0), _pose(2, 0.006, 30.0)]
    diags = [_diag(10.0, 1, 10.001), _diag(30.0, 2, 30.001)]
    start = [{"t_s": 5.0, "kind": "trial_start"}]
    e2e, _ = trial_latencies_ms(start, poses, diags, 20.0, MOCK_LATENCY_S)
    np.testing.assert_allclose(e2e, [2.0], atol=1e-9)
    with pytest.raises(BenchError, match="no trial_start"):
        trial_latencies_ms([], poses, diags, 20.0, MOCK_LATENCY_S)


def test_distribution_percentiles_and_max() -> None:
    d = distribution_ms([float(x) for x in range(101, 0, -1)])  # 1..101 in any order
    assert d["samples"] == 101
    for key, want in (("p50_ms", 51.0), ("p90_ms", 91.0), ("p99_ms", 100.0), ("max_ms", 101.0)):
        assert abs(d[key] - want) < 1e-9, (key, d)
    with pytest.raises(BenchError):
        distribution_ms([])


def _run(p50: float, p99: float, cpu: float | None = None) -> dict[str, Any]:
    e2e = {"samples": 2000, "p50_ms": p50, "p90_ms": p50 + 1, "p99_ms": p99, "max_ms": p99 + 5}
    run: dict[str, Any] = {"e2e": e2e, "publish_to_arrival": {"p50_ms": p50 / 2, "p99_ms": p99},
                           "missed_ticks": 1}  # fmt: skip
    if cpu is not None:
        run["router_cpu_ms_per_s"] = cpu
    return run


def test_medians_over_runs_with_their_spread_and_the_ratio_of_the_medians() -> None:
    router = [_run(1.6, 9.0, 11.0), _run(1.4, 6.0, 12.0), _run(2.2, 7.0, 10.0)]
    loop = [_run(1.0, 3.0), _run(0.7, 4.0), _run(0.8, 2.0)]
    f = compare(router, loop)
    r = f["router"]
    assert r["runs"] == 3 and r["samples"] == 6000
    assert r["e2e"]["p50_ms"] == {"median": 1.6, "min": 1.4, "max": 2.2}
    assert r["e2e"]["p99_ms"]["median"] == 7.0
    assert r["router_cpu_ms_per_s"]["median"] == 11.0
    assert "router_cpu_ms_per_s" not in f["loopback"]
    assert f["router"]["fly_missed_ticks"] == 3
    assert abs(f["ratio_p50_router_over_loopback"] - 1.6 / 0.8) < 1e-12
    assert abs(f["ratio_p99_router_over_loopback"] - 7.0 / 3.0) < 1e-12


@pytest.mark.parametrize("trial_s", [15.0, 70.0])
def test_the_circle_loads_and_lasts_the_asked_trial(tmp_path: Path, trial_s: float) -> None:
    path = tmp_path / "circle.toml"
    path.write_text(circle_text(trial_s))
    mission = load_mission(path)
    assert mission.rate_hz == 30.0
    # The loader's default duration: the trial's own length + 2 s of hover.
    assert abs(mission.duration_s - (trial_s + 2.0)) < 1e-3, mission.duration_s


def test_the_default_flight_gives_at_least_2000_setpoints() -> None:
    defaults = router_latency.bench_router_latency.__kwdefaults__
    assert defaults is not None and defaults["trial_s"] * 30.0 >= 2000, defaults


def test_fly_ticks_from_its_json_summary() -> None:
    text = 'groundstation fly: armed\n{\n  "missed_ticks": 2,\n  "late_ticks": 1\n}\n'
    assert router_latency._fly_ticks(text) == {"missed_ticks": 2, "late_ticks": 1}
    assert router_latency._fly_ticks("no summary") == {"missed_ticks": None, "late_ticks": None}


def test_netns_unavailable_without_root(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(netns.shutil, "which", lambda _: "ip")
    monkeypatch.setattr(netns.os, "geteuid", lambda: 1000)
    assert netns.netns_unavailable() == "ip netns needs root (CI runs as root)"
    monkeypatch.setattr(netns.shutil, "which", lambda _: None)
    assert "iproute2" in (netns.netns_unavailable() or "")


def test_bench_router_without_namespaces_is_one_line_and_exit_2(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(router_latency, "netns_unavailable", lambda: "ip netns needs root")
    assert main(["bench", "--only", "router", "--json"]) == 2
    out = capsys.readouterr()
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and "network namespaces unavailable: ip netns needs root" in lines[0]
    assert out.out == ""
