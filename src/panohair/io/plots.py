"""Small line plots as PNG (loss curves), drawn with Pillow so no plotting library is needed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from panohair.io.atomic import atomic_path

_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
            (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


def line_plot(path: Path, series: dict[str, tuple[list[float], list[float]]], title: str = "",
              log_y: bool = True, size: tuple[int, int] = (900, 520)) -> Path:
    """Write a PNG with one line per series {name: (x, y)}; log-scaled y by default.

    Non-finite and (with log_y) non-positive values are skipped. Written atomically.
    """
    w, h = size
    left, right, top, bottom = 70, 190, 36, 46
    img = Image.new("RGB", size, "white")
    d = ImageDraw.Draw(img)
    clean = {}
    for name, (x, y) in series.items():
        x, y = np.asarray(x, float), np.asarray(y, float)
        ok = np.isfinite(x) & np.isfinite(y) & ((y > 0) if log_y else True)
        if ok.any():
            clean[name] = (x[ok], np.log10(y[ok]) if log_y else y[ok])
    d.text((left, 10), title, fill="black")
    if clean:
        xs = np.concatenate([v[0] for v in clean.values()])
        ys = np.concatenate([v[1] for v in clean.values()])
        x0, x1 = xs.min(), max(xs.max(), xs.min() + 1)
        y0, y1 = ys.min(), max(ys.max(), ys.min() + 1e-6)

        def to_px(x, y):
            return (left + (x - x0) / (x1 - x0) * (w - left - right),
                    h - bottom - (y - y0) / (y1 - y0) * (h - top - bottom))

        d.rectangle([left, top, w - right, h - bottom], outline=(120, 120, 120))
        for k in range(5):  # y ticks
            yv = y0 + (y1 - y0) * k / 4
            _, py = to_px(x0, yv)
            label = f"{10 ** yv:.3g}" if log_y else f"{yv:.3g}"
            d.line([left - 4, py, left, py], fill="black")
            d.text((4, py - 6), label, fill="black")
        for k in range(5):  # x ticks
            xv = x0 + (x1 - x0) * k / 4
            px, _ = to_px(xv, y0)
            d.line([px, h - bottom, px, h - bottom + 4], fill="black")
            d.text((px - 12, h - bottom + 8), f"{xv:.0f}", fill="black")
        for i, (name, (x, y)) in enumerate(clean.items()):
            colour = _COLOURS[i % len(_COLOURS)]
            pts = [to_px(a, b) for a, b in zip(x, y)]
            if len(pts) > 1:
                d.line(pts, fill=colour, width=2)
            else:
                d.ellipse([pts[0][0] - 2, pts[0][1] - 2, pts[0][0] + 2, pts[0][1] + 2], fill=colour)
            d.line([w - right + 12, top + 10 + 18 * i, w - right + 32, top + 10 + 18 * i], fill=colour, width=3)
            d.text((w - right + 38, top + 4 + 18 * i), name, fill="black")
    with atomic_path(Path(path)) as tmp:
        img.save(tmp, format="PNG")
    return Path(path)
