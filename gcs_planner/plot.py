"""Pictures of a plan: map of the paths, distance-to-target timeline and flown-against-planned picture,
drawn with raster.py (Pillow)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import shapely

from . import raster
from .colors import COLORS, vehicle_color  # noqa: F401 - the palette lives beside the mission page's

META = {"Software": "gcs-planner"}
MAP_DPI = TIMELINE_DPI = 110
FLIGHT_DPI = 100
THREAT_FILL, THREAT_EDGE, WIND_BLUE = "#f4a3a3", "#cc4444", "#1f77b4"
LABEL_BOX = ("white", 0.6, 1.0)  # the scene's names: white rounded box, 60 % opaque, 1 pt around



def _shown(kind: str, f) -> str:
    """An obstacle's or threat's label on the map: its id, else its name, else its feature index."""
    return f.id or f.name or f"{kind} feature {f.feature_index}"

def _km(a):
    return np.asarray(a, float) / 1000.0


def warm_up() -> None:
    """Load the fonts the pictures use (painter.py calls it while a plan is being made)."""
    c = raster.Canvas(40, 20, MAP_DPI)
    for size in (7, 8, 9, 10):
        c.font(size)
    c.font(9, bold=True)


def _rings(ax: raster.Axes, poly) -> list[np.ndarray]:
    return [np.column_stack([ax.tx(_km(r.xy[0])), ax.ty(_km(r.xy[1]))])
            for r in (poly.exterior, *poly.interiors)]


def _scene(ax: raster.Axes, sc) -> None:
    """Area, obstacles (holes left open) and threats, each named."""
    c = ax.canvas
    ex = np.asarray(sc.area.exterior.coords)
    ax.plot(_km(ex[:, 0]), _km(ex[:, 1]), "0.4", 1.0, label="area")
    for o in sc.obstacles:
        name = _shown("obstacle", o)
        for part in shapely.get_parts(o.polygon):
            c.fill(_rings(ax, part), "0.55", 0.8, label=name)
    for t in sc.threats:
        cx, cy, r = ax.tx(_km(t.xy[0])), ax.ty(_km(t.xy[1])), _km(t.radius_m) * ax.scale()
        c.disc(float(cx), float(cy), float(r), THREAT_FILL, 0.6, label=_shown("threat", t))
        c.ring(float(cx), float(cy), float(r), THREAT_EDGE, 0.6)
    for o in sc.obstacles:
        p = o.polygon.representative_point()
        c.text(float(ax.tx(_km(p.x))), float(ax.ty(_km(p.y))), _shown("obstacle", o), 7,
               "0.15", box=LABEL_BOX)
    for t in sc.threats:
        c.text(float(ax.tx(_km(t.xy[0]))), float(ax.ty(_km(t.xy[1]))), _shown("threat", t),
               7, "0.15", box=LABEL_BOX)


def _scale_bar(ax: raster.Axes, sc) -> None:
    x0, y0, x1, y1 = sc.area.bounds
    span = (x1 - x0) / 1000
    length = 1 if span < 8 else 2 if span < 20 else 5 if span < 60 else 10
    bx, by = _km(x1) - 0.03 * span - length, _km(y0) + 0.04 * (y1 - y0) / 1000
    ax.plot([bx, bx + length], [by, by], "black", 3.0, label="scale bar")
    ax.canvas.text(float(ax.tx(bx + length / 2)), float(ax.ty(by + 0.015 * (y1 - y0) / 1000)), f"{length} km", 8,
                   va="bottom")


def _map_box(c: raster.Canvas, sc, xlim, ylim, top: float, right: float) -> raster.Axes:
    """The map's axes: equal scale on both axes, as large as the room between the margins allows, centred
    in it; the left and bottom margins from the tick labels the box gets."""
    ax = raster.Axes(c, (60, top, c.width - right, c.height - 50), xlim, ylim)
    for _ in range(2):
        (_, _), (yt, ys) = ax.ticks()
        left, bottom = ax.margins([raster.tick_label(v, ys) for v in yt])
        left, bottom = left + 8, bottom + 6
        aw, ah = c.width - right - left, c.height - bottom - top
        s = min(aw / (xlim[1] - xlim[0]), ah / (ylim[1] - ylim[0]))
        w, h = s * (xlim[1] - xlim[0]), s * (ylim[1] - ylim[0])
        bx, by = left + (aw - w) / 2, top + (ah - h) / 2
        ax = raster.Axes(c, (bx, by, bx + w, by + h), xlim, ylim)
    return ax


@dataclasses.dataclass
class MapSheet:
    """map.png before the plan: the canvas with everything the scenario alone decides below the paths
    (area, network, obstacles, threats, their names, axes, scale bar), the axes, and where the legend
    goes. ``finish_map`` draws the plan on a copy, then the targets and the wind arrow over it, then the
    title and the legend. The layout is made for the widest legend the plan can have (each vehicle towards
    the target with the longest name, critical): the plan's own legend is not known yet."""

    scenario: object
    canvas: raster.Canvas
    ax: raster.Axes
    legend_xy: tuple[float, float]
    legend_cols: int
    legend_width: float


