"""POST .../cameras/{cam}/intrinsics: rendered 640x480 ChArUco views -> job -> candidate version."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from api_helpers import EXAMPLE, auth
from fastapi.testclient import TestClient
from intrinsics_sim import HEIGHT, TRUE_CAMERA, WIDTH, render_views, with_640x480_wrist

from service.api.jobs import IntrinsicsJobs, jobs_dir
from service.config import Settings, load_settings, nominal_cameras, nominal_tag_references
from service.daemon import Daemon, build
from service.sim import Scene, SimCamera, render_frame

RIG = "arm-1"
URL = f"/v1/rigs/{RIG}/cameras/wrist/intrinsics"
N_VIEWS = 10


def _settings(db_url: str, spool: Path) -> Settings:
    s = with_640x480_wrist(load_settings(EXAMPLE, {}))
    return s.model_copy(update={"database_url": db_url, "spool_dir": str(spool)})


@pytest.fixture(scope="module")
def pngs() -> list[tuple[str, bytes]]:
    """10 rendered views of the rig's board, then one frame without the board."""
    spec = load_settings(EXAMPLE, {}).rigs[0].board.spec()  # type: ignore[union-attr]
    views = [(f"view-{i}.png", b) for i, b in enumerate(render_views(spec, N_VIEWS, seed=3))]
    empty = Scene(
        cameras=(
            SimCamera(camera_id="c", model=TRUE_CAMERA, parent="base", T_parent_camera=np.eye(4)),
        ),
    )
    img = render_frame(empty, "c", np.eye(4), 0.0, np.random.default_rng(1))
    return [*views, ("no-board.png", cv2.imencode(".png", img)[1].tobytes())]


@pytest.fixture
def daemon640(db_url: str, tmp_path: Path, clock: Any) -> Iterator[Daemon]:
    d = build(_settings(db_url, tmp_path / "spool"), clock=clock)
    try:
        yield d
    finally:
        d.close()


def _activate_nominal(c: TestClient, settings: Settings) -> dict[str, Any]:
    rig = settings.rigs[0]
    body = {
        "cameras": [x.to_json() for x in nominal_cameras(rig)],
        "tag_references": [t.to_json() for t in nominal_tag_references(rig)],
    }
    r = c.post(f"/v1/rigs/{RIG}/calibrations?activate=true", json=body, headers=auth("admin"))
    assert r.status_code == 201, r.text
    return dict(r.json())


def _files(images: list[tuple[str, bytes]]) -> list[tuple[str, tuple[str, bytes, str]]]:
    return [("images[]", (name, data, "image/png")) for name, data in images]


def _jobs(d: Daemon) -> IntrinsicsJobs:
    j: IntrinsicsJobs = d.app.state.jobs
    return j


def test_job_makes_a_candidate_close_to_the_truth(
    daemon640: Daemon, pngs: list[tuple[str, bytes]]
) -> None:
    with TestClient(daemon640.app) as c:
        active = _activate_nominal(c, daemon640.settings)
        r = c.post(URL, files=_files(pngs), headers=auth("admin"))
        assert r.status_code == 202, r.text
        job_id = r.json()["job_id"]
        assert r.json()["state"] == "queued" and r.headers["location"] == f"/v1/jobs/{job_id}"
        assert _jobs(daemon640).join(60.0)
        job = c.get(f"/v1/jobs/{job_id}", headers=auth("read")).json()
        assert job["state"] == "succeeded", job
        assert c.get(f"/v1/rigs/{RIG}/jobs/{job_id}", headers=auth("read")).json() == job
        rep = job["report"]
        assert rep["n_views"] == N_VIEWS and len(rep["per_view"]) == N_VIEWS
        assert [x["name"] for x in rep["rejected"]] == ["no-board.png"]
        assert "marker" in rep["rejected"][0]["reason"]
        assert rep["rms_px"] < 0.3 and rep["coverage"]["fraction"] > 0.4

        v = c.get(job["links"]["version"], headers=auth("read")).json()
        assert v["status"] == "candidate" and v["source"] == "intrinsics"
        assert v["parent_id"] == active["id"]
        wrist = next(x for x in v["cameras"] if x["camera_id"] == "wrist")
        assert (wrist["width"], wrist["height"]) == (WIDTH, HEIGHT)
        K, K_true = np.array(wrist["K"]), TRUE_CAMERA.K
        # 10 views of a 35-corner board at 640x480: focal within 0.5 %, principal point within 2 px
        assert abs(K[0, 0] / K_true[0, 0] - 1) < 0.005 and abs(K[1, 1] / K_true[1, 1] - 1) < 0.005
        assert np.all(np.abs(K[:2, 2] - K_true[:2, 2]) < 2.0)
        # the calibrated lens maps the true rays through the central 80 % of the image within 2 px
        # (measured: 1.2 px at most, 0.4 px median, the principal point's error included)
        from service.vision.camera import CameraModel

        est = CameraModel(
            model="pinhole", width=WIDTH, height=HEIGHT, K=K, dist=np.array(wrist["dist"])
        )
        u, vv = np.meshgrid(np.linspace(0.1, 0.9, 9) * WIDTH, np.linspace(0.1, 0.9, 7) * HEIGHT)
        grid = np.column_stack([u.ravel(), vv.ravel()])
        rays = np.column_stack([TRUE_CAMERA.normalize(grid), np.ones(len(grid))])
        assert np.max(np.linalg.norm(est.project(rays) - grid, axis=1)) < 2.0
        assert wrist["rms_px"] == pytest.approx(rep["rms_px"])
        # the mounting and every other camera come from the active version
        old = {x["camera_id"]: x for x in active["cameras"]}
        assert wrist["T_parent_camera"]["matrix"] == old["wrist"]["T_parent_camera"]["matrix"]
        for x in v["cameras"]:
            if x["camera_id"] != "wrist":
                assert (
                    x["K"] == old[x["camera_id"]]["K"] and x["dist"] == old[x["camera_id"]]["dist"]
                )
        assert len(v["tag_references"]) == len(active["tag_references"])
        assert v["validation"]["passed"] is True and v["validation"]["job_id"] == job_id
        # still a candidate: the active version is unchanged
        assert (
            c.get(f"/v1/rigs/{RIG}/calibrations/active", headers=auth("read")).json()["id"]
            == active["id"]
        )
        # the spooled images are gone once the job is done
        assert not any(jobs_dir(daemon640.settings).rglob("*.img"))


