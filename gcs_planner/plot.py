"""Pictures of a plan: map of the paths and distance-to-target timeline (matplotlib, Agg)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import shapely  # noqa: E402

from .colors import COLORS, vehicle_color  # noqa: E402, F401 - the palette lives beside the mission page's

META = {"Software": "gcs-planner"}


def _save(fig, path, *, drawn: bool = False) -> None:
    """Write the figure as PNG and close it; ``drawn``: its canvas already holds the finished pixels (a map
    sheet), written as they are."""
    if not drawn:
        fig.canvas.draw()
    _write_png(fig, path)
    plt.close(fig)


PNG_COMPRESS_LEVEL = 1  # zlib: half the encoding time of the default 6; files -4 % to +9 % (RGB at 1 vs RGBA at 6)


def _write_png(fig, path) -> None:
    """The canvas's pixels as a PNG: RGB when every pixel is opaque (the pictures' white figures), which holds
    the same picture in three bytes a pixel instead of four, RGBA otherwise."""
    from PIL import Image, PngImagePlugin

    rgba = np.asarray(fig.canvas.buffer_rgba())
    img = Image.fromarray(rgba[..., :3] if (rgba[..., 3] == 255).all() else rgba)
    info = PngImagePlugin.PngInfo()
    for k, v in META.items():
        info.add_text(k, v)
    img.save(path, format="png", compress_level=PNG_COMPRESS_LEVEL, pnginfo=info, dpi=(fig.dpi, fig.dpi))


def warm_up() -> None:
    """Draw a throw-away figure (fonts loaded, text and PNG code paths warm); painter.py calls it while a
    plan is being made so that the real pictures are drawn at warm speed."""
    import io

    fig, ax = plt.subplots(figsize=(2, 1.5), dpi=50)
    ax.plot([0, 1], [0, 1], label="a")
    ax.text(0.5, 0.5, "warm", fontsize=8, weight="bold", bbox=dict(boxstyle="round", fc="white"))
    ax.annotate("", xy=(1, 0), xytext=(0, 1), arrowprops=dict(arrowstyle="-|>"))
    ax.set_title("t", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, io.BytesIO())


def _km(a):
    return np.asarray(a) / 1000.0


def _polygon_path(poly):
    """A matplotlib path of a polygon with its holes (drawn as holes, not filled)."""
    from matplotlib.path import Path as MPath

    verts, codes = [], []
    for ring in [poly.exterior, *poly.interiors]:
        c = _km(np.asarray(ring.coords))
        verts.extend(c.tolist())
        codes.extend([MPath.MOVETO] + [MPath.LINETO] * (len(c) - 2) + [MPath.CLOSEPOLY])
    return MPath(verts, codes)


def _scene(ax, sc) -> None:
    """Area, obstacles (holes left open) and threats, each named."""
    from matplotlib.patches import PathPatch

    ex = np.asarray(sc.area.exterior.coords)
    ax.plot(_km(ex[:, 0]), _km(ex[:, 1]), color="0.4", lw=1.0)
    label = dict(fontsize=7, ha="center", va="center", zorder=2, color="0.15",
                 bbox=dict(boxstyle="round,pad=0.1", fc="white", ec="none", alpha=0.6))
    for o in sc.obstacles:
        for part in shapely.get_parts(o.polygon):
            ax.add_patch(PathPatch(_polygon_path(part), facecolor="0.55", alpha=0.8, lw=0, zorder=1))
        p = o.polygon.representative_point()
        ax.text(_km(p.x), _km(p.y), o.id or f"obstacle feature {o.feature_index}", **label)
    for t in sc.threats:
        a = np.linspace(0, 2 * np.pi, 120)
        ax.fill(_km(t.xy[0] + t.radius_m * np.cos(a)), _km(t.xy[1] + t.radius_m * np.sin(a)), color="#f4a3a3",
                alpha=0.6, lw=0)
        ax.plot(_km(t.xy[0] + t.radius_m * np.cos(a)), _km(t.xy[1] + t.radius_m * np.sin(a)), color="#c44", lw=0.6)
        ax.text(_km(t.xy[0]), _km(t.xy[1]), t.id or f"threat feature {t.feature_index}", **label)


def _scale_bar(ax, sc) -> None:
    x0, y0, x1, y1 = sc.area.bounds
    span = (x1 - x0) / 1000
    length = 1 if span < 8 else 2 if span < 20 else 5 if span < 60 else 10
    bx, by = _km(x1) - 0.03 * span - length, _km(y0) + 0.04 * (y1 - y0) / 1000
    ax.plot([bx, bx + length], [by, by], color="k", lw=3)
    ax.text(bx + length / 2, by + 0.015 * (y1 - y0) / 1000, f"{length} km", ha="center", va="bottom", fontsize=8)


def _wind_arrow(ax, sc) -> None:
    """An arrow beside the map (under the legend) pointing where the air goes, labelled with where it comes from."""
    wind = sc.mission.wind
    if wind.calm:
        return
    from .wind import local_wind_vector

    w = local_wind_vector(wind, sc.frame) / wind.speed_mps
    cx, cy = 1.09, 0.2
    ax.annotate("", xy=(cx + 0.04 * w[0], cy + 0.06 * w[1]), xytext=(cx - 0.04 * w[0], cy - 0.06 * w[1]),
                xycoords="axes fraction", annotation_clip=False,
                arrowprops=dict(arrowstyle="-|>", color="tab:blue", lw=2.5), zorder=8)
    ax.text(cx, cy - 0.09, f"wind from {wind.from_deg:g}°\n{wind.speed_mps:g} m/s", transform=ax.transAxes,
            ha="center", va="top", fontsize=8, color="tab:blue", zorder=8,
            bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.8))


FOREGROUND_ZORDER = 3  # the paths' zorder: on a map sheet, artists from here up are drawn after the plan arrives


class MapSheet:
    """map.png in two stages (``prepare_map``, then ``finish_map``).

    Everything the scenario alone decides (area, obstacles, threats, network, targets and their approach
    arrows, scale bar, wind arrow, axes and their layout) is placed and the part of it below the paths
    (zorder < FOREGROUND_ZORDER) rendered once, before the plan exists; the painter does that while the
    mission is being planned. ``finish_map`` puts the rendered background back, adds the plan's
    artists and draws every artist from the paths' zorder up, in the order a full draw of the figure
    would (zorder, then insertion: the plan's before the scenario's), so the pixels are those of a full
    draw. The layout is made for the widest legend the plan can have (each vehicle towards the target
    with the longest name, critical), as the plan's own legend is not known yet.
    """

    def __init__(self, sc, fig, ax, background, foreground) -> None:
        self.scenario = sc
        self.fig, self.ax = fig, ax
        self.background = background  # the rendered pixels below the paths
        self.foreground = foreground  # the scenario's own artists from FOREGROUND_ZORDER up, in insertion order


def _title(sc, mission_time_s: float, min_sep_m: float) -> str:
    kind = "simultaneous" if sc.mission.arrival == "simultaneous" else f"sequential ({sc.mission.delay_mode})"
    return (f"{sc.mission.name}: {kind}, mission time {mission_time_s:.1f} s, "
            f"min separation {min_sep_m:.0f} m (safety {sc.mission.safety_distance_m:.0f} m)")


def _legend(ax, handles=None):
    kw = dict(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return ax.legend(**kw) if handles is None else ax.legend(handles=handles, **kw)


def prepare_map(sc, networks=()) -> MapSheet:
    """The scenario's part of map.png, laid out and its background rendered (see MapSheet).
    ``networks``: draw these networks' straight edges faintly (``--network-in-map``)."""
    from matplotlib.lines import Line2D

    x0, y0, x1, y1 = sc.area.bounds
    w = 13.0
    h = max(4.0, min(11.0, 10.0 * (y1 - y0) / max(x1 - x0, 1.0) + 1.2))
    fig, ax = plt.subplots(figsize=(w, h), dpi=110)
    _scene(ax, sc)
    for net in networks:
        st = net.e_kappa == 0
        u, v = net.e_src[st], net.e_dst[st]
        segs = np.stack([np.column_stack([net.vx[u], net.vy[u]]), np.column_stack([net.vx[v], net.vy[v]])], 1)
        from matplotlib.collections import LineCollection

        ax.add_collection(LineCollection(segs / 1000.0, colors="0.85", linewidths=0.3, zorder=0))
    before = set(ax.get_children())
    for t in sc.targets:
        ax.plot(_km(t.xy[0]), _km(t.xy[1]), marker="*", color="k", ms=12, zorder=6)
        for a in t.approach_angles_rad:
            ax.annotate("", xy=(_km(t.xy[0]), _km(t.xy[1])),
                        xytext=(_km(t.xy[0] - 1500 * np.cos(a)), _km(t.xy[1] - 1500 * np.sin(a))),
                        arrowprops=dict(arrowstyle="-|>", color="k", lw=1.2), zorder=6)
    labels: dict[tuple[float, float], list[str]] = {}
    for t in sc.targets:  # targets sharing one point get one label
        labels.setdefault((round(t.xy[0]), round(t.xy[1])), []).append(t.id)
    for (tx, ty), ids in labels.items():
        ax.text(_km(tx) + 0.3, _km(ty) + 0.3, " / ".join(ids), fontsize=9, weight="bold", zorder=7,
                bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.7))
    _scale_bar(ax, sc)
    _wind_arrow(ax, sc)
    later = [a for a in ax.get_children() if a not in before and a.get_zorder() >= FOREGROUND_ZORDER]
    ax.set_aspect("equal")
    ax.set_xlim(_km(x0) - 0.5, _km(x1) + 0.5)
    ax.set_ylim(_km(y0) - 0.5, _km(y1) + 0.5)
    ax.set_xlabel("east [km]")
    ax.set_ylabel("north [km]")
    # the layout, for the widest title and legend the plan can bring
    longest = max((t.id for t in sc.targets), key=len)
    widest = [Line2D([], [], lw=2.4, label=f"{v.id} -> {longest} (critical)") for v in sc.vehicles]
    placeholder = _legend(ax, widest)
    ax.set_title(_title(sc, 88888.8, 888888), fontsize=10)
    fig.tight_layout()
    placeholder.remove()
    ax.set_title("", fontsize=10)
    for a in later:
        a.set_visible(False)
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)
    for a in later:
        a.set_visible(True)
    return MapSheet(sc, fig, ax, background, later)


