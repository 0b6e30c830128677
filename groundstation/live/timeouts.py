"""The flight-state timeout table of a live run, as the README shows it: the state machine's rows
(:data:`~groundstation.core.flight_fsm.STATE_TIMEOUTS`) and the automatic operator's arm wait."""

from __future__ import annotations

from groundstation.core.flight_fsm import FsmConfig, timeout_rows

HEADER = ("state", "waits for", "timeout", "response")


def timeout_table(fsm: FsmConfig, arm_timeout_s: float) -> str:
    """The table in Markdown, with ``fsm``'s values and ``fly --arm-timeout``'s."""
    rows = [
        (
            "idle (`fly` without `--operator`)",
            "preflight passing and PX4 armed",
            f"{arm_timeout_s:g} s (`fly --arm-timeout`)",
            "one line, exit 3",
        ),
        *timeout_rows(fsm),
    ]
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)
