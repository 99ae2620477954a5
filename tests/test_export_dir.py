"""A re-plan replaces the output directory as a whole."""

from __future__ import annotations

import json

from gcs_planner.cli import main

from .conftest import ROOT, small_doc


def test_replan_leaves_no_stale_files(tmp_path):
    out = tmp_path / "out"
    assert main(["plan", str(ROOT / "missions" / "sitl3seq.geojson"), "--out", str(out), "--no-plots", "-q"]) == 0
    assert (out / "s3.plan").exists()
    (out / "flight.json").write_text("{}")
    p = tmp_path / "small.geojson"
    p.write_text(json.dumps(small_doc()))
    assert main(["plan", str(p), "--out", str(out), "--no-plots", "-q"]) == 0
    names = sorted(f.name for f in out.iterdir())
    assert "s3.plan" not in names and "flight.json" not in names and "a.plan" in names
    assert not [f for f in tmp_path.iterdir() if f.name.startswith(".out.")]  # no temporary left behind


def test_failed_plan_keeps_the_old_directory(tmp_path):
    out = tmp_path / "out"
    assert main(["plan", str(ROOT / "missions" / "sitl3seq.geojson"), "--out", str(out), "--no-plots", "-q"]) == 0
    before = {f.name: f.read_bytes() for f in out.iterdir()}
    doc = small_doc()
    doc["mission"]["safety_distance_m"] = 50000  # infeasible
    p = tmp_path / "bad.geojson"
    p.write_text(json.dumps(doc))
    assert main(["plan", str(p), "--out", str(out), "--no-plots", "-q", "--no-fallback"]) == 3
    assert {f.name: f.read_bytes() for f in out.iterdir()} == before  # every file, byte for byte


def _planned(tmp_path):
    out = tmp_path / "out"
    assert main(["plan", str(ROOT / "missions" / "sitl3seq.geojson"), "--out", str(out), "--no-plots", "-q"]) == 0
    return out


