"""MAVSDK 4 as the autopilot side of the mission protocol (ComponentType.AUTOPILOT with a MissionRawServer),
and one fleet upload to such autopilots through lossy links: used by sitl_tests/test_transport.py and
bench/bench_mavsdk_loss.py."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from gcs_planner.items import MissionItem
from gcs_planner.mavlink.mavsdk_backend import from_mavsdk_item

from .conftest import free_udp_port
from .harness import LossyProxy


class MavsdkAutopilot:
    """MAVSDK 4 acting as an autopilot (ComponentType.AUTOPILOT) with a MissionRawServer."""

    def __init__(self, sysid: int, port: int) -> None:
        from mavsdk import ComponentType, Configuration, Mavsdk
        from mavsdk.plugins.mission_raw_server import MissionRawServer

        cfg = Configuration.create_with_component_type(ComponentType.AUTOPILOT)
        cfg.system_id = sysid
        self.sdk = Mavsdk(cfg)
        assert int(self.sdk.add_any_connection(f"udpin://127.0.0.1:{port}")) == 0
        self.server = MissionRawServer(self.sdk.server_component(0))
        self.received: list[list[MissionItem]] = []
        self.server.subscribe_incoming_mission(self._incoming)

    def _incoming(self, result, plan, *_):
        self.received.append([from_mavsdk_item(m) for m in plan.mission_items])

    def close(self) -> None:
        self.sdk.destroy()


def lossy_fleet_upload(d: Path, vids: list[str], seed: int, drop: float = 0.1, sysid0: int = 60) -> dict:
    """One `gcs-planner upload --json` of DIR's ``vids`` to MAVSDK autopilots, each behind a proxy dropping
    ``drop`` of the datagrams each way (5 % duplicated, 10 % reordered; seeded from ``seed``), with the CLI's
    default options. Returns {"rc", "s", "doc" (the upload's JSON), "received" (each autopilot's last
    mission), "dropped" (datagrams per proxy)}."""
    aps, proxies, links = [], [], []
    try:
        for k, vid in enumerate(vids):
            sport, pport = free_udp_port(), free_udp_port()
            aps.append(MavsdkAutopilot(sysid0 + k, sport))
            proxies.append(LossyProxy(pport, sport, drop=drop, dup=0.05, reorder=0.1, seed=seed * 100 + k).start())
            links.append(f"--link={vid}=udpout:127.0.0.1:{pport}")
        t0 = time.monotonic()
        # the CLI in a process of its own, as an operator runs it (and so that rounds can run side by side)
        r = subprocess.run([sys.executable, "-m", "gcs_planner", "upload", str(d), *links, "--json", "-q"],
                           capture_output=True, text=True, timeout=600, cwd=Path(__file__).resolve().parent.parent)
        rc, text = r.returncode, r.stdout
        took = time.monotonic() - t0
        time.sleep(0.3)
        return {"rc": rc, "s": round(took, 2), "doc": json.loads(text) if text.strip() else None,
                "received": {vid: (ap.received[-1] if ap.received else None) for vid, ap in zip(vids, aps)},
                "dropped": [p.stats["dropped"] for p in proxies]}
    finally:
        for p in proxies:
            p.stop()
        for ap in aps:
            ap.close()