LEGEND_PT = 8.0


def _title(sc, mission_time_s: float, min_sep_m: float) -> str:
    kind = "simultaneous" if sc.mission.arrival == "simultaneous" else f"sequential ({sc.mission.delay_mode})"
    return (f"{sc.mission.name}: {kind}, mission time {mission_time_s:.1f} s, "
            f"min separation {min_sep_m:.0f} m (safety {sc.mission.safety_distance_m:.0f} m)")


def _wind_label(wind) -> str:
    return f"wind from {wind.from_deg:g}°\n{wind.speed_mps:g} m/s"


def prepare_map(sc, networks=()) -> MapSheet:
    """The scenario's part of map.png, laid out and drawn (see MapSheet). ``networks``: draw these
    networks' straight edges faintly (``--network-in-map``)."""
    x0, y0, x1, y1 = sc.area.bounds
    h = max(4.0, min(11.0, 10.0 * (y1 - y0) / max(x1 - x0, 1.0) + 1.2))
    c = raster.Canvas(round(13.0 * MAP_DPI), round(h * MAP_DPI), MAP_DPI)
    longest = max((t.id for t in sc.targets), key=len)
    widest = [f"{v.id} -> {longest} (critical)" for v in sc.vehicles]
    top = c.line_height(10) + c.px(12)
    room = c.height - top - c.px(10)
    em = c.px(LEGEND_PT)
    cols = max(1, math.ceil(len(widest) * 1.5 * em / max(room, em)))
    lw, _ = raster.legend_size(c, widest, LEGEND_PT, cols)
    if not sc.mission.wind.calm:
        lw = max(lw, c.text_size(_wind_label(sc.mission.wind), 8)[0] + c.px(8))
    xlim, ylim = (_km(x0) - 0.5, _km(x1) + 0.5), (_km(y0) - 0.5, _km(y1) + 0.5)
    ax = _map_box(c, sc, xlim, ylim, top, lw + c.px(14))
    for net in networks:
        st = net.e_kappa == 0
        u, v = net.e_src[st], net.e_dst[st]
        _segments(ax, _km(net.vx[u]), _km(net.vy[u]), _km(net.vx[v]), _km(net.vy[v]))
    _scene(ax, sc)
    ax.decorate("east [km]", "north [km]")
    _scale_bar(ax, sc)
    legend_x = ax.box[2] + 0.01 * (ax.box[2] - ax.box[0])
    return MapSheet(sc, c, ax, (legend_x, ax.box[1]), cols, lw)


def _segments(ax: raster.Axes, xa, ya, xb, yb) -> None:
    """Many thin light straight segments (a network's edges), as one drawing call each."""
    c = ax.canvas
    pa = np.column_stack([ax.tx(xa), ax.ty(ya)]) * raster.SUPERSAMPLE
    pb = np.column_stack([ax.tx(xb), ax.ty(yb)]) * raster.SUPERSAMPLE
    col = raster.rgb("0.85")
    for a, b in zip(pa.tolist(), pb.tolist()):
        c.draw.line(a + b, fill=col, width=1)
    c.items.append(raster.Item("line", "network", col, (len(pa),), ax.box))


