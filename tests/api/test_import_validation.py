"""Issue 14 finding 11: an import that contradicts the rig's config is refused, naming it.

A camera of another model than configured, or of another aspect ratio, is 422 naming the camera,
the configured and the given value; the same image at another resolution (same aspect ratio) is
rescaled to the configured size; a tag reference must name one of ``fixed_tags.ids`` and a
camera of the version. Nothing refused is stored. On SQLite and PostgreSQL (the configured
cameras are read from the database's rig record).
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from api_helpers import auth, import_body
from fastapi.testclient import TestClient

from service.daemon import Daemon

R = "/v1/rigs/arm-1"


@pytest.fixture
def api(daemon_any_db: Daemon) -> Iterator[TestClient]:
    with TestClient(daemon_any_db.app, raise_server_exceptions=False) as c:
        yield c


def _camera(body: dict[str, Any], cam: str) -> dict[str, Any]:
    found: dict[str, Any] = next(c for c in body["cameras"] if c["camera_id"] == cam)
    return found


def _n_versions(client: TestClient) -> int:
    r = client.get(f"{R}/calibrations", headers=auth("read"))
    assert r.status_code == 200, r.text
    return len(r.json()["calibrations"])


def _refused(client: TestClient, body: dict[str, Any]) -> dict[str, Any]:
    before = _n_versions(client)
    r = client.post(f"{R}/calibrations", json=body, headers=auth("admin"))
    assert r.status_code == 422, r.text
    assert _n_versions(client) == before  # nothing stored
    err: dict[str, Any] = r.json()["error"]
    return err


def test_an_import_contradicting_the_config_is_refused_naming_it(api: TestClient) -> None:
    good = import_body()
    # a fisheye for the pinhole wrist camera
    body = copy.deepcopy(good)
    wrist = _camera(body, "wrist")
    wrist["model"], wrist["dist"] = "fisheye", [0.01, -0.002, 0.0, 0.0]
    err = _refused(api, body)
    msg = err["message"]
    assert "'wrist'" in msg and "pinhole" in msg and "fisheye" in msg, msg
    assert "rig config" in msg  # how to fix it
    assert err["details"]["configured"] == "pinhole" and err["details"]["given"] == "fisheye"
    # 640x480 (4:3) for the 1280x720 (16:9) wrist camera
    body = copy.deepcopy(good)
    wrist = _camera(body, "wrist")
    wrist["width"], wrist["height"] = 640, 480
    err = _refused(api, body)
    msg = err["message"]
    assert "'wrist'" in msg and "1280x720" in msg and "640x480" in msg, msg
    assert err["details"] == {
        "key": "cameras[0].width",
        "camera_id": "wrist",
        "configured": "1280x720",
        "given": "640x480",
    }
    # a tag the rig's fixed_tags.ids (0..3) do not hold
    body = copy.deepcopy(good)
    body["tag_references"][1]["tag_id"] = 7
    err = _refused(api, body)
    assert "tag 7" in err["message"] and "fixed_tags.ids (0, 1, 2, 3)" in err["message"]
    assert err["details"]["value"] == 7
    # a reference seen through a camera the config does not have
    body = copy.deepcopy(good)
    body["tag_references"][0]["camera_id"] = "ghost"
    err = _refused(api, body)
    assert "'ghost'" in err["message"], err
    # the body as given is fine
    r = api.post(f"{R}/calibrations", json=good, headers=auth("admin"))
    assert r.status_code == 201, r.text


def test_the_same_image_at_half_resolution_is_rescaled_to_the_configured_size(
    api: TestClient,
) -> None:
    good = import_body()
    r = api.post(f"{R}/calibrations?activate=true", json=good, headers=auth("admin"))
    assert r.status_code == 201, r.text
    v = r.json()["id"]
    # what a GET of the 640x360 stream gives, posted back as a ROS camera_info file
    ros = api.get(
        f"{R}/calibrations/{v}/cameras/wrist",
        params={"format": "ros", "width": 640, "height": 360},
        headers=auth("read"),
    )
    assert ros.status_code == 200, ros.text
    assert "image_width: 640" in ros.text
    r = api.post(
        f"{R}/calibrations",
        content=ros.content,
        headers={**auth("admin"), "Content-Type": "application/yaml"},
    )
    assert r.status_code == 201, r.text
    got = _camera(r.json(), "wrist")
    assert (got["width"], got["height"]) == (1280, 720)
    want = np.asarray(_camera(good, "wrist")["K"])
    assert np.allclose(got["K"], want, rtol=0, atol=1e-6), (got["K"], want)
    # the same file at another aspect ratio, through the file path too
    ros43 = api.get(
        f"{R}/calibrations/{v}/cameras/wrist",
        params={"format": "ros", "width": 640, "height": 480},
        headers=auth("read"),
    )
    assert ros43.status_code == 200
    r = api.post(
        f"{R}/calibrations",
        content=ros43.content,
        headers={**auth("admin"), "Content-Type": "application/yaml"},
    )
    assert r.status_code == 422, r.text
    assert "640x480" in r.json()["error"]["message"]
