"""White-on-black ChArUco prints: ``inverted=True`` reads them, ``looks_inverted`` spots them."""

from __future__ import annotations

import numpy as np

from service.geometry import make_T, rvec_to_R
from service.sim import Scene, SimBoard, SimCamera, render_frame
from service.sim.scenarios import TABLETOP_BOARD, wrist_model
from service.vision.charuco import detect_charuco, drop_reason, looks_inverted


def _view() -> np.ndarray:
    cam = wrist_model().scaled(640, 360)
    w, h = TABLETOP_BOARD.size_m()
    T_cam_board = make_T(rvec_to_R([0.2, -0.15, 0.05]), [-w / 2, -h / 2, 0.45])
    scene = Scene(
        cameras=(SimCamera(camera_id="c", model=cam, parent="base", T_parent_camera=np.eye(4)),),
        board=SimBoard(spec=TABLETOP_BOARD, parent="base", T_parent_board=T_cam_board),
        table_z_m=None,
    )
    return render_frame(scene, "c", np.eye(4), 0.0, np.random.default_rng(0))


def test_inverted_print_reads_as_the_normal_one() -> None:
    img = _view()
    normal = detect_charuco(img, TABLETOP_BOARD)
    assert drop_reason(normal, TABLETOP_BOARD, 0.5) is None
    neg = 255 - img
    assert detect_charuco(neg, TABLETOP_BOARD).n_markers == 0
    inv = detect_charuco(neg, TABLETOP_BOARD, inverted=True)
    assert np.array_equal(inv.ids, normal.ids)
    assert np.abs(inv.corners_px - normal.corners_px).max() < 1e-6
    assert looks_inverted(neg, TABLETOP_BOARD)
    assert looks_inverted(img, TABLETOP_BOARD, inverted=True)
    assert not looks_inverted(img, TABLETOP_BOARD)
    blank = np.full_like(img, 128)
    assert not looks_inverted(blank, TABLETOP_BOARD)


def test_drop_reason_names_the_fraction() -> None:
    img = _view()
    det = detect_charuco(img, TABLETOP_BOARD)
    n = TABLETOP_BOARD.n_corners
    assert det.n_corners < n  # some corners fall outside or too close: the test needs it
    why = drop_reason(det, TABLETOP_BOARD, 1.0)
    assert why is not None and f"{det.n_corners} of {n} corners" in why and "100 %" in why
    assert drop_reason(det, TABLETOP_BOARD, det.n_corners / n) is None
