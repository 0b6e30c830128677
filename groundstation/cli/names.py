"""Comma lists on the command line (``--controllers tube-mpc,mpc``), read in one place."""

from __future__ import annotations

from groundstation.errors import UsageError


def comma_names(
    value: str,
    flag: str,
    allowed: tuple[str, ...] | None,
    *,
    describe: str | None = None,
    empty_ok: bool = False,
) -> list[str]:
    """The names in ``value`` (blanks dropped), each one of ``allowed``.

    ``allowed`` None takes any name (the command checks them itself); ``describe`` is what the
    error line lists as allowed (default: ``allowed``, comma-separated). An unknown name or an
    empty list (unless ``empty_ok``) is a ``UsageError`` of one line naming ``flag``.
    """
    names = [v.strip() for v in value.split(",") if v.strip()]
    listed = describe if describe is not None else ", ".join(allowed or ())
    for n in names:
        if allowed is not None and n not in allowed:
            raise UsageError(f"{flag} {n!r}: unknown (allowed: {listed})")
    if not names and not empty_ok:
        raise UsageError(f"{flag}: empty (allowed: {listed})")
    return names
