"""Camera files through the API: every format out (cropped, rescaled), and whatever a GET gave
for a version posted back as an import, unchanged."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import yaml
from api_helpers import auth, import_body
from fastapi.testclient import TestClient

from service.calibration.formats import load_camera_files

R = "/v1/rigs/arm-1"


@pytest.fixture
def any_client(daemon_any_db: Any) -> Iterator[TestClient]:
    """A client of the daemon on SQLite and on PostgreSQL."""
    with TestClient(daemon_any_db.app, raise_server_exceptions=False) as c:
        yield c


def _activate(client: TestClient) -> dict[str, Any]:
    r = client.post(f"{R}/calibrations?activate=true", json=import_body(), headers=auth("admin"))
    assert r.status_code == 201, r.text
    r2 = client.post(
        f"{R}/episodes", json={"episode_id": "ep-1", "started_at": 10.0}, headers=auth("ingest")
    )
    assert r2.status_code == 201
    out: dict[str, Any] = r.json()
    return out


@pytest.fixture
def active(client: TestClient) -> dict[str, Any]:
    return _activate(client)


def _post_back(client: TestClient, got: Any) -> dict[str, Any]:
    """POST a GET's response as it came: its body and its content type."""
    r = client.post(
        f"{R}/calibrations",
        content=got.content,
        headers={**auth("admin"), "Content-Type": got.headers["content-type"]},
    )
    assert r.status_code == 201, r.text
    out: dict[str, Any] = r.json()
    return out


def _same(a: dict[str, Any], b: dict[str, Any], *, pose_atol: float = 0.0) -> None:
    for k in ("camera_id", "width", "height", "model", "K", "dist", "parent"):
        assert a[k] == b[k], k
    np.testing.assert_allclose(
        a["T_parent_camera"]["matrix"], b["T_parent_camera"]["matrix"], rtol=0, atol=pose_atol
    )


def test_every_get_posted_back_unchanged_imports_the_same_cameras(
    any_client: TestClient,
) -> None:
    client = any_client
    active = _activate(client)
    v = active["id"]
    cams = {c["camera_id"]: c for c in active["cameras"]}
    read = auth("read")
    gets = {
        "version": client.get(f"{R}/calibrations/{v}", headers=read),
        "active": client.get(f"{R}/calibrations/active", headers=read),
        "episode": client.get(f"{R}/episodes/ep-1/calibration", headers=read),
        "lerobot": client.get(
            f"{R}/episodes/ep-1/calibration", params={"format": "lerobot"}, headers=read
        ),
    }
    for name, got in gets.items():
        assert got.status_code == 200, (name, got.text)
        back = _post_back(client, got)
        assert [c["camera_id"] for c in back["cameras"]] == list(cams), name
        for c in back["cameras"]:
            _same(c, cams[c["camera_id"]])
        if name != "lerobot":  # LeRobot's columns hold no tag references
            assert len(back["tag_references"]) == len(active["tag_references"]) > 0
    for cam, fmt in [
        ("wrist", "json"),
        ("wrist", "ros"),
        ("overhead", "ros"),
        ("overhead", "opencv"),
        ("side", "kalibr"),
        ("overhead", "mrcal"),
        ("wrist", "mrcal"),
    ]:
        for url, params in [
            (f"{R}/calibrations/{v}/cameras/{cam}", {"format": fmt}),
            (f"{R}/episodes/ep-1/calibration", {"format": fmt, "camera": cam}),
        ]:
            got = client.get(url, params=params, headers=read)
            assert got.status_code == 200, (fmt, got.text)
            back = _post_back(client, got)
            assert [c["camera_id"] for c in back["cameras"]] == [cam]
            # ROS carries no mounting: the active version's is kept; mrcal's rt: to rounding.
            _same(back["cameras"][0], cams[cam], pose_atol=1e-12 if fmt == "mrcal" else 0.0)


def test_kalibr_holds_every_camera_or_names_the_one_it_cannot(
    client: TestClient, active: dict[str, Any]
) -> None:
    read = auth("read")
    r = client.get(f"{R}/episodes/ep-1/calibration", params={"format": "kalibr"}, headers=read)
    assert r.status_code == 422 and r.json()["error"]["code"] == "unsupported_by_format"
    assert "overhead: its rational model" in r.json()["error"]["message"]
    one = client.get(
        f"{R}/episodes/ep-1/calibration",
        params={"format": "kalibr", "camera": "wrist"},
        headers=read,
    )
    assert one.status_code == 200 and list(yaml.safe_load(one.text)) == ["cam0"]
    r = client.get(f"{R}/episodes/ep-1/calibration", params={"format": "ros"}, headers=read)
    assert r.status_code == 422 and "add &camera=ID" in r.json()["error"]["message"]


