"""Log time as Foxglove and MCAP write it: ``time`` values {sec, nsec} from driver seconds."""

from __future__ import annotations


def stamp(t_s: float) -> dict[str, int]:
    """A Foxglove ``time`` {sec, nsec} for t_s >= 0 (earlier times, and NaN, give 0)."""
    sec, nsec = divmod(round(t_s * 1e9) if t_s > 0.0 else 0, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}
