"""Bad input never yields a 500: poses, unknown ids, malformed JSON, all in the error format."""

from __future__ import annotations

import json

import pytest
from api_helpers import auth, import_body
from fastapi.testclient import TestClient

R = "/v1/rigs/arm-1"


def error_of(r, status: int) -> dict:
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error"}
    assert set(body["error"]) == {"code", "message", "details"}
    assert body["error"]["message"]
    assert "Traceback" not in r.text
    return body["error"]


def post_raw(client: TestClient, path: str, text: str, role: str = "admin"):
    headers = {**auth(role), "Content-Type": "application/json"}
    return client.post(path, content=text, headers=headers)


BAD_POSES = {
    "nan": {"matrix": [[float("nan"), 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
    "inf_translation": {
        "matrix": [[1, 0, 0, float("inf")], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    },
    "not_orthonormal": {"matrix": [[1, 0.01, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
    "reflection": {"matrix": [[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
    "bad_bottom_row": {"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]},
    "not_4x4": {"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]},
    "quaternion_norm": {"translation": [0, 0, 0], "quaternion_xyzw": [0, 0, 0, 1.01]},
    "quaternion_nan": {"translation": [0, 0, 0], "quaternion_xyzw": [0, 0, float("nan"), 1]},
    "half_a_pose": {"translation": [0, 0, 0]},
    # Both forms are taken when they agree (a GET's pose posted back); here they do not.
    "both_forms": {
        "matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
        "translation": [0.1, 0, 0],
        "quaternion_xyzw": [0, 0, 0, 1],
    },
}


@pytest.mark.parametrize("name", sorted(BAD_POSES))
def test_bad_poses_are_422_invalid_pose(client: TestClient, name: str) -> None:
    body = import_body()
    body["cameras"][0]["T_parent_camera"] = BAD_POSES[name]
    # json.dumps writes NaN/Infinity literals, as a careless client would.
    err = error_of(post_raw(client, f"{R}/calibrations", json.dumps(body)), 422)
    assert err["code"] == "invalid_pose"
    assert err["details"]["errors"][0]["loc"] == "body.cameras[0].T_parent_camera"


def test_quaternion_form_is_accepted(client: TestClient) -> None:
    body = import_body()
    body["cameras"][0]["T_parent_camera"] = {
        "translation": [0.0, 0.065, 0.035],
        "quaternion_xyzw": [0.130526, 0.0, 0.0, 0.991445],
    }
    r = client.post(f"{R}/calibrations", json=body, headers=auth("admin"))
    assert r.status_code == 201
    got = r.json()["cameras"][0]["T_parent_camera"]
    assert got["translation"] == [0.0, 0.065, 0.035]
    assert got["quaternion_xyzw"][0] == pytest.approx(0.130526, abs=1e-6)


def test_bad_intrinsics_and_unknown_cameras_are_422(client: TestClient) -> None:
    body = import_body()
    body["cameras"][0]["dist"] = [0.0] * 8  # a pinhole camera has 5
    assert (
        error_of(client.post(f"{R}/calibrations", json=body, headers=auth("admin")), 422)["code"]
        == "bad_input"
    )
    body = import_body()
    body["cameras"][0]["K"][2][2] = 2.0
    error_of(client.post(f"{R}/calibrations", json=body, headers=auth("admin")), 422)
    body = import_body()
    body["cameras"][0]["camera_id"] = "thermal"
    err = error_of(client.post(f"{R}/calibrations", json=body, headers=auth("admin")), 422)
    assert "thermal" in err["message"]
    body = import_body()
    body["cameras"][0]["rms_px"] = float("nan")
    error_of(post_raw(client, f"{R}/calibrations", json.dumps(body)), 422)


def test_unknown_rig_version_episode_are_404(client: TestClient) -> None:
    read = auth("read")
    assert error_of(client.get("/v1/rigs/arm-9", headers=read), 404)["code"] == "not_found"
    error_of(client.get("/v1/rigs/arm-9/calibrations", headers=read), 404)
    error_of(client.get("/v1/rigs/Not%20A%20Rig/calibrations/active", headers=read), 404)
    error_of(client.get(f"{R}/calibrations/12345", headers=read), 404)
    error_of(client.post(f"{R}/calibrations/12345/activate", headers=auth("admin")), 404)
    error_of(client.get(f"{R}/episodes/nope", headers=read), 404)
    error_of(
        client.post("/v1/rigs/arm-9/calibrations", json=import_body(), headers=auth("admin")), 404
    )
    assert error_of(client.get("/v1/nothing-here", headers=read), 404)["code"] == "not_found"


def test_malformed_json_is_400(client: TestClient) -> None:
    err = error_of(post_raw(client, f"{R}/calibrations", '{"cameras": [', "admin"), 400)
    assert err["code"] == "malformed_json"
    error_of(post_raw(client, f"{R}/episodes", "not json at all", "ingest"), 400)


def test_wrong_shapes_are_422(client: TestClient) -> None:
    ingest = auth("ingest")
    error_of(post_raw(client, f"{R}/episodes", "[1, 2, 3]", "ingest"), 422)
    error_of(
        client.post(f"{R}/episodes", json={"episode_id": "a b", "started_at": 1}, headers=ingest),
        422,
    )
    error_of(client.post(f"{R}/episodes", json={"episode_id": "ep"}, headers=ingest), 422)
    error_of(
        post_raw(client, f"{R}/episodes", '{"episode_id": "ep", "started_at": NaN}', "ingest"), 422
    )
    error_of(
        client.get(f"{R}/calibrations/active-at", params={"t": "soon"}, headers=auth("read")), 422
    )
    error_of(client.get(f"{R}/calibrations/0", headers=auth("read")), 422)
    error_of(client.get(f"{R}/episodes", params={"limit": 0}, headers=auth("read")), 422)


def test_readyz_is_503_when_the_schema_is_behind(daemon) -> None:
    from service.storage import downgrade

    downgrade(daemon.db.engine, "base")
    with TestClient(daemon.app, raise_server_exceptions=False) as c:
        err = error_of(c.get("/readyz"), 503)
    assert err["code"] == "unavailable" and "calwatch db upgrade" in err["message"]