def test_crop_then_rescale_gives_the_calibration_of_the_cropped_image(
    client: TestClient, active: dict[str, Any]
) -> None:
    read = auth("read")
    base = next(c for c in active["cameras"] if c["camera_id"] == "overhead")
    K0 = np.array(base["K"])
    x, y, w, h = 240, 60, 1440, 960  # of the 1920x1080 image
    r = client.get(
        f"{R}/episodes/ep-1/calibration",
        params={
            "format": "ros",
            "camera": "overhead",
            "crop": f"{x},{y},{w},{h}",
            "width": 720,
            "height": 480,
        },
        headers=read,
    )
    assert r.status_code == 200, r.text
    (cal,) = load_camera_files(r.text)
    m = cal.intrinsics
    assert (m.width, m.height) == (720, 480)
    s = 720 / w
    assert m.fx == pytest.approx(K0[0, 0] * s, rel=1e-12)
    assert m.cx == pytest.approx((K0[0, 2] - x + 0.5) * s - 0.5, abs=1e-9)
    assert m.cy == pytest.approx((K0[1, 2] - y + 0.5) * (480 / h) - 0.5, abs=1e-9)
    assert m.dist.tolist() == base["dist"]
    # A 3D point projects where it did, less the crop, times the scale.
    from service.vision.camera import CameraModel

    full = CameraModel(model="rational", width=1920, height=1080, K=K0, dist=np.array(base["dist"]))
    p = np.array([[0.1, -0.05, 1.0]])
    np.testing.assert_allclose(
        m.project(p), ((full.project(p) - [x, y]) + 0.5) * [s, 480 / h] - 0.5, atol=1e-9
    )
    for bad in ("0,0,4000,10", "1,2,3", "a,b,c,d", "-1,0,10,10"):
        r = client.get(
            f"{R}/calibrations/{active['id']}/cameras/overhead", params={"crop": bad}, headers=read
        )
        assert r.status_code == 422 and r.json()["error"]["code"] == "bad_crop", bad
    r = client.get(f"{R}/episodes/ep-1/calibration", params={"crop": "0,0,10,10"}, headers=read)
    assert r.status_code == 422 and "add &camera=ID" in r.json()["error"]["message"]


def test_files_are_parsed_only_for_an_admin_and_bad_ones_say_why(
    client: TestClient, active: dict[str, Any]
) -> None:
    garbage = b"camera_matrix: [1, 2"
    ctype = {"Content-Type": "application/yaml"}
    assert client.post(f"{R}/calibrations", content=garbage, headers=ctype).status_code == 401
    r = client.post(f"{R}/calibrations", content=garbage, headers={**ctype, **auth("read")})
    assert r.status_code == 403
    r = client.post(f"{R}/calibrations", content=garbage, headers={**ctype, **auth("admin")})
    assert r.status_code == 422 and r.json()["error"]["code"] == "invalid_calibration_file"
    r = client.post(
        f"{R}/calibrations", content=b"\xff\xfe\x00", headers={**ctype, **auth("admin")}
    )
    assert r.status_code == 422 and "UTF-8" in r.json()["error"]["message"]
    # The plain JSON import keeps its own errors.
    r = client.post(
        f"{R}/calibrations",
        content=b"{nope",
        headers={**auth("admin"), "Content-Type": "application/json"},
    )
    assert r.status_code == 400 and r.json()["error"]["code"] == "malformed_json", r.text


def test_a_file_without_mounting_needs_an_active_version(client: TestClient) -> None:
    body = import_body()
    r = client.post(f"{R}/calibrations", json=body, headers=auth("admin"))
    v = r.json()["id"]
    ros = client.get(
        f"{R}/calibrations/{v}/cameras/wrist", params={"format": "ros"}, headers=auth("read")
    )
    r = client.post(
        f"{R}/calibrations",
        content=ros.content,
        headers={**auth("admin"), "Content-Type": "application/yaml"},
    )
    assert r.status_code == 422
    assert "gives no mounting" in r.json()["error"]["message"]


def test_a_model_from_mrcal_itself_takes_the_configured_parent(
    client: TestClient, active: dict[str, Any]
) -> None:
    """mrcal's own files name neither the camera nor the reference frame: ``?camera=`` names
    the camera and the pose is read in its configured parent (the wrist's: ee)."""
    from service.geometry import T_from_rvec_tvec, invert

    rt = [0.01, -0.2, 0.03, 0.01, 0.06, 0.035]
    text = f"""# written by mrcal-calibrate-cameras
{{
    'lensmodel':  'LENSMODEL_OPENCV5',
    'intrinsics': [ 674.5, 674.25, 639.5, 359.5, -0.1, 0.02, 0.001, -0.002, 0.0,],
    'extrinsics': [ {", ".join(map(str, rt))},],
    'imagersize': [ 1280, 720,],
}}
"""
    headers = {**auth("admin"), "Content-Type": "text/plain"}
    r = client.post(f"{R}/calibrations", content=text.encode(), headers=headers)
    assert r.status_code == 422 and "camera id" in r.json()["error"]["message"]
    r = client.post(
        f"{R}/calibrations", params={"camera": "wrist"}, content=text.encode(), headers=headers
    )
    assert r.status_code == 201, r.text
    (cam,) = r.json()["cameras"]
    assert cam["camera_id"] == "wrist" and cam["parent"] == "ee" and cam["model"] == "pinhole"
    assert cam["dist"] == [-0.1, 0.02, 0.001, -0.002, 0.0]
    T_cam_ee = T_from_rvec_tvec(rt[:3], rt[3:])
    np.testing.assert_allclose(cam["T_parent_camera"]["matrix"], invert(T_cam_ee), atol=1e-12)
