"""Run independent simulation jobs on worker processes, results in the order they were given.

Every campaign (``campaign``, ``rotorpy_campaign``, ``robustness``, ``constraint_campaign``)
flies its runs through ``run_in_processes``: one process per job up to ``jobs``, in this
process when ``jobs`` is 1 (no pool, so a traceback points at the run). A worker's exception
reaches the caller when its result is read.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import TypeVar

_Spec = TypeVar("_Spec")
_Result = TypeVar("_Result")


def run_in_processes(
    work: Callable[[_Spec], _Result],
    specs: list[_Spec],
    jobs: int,
    progress: Callable[[int, int], None] | None = None,
) -> list[_Result]:
    """``work`` on every spec on ``jobs`` processes; results in the order of ``specs``.

    ``work`` must be a module-level function (it is pickled to the workers); ``progress`` is
    called with (runs done, runs in all) after each run, in completion order.
    """
    results: list[_Result | None] = [None] * len(specs)
    if jobs <= 1:
        for i, spec in enumerate(specs):
            results[i] = work(spec)
            if progress:
                progress(i + 1, len(specs))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(work, s): i for i, s in enumerate(specs)}
            for done, fut in enumerate(as_completed(futures), start=1):
                results[futures[fut]] = fut.result()
                if progress:
                    progress(done, len(specs))
    return [r for r in results if r is not None]
