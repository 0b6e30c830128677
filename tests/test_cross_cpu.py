"""Determinism across CPUs: the same seed gives the same metrics to 1e-9 relative whichever SIMD
kernels numpy dispatches.

numpy picks kernels per CPU at import (AVX-512 here, AVX2 or SSE there) and those may differ in
the last bit, which a closed loop can carry forward. The run is repeated in a subprocess with
numpy's wider dispatch groups switched off (``NPY_DISABLE_CPU_FEATURES``), as on an older CPU.
On one machine with the same kernels a seed gives the same log, message for message, but for
the wall-clock step latency (tests/test_sim.py).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[1]
# numpy 2.x's x86 dispatch groups above the X86_V2 baseline; numpy ignores the names its build
# or CPU does not have (other architectures: the run simply repeats with the same kernels).
WIDE_SIMD = "X86_V3 X86_V4 AVX512_ICL AVX512_SPR"
REL_TOL = 1e-9
WALL_CLOCK = {"realtime_factor"}  # how fast this run went, not what it computed


def _run(tmp_path: Path, env_extra: dict[str, str], tag: str, *args: str) -> dict[str, Any]:
    env = {**os.environ, **env_extra}
    files = ("--calibration", str(REPO / "calibration"), "--log", str(tmp_path / f"{tag}.mcap"))
    out = subprocess.run(
        [sys.executable, "-m", "groundstation", "sim", *args, "--json", *files],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
        cwd=REPO,
    )
    return json.loads(out.stdout)


def _numbers(tree: Any, prefix: str = "") -> dict[str, float]:
    if isinstance(tree, dict):
        return {
            k: v for key, sub in tree.items() for k, v in _numbers(sub, f"{prefix}{key}.").items()
        }
    if isinstance(tree, list):
        return {
            k: v for i, sub in enumerate(tree) for k, v in _numbers(sub, f"{prefix}{i}.").items()
        }
    if isinstance(tree, bool) or not isinstance(tree, int | float):
        return {}
    return {prefix.rstrip("."): float(tree)}


def _found_simd(env_extra: dict[str, str]) -> list[str]:
    """numpy.show_runtime()'s list of dispatch groups found and enabled, in a new interpreter."""
    code = (
        "import contextlib, io, numpy\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    info = numpy.show_runtime() or None\n"
        "import numpy._core._multiarray_umath as m\n"
        "print(' '.join(k for k in m.__cpu_dispatch__ if m.__cpu_features__.get(k)))\n"
    )
    env = {**os.environ, **env_extra}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def test_simd_groups_are_really_switched_off() -> None:
    on = _found_simd({})
    off = _found_simd({"NPY_DISABLE_CPU_FEATURES": WIDE_SIMD})
    assert not set(off) & set(WIDE_SIMD.split()), off
    if not set(on) & set(WIDE_SIMD.split()):
        pytest.skip(f"this CPU has no dispatch group beyond the baseline (found: {on})")


@pytest.mark.parametrize(
    ("mission", "controller", "attitude"),
    [("circle", "tube-mpc", "px4"), ("point_to_point", "lqr", "cfo-mcc")],
)
def test_metrics_agree_with_wide_simd_off(
    tmp_path: Path, mission: str, controller: str, attitude: str
) -> None:
    args = (str(REPO / "missions" / f"{mission}.toml"), "--controller", controller, "--seed", "3")
    args += ("--attitude", attitude)
    wide = _numbers(_run(tmp_path, {}, "wide", *args))
    narrow = _numbers(_run(tmp_path, {"NPY_DISABLE_CPU_FEATURES": WIDE_SIMD}, "narrow", *args))
    for k in WALL_CLOCK:
        del wide[k], narrow[k]
    assert wide.keys() == narrow.keys() and "rmse_m" in wide
    off = {
        k: (wide[k], narrow[k])
        for k in wide
        if not math.isclose(wide[k], narrow[k], rel_tol=REL_TOL, abs_tol=1e-12)
    }
    assert not off, f"metrics differ beyond {REL_TOL} relative: {off}"
