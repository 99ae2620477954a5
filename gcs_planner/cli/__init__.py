"""Command-line interface: ``gcs-planner <command> ...`` (also ``python -m gcs_planner``).

``common`` holds what every command shares, ``planning`` the planning commands (validate, network,
plan, verify), ``fleet`` the ones that fly or talk to vehicles (simulate, upload, download, start,
practice, fly). ``main`` maps every error to its exit code (errors.py decides which); ``run`` is the
console entry point.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import traceback

from .. import __version__
from ..errors import EXIT_INTERNAL, EXIT_INVALID_INPUT, EXIT_OK, GcsPlannerError
from .common import EXIT_CODES_HELP, Output
from .fleet import add_fleet_commands
from .planning import add_planning_commands

__all__ = ["build_parser", "main", "run"]

# commands whose process may end without the interpreter's teardown once they have returned (see run)
FAST_EXIT_COMMANDS = frozenset({"plan"})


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
    add_planning_commands(add)
    add_fleet_commands(add)
    return p


def run() -> None:
    """The console entry point (``gcs-planner``, ``python -m gcs_planner``): ``main``, then the exit.

    After ``plan`` (FAST_EXIT_COMMANDS) the process ends at once with ``os._exit`` once stdout and
    stderr are flushed: by then every file is written and closed and the output directory moved in,
    no thread or child process is left, and tearing down the interpreter (a large plan's arrays, the
    compiled search) took 0.25-0.4 s of the command's time on fleet12 for nothing. Every other
    command exits normally. Before anything, imports no command uses (numpy's
    rarely used subpackages, scipy.sparse.linalg) are deferred to their first use (startup.py: about
    0.2 s of every start)."""
    from .startup import defer_unused_imports

    defer_unused_imports()  # before numpy's and scipy's importers run (see startup.py)
    rc = main(_fast_exit=True)
    sys.exit(rc)


def main(argv: list[str] | None = None, *, _fast_exit: bool = False) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "fn", None):
        parser.print_help()
        return EXIT_INVALID_INPUT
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
    out = Output(args)
    try:
        return int(args.fn(args, out))
    except GcsPlannerError as e:
        print(f"error: {e}", file=sys.stderr)
        code = int(e.exit_code)
        if args.json:
            err = {"message": str(e), "exit_code": code, "kind": type(e).__name__}
            if getattr(e, "problems", None):
                err["problems"] = list(e.problems)
            if getattr(e, "attempts", None):
                err["attempts"] = e.attempts
            print(json.dumps({"error": err}, indent=2, default=str))
        return code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return EXIT_OK
    except Exception as e:  # noqa: BLE001 - last resort: report as an internal error
        traceback.print_exc()
        print("error: internal error (exit 1) — this is a bug in gcs-planner", file=sys.stderr)
        if getattr(args, "json", False):
            print(json.dumps({"error": {"message": f"internal error: {type(e).__name__}: {e}",
                                        "exit_code": EXIT_INTERNAL, "kind": "InternalError"}}, indent=2))
        return EXIT_INTERNAL
