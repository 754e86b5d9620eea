"""The pinned calibration as flat LeRobot meta/episodes columns."""

from __future__ import annotations

import numpy as np
from api_helpers import auth, import_body
from fastapi.testclient import TestClient

RIG = "arm-1"


def test_lerobot_columns_of_the_pinned_version(client: TestClient) -> None:
    body = import_body()
    v = client.post(
        f"/v1/rigs/{RIG}/calibrations?activate=true", json=body, headers=auth("admin")
    ).json()
    client.post(
        f"/v1/rigs/{RIG}/episodes",
        json={"episode_id": "ep-1", "started_at": 5.0},
        headers=auth("ingest"),
    )
    # a later version does not change what the episode was recorded with
    client.post(
        f"/v1/rigs/{RIG}/calibrations?activate=true",
        json=import_body(fx_scale=1.01),
        headers=auth("admin"),
    )
    r = client.get(f"/v1/rigs/{RIG}/episodes/ep-1/calibration?format=lerobot", headers=auth("read"))
    assert r.status_code == 200, r.text
    row = r.json()
    assert row["calibration/version"] == v["id"]
    by_id = {c["camera_id"]: c for c in body["cameras"]}
    for cam, given in by_id.items():
        key = f"calibration/{cam}"
        assert np.allclose(np.reshape(row[f"{key}/K"], (3, 3)), given["K"], atol=1e-12)
        assert row[f"{key}/dist"] == given["dist"]
        assert row[f"{key}/width"] == given["width"] and row[f"{key}/height"] == given["height"]
        assert row[f"{key}/model"] == given["model"]
        T_key = f"{key}/T_ee_camera" if cam == "wrist" else f"{key}/T_base_camera"
        assert np.allclose(
            np.reshape(row[T_key], (4, 4)), given["T_parent_camera"]["matrix"], atol=1e-12
        )
    # every key is flat: a scalar or a flat list of numbers
    for k, val in row.items():
        assert k.startswith("calibration/")
        assert not isinstance(val, dict)
        assert not (isinstance(val, list) and any(isinstance(x, list) for x in val))
    plain = client.get(f"/v1/rigs/{RIG}/episodes/ep-1/calibration", headers=auth("read")).json()
    assert plain["id"] == v["id"]


def test_lerobot_bad_format_is_422(client: TestClient) -> None:
    client.post(
        f"/v1/rigs/{RIG}/calibrations?activate=true", json=import_body(), headers=auth("admin")
    )
    client.post(
        f"/v1/rigs/{RIG}/episodes",
        json={"episode_id": "ep-1", "started_at": 5.0},
        headers=auth("ingest"),
    )
    r = client.get(f"/v1/rigs/{RIG}/episodes/ep-1/calibration?format=parquet", headers=auth("read"))
    assert r.status_code == 422 and r.json()["error"]["code"] == "bad_input"
