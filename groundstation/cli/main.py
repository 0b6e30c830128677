"""The ``groundstation`` command. Each sub-command lives in its own module of ``groundstation.cli``.

User mistakes (bad files, unknown names, bad logs) end as one line on stderr and exit code 2;
never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from groundstation import __version__
from groundstation.errors import GroundstationError


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command registered."""
    from groundstation.cli import (
        analyze,
        bench,
        calibrate,
        campaign,
        constraints,
        demo,
        fly,
        mocap_bridge,
        mock,
        replay,
        robustness,
        router,
        sim,
        tube,
    )

    parser = argparse.ArgumentParser(
        prog="groundstation",
        description="Ground station for quadrotor flight experiments: Tube-MPC over mocap, PX4 "
        "offboard over MAVLink, MCAP logs, paper-style analysis.",
    )
    parser.add_argument("--version", action="version", version=f"groundstation {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in (
        demo,
        sim,
        analyze,
        bench,
        tube,
        campaign,
        robustness,
        constraints,
        mock,
        fly,
        replay,
        calibrate,
        router,
        mocap_bridge,
    ):
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args))
    except GroundstationError as exc:
        print(f"groundstation {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # Output piped into a program that stopped reading (`| head`): not an error of ours.
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"groundstation {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
