"""Issue 14's findings against the API (TestClient): each refused as API.md says.

1 auth before the body and body limits; 3 NUL on PostgreSQL; 4 frame size against the camera;
7 page headers; 8 the page's token cookie and the access log; 9 absurd instants; 10 corrupt
frames that would be sampled out; 11 strict bodies, drift kinds, JSON media type, link names.
The same against a real ``calwatch serve``: test_hardening_serve.py.
"""

from __future__ import annotations

import asyncio
import base64
import hashlib
import html
import json
import logging
import re
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from api_helpers import EXAMPLE, auth, import_body
from fastapi.testclient import TestClient
from hardening_helpers import png_bomb

from service.config import Settings, load_settings
from service.daemon import Daemon, build

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "daemon"))
import ingest_rig as IR  # noqa: N812

R = "/v1/rigs/arm-1"
T0 = IR.TIME_BASE_S


def example_settings(db_url: str, tmp_path: Path) -> Settings:
    s = load_settings(EXAMPLE, {})
    return s.model_copy(update={"database_url": db_url, "spool_dir": str(tmp_path / "spool")})


def error_of(r: Any, status: int, code: str | None = None) -> dict[str, Any]:
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error"} and set(body["error"]) == {"code", "message", "details"}
    assert body["error"]["message"]
    if code is not None:
        assert body["error"]["code"] == code, body
    return dict(body["error"])


# -- 1: the token before the body; every body limited ----------------------------------------


def _asgi_post(app: Any, path: str, headers: dict[str, str], declared: int) -> tuple[int, int]:
    """POST to ``app`` a body of ``declared`` bytes it never gets: (status, body reads)."""
    reads = 0
    sent: list[dict[str, Any]] = []

    chunk = b"x" * 2**20

    async def receive() -> dict[str, Any]:
        nonlocal reads
        reads += 1
        more = reads * len(chunk) < declared
        return {"type": "http.request", "body": chunk, "more_body": more}

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": path,
        "raw_path": path.encode(),
        "query_string": b"",
        "root_path": "",
        "headers": [(b"content-length", str(declared).encode())]
        + [(k.lower().encode(), v.encode()) for k, v in headers.items()],
        "client": ("127.0.0.1", 5000),
        "server": ("127.0.0.1", 8000),
    }
    asyncio.run(app(scope, receive, send))
    return int(sent[0]["status"]), reads


@pytest.mark.parametrize(
    "path", [f"{R}/episodes", f"{R}/robot-states", f"{R}/calibrations", f"{R}/episodes/e/end"]
)
def test_a_body_without_the_right_token_is_refused_before_it_is_read(
    daemon: Daemon, path: str
) -> None:
    json_type = {"Content-Type": "application/json"}
    assert _asgi_post(daemon.app, path, json_type, 150 * 2**20) == (401, 0)
    wrong = {**json_type, "Authorization": "Bearer not-a-token"}
    assert _asgi_post(daemon.app, path, wrong, 150 * 2**20) == (401, 0)
    assert _asgi_post(daemon.app, path, {**json_type, **auth("read")}, 150 * 2**20) == (403, 0)


def test_malformed_json_without_a_token_is_401(client: TestClient) -> None:
    r = client.post(
        f"{R}/episodes", content=b'{"episode_id": ', headers={"Content-Type": "application/json"}
    )
    assert error_of(r, 401, "unauthorized")["details"] == {"required_role": "ingest"}


def test_json_bodies_over_16_mib_are_413_before_they_are_parsed(client: TestClient) -> None:
    big = b'{"states": [' + b" " * (16 * 2**20) + b"]}"
    r = client.post(
        f"{R}/robot-states",
        content=big,
        headers={**auth("ingest"), "Content-Type": "application/json"},
    )
    err = error_of(r, 413, "payload_too_large")
    assert err["details"] == {"max_body_bytes": 16 * 2**20, "key": "ingest.max_json_body_bytes"}

    def chunks() -> Iterator[bytes]:  # no Content-Length: counted as it streams in
        yield b'{"states": ['
        for _ in range(17):
            yield b" " * 2**20
        yield b"]}"

    r = client.post(
        f"{R}/robot-states",
        content=chunks(),
        headers={**auth("ingest"), "Content-Type": "application/json"},
    )
    assert "ingest.max_json_body_bytes" in error_of(r, 413, "payload_too_large")["message"]


