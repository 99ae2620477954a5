"""The ``gcs-planner`` console script: the start-up's signal handling (outcome.exit_at_once_on_signals) put in
place before the commands' modules load, then :func:`gcs_planner.cli.run`.

Loading gcs_planner.cli loads every command's module (about 0.1 s): with the script pointing at cli.run, a
Ctrl-C in that time ended the process with a KeyboardInterrupt traceback (exit -2) instead of exit 130.
What is left before this runs is the interpreter's own start and this package's import (tens of
milliseconds), where a signal takes its default action, as for any program.
"""

from __future__ import annotations


def run() -> None:
    """Also ``python -m gcs_planner``'s (__main__.py)."""
    import sys

    try:
        from .outcome import exit_at_once_on_signals

        exit_at_once_on_signals()
        from .cli import run as run_cli
    except KeyboardInterrupt:  # Ctrl-C before that handler was in place (SIGTERM's default ends the process)
        sys.exit(130)
    run_cli()
