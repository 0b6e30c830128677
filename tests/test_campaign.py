"""Campaign variants and report notes: each variant means the same whatever the calibration's
defaults, the paper-form rows are always present, and the notes are computed from the rows."""

from __future__ import annotations

import argparse
import csv
import dataclasses
from pathlib import Path
from typing import Any

import pytest

from groundstation.cli.main import main
from groundstation.core.controllers.mpc_config import TubeMpcConfig
from groundstation.core.controllers.registry import SIM_CONTROLLERS
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.errors import ControllerConfigError
from groundstation.sim.campaign import (
    TRIALS,
    VARIANTS,
    _run_one,
    comparison_notes,
    default_variants,
    explanation_notes,
    specs_for,
    variant_config,
    variant_label,
    variant_of,
)

REPO = Path(__file__).resolve().parents[1]
PAPER = ControllersConfig()


def switches(c: ControllersConfig) -> tuple[str, str, str, str, str]:
    return (
        c.mpc.input_reference,
        c.mpc.disturbance_model,
        c.tube_mpc.mpc.input_reference,
        c.tube_mpc.mpc.disturbance_model,
        c.tube_mpc.ancillary,
    )


@pytest.mark.parametrize(
    ("variant", "expect"),
    [
        ("paper", ("zero", "none", "zero", "none", "proportional")),
        ("model-input", ("model", "none", "model", "none", "proportional")),
        ("integral", ("model", "none", "model", "none", "integral")),
        ("offset-free", ("model", "input", "model", "input", "proportional")),
    ],
)
def test_each_variant_sets_all_three_switches_and_nothing_else(variant: str, expect) -> None:
    for start in (PAPER, variant_config(PAPER, "integral"), variant_config(PAPER, "offset-free")):
        c = variant_config(start, variant)
        assert switches(c) == expect
        assert variant_of(c) == variant
        # horizons, weights, limits, the other controllers: as calibrated
        assert c.mpc.q == start.mpc.q and c.tube_mpc.mpc.horizon_np == start.tube_mpc.mpc.horizon_np
        assert c.lqr == start.lqr and c.pid == start.pid and c.disturbance == start.disturbance


def test_the_paper_form_is_recognized_and_added_only_when_the_calibration_is_not_in_it() -> None:
    assert variant_of(PAPER) == "paper" and default_variants(PAPER) == ["offset-free"]
    ours = variant_config(PAPER, "integral")
    assert default_variants(ours) == ["paper", "offset-free"]
    # a mix that is none of the variants (MPC cost differs from the Tube-MPC's)
    mixed = dataclasses.replace(PAPER, mpc=dataclasses.replace(PAPER.mpc, input_reference="model"))
    assert variant_of(mixed) is None and default_variants(mixed) == ["paper", "offset-free"]
    assert variant_config(PAPER, "") is PAPER


def test_impossible_and_unknown_variants_fail_before_any_run() -> None:
    optimize = dataclasses.replace(PAPER, tube_mpc=TubeMpcConfig(initial_nominal="optimize"))
    with pytest.raises(ControllerConfigError, match="propagate"):
        variant_config(optimize, "integral")
    with pytest.raises(ValueError, match="unknown variant"):
        variant_config(PAPER, "pi")


def test_specs_run_variants_for_mpc_and_tube_mpc_only(tmp_path: Path) -> None:
    specs = specs_for(
        REPO / "missions",
        ["circle"],
        ["tube-mpc", "mpc", "lqr"],
        2,
        "px4",
        None,
        tmp_path,
        True,
        ("paper", "offset-free"),
    )
    labels = sorted({variant_label(s.controller, s.variant) for s in specs})
    assert labels == sorted(
        [
            "tube-mpc",
            "tube-mpc+paper",
            "tube-mpc+offset-free",
            "mpc",
            "mpc+paper",
            "mpc+offset-free",
            "lqr",
        ]
    )
    assert len(specs) == 7 * 2  # offset-free named twice, run once; identical seeds per label
    assert {s.seed for s in specs} == {0, 1}
    assert len({s.log_path for s in specs}) == len(specs)
    with pytest.raises(ValueError, match="unknown variant"):
        specs_for(REPO / "missions", ["circle"], ["mpc"], 1, "px4", None, tmp_path, False, ("x",))


def row(trial: str, ctrl: str, rmse: float, **extra: Any) -> dict[str, Any]:
    return {"trial": trial, "controller": ctrl, "rmse_m": rmse, **extra}