def test_the_body_limits_are_the_configured_ones(tmp_path: Path, clock: Any) -> None:
    s = example_settings(f"sqlite:///{tmp_path}/small.db", tmp_path)
    s = s.model_copy(
        update={
            "ingest": s.ingest.model_copy(
                update={"max_json_body_bytes": 1024, "max_upload_bytes": 8192}
            )
        }
    )
    d = build(s, clock=clock)
    try:
        with TestClient(d.app, raise_server_exceptions=False) as c:
            r = c.post(f"{R}/calibrations", json=import_body(), headers=auth("admin"))
            err = error_of(r, 413, "payload_too_large")  # the nominal import is ~2 KB
            assert err["details"]["max_body_bytes"] == 1024
            r = c.post(
                f"{R}/cameras/wrist/intrinsics",
                files=[("images[]", (f"{i}.png", b"\x89PNG" + bytes(3000))) for i in range(3)],
                headers=auth("admin"),
            )
            err = error_of(r, 413, "payload_too_large")
            assert err["details"] == {"max_body_bytes": 8192, "key": "ingest.max_upload_bytes"}
            ok = c.post(
                f"{R}/episodes", json={"episode_id": "e", "started_at": 1.0}, headers=auth("ingest")
            )
            assert ok.status_code == 201, ok.text
    finally:
        d.close()


# -- 11: JSON only as JSON; strict numbers; drift kinds; link names --------------------------


def test_json_sent_as_another_type_is_415(client: TestClient) -> None:
    body = json.dumps({"episode_id": "e", "started_at": 1.0}).encode()
    for headers in ({"Content-Type": "text/plain"}, {"Content-Type": "application/x-www-form"}):
        r = client.post(f"{R}/episodes", content=body, headers={**auth("ingest"), **headers})
        assert "application/json" in error_of(r, 415, "unsupported_media_type")["message"]
    r = client.post(f"{R}/episodes", content=body, headers=auth("ingest"))  # no type at all
    error_of(r, 415, "unsupported_media_type")
    ok = client.post(
        f"{R}/episodes",
        content=body,
        headers={**auth("ingest"), "Content-Type": "application/json; charset=utf-8"},
    )
    assert ok.status_code == 201, ok.text
    # a route without a body takes a request without a type
    r = client.post(f"{R}/calibrations/12345/activate", headers=auth("admin"))
    error_of(r, 404, "not_found")


def test_numbers_sent_as_strings_are_422(client: TestClient) -> None:
    r = client.post(
        f"{R}/episodes",
        json={"episode_id": "e", "started_at": "1765000000"},
        headers=auth("ingest"),
    )
    assert error_of(r, 422, "bad_input")["details"]["errors"][0]["loc"] == "body.started_at"
    body = import_body()
    body["cameras"][0]["K"][0][0] = str(body["cameras"][0]["K"][0][0])
    r = client.post(f"{R}/calibrations", json=body, headers=auth("admin"))
    error_of(r, 422)
    body = import_body()
    body["cameras"][0]["T_parent_camera"]["matrix"][0][3] = "0.0"
    error_of(client.post(f"{R}/calibrations", json=body, headers=auth("admin")), 422)
    body = import_body()
    body["cameras"][0]["width"] = 1280.0  # an integer field takes an integer
    error_of(client.post(f"{R}/calibrations", json=body, headers=auth("admin")), 422)
    eye = np.eye(4).tolist()
    for state in (
        {"timestamp": "1.5", "T_base_ee": {"matrix": eye}},
        {"timestamp": 1.5, "T_base_ee": {"matrix": [["1", 0, 0, 0], *eye[1:]]}},
        {"timestamp": True, "T_base_ee": {"matrix": eye}},
    ):
        r = client.post(f"{R}/robot-states", json={"states": [state]}, headers=auth("ingest"))
        error_of(r, 422)
    assert client.post(f"{R}/calibrations", json=import_body(), headers=auth("admin")).is_success


def test_drift_of_an_unknown_kind_is_422_listing_the_kinds(client: TestClient) -> None:
    r = client.get(f"{R}/drift", params={"kind": "nope"}, headers=auth("read"))
    err = error_of(r, 422, "bad_input")
    assert (
        "fixed_tag_drift_mm" in err["message"] and "fixed_tag_drift_mm" in err["details"]["kinds"]
    )
    r = client.get(f"{R}/drift", params={"kind": "camera_shift_mm"}, headers=auth("read"))
    assert r.status_code == 200 and r.json()["points"] == []
    error_of(client.get(f"{R}/drift", params={"camera": "No Such"}, headers=auth("read")), 422)


