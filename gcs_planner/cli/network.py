"""`gcs-planner network`: build the flight network and print its statistics."""

from __future__ import annotations

import json

from ..outcome import CommandResult
from .common import Output, load_scenario_of


def cmd_network(args, out: Output) -> CommandResult:
    import numpy as np

    from ..network import build_network
    from ..scenario import with_overrides

    sc = with_overrides(load_scenario_of(args), lines=args.lines, seed=args.seed)
    rng = np.random.default_rng(sc.mission.seed)
    stats = []
    for vt in sc.vehicle_types():
        net = build_network(sc, vt, rng, progress=out.progress)
        stats.append(net.stats | {"speed_mps": vt.speed_mps, "max_lateral_accel_mps2": vt.max_lateral_accel_mps2})
    doc = stats[0] if len(stats) == 1 else {"networks": stats}
    print(json.dumps(doc, indent=2))
    return CommandResult()


def register(add) -> None:
    sp = add("network", "build the flight network and print its statistics as JSON", cmd_network)
    sp.add_argument("scenario")
    sp.add_argument("--lines", type=int, help="random lines (default: the scenario's network.lines)")
    sp.add_argument("--seed", type=int, help="random seed (default: the scenario's network.seed)")
    sp.add_argument("--fence", metavar="FILE.plan", help="add a QGC plan's geofence exclusions as obstacles/threats")
