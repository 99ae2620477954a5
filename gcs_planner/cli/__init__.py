"""Command-line interface: ``gcs-planner <command> ...`` (also ``python -m gcs_planner``).

One module per command (``validate``, ``network``, ``plan``, ``verify``, ``simulate``, ``assess``, ``fly``,
``upload``, ``practice``, ``download``, ``start``), each with its ``register(add)`` and its ``cmd_*``
returning an ``outcome.CommandResult``; ``common`` holds what every command shares and ``links`` what
the commands that talk to vehicles share. ``main`` turns a command's result, or the error that ended
it, into the exit code (``outcome.exit_code``, the one table); ``run`` is the console entry point.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import traceback

from .. import __version__
from ..errors import GcsPlannerError, UsageError
from ..outcome import EXIT_CODES, CommandResult, Outcome, Terminated, exit_code
from . import assess, download, fly, network, params, plan, practice, simulate, start, upload, validate, verify
from .common import EXIT_CODES_HELP, Output

# --help's order
COMMANDS = (validate, network, plan, verify, simulate, assess, fly, upload, practice, download, start, params)

__all__ = ["build_parser", "main", "run"]

# commands whose process may end without the interpreter's teardown once they have returned (see run)
FAST_EXIT_COMMANDS = frozenset({"plan", "fly"})


def build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_argument_group("output")
    g.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    g.add_argument("-v", "--verbose", action="store_true", help="print progress even when stderr is not a terminal")
    g.add_argument("--json", action="store_true", help="print a machine-readable JSON result on stdout")

    p = argparse.ArgumentParser(
        prog="gcs-planner",
        description="Plan coordinated fixed-wing UAV missions (simultaneous or sequential arrival) on a "
                    "Mikado flight network and export them as MAVLink missions (.plan / .waypoints).",
        epilog=EXIT_CODES_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"gcs-planner {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    def add(name, help_, fn):
        sp = sub.add_parser(name, parents=[common], help=help_, description=help_, epilog=EXIT_CODES_HELP,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
        sp.set_defaults(fn=fn)
        return sp
    for command in COMMANDS:
        command.register(add)
    return p


def run() -> None:
    """The console entry point (``gcs-planner`` through console.py, ``python -m gcs_planner``): ``main``, then
    the exit.

    After ``plan`` and ``fly`` (FAST_EXIT_COMMANDS) the process ends at once with ``os._exit`` once stdout
    and stderr are flushed. After ``plan`` every file is written and closed and the output directory moved
    in, no thread or child process is left, and tearing down the interpreter (a large plan's arrays, the
    compiled search) took 0.25-0.4 s of the command's time on fleet12 for nothing. After ``fly`` the journal
    is closed and fsync'd and fly.json written; what is left are followers still blocked in a read (daemon
    threads) and their sockets. The teardown took 0.5-0.8 s of a stop beside two CPU burners, against the 2 s
    a signal's stop may take. Every other command exits normally. Before anything, imports no command uses (numpy's
    rarely used subpackages, scipy.sparse.linalg) are deferred to their first use (startup.py: about
    0.2 s of every start)."""
    import signal

    from ..outcome import exit_at_once_on_signals
    from .startup import defer_unused_imports

    exit_at_once_on_signals()  # until the command begins its work (_dispatch); then a stop like Ctrl-C
    rc = None
    while True:  # a signal before or after the command ran (its own end has its exit code) ends it too
        try:
            if rc is None:
                defer_unused_imports()  # before numpy's and scipy's importers run (see startup.py)
                rc = main(_fast_exit=True)
            for sig in (signal.SIGINT, signal.SIGTERM):  # the outcome is decided: a late signal must not change it
                signal.signal(sig, signal.SIG_IGN)
            break
        except KeyboardInterrupt as e:
            rc = exit_code(e) if rc is None else rc
    sys.exit(rc)


def main(argv: list[str] | None = None, *, _fast_exit: bool = False) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "fn", None):
        parser.print_help()
        return exit_code(UsageError("no command"))
    rc = _dispatch(args)
    if _fast_exit and args.command in FAST_EXIT_COMMANDS:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # a reader gone (| head) or a closed stream: nothing to lose
                pass
        os._exit(rc)
    return rc


def _dispatch(args) -> int:
    from ..outcome import work_begins

    out = Output(args)
    if not getattr(args.fn, "ends_start_up_itself", False):
        work_begins()  # SIGINT and SIGTERM stop the command in order from here (exit 130 / 143)
    try:
        result = args.fn(args, out)
    except (GcsPlannerError, KeyboardInterrupt, Exception) as e:  # noqa: BLE001 - every end has its exit code
        return _report_error(args, e)
    if not isinstance(result, CommandResult):
        raise TypeError(f"command {args.command} returned {result!r}, not a CommandResult")  # a bug: fail loudly
    for crash in result.crashes:
        print(f"{crash.where} crashed (a bug in gcs-planner, please report it):\n{crash.traceback}", file=sys.stderr,
              end="")
    if result.crashes:
        print(f"error: internal error (exit {EXIT_CODES[Outcome.INTERNAL]}) — this is a bug in gcs-planner",
              file=sys.stderr)
    return exit_code(result)


def _report_error(args, e: BaseException) -> int:
    """The message (and with --json the error object) of what ended a command; its exit code."""
    code = exit_code(e)
    if isinstance(e, KeyboardInterrupt):
        print("terminated" if isinstance(e, Terminated) else "interrupted", file=sys.stderr)
        return code
    if isinstance(e, BrokenPipeError):  # a reader gone (| head): nothing to report
        return exit_code(CommandResult())
    internal = not isinstance(e, GcsPlannerError) or code == EXIT_CODES[Outcome.INTERNAL]
    if internal:
        traceback.print_exception(type(e), e, e.__traceback__)
        print(f"error: internal error (exit {code}) — this is a bug in gcs-planner" +
              (f": {e}" if isinstance(e, GcsPlannerError) else ""), file=sys.stderr)
    else:
        print(f"error: {e}", file=sys.stderr)
    if getattr(args, "json", False):
        kind = type(e).__name__ if isinstance(e, GcsPlannerError) else "InternalError"
        msg = str(e) if isinstance(e, GcsPlannerError) else f"internal error: {type(e).__name__}: {e}"
        err = {"message": msg, "exit_code": code, "kind": kind}
        if getattr(e, "problems", None):
            err["problems"] = list(e.problems)
        if getattr(e, "attempts", None):
            err["attempts"] = e.attempts
        print(json.dumps({"error": err}, indent=2, default=str))
    return code