def test_robot_state_links_must_be_the_rigs_links(client: TestClient) -> None:
    eye = {"matrix": np.eye(4).tolist()}
    for name in ("head", "x" * 100_000, "a b"):
        state = {"timestamp": 1.0, "T_base_ee": eye, "links": {name: eye}}
        r = client.post(f"{R}/robot-states", json={"states": [state]}, headers=auth("ingest"))
        assert error_of(r, 422)["message"]
    r = client.post(
        f"{R}/robot-states",
        json={"states": [{"timestamp": 1.0, "T_base_ee": eye, "links": {"head": eye}}]},
        headers=auth("ingest"),
    )
    err = error_of(r, 422, "bad_input")
    assert "'head'" in err["message"] and err["details"]["unknown"] == ["head"]


def test_a_link_of_the_rig_is_taken(tmp_path: Path, clock: Any) -> None:
    s = example_settings(f"sqlite:///{tmp_path}/head.db", tmp_path)
    rig = s.rigs[0]
    head = rig.cameras[0].model_copy(update={"id": "head-left", "link": "head"})
    s = s.model_copy(update={"rigs": [rig.model_copy(update={"cameras": [*rig.cameras, head]})]})
    d = build(s, clock=clock)
    eye = {"matrix": np.eye(4).tolist()}
    try:
        with TestClient(d.app, raise_server_exceptions=False) as c:
            state = {"timestamp": 1.0, "T_base_ee": eye, "links": {"head": eye}}
            r = c.post(f"{R}/robot-states", json={"states": [state]}, headers=auth("ingest"))
            assert r.status_code == 202 and r.json() == {"accepted": 1}, r.text
            state["links"] = {"head": eye, "torso": eye}
            r = c.post(f"{R}/robot-states", json={"states": [state]}, headers=auth("ingest"))
            err = error_of(r, 422, "bad_input")
            assert err["details"]["unknown"] == ["torso"] and err["details"]["links"] == ["head"]
    finally:
        d.close()


# -- 3: NUL on PostgreSQL as on SQLite --------------------------------------------------------


def test_nul_in_queries_and_link_names_is_422_on_every_database(daemon_any_db: Daemon) -> None:
    with TestClient(daemon_any_db.app, raise_server_exceptions=False) as c:
        for q in ("camera=a%00b", "kind=a%00b", "camera=wrist&kind=%00"):
            error_of(c.get(f"{R}/drift?{q}", headers=auth("read")), 422, "bad_input")
        error_of(c.get("/v1/alerts?rig=arm-1%00", headers=auth("read")), 422)
        eye = {"matrix": np.eye(4).tolist()}
        state = {"timestamp": 1.0, "T_base_ee": eye, "links": {"he\x00ad": eye}}
        r = c.post(f"{R}/robot-states", json={"states": [state]}, headers=auth("ingest"))
        error_of(r, 422)
        # the database is fine after them
        r = c.post(
            f"{R}/robot-states",
            json={"states": [{"timestamp": 1.0, "T_base_ee": eye}]},
            headers=auth("ingest"),
        )
        assert r.status_code == 202, r.text
        assert c.get(f"{R}/drift", params={"camera": "wrist"}, headers=auth("read")).is_success


# -- 9: absurd instants -----------------------------------------------------------------------


@pytest.mark.parametrize("t", [-1e300, 1.7e308, -1.0, 1e12])
def test_absurd_instants_are_422(client: TestClient, t: float) -> None:
    r = client.post(
        f"{R}/episodes", json={"episode_id": "e", "started_at": t}, headers=auth("ingest")
    )
    assert "robot time" in error_of(r, 422, "bad_input")["message"]
    ok = client.post(
        f"{R}/episodes", json={"episode_id": "e", "started_at": 5.0}, headers=auth("ingest")
    )
    assert ok.status_code == 201
    error_of(client.post(f"{R}/episodes/e/end", json={"ended_at": t}, headers=auth("ingest")), 422)
    eye = {"matrix": np.eye(4).tolist()}
    r = client.post(
        f"{R}/robot-states",
        json={"states": [{"timestamp": t, "T_base_ee": eye}]},
        headers=auth("ingest"),
    )
    error_of(r, 422)


# -- 7 and 8: the pages' headers, the token cookie, the access log ----------------------------


def _sha(text: bytes) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(text).digest()).decode() + "'"


