"""A small raster renderer for the plan's pictures (Pillow): lines, filled shapes with transparency,
markers, arrows, text and plain axes with ticks, drawn at SUPERSAMPLE times the picture's size and
reduced, which smooths every edge.

map.png and timeline.png are drawn with it rather than with matplotlib: importing matplotlib and drawing
the two pictures took about 1.4 s of processor time a plan, more than planning fig6; this takes about a
tenth of that. Sizes are given as matplotlib's are (points at the canvas's dpi), and text is set in
DejaVu Sans, the font matplotlib ships, so that the pictures keep their look.

Every canvas keeps a list of what it drew (``Canvas.items``: kind, label, colour, the data and the
pixel box), which the tests read instead of the pixels.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import math
from pathlib import Path

import numpy as np
import shapely
from PIL import Image, ImageDraw, ImageFont

SUPERSAMPLE = 2  # drawn at twice the size, then reduced: four samples a pixel on every edge (3: 1.7-1.9 times the time)
PNG_COMPRESS_LEVEL = 1  # zlib: half the encoding time of the default 6, files a few per cent larger
MINUS = "\u2212"  # tick labels' minus sign, as matplotlib sets it


def rgb(color) -> tuple[int, int, int]:
    """'#rrggbb', a grey level as a string ('0.4', matplotlib's way) or an RGB tuple of 0-255."""
    if isinstance(color, tuple):
        return color
    if color.startswith("#"):
        return tuple(int(color[i:i + 2], 16) for i in (1, 3, 5))
    if color in NAMED:
        return NAMED[color]
    g = round(float(color) * 255)
    return (g, g, g)


NAMED = {"black": (0, 0, 0), "white": (255, 255, 255)}


@functools.cache
def _font_file(bold: bool) -> str | None:
    """DejaVu Sans from matplotlib's data directory, found without importing matplotlib."""
    spec = importlib.util.find_spec("matplotlib")
    if spec is None or spec.origin is None:
        return None
    f = Path(spec.origin).parent / "mpl-data" / "fonts" / "ttf" / ("DejaVuSans-Bold.ttf" if bold else "DejaVuSans.ttf")
    return str(f) if f.is_file() else None


@functools.cache
def font(size_px: int, bold: bool = False):
    """The font at ``size_px`` (supersampled pixels); Pillow's own font if DejaVu Sans is not installed."""
    f = _font_file(bold)
    return ImageFont.truetype(f, size_px) if f else ImageFont.load_default(size_px)


@dataclasses.dataclass
class Item:
    """One thing a canvas drew: ``kind`` ('line', 'fill', 'text', 'marker', 'arrow', 'legend'), its label
    or text, colour, data (a line's x and y, a polygon's ring count, a legend's columns and entries) and its
    box in the picture's pixels."""

    kind: str
    label: str | None
    color: tuple[int, int, int]
    data: tuple = ()
    box: tuple[float, float, float, float] | None = None


class Canvas:
    """A white picture ``width`` x ``height`` pixels at ``dpi``; coordinates are the picture's pixels
    (floats, y down), sizes points."""

    def __init__(self, width: int, height: int, dpi: float) -> None:
        self.width, self.height, self.dpi = int(width), int(height), float(dpi)
        self.image = Image.new("RGB", (self.width * SUPERSAMPLE, self.height * SUPERSAMPLE), "white")
        self.draw = ImageDraw.Draw(self.image)
        self.items: list[Item] = []

    # -- sizes
    def px(self, points: float) -> float:
        """Points to the picture's pixels."""
        return points * self.dpi / 72.0

    def _w(self, points: float) -> int:
        """A line width in supersampled pixels (at least one)."""
        return max(1, round(self.px(points) * SUPERSAMPLE))

    def font(self, size_pt: float, bold: bool = False):
        return font(max(1, round(self.px(size_pt) * SUPERSAMPLE)), bold)

    def line_height(self, size_pt: float) -> float:
        return 1.2 * self.px(size_pt)

    def text_size(self, text: str, size_pt: float, bold: bool = False) -> tuple[float, float]:
        """Width and height of ``text`` (lines split at newlines) in the picture's pixels."""
        f = self.font(size_pt, bold)
        lines = text.split("\n")
        w = max(f.getlength(s) for s in lines) / SUPERSAMPLE
        return w, self.line_height(size_pt) * len(lines)

    # -- drawing
    def _pts(self, x, y) -> list[float]:
        xy = np.empty((len(x), 2))
        xy[:, 0], xy[:, 1] = x, y
        return (xy * SUPERSAMPLE).ravel().tolist()

    def line(self, x, y, color, lw: float, *, dash: tuple[float, float] | None = None, label: str | None = None,
             data=()) -> None:
        """A polyline through the pixel points (x, y), ``lw`` points wide; ``dash``: (on, off) lengths in
        points, dashes along it."""
        c = rgb(color)
        x, y = np.asarray(x, float), np.asarray(y, float)
        w = self._w(lw)
        if dash is not None:
            s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
            on, off = max(self.px(dash[0]), 0.5), max(self.px(dash[1]), 0.5)
            for a in np.arange(0.0, s[-1], on + off):
                at = np.concatenate([[a], s[(s > a) & (s < a + on)], [min(a + on, s[-1])]])
                self.draw.line(self._pts(np.interp(at, s, x), np.interp(at, s, y)), fill=c, width=w)
        else:
            pts = np.column_stack([x, y]) * SUPERSAMPLE
            if len(pts) > 2:  # points within a tenth of a pixel of the line between their neighbours add nothing
                pts = shapely.get_coordinates(shapely.simplify(shapely.linestrings(pts), 0.1 * SUPERSAMPLE,
                                                               preserve_topology=False))
            self.draw.line(pts.ravel().tolist(), fill=c, width=w, joint="curve" if len(pts) < 5000 else None)
        self.items.append(Item("line", label, c, data, (float(x.min()), float(y.min()), float(x.max()),
                                                        float(y.max()))))

    def _blend(self, box, color, alpha: float, paint) -> None:
        """Paint shapes into a mask over ``box`` (supersampled pixels) and lay ``color`` through it at
        ``alpha``; ``paint(draw, dx, dy)`` draws with fill 255 (0 cuts holes) offset by (-dx, -dy)."""
        x0, y0 = max(0, math.floor(box[0]) - 2), max(0, math.floor(box[1]) - 2)
        x1 = min(self.image.width, math.ceil(box[2]) + 3)
        y1 = min(self.image.height, math.ceil(box[3]) + 3)
        if x1 <= x0 or y1 <= y0:
            return
        mask = Image.new("L", (x1 - x0, y1 - y0), 0)
        paint(ImageDraw.Draw(mask), x0, y0)
        if alpha < 1.0:
            mask = mask.point(lambda v: round(v * alpha))
        self.image.paste(rgb(color), (x0, y0, x1, y1), mask)

    def fill(self, rings, color, alpha: float = 1.0, *, label: str | None = None) -> None:
        """A polygon: its first ring filled, the others (holes) left open; rings are (N, 2) pixel arrays."""
        rings = [np.asarray(r, float) * SUPERSAMPLE for r in rings]
        allp = np.concatenate(rings)
        box = (*allp.min(0), *allp.max(0))

        def paint(d, dx, dy):
            for k, r in enumerate(rings):
                d.polygon((r - (dx, dy)).ravel().tolist(), fill=255 if k == 0 else 0)

        self._blend(box, color, alpha, paint)
        b = [v / SUPERSAMPLE for v in box]
        self.items.append(Item("fill", label, rgb(color), (len(rings),), tuple(b)))

    def disc(self, cx: float, cy: float, r: float, color, alpha: float = 1.0, *, label: str | None = None) -> None:
        """A filled circle of radius ``r`` pixels."""
        s = SUPERSAMPLE
        box = ((cx - r) * s, (cy - r) * s, (cx + r) * s, (cy + r) * s)
        self._blend(box, color, alpha, lambda d, dx, dy: d.ellipse([box[0] - dx, box[1] - dy, box[2] - dx,
                                                                     box[3] - dy], fill=255))
        self.items.append(Item("fill", label, rgb(color), (), (cx - r, cy - r, cx + r, cy + r)))

    def ring(self, cx: float, cy: float, r: float, color, lw: float) -> None:
        s, w = SUPERSAMPLE, self._w(lw)
        self.draw.ellipse([(cx - r) * s, (cy - r) * s, (cx + r) * s, (cy + r) * s], outline=rgb(color), width=w)

    def marker(self, cx: float, cy: float, shape: str, size_pt: float, color, *, label: str | None = None) -> None:
        """'o' (a disc) or '*' (a five-pointed star) ``size_pt`` across."""
        c, r = rgb(color), self.px(size_pt) / 2 * SUPERSAMPLE
        x, y = cx * SUPERSAMPLE, cy * SUPERSAMPLE
        if shape == "o":
            self.draw.ellipse([x - r, y - r, x + r, y + r], fill=c)
        else:
            a = -np.pi / 2 + np.arange(10) * np.pi / 5
            rad = np.where(np.arange(10) % 2 == 0, r, r * 0.382)
            self.draw.polygon(np.column_stack([x + rad * np.cos(a), y + rad * np.sin(a)]).ravel().tolist(), fill=c)
        h = r / SUPERSAMPLE
        self.items.append(Item("marker", label, c, (shape,), (cx - h, cy - h, cx + h, cy + h)))

    def arrow(self, x0: float, y0: float, x1: float, y1: float, color, lw: float, *, both: bool = False,
              label: str | None = None) -> None:
        """A line from (x0, y0) to (x1, y1) with a filled head at the end (``both``: at each end)."""
        c, s = rgb(color), SUPERSAMPLE
        L = math.hypot(x1 - x0, y1 - y0)
        if L <= 0:
            return
        ux, uy = (x1 - x0) / L, (y1 - y0) / L
        head = min(max(self.px(lw) * 3.5 + 5.0, 6.0), 0.6 * L)
        half = 0.45 * head

        def tip(ex, ey, dx, dy):
            bx, by = ex - dx * head, ey - dy * head
            pts = [(ex, ey), (bx - dy * half, by + dx * half), (bx + dy * half, by - dx * half)]
            self.draw.polygon([v * s for p in pts for v in p], fill=c)
            return bx, by

        sx, sy = (x0, y0) if not both else tip(x0, y0, -ux, -uy)
        ex, ey = tip(x1, y1, ux, uy)
        self.draw.line([sx * s, sy * s, ex * s, ey * s], fill=c, width=self._w(lw))
        self.items.append(Item("arrow", label, c, (), (min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1))))

    def text(self, x: float, y: float, text: str, size_pt: float, color="black", *, ha: str = "center",
             va: str = "center", bold: bool = False, vertical: bool = False, box=None) -> tuple:
        """Text anchored at (x, y): ``ha`` left/center/right, ``va`` top/center/bottom of its lines;
        ``vertical``: turned a quarter to read upwards; ``box``: (colour, alpha, pad in points) of a
        rounded box behind it. Returns its box in pixels."""
        w, h = self.text_size(text, size_pt, bold)
        if vertical:
            w, h = h, w
        x0 = x - {"left": 0.0, "center": w / 2, "right": w}[ha]
        y0 = y - {"top": 0.0, "center": h / 2, "bottom": h}[va]
        s = SUPERSAMPLE
        if box is not None:
            bc, ba, pad = box
            p = self.px(pad) * s
            rb = (x0 * s - p, y0 * s - p * 0.6, (x0 + w) * s + p, (y0 + h) * s + p * 0.6)
            self._blend(rb, bc, ba, lambda d, dx, dy: d.rounded_rectangle(
                [rb[0] - dx, rb[1] - dy, rb[2] - dx, rb[3] - dy], radius=p, fill=255))
        f, c = self.font(size_pt, bold), rgb(color)
        lh = self.line_height(size_pt) * s
        if not vertical:
            for k, ln in enumerate(text.split("\n")):
                lx = {"left": x0 * s, "center": (x0 + w / 2) * s, "right": (x0 + w) * s}[ha]
                anchor = {"left": "l", "center": "m", "right": "r"}[ha] + "m"
                self.draw.text((lx, y0 * s + lh * (k + 0.5)), ln, font=f, fill=c, anchor=anchor)
        else:
            tw, th = round(h * s) + 2, round(w * s) + 2
            mask = Image.new("L", (tw, th), 0)
            ImageDraw.Draw(mask).text((tw / 2, th / 2), text, font=f, fill=255, anchor="mm")
            mask = mask.transpose(Image.Transpose.ROTATE_90)
            self.image.paste(c, (round(x0 * s), round(y0 * s)), mask)
        bb = (x0, y0, x0 + w, y0 + h)
        self.items.append(Item("text", text, c, (), bb))
        return bb

    def save(self, path, meta: dict[str, str]) -> None:
        """The picture at its size as an RGB PNG with ``meta`` as text chunks and the canvas's dpi."""
        from PIL import PngImagePlugin

        info = PngImagePlugin.PngInfo()
        for k, v in meta.items():
            info.add_text(k, v)
        img = self.image.reduce(SUPERSAMPLE) if SUPERSAMPLE > 1 else self.image
        img.save(path, format="png", compress_level=PNG_COMPRESS_LEVEL, pnginfo=info, dpi=(self.dpi, self.dpi))

    def find(self, kind: str, label_prefix: str = "") -> list[Item]:
        """What was drawn of ``kind`` whose label starts with ``label_prefix``."""
        return [i for i in self.items if i.kind == kind and (i.label or "").startswith(label_prefix)]


