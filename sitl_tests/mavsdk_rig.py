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

ROOT = Path(__file__).resolve().parent.parent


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


class LossyRound:
    """One round's MAVSDK autopilots, each behind a proxy dropping ``drop`` of the datagrams each way (5 %
    duplicated, 10 % reordered; seeded from ``seed``), in a process of their own (sitl_tests/mavsdk_round.py:
    MAVSDK's teardown can crash a process at exit, and that must not be the test runner)."""

    def __init__(self, vids: list[str], seed: int, drop: float = 0.1, sysid0: int = 60) -> None:
        self.vids = vids
        self.proc = subprocess.Popen([sys.executable, "-m", "sitl_tests.mavsdk_round", str(seed), str(drop),
                                      str(sysid0), *vids], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True, cwd=ROOT)
        line = self.proc.stdout.readline()
        if not line:
            self.close()
            raise RuntimeError("the MAVSDK autopilots' process did not start")
        self.links = json.loads(line)["links"]
        self._results: dict | None = None

    def upload(self, d: Path) -> dict:
        """`gcs-planner upload --json` in a process of its own (rounds may run side by side): {"rc", "s", "doc"}."""
        t0 = time.monotonic()
        r = subprocess.run([sys.executable, "-m", "gcs_planner", "upload", str(d), *self.links, "--json", "-q"],
                           capture_output=True, text=True, timeout=600, cwd=ROOT)
        return {"rc": r.returncode, "s": round(time.monotonic() - t0, 2),
                "doc": json.loads(r.stdout) if r.stdout.strip() else None}

    def results(self) -> dict:
        """Each autopilot's last received mission (MissionItems) and the datagrams each proxy dropped."""
        if self._results is None:
            self.proc.stdin.write("done\n")
            self.proc.stdin.flush()
            doc = json.loads(self.proc.stdout.readline())
            self._results = {"received": {v: None if items is None else [MissionItem(**it) for it in items]
                                          for v, items in doc["received"].items()}, "dropped": doc["dropped"]}
        return self._results

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def lossy_fleet_upload(d: Path, vids: list[str], seed: int, drop: float = 0.1, sysid0: int = 60) -> dict:
    """One round (LossyRound) on the caller's thread: {"rc", "s", "doc", "received", "dropped"}."""
    rnd = LossyRound(vids, seed, drop, sysid0)
    try:
        return rnd.upload(d) | rnd.results()
    finally:
        rnd.close()