def _check_page_headers(r: Any) -> dict[str, str]:
    assert r.headers["x-frame-options"] == "DENY"
    assert r.headers["x-content-type-options"] == "nosniff"
    assert r.headers["referrer-policy"] == "no-referrer"
    csp = {}
    for directive in r.headers["content-security-policy"].split("; "):
        name, _, value = directive.partition(" ")
        csp[name] = value
    assert csp["default-src"] == "'none'" and csp["frame-ancestors"] == "'none'"
    assert (
        csp["script-src"] == "'none'"
        and "unsafe-inline" not in r.headers["content-security-policy"]
    )
    page = r.content
    styles = re.findall(rb"<style\b[^>]*>(.*?)</style>", page, re.S)
    assert styles, "a page with no inline style: the test checks nothing"
    for s in styles:
        assert _sha(s) in csp["style-src-elem"].split()
    for a, b in re.findall(rb"""\sstyle="([^"]*)"|\sstyle='([^']*)'""", page):
        value = html.unescape((a or b).decode()).encode()
        assert _sha(value) in csp["style-src-attr"].split()
    return csp


def test_pages_send_a_csp_that_allows_exactly_their_inline_styles(client: TestClient) -> None:
    login = client.get("/")
    assert login.status_code == 401
    assert _check_page_headers(login)["style-src-attr"] == "'none'"
    page = client.get("/", headers=auth("read"))
    assert (page.status_code == 200 and "<svg" in page.text) or "Calwatch status" in page.text
    _check_page_headers(page)
    v = client.post(f"{R}/calibrations?activate=true", json=import_body(), headers=auth("admin"))
    report = client.get(
        f"{R}/calibrations/{v.json()['id']}/report",
        headers={**auth("read"), "Accept": "text/html"},
    )
    assert report.status_code == 200 and "<svg" in report.text
    csp = _check_page_headers(report)
    assert "'unsafe-hashes'" in csp["style-src-attr"]  # matplotlib's SVG styles its paths
    api = client.get("/v1/status", headers=auth("read"))
    assert api.headers["x-content-type-options"] == "nosniff"
    assert "content-security-policy" not in api.headers


def test_the_page_cookie_takes_only_a_read_token_for_a_shift(client: TestClient) -> None:
    from api_helpers import TOKENS

    for role in ("admin", "ingest"):
        r = client.get("/", params={"token": TOKENS[role]}, follow_redirects=False)
        assert r.status_code == 403 and "read token" in r.text
        assert "set-cookie" not in r.headers
    r = client.get("/", params={"token": TOKENS["read"]}, follow_redirects=False)
    assert r.status_code == 303
    cookie = r.headers["set-cookie"]
    assert "Max-Age=43200" in cookie and "HttpOnly" in cookie and "SameSite=strict" in cookie
    assert "Secure" not in cookie  # http://127.0.0.1:8000 (public_url) over http
    # the page renews it on each view (a wall display stays signed in)
    client.cookies.set("calwatch_token", TOKENS["read"])
    page = client.get("/")
    assert page.status_code == 200 and "Max-Age=43200" in page.headers["set-cookie"]
    # a cookie holding an admin token (set by an older version) is refused, page and API
    client.cookies.set("calwatch_token", TOKENS["admin"])
    assert client.get("/").status_code == 401
    error_of(client.get("/v1/status"), 401, "unauthorized")
    client.cookies.clear()


def test_the_cookie_is_secure_when_the_service_is_reached_over_https(
    tmp_path: Path, clock: Any
) -> None:
    from api_helpers import TOKENS

    s = example_settings(f"sqlite:///{tmp_path}/tls.db", tmp_path)
    d = build(s.model_copy(update={"public_url": "https://calwatch.example.org"}), clock=clock)
    try:
        with TestClient(d.app, raise_server_exceptions=False) as c:
            r = c.get("/", params={"token": TOKENS["read"]}, follow_redirects=False)
            assert r.status_code == 303 and "Secure" in r.headers["set-cookie"]
    finally:
        d.close()
    with TestClient(build(s, clock=clock).app, base_url="https://calwatch.test") as c:
        r = c.get("/", params={"token": TOKENS["read"]}, follow_redirects=False)
        assert "Secure" in r.headers["set-cookie"]


def test_the_access_log_never_holds_a_token(daemon: Daemon) -> None:
    lines: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            lines.append(self.format(record))

    logger = logging.getLogger("uvicorn.access")
    handler = Keep()
    logger.addHandler(handler)
    level = logger.level
    logger.setLevel(logging.INFO)
    try:
        # uvicorn's own call (protocols/http/httptools_impl.py)
        fmt = '%s - "%s %s HTTP/%s" %d'
        logger.info(fmt, "127.0.0.1:5000", "GET", "/?token=dev-read-token", "1.1", 303)
        logger.info(fmt, "127.0.0.1:5000", "GET", "/x?a=1&token=s3cr3t&b=2", "1.1", 404)
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
    assert lines[0].endswith('"GET /?token=[redacted] HTTP/1.1" 303'), lines
    assert "s3cr3t" not in lines[1] and "a=1&token=[redacted]&b=2" in lines[1]