def nice_ticks(lo: float, hi: float, max_ticks: int) -> tuple[np.ndarray, float]:
    """Round tick values inside [lo, hi] (steps 1, 2, 2.5, 5 times a power of ten, at most ``max_ticks``)
    and the step."""
    span = max(hi - lo, 1e-12)
    for k in range(math.floor(math.log10(span / max_ticks)) - 1, math.floor(math.log10(span)) + 2):
        for m in (1.0, 2.0, 2.5, 5.0):
            step = m * 10.0 ** k
            first = math.ceil(lo / step - 1e-9)
            last = math.floor(hi / step + 1e-9)
            if last - first + 1 <= max_ticks:
                return np.arange(first, last + 1) * step, step
    return np.array([lo, hi]), span


def tick_label(v: float, step: float) -> str:
    """``v`` with as many decimals as the step needs (2.5 -> one), a true minus sign, no '-0'."""
    decimals = next((d for d in range(7) if abs(round(step, d) - step) <= 1e-9 * step), 6)
    s = f"{v:.{decimals}f}"
    if float(s) == 0:
        s = s.lstrip("-")
    return s.replace("-", MINUS)


class Axes:
    """A data window ``xlim`` x ``ylim`` shown in the pixel box ``box`` (x0, y0, x1, y1; y down) of a
    canvas."""

    TICK_PT, TICK_PAD_PT, LABEL_PAD_PT, SPINE_PT = 3.5, 3.5, 4.0, 0.8
    TICK_FONT_PT = LABEL_FONT_PT = 10.0

    def __init__(self, canvas: Canvas, box, xlim, ylim) -> None:
        self.canvas, self.box = canvas, tuple(float(v) for v in box)
        self.xlim, self.ylim = tuple(map(float, xlim)), tuple(map(float, ylim))

    def tx(self, x):
        x0, _, x1, _ = self.box
        return x0 + (np.asarray(x, float) - self.xlim[0]) / (self.xlim[1] - self.xlim[0]) * (x1 - x0)

    def ty(self, y):
        _, y0, _, y1 = self.box
        return y1 - (np.asarray(y, float) - self.ylim[0]) / (self.ylim[1] - self.ylim[0]) * (y1 - y0)

    def scale(self) -> float:
        """Pixels per data unit along x."""
        return (self.box[2] - self.box[0]) / (self.xlim[1] - self.xlim[0])

    def plot(self, x, y, color, lw: float, *, label: str | None = None, dash=None) -> None:
        x, y = np.asarray(x, float), np.asarray(y, float)
        self.canvas.line(self.tx(x), self.ty(y), color, lw, dash=dash, label=label, data=(x, y))

    def ticks(self) -> tuple[tuple[np.ndarray, float], tuple[np.ndarray, float]]:
        x0, y0, x1, y1 = self.box
        nx = max(3, min(11, int((x1 - x0) / (self.canvas.px(self.TICK_FONT_PT) * 4.5))))
        ny = max(3, min(11, int((y1 - y0) / (self.canvas.px(self.TICK_FONT_PT) * 3.0))))
        return nice_ticks(*self.xlim, nx), nice_ticks(*self.ylim, ny)

    def decorate(self, xlabel: str, ylabel: str, *, grid: bool = False) -> None:
        """Grid (under everything else drawn later), frame, ticks, their labels and the axis labels."""
        c = self.canvas
        (xt, xs), (yt, ys) = self.ticks()
        x0, y0, x1, y1 = self.box
        if grid:
            g = rgb("0.88")
            for v in self.tx(xt):
                c.line([v, v], [y0, y1], g, 0.8)
            for v in self.ty(yt):
                c.line([x0, x1], [v, v], g, 0.8)
        k = rgb("black")
        c.line([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], k, self.SPINE_PT)
        tl, pad = c.px(self.TICK_PT), c.px(self.TICK_PAD_PT)
        bottom = y1 + tl + pad
        for v, px in zip(xt, self.tx(xt)):
            c.line([px, px], [y1, y1 + tl], k, self.SPINE_PT)
            bb = c.text(px, y1 + tl + pad, tick_label(v, xs), self.TICK_FONT_PT, ha="center", va="top")
            bottom = max(bottom, bb[3])
        left = x0 - tl - pad
        for v, py in zip(yt, self.ty(yt)):
            c.line([x0 - tl, x0], [py, py], k, self.SPINE_PT)
            bb = c.text(x0 - tl - pad, py, tick_label(v, ys), self.TICK_FONT_PT, ha="right", va="center")
            left = min(left, bb[0])
        lp = c.px(self.LABEL_PAD_PT)
        c.text((x0 + x1) / 2, bottom + lp, xlabel, self.LABEL_FONT_PT, ha="center", va="top")
        c.text(left - lp, (y0 + y1) / 2, ylabel, self.LABEL_FONT_PT, ha="right", va="center", vertical=True)

    def margins(self, ylabels: list[str]) -> tuple[float, float]:
        """Room the tick labels and axis labels take left of and below the box (pixels)."""
        c = self.canvas
        tl, pad, lp = c.px(self.TICK_PT), c.px(self.TICK_PAD_PT), c.px(self.LABEL_PAD_PT)
        lh = c.line_height(self.TICK_FONT_PT)
        widest = max(c.text_size(s, self.TICK_FONT_PT)[0] for s in ylabels)
        return tl + pad + widest + lp + c.line_height(self.LABEL_FONT_PT), tl + pad + lh + lp + lh


