"""The documentation's commands run and its examples are true (so the docs cannot rot)."""

from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
import sys

import pytest

from gcs_planner.mavlink.vehicle import VehicleEndpoint
from gcs_planner.scenario import parse_scenario

from .conftest import ROOT, small_doc

README = (ROOT / "README.md").read_text()
DOC_PORTS = (14561, 14562, 14563, 14564)


def sh_blocks(text: str) -> list[list[str]]:
    blocks = []
    for body in re.findall(r"```sh\n(.*?)```", text, re.S):
        body = body.replace("\\\n", " ")
        blocks.append([ln.strip() for ln in body.splitlines() if ln.strip() and not ln.strip().startswith("#")])
    return blocks


def run_line(line: str, cwd) -> None:
    m = re.search(r"#\s*exit\s+(\d+)\s*$", line)
    want = int(m.group(1)) if m else 0
    cmd = line[: m.start()].strip() if m else line
    argv = shlex.split(cmd)
    assert argv[0] == "gcs-planner", line
    r = subprocess.run([sys.executable, "-m", "gcs_planner", *argv[1:]], cwd=cwd, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == want, f"{line}\nstdout:\n{r.stdout}\nstderr:\n{r.stderr}"


@pytest.fixture
def workdir(tmp_path):
    shutil.copytree(ROOT / "missions", tmp_path / "missions")
    return tmp_path


@pytest.fixture
def doc_vehicles():
    eps = [VehicleEndpoint(f"udpin:127.0.0.1:{p}", k + 1).start() for k, p in enumerate(DOC_PORTS)]
    yield eps
    for e in eps:
        e.stop()


@pytest.mark.slow
@pytest.mark.parametrize("doc", ["cli.md", "mavlink.md"])
def test_every_documented_command_runs(doc, workdir, doc_vehicles):
    text = (ROOT / "docs" / doc).read_text()
    blocks = sh_blocks(text)
    assert blocks
    if doc == "mavlink.md":
        run_line("gcs-planner plan missions/fig6.geojson --out out/fig6 --no-plots", workdir)
    for block in blocks:
        for line in block:
            run_line(line, workdir)
    if doc == "cli.md":
        assert (workdir / "out" / "fig6" / "flight.json").exists()
        assert (workdir / "out" / "fig11" / "fleet.kml").exists()
        assert (workdir / "out" / "uav1-readback.waypoints").exists()
        assert all(e.server.started for e in doc_vehicles)


def test_readme_has_exactly_two_setup_commands_and_ci_runs_the_second(workdir):
    blocks = sh_blocks(README)
    assert len(blocks) == 2 and all(len(b) == 1 for b in blocks)
    install_run, install_test = blocks[0][0], blocks[1][0]
    ci = (ROOT / ".ci" / "run").read_text()
    assert install_test in ci.splitlines()  # verbatim
    assert "tests" in install_test and "sitl_tests" in install_test
    # command (1): the install step is the one CI performs; run its planning part here
    install, _, job = install_run.partition(" && ")
    assert install == "python3 -m pip install -e ." and "missions/fig6.geojson" in job
    run_line(job, workdir)
    assert (workdir / "out" / "fig6" / "summary.json").exists()


def test_scenario_format_example_is_valid_and_is_the_fixture():
    text = (ROOT / "docs" / "scenario-format.md").read_text()
    blocks = re.findall(r"```json\n(.*?)```", text, re.S)
    doc = json.loads(blocks[-1])
    assert doc == small_doc()
    sc = parse_scenario(doc)
    assert len(sc.vehicles) == 2
    defaults = json.loads("{" + blocks[0] + "}")["mission"]
    from gcs_planner.scenario import MISSION_DEFAULTS

    assert defaults == MISSION_DEFAULTS


def test_python_api_example_runs(workdir):
    text = (ROOT / "docs" / "index.md").read_text()
    code = re.findall(r"```python\n(.*?)```", text, re.S)[0]
    r = subprocess.run([sys.executable, "-c", code], cwd=workdir, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert (workdir / "out" / "api-fig6" / "uav1.plan").exists()


def test_help_lists_exit_codes():
    r = subprocess.run([sys.executable, "-m", "gcs_planner", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "exit codes" in r.stdout
    codes = ((0, "ok"), (1, "internal"), (2, "invalid"), (3, "infeasible"), (4, "link"), (130, "interrupted"),
             (143, "terminated"))
    for code, word in codes:
        assert re.search(rf"^  {code} +{word}", r.stdout, re.M), code
    # the command list: one entry per command, "    NAME  what it does"
    listed = re.findall(r"^    ([a-z]+)  +\S", r.stdout, re.M)
    every = ["validate", "network", "plan", "verify", "simulate", "assess", "fly", "upload", "practice", "download",
             "start", "params"]
    assert sorted(listed) == sorted(every)
    for cmd in every:
        r2 = subprocess.run([sys.executable, "-m", "gcs_planner", cmd, "--help"], capture_output=True, text=True)
        assert r2.returncode == 0 and "exit codes" in r2.stdout
        assert r2.stdout.startswith(f"usage: gcs-planner {cmd} ")  # the command's own help, not the top one
        documented = (ROOT / "docs" / "cli.md").read_text()
        assert re.search(rf"^## `{cmd}\b", documented, re.M), f"docs/cli.md has no section for {cmd}"
