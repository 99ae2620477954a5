"""Assurance studies (gcs_planner/assess.py, control.py): fly's decision in array form against fly's scalar
functions, runs reproducible whatever the chunking, the figures a study reports, the command's errors and
a real Dask cluster (LocalCluster: a scheduler and two worker processes, one killed mid-study)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcs_planner import assess, control
from gcs_planner.cli import main
from gcs_planner.fly import Progress, load_tracks
from gcs_planner.scenario import load_scenario

from .conftest import ROOT, sequential_doc, small_doc
from .fly_reference import blended_airspeed, needed_airspeed, remaining_timing


def _plan(tmp_path_factory, doc, name):
    d = tmp_path_factory.mktemp(name)
    src = d / "s.geojson"
    src.write_text(json.dumps(doc))
    out = d / "plan"
    assert main(["plan", str(src), "--out", str(out), "--no-plots", "-q"]) == 0
    return out


@pytest.fixture(scope="module")
def small_plan(tmp_path_factory):
    return _plan(tmp_path_factory, small_doc(), "assess-small")


@pytest.fixture(scope="module")
def seq_plan(tmp_path_factory):
    return _plan(tmp_path_factory, sequential_doc(), "assess-seq")


@pytest.fixture(scope="module")
def fig6_plan(tmp_path_factory):
    out = tmp_path_factory.mktemp("assess-fig6") / "plan"
    assert main(["plan", str(ROOT / "missions" / "fig6.geojson"), "--out", str(out), "--no-plots", "-q"]) == 0
    return out


def _tracks(d):
    sc = load_scenario(d / "scenario.geojson")
    return list(load_tracks(d, sc, json.loads((d / "summary.json").read_text())).values())


@pytest.mark.slow
def test_the_array_decision_is_fly_s_decision(fig6_plan):
    """control.decide on 300 random states (position, progress, released or not, wind up to ~15 m/s, time
    left) against fly.remaining_timing / blended_airspeed / needed_airspeed (piece by piece, brentq)."""
    tracks = _tracks(fig6_plan)
    tab = control.TrackTables(tracks, 0.2)
    rng = np.random.default_rng(7)
    n = 300
    k = rng.integers(0, len(tracks), n)
    s = np.array([rng.uniform(0, tracks[j].length_m) for j in k])
    xy = np.array([[np.interp(s[i], tracks[j].s, tracks[j].xy[:, c]) for c in (0, 1)] for i, j in enumerate(k)])
    xy += rng.normal(0, 30, (n, 2))
    released = rng.random(n) < 0.8
    w = rng.normal(0, 6, (n, 2))
    tm = rng.uniform(0, 270, n)
    left = np.array([tracks[j].required_s for j in k]) - tm + rng.normal(0, 8, n)
    lo, hi = np.full(n, 95.0), np.full(n, 105.0)
    va, side, rem, air = control.decide(tab, k, tm, s, xy, released, w, None, left, lo, hi, np.full(n, np.nan),
                                        np.zeros(n))
    t100 = air.time(rem, np.full(n, 100.0))
    sides = {None: control.INSIDE, "fastest": control.FASTEST, "slowest": control.SLOWEST}
    for i in range(n):
        tr = tracks[k[i]]
        timing = remaining_timing(tr, s[i], xy[i], released[i], w[i])
        assert t100[i] == pytest.approx(timing.time(100.0), rel=1e-6)
        ref = blended_airspeed(tr, tm[i], s[i], xy[i], released[i], w[i], timing, left[i], 95.0, 105.0)
        assert va[i] == pytest.approx(ref, abs=1e-6)
        assert side[i] == sides[needed_airspeed(timing, left[i], 95.0, 105.0)[1]]
    assert set(side) >= {control.INSIDE, control.FASTEST, control.SLOWEST}  # every branch was exercised


def _progress_by_definition(tr, s, xy, ahead, back=30.0):
    """fly.Progress's rule written out for one vehicle: the nearest foot on the segments from ``back`` behind to
    ``ahead`` beyond ``s``, never backwards."""
    k0 = max(int(np.searchsorted(tr.s, s - back, "right")) - 1, 0)
    k1 = min(int(np.searchsorted(tr.s, s + ahead, "left")), len(tr.s) - 1)
    a, b = tr.xy[k0:k1], tr.xy[k0 + 1:k1 + 1]
    if not len(a):
        return s
    ab = b - a
    l2 = np.maximum((ab * ab).sum(1), 1e-12)
    u = np.clip(((xy - a) * ab).sum(1) / l2, 0.0, 1.0)
    k = int(np.argmin(np.hypot(*(xy - (a + ab * u[:, None])).T)))
    return min(max(s, float(tr.s[k0 + k] + u[k] * np.sqrt(l2[k]))), tr.length_m)


def test_progress_in_array_form_follows_fly_s_rule(small_plan):
    tracks = _tracks(small_plan)
    tab = control.TrackTables(tracks)
    rng = np.random.default_rng(2)
    s = np.zeros(len(tracks))
    ref = [0.0] * len(tracks)
    prog = Progress(tracks[1])
    for k in range(0, 400):
        q = np.array([np.interp(min(k * 40.0, tr.length_m), tr.s, tr.xy[:, c]) for tr in tracks for c in (0, 1)])
        q = q.reshape(-1, 2) + rng.normal(0, 15, (len(tracks), 2))
        s, _ = tab.progress(np.arange(len(tracks)), s, np.full(len(tracks), 300.0), q)
        ref = [_progress_by_definition(tr, r, q[i], 300.0) for i, (tr, r) in enumerate(zip(tracks, ref))]
        prog.update(q[1], float(k), 0.0)  # fly's Progress, one vehicle: the same numbers
        assert s == pytest.approx(ref, abs=1e-6)
        assert prog.s == pytest.approx(ref[1], abs=1e-6)
    assert all(x == pytest.approx(tr.length_m, abs=1.0) for x, tr in zip(s, tracks))


@pytest.mark.slow
def test_a_run_is_the_same_whatever_the_chunk(small_plan):
    spec = assess.spec_from_dir(small_plan, assess.Dispersion(wind_sigma_mps=2, gust_sigma_mps=1,
                                                              release_sigma_s=2, airspeed_bias_sigma=0.01,
                                                              tracking_sigma_mps=0.3), seed=5)
    for mode in assess.MODES:
        all6 = assess.run_chunk(spec, mode, list(range(6)))
        alone = assess.run_chunk(spec, mode, [4])
        pair = assess.run_chunk(spec, mode, [4, 1])
        assert np.array_equal(all6["error_s"][4], alone["error_s"][0], equal_nan=True)
        assert np.array_equal(all6["error_s"][4], pair["error_s"][0], equal_nan=True)
        assert all6["min_distance_m"][4] == alone["min_distance_m"][0]
        assert np.isfinite(all6["error_s"]).all()
    other = assess.spec_from_dir(small_plan, spec.dispersion, seed=6)
    assert not np.array_equal(assess.run_chunk(other, "open_loop", [4])["error_s"], alone["error_s"])


@pytest.mark.slow
def test_no_dispersion_flies_the_plan_and_fly_corrects_a_wind_error(small_plan):
    still = assess.spec_from_dir(small_plan, assess.Dispersion(), seed=1)
    for mode in assess.MODES:
        r = assess.run_chunk(still, mode, [0, 1])
        assert np.abs(r["error_s"]).max() < 0.3, mode  # the plan's own timing model against the simulation
        assert r["error_s"][0].tolist() == r["error_s"][1].tolist()  # nothing drawn: every run alike
    windy = assess.spec_from_dir(small_plan, assess.Dispersion(wind_sigma_mps=4), seed=1)
    op = assess.run_chunk(windy, "open_loop", list(range(8)))["error_s"]
    cl = assess.run_chunk(windy, "with_fly", list(range(8)))["error_s"]
    assert np.abs(op).max() > 1.0  # a 4 m/s error on a 50 m/s aircraft: seconds late or early
    assert np.abs(cl).max() < 0.5  # fly takes it out within the +-10 % window


@pytest.mark.slow
def test_open_loop_on_time_falls_with_the_wind_error(small_plan):
    p = []
    for sigma in (0.25, 1.0, 4.0):
        spec = assess.spec_from_dir(small_plan, assess.Dispersion(wind_sigma_mps=sigma), seed=3)
        doc = assess.study(spec, 40, ("open_loop",), chunk=20)
        p.append(doc["modes"]["open_loop"]["fleet"]["p_all_on_time"])
    assert p[0] > p[1] > p[2], p


@pytest.mark.slow
def test_assess_command_writes_its_files_and_replays_a_run(seq_plan):
    d = seq_plan
    assert main(["assess", str(d), "--runs", "12", "--chunk", "5", "--seed", "2", "--wind-error", "2",
                 "--release-error", "3", "--workers", "2", "-q"]) == 0
    doc = json.loads((d / "assess.json").read_text())
    assert doc["runs"] == 12 and set(doc["modes"]) == {"open_loop", "with_fly"}
    assert "gap_error_s" in doc["modes"]["with_fly"]["fleet"]  # sequential: the gaps' errors
    page = (d / "assess.html").read_text()
    assert "<svg" in page and "P(on time)" in page
    worst = doc["modes"]["with_fly"]["fleet"]["worst_runs"][0]["run"]
    assert main(["assess", str(d), "--runs", "12", "--seed", "2", "--wind-error", "2", "--release-error", "3",
                 "--replay", str(worst), "-q"]) == 0
    rep = json.loads((d / f"assess-run-{worst}.json").read_text())
    for mode in assess.MODES:
        want = doc["modes"][mode]["runs"]["error_s"][worst]
        got = [rep["modes"][mode]["error_s"][v] for v in doc["vehicles"]]
        assert got == pytest.approx(want, abs=1e-4)
    assert rep["modes"]["with_fly"]["commands"]  # fly's commands of that run


def test_assess_refuses_bad_input_and_writes_nothing(small_plan, tmp_path, capsys):
    before = sorted(p.name for p in small_plan.iterdir())
    assert main(["assess", str(small_plan), "--runs", "4", "--gust", "1,x"]) == 2
    assert "--gust" in capsys.readouterr().err
    assert main(["assess", str(small_plan), "--runs", "0"]) == 2
    assert main(["assess", str(small_plan), "--runs", "4", "--airspeed-bias", "0.5"]) == 2
    assert "airspeed_bias_sigma" in capsys.readouterr().err
    assert main(["assess", str(small_plan), "--runs", "4", "--replay", "9"]) == 2
    assert main(["assess", str(tmp_path), "--runs", "4"]) == 2
    assert "summary.json" in capsys.readouterr().err
    partial = tmp_path / "partial"
    partial.mkdir()
    for name in ("summary.json", "paths.geojson", "scenario.geojson"):
        (partial / name).write_text((small_plan / name).read_text())
    assert main(["assess", str(partial), "--runs", "4"]) == 2  # its missions are missing
    assert "a.plan" in capsys.readouterr().err
    assert sorted(p.name for p in small_plan.iterdir()) == before


DASK_STUDY = """
import json, os, signal, sys
from pathlib import Path
import distributed
from gcs_planner import assess
spec = assess.spec_from_dir(Path(sys.argv[1]), assess.Dispersion(wind_sigma_mps=2, release_sigma_s=2), seed=11)
with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                              silence_logs=40) as cluster, distributed.Client(cluster) as client:
    pids = client.run(os.getpid)
    killed = []
    def progress(done, total):
        if done == 2 and not killed:  # 6 of the 8 tasks still to run: one of them on the victim
            killed.append(sorted(pids.values())[0])
            os.kill(killed[0], signal.SIGKILL)
    doc = assess.study(spec, 200, chunk=50, scheduler=client, progress=progress)
