"""Line charts as standalone inline SVG, for the batch reports (matplotlib is not a dependency).

One function, :func:`line_chart`: a list of :class:`Series` (x and y values of equal
length) on shared linear axes with "nice" ticks, a title, axis labels and a legend. An
XY trajectory is a series whose x values are the X axis' positions.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from html import escape
from typing import Sequence

# Distinguishable on white and for the common colour-vision deficiencies (Okabe–Ito).
_CLIP_IDS = itertools.count(1)  # unique clip-path ids when several charts share a page

PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000")


@dataclass(frozen=True)
class Series:
    name: str
    x: Sequence[float]
    y: Sequence[float]
    color: str | None = None
    dashed: bool = False


def nice_ticks(low: float, high: float, target: int = 6) -> list[float]:
    """Round tick values covering [low, high]: steps of 1, 2 or 5 times a power of ten."""
    if not (math.isfinite(low) and math.isfinite(high)):
        raise ValueError(f"nice_ticks: the range must be finite, got [{low!r}, {high!r}]")
    if high <= low:
        return [low]
    raw = (high - low) / max(target - 1, 1)
    power = 10.0 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1, 2, 5, 10) if m * power >= raw)
    first = math.ceil(low / step - 1e-9)
    ticks = []
    k = first
    while k * step <= high + step * 1e-9:
        ticks.append(round(k * step, 12))
        k += 1
    return ticks


def _format_tick(value: float, step: float) -> str:
    if value == 0:
        return "0"
    if abs(value) >= 1e5 or abs(value) < 1e-3:
        return f"{value:.2g}"
    decimals = max(0, -math.floor(math.log10(step))) if step > 0 else 0
    return f"{value:.{min(decimals, 6)}f}"


def _finite_range(values: list[float]) -> tuple[float, float]:
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return 0.0, 1.0
    low, high = min(finite), max(finite)
    if high == low:  # a flat line still needs a visible band around it
        pad = abs(low) * 0.05 or 1.0
        return low - pad, high + pad
    pad = (high - low) * 0.02  # keep lines at the extremes off the frame
    return low - pad, high + pad


def line_chart(series: Sequence[Series], *, title: str, x_label: str, y_label: str, width: int = 760,
               height: int = 280, y_range: tuple[float, float] | None = None, equal_aspect: bool = False) -> str:
    """An ``<svg>`` element plotting every series; non-finite points break the line.

    ``y_range`` fixes the vertical axis (points outside are clipped); ``equal_aspect``
    gives both axes the same scale (XY trajectories).
    """
    if not series:
        raise ValueError("line_chart: at least one series is required")
    for s in series:
        if len(s.x) != len(s.y):
            raise ValueError(f"line_chart: series {s.name!r} has {len(s.x)} x values and {len(s.y)} y values")
    left, right, top, bottom = 70, 16, 30, 46
    legend_rows = math.ceil(len(series) / 4)
    bottom += 16 * legend_rows
    plot_w, plot_h = width - left - right, height - top - bottom
    x_low, x_high = _finite_range([float(v) for s in series for v in s.x])
    y_low, y_high = y_range if y_range is not None else _finite_range([float(v) for s in series for v in s.y])
    if equal_aspect:
        # Widen the narrower span so one unit is as long on both axes.
        per_px = max((x_high - x_low) / plot_w, (y_high - y_low) / plot_h)
        x_mid, y_mid = (x_low + x_high) / 2, (y_low + y_high) / 2
        x_low, x_high = x_mid - per_px * plot_w / 2, x_mid + per_px * plot_w / 2
        y_low, y_high = y_mid - per_px * plot_h / 2, y_mid + per_px * plot_h / 2

    def px(x: float) -> float:
        return left + (x - x_low) / (x_high - x_low) * plot_w

    def py(y: float) -> float:
        return top + (y_high - y) / (y_high - y_low) * plot_h

    clip = f"plot-clip-{next(_CLIP_IDS)}"
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
             f'viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="11">',
             f"<title>{escape(title)}</title>",
             f'<text x="{left}" y="18" font-size="13" font-weight="bold">{escape(title)}</text>',
             f'<clipPath id="{clip}"><rect x="{left}" y="{top}" width="{plot_w}" height="{plot_h}"/></clipPath>',
             f'<rect x="{left}" y="{top}" width="{plot_w}" height="{plot_h}" fill="none" stroke="#888"/>']
    for ticks, horizontal in ((nice_ticks(x_low, x_high), True), (nice_ticks(y_low, y_high, 7), False)):
        step = ticks[1] - ticks[0] if len(ticks) > 1 else 0.0
        for t in ticks:
            label = escape(_format_tick(t, step))
            if horizontal:
                x = px(t)
                parts.append(f'<line x1="{x:.1f}" y1="{top}" x2="{x:.1f}" y2="{top + plot_h}" stroke="#eee"/>')
                parts.append(f'<text x="{x:.1f}" y="{top + plot_h + 14}" text-anchor="middle">{label}</text>')
            else:
                y = py(t)
                parts.append(f'<line x1="{left}" y1="{y:.1f}" x2="{left + plot_w}" y2="{y:.1f}" stroke="#eee"/>')
                parts.append(f'<text x="{left - 6}" y="{y + 4:.1f}" text-anchor="end">{label}</text>')
    parts.append(f'<text x="{left + plot_w / 2:.1f}" y="{top + plot_h + 30}" text-anchor="middle">'
                 f"{escape(x_label)}</text>")
    parts.append(f'<text transform="translate(14 {top + plot_h / 2:.1f}) rotate(-90)" text-anchor="middle">'
                 f"{escape(y_label)}</text>")
    for index, s in enumerate(series):
        color = s.color or PALETTE[index % len(PALETTE)]
        dash = ' stroke-dasharray="5 3"' if s.dashed else ""
        for run in _finite_runs(s.x, s.y):
            points = " ".join(f"{px(x):.2f},{py(y):.2f}" for x, y in run)
            parts.append(f'<polyline clip-path="url(#{clip})" fill="none" stroke="{color}" '
                         f'stroke-width="1.2"{dash} points="{points}"/>')
        row, col = divmod(index, 4)
        lx, ly = left + col * (plot_w / 4), top + plot_h + 44 + row * 16
        parts.append(f'<line x1="{lx:.1f}" y1="{ly - 4}" x2="{lx + 18:.1f}" y2="{ly - 4}" stroke="{color}" '
                     f'stroke-width="2"{dash}/>')
        parts.append(f'<text x="{lx + 22:.1f}" y="{ly}">{escape(s.name)}</text>')
    parts.append("</svg>")
    return "\n".join(parts)


def _finite_runs(xs: Sequence[float], ys: Sequence[float]) -> list[list[tuple[float, float]]]:
    """The series split at non-finite points (a gap in the line, not a jump to zero)."""
    runs: list[list[tuple[float, float]]] = [[]]
    for x, y in zip(xs, ys):
        x, y = float(x), float(y)
        if math.isfinite(x) and math.isfinite(y):
            runs[-1].append((x, y))
        elif runs[-1]:
            runs.append([])
    return [run for run in runs if len(run) > 0]
