"""The ingest pipeline in-process: restart re-queues, image kinds, image retention, the
recalibration hook, and the LED skew metric from composited blinks."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from ingest_rig import (
    RIG,
    TIME_BASE_S,
    auth,
    calibration_body,
    ee_pose,
    multipart,
    scene,
    settings,
)

from service.daemon import Daemon, build
from service.sim import bump_camera, render_frame

T0 = TIME_BASE_S


def _build(tmp_path: Path, clock: Any, **kw: Any) -> Daemon:
    return build(settings(tmp_path, **kw.pop("ingest", {})), clock=clock)


def _import(http: TestClient) -> None:
    r = http.post(
        f"/v1/rigs/{RIG}/calibrations?activate=true", json=calibration_body(), headers=auth("admin")
    )
    assert r.status_code == 201, r.text


def _start(http: TestClient, eid: str, t0: float) -> None:
    r = http.post(
        f"/v1/rigs/{RIG}/episodes",
        json={"episode_id": eid, "started_at": t0},
        headers=auth("ingest"),
    )
    assert r.status_code == 201, r.text


def _end(http: TestClient, eid: str, t1: float) -> None:
    r = http.post(
        f"/v1/rigs/{RIG}/episodes/{eid}/end", json={"ended_at": t1}, headers=auth("ingest")
    )
    assert r.status_code == 202, r.text


def _frame(http: TestClient, cam: str, t: float, data: bytes, eid: str | None = None) -> str:
    meta: dict[str, Any] = {"camera_id": cam, "timestamp": t}
    if eid:
        meta["episode_id"] = eid
    r = http.post(f"/v1/rigs/{RIG}/frames", headers=auth("ingest"), **multipart(meta, data))
    assert r.status_code == 202, r.text
    return str(r.json()["status"])


def _png(img: np.ndarray, ext: str = ".png") -> bytes:
    ok, buf = cv2.imencode(ext, img)
    assert ok
    return bytes(buf.tobytes())


def _render(t_sim: float, seed: int, cam: str = "fixed", sc: Any = None) -> np.ndarray:
    return render_frame(sc or scene(), cam, ee_pose(t_sim), t_sim, np.random.default_rng(seed))


def test_frames_queued_before_a_stop_are_analysed_after_the_restart(
    tmp_path: Path, clock: Any
) -> None:
    a = _build(tmp_path, clock)
    http = TestClient(a.app, raise_server_exceptions=False)  # no lifespan: nothing detected
    _import(http)
    _start(http, "ep-r", T0)
    for k in range(4):
        assert _frame(http, "fixed", T0 + 0.2 * k, _png(_render(0.2 * k, k)), "ep-r") == "queued"
    _end(http, "ep-r", T0 + 1.0)
    a.close()
    # an orphan file (a crash between the spool write and the row) is swept at start
    orphan = tmp_path / "spool" / RIG / "fixed" / "orphan.png"
    orphan.write_bytes(b"x")
    b = _build(tmp_path, clock)
    try:
        with TestClient(b.app, raise_server_exceptions=False) as http_b:
            assert b.pipeline is not None and b.pipeline.drain(60)
            ep = http_b.get(f"/v1/rigs/{RIG}/episodes/ep-r", headers=auth("read")).json()
        assert ep["status"] == "ok", ep
        n = {m["kind"]: m["n_samples"] for m in ep["metrics"]}
        assert n["fixed_tag_drift_mm"] == 4
        assert not orphan.exists()
        # a clean episode's images are gone from the spool
        assert not list((tmp_path / "spool").rglob("*.png"))
    finally:
        b.close()


def test_every_image_kind_is_decoded_to_gray_and_detected(tmp_path: Path, clock: Any) -> None:
    g = _render(0.0, 1)
    kinds = {
        "png16_gray": (g.astype(np.uint16) << 4, ".png"),  # 12-bit data in 16 bits
        "png8_bgr": (cv2.cvtColor(g, cv2.COLOR_GRAY2BGR), ".png"),
        "png16_bgra": (cv2.cvtColor(g, cv2.COLOR_GRAY2BGRA).astype(np.uint16) * 257, ".png"),
        "jpeg_gray": (g, ".jpg"),
        "jpeg_bgr": (cv2.cvtColor(g, cv2.COLOR_GRAY2BGR), ".jpg"),
    }
    d = _build(tmp_path, clock)
    try:
        with TestClient(d.app, raise_server_exceptions=False) as http:
            _import(http)
            for k, (img, ext) in enumerate(kinds.values()):
                assert _frame(http, "fixed", T0 + k, _png(img, ext)) == "queued"
            assert d.pipeline is not None and d.pipeline.drain(60)
        with d.db.read() as uow:
            frames = [uow.frames.by_uid(RIG, u) for u in _uids(d)]
        assert len(frames) == len(kinds)
        for name, f in zip(
            kinds, sorted(frames, key=lambda f: f.timestamp if f else 0), strict=True
        ):
            assert f is not None and f.status == "processed", name
            dets = _detections(d, f.pk)
            assert sorted(t["id"] for t in dets) == [0, 1, 2, 3], name
            # no reference and no nominal place yet: the whole frame was searched
            assert not any(t["from_roi"] for t in dets)
    finally:
        d.close()


def _uids(d: Daemon) -> list[str]:
    from sqlalchemy import select

    from service.storage.tables import Frame

    with d.db.read() as uow:
        return list(uow.session.scalars(select(Frame.frame_uid)))


def _detections(d: Daemon, frame_pk: int) -> list[dict[str, Any]]:
    from sqlalchemy import select

    from service.storage.tables import Detection

    with d.db.read() as uow:
        data = uow.session.scalars(select(Detection.data).where(Detection.frame_id == frame_pk))
        (one,) = list(data)
    return list(one["tags"])


def test_flagged_episode_images_are_kept_then_expire(tmp_path: Path, clock: Any) -> None:
    d = _build(tmp_path, clock, ingest={"image_retention_days": 2, "retention_days": 5})
    try:
        with TestClient(d.app, raise_server_exceptions=False) as http:
            _import(http)
            _start(http, "ep-clean", T0)
            for k in range(3):
                _frame(http, "fixed", T0 + 0.2 * k, _png(_render(0.2 * k, k)), "ep-clean")
            _end(http, "ep-clean", T0 + 1)
            assert d.pipeline is not None and d.pipeline.drain(60)  # references established
            bumped = scene((bump_camera("fixed", 5.0, [0.003, 0.0, 0.0], [0, 0, 0]),))
            _start(http, "ep-bumped", T0 + 10)
            for k in range(3):
                t = 10 + 0.2 * k
                _frame(http, "fixed", T0 + t, _png(_render(t, k, sc=bumped)), "ep-bumped")
            _end(http, "ep-bumped", T0 + 11)
            assert d.pipeline is not None and d.pipeline.drain(60)
            ep = http.get(f"/v1/rigs/{RIG}/episodes/ep-bumped", headers=auth("read")).json()
            assert ep["status"] == "flagged" and ep["flagged"]
            # once ep-clean established the references, frames are searched where they put tags
            with d.db.read() as uow:
                bumped_ep = uow.frames.episode(RIG, "ep-bumped")
                assert bumped_ep is not None
                dets = uow.detections.of_episode(bumped_ep.pk)
            assert all(t["from_roi"] for x in dets for t in x.data["tags"]) and len(dets) == 3
            kept = list((tmp_path / "spool").rglob("*.png"))
            assert len(kept) == 3  # the flagged episode's, for review
            clock.advance(3 * 86400.0)
            out = d.pipeline.analyzer.apply_retention()
            assert out["images"] == 3 and not list((tmp_path / "spool").rglob("*.png"))
            assert out["detections"] == 0
            clock.advance(3 * 86400.0)
            out = d.pipeline.analyzer.apply_retention()
            assert out["detections"] == 6
            # metrics are kept
            r = http.get(f"/v1/rigs/{RIG}/drift?kind=fixed_tag_drift_mm", headers=auth("read"))
            assert [p["flagged"] for p in r.json()["points"]] == [False, True]
    finally:
        d.close()


class _Collector:
    """A recalibration collecting frames of ``fixed`` stamped in [t0, t1]."""

    def __init__(self, t0: float, t1: float) -> None:
        self.t0, self.t1 = t0, t1
        self.offered: list[tuple[str, float, tuple[int, ...]]] = []

    def wants(self, rig_id: str, camera_id: str, timestamp_s: float) -> bool:
        return rig_id == RIG and camera_id == "fixed" and self.t0 <= timestamp_s <= self.t1

    def offer(self, rig_id: str, camera_id: str, timestamp_s: float, image_gray: Any) -> None:
        assert image_gray.dtype == np.uint8 and image_gray.ndim == 2
        self.offered.append((camera_id, timestamp_s, image_gray.shape))


def test_a_collecting_recalibration_gets_every_frame_it_wants_before_sampling(
    tmp_path: Path, clock: Any
) -> None:
    d = _build(tmp_path, clock)
    try:
        assert d.pipeline is not None
        col = _Collector(T0 + 1.0, T0 + 1.1)
        d.pipeline.collectors = col
        http = TestClient(d.app, raise_server_exceptions=False)
        png = _png(_render(0.0, 0, sc=scene()))
        statuses = [_frame(http, "fixed", T0 + 1.0 + 0.04 * k, png) for k in range(4)]
        assert statuses == ["queued", "sampled_out", "sampled_out", "sampled_out"]
        assert [round(t - T0, 2) for _, t, _ in col.offered] == [1.0, 1.04, 1.08]
        assert {s for _, _, s in col.offered} == {(480, 640)}
        _frame(http, "wrist", T0 + 1.0, png)
        assert len(col.offered) == 3
    finally:
        d.close()


def test_led_blinks_give_each_camera_its_skew(tmp_path: Path, clock: Any) -> None:
    """Both cameras see an LED in a configured region; the wrist's clock stamps 25 ms late."""
    region = {"x": 20, "y": 20, "width": 12, "height": 12}
    mon = {
        "sample_hz": 30.0,
        "led_regions": {"fixed": region, "wrist": region},
        "led_reference_camera": "fixed",
        "led_exposure_s": 0.02,
    }
    d = build(settings(tmp_path, monitoring=mon), clock=clock)
    fps, exposure, skew_s = 30.0, 0.02, 0.025
    switches = np.cumsum(np.random.default_rng(3).uniform(0.15, 0.35, size=20))
    try:
        with TestClient(d.app, raise_server_exceptions=False) as http:
            _import(http)
            _start(http, "ep-led", T0)
            sc = scene()
            rng = np.random.default_rng(0)
            for cam, phase, late in (("fixed", 0.004, 0.0), ("wrist", 0.017, skew_s)):
                for t in np.arange(phase, 1.2, 1 / fps):
                    img = render_frame(sc, cam, ee_pose(float(t)), float(t), rng).copy()
                    f = _on_fraction(switches, float(t), float(t) + exposure)
                    y, x = region["y"], region["x"]
                    patch = img[y : y + 12, x : x + 12].astype(float)
                    img[y : y + 12, x : x + 12] = np.clip(
                        30.0 + 200.0 * f + patch - patch.mean(), 0, 255
                    ).astype(np.uint8)
                    _frame(http, cam, T0 + float(t) + late, _png(img), "ep-led")
            _end(http, "ep-led", T0 + 1.2)
            assert d.pipeline is not None and d.pipeline.drain(120)
            ep = http.get(f"/v1/rigs/{RIG}/episodes/ep-led", headers=auth("read")).json()
        skews = {m["camera_id"]: m for m in ep["metrics"] if m["kind"] == "temporal_skew_ms"}
        assert skews["fixed"]["value"] == 0.0
        # within a quarter of the frame period (8.3 ms), as acceptance 3 asks
        assert skews["wrist"]["value"] == pytest.approx(25.0, abs=1000 / fps / 4)
        assert skews["wrist"]["flagged"]
    finally:
        d.close()


def _on_fraction(switch_s: np.ndarray, t0: float, t1: float) -> float:
    """Fraction of [t0, t1] the LED is on (off before switch_s[0], toggling at each switch)."""
    edges = np.concatenate([[t0], switch_s[(switch_s > t0) & (switch_s < t1)], [t1]])
    state0 = int(np.searchsorted(switch_s, t0, side="right")) % 2
    on = sum((edges[i + 1] - edges[i]) for i in range(len(edges) - 1) if (state0 + i) % 2 == 1)
    return float(on / (t1 - t0))
