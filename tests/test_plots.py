"""Pictures are produced for every mission, have a sensible size and are not blank."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib import image

from gcs_planner.cli import main

from .conftest import MISSIONS


def _check_png(path, min_w=600, min_h=300):
    img = image.imread(str(path))
    h, w = img.shape[:2]
    assert w >= min_w and h >= min_h, (path, w, h)
    rgb = img[..., :3]
    assert rgb.std() > 0.02, f"{path} looks blank"
    # a real drawing uses many colours (paths, obstacles, threats), not only background and axes
    assert len(np.unique((rgb.reshape(-1, 3) * 16).astype(int), axis=0)) > 12


@pytest.mark.parametrize("path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_plan_and_simulate_pictures(path, tmp_path, monkeypatch):
    import json

    import gcs_planner.plot as plot

    figs = {}
    save = plot._save

    def keep(fig, p, **kw):  # look at what was drawn, then write it as usual
        figs[p.name] = [(ln.get_label(), np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float))
                        for ax in fig.axes for ln in ax.get_lines()]
        save(fig, p, **kw)

    monkeypatch.setattr(plot, "_save", keep)
    monkeypatch.setenv("GCS_PLANNER_PAINTER", "0")  # drawn in this process, where keep() sees the figures
    out = tmp_path / path.stem
    assert main(["plan", str(path), "--out", str(out), "-q", "--kml"]) == 0
    _check_png(out / "map.png")
    _check_png(out / "timeline.png")
    assert main(["simulate", str(out), "-q"]) == 0
    _check_png(out / "flight.png")
    summary = json.loads((out / "summary.json").read_text())
    for vid, v in summary["vehicles"].items():
        # every vehicle's path on the map (as long as its planned length, in km) and its distance-to-target
        # curve on the timeline ending at its arrival time, and its planned path on the flight picture
        _, x, y = next(ln for ln in figs["map.png"] if ln[0].startswith(f"{vid} -> {v['target']}"))
        assert np.sum(np.hypot(np.diff(x), np.diff(y))) == pytest.approx(v["length_m"] / 1000, rel=0.01)
        _, t, _ = next(ln for ln in figs["timeline.png"] if ln[0] == f"{vid} -> {v['target']}")
        assert t[-1] == pytest.approx(v["arrival_time_s"], abs=0.5)
        assert any(ln[0] == f"{vid} planned" and len(ln[1]) > 10 for ln in figs["flight.png"])
    kml = (out / "fleet.kml").read_text()
    assert kml.count("<LineString>") == len(list(out.glob("*.plan")))
    assert 'xmlns="http://www.opengis.net/kml/2.2"' in kml


def test_no_plots_option(tmp_path):
    out = tmp_path / "np"
    assert main(["plan", str(MISSIONS[0]), "--out", str(out), "-q", "--no-plots"]) == 0
    assert not (out / "map.png").exists() and not (out / "timeline.png").exists()


def test_pictures_draw_holes_name_obstacles_and_keep_each_vehicle_colour(tmp_path, monkeypatch):
    """Captured figures: an obstacle with a hole is a path with two rings (the hole stays open), obstacles
    and threats carry their names, and a vehicle has the same colour on the map, the timeline and the
    flight picture (the critical one too: it is drawn thicker, not recoloured)."""
    import json

    from matplotlib.colors import to_hex
    from matplotlib.patches import PathPatch

    import gcs_planner.plot as plot
    from gcs_planner import load_scenario

    from .conftest import small_doc

    doc = small_doc()
    outer = [[8.42, 47.36], [8.445, 47.36], [8.445, 47.38], [8.42, 47.38], [8.42, 47.36]]
    inner = [[8.428, 47.365], [8.437, 47.365], [8.437, 47.375], [8.428, 47.375], [8.428, 47.365]]
    doc["features"].append({"type": "Feature", "properties": {"kind": "obstacle", "id": "ring"},
                            "geometry": {"type": "Polygon", "coordinates": [outer, inner]}})
    src = tmp_path / "s.geojson"
    src.write_text(json.dumps(doc))
    figs = {}

    def keep(fig, path, **kw):
        figs[str(path).rsplit("/", 1)[-1]] = fig

    monkeypatch.setattr(plot, "_save", keep)
    monkeypatch.setenv("GCS_PLANNER_PAINTER", "0")
    out = tmp_path / "o"
    assert main(["plan", str(src), "--out", str(out), "-q"]) == 0
    assert main(["simulate", str(out), "-q"]) == 0
    mp, tl, fl = figs["map.png"].axes[0], figs["timeline.png"].axes[0], figs["flight.png"].axes[0]
    rings = [p for p in mp.patches if isinstance(p, PathPatch)]
    assert sorted(int((p.get_path().codes == 1).sum()) for p in rings) == [1, 2]  # MOVETO per ring: the hole
    names = {t.get_text() for t in mp.texts}
    assert {"hill", "ring", "sam"} <= names

    def colour(ax, vid, suffix):
        line = next(ln for ln in ax.get_lines() if ln.get_label().startswith(vid + suffix))
        return to_hex(line.get_color())

    sc = load_scenario(src)
    for vid in ("a", "b"):
        c = colour(mp, vid, " ->")
        assert c == colour(tl, vid, " ->") == colour(fl, vid, " planned") == plot.vehicle_color(sc, vid)


def _plan_files(tmp_path, name, monkeypatch, painter: bool):
    import json

    monkeypatch.setenv("GCS_PLANNER_PAINTER", "1" if painter else "0")
    out = tmp_path / name
    assert main(["plan", str(MISSIONS[0]), "--out", str(out), "-q"]) == 0
    timings = json.loads((out / "timings.json").read_text())["timings_s"]
    return {p.name: p.read_bytes() for p in out.iterdir() if p.name != "timings.json"}, timings


def test_the_painter_draws_the_same_pictures_as_the_planning_process(tmp_path, monkeypatch):
    """`plan` draws map.png and timeline.png in a forked painter (painter.py); every file, the pictures
    byte for byte, is what drawing them in the planning process gives."""
    from gcs_planner import painter

    monkeypatch.delenv("GCS_PLANNER_PAINTER", raising=False)
    if not painter.usable():
        pytest.skip("no painter here (not Linux, one core, or other threads running)")
    forked, t_forked = _plan_files(tmp_path, "forked", monkeypatch, painter=True)
    inline, t_inline = _plan_files(tmp_path, "inline", monkeypatch, painter=False)
    assert "pictures_wait" in t_forked and "pictures_wait" not in t_inline  # the painter really drew them
    assert sorted(forked) == sorted(inline) and {"map.png", "timeline.png"} <= set(forked)
    for name in forked:
        assert forked[name] == inline[name], name
    _check_png(tmp_path / "forked" / "map.png")


@pytest.mark.parametrize("stage", ["prepare_map", "finish_map"])
def test_a_failing_painter_leaves_the_pictures_to_the_planning_process(stage, tmp_path, monkeypatch):
    """The painter crashing while it prepares the map (before the plan exists) or while it finishes it:
    the planning process draws both pictures itself, the same bytes."""
    import os

    import gcs_planner.plot as plot
    from gcs_planner import painter

    if not painter.usable():
        pytest.skip("no painter here (not Linux, one core, or other threads running)")
    inline, _ = _plan_files(tmp_path, "inline", monkeypatch, painter=False)
    parent, draw = os.getpid(), getattr(plot, stage)

    def broken_in_the_painter(*a, **k):
        if os.getpid() != parent:
            raise RuntimeError("painter crash")
        return draw(*a, **k)

    waited = []
    real_wait = painter.Painter.wait

    def record(self):
        waited.append(real_wait(self))
        return waited[-1]

    monkeypatch.setattr(plot, stage, broken_in_the_painter)
    monkeypatch.setattr(painter.Painter, "wait", record)
    files, timings = _plan_files(tmp_path, "fallback", monkeypatch, painter=True)
    if stage == "finish_map":
        assert waited == [False] and "pictures_wait" in timings  # the painter failed, the parent drew them
    else:  # gone before the plan came (it could not take it) or failing once it had it
        assert waited in ([], [False])
    assert files["map.png"] == inline["map.png"] and files["timeline.png"] == inline["timeline.png"]


def test_a_painter_that_gets_no_plan_is_reaped(tmp_path, monkeypatch):
    """An infeasible plan never reaches the painter: it exits and is reaped, nothing is written."""
    import json
    import os

    from gcs_planner import painter

    monkeypatch.delenv("GCS_PLANNER_PAINTER", raising=False)
    if not painter.usable():
        pytest.skip("no painter here (not Linux, one core, or other threads running)")
    pids = []
    real = painter.Painter.__init__

    def record(self, *a, **kw):
        real(self, *a, **kw)
        pids.append(self._pid)

    monkeypatch.setattr(painter.Painter, "__init__", record)
    doc = json.loads(MISSIONS[0].read_text())
    doc.setdefault("mission", {})["safety_distance_m"] = 1e6
    src = tmp_path / "far.geojson"
    src.write_text(json.dumps(doc))
    out = tmp_path / "none"
    assert main(["plan", str(src), "--out", str(out), "-q", "--no-fallback"]) == 3
    assert not out.exists() and not list(tmp_path.glob(".none*"))
    assert len(pids) == 1 and pids[0] is not None
    with pytest.raises(ChildProcessError):
        os.waitpid(pids[0], os.WNOHANG)  # already reaped: no zombie left behind


@pytest.mark.parametrize("name", ["fig6", "sitl3seq", "fig10"])
def test_a_prepared_map_has_the_pixels_of_a_full_draw(name, tmp_path, monkeypatch):
    """plot.finish_map draws only the artists from the paths up over the background prepare_map rendered
    before the plan existed; the pixels written equal a full draw of the finished figure (same order of
    every artist), for a simultaneous, a sequential-with-wind and a shared-target mission."""
    import gcs_planner.plot as plot
    from gcs_planner import load_scenario
    from gcs_planner.coordinate import plan_mission

    sc = load_scenario(next(p for p in MISSIONS if p.stem == name))
    plan = plan_mission(sc)
    written = {}

    def compare(fig, path, **kw):
        written["blit"] = np.array(fig.canvas.buffer_rgba())
        fig.canvas.draw()  # everything, in matplotlib's own order
        written["full"] = np.array(fig.canvas.buffer_rgba())
        written["paths"] = sum(ln.get_label().startswith(tuple(v.vehicle_id + " ->" for v in plan.vehicles))
                               for ln in fig.axes[0].get_lines())

    sheet = plot.prepare_map(sc)
    background = np.array(sheet.fig.canvas.buffer_rgba())
    monkeypatch.setattr(plot, "_save", compare)
    plot.finish_map(sheet, plan, tmp_path / "map.png")
    assert written["paths"] == len(plan.vehicles)
    assert not np.array_equal(written["blit"], background)  # the plan was drawn onto the background
    assert np.array_equal(written["blit"], written["full"])


def test_a_painter_without_the_plans_scenario_draws_from_scratch(tmp_path, monkeypatch):
    """A painter prepared for another scenario object (or none) draws the map from scratch: the same
    bytes as drawing it in the planning process."""
    from gcs_planner import load_scenario, painter
    from gcs_planner.coordinate import plan_mission
    from gcs_planner.export import _draw

    monkeypatch.delenv("GCS_PLANNER_PAINTER", raising=False)
    if not painter.usable():
        pytest.skip("no painter here (not Linux, one core, or other threads running)")
    plan = plan_mission(load_scenario(MISSIONS[0]))
    inline = tmp_path / "inline"
    inline.mkdir()
    _draw(plan, inline, False)
    for k, other in enumerate((None, load_scenario(MISSIONS[0]))):
        d = tmp_path / f"painted{k}"
        d.mkdir()
        with painter.Painter(other) as p:
            assert p.draw(plan, d) and p.wait()
        for f in ("map.png", "timeline.png"):
            assert (d / f).read_bytes() == (inline / f).read_bytes(), (k, f)


def test_pictures_are_written_as_rgb_when_opaque_and_keep_their_pixels(tmp_path):
    """plot._write_png: an opaque figure becomes an RGB PNG holding exactly the canvas's pixels (and the
    project's Software tag and the figure's dpi); one with any transparent pixel keeps its alpha."""
    import matplotlib.pyplot as plt
    from PIL import Image

    import gcs_planner.plot as plot

    for transparent in (False, True):
        fig, ax = plt.subplots(figsize=(3, 2), dpi=80)
        ax.plot([0, 1], [0, 1], color="tab:red")
        if transparent:
            fig.patch.set_alpha(0.0)
        fig.canvas.draw()
        canvas = np.array(fig.canvas.buffer_rgba())
        path = tmp_path / f"t{int(transparent)}.png"
        plot._save(fig, path, drawn=True)
        img = Image.open(path)
        assert img.mode == ("RGBA" if transparent else "RGB")
        assert np.array_equal(np.asarray(img), canvas if transparent else canvas[..., :3])
        assert img.info["Software"] == "gcs-planner"
        assert img.info["dpi"] == pytest.approx((80, 80), abs=0.01)


def _timeline_figure(sketch, monkeypatch):
    import gcs_planner.plot as plot

    kept = {}
    monkeypatch.setattr(plot, "_save", lambda fig, path, **kw: kept.setdefault("fig", fig))
    plot.plot_timeline(sketch, "unused.png")
    fig = kept["fig"]
    fig.canvas.draw()
    return fig


def _inside(inner, outer) -> bool:
    return (inner.x0 >= outer.x0 - 0.5 and inner.y0 >= outer.y0 - 0.5 and inner.x1 <= outer.x1 + 0.5
            and inner.y1 <= outer.y1 + 0.5)


@pytest.mark.parametrize("name", ["fig6", "sitl3seq"])
def test_the_timeline_keeps_its_texts_inside_the_picture(name, monkeypatch):
    """timeline.png has fixed margins: the two-line title (the mission's name above, sitl3seq's long name
    and its delays included), both axis labels and every tick label lie inside the figure."""
    from gcs_planner import load_scenario, painter
    from gcs_planner.coordinate import plan_mission

    sc = load_scenario(next(p for p in MISSIONS if p.stem == name))
    fig = _timeline_figure(painter.Sketch.of(plan_mission(sc)), monkeypatch)
    ax, renderer = fig.axes[0], fig.canvas.get_renderer()
    assert ax.title.get_text().split("\n")[0] == sc.mission.name
    # the axes' tight box holds every text drawn with it: title, axis labels, the tick labels in view
    assert _inside(ax.title.get_window_extent(renderer), fig.bbox), ax.title.get_window_extent(renderer)
    assert _inside(ax.get_tightbbox(renderer), fig.bbox), ax.get_tightbbox(renderer)


def test_a_large_fleets_timeline_legend_takes_more_columns_and_stays_inside_the_axes(monkeypatch):
    """More than TIMELINE_LEGEND_ROWS vehicles: the legend is set in columns and fits inside the axes
    (one column of 24 entries ran past the figure's top)."""
    import dataclasses

    import gcs_planner.plot as plot
    from gcs_planner import load_scenario, painter
    from gcs_planner.coordinate import plan_mission

    sketch = painter.Sketch.of(plan_mission(load_scenario(MISSIONS[0])))
    many = dataclasses.replace(sketch, vehicles=(sketch.vehicles * 24)[:24])  # 24 curves
    assert len(many.vehicles) == 24 > plot.TIMELINE_LEGEND_ROWS
    fig = _timeline_figure(many, monkeypatch)
    ax = fig.axes[0]
    legend = ax.get_legend()
    assert legend._ncols == 2 and len(legend.get_texts()) == 24
    assert _inside(legend.get_window_extent(fig.canvas.get_renderer()), ax.bbox)
    few = _timeline_figure(sketch, monkeypatch).axes[0].get_legend()
    assert few._ncols == 1
