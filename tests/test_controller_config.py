"""[mpc] / [tube_mpc] tables and disturbance.toml: good files load, bad ones fail in one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from groundstation.config.controller_config import (
    load_disturbance,
    load_mpc_config,
    load_tube_mpc_config,
)
from groundstation.config.controllers_loader import load_controllers
from groundstation.config.fields import parse_table
from groundstation.core.controllers.mpc_config import MpcConfig, TubeMpcConfig
from groundstation.core.controllers.tube_mpc import build_tube_mpc
from groundstation.core.params import PAPER_VEHICLE
from groundstation.core.tube import PAPER_DISTURBANCE
from groundstation.errors import CalibrationError, ConfigError, ControllerConfigError

REPO = Path(__file__).resolve().parents[1]

BASE = """
horizon_np = 10
control_horizon_nc = 5
q = [3.0, 0.0, 0.0, 1.0]
r = 0.1
u_max_mps2 = 3.5
v_max_mps = 2.0
"""


def tables(body: str, extra: str = "") -> str:
    return f"[mpc]\n{body}\n{extra}\n[tube_mpc]\n{body}\n{extra}\n"


def load_both(text: str) -> tuple[MpcConfig, TubeMpcConfig]:
    t = parse_table(text, "controllers.toml", ControllerConfigError)
    return load_mpc_config(t.table("mpc")), load_tube_mpc_config(t.table("tube_mpc"))


def test_paper_values_load() -> None:
    mpc, tube = load_both(
        "[mpc]\n" + BASE + "\n[tube_mpc]\n" + BASE + 'initial_nominal = "optimize"\n'
    )
    assert mpc.horizon_np == 10 and mpc.control_horizon_nc == 5
    assert mpc.q == ((3.0, 0.0), (0.0, 1.0)) and mpc.r == 0.1
    assert tube.mpc.u_max_mps2 == 3.5 and tube.initial_nominal == "optimize"
    assert mpc.source == "controllers.toml: mpc."


def test_defaults_equal_the_paper() -> None:
    c = MpcConfig()
    assert (c.horizon_np, c.control_horizon_nc, c.q, c.r, c.u_max_mps2) == (
        10,
        5,
        ((3.0, 0.0), (0.0, 1.0)),
        0.1,
        3.5,
    )
    assert c.terminal_cost == "dare" and c.input_reference == "zero"


def test_osqp_subtable_loads() -> None:
    text = "[mpc]\n" + BASE + "\n[mpc.osqp]\neps_abs = 1e-6\nmax_iter = 100\n"
    t = parse_table(text, "c.toml", ControllerConfigError)
    cfg = load_mpc_config(t.table("mpc"))
    assert cfg.osqp.eps_abs == 1e-6 and cfg.osqp.max_iter == 100


def bad(text: str, cls: type[ConfigError] = ControllerConfigError) -> str:
    with pytest.raises(cls) as exc:
        t = parse_table(text, "controllers.toml", ControllerConfigError)
        load_mpc_config(t.table("mpc"))
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith("controllers.toml: ")
    return msg


@pytest.mark.parametrize(
    ("replace", "by", "expect"),
    [
        ("q = [3.0, 0.0, 0.0, 1.0]", "q = [1.0, 0.0, 0.0, -1.0]", "mpc.q = "),
        ("q = [3.0, 0.0, 0.0, 1.0]", "q = [1.0, 2.0, 2.0, 1.0]", "positive semidefinite"),
        ("q = [3.0, 0.0, 0.0, 1.0]", "q = [1.0, 0.5, 0.0, 1.0]", "symmetric"),
        ("r = 0.1", "r = 0.0", "mpc.r = 0.0"),
        ("r = 0.1", "r = -1.0", "mpc.r = -1.0"),
        ("horizon_np = 10", "horizon_np = 0", "mpc.horizon_np = 0"),
        ("control_horizon_nc = 5", "control_horizon_nc = 11", "mpc.control_horizon_nc = 11"),
        ("control_horizon_nc = 5", "control_horizon_nc = 0", "mpc.control_horizon_nc = 0"),
        ("u_max_mps2 = 3.5", "u_max_mps2 = 0", "mpc.u_max_mps2"),
        ("v_max_mps = 2.0", "", "mpc.v_max_mps is missing"),
        ("r = 0.1", "r = 0.1\nrr = 1", "mpc.rr = 1: unknown key"),
    ],
)
def test_bad_mpc_tables_fail_in_one_line(replace: str, by: str, expect: str) -> None:
    assert expect in bad("[mpc]\n" + BASE.replace(replace, by))


def test_bad_tube_keys_fail_in_one_line() -> None:
    text = "[tube_mpc]\n" + BASE + '\ninitial_nominal = "guess"\n'
    t = parse_table(text, "controllers.toml", ControllerConfigError)
    with pytest.raises(ControllerConfigError) as exc:
        load_tube_mpc_config(t.table("tube_mpc"))
    assert "tube_mpc.initial_nominal = 'guess'" in str(exc.value)
    text = "[tube_mpc]\n" + BASE + "\nancillary_r = 0.0\n"
    t = parse_table(text, "controllers.toml", ControllerConfigError)
    with pytest.raises(ControllerConfigError, match="ancillary_r"):
        load_tube_mpc_config(t.table("tube_mpc"))


def test_the_repository_disturbance_file_is_the_papers_bound() -> None:
    w = load_disturbance(REPO / "calibration" / "disturbance.toml")
    assert w.sigma_lower_mps2 == PAPER_DISTURBANCE.sigma_lower_mps2
    assert w.sigma_upper_mps2 == PAPER_DISTURBANCE.sigma_upper_mps2
    assert "paper" in w.note


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "disturbance.toml"
    p.write_text(text, encoding="utf-8")
    return p


def test_empty_w_fails_at_load(tmp_path: Path) -> None:
    p = write(
        tmp_path,
        '[sigma]\nlower_mps2 = [-0.5, 0.7, -0.5]\nupper_mps2 = [0.6, 0.6, 0.6]\nnote = "x"\n',
    )
    with pytest.raises(CalibrationError) as exc:
        load_disturbance(p)
    msg = str(exc.value)
    assert "\n" not in msg and "sigma.lower_mps2" in msg and "empty" in msg and str(p) in msg


def test_tube_too_large_fails_when_the_controller_is_built(tmp_path: Path) -> None:
    p = write(
        tmp_path,
        '[sigma]\nlower_mps2 = [-30, -30, -30]\nupper_mps2 = [30, 30, 30]\nnote = "big"\n',
    )
    _, tube = load_both(tables(BASE))
    with pytest.raises(ControllerConfigError) as exc:
        build_tube_mpc(tube, PAPER_VEHICLE, 1.0 / 30.0, load_disturbance(p))
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith("controllers.toml: tube_mpc.") and "empty" in msg


def load_tube(extra: str) -> TubeMpcConfig:
    t = parse_table("[tube_mpc]\n" + BASE + extra, "controllers.toml", ControllerConfigError)
    return load_tube_mpc_config(t.table("tube_mpc"))


def test_integral_ancillary_keys_load() -> None:
    tube = load_tube('ancillary = "integral"\n')
    assert tube.ancillary == "integral" and tube.ancillary_integral_weight is None
    # the default integrator weight is the ancillary position weight (here Q[0][0] = 3)
    assert tube.integral_weight == 3.0
    np.testing.assert_array_equal(tube.ancillary_state_weight, np.diag([3.0, 1.0, 3.0]))
    tube = load_tube('ancillary = "integral"\nancillary_integral_weight = 0.5\n')
    assert tube.integral_weight == 0.5
    assert load_tube("").ancillary == "proportional"  # the paper's law by default
    assert TubeMpcConfig().ancillary == "proportional"


@pytest.mark.parametrize(
    ("extra", "expect"),
    [
        ('ancillary = "pi"\n', "tube_mpc.ancillary = 'pi': must be one of proportional, integral"),
        (
            'ancillary = "integral"\nancillary_integral_weight = 0.0\n',
            "tube_mpc.ancillary_integral_weight = 0.0: must be > 0",
        ),
        (
            'ancillary = "integral"\ninitial_nominal = "optimize"\n',
            "tube_mpc.initial_nominal = 'optimize': must be \"propagate\" with ancillary",
        ),
        (
            'ancillary = "integral"\nancillary_q = [0.0, 0.0, 0.0, 1.0]\n',
            "tube_mpc.ancillary_integral_weight = None: defaults to the ancillary position weight",
        ),
    ],
)
def test_bad_integral_ancillary_keys_fail_in_one_line(extra: str, expect: str) -> None:
    with pytest.raises(ControllerConfigError) as exc:
        load_tube(extra)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith("controllers.toml: ") and expect in msg


def test_the_repository_controller_file_gives_mpc_and_tube_mpc_the_same_cost() -> None:
    """The MPC baseline is the Tube-MPC's cost without the tube: the cost switches agree."""
    cfg = load_controllers(REPO / "calibration" / "controllers.toml")
    assert cfg.tube_mpc.ancillary in ("proportional", "integral")
    assert cfg.tube_mpc.mpc.input_reference == cfg.mpc.input_reference
    assert cfg.tube_mpc.mpc.q == cfg.mpc.q and cfg.tube_mpc.mpc.r == cfg.mpc.r
