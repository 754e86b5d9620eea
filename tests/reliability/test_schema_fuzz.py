"""Schemathesis over the WHOLE OpenAPI schema, multipart included: no input gives a 5xx.

``tests/api/test_schemathesis.py`` runs a few examples per operation. This run, on SQLite and
PostgreSQL:

- every operation of the schema (asserted: the list is the schema's, none skipped), positive
  and negative cases, and cases aimed at ids that exist (rig, version, episode, camera, alert),
  so that handlers run past their lookups: each operation must answer at least once with
  something other than 401/403/422, i.e. reach its handler;
- ``POST /v1/rigs/{rig}/frames``, whose multipart body the schema cannot describe (it is
  streamed), from a hand-written strategy: ``meta`` JSON of any shape, images that are whole
  PNGs, truncated PNGs, JPEG headers, random bytes or empty, parts missing or doubled, and
  wrong content types;
- every operation without a token and with a wrong one: 401 (or 200 where it is public).

Every error answer must be API.md's error body. Bounded: a fixed number of examples per
operation, derandomized.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import rel_helpers as rh
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from service.config import load_settings, nominal_cameras
from service.daemon import Daemon, build

EXAMPLES = 8
PUBLIC = {"/healthz", "/readyz"}


@pytest.fixture
def daemon(tmp_path: Path, db_url: str) -> Iterator[Daemon]:
    """On SQLite and PostgreSQL (``db_url``, tests/conftest.py)."""
    s = load_settings(rh.ROOT / "config" / "example.yaml", {})
    s = s.model_copy(update={"database_url": db_url, "spool_dir": str(tmp_path / "spool")})
    d = build(s)
    try:
        yield d
    finally:
        d.close()


def _seed(c: TestClient) -> dict[str, Any]:
    """An active version lacking camera ``side`` (so an alert fires), an episode, a frame."""
    rig = load_settings(rh.ROOT / "config" / "example.yaml", {}).rigs[0]
    cams = [x.to_json() for x in nominal_cameras(rig) if x.camera_id != "side"]
    r = c.post(
        "/v1/rigs/arm-1/calibrations?activate=true",
        json={"cameras": cams},
        headers=rh.auth("admin"),
    )
    assert r.status_code == 201, r.text
    version = r.json()["id"]
    r = c.post(
        "/v1/rigs/arm-1/episodes",
        json={"episode_id": "ep-1", "started_at": rh.T0},
        headers=rh.auth("ingest"),
    )
    assert r.status_code == 201, r.text
    alerts = c.get("/v1/alerts", headers=rh.auth("read")).json()["alerts"]
    assert alerts
    return {
        "rig": "arm-1",
        "version_id": version,
        "episode": "ep-1",
        "cam": "overhead",
        "alert_id": alerts[0]["id"],
    }


def _error_body_ok(r: Any) -> bool:
    if r.status_code < 400 or "json" not in r.headers.get("content-type", ""):
        return True
    body = r.json()
    return isinstance(body, dict) and set(body.get("error", {})) == {"code", "message", "details"}


def test_every_operation_no_5xx_and_reaches_its_handler(daemon: Daemon) -> None:
    with TestClient(daemon.app, raise_server_exceptions=False) as c:
        known = _seed(c)
    schema = schemathesis.openapi.from_asgi("/openapi.json", daemon.app)
    paths = daemon.app.openapi()["paths"]
    in_schema = {(m.upper(), p) for p, ops in paths.items() for m in ops}
    operations = [r.ok() for r in schema.get_all_operations()]
    assert {(op.method.upper(), op.path) for op in operations} == in_schema
    failures: list[str] = []
    reached: Counter[str] = Counter()
    statuses: Counter[int] = Counter()
    for op in operations:
        names = {p.name for p in op.path_parameters}
        strategies = [
            op.as_strategy(schemathesis.GenerationMode.POSITIVE),
            op.as_strategy(schemathesis.GenerationMode.NEGATIVE),
        ]
        if names:
            strategies.append(
                op.as_strategy(
                    schemathesis.GenerationMode.POSITIVE,
                    path_parameters={k: v for k, v in known.items() if k in names},
                )
            )

        @given(case=st.one_of(strategies))
        @settings(
            max_examples=EXAMPLES,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            derandomize=True,
            database=None,
        )
        def run(case: Any) -> None:
            label = f"{case.method.upper()} {case.operation.path}"
            r = case.call(headers=rh.auth("admin"))
            statuses[r.status_code] += 1
            if r.status_code >= 500:
                failures.append(f"{label} {case.formatted_path}: {r.status_code} {r.text[:300]}")
            elif not _error_body_ok(r):
                failures.append(f"{label}: error body {r.text[:200]}")
            if r.status_code not in (401, 403, 422):
                reached[label] += 1

        run()
    assert failures == [], failures[:10]
    unreached = sorted(f"{m} {p}" for m, p in in_schema if reached[f"{m} {p}"] == 0)
    assert unreached == [], (unreached, statuses)


# -- the frames endpoint's multipart body -------------------------------------------------------

_meta_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=40),
    st.sampled_from(["overhead", "wrist", "side", "nope", "ep-1", "../../etc"]),
)
_meta = st.one_of(
    st.dictionaries(
        st.sampled_from(["camera_id", "timestamp", "episode_id", "frame_id", "extra"]),
        _meta_values,
        max_size=5,
    ).map(lambda d: json.dumps(d, allow_nan=True).encode()),
    st.binary(max_size=64),
    st.just(b'{"camera_id": "overhead", "timestamp": 1765000000.5}'),
)


def _images(png: bytes) -> st.SearchStrategy[bytes]:
    return st.one_of(
        st.just(png),
        st.integers(1, len(png) - 1).map(lambda n: png[:n]),
        st.just(b"\xff\xd8\xff\xe0" + bytes(100)),
        st.binary(max_size=2048),
        st.just(b""),
    )


def test_frames_multipart_bodies_never_give_a_5xx(daemon: Daemon) -> None:
    import cv2
    import numpy as np

    # a rendered frame at the overhead camera's size (another size is image_size_mismatch)
    small = cv2.imdecode(np.frombuffer(rh.rendered_pngs(n=3)["fixed"][0], np.uint8), 0)
    png = cv2.imencode(".png", cv2.resize(small, (1920, 1080)))[1].tobytes()
    failures: list[str] = []
    statuses: Counter[int] = Counter()
    with TestClient(daemon.app, raise_server_exceptions=False) as c:
        _seed(c)

        @given(
            meta=_meta,
            image=_images(png),
            shape=st.sampled_from(["both", "no_meta", "no_image", "meta_as_file", "raw"]),
            ctype=st.sampled_from(["image/png", "image/jpeg", "text/plain", ""]),
            rig=st.sampled_from(["arm-1", "nope", "arm-1%2F..", "a" * 65]),
        )
        @settings(
            max_examples=120,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            derandomize=True,
            database=None,
        )
        def run(meta: bytes, image: bytes, shape: str, ctype: str, rig: str) -> None:
            url = f"/v1/rigs/{rig}/frames"
            headers = rh.auth("ingest")
            if shape == "raw":
                r = c.post(url, content=image, headers={**headers, "content-type": ctype})
            else:
                files: dict[str, Any] = {}
                if shape != "no_meta":
                    files["meta"] = (
                        ("meta.json", meta, "application/json")
                        if shape == "meta_as_file"
                        else (None, meta, "application/json")
                    )
                if shape != "no_image":
                    files["image"] = ("f", image, ctype or "application/octet-stream")
                r = c.post(url, files=files or {"x": (None, b"")}, headers=headers)
            statuses[r.status_code] += 1
            if r.status_code >= 500 or not _error_body_ok(r):
                failures.append(f"{shape} {ctype} {rig}: {r.status_code} {r.text[:200]}")

        run()
    assert failures == [], failures[:10]
    # the run reached acceptance and the handler's own refusals, not only one of them
    assert statuses[202] > 0 and statuses[422] > 0 and statuses[404] > 0, statuses


def test_every_operation_without_a_valid_token_is_401(daemon: Daemon) -> None:
    paths = daemon.app.openapi()["paths"]
    with TestClient(daemon.app, raise_server_exceptions=False) as c:
        known = _seed(c)
        wrong: list[str] = []
        for path, ops in paths.items():
            url = path
            for k, v in known.items():
                url = url.replace("{" + k + "}", str(v))
            url = url.replace("{job_id}", "1").replace("{run}", "1")
            for method in ops:
                for headers in ({}, {"Authorization": "Bearer not-a-token"}):
                    r = c.request(method.upper(), url, headers=headers)
                    public = path in PUBLIC or ops[method].get("x-required-role") is None
                    if r.status_code >= 500 or (not public and r.status_code != 401):
                        wrong.append(f"{method.upper()} {url} {headers}: {r.status_code}")
    assert wrong == [], wrong
