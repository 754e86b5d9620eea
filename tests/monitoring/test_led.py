"""Camera-to-camera skew from a blinking LED in rendered frames.

service.sim renders no LED, so each rendered frame gets one composited: a 12x12 px emitter in
the configured region whose brightness is the fraction of the frame's exposure during which the
LED was on (the exposure integral a sensor takes), under the rendered sensor noise.
"""

from __future__ import annotations

import numpy as np
import pytest
from monitoring_rig import FIXED_MODEL, T_BASE_FIXED, scene

from service.monitoring import LedRegion, led_intensity, led_transitions, temporal_skews
from service.sim.perturb import ClockOffset
from service.sim.render import render_frame
from service.sim.scene import SimCamera

FPS = 30.0
EXPOSURE_S = 0.02
REGION = LedRegion(x=20, y=20, width=12, height=12)
SKEWS_MS = {"led-a": 0.0, "led-b": 8.0, "led-c": 25.0}


def _blinks(seed: int, duration_s: float) -> np.ndarray:
    """Switching times of the LED: irregular intervals of 0.15-0.35 s (on, off, on, ...)."""
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.uniform(0.15, 0.35, size=int(duration_s / 0.15) + 2))


def _on_fraction(switch_s: np.ndarray, t0: float, t1: float) -> float:
    """Fraction of [t0, t1] the LED is on (off before switch_s[0], toggling at each switch)."""
    edges = np.concatenate([[t0], switch_s[(switch_s > t0) & (switch_s < t1)], [t1]])
    state0 = int(np.searchsorted(switch_s, t0, side="right")) % 2  # 1: on at t0
    on = sum((edges[i + 1] - edges[i]) for i in range(len(edges) - 1) if (state0 + i) % 2 == 1)
    return float(on / (t1 - t0))


def _series(duration_s: float, seed: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    cams = [
        SimCamera(camera_id=c, model=FIXED_MODEL, parent="base", T_parent_camera=T_BASE_FIXED)
        for c in SKEWS_MS
    ]
    # A camera that stamps events late by s runs a clock offset of -s (stamp = t + s).
    clocks = [
        ClockOffset(camera_id=c, start_s=-1.0, offset_s=-s / 1000.0) for c, s in SKEWS_MS.items()
    ]
    sc = scene(clocks, extra_cameras=cams)
    switches = _blinks(seed, duration_s)
    rng = np.random.default_rng(seed)
    out = {}
    for k, cam in enumerate(SKEWS_MS):
        phase = rng.uniform(0, 1 / FPS)  # the cameras are not triggered together
        stamps, values = [], []
        for t in np.arange(phase + 0.1 * k, duration_s, 1 / FPS):
            img = render_frame(sc, cam, np.eye(4), float(t), rng).copy()
            f = _on_fraction(switches, float(t), float(t) + EXPOSURE_S)
            patch = img[REGION.y : REGION.y + REGION.height, REGION.x : REGION.x + REGION.width]
            lit = 30.0 + 200.0 * f + (patch.astype(float) - patch.mean())
            img[REGION.y : REGION.y + REGION.height, REGION.x : REGION.x + REGION.width] = np.clip(
                lit, 0, 255
            ).astype(np.uint8)
            stamps.append(sc.camera_timestamp(cam, float(t)))
            values.append(led_intensity(img, REGION))
        out[cam] = (np.array(stamps), np.array(values))
    return out


def test_three_cameras_with_skews_0_8_25_ms_within_a_quarter_frame() -> None:
    series = _series(duration_s=2.0, seed=3)
    metrics = temporal_skews(
        series, reference_camera="led-a", threshold_ms=5.0, exposure_s=EXPOSURE_S
    )
    got = {m.camera_id: m for m in metrics}
    for cam, skew_ms in SKEWS_MS.items():
        assert got[cam].value == pytest.approx(skew_ms, abs=1000.0 / FPS / 4), cam
        assert got[cam].n_samples >= 5
    assert got["led-a"].value == 0.0 and not got["led-a"].flagged
    assert got["led-c"].flagged


def test_no_blinks_no_transitions() -> None:
    t = np.arange(0, 1, 1 / FPS)
    assert (
        led_transitions(t, np.full(t.size, 128.0) + np.random.default_rng(0).normal(0, 2, t.size))[
            0
        ].size
        == 0
    )
    metrics = temporal_skews(
        {"a": (t, (t % 0.5 > 0.25) * 200.0), "b": (t, np.full(t.size, 40.0))}, reference_camera="a"
    )
    b = next(m for m in metrics if m.camera_id == "b")
    assert b.value is None and b.detail["reason"] == "no_matched_transitions"


def test_led_region_outside_the_image_says_so() -> None:
    with pytest.raises(ValueError, match="leaves the 640x480 image"):
        led_intensity(np.zeros((480, 640), np.uint8), LedRegion(x=630, y=0, width=20, height=5))
