"""`gcs-planner verify`: re-read a plan directory's mission files and check them."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..errors import UsageError
from ..outcome import CommandResult, Outcome
from .common import Output, add_wind_option, wind_arg


def cmd_verify(args, out: Output) -> CommandResult:
    from ..scenario import load_scenario
    from ..verify import verify_dir

    d = Path(args.dir)
    scen = Path(args.scenario) if args.scenario else d / "scenario.geojson"
    if not d.is_dir():
        raise UsageError(f"{d} is not a directory")
    if not scen.exists():
        raise UsageError(f"no scenario: give --scenario (no {scen})")
    from ..manifest import checked_dir
    from ..scenario import with_overrides

    check = checked_dir(d, "verify", warn=out.warn)
    sc = with_overrides(load_scenario(scen), wind=wind_arg(args.wind))
    res = verify_dir(sc, d)
    res["figures"]["manifest"] = ("none" if check.manifest is None else
                                  {"files": len(check.manifest["files"]), "changed": list(check.changed)})
    out.emit_json(res)
    for vid, r in res["vehicles"].items():
        out.text(f"{vid}: " + ", ".join(f"{k}={v}" for k, v in r.items()))
    out.text("figures: " + json.dumps(res["figures"]))
    for f in res["failures"]:
        print(f"FAIL {f}", file=sys.stderr)
    from ..scenario import plural

    out.text(plural(len(res["failures"]), "failure"))
    return CommandResult.of(not res["failures"], Outcome.INFEASIBLE)


def register(add) -> None:
    sp = add("verify", "re-read the mission files in DIR and check them against the scenario and plan", cmd_verify)
    sp.add_argument("dir", metavar="DIR")
    sp.add_argument("--scenario", help="scenario file (default: DIR/scenario.geojson written by plan)")
    add_wind_option(sp, "time the files in")