def finish_map(sheet: MapSheet, plan, path: str | Path) -> raster.Canvas:
    """The plan's paths, starts, the targets, legend and title on a prepared sheet (used up: a sheet is
    finished once), written as ``path``; returns the canvas."""
    sc, ax, c = sheet.scenario, sheet.ax, sheet.canvas
    entries = []
    for vp in plan.vehicles:
        tr = vp.trajectory
        col = vehicle_color(sc, vp.vehicle_id)
        lw = 2.4 if vp.critical else 1.5
        label = f"{vp.vehicle_id} -> {vp.target_id}" + (" (critical)" if vp.critical else "")
        ax.plot(_km(tr.x), _km(tr.y), col, lw, label=label)
        entries.append((label, col, lw))
    for vp in plan.vehicles:
        tr, col = vp.trajectory, vehicle_color(sc, vp.vehicle_id)
        ang = tr.heading[0]
        sx, sy = float(ax.tx(_km(tr.x[0]))), float(ax.ty(_km(tr.y[0])))
        c.arrow(sx, sy, float(ax.tx(_km(tr.x[0] + 900 * np.cos(ang)))), float(ax.ty(_km(tr.y[0] + 900 * np.sin(ang)))),
                col, 1.5, label=f"{vp.vehicle_id} start")
        c.marker(sx, sy, "o", 5, col, label=f"{vp.vehicle_id} start")
        # the label sits behind the start point, opposite to the release heading
        c.text(float(ax.tx(_km(tr.x[0] - 700 * np.cos(ang)))), float(ax.ty(_km(tr.y[0] - 700 * np.sin(ang)))),
               vp.vehicle_id, 8, col, box=("white", 0.7, 1.2))
    _targets(ax, sc)
    _wind_arrow(sheet, c)
    c.text((ax.box[0] + ax.box[2]) / 2, ax.box[1] - c.px(6), _title(sc, plan.mission_time_s, plan.min_separation_m),
           10, va="bottom")
    raster.legend(c, entries, *sheet.legend_xy, LEGEND_PT, ncols=sheet.legend_cols)
    c.save(path, META)
    return c


def _targets(ax: raster.Axes, sc) -> None:
    """Each target a star with its approach arrows; targets sharing one point get one label."""
    c = ax.canvas
    for t in sc.targets:
        tx, ty = float(ax.tx(_km(t.xy[0]))), float(ax.ty(_km(t.xy[1])))
        for a in t.approach_angles_rad:
            c.arrow(float(ax.tx(_km(t.xy[0] - 1500 * np.cos(a)))), float(ax.ty(_km(t.xy[1] - 1500 * np.sin(a)))),
                    tx, ty, "black", 1.2, label=f"{t.id} approach")
    for t in sc.targets:
        c.marker(float(ax.tx(_km(t.xy[0]))), float(ax.ty(_km(t.xy[1]))), "*", 12, "black", label=t.id)
    labels: dict[tuple[float, float], list[str]] = {}
    for t in sc.targets:
        labels.setdefault((round(t.xy[0]), round(t.xy[1])), []).append(t.id)
    for (tx, ty), ids in labels.items():
        c.text(float(ax.tx(_km(tx) + 0.3)), float(ax.ty(_km(ty) + 0.3)), " / ".join(ids), 9, ha="left",
               va="bottom", bold=True, box=("white", 0.7, 1.4))


