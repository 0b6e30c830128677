"""``--airframe NAME``, registered once for every command that takes a calibration.

The option folds into ``--calibration`` before the command runs
(``config/calibration_dir.calibration_argument``): the command, and anything it starts, passes
the one argument on, and ``load_calibration`` reads the airframe from it.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

from groundstation.config.calibration_dir import calibration_argument

AIRFRAME_HELP = (
    "airframe to fly: 'default' = the calibration directory's vehicle.toml (as shipped: the "
    "paper's 0.32 kg quadrotor), or NAME for <calibration>/airframes/NAME.toml (shipped: 'sih', "
    "PX4 SIH's 1 kg quadrotor); controllers.toml, disturbance.toml and mocap.toml stay shared "
    "(default: default)"
)


def add_airframe_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--airframe`` to a command's parser; call it after ``set_defaults(func=...)``."""
    run: Callable[[argparse.Namespace], int] | None = parser.get_default("func")
    if run is None:
        raise TypeError(f"{parser.prog}: add_airframe_option needs set_defaults(func=...) first")
    parser.add_argument("--airframe", default=None, metavar="NAME", help=AIRFRAME_HELP)

    def run_with_airframe(args: argparse.Namespace) -> int:
        args.calibration = calibration_argument(getattr(args, "calibration", None), args.airframe)
        return run(args)

    parser.set_defaults(func=run_with_airframe)