# -- 4 and 10: frames checked from their bytes before the sampling decision -------------------


@pytest.fixture
def frames(tmp_path: Path, clock: Any) -> Iterator[tuple[Daemon, TestClient]]:
    d = build(IR.settings(tmp_path), clock=clock)
    try:
        with TestClient(d.app, raise_server_exceptions=False) as c:
            r = c.post(
                f"/v1/rigs/{IR.RIG}/calibrations?activate=true",
                json=IR.calibration_body(),
                headers=IR.auth("admin"),
            )
            assert r.status_code == 201, r.text
            yield d, c
    finally:
        d.close()


def _post_frame(c: TestClient, t: float, image: bytes, ctype: str = "image/png") -> Any:
    return c.post(
        f"/v1/rigs/{IR.RIG}/frames",
        headers=IR.auth("ingest"),
        **IR.multipart({"camera_id": "fixed", "timestamp": t}, image, ctype),
    )


def test_a_frame_of_another_size_is_422_from_its_header(frames: tuple[Daemon, TestClient]) -> None:
    d, c = frames
    other = np.zeros((720, 1280), np.uint8)  # the camera is 640x480
    err = error_of(_post_frame(c, T0, cv2.imencode(".png", other)[1].tobytes()), 422)
    assert err["code"] == "image_size_mismatch"
    assert err["details"] == {
        "width": 1280,
        "height": 720,
        "expected_width": IR.WIDTH,
        "expected_height": IR.HEIGHT,
    }
    jpeg = cv2.imencode(".jpg", np.zeros((480, 639), np.uint8))[1].tobytes()
    error_of(_post_frame(c, T0 + 1, jpeg, "image/jpeg"), 422, "image_size_mismatch")
    # the bomb (16-bit colour, 8192x8192, 391 KB -> 402 MB decoded) never reaches a decoder
    for k in range(8):
        err = error_of(_post_frame(c, T0 + 2 + k, png_bomb()), 422, "image_size_mismatch")
        assert err["details"]["width"] == 8192
    assert d.pipeline.pending == 0
    assert not [p for p in Path(d.settings.spool_dir).rglob("*.png")]
    ok = _post_frame(c, T0 + 20, IR.fixed_png())
    assert ok.status_code == 202 and ok.json()["status"] == "queued", ok.text


def _corrupt_png(png: bytes) -> bytes:
    i = png.index(b"IDAT") + 200
    return png[:i] + bytes([png[i] ^ 0xFF]) + png[i + 1 :]


def test_a_corrupt_frame_is_422_even_when_it_would_be_sampled_out(
    frames: tuple[Daemon, TestClient],
) -> None:
    _, c = frames
    png = IR.fixed_png()
    jpeg = cv2.imencode(".jpg", cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED))[
        1
    ].tobytes()
    kept = _post_frame(c, T0, png)
    assert kept.json()["status"] == "queued"
    # 10 ms later: beyond sample_hz, so a whole file is sampled out...
    assert _post_frame(c, T0 + 0.01, png).json()["status"] == "sampled_out"
    assert _post_frame(c, T0 + 0.01, jpeg, "image/jpeg").json()["status"] == "sampled_out"
    # ...and a broken one is 422 all the same
    error_of(_post_frame(c, T0 + 0.02, _corrupt_png(png)), 422, "invalid_image")
    error_of(_post_frame(c, T0 + 0.03, png[: len(png) // 2]), 422, "invalid_image")
    error_of(_post_frame(c, T0 + 0.04, jpeg[: len(jpeg) // 2], "image/jpeg"), 422, "invalid_image")
    sos = jpeg.index(b"\xff\xda")
    broken = jpeg[:20] + b"\x00" * (sos - 20) + jpeg[sos:]  # headers wiped, ends intact
    error_of(_post_frame(c, T0 + 0.05, broken, "image/jpeg"), 422, "invalid_image")


@pytest.mark.parametrize("t", [1e300, -1e300, -5.0, 2e11])
def test_a_frame_at_an_absurd_instant_is_422(frames: tuple[Daemon, TestClient], t: float) -> None:
    _, c = frames
    err = error_of(_post_frame(c, t, IR.fixed_png()), 422, "bad_input")
    assert "robot time" in err["message"]