def _wind_arrow(sheet: MapSheet, c: raster.Canvas) -> None:
    """An arrow beside the map (under the legend) pointing where the air goes, labelled with where it comes
    from."""
    sc, ax = sheet.scenario, sheet.ax
    wind = sc.mission.wind
    if wind.calm:
        return
    from .wind import local_wind_vector

    w = local_wind_vector(wind, sc.frame) / wind.speed_mps
    half = 0.05 * (ax.box[3] - ax.box[1])
    cx, cy = sheet.legend_xy[0] + sheet.legend_width / 2, ax.box[1] + 0.8 * (ax.box[3] - ax.box[1])
    c.arrow(cx - w[0] * half, cy + w[1] * half, cx + w[0] * half, cy - w[1] * half, WIND_BLUE, 2.5, label="wind")
    c.text(cx, cy + half + c.px(8), _wind_label(wind), 8, WIND_BLUE, va="top", box=("white", 0.8, 2.0))


def plot_map(plan, path: str | Path, network: bool = False) -> raster.Canvas:
    """Map: area, obstacles, threats, every path (the critical one thicker), starts, targets, scale bar."""
    return finish_map(prepare_map(plan.scenario, plan.networks if network else ()), plan, path)


# timeline.png's margins, fixed: room for three-digit distances and the two-line title
TIMELINE_MARGINS = dict(left=0.085, right=0.985, bottom=0.11, top=0.895)
TIMELINE_LEGEND_ROWS = 12  # more vehicles than this: the legend in more columns, so that it stays inside the axes


@dataclasses.dataclass(frozen=True, slots=True)
class TimelineSheet:
    """timeline.png before the plan: its blank canvas and the axes' box (the limits come with the plan)."""

    canvas: raster.Canvas
    box: tuple[float, float, float, float]


def prepare_timeline() -> TimelineSheet:
    """The part of timeline.png that does not depend on the plan (painter.py makes it before the plan comes)."""
    c = raster.Canvas(round(9.0 * TIMELINE_DPI), round(4.8 * TIMELINE_DPI), TIMELINE_DPI)
    m = TIMELINE_MARGINS
    return TimelineSheet(c, (m["left"] * c.width, (1 - m["top"]) * c.height, m["right"] * c.width,
                             (1 - m["bottom"]) * c.height))


def plot_timeline(plan, path: str | Path) -> raster.Canvas:
    """Distance to the target over time for every vehicle (the paper's second figure)."""
    return finish_timeline(prepare_timeline(), plan, path)


def _legend_corner(c: raster.Canvas, ax: raster.Axes, size, curves) -> tuple[float, float]:
    """The axes corner whose legend box covers the fewest curve points (upper right first on ties)."""
    w, h = size
    x0, y0, x1, y1 = ax.box
    pad = c.px(5)
    pts = np.concatenate([np.column_stack([ax.tx(t), ax.ty(d)]) for t, d in curves]) if curves else np.zeros((0, 2))
    best = None
    for lx, ly in ((x1 - pad - w, y0 + pad), (x0 + pad, y0 + pad), (x0 + pad, y1 - pad - h),
                   (x1 - pad - w, y1 - pad - h)):
        n = int(np.sum((pts[:, 0] >= lx) & (pts[:, 0] <= lx + w) & (pts[:, 1] >= ly) & (pts[:, 1] <= ly + h)))
        if best is None or n < best[0]:
            best = (n, lx, ly)
    return best[1], best[2]