def finish_map(sheet: MapSheet, plan, path: str | Path) -> None:
    """The plan's paths, starts, legend and title on a prepared sheet, written as ``path``."""
    sc, fig, ax = sheet.scenario, sheet.fig, sheet.ax
    added = []
    for vp in plan.vehicles:
        tr = vp.trajectory
        col = vehicle_color(sc, vp.vehicle_id)
        lw = 2.4 if vp.critical else 1.5
        added += ax.plot(_km(tr.x), _km(tr.y), color=col, lw=lw, label=f"{vp.vehicle_id} -> {vp.target_id}"
                         + (" (critical)" if vp.critical else ""), zorder=3)
        ang = tr.heading[0]
        added.append(ax.annotate("", xy=(_km(tr.x[0] + 900 * np.cos(ang)), _km(tr.y[0] + 900 * np.sin(ang))),
                                 xytext=(_km(tr.x[0]), _km(tr.y[0])),
                                 arrowprops=dict(arrowstyle="-|>", color=col, lw=1.5), zorder=5))
        added += ax.plot(_km(tr.x[0]), _km(tr.y[0]), "o", color=col, ms=5, zorder=5)
        # the label sits behind the start point, opposite to the release heading
        added.append(ax.text(_km(tr.x[0] - 700 * np.cos(ang)), _km(tr.y[0] - 700 * np.sin(ang)), vp.vehicle_id,
                             fontsize=8, color=col, ha="center", va="center", zorder=6,
                             bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.7)))
    ax.set_title(_title(sc, plan.mission_time_s, plan.min_separation_m), fontsize=10)
    legend = _legend(ax)
    # a full draw's order: by zorder, ties in the axes' children order (its own artists, the title, the legend)
    ahead = [a for a in (*added, *sheet.foreground, ax.title, legend) if a.get_visible()]
    fig.canvas.restore_region(sheet.background)
    for a in sorted(ahead, key=lambda a: a.get_zorder()):
        ax.draw_artist(a)
    _save(fig, path, drawn=True)


