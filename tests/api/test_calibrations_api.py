"""Import, activate, roll back; episodes pin the right version; active-at; one camera."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from api_helpers import auth, import_body
from fastapi.testclient import TestClient

from service.calibration.formats import from_ros_yaml

R = "/v1/rigs/arm-1"


def test_import_activate_rollback_and_episodes(daemon_any_db, clock) -> None:
    with TestClient(daemon_any_db.app, raise_server_exceptions=False) as c:
        admin, ingest, read = auth("admin"), auth("ingest"), auth("read")
        r = c.post(f"{R}/calibrations", json=import_body(), headers=admin)
        assert r.status_code == 201, r.text
        v1 = r.json()
        assert v1["status"] == "candidate" and v1["source"] == "import"
        assert v1["created_at"].endswith("Z")
        pose = v1["cameras"][0]["T_parent_camera"]
        assert set(pose) == {"matrix", "translation", "quaternion_xyzw"}
        assert c.get(f"{R}/calibrations/active", headers=read).status_code == 404

        t0 = clock()
        assert c.post(f"{R}/calibrations/{v1['id']}/activate", headers=admin).status_code == 200
        clock.advance(60)
        before = c.post(
            f"{R}/episodes", json={"episode_id": "ep-a", "started_at": 1.0}, headers=ingest
        )
        assert before.status_code == 201 and before.json()["calibration_version"] == v1["id"]
        assert before.json()["calibration"]["id"] == v1["id"]

        clock.advance(60)
        r = c.post(
            f"{R}/calibrations?activate=true", json=import_body(fx_scale=1.01), headers=admin
        )
        assert r.status_code == 201
        v2 = r.json()
        assert v2["status"] == "active" and v2["parent_id"] == v1["id"]
        clock.advance(60)
        after = c.post(
            f"{R}/episodes", json={"episode_id": "ep-b", "started_at": 2.0}, headers=ingest
        )
        assert after.json()["calibration_version"] == v2["id"]

        # The same start again: the same episode and pinned version (whose status has since
        # moved on to superseded); the same id with other fields: 409.
        again = c.post(
            f"{R}/episodes", json={"episode_id": "ep-a", "started_at": 1.0}, headers=ingest
        )
        assert again.status_code == 200
        a, b = again.json(), before.json()
        assert a["calibration_version"] == b["calibration_version"] == v1["id"]
        assert a["calibration"]["cameras"] == b["calibration"]["cameras"]
        assert a["calibration"]["status"] == "superseded"
        clash = c.post(
            f"{R}/episodes", json={"episode_id": "ep-a", "started_at": 9.0}, headers=ingest
        )
        assert clash.status_code == 409 and clash.json()["error"]["code"] == "conflict"

        clock.advance(60)
        rb = c.post(f"{R}/calibrations/{v1['id']}/activate", headers=admin)  # rollback
        assert rb.status_code == 200 and rb.json()["status"] == "active"
        assert c.get(f"{R}/calibrations/active", headers=read).json()["id"] == v1["id"]
        assert c.get(f"{R}/calibrations/{v2['id']}", headers=read).json()["status"] == "superseded"
        hist = c.get(f"{R}/calibrations", headers=read).json()["calibrations"]
        assert [v["id"] for v in hist] == [v2["id"], v1["id"]]

        cal_a = c.get(f"{R}/episodes/ep-a/calibration", headers=read).json()
        cal_b = c.get(f"{R}/episodes/ep-b/calibration", headers=read).json()
        assert (cal_a["id"], cal_b["id"]) == (v1["id"], v2["id"])

        def at(t: float) -> int | None:
            r = c.get(f"{R}/calibrations/active-at", params={"t": t}, headers=read)
            return r.json()["id"] if r.status_code == 200 else None

        assert at(t0 - 1) is None
        assert at(t0 + 30) == v1["id"]
        assert at(t0 + 150) == v2["id"]
        assert at(t0 + 250) == v1["id"]

        end = c.post(f"{R}/episodes/ep-a/end", json={"ended_at": 5.0}, headers=ingest)
        assert end.status_code == 202 and end.json()["status"] == "analyzing"
        ep = c.get(f"{R}/episodes/ep-a", headers=read).json()
        assert ep["ended_at"] == 5.0 and ep["metrics"] == [] and ep["flagged"] is False
        listed = c.get(f"{R}/episodes", params={"limit": 1}, headers=read).json()["episodes"]
        assert [e["episode_id"] for e in listed] == ["ep-b"]
        assert (
            c.get(f"{R}/episodes", params={"since": 1.5}, headers=read).json()["episodes"][0][
                "episode_id"
            ]
            == "ep-b"
        )
        assert c.get(f"{R}/episodes", params={"flagged": "true"}, headers=read).json() == {
            "episodes": []
        }

        status = c.get("/v1/status", headers=read).json()
        assert status["rigs"][0]["active_version"] == v1["id"]
        rigs = c.get("/v1/rigs", headers=read).json()["rigs"]
        assert [cam["id"] for cam in rigs[0]["cameras"]] == ["overhead", "side", "wrist"]


@pytest.fixture
def version(client: TestClient) -> int:
    r = client.post(f"{R}/calibrations?activate=true", json=import_body(), headers=auth("admin"))
    assert r.status_code == 201
    return int(r.json()["id"])


def test_rescaling_follows_the_pixel_centre_convention(client: TestClient, version: int) -> None:
    """1920x1080 -> 256x256: fx, cx scale by 256/1920 and fy, cy by 256/1080 about pixel centres."""
    base = client.get(f"{R}/calibrations/{version}/cameras/overhead", headers=auth("read")).json()
    assert (base["width"], base["height"]) == (1920, 1080)
    r = client.get(
        f"{R}/calibrations/{version}/cameras/overhead",
        params={"width": 256, "height": 256},
        headers=auth("read"),
    )
    assert r.status_code == 200
    got = r.json()
    K0, K1 = np.array(base["K"]), np.array(got["K"])
    sx, sy = 256 / 1920, 256 / 1080
    assert (got["width"], got["height"]) == (256, 256)
    assert K1[0, 0] == pytest.approx(K0[0, 0] * sx, rel=1e-12)
    assert K1[1, 1] == pytest.approx(K0[1, 1] * sy, rel=1e-12)
    # (0, 0) is the centre of the top-left pixel: u' + 0.5 = (u + 0.5) * s.
    assert K1[0, 2] == pytest.approx((K0[0, 2] + 0.5) * sx - 0.5, abs=1e-12)
    assert K1[1, 2] == pytest.approx((K0[1, 2] + 0.5) * sy - 0.5, abs=1e-12)
    # The image centre stays the image centre.
    assert K1[0, 2] == pytest.approx((256 - 1) / 2, abs=1e-9)
    assert got["dist"] == base["dist"]
    half = client.get(
        f"{R}/calibrations/{version}/cameras/overhead", params={"width": 256}, headers=auth("read")
    )
    assert half.status_code == 422 and half.json()["error"]["code"] == "bad_input"


def test_ros_export_round_trips_and_opencv_reads_ours(
    client: TestClient, version: int, tmp_path
) -> None:
    base = client.get(f"{R}/calibrations/{version}/cameras/overhead", headers=auth("read")).json()
    ros = client.get(
        f"{R}/calibrations/{version}/cameras/overhead",
        params={"format": "ros"},
        headers=auth("read"),
    )
    assert ros.status_code == 200 and ros.headers["content-type"].startswith("application/yaml")
    cal = from_ros_yaml(ros.text, camera_id="overhead")
    assert cal.intrinsics.model == "rational"
    np.testing.assert_allclose(cal.intrinsics.K, base["K"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(cal.intrinsics.dist, base["dist"], rtol=0, atol=1e-12)
    # Through the import again: the same numbers come back.
    body = import_body()
    body["cameras"][1]["K"] = cal.intrinsics.K.tolist()
    body["cameras"][1]["dist"] = cal.intrinsics.dist.tolist()
    r = client.post(f"{R}/calibrations", json=body, headers=auth("admin"))
    assert r.status_code == 201
    assert r.json()["cameras"][1]["K"] == base["K"]

    ocv = client.get(
        f"{R}/calibrations/{version}/cameras/overhead",
        params={"format": "opencv"},
        headers=auth("read"),
    )
    path = tmp_path / "overhead.yaml"
    path.write_text(ocv.text)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        K = fs.getNode("camera_matrix").mat()
        d = fs.getNode("distortion_coefficients").mat().reshape(-1)
        assert int(fs.getNode("image_width").real()) == 1920
    finally:
        fs.release()
    np.testing.assert_allclose(K, base["K"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(d, base["dist"], rtol=0, atol=1e-12)


def test_unknown_camera_of_a_version_is_404(client: TestClient, version: int) -> None:
    r = client.get(f"{R}/calibrations/{version}/cameras/nope", headers=auth("read"))
    assert r.status_code == 404 and r.json()["error"]["code"] == "not_found"
