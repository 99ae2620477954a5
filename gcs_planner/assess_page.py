"""DIR/assess.html: a study's histograms of arrival error per vehicle and mode, and its worst run's flight on a
map (inline SVG, no script, no network)."""

from __future__ import annotations

import html
import json
from pathlib import Path

COLORS = {"open_loop": "#c0392b", "with_fly": "#2471a3"}


def _histogram_svg(h: dict, color: str, tol: float, w: int = 360, hgt: int = 120) -> str:
    edges, counts = h.get("edges") or [], h.get("counts") or []
    if not counts:
        return "<p>no arrivals</p>"
    lo, hi, top = edges[0], edges[-1], max(counts) or 1
    sx = w / (hi - lo)
    bars = "".join(f'<rect x="{(edges[k] - lo) * sx:.1f}" y="{hgt - c / top * (hgt - 14):.1f}" '
                   f'width="{max((edges[k + 1] - edges[k]) * sx - 1, 1):.1f}" height="{c / top * (hgt - 14):.1f}" '
                   f'fill="{color}"/>' for k, c in enumerate(counts))
    band = (f'<rect x="{(max(-tol, lo) - lo) * sx:.1f}" y="0" width="{(min(tol, hi) - max(-tol, lo)) * sx:.1f}" '
            f'height="{hgt}" fill="#2ecc71" opacity="0.15"/>')
    axis = (f'<text x="0" y="{hgt + 12}" font-size="10">{lo:+.2f} s</text>'
            f'<text x="{w / 2 - 6:.0f}" y="{hgt + 12}" font-size="10">0</text>'
            f'<text x="{w - 44}" y="{hgt + 12}" font-size="10">{hi:+.2f} s</text>')
    return f'<svg width="{w}" height="{hgt + 16}" role="img">{band}{bars}{axis}</svg>'


def _map_svg(run: dict, w: int = 560) -> str:
    pts = [(x, y) for m in run["modes"].values() for tr in m["tracks"].values() for _, x, y in tr]
    if not pts:
        return ""
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)
    s = w / max(x1 - x0, y1 - y0, 1.0)
    hgt = int((y1 - y0) * s) + 20
    lines = []
    for mode, m in run["modes"].items():
        for vid, tr in m["tracks"].items():
            p = " ".join(f"{(x - x0) * s + 10:.1f},{hgt - 10 - (y - y0) * s:.1f}" for _, x, y in tr)
            lines.append(f'<polyline points="{p}" fill="none" stroke="{COLORS.get(mode, "#555")}" stroke-width="1.2">'
                         f'<title>{html.escape(vid)} ({mode})</title></polyline>')
    return f'<svg width="{w + 20}" height="{hgt}" role="img">{"".join(lines)}</svg>'


def write_page(d: Path, doc: dict, worst: dict | None = None) -> Path:
    """assess.html from assess.json's document (``worst``: a replayed run's tracks for the map)."""
    tol = doc["tolerance_s"]
    rows = []
    for vid in doc["vehicles"]:
        cells = "".join(f"<td>{_histogram_svg(r['vehicles'][vid]['histogram'], COLORS.get(m, '#555'), tol)}"
                        f"<br>P(on time) {r['vehicles'][vid]['p_on_time']:.3f}</td>" for m, r in doc["modes"].items())
        rows.append(f"<tr><th>{html.escape(vid)}</th>{cells}</tr>")
    head = "".join(f"<th>{html.escape(m)}</th>" for m in doc["modes"])
    fleet = "".join(
        f"<li><b>{html.escape(m)}</b>: P(all on time) {r['fleet']['p_all_on_time']:.3f}"
        + ("" if r["fleet"]["p_separation_below_safety"] is None else
           f", P(closer than {doc['safety_distance_m']:g} m) {r['fleet']['p_separation_below_safety']:.3f}")
        + f"; worst run {r['fleet']['worst_runs'][0]['run']}</li>" for m, r in doc["modes"].items())
    body = (f"<h1>Assurance study: {doc['runs']} runs, seed {doc['seed']}</h1>"
            f"<p>Dispersion: <code>{html.escape(json.dumps(doc['dispersion']))}</code>; on time: |error| &le; "
            f"{tol:g} s; engine {html.escape(json.dumps(doc['engine']))}</p><ul>{fleet}</ul>"
            f"<table><tr><th>vehicle</th>{head}</tr>{''.join(rows)}</table>")
    if worst is not None:
        body += f"<h2>Run {worst['run']} (the worst), flown in each mode</h2>{_map_svg(worst)}"
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>assess</title>"
            f"<style>body{{font-family:sans-serif;margin:1em}} "
            f"td,th{{padding:4px;vertical-align:top;text-align:left}}</style></head><body>{body}"
            f"</body></html>\n")
    path = d / "assess.html"
    tmp = path.with_name(".assess.html.tmp")
    tmp.write_text(page)
    tmp.replace(path)
    return path
