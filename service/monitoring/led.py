"""Camera-to-camera skew from a blinking LED seen by several cameras.

Each camera has a configured image region where the LED appears. The mean intensity there over
the frames of an episode is a square wave; its on/off transitions, located between frames by
linear interpolation of the intensity across the on/off midpoint, are matched across cameras
(same direction, nearest in time), and a camera's skew is the median of its transition times
minus the reference camera's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.monitoring.types import Metric, make_metric

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True, kw_only=True)
class LedRegion:
    """A region ``(x, y, width, height)`` in px of one camera's image where the LED blinks."""

    x: int
    y: int
    width: int
    height: int

    def __post_init__(self) -> None:
        if self.x < 0 or self.y < 0 or self.width < 1 or self.height < 1:
            raise ValueError("an LED region needs x, y >= 0 and a positive width and height")


def led_intensity(image: NDArray[np.generic], region: LedRegion) -> float:
    """Mean intensity (all channels) of ``region`` in ``image``; raises ValueError if outside."""
    img = np.asarray(image)
    h, w = img.shape[:2]
    if region.x + region.width > w or region.y + region.height > h:
        raise ValueError(
            f"LED region {region} leaves the {w}x{h} image; fix the camera's led region"
        )
    patch = img[region.y : region.y + region.height, region.x : region.x + region.width]
    return float(np.mean(patch, dtype=np.float64))


def led_transitions(times_s: ArrayLike, intensity: ArrayLike) -> tuple[Array, NDArray[np.int8]]:
    """``(times_s (K,), direction (K,) +1 on / -1 off)`` of the LED's transitions.

    The on and off levels are the 90th and 10th percentiles; a series whose levels differ by
    less than a quarter of its range, or whose range is tiny, has no transitions.
    """
    t = np.asarray(times_s, dtype=np.float64).reshape(-1)
    y = np.asarray(intensity, dtype=np.float64).reshape(-1)
    if t.shape != y.shape:
        raise ValueError("times and intensities must have the same length")
    order = np.argsort(t)
    t, y = t[order], y[order]
    if t.size < 3:
        return np.zeros(0), np.zeros(0, np.int8)
    lo, hi = np.percentile(y, [10, 90])
    if hi - lo < max(1e-6, 0.25 * float(np.ptp(y))) or hi - lo < 5.0:
        return np.zeros(0), np.zeros(0, np.int8)
    mid = 0.5 * (lo + hi)
    above = y > mid
    idx = np.nonzero(above[1:] != above[:-1])[0]  # crossing between idx and idx + 1
    frac = (mid - y[idx]) / (y[idx + 1] - y[idx])
    tt = t[idx] + np.clip(frac, 0.0, 1.0) * (t[idx + 1] - t[idx])
    direction = np.where(above[idx + 1], 1, -1).astype(np.int8)
    return tt, direction


def temporal_skews(
    series: Mapping[str, tuple[ArrayLike, ArrayLike]],
    *,
    reference_camera: str,
    threshold_ms: float | None = None,
    max_match_s: float | None = None,
) -> list[Metric]:
    """``temporal_skew_ms`` of every camera against ``reference_camera``.

    ``series``: per camera id, ``(timestamps_s (N,), led_intensity (N,))``. A positive skew means
    the camera stamps the same LED event later than the reference. Transitions match when they
    have the same direction and lie within ``max_match_s`` (default: a quarter of the reference's
    shortest interval between transitions). Cameras with no matched transition get None with
    ``detail.reason = "no_matched_transitions"``.
    """
    if reference_camera not in series:
        raise ValueError(f"reference camera {reference_camera!r} has no LED series")
    t_ref, d_ref = led_transitions(*series[reference_camera])
    gap = float(np.min(np.diff(t_ref))) if t_ref.size > 1 else np.inf
    tol = max_match_s if max_match_s is not None else 0.25 * gap
    out: list[Metric] = []
    for cam in sorted(series):
        t_c, d_c = led_transitions(*series[cam])
        deltas: list[float] = []
        for tc, dc in zip(t_c, d_c, strict=True):
            same = np.nonzero(d_ref == dc)[0]
            if same.size == 0:
                continue
            j = same[int(np.argmin(np.abs(t_ref[same] - tc)))]
            if abs(t_ref[j] - tc) <= tol:
                deltas.append(float(tc - t_ref[j]))
        if not deltas:
            out.append(
                make_metric(
                    "temporal_skew_ms",
                    cam,
                    None,
                    threshold_ms,
                    0,
                    {
                        "reason": "no_matched_transitions",
                        "reference_camera": reference_camera,
                        "transitions": int(t_c.size),
                    },
                )
            )
            continue
        d = np.asarray(deltas)
        out.append(
            make_metric(
                "temporal_skew_ms",
                cam,
                1000.0 * float(np.median(d)),
                threshold_ms,
                int(d.size),
                {
                    "reference_camera": reference_camera,
                    "spread_ms": round(1000.0 * float(np.std(d)), 4),
                },
            )
        )
    return out


def skews_by_camera(metrics: Sequence[Metric]) -> dict[str, float | None]:
    """``{camera_id: skew_ms}`` from the metrics of :func:`temporal_skews`."""
    return {m.camera_id: m.value for m in metrics if m.camera_id is not None}
