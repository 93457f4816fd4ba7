"""Runnable studies, ``python -m studies.<name>``.

Started that way, a Ctrl-C while the study's modules are still being imported (numpy,
Exudyn and matplotlib take a second or more) ends the process with exit code 130 and a
plain ``studies.<name>: interrupted``, as one during the run does
(:func:`studies.cli.run_main`, which hands SIGINT back to Python's default handler once
the imports are done). Imported as a library, this package changes no signal handling.
"""

from __future__ import annotations

import os
import signal
import sys
import threading


def _interrupted_while_importing(signum: int, frame: object) -> None:
    """Print the plain message and leave at once.

    Raising here (SystemExit) would unwind through whatever import is running, and an
    extension module's C initialisation turns it into an ImportError with a traceback
    (seen when the signal landed inside numpy's import under load). Nothing has been
    written yet, so there is nothing to clean up: ``os._exit``.
    """
    name = sys.orig_argv[2] if len(sys.orig_argv) > 2 else "studies"
    sys.stderr.write(f"{name}: interrupted\n")
    sys.stderr.flush()
    os._exit(130)


# ``python -m studies.x``: runpy imports this package while sys.argv[0] is still "-m"
if sys.argv[:1] == ["-m"] and threading.current_thread() is threading.main_thread() \
        and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
    signal.signal(signal.SIGINT, _interrupted_while_importing)