def legend_size(canvas: Canvas, labels: list[str], size_pt: float, ncols: int = 1) -> tuple[float, float]:
    """Width and height of a legend of ``labels`` in ``ncols`` columns (pixels)."""
    em = canvas.px(size_pt)
    rows = math.ceil(len(labels) / ncols)
    cols = [labels[i * rows:(i + 1) * rows] for i in range(ncols)]
    widths = [2.0 * em + 0.8 * em + max(canvas.text_size(s, size_pt)[0] for s in col) for col in cols if col]
    return sum(widths) + 2.0 * em * (len(widths) - 1) + 0.8 * em, rows * 1.5 * em + 0.4 * em


def legend(canvas: Canvas, entries: list[tuple[str, object, float]], x: float, y: float, size_pt: float, *,
           ncols: int = 1, frame: bool = False) -> tuple:
    """Entries (label, colour, line width) from the top-left corner (x, y), in ``ncols`` columns of
    equal height; ``frame``: on a white, grey-edged box. Returns the legend's box."""
    labels = [e[0] for e in entries]
    w, h = legend_size(canvas, labels, size_pt, ncols)
    em = canvas.px(size_pt)
    if frame:
        s = SUPERSAMPLE
        rb = (x * s, y * s, (x + w) * s, (y + h) * s)
        canvas._blend(rb, "0.8", 1.0, lambda d, dx, dy: d.rounded_rectangle(
            [rb[0] - dx, rb[1] - dy, rb[2] - dx, rb[3] - dy], radius=0.3 * em * s, fill=255))
        canvas._blend(rb, "white", 0.9, lambda d, dx, dy: d.rounded_rectangle(
            [rb[0] - dx + s, rb[1] - dy + s, rb[2] - dx - s, rb[3] - dy - s], radius=0.3 * em * s, fill=255))
    rows = math.ceil(len(entries) / ncols)
    cx = x + 0.4 * em
    for col in range(ncols):
        part = entries[col * rows:(col + 1) * rows]
        if not part:
            break
        for k, (label, color, lw) in enumerate(part):
            cy = y + 0.2 * em + (k + 0.5) * 1.5 * em
            canvas.line([cx, cx + 2.0 * em], [cy, cy], color, lw)
            canvas.text(cx + 2.8 * em, cy, label, size_pt, ha="left", va="center")
        cx += 2.8 * em + max(canvas.text_size(e[0], size_pt)[0] for e in part) + 2.0 * em
    canvas.items.append(Item("legend", None, (0, 0, 0), (ncols, len(entries)), (x, y, x + w, y + h)))
    return (x, y, x + w, y + h)
