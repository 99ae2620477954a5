"""A signed link stays signed in a fresh process (no MAVLINK20 in the environment): pymavlink opens such
a connection as MAVLink 1 and, at the first MAVLink 2 byte, replaces its parser by one without signing,
so the project's vehicle accepted unsigned uploads and the count of good signatures stayed 0 (seen in
sitl_tests/test_transport.py run alone). The vehicle endpoint now switches to MAVLink 2 before signing
is set up."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from .conftest import ROOT

SCRIPT = r"""
import json, sys, tempfile, pathlib, socket
sys.path.insert(0, sys.argv[1])
from tests.conftest import small_doc
from gcs_planner.cli import main
from gcs_planner.mavlink.vehicle import VehicleEndpoint
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); port = s.getsockname()[1]; s.close()
d = pathlib.Path(tempfile.mkdtemp())
(d / "s.geojson").write_text(json.dumps(small_doc()))
assert main(["plan", str(d / "s.geojson"), "--out", str(d / "out"), "--no-plots", "-q"]) == 0
key = bytes(range(32))
(d / "k").write_text(key.hex())
with VehicleEndpoint(f"udpin:127.0.0.1:{port}", 34, signing_key=key) as v:
    link = f"--link=a=udpout:127.0.0.1:{port}"
    signed = main(["upload", str(d / "out"), link, "--signing-key", str(d / "k"), "-q"])
    good = v.conn.mav.signing.goodsig_count
    unsigned = main(["upload", str(d / "out"), link, "--heartbeat-timeout", "2", "--retries", "2",
                     "--attempts", "1", "-q"])
    print(json.dumps({"signed": signed, "good": good, "unsigned": unsigned, "stored": len(v.server.received_missions)}))
"""


def test_signed_upload_in_a_fresh_process_is_signed_and_unsigned_is_refused():
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(ROOT)], capture_output=True, text=True, timeout=120,
                       env=env, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["signed"] == 0 and got["good"] > 0, got
    assert got["unsigned"] == 4 and got["stored"] == 1, got
