"""Camera-to-camera skew from a blinking LED seen by several cameras.

Each camera has a configured image region where the LED appears. The mean intensity there over
the frames of an episode is a square wave; its on/off transitions, placed within a frame by
the fraction of the exposure the LED was lit, are matched across cameras
(same direction, nearest in time), and a camera's skew is the time shift most of the matched
pairs agree on.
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


def led_transitions(
    times_s: ArrayLike, intensity: ArrayLike, *, exposure_s: float = 0.0
) -> tuple[Array, NDArray[np.int8]]:
    """``(times_s (K,), direction (K,) +1 on / -1 off)`` of the LED's transitions."""
    t, _, d = led_transition_intervals(times_s, intensity, exposure_s=exposure_s)
    return t, d


def led_transition_intervals(
    times_s: ArrayLike, intensity: ArrayLike, *, exposure_s: float = 0.0
) -> tuple[Array, Array, NDArray[np.int8]]:
    """``(times_s (K,), half_width_s (K,), direction (K,))``: each transition and how far from
    that time it may lie (0 when an exposure caught it, half the gap otherwise).

    Frame ``i`` integrates the LED over ``[t_i, t_i + exposure_s]``. Its on-fraction ``f`` (the
    intensity scaled between the off and on levels, the 10th and 90th percentiles) places a
    switch that falls inside an exposure exactly: ``t_i + exposure_s * (1 - f)`` for an on
    switch. A switch between two exposures is put in the middle of the gap. A series whose
    levels differ by less than 5 grey levels or a quarter of its range has no transitions.
    """
    t = np.asarray(times_s, dtype=np.float64).reshape(-1)
    y = np.asarray(intensity, dtype=np.float64).reshape(-1)
    if t.shape != y.shape:
        raise ValueError("times and intensities must have the same length")
    if not exposure_s >= 0:
        raise ValueError("exposure_s must be >= 0")
    order = np.argsort(t)
    t, y = t[order], y[order]
    none = (np.zeros(0), np.zeros(0), np.zeros(0, np.int8))
    if t.size < 3:
        return none
    lo, hi = np.percentile(y, [10, 90])
    if hi - lo < max(5.0, 0.25 * float(np.ptp(y))):
        return none
    f = np.clip((y - lo) / (hi - lo), 0.0, 1.0)  # (N,) on-fraction of each exposure
    above = f > 0.5
    idx = np.nonzero(above[1:] != above[:-1])[0]  # the switch lies between idx and idx + 1
    direction = np.where(above[idx + 1], 1, -1).astype(np.int8)
    lit_before = np.where(direction > 0, f[idx], 1.0 - f[idx])  # on-fraction after the switch
    lit_after = np.where(direction > 0, f[idx + 1], 1.0 - f[idx + 1])
    partial = 0.1
    caught_before, caught_after = lit_before > partial, lit_after < 1.0 - partial
    gap_lo = np.minimum(t[idx] + exposure_s, t[idx + 1])
    tt = np.where(
        caught_before,
        t[idx] + exposure_s * (1.0 - lit_before),
        np.where(
            caught_after,
            t[idx + 1] + exposure_s * (1.0 - lit_after),
            0.5 * (gap_lo + t[idx + 1]),
        ),
    )
    half = np.where(caught_before | caught_after, 0.0, 0.5 * (t[idx + 1] - gap_lo))
    return tt, half, direction


def _consensus(lo: Array, hi: Array) -> float:
    """The middle of the region covered by the most intervals ``[lo_i, hi_i]``."""
    pts = np.concatenate([lo, hi])
    kind = np.concatenate([np.ones(lo.size), -np.ones(hi.size)])  # opening before closing
    order = np.lexsort((-kind, pts))
    depth = np.cumsum(kind[order])
    best = int(np.max(depth))
    starts = np.nonzero(depth == best)[0]
    # the deepest region runs from an opening at order[k] to the next closing point
    widths = pts[order][np.minimum(starts + 1, pts.size - 1)] - pts[order][starts]
    k = starts[int(np.argmax(widths))]
    return float(0.5 * (pts[order][k] + pts[order][min(k + 1, pts.size - 1)]))


def temporal_skews(
    series: Mapping[str, tuple[ArrayLike, ArrayLike]],
    *,
    reference_camera: str,
    threshold_ms: float | None = None,
    max_match_s: float | None = None,
    exposure_s: float = 0.0,
    noise_s: float = 0.001,
) -> list[Metric]:
    """``temporal_skew_ms`` of every camera against ``reference_camera``.

    ``series``: per camera id, ``(timestamps_s (N,), led_intensity (N,))``. A positive skew means
    the camera stamps the same LED event later than the reference; stamps mark the start of an
    exposure of ``exposure_s`` (see :func:`led_transitions`). Transitions match when they
    have the same direction and lie within ``max_match_s`` (default: a quarter of the reference's
    shortest interval between transitions). Each matched pair bounds the skew to an interval
    (the two transitions' uncertainties plus ``noise_s``); the skew is the middle of the range
    most pairs agree on, so transitions caught inside an exposure pin it and those that fell
    between exposures narrow it down. Cameras with no matched transition get None with
    ``detail.reason = "no_matched_transitions"``.
    """
    if reference_camera not in series:
        raise ValueError(f"reference camera {reference_camera!r} has no LED series")
    t_ref, h_ref, d_ref = led_transition_intervals(*series[reference_camera], exposure_s=exposure_s)
    gap = float(np.min(np.diff(t_ref))) if t_ref.size > 1 else np.inf
    tol = max_match_s if max_match_s is not None else 0.25 * gap
    out: list[Metric] = []
    for cam in sorted(series):
        t_c, h_c, d_c = led_transition_intervals(*series[cam], exposure_s=exposure_s)
        lo: list[float] = []
        hi: list[float] = []
        for tc, hc, dc in zip(t_c, h_c, d_c, strict=True):
            same = np.nonzero(d_ref == dc)[0]
            if same.size == 0:
                continue
            j = same[int(np.argmin(np.abs(t_ref[same] - tc)))]
            if abs(t_ref[j] - tc) <= tol:
                w = hc + h_ref[j] + noise_s
                lo.append(float(tc - t_ref[j] - w))
                hi.append(float(tc - t_ref[j] + w))
        if not lo:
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
        skew = _consensus(np.asarray(lo), np.asarray(hi))
        agree = int(np.sum((np.asarray(lo) <= skew) & (skew <= np.asarray(hi))))
        out.append(
            make_metric(
                "temporal_skew_ms",
                cam,
                1000.0 * skew,
                threshold_ms,
                len(lo),
                {"reference_camera": reference_camera, "transitions_agreeing": agree},
            )
        )
    return out


def skews_by_camera(metrics: Sequence[Metric]) -> dict[str, float | None]:
    """``{camera_id: skew_ms}`` from the metrics of :func:`temporal_skews`."""
    return {m.camera_id: m.value for m in metrics if m.camera_id is not None}