def finish_timeline(sheet: TimelineSheet, plan, path: str | Path) -> raster.Canvas:
    """The plan's curves, arrival marks, title and legend on a prepared timeline (used up: a sheet is
    finished once), written as ``path``; returns the canvas."""
    sc, c = plan.scenario, sheet.canvas
    curves = []
    rel = {vp.vehicle_id: float(getattr(vp, "release_time_s", 0.0)) for vp in plan.vehicles}
    launched = any(rel.values())  # from a runway: the timed paths on the mission clock, each from its release
    arr = {vp.vehicle_id: rel[vp.vehicle_id] + vp.arrival_time_s for vp in plan.vehicles}
    for vp in plan.vehicles:
        t = np.linspace(0, vp.arrival_time_s, 400)
        pos = vp.trajectory.position_at(t)
        tx, ty = sc.target(vp.target_id).xy
        curves.append((t + rel[vp.vehicle_id] if launched else t, np.hypot(pos[:, 0] - tx, pos[:, 1] - ty) / 1000))
    tmax = max(float(t[-1]) for t, _ in curves)
    dmax = max(float(d.max()) for _, d in curves)
    ax = raster.Axes(c, sheet.box, (0.0, 1.05 * tmax), (0.0, 1.05 * dmax))
    ax.decorate("mission time [s] (the timed paths, from each release)" if launched else "time since release [s]",
                "straight-line distance to target [km]", grid=True)
    if plan.arrival == "sequential":
        order = sorted(plan.vehicles, key=lambda v: arr[v.vehicle_id])
        marks = [arr[v.vehicle_id] for v in order]
    else:
        order, marks = [], [plan.mission_time_s]
    for m in marks:
        ax.plot([m, m], list(ax.ylim), "0.5", 1.0, dash=(1.0, 1.65), label="arrival")
    entries = []
    for vp, (t, d) in zip(plan.vehicles, curves):
        col, lw = vehicle_color(sc, vp.vehicle_id), (2.2 if vp.critical else 1.4)
        label = f"{vp.vehicle_id} -> {vp.target_id}"
        ax.plot(t, d, col, lw, label=label)
        entries.append((label, col, lw))
    if order:
        top = max(np.hypot(v.trajectory.x[0] - sc.target(v.target_id).xy[0],
                           v.trajectory.y[0] - sc.target(v.target_id).xy[1]) for v in plan.vehicles) / 1000
        for k, (a, b, d) in enumerate(zip(order[:-1], order[1:], sc.mission.delays_s)):
            y = float(ax.ty(top * (0.12 + 0.08 * (k % 2))))
            c.arrow(float(ax.tx(arr[a.vehicle_id])), y, float(ax.tx(arr[b.vehicle_id])), y, "black", 1.0, both=True,
                    label="delay")
            c.text(float(ax.tx(0.5 * (arr[a.vehicle_id] + arr[b.vehicle_id]))), y - c.px(3),
                   f"{arr[b.vehicle_id] - arr[a.vehicle_id]:.1f} s (asked {d:g})", 8, va="bottom")
    kind = "" if plan.arrival == "simultaneous" else f", {sc.mission.delay_mode} delays"
    if not sc.mission.wind.calm:
        kind += f", {sc.mission.wind.describe()}"
    # the mission's name on a line of its own: a long name and the wind no longer run off the picture
    c.text((ax.box[0] + ax.box[2]) / 2, ax.box[1] - c.px(6),
           f"{sc.mission.name}\ndistance to target over time (mission time {plan.mission_time_s:.1f} s{kind})", 10,
           va="bottom")
    cols = 1 + (len(entries) - 1) // TIMELINE_LEGEND_ROWS
    size = raster.legend_size(c, [e[0] for e in entries], LEGEND_PT, cols)
    raster.legend(c, entries, *_legend_corner(c, ax, size, curves), LEGEND_PT, ncols=cols, frame=True)
    c.save(path, META)
    return c