def plot_map(plan, path: str | Path, network: bool = False) -> None:
    """Map: area, obstacles, threats, every path (critical in red), starts, targets, scale bar."""
    finish_map(prepare_map(plan.scenario, plan.networks if network else ()), plan, path)


# timeline.png's margins, fixed (a tight layout measured every text first: a third of the picture's time), room
# for three-digit distances and the two-line title
TIMELINE_MARGINS = dict(left=0.085, right=0.985, bottom=0.11, top=0.895)
TIMELINE_LEGEND_ROWS = 12  # more vehicles than this: the legend in more columns, so that it stays inside the axes


@dataclasses.dataclass(frozen=True, slots=True)
class TimelineSheet:
    """timeline.png before the plan: the figure, its axes with their labels, grid and fixed margins."""

    fig: object
    ax: object


def prepare_timeline() -> TimelineSheet:
    """The part of timeline.png that does not depend on the plan (painter.py makes it before the plan comes)."""
    fig, ax = plt.subplots(figsize=(9, 4.8), dpi=110)
    fig.subplots_adjust(**TIMELINE_MARGINS)
    ax.set_xlabel("time since release [s]")
    ax.set_ylabel("straight-line distance to target [km]")
    ax.grid(alpha=0.3)
    return TimelineSheet(fig, ax)


def plot_timeline(plan, path: str | Path) -> None:
    """Distance to the target over time for every vehicle (the paper's second figure)."""
    finish_timeline(prepare_timeline(), plan, path)


