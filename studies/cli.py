"""The command-line frame every study shares: parse, run, report, and the exit code.

Exit codes of :func:`run_main`: 0 when the study has written its results; 2 on bad input
(an option that argparse refuses, named by it, or one of :data:`STUDY_ERRORS`: a message
``<study>: error: ...`` and no traceback); 130 on Ctrl-C (``<study>: interrupted``).

The argparse ``type=`` validators :func:`positive_float`, :func:`nonnegative_float`,
:func:`finite_float`, :func:`positive_int` and :func:`nonnegative_int` refuse a value
outside their range, NaN and infinities with a message that argparse prefixes with the
option's name (``argument --dt: must be a positive number, got '0'``).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
from collections.abc import Callable

from studies import _interrupted_while_importing
from studies.outputs import OutputError
from vehicle.maneuver import ManeuverError
from vehicle.parameters import ParameterError
from vehicle.run import SimulationError

#: errors that mean bad input or a failed run: a message and exit code 2, no traceback
STUDY_ERRORS = (ParameterError, ManeuverError, SimulationError, OutputError, ValueError)
#: exit code of a run stopped by Ctrl-C (128 + SIGINT, as a shell reports it)
EXIT_INTERRUPTED = 130
#: exit code of bad input or a failed run
EXIT_ERROR = 2


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def finite_float(text: str) -> float:
    """A finite number (argparse ``type=``)."""
    return _number(text)


def positive_float(text: str) -> float:
    """A finite number > 0 (argparse ``type=``)."""
    value = _number(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def nonnegative_float(text: str) -> float:
    """A finite number >= 0 (argparse ``type=``)."""
    value = _number(text)
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}")
    return value


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def positive_int(text: str) -> int:
    """An integer >= 1 (argparse ``type=``)."""
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def nonnegative_int(text: str) -> int:
    """An integer >= 0 (argparse ``type=``), e.g. a random seed."""
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return value


def run_main(
    name: str,
    argv: list[str] | None,
    parse_args: Callable[[list[str] | None], argparse.Namespace],
    run_study: Callable[[argparse.Namespace, list[str] | None], dict],
    report: Callable[[dict, argparse.Namespace], None],
) -> int:
    """Run a study and return its exit code (see the module docstring).

    ``parse_args`` may exit (argparse's errors and ``--help``): its exit code is returned.
    """
    if signal.getsignal(signal.SIGINT) is _interrupted_while_importing:
        signal.signal(signal.SIGINT, signal.default_int_handler)   # the imports are done
    try:
        try:
            args = parse_args(argv)
        except SystemExit as exc:      # argparse: error (2) or --help (0)
            if exc.code is None or isinstance(exc.code, int):
                return exc.code or 0
            raise
        try:
            summary = run_study(args, argv)
        except STUDY_ERRORS as exc:
            print(f"{name}: error: {exc}", file=sys.stderr)
            return EXIT_ERROR
        report(summary, args)
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0