RESULTS = [
    row("circle", "tube-mpc", 0.198),
    row("circle", "mpc", 0.232),
    row("circle", "tube-mpc+model-input", 0.130),
    row("circle", "mpc+model-input", 0.176),
    row("circle", "tube-mpc+integral", 0.015),
    row("circle", "mpc+integral", 0.176),
    row("circle", "lqr", 0.130),
    row("fan", "tube-mpc", 0.1585, tube_outside_pct=50.0, integrator_holds=0.0),
    row("fan", "mpc", 0.215),
    row("fan", "tube-mpc+model-input", 0.1585, tube_outside_pct=50.0, integrator_holds=0.0),
    row("fan", "mpc+model-input", 0.215),
    row("fan", "tube-mpc+integral", 0.016, tube_outside_pct=60.0, integrator_holds=3.0),
    row("fan", "mpc+integral", 0.215),
    row("fan", "lqr", 0.1585),
]


def test_comparison_notes_state_each_variants_verdict() -> None:
    notes = comparison_notes(RESULTS)
    text = "\n".join(notes)
    assert "circle: Tube-MPC RMSE 0.1980 m is lower than MPC's 0.2320 m" in text
    assert "circle: Tube-MPC RMSE 0.1980 m does NOT meet the paper's 0.072 m." in text
    assert "circle: Tube-MPC+integral RMSE 0.0150 m meets the paper's 0.072 m." in text
    assert "fan: Tube-MPC+integral RMSE 0.0160 m is lower than MPC+integral's 0.2150 m" in text
    assert any(n.startswith("circle/tube-mpc/rmse_m: ours 0.198 vs paper 0.072") for n in notes)


def test_explanations_are_computed_from_the_rows_that_ran() -> None:
    notes = explanation_notes(RESULTS, PAPER, 5.2)
    text = "\n".join(notes)
    assert "that is the paper's form" in notes[0]
    # the lag of the ||u|| cost, from the paper-form (unlabelled here) and model-input rows
    assert "costs Tube-MPC +0.068 m of RMSE (0.198 m, vs 0.130 m" in text
    # the bias, from the model-input and integral rows, with sigma / K_p from the bound
    assert "up to 0.115 m" in text and "circle 0.130 -> 0.015 m, fan 0.159 -> 0.016 m" in text
    # Tube-MPC's fan lead over MPC in the proportional form is the LQR feedback
    assert "equals LQR's (0.1585 vs 0.1585 m)" in text
    assert "no integral action" in text and "0.0150 vs 0.1760 m" in text
    assert "tube-mpc+integral 60 %" in text and "over the whole campaign: 3" in text
    # with the integral calibration as the base, the unlabelled rows are not the paper's form
    ours = variant_config(PAPER, "integral")
    relabelled = [
        dict(r, controller=r["controller"].replace("+integral", "+x"))
        if "+integral" in r["controller"]
        else r
        for r in RESULTS
    ]
    notes2 = explanation_notes(relabelled, ours, None)
    assert "NOT the paper's form" in notes2[0]
    assert all("costs Tube-MPC" not in n for n in notes2)  # no '+paper' rows: not guessed


def test_a_variant_run_is_labelled_and_counts_the_tube(tmp_path: Path) -> None:
    specs = specs_for(
        REPO / "missions", ["takeoff"], ["tube-mpc"], 1, "px4", None, tmp_path, False, ("integral",)
    )
    spec = next(s for s in specs if s.variant == "integral")
    m = _run_one(spec)
    assert m["controller"] == "tube-mpc+integral" and m["variant"] == "integral"
    assert 0.0 <= m["tube_outside_pct"] <= 100.0 and m["integrator_holds"] >= 0.0
    assert m["fallbacks"] == 0


def test_cli_rejects_an_unknown_variant_in_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["campaign", "--variants", "pi", "--out", "/nonexistent/never-written"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "--variants 'pi'" in err
    assert all(v in err for v in VARIANTS)


@pytest.mark.parametrize("airframe", ["default", "sih"])
def test_the_campaign_has_a_px4_row_on_every_trial(airframe: str, tmp_path: Path) -> None:
    out = tmp_path / "campaign"
    argv = ["campaign", "--controllers", "px4", "--seeds", "1", "--variants", "none"]
    argv += ["--jobs", "1", "--missions", str(REPO / "missions"), "--out", str(out)]
    argv += ["--calibration", str(REPO / "calibration"), "--airframe", airframe]
    assert main(argv) == 0
    with (out / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert sorted(r["trial"] for r in rows) == sorted(TRIALS)
    assert {r["controller"] for r in rows} == {"px4"} and {r["airframe"] for r in rows} == {
        airframe
    }
    assert all(0.0 < float(r["rmse_m"]) < 0.6 for r in rows)
    report = (out / "report.md").read_text()
    assert report.count("| px4 |") == len(TRIALS)
    assert "px4 rows: PX4 v1.15's own position control" in report


def test_the_campaign_flies_px4_by_default() -> None:
    from groundstation.cli.campaign import register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["campaign", "--out", "x"])
    assert args.controllers.split(",") == list(SIM_CONTROLLERS) and "px4" in SIM_CONTROLLERS