def finish_timeline(sheet: TimelineSheet, plan, path: str | Path) -> None:
    """The plan's curves, arrival marks, title and legend on a prepared timeline, written as ``path``."""
    sc, fig, ax = plan.scenario, sheet.fig, sheet.ax
    for vp in plan.vehicles:
        tr = vp.trajectory
        t = np.linspace(0, vp.arrival_time_s, 400)
        pos = tr.position_at(t)
        tx, ty = sc.target(vp.target_id).xy
        d = np.hypot(pos[:, 0] - tx, pos[:, 1] - ty)
        col = vehicle_color(sc, vp.vehicle_id)
        ax.plot(t, d / 1000, color=col, lw=2.2 if vp.critical else 1.4, label=f"{vp.vehicle_id} -> {vp.target_id}")
    if plan.arrival == "sequential":
        order = sorted(plan.vehicles, key=lambda v: v.arrival_time_s)
        for v in order:
            ax.axvline(v.arrival_time_s, color="0.5", ls=":", lw=1)
        top = max(np.hypot(v.trajectory.x[0] - sc.target(v.target_id).xy[0],
                           v.trajectory.y[0] - sc.target(v.target_id).xy[1]) for v in plan.vehicles) / 1000
        for k, (a, b, d) in enumerate(zip(order[:-1], order[1:], sc.mission.delays_s)):
            y = top * (0.12 + 0.08 * (k % 2))
            ax.annotate("", xy=(b.arrival_time_s, y), xytext=(a.arrival_time_s, y),
                        arrowprops=dict(arrowstyle="<->", color="k"))
            ax.text(0.5 * (a.arrival_time_s + b.arrival_time_s), y + top * 0.015,
                    f"{b.arrival_time_s - a.arrival_time_s:.1f} s (asked {d:g})", ha="center", va="bottom", fontsize=8)
    else:
        ax.axvline(plan.mission_time_s, color="0.5", ls=":", lw=1)
    ax.set_xlim(0, None)
    ax.set_ylim(0, None)
    kind = "" if plan.arrival == "simultaneous" else f", {sc.mission.delay_mode} delays"
    if not sc.mission.wind.calm:
        kind += f", {sc.mission.wind.describe()}"
    # the mission's name on a line of its own: a long name and the wind no longer run off the picture
    ax.set_title(f"{sc.mission.name}\ndistance to target over time (mission time {plan.mission_time_s:.1f} s{kind})",
                 fontsize=10)
    ax.legend(fontsize=8, ncols=1 + (len(plan.vehicles) - 1) // TIMELINE_LEGEND_ROWS)
    _save(fig, path)


def plot_flight(sc, planned_paths: dict, flight_doc: dict, tracks: dict, path: str | Path) -> None:
    """Planned paths (solid) and flown tracks (dashed), with every vehicle's timing error."""
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(14, 5.8), dpi=100, gridspec_kw={"width_ratios": [2.6, 1]})
    _scene(ax, sc)
    vids = list(flight_doc["vehicles"])
    for vid in vids:
        col = vehicle_color(sc, vid)
        if vid in planned_paths:
            pp = planned_paths[vid]
            ax.plot(_km(pp[:, 0]), _km(pp[:, 1]), color=col, lw=1.6, label=f"{vid} planned")
        if vid in tracks:
            t, x, y = tracks[vid]
            arr = flight_doc["vehicles"][vid]["flown_arrival_s"] or t[-1]
            m = t <= arr
            ax.plot(_km(x[m]), _km(y[m]), color="k", lw=0.7, ls="--")
    for t in sc.targets:
        ax.plot(_km(t.xy[0]), _km(t.xy[1]), marker="*", color="k", ms=11)
    _scale_bar(ax, sc)
    ax.set_aspect("equal")
    ax.set_xlabel("east [km]")
    ax.set_ylabel("north [km]")
    ax.plot([], [], color="k", lw=0.7, ls="--", label="flown (simulated autopilot)")
    ax.legend(fontsize=7, loc="upper right")
    fl = flight_doc["fleet"]
    extra = (f"arrival spread {fl['arrival_spread_s']:.2f} s" if "arrival_spread_s" in fl
             else f"gaps {fl.get('gaps_s')} s (asked {fl.get('delays_s')})")
    ax.set_title(f"{sc.mission.name}: flown vs planned — {extra}, min separation {fl['min_separation_m']:.0f} m",
                 fontsize=10)
    errs = [flight_doc["vehicles"][v]["error_s"] or 0.0 for v in vids]
    bx.barh(vids, errs, color=[vehicle_color(sc, v) for v in vids])
    tol = flight_doc["settings"]["arrival_tolerance_s"]
    for s in (-tol, tol):
        bx.axvline(s, color="r", ls=":", lw=1)
    bx.axvline(0, color="k", lw=0.8)
    bx.set_xlim(-max(tol * 1.3, max(abs(e) for e in errs) * 1.2), max(tol * 1.3, max(abs(e) for e in errs) * 1.2))
    bx.set_xlabel("flown - planned arrival [s]")
    bx.set_title(f"timing error (tolerance ±{tol:g} s)", fontsize=10)
    bx.invert_yaxis()
    fig.tight_layout()
    _save(fig, path)