def plot_flight(sc, planned_paths: dict, flight_doc: dict, tracks: dict, path: str | Path) -> raster.Canvas:
    """Planned paths (solid) and flown tracks (dashed), with every vehicle's timing error; returns the
    canvas."""
    c = raster.Canvas(14 * FLIGHT_DPI, round(5.8 * FLIGHT_DPI), FLIGHT_DPI)
    x0, y0, x1, y1 = sc.area.bounds
    xlim, ylim = (_km(x0) - 0.5, _km(x1) + 0.5), (_km(y0) - 0.5, _km(y1) + 0.5)
    top = c.line_height(10) + c.px(12)
    split = 0.70 * c.width  # the map left of it, the timing errors right
    ax = _map_box(c, sc, xlim, ylim, top, c.width - split)
    _scene(ax, sc)
    vids = list(flight_doc["vehicles"])
    entries = []
    for vid in vids:
        col = vehicle_color(sc, vid)
        if vid in planned_paths:
            pp = planned_paths[vid]
            ax.plot(_km(pp[:, 0]), _km(pp[:, 1]), col, 1.6, label=f"{vid} planned")
            entries.append((f"{vid} planned", col, 1.6))
        if vid in tracks:
            t, x, y = tracks[vid]
            arr = flight_doc["vehicles"][vid]["flown_arrival_s"] or t[-1]
            m = t <= arr
            ax.plot(_km(x[m]), _km(y[m]), "black", 0.7, dash=(3.7, 1.6), label=f"{vid} flown")
    for t in sc.targets:
        c.marker(float(ax.tx(_km(t.xy[0]))), float(ax.ty(_km(t.xy[1]))), "*", 11, "black", label=t.id)
    _scale_bar(ax, sc)
    ax.decorate("east [km]", "north [km]")
    entries.append(("flown (simulated autopilot)", "black", 0.7))
    size = raster.legend_size(c, [e[0] for e in entries], 7)
    raster.legend(c, entries, ax.box[2] - size[0] - c.px(5), ax.box[1] + c.px(5), 7, frame=True)
    fl = flight_doc["fleet"]
    extra = (f"arrival spread {fl['arrival_spread_s']:.2f} s" if "arrival_spread_s" in fl
             else f"gaps {fl.get('gaps_s')} s (asked {fl.get('delays_s')})")
    c.text((ax.box[0] + ax.box[2]) / 2, ax.box[1] - c.px(6),
           f"{sc.mission.name}: flown vs planned — {extra}, min separation {fl['min_separation_m']:.0f} m", 10,
           va="bottom")
    _timing_bars(c, sc, flight_doc, vids, (split + c.px(70), top, c.width - c.px(12), c.height - c.px(40)))
    c.save(path, META)
    return c


def _timing_bars(c: raster.Canvas, sc, flight_doc: dict, vids: list[str], box) -> None:
    """Each vehicle's flown - planned arrival as a horizontal bar, the tolerance dotted."""
    errs = [flight_doc["vehicles"][v]["error_s"] or 0.0 for v in vids]
    tol = flight_doc["settings"]["arrival_tolerance_s"]
    lim = max(tol * 1.3, max(abs(e) for e in errs) * 1.2)
    n = len(vids)
    ax = raster.Axes(c, box, (-lim, lim), (n - 0.5, -0.5))  # the first vehicle on top
    (xt, xs), _ = ax.ticks()
    x0, y0, x1, y1 = ax.box
    k = raster.rgb("black")
    c.line([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], k, ax.SPINE_PT)
    for v, px in zip(xt, ax.tx(xt)):
        c.line([px, px], [y1, y1 + c.px(ax.TICK_PT)], k, ax.SPINE_PT)
        c.text(px, y1 + c.px(ax.TICK_PT + ax.TICK_PAD_PT), raster.tick_label(v, xs), ax.TICK_FONT_PT, va="top")
    for i, (vid, e) in enumerate(zip(vids, errs)):
        top, bottom = float(ax.ty(i - 0.4)), float(ax.ty(i + 0.4))
        a, b = sorted((float(ax.tx(0.0)), float(ax.tx(e))))
        c.fill([np.array([[a, top], [max(b, a + 0.5), top], [max(b, a + 0.5), bottom], [a, bottom]])],
               vehicle_color(sc, vid), label=f"{vid} error")
        c.text(x0 - c.px(ax.TICK_PT + ax.TICK_PAD_PT), float(ax.ty(i)), vid, ax.TICK_FONT_PT, ha="right")
    for s in (-tol, tol):
        ax.plot([s, s], [n - 0.5, -0.5], "#d62728", 1.0, dash=(1.0, 1.65), label="tolerance")
    ax.plot([0, 0], [n - 0.5, -0.5], "black", 0.8, label="zero")
    c.text((x0 + x1) / 2, y1 + c.px(ax.TICK_PT + ax.TICK_PAD_PT) + c.line_height(10) + c.px(4),
           "flown - planned arrival [s]", 10, va="top")
    c.text((x0 + x1) / 2, y0 - c.px(6), f"timing error (tolerance ±{tol:g} s)", 10, va="bottom")
