#!/usr/bin/env python3
"""Fleet uploads with read-back to MAVSDK autopilots through a lossy link, with the CLI's default options.

    python3 bench/bench_mavsdk_loss.py [--rounds 20] [--drop 0.1] [--side-by-side 5]

fig10's six vehicles, each a MAVSDK 4 MissionRawServer (ComponentType.AUTOPILOT, in the wheel) behind a
UDP proxy that drops ``--drop`` of the datagrams each way, duplicates 5 % and reorders 10 %
(sitl_tests/harness.py LossyProxy, seeded per round). Every round is one `gcs-planner upload` in a process
of its own, five rounds at a time; a round
counts as verified when the CLI exits 0 and every autopilot's last received mission equals the plan.
Prints one row per round and the totals (verified rounds, wall time, client retries, downloads started
again from MISSION_REQUEST_LIST).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def main() -> int:
    from gcs_planner.cli import main as cli
    from gcs_planner.mavlink.encode import compare_missions
    from gcs_planner.mavlink.files import read_plan

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--drop", type=float, default=0.1)
    ap.add_argument("--side-by-side", type=int, default=5, help="rounds run at once (default 5)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp) / "fig10"
        assert cli(["plan", str(ROOT / "missions" / "fig10.geojson"), "--out", str(d), "--no-plots", "-q"]) == 0
        vids = sorted(p.stem for p in d.glob("*.plan"))
        plans = {v: read_plan(d / f"{v}.plan")[1] for v in vids}
        ok, times, retries, restarts = 0, [], [], []
        print(f"{len(vids)} MAVSDK autopilots, {a.drop:.0%} loss each way, default options")
        print(f"{'round':>5} {'exit':>4} {'wall s':>7} {'retries':>7} {'restarts':>8}  verified")
        from concurrent.futures import ThreadPoolExecutor

        from sitl_tests.mavsdk_rig import LossyRound

        rows = []
        for first in range(0, a.rounds, a.side_by_side):  # rounds side by side, each its own CLI process
            rounds = [LossyRound(vids, seed=1000 + r, drop=a.drop, sysid0=100 + 6 * (r % a.side_by_side))
                      for r in range(first, min(first + a.side_by_side, a.rounds))]
            try:
                with ThreadPoolExecutor(len(rounds)) as pool:
                    ups = list(pool.map(lambda rnd: rnd.upload(d), rounds))
                rows += [u | rnd.results() for u, rnd in zip(ups, rounds)]
            finally:
                for rnd in rounds:
                    rnd.close()
        for r, res in enumerate(rows):
            vs = (res["doc"] or {}).get("vehicles", [])
            good = res["rc"] == 0 and all(res["received"][v] is not None
                                          and compare_missions(plans[v], res["received"][v]) == [] for v in vids)
            ok += good
            n_retry = sum(v.get("retries", 0) for v in vs)
            n_restart = sum(v.get("download_restarts", 0) for v in vs)
            times.append(res["s"])
            retries.append(n_retry)
            restarts.append(n_restart)
            failed = [f"{v['vehicle']}: {v.get('error')}" for v in vs if not v.get("verified")]
            print(f"{r + 1:>5} {res['rc']:>4} {res['s']:>7.1f} {n_retry:>7} {n_restart:>8}  "
                  f"{'yes' if good else 'NO ' + '; '.join(failed)}")
        print(f"verified {ok}/{a.rounds} rounds; wall s median {statistics.median(times):.1f}, max {max(times):.1f}; "
              f"client retries median {statistics.median(retries):g}; download restarts {sum(restarts)} in total")
    return 0 if ok == a.rounds else 1


if __name__ == "__main__":
    sys.exit(main())