doc["killed"] = killed
Path(sys.argv[2]).write_text(json.dumps(doc))
"""


@pytest.mark.slow
def test_a_dask_cluster_gives_the_local_result_and_survives_a_killed_worker(seq_plan, tmp_path):
    """The cluster lives in a process of its own: distributed leaves threads behind in the process that used
    it, and with other threads running this process would no longer fork (forked.usable) for the tests after."""
    import importlib.util
    import subprocess
    import sys

    if importlib.util.find_spec("distributed") is None:
        pytest.skip("dask's distributed is not installed (pip install 'gcs-planner[assess]')")
    out = tmp_path / "dask.json"
    r = subprocess.run([sys.executable, "-c", DASK_STUDY, str(seq_plan), str(out)], capture_output=True, text=True,
                       timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    doc = json.loads(out.read_text())
    spec = assess.spec_from_dir(seq_plan, assess.Dispersion(wind_sigma_mps=2, release_sigma_s=2), seed=11)
    local = json.loads(json.dumps(assess.study(spec, 200, chunk=50, workers=2)))
    assert doc["killed"]
    eng = doc["engine"]
    assert eng["engine"] == "dask" and eng["workers_lost"], eng
    print("workers lost", eng["workers_lost"], "tasks run again", eng["tasks_run_again"])
    for mode in assess.MODES:
        assert doc["modes"][mode] == local["modes"][mode], mode


def test_a_study_leaves_no_thread_behind(small_plan):
    """A study's engines (and the cluster above, in its own process) leave this process as they found it:
    with other threads running it could no longer fork, and the tests after would skip their forked paths."""
    import threading

    from gcs_planner import forked

    before = threading.active_count()
    spec = assess.spec_from_dir(small_plan, assess.Dispersion(wind_sigma_mps=1), seed=1)
    assess.study(spec, 4, ("open_loop",), chunk=2, workers=2)
    assert threading.active_count() == before
    if before == 1:
        assert forked.usable()