def test_manifest_lists_every_file_with_its_digest(tmp_path):
    import hashlib

    out = _planned(tmp_path)
    m = json.loads((out / "manifest.json").read_text())
    names = {f.name for f in out.iterdir()} - {"manifest.json", "timings.json"}
    assert set(m["files"]) == names
    for name, rec in m["files"].items():
        data = (out / name).read_bytes()
        assert rec == {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    assert m["vehicles"] == {v: [f"{v}.plan", f"{v}.waypoints"] for v in ("s1", "s2", "s3")}


def test_commands_refuse_a_mission_file_the_plan_did_not_write(tmp_path, capsys):
    out = _planned(tmp_path)
    (out / "s9.plan").write_bytes((out / "s1.plan").read_bytes())  # a stale vehicle copied in
    link = ["--link", "s1=udpout:127.0.0.1:9", "--heartbeat-timeout", "0.5"]
    for argv in (["verify", str(out)], ["simulate", str(out), "--no-plots"], ["upload", str(out), *link]):
        capsys.readouterr()
        assert main(argv + ["-q"]) == 2, argv
        err = capsys.readouterr().err
        assert "s9.plan" in err and "not in manifest.json" in err, (argv, err)
    (out / "s9.plan").unlink()
    # uploading a vehicle the plan does not have is refused before any link is opened
    assert main(["upload", str(out), "--link", "s9=udpout:127.0.0.1:9", "-q"]) == 2
    assert "s9 is not in this plan" in capsys.readouterr().err


def test_missing_mission_file_is_named(tmp_path, capsys):
    out = _planned(tmp_path)
    (out / "s2.waypoints").unlink()
    assert main(["verify", str(out), "-q"]) == 2
    assert "listed in manifest.json but missing: s2.waypoints" in capsys.readouterr().err


def test_an_edited_mission_is_refused_by_upload_and_reported_by_verify(tmp_path, capsys):
    out = _planned(tmp_path)
    (out / "s1.plan").write_text((out / "s1.plan").read_text().replace('"cruiseSpeed"', '"cruiseSpeed" ', 1))
    assert main(["upload", str(out), "--link", "s1=udpout:127.0.0.1:9", "-q"]) == 2
    err = capsys.readouterr().err
    assert "changed since `plan` wrote it" in err and "s1.plan" in err and "--allow-changed" in err
    # another vehicle's file is not what s2's upload sends: it gets as far as the (dead) link
    assert main(["upload", str(out), "--link", "s2=udpout:127.0.0.1:9", "--heartbeat-timeout", "0.5", "-q"]) == 4
    assert main(["upload", str(out), "--link", "s1=udpout:127.0.0.1:9", "--heartbeat-timeout", "0.5",
                 "--allow-changed", "-q"]) == 4
    capsys.readouterr()
    assert main(["verify", str(out), "--json"]) == 0  # the edit is harmless; verify checks what is there
    cap = capsys.readouterr()
    assert json.loads(cap.out)["figures"]["manifest"]["changed"] == ["s1.plan"]
    assert "changed since `plan` wrote them: s1.plan" in cap.err


def test_directory_without_manifest_is_used_with_a_warning(tmp_path, capsys):
    out = _planned(tmp_path)
    (out / "manifest.json").unlink()
    capsys.readouterr()
    assert main(["verify", str(out)]) == 0
    assert "no manifest.json" in capsys.readouterr().err


def test_kml_text_escaped_as_saxutils_does():
    """export.escape (the KML's names and descriptions) gives xml.sax.saxutils.escape's text, without
    importing that module's urllib.request."""
    from xml.sax.saxutils import escape as sax

    from gcs_planner.export import escape

    for text in ["", "plain", "a & b", "<u1> -> t&2", "&amp; already", ">>&<<", "wind 5 m/s from 200° & gusts"]:
        assert escape(text) == sax(text)


def _plan_into(out, monkeypatch, fork: str) -> dict:
    monkeypatch.setenv("GCS_PLANNER_PAGE_FORK", fork)
    assert main(["plan", str(ROOT / "missions" / "fig10.geojson"), "--out", str(out), "-q"]) == 0
    return json.loads((out / "timings.json").read_text())["timings_s"]


def test_the_page_made_beside_the_check_is_the_page_made_in_process(tmp_path, monkeypatch):
    """mission.html is written by a forked child while the files are checked (where forking is safe):
    the same bytes as writing it in the planning process; a child that fails leaves it to the planning
    process, which writes the whole page."""
    import os

    from gcs_planner import export, forked

    inline = _plan_into(tmp_path / "inline", monkeypatch, "0")
    assert "page" in inline and "page_wait" not in inline
    if not forked.usable():
        return  # nothing to compare with: the page is always made in process here (checked above)
    beside = _plan_into(tmp_path / "beside", monkeypatch, "1")
    assert "page_wait" in beside and "page" not in beside  # the child made it
    assert (tmp_path / "beside" / "mission.html").read_bytes() == (tmp_path / "inline" / "mission.html").read_bytes()
    parent, real = os.getpid(), forked.child

    def failing_child(run):  # the child writes half a page, then dies
        def broken():
            if os.getpid() != parent:
                (tmp_dir[0] / "mission.html").write_text("<html>half")
                (tmp_path / "crashed").touch()
                raise RuntimeError("page child crash")
            return run()
        return real(broken)

    tmp_dir = []
    real_beside = export._check_beside_page

    def recording(d, sc, check, timings):
        tmp_dir.append(d)
        return real_beside(d, sc, check, timings)

    monkeypatch.setattr(export, "_check_beside_page", recording)
    monkeypatch.setattr(forked, "child", failing_child)
    _plan_into(tmp_path / "fallback", monkeypatch, "1")
    assert (tmp_path / "crashed").exists()  # the child really failed
    assert tmp_dir and (tmp_path / "fallback" / "mission.html").read_bytes() == (
        tmp_path / "inline" / "mission.html").read_bytes()


def test_a_failing_check_stops_the_page_child_and_leaves_nothing(tmp_path, monkeypatch):
    """The files failing verify's check while the page child runs: it is killed and reaped, and no
    output directory (or temporary one) is left."""
    import os

    import pytest

    from gcs_planner import export, forked
    from gcs_planner.errors import InternalError

    if not forked.usable():
        pytest.skip("forking is not safe here (not Linux, one core, or other threads running)")
    import gcs_planner.verify as verify
    from gcs_planner import load_scenario
    from gcs_planner.coordinate import plan_mission

    plan = plan_mission(load_scenario(ROOT / "missions" / "fig6.geojson"))
    pids = []  # the processes the export forks (the page child)
    real_child = forked.child
    monkeypatch.setattr(forked, "child", lambda run: pids.append(real_child(run)) or pids[-1])
    monkeypatch.setattr(verify, "verify_dir", lambda sc, d: {"failures": ["made up for the test"]})
    out = tmp_path / "out"
    with pytest.raises(InternalError, match="made up for the test"):
        export.export_plan(plan, out, export.ExportOptions(scenario_file=ROOT / "missions" / "fig6.geojson"))
    assert not out.exists() and not list(tmp_path.iterdir())
    assert len(pids) == 1 and pids[0] is not None
    with pytest.raises(ChildProcessError):
        os.waitpid(pids[0], os.WNOHANG)  # reaped: no zombie left
