"""Pictures are produced for every mission, have a sensible size and are not blank."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from gcs_planner.cli import main

from .conftest import MISSIONS


def _check_png(path, min_w=600, min_h=300):
    img = np.asarray(Image.open(path).convert("RGB"), float) / 255.0
    h, w = img.shape[:2]
    assert w >= min_w and h >= min_h, (path, w, h)
    rgb = img[..., :3]
    assert rgb.std() > 0.02, f"{path} looks blank"
    # a real drawing uses many colours (paths, obstacles, threats), not only background and axes
    assert len(np.unique((rgb.reshape(-1, 3) * 16).astype(int), axis=0)) > 12


@pytest.mark.slow
@pytest.mark.parametrize("path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_plan_and_simulate_pictures(path, tmp_path, monkeypatch):
    import json

    figs = _keep_canvases(monkeypatch)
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
        x, y = figs["map.png"].find("line", f"{vid} -> {v['target']}")[0].data
        assert np.sum(np.hypot(np.diff(x), np.diff(y))) == pytest.approx(v["length_m"] / 1000, rel=0.01)
        curve = f"{vid} -> {v['target']}"
        t, _ = next(i.data for i in figs["timeline.png"].find("line", curve) if i.label == curve)
        assert t[-1] == pytest.approx(v["arrival_time_s"], abs=0.5)
        assert len(figs["flight.png"].find("line", f"{vid} planned")[0].data[0]) > 10
    kml = (out / "fleet.kml").read_text()
    assert kml.count("<LineString>") == len(list(out.glob("*.plan")))
    assert 'xmlns="http://www.opengis.net/kml/2.2"' in kml


def _keep_canvases(monkeypatch) -> dict:
    """Every picture's canvas by file name, kept as it is written (the pictures drawn in this process)."""
    from gcs_planner import raster

    kept, save = {}, raster.Canvas.save

    def keep(self, path, meta):
        kept[str(path).rsplit("/", 1)[-1]] = self
        save(self, path, meta)

    monkeypatch.setattr(raster.Canvas, "save", keep)
    monkeypatch.setenv("GCS_PLANNER_PAINTER", "0")
    return kept


def test_no_plots_option(tmp_path):
    out = tmp_path / "np"
    assert main(["plan", str(MISSIONS[0]), "--out", str(out), "-q", "--no-plots"]) == 0
    assert not (out / "map.png").exists() and not (out / "timeline.png").exists()


