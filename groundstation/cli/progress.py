"""The progress bar of a command that flies many runs (campaign, constraints, robustness)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from tqdm import tqdm


@contextmanager
def run_progress(total: int, desc: str, quiet: bool) -> Iterator[Callable[[int, int], None]]:
    """A tqdm bar of ``total`` runs (none when ``quiet``: ``--json`` prints only JSON); yields
    the ``progress(done, total)`` callback the campaign runners call, closes the bar on exit."""
    bar = tqdm(total=total, desc=desc, unit="run", disable=quiet)

    def progress(done: int, total: int) -> None:
        bar.n = done
        bar.refresh()

    try:
        yield progress
    finally:
        bar.close()