def test_too_few_views_fails_the_job_with_the_reasons(
    pngs: list[tuple[str, bytes]], tmp_path: Path, clock: Any
) -> None:
    d = build(_settings(f"sqlite:///{tmp_path}/few.db", tmp_path / "few" / "spool"), clock=clock)
    try:
        with TestClient(d.app) as c:
            r = c.post(URL, files=_files([pngs[0], pngs[1], pngs[-1]]), headers=auth("admin"))
            assert r.status_code == 202
            assert _jobs(d).join(60.0)
            job = c.get(f"/v1/jobs/{r.json()['job_id']}", headers=auth("read")).json()
            assert job["state"] == "failed" and job["result_version"] is None
            assert job["error"]["code"] == "not_enough_views"
            assert "no-board.png" in job["error"]["message"]
            assert (
                c.get(f"/v1/rigs/{RIG}/calibrations", headers=auth("read")).json()["calibrations"]
                == []
            )
    finally:
        d.close()


def test_bad_submissions_are_refused_before_any_job(
    pngs: list[tuple[str, bytes]], tmp_path: Path, clock: Any
) -> None:
    d = build(_settings(f"sqlite:///{tmp_path}/bad.db", tmp_path / "bad" / "spool"), clock=clock)
    try:
        with TestClient(d.app) as c:
            h = auth("admin")
            r = c.post(URL, files=_files([("x.png", b"not an image")]), headers=h)
            assert r.status_code == 422 and r.json()["error"]["code"] == "invalid_image"
            assert "x.png" in r.json()["error"]["message"]
            wide = cv2.imencode(".png", np.zeros((HEIGHT, WIDTH + 200), np.uint8))[1].tobytes()
            r = c.post(URL, files=_files([("wide.png", wide)]), headers=h)
            assert r.status_code == 422 and "aspect" in r.json()["error"]["message"]
            r = c.post(URL, files={"other": ("a.png", pngs[0][1], "image/png")}, headers=h)
            assert r.status_code == 422 and "images[]" in r.json()["error"]["message"]
            r = c.post(URL, json={"images": []}, headers=h)
            assert r.status_code == 415
            r = c.post(f"/v1/rigs/{RIG}/cameras/nope/intrinsics", files=_files(pngs[:1]), headers=h)
            assert r.status_code == 404
            r = c.post(URL, files=_files(pngs[:1]), headers=auth("ingest"))
            assert r.status_code == 403
            assert c.get("/v1/jobs/1", headers=auth("read")).status_code == 404
            _jobs(d).max_pending = 0
            r = c.post(URL, files=_files(pngs[:1]), headers=h)
            assert r.status_code == 429 and "retry-after" in r.headers
            assert not any(jobs_dir(d.settings).rglob("*.img"))
    finally:
        d.close()


def test_accepted_jobs_survive_a_restart(
    db_url: str, tmp_path: Path, clock: Any, pngs: list[tuple[str, bytes]]
) -> None:
    s = _settings(db_url, tmp_path / "spool")
    first = build(s, clock=clock)
    runner = _jobs(first)
    runner.close()  # the worker never runs in this process: as if it died right after the 202
    crashed = runner.submit(RIG, "wrist", pngs, "a")
    with first.db.write() as uow:
        assert uow.jobs.claim_next(kind="intrinsics").id == crashed  # type: ignore[union-attr]
    waiting = runner.submit(RIG, "wrist", pngs[:N_VIEWS], "b")
    first.close()

    second = build(s, clock=clock)
    try:
        with TestClient(second.app) as c:  # startup re-queues the running job and runs both
            assert _jobs(second).join(60.0)
            for job_id in (crashed, waiting):
                job = c.get(f"/v1/jobs/{job_id}", headers=auth("read")).json()
                assert job["state"] == "succeeded", job["error"]
                assert job["result_version"] is not None
    finally:
        second.close()
