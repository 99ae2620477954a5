"""What every command shares: output, exit-code help, scenario loading, wind and L1 options."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ..errors import UsageError
from ..outcome import EXIT_CODES, Outcome

EXIT_MEANINGS = {  # outcome.EXIT_CODES gives the number of each
    Outcome.OK: "ok",
    Outcome.INTERNAL: "internal error (a bug: please report it with the traceback)",
    Outcome.INVALID_INPUT: "invalid input (scenario, mission file or command line)",
    Outcome.INFEASIBLE: "infeasible mission, or a check failed (verify, simulate, fly)",
    Outcome.LINK: "link or transport failure (upload, download, start, fly)",
    Outcome.INTERRUPTED: "interrupted (Ctrl-C)",
    Outcome.TERMINATED: "terminated (SIGTERM; commands stop as on Ctrl-C)",
}
EXIT_CODES_HELP = "exit codes:\n" + "".join(f"  {EXIT_CODES[o]:<3} {text}\n" for o, text in EXIT_MEANINGS.items())


class Output:
    """Where messages go: human text on stdout, progress on a TTY's stderr, JSON on request."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.quiet = getattr(args, "quiet", False)
        self.verbose = getattr(args, "verbose", False)
        self.json = getattr(args, "json", False)
        self.tty = sys.stderr.isatty()
        self._t0 = time.perf_counter()

    def progress(self, msg: str) -> None:
        if self.verbose or (self.tty and not self.quiet and not self.json):
            print(f"[{time.perf_counter() - self._t0:6.2f} s] {msg}", file=sys.stderr, flush=True)

    def text(self, msg: str = "") -> None:
        if not self.quiet and not self.json:
            print(msg)

    def emit_json(self, obj) -> None:
        if self.json:
            print(json.dumps(obj, indent=2, allow_nan=False))

    def warn(self, msg: str) -> None:
        if not self.quiet:
            print(f"warning: {msg}", file=sys.stderr)


def column_width(names, minimum: int = 10) -> int:
    """Width of a table's name column: its longest name, at least ``minimum`` (ids may be 64 characters)."""
    return max([minimum, *(len(str(n)) for n in names)])


def load_scenario_of(args):
    """The command's scenario, with --fence's exclusions merged when given."""
    from ..scenario import load_scenario, parse_scenario

    if getattr(args, "fence", None):
        from ..fence import scenario_with_fence

        doc = scenario_with_fence(Path(args.scenario), Path(args.fence))
        return parse_scenario(doc, source=str(args.scenario))
    return load_scenario(args.scenario)


def wind_arg(values):
    """``--wind FROM_DEG SPEED`` as a Wind (None when not given); exit 2 on a value out of range."""
    if values is None:
        return None
    from ..wind import Wind

    d, s = values
    if not (0.0 <= d < 360.0):
        raise UsageError(f"--wind {d:g} {s:g}: FROM_DEG (the true direction the wind blows from) must be in [0, 360)")
    if not (0.0 <= s <= 100.0):
        raise UsageError(f"--wind {d:g} {s:g}: SPEED must be in [0, 100] m/s")
    return Wind(float(d), float(s))


def add_wind_option(sp: argparse.ArgumentParser, what: str) -> None:
    sp.add_argument("--wind", type=float, nargs=2, metavar=("FROM_DEG", "SPEED"),
                    help=f"{what}: a constant wind blowing FROM_DEG (true direction it comes from, as in METAR and "
                         "ArduPilot's SIM_WIND_DIR) at SPEED m/s; '--wind 0 0' is still air (default: the "
                         "scenario's mission.wind)")


def add_l1_options(sp: argparse.ArgumentParser, preset: bool = False) -> None:
    """The autopilot's L1 settings: turn anticipation when planning, guidance when simulating (``preset``:
    the default comes from --autopilot)."""
    sp.add_argument("--l1-period", type=float, default=None if preset else 17.0, metavar="S",
                    help="the autopilot's NAVL1_PERIOD (default: " + ("the --autopilot's, 17 for ArduPlane" if preset
                                                                       else "17, ArduPlane's") + ")")
    sp.add_argument("--l1-damping", type=float, default=None if preset else 0.75, metavar="D",
                    help="the autopilot's NAVL1_DAMPING (default: " + ("the --autopilot's, 0.75 for ArduPlane"
                                                                        if preset else "0.75") + ")")
