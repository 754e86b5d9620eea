"""Stereo with fixed intrinsics and the square-length check; the HTML report's plots."""

from __future__ import annotations

import dataclasses
from html.parser import HTMLParser

import numpy as np
import pytest
from calib_sim import SPEC, render_setup

from service.calibration.handeye import calibrate_handeye
from service.calibration.intrinsics import calibrate_intrinsics
from service.calibration.report import (
    PLOTS,
    handeye_report,
    intrinsics_report,
    render_html,
    report_json,
)
from service.calibration.stereo import square_length_check, stereo_calibrate
from service.errors import BadInput
from service.geometry import make_T, rotation_angle_rad, rvec_to_R
from service.sim import Scene, SimCamera, render_frame
from service.vision.charuco import detect_charuco

T_LEFT_RIGHT = make_T(rvec_to_R([0.002, -0.004, 0.001]), [0.065, 0.0004, -0.0003])


@pytest.fixture(scope="module")
def pairs() -> tuple[object, list]:
    v = render_setup("eye-to-hand", 31, n_poses=8, distance_m=(0.35, 0.5), spread=0.3)
    right = SimCamera(camera_id="right", model=v.camera, parent="cam", T_parent_camera=T_LEFT_RIGHT)
    scene = Scene(cameras=(v.scene.cameras[0], right), board=v.scene.board, table_z_m=None)
    out = []
    for i, T in enumerate(v.T_base_ee):
        img_r = render_frame(scene, "right", T, 0.0, np.random.default_rng([3, i]))
        out.append((detect_charuco(v.images[i], SPEC), detect_charuco(img_r, SPEC)))
    return v, out


def test_stereo_recovers_the_baseline_and_checks_square_length(pairs: tuple[object, list]) -> None:
    v, prs = pairs
    cam = v.camera  # type: ignore[attr-defined]
    r = stereo_calibrate(cam, cam, prs, SPEC)
    assert np.linalg.norm(r.T_left_right[:3, 3] - T_LEFT_RIGHT[:3, 3]) < 0.5e-3
    assert np.degrees(rotation_angle_rad(r.T_left_right[:3, :3], T_LEFT_RIGHT[:3, :3])) < 0.05
    assert r.rms_px < 0.3 and r.square.passed
    assert abs(r.square.ratio - 1) < 0.003
    # The true baseline with a board entered in millimetres, or printed 3 % large:
    mm = dataclasses.replace(SPEC, square_length_m=34.5, marker_length_m=26.0)
    chk = square_length_check(cam, cam, T_LEFT_RIGHT, prs, mm)
    assert not chk.passed and "millimetres" in chk.diagnosis
    big = dataclasses.replace(SPEC, square_length_m=0.0345 * 1.03, marker_length_m=0.026 * 1.03)
    chk = square_length_check(cam, cam, T_LEFT_RIGHT, prs, big)
    assert not chk.passed and "print scale" in chk.diagnosis
    with pytest.raises(BadInput, match="stereo needs 3"):
        stereo_calibrate(cam, cam, prs[:2], SPEC)


class _Figures(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.plots: dict[str, int] = {}
        self._in: str | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "figure":
            self._in = a.get("data-plot")
        elif tag == "svg" and self._in:
            self.plots[self._in] = self.plots.get(self._in, 0) + 1
        elif self._in and tag in ("path", "rect", "use", "image"):
            self.plots[self._in + ":marks"] = self.plots.get(self._in + ":marks", 0) + 1

    def handle_endtag(self, tag: str) -> None:
        if tag == "figure":
            self._in = None


def _check_page(page: str) -> None:
    p = _Figures()
    p.feed(page)
    for name in PLOTS:
        assert p.plots.get(name) == 1, f"plot {name} missing"
        assert p.plots.get(name + ":marks", 0) > 10, f"plot {name} is empty"


def test_intrinsics_and_handeye_reports_have_every_plot(pairs: tuple[object, list]) -> None:
    v, prs = pairs
    left = [a for a, _ in prs]
    from service.vision.charuco import CharucoFrames

    frames = CharucoFrames(
        indices=tuple(range(8)),
        names=tuple(f"v{i}" for i in range(8)),
        detections=tuple(left),
        dropped=(),
        image_size=(640, 360),
    )
    r = calibrate_intrinsics(frames, SPEC, "pinhole")
    data = intrinsics_report(r, "left")
    _check_page(render_html(data))
    doc = report_json(data)
    assert doc["summary"]["verdict"] == r.verdict and len(doc["per_view_rms_px"]["left"]) == 8
    he = calibrate_handeye(v.T_base_ee, left, v.camera, SPEC, setup="eye-to-hand")  # type: ignore[attr-defined]
    page = render_html(
        handeye_report(
            he, "left", [f"v{i}" for i in range(8)], [d.corners_px for d in left], (640, 360)
        )
    )
    _check_page(page)
    assert "T_base_camera tx (mm)" in page