def test_pictures_draw_holes_name_obstacles_and_keep_each_vehicle_colour(tmp_path, monkeypatch):
    """What the canvases drew: an obstacle with a hole is one polygon of two rings (the hole stays open, and
    its pixels stay white), obstacles and threats carry their names, and a vehicle has the same colour on
    the map, the timeline and the flight picture (the critical one too: it is drawn thicker, not
    recoloured)."""
    import json

    import gcs_planner.plot as plot
    from gcs_planner import load_scenario, raster

    from .conftest import small_doc

    doc = small_doc()
    outer = [[8.42, 47.36], [8.445, 47.36], [8.445, 47.38], [8.42, 47.38], [8.42, 47.36]]
    inner = [[8.428, 47.365], [8.437, 47.365], [8.437, 47.375], [8.428, 47.375], [8.428, 47.365]]
    doc["features"].append({"type": "Feature", "properties": {"kind": "obstacle", "id": "ring"},
                            "geometry": {"type": "Polygon", "coordinates": [outer, inner]}})
    src = tmp_path / "s.geojson"
    src.write_text(json.dumps(doc))
    figs = _keep_canvases(monkeypatch)
    out = tmp_path / "o"
    assert main(["plan", str(src), "--out", str(out), "-q"]) == 0
    assert main(["simulate", str(out), "-q"]) == 0
    mp, tl, fl = figs["map.png"], figs["timeline.png"], figs["flight.png"]
    assert sorted(i.data[0] for i in mp.find("fill") if i.label in ("hill", "ring")) == [1, 2]
    ring = next(i for i in mp.find("fill", "ring"))
    cx, cy = (ring.box[0] + ring.box[2]) / 2, (ring.box[1] + ring.box[3]) / 2
    img = np.asarray(Image.open(out / "map.png").convert("RGB"))
    assert tuple(img[round(cy + 12), round(cx)]) == (255, 255, 255)  # inside the hole (below its name): not filled
    names = {i.label for i in mp.find("text")}
    assert {"hill", "ring", "sam"} <= names

    def colour(canvas, vid, suffix):
        return canvas.find("line", vid + suffix)[0].color

    sc = load_scenario(src)
    for vid in ("a", "b"):
        c = colour(mp, vid, " ->")
        assert c == colour(tl, vid, " ->") == colour(fl, vid, " planned") == raster.rgb(plot.vehicle_color(sc, vid))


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
def test_the_map_shows_every_path_in_its_colour_where_the_plan_puts_it(name, tmp_path):
    """The pixels of map.png: at points along each vehicle's path (away from the start, the target and
    the other paths) the picture has the vehicle's colour, and at each threat's centre its pink; the
    same picture whether the map was prepared before the plan or drawn at once. For a simultaneous, a
    sequential-with-wind and a shared-target mission."""
    import shapely

    import gcs_planner.plot as plot
    from gcs_planner import load_scenario, raster
    from gcs_planner.coordinate import plan_mission

    sc = load_scenario(next(p for p in MISSIONS if p.stem == name))
    plan = plan_mission(sc)
    sheet = plot.prepare_map(sc)
    canvas = plot.finish_map(sheet, plan, tmp_path / "map.png")
    plot.plot_map(plan, tmp_path / "again.png")
    assert (tmp_path / "map.png").read_bytes() == (tmp_path / "again.png").read_bytes()
    img = np.asarray(Image.open(tmp_path / "map.png").convert("RGB")).astype(int)
    ax = sheet.ax
    others = {vp.vehicle_id: np.column_stack([ax.tx(vp.trajectory.x / 1000), ax.ty(vp.trajectory.y / 1000)])
              for vp in plan.vehicles}
    boxes = [i.box for i in canvas.items if i.kind in ("text", "marker", "arrow", "legend")]
    for vp in plan.vehicles:
        want = np.array(raster.rgb(plot.vehicle_color(sc, vp.vehicle_id)))
        px = others[vp.vehicle_id]
        rest = shapely.MultiLineString([q for v, q in others.items() if v != vp.vehicle_id] or [[(0, -99), (1, -99)]])
        clear = [p for p in px[len(px) // 10:-len(px) // 10] if rest.distance(shapely.Point(p)) > 6
                 and not any(b[0] - 3 <= p[0] <= b[2] + 3 and b[1] - 3 <= p[1] <= b[3] + 3 for b in boxes)]
        assert len(clear) >= 5, vp.vehicle_id
        probe = clear[::max(1, len(clear) // 40)]
        # the colour within a pixel of the path's centre line (its edges are blended with what lies under)
        hits = sum(np.abs(img[round(p[1]) - 1:round(p[1]) + 2, round(p[0]) - 1:round(p[0]) + 2] - want).max(-1).min()
                   <= 30 for p in probe)
        assert hits >= 0.95 * len(probe), (vp.vehicle_id, hits, len(probe))
    pink = np.array(raster.rgb(plot.THREAT_FILL)) * 0.6 + 255 * 0.4
    for t in sc.threats:
        x, y = float(ax.tx(t.xy[0] / 1000)), float(ax.ty(t.xy[1] / 1000))
        r = t.radius_m / 1000 * ax.scale()
        assert np.abs(img[round(y + 0.6 * r), round(x)] - pink).max() <= 3  # below its name, inside the circle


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


def test_pictures_are_written_as_rgb_and_keep_their_pixels(tmp_path):
    """raster.Canvas.save: an RGB PNG holding exactly the reduced canvas's pixels, with the project's
    Software tag and the canvas's dpi."""
    from gcs_planner import raster

    c = raster.Canvas(120, 80, 80)
    c.line([10, 110], [10, 70], "#d62728", 2.0)
    c.text(60, 40, "x", 10)
    c.save(tmp_path / "t.png", {"Software": "gcs-planner"})
    img = Image.open(tmp_path / "t.png")
    assert img.mode == "RGB" and img.size == (120, 80)
    assert np.array_equal(np.asarray(img), np.asarray(c.image.reduce(raster.SUPERSAMPLE)))
    assert img.info["Software"] == "gcs-planner"
    assert img.info["dpi"] == pytest.approx((80, 80), abs=0.01)


def test_ticks_are_round_numbers_inside_the_limits():
    from gcs_planner.raster import MINUS, nice_ticks, tick_label

    for lo, hi, n in [(-15.5, 15.5, 9), (0.0, 287.2, 9), (0.0, 28.4, 7), (-0.31, 0.33, 5), (2.0, 2.001, 4)]:
        ticks, step = nice_ticks(lo, hi, n)
        assert 2 <= len(ticks) <= n and lo - 1e-9 <= ticks[0] and ticks[-1] <= hi + 1e-9
        assert np.allclose(np.diff(ticks), step) and step / 10 ** np.floor(np.log10(step)) in (1, 2, 2.5, 5)
    assert [tick_label(v, 5.0) for v in (-15, 0, 5)] == [MINUS + "15", "0", "5"]
    assert [tick_label(v, 2.5) for v in (-2.5, 0, 2.5)] == [MINUS + "2.5", "0.0", "2.5"]
    assert tick_label(-0.0, 0.2) == "0.0"


def _inside(inner, outer) -> bool:
    return (inner[0] >= outer[0] - 0.5 and inner[1] >= outer[1] - 0.5 and inner[2] <= outer[2] + 0.5
            and inner[3] <= outer[3] + 0.5)


@pytest.mark.parametrize("name", ["fig6", "sitl3seq"])
def test_the_timeline_keeps_its_texts_inside_the_picture(name, tmp_path):
    """timeline.png has fixed margins: the two-line title (the mission's name above, sitl3seq's long name
    and its delays included), both axis labels and every tick label lie inside the picture."""
    import gcs_planner.plot as plot
    from gcs_planner import load_scenario, painter
    from gcs_planner.coordinate import plan_mission

    sc = load_scenario(next(p for p in MISSIONS if p.stem == name))
    c = plot.plot_timeline(painter.Sketch.of(plan_mission(sc)), tmp_path / "t.png")
    texts = c.find("text")
    assert any(t.label.split("\n")[0] == sc.mission.name for t in texts)
    assert {"time since release [s]", "straight-line distance to target [km]"} <= {t.label for t in texts}
    for t in texts:
        assert _inside(t.box, (0, 0, c.width, c.height)), (t.label, t.box)


def test_a_large_fleets_timeline_legend_takes_more_columns_and_stays_inside_the_axes(tmp_path):
    """More than TIMELINE_LEGEND_ROWS vehicles: the legend is set in columns and fits inside the axes."""
    import dataclasses

    import gcs_planner.plot as plot
    from gcs_planner import load_scenario, painter
    from gcs_planner.coordinate import plan_mission

    sketch = painter.Sketch.of(plan_mission(load_scenario(MISSIONS[0])))
    many = dataclasses.replace(sketch, vehicles=(sketch.vehicles * 24)[:24])  # 24 curves
    assert len(many.vehicles) == 24 > plot.TIMELINE_LEGEND_ROWS
    sheet = plot.prepare_timeline()
    legend = plot.finish_timeline(sheet, many, tmp_path / "t.png").find("legend")[0]
    assert legend.data == (2, 24)
    assert _inside(legend.box, sheet.box)
    few = plot.plot_timeline(sketch, tmp_path / "f.png").find("legend")[0]
    assert few.data == (1, len(sketch.vehicles))


def test_a_large_fleets_map_legend_stays_inside_the_picture(tmp_path):
    """A map too short for one column of the fleet's legend sets it in more columns inside the picture."""
    import dataclasses

    import gcs_planner.plot as plot
    from gcs_planner import load_scenario, painter
    from gcs_planner.coordinate import plan_mission

    sc = load_scenario(MISSIONS[0])
    sketch = painter.Sketch.of(plan_mission(sc))
    fleet = [dataclasses.replace(sc.vehicles[k % len(sc.vehicles)], id=f"v{k:02d}") for k in range(60)]
    big = dataclasses.replace(sc, vehicles=tuple(fleet))
    c = plot.finish_map(plot.prepare_map(big), dataclasses.replace(sketch, scenario=big), tmp_path / "m.png")
    legend = c.find("legend")[0]
    assert legend.data[0] >= 2 and _inside(legend.box, (0, 0, c.width, c.height))
