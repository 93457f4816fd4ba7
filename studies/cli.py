"""The command-line frame every study shares: parse, run, report, and the exit code."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from vehicle.maneuver import ManeuverError
from vehicle.parameters import ParameterError
from vehicle.run import SimulationError

#: errors that mean bad input or a failed run: a message and exit code 2, no traceback
STUDY_ERRORS = (ParameterError, ManeuverError, SimulationError, ValueError)


def run_main(
    name: str,
    argv: list[str] | None,
    parse_args: Callable[[list[str] | None], argparse.Namespace],
    run_study: Callable[[argparse.Namespace, list[str] | None], dict],
    report: Callable[[dict, argparse.Namespace], None],
) -> int:
    """Run a study; its known failures print ``name: error: ...`` and return 2."""
    args = parse_args(argv)
    try:
        summary = run_study(args, argv)
    except STUDY_ERRORS as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    report(summary, args)
    return 0
