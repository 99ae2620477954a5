"""One colour per vehicle, the same in every picture and on the mission page (by its place in the scenario)."""

from __future__ import annotations

COLORS = ["#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f",
          "#d62728"]


def vehicle_color(sc, vid: str) -> str:
    ids = [v.id for v in sc.vehicles]
    return COLORS[(ids.index(vid) if vid in ids else 0) % len(COLORS)]
