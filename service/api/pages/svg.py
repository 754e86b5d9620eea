"""Drift time series as inline SVG (no JavaScript, no chart library): values, threshold, flags.

The x axis is the episode order (oldest left), so that a rig idle for a week does not squash
the plot; each point's tooltip names its episode, value and version. The threshold is a dashed
line (and its negative for a signed metric such as a clock offset); flagged points are red; a dotted vertical line marks where a new calibration version begins.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from html import escape


@dataclass(frozen=True, slots=True, kw_only=True)
class DriftSample:
    value: float
    flagged: bool
    label: str  # the tooltip: episode, value, version
    version: int | None = None  # the calibration version the episode was pinned to


def _fmt(v: float) -> str:
    return f"{v:.3g}"


def drift_plot(
    samples: Sequence[DriftSample],
    *,
    threshold: float | None,
    unit: str,
    title: str,
    width_px: int = 380,
    height_px: int = 150,
) -> str:
    """An ``<svg>`` element: the series as a polyline, the threshold as a dashed line."""
    pad_l, pad_r, pad_t, pad_b = 44.0, 8.0, 18.0, 18.0
    plot_w = width_px - pad_l - pad_r
    plot_h = height_px - pad_t - pad_b
    values = [s.value for s in samples if math.isfinite(s.value)]
    thr = abs(threshold) if threshold is not None and math.isfinite(threshold) else None
    signed = any(v < 0 for v in values)
    hi = max([*values, thr or 0.0, 1e-9])
    lo = min([*values, -(thr or 0.0) if signed else 0.0, 0.0])
    span = (hi - lo) * 1.15 or 1.0
    top = lo + span

    def y_px(v: float) -> float:
        return pad_t + plot_h * (top - v) / span

    n = len(samples)

    def x_px(i: int) -> float:
        return pad_l + (plot_w * (i / (n - 1)) if n > 1 else plot_w / 2)

    parts = [
        f'<svg class="drift-plot" xmlns="http://www.w3.org/2000/svg" width="{width_px}" '
        f'height="{height_px}" viewBox="0 0 {width_px} {height_px}" role="img" '
        f'aria-label="{escape(title)}">',
        f"<title>{escape(title)}</title>",
        f'<text class="plot-title" x="{pad_l}" y="12">{escape(title)} ({escape(unit)})</text>',
        f'<rect class="plot-area" x="{pad_l}" y="{pad_t}" width="{plot_w}" height="{plot_h}"/>',
        f'<text class="axis" x="{pad_l - 4}" y="{y_px(top) + 10:.1f}" '
        f'text-anchor="end">{_fmt(top)}</text>',
        f'<text class="axis" x="{pad_l - 4}" y="{y_px(lo):.1f}" text-anchor="end">{_fmt(lo)}</text>',
    ]
    if thr is not None:
        for t in (thr, -thr) if signed else (thr,):
            yy = y_px(t)
            parts.append(
                f'<line class="threshold" data-threshold="{t:g}" x1="{pad_l}" y1="{yy:.1f}" '
                f'x2="{pad_l + plot_w}" y2="{yy:.1f}"/>'
                f'<text class="threshold-label" x="{pad_l + plot_w - 2}" y="{yy - 3:.1f}" '
                f'text-anchor="end">{_fmt(t)}</text>'
            )
    for i in range(1, n):
        # a new calibration version starts here: a vertical marker named after it
        v = samples[i].version
        if v is not None and v != samples[i - 1].version:
            xx = (x_px(i - 1) + x_px(i)) / 2
            parts.append(
                f'<line class="version-change" data-version="{v}" x1="{xx:.1f}" y1="{pad_t}" '
                f'x2="{xx:.1f}" y2="{pad_t + plot_h}"/>'
                f'<text class="axis" x="{xx + 2:.1f}" y="{pad_t + 9}">v{v}</text>'
            )
    pts = [(x_px(i), y_px(s.value), s) for i, s in enumerate(samples) if math.isfinite(s.value)]
    if len(pts) > 1:
        coords = " ".join(f"{x:.1f},{y:.1f}" for x, y, _ in pts)
        parts.append(f'<polyline class="series" points="{coords}"/>')
    for x, y, s in pts:
        cls = "point flagged" if s.flagged else "point"
        parts.append(
            f'<circle class="{cls}" cx="{x:.1f}" cy="{y:.1f}" r="3">'
            f"<title>{escape(s.label)}</title></circle>"
        )
    if not pts:
        parts.append(
            f'<text class="axis" x="{pad_l + plot_w / 2}" y="{pad_t + plot_h / 2}" '
            'text-anchor="middle">no values yet</text>'
        )
    parts.append("</svg>")
    return "".join(parts)
