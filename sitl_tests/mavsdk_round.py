"""One lossy round's MAVSDK autopilots and proxies in a process of their own (used by mavsdk_rig.LossyRound).

    python -m sitl_tests.mavsdk_round SEED DROP SYSID0 VEHICLE...

Prints one JSON line {"links": [...]} once every autopilot listens, waits for a line on stdin, then prints
{"received": {vehicle: [item dicts] or null}, "dropped": [...]} and leaves with os._exit: MAVSDK's instances
are never torn down by the interpreter (their destructors can crash a process at exit, which must not be the
test runner's).
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time


def main() -> None:
    from .conftest import free_udp_port
    from .harness import LossyProxy
    from .mavsdk_rig import MavsdkAutopilot

    seed, drop, sysid0, vids = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), sys.argv[4:]
    aps, proxies, links = [], [], []
    for k, vid in enumerate(vids):
        sport, pport = free_udp_port(), free_udp_port()
        aps.append(MavsdkAutopilot(sysid0 + k, sport))
        proxies.append(LossyProxy(pport, sport, drop=drop, dup=0.05, reorder=0.1, seed=seed * 100 + k).start())
        links.append(f"--link={vid}=udpout:127.0.0.1:{pport}")
    print(json.dumps({"links": links}), flush=True)
    sys.stdin.readline()
    time.sleep(0.3)
    received = {vid: ([dataclasses.asdict(it) for it in ap.received[-1]] if ap.received else None)
                for vid, ap in zip(vids, aps)}
    print(json.dumps({"received": received, "dropped": [p.stats["dropped"] for p in proxies]}), flush=True)
    for p in proxies:
        p.stop()
    os._exit(0)


if __name__ == "__main__":
    main()
