"""Issue 14's numbers against a real ``calwatch serve --access-log`` (SQLite): anonymous 150 MB
bodies and PNG bombs leave its memory flat, the access log holds no token, a TLS proxy's
``X-Forwarded-Proto`` makes the cookie Secure, a NUL keeps the connection.

The bench (``python -m bench hardening``) prints the same figures.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from hardening_helpers import anonymous_posts, bomb_posts

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reliability"))
import rel_helpers as H  # noqa: N812

pytest.importorskip("psutil")

RIG = "rig-01"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[H.Server]:
    tmp = tmp_path_factory.mktemp("hardening")
    cfg = H.write_config(
        tmp / "calwatch.yaml", H.fleet_config(f"sqlite:///{tmp}/calwatch.db", tmp / "spool")
    )
    srv = H.Server(
        cfg,
        tmp / "serve.log",
        command=[str(H.CALWATCH), "serve", "--config", str(cfg), "--access-log"],
    )
    try:
        r = srv.request("POST", f"/v1/rigs/{RIG}/calibrations?activate=true", "admin",
                        json=H.calibration_body())  # fmt: skip
        assert r.status_code == 201, r.text
        yield srv
    finally:
        srv.stop()


def test_anonymous_150_mb_bodies_are_401_at_once_and_cost_no_memory(server: H.Server) -> None:
    for path in (f"/v1/rigs/{RIG}/episodes", f"/v1/rigs/{RIG}/robot-states"):
        got = anonymous_posts("127.0.0.1", server.port, server.proc.pid, path)
        assert got.statuses == [401] * 4, got
        # issue 14's acceptance is 0.2 s (python -m bench hardening measures it); a slow
        # phase of this VM doubles times, so the test's bound is looser
        assert max(got.seconds) < 1.0, got.seconds
        assert got.growth_mib < 50, got


def test_png_bombs_are_refused_from_their_header_with_memory_flat(server: H.Server) -> None:
    got, codes = bomb_posts(
        server.url, server.proc.pid, RIG, "fixed-a", H.TOKENS["ingest"], t0=H.T0
    )
    assert got.statuses == [422] * 8 and set(codes) == {"image_size_mismatch"}, codes
    assert got.growth_mib < 50, got


def test_the_access_log_never_holds_the_token(server: H.Server) -> None:
    r = server.client.get("/", params={"token": H.TOKENS["read"]}, follow_redirects=False)
    assert r.status_code == 303
    log = server.tail(100_000)
    assert "GET /?token=[redacted] HTTP/1.1" in log, log[-2000:]
    assert H.TOKENS["read"] not in log


def test_a_tls_proxy_makes_the_cookie_secure(server: H.Server) -> None:
    plain = server.client.get("/", params={"token": H.TOKENS["read"]}, follow_redirects=False)
    assert "Secure" not in plain.headers["set-cookie"]
    # uvicorn takes X-Forwarded-Proto from the proxies of FORWARDED_ALLOW_IPS (127.0.0.1)
    r = server.client.get(
        "/",
        params={"token": H.TOKENS["read"]},
        headers={"X-Forwarded-Proto": "https"},
        follow_redirects=False,
    )
    assert r.status_code == 303 and "Secure" in r.headers["set-cookie"]


def test_a_nul_is_422_and_the_connection_stays_usable(server: H.Server) -> None:
    with httpx.Client(base_url=server.url, timeout=10.0, trust_env=False) as c:
        for q in ("camera=a%00b", "kind=a%00b"):
            r = c.get(f"/v1/rigs/{RIG}/drift?{q}", headers=H.auth("read"))
            assert r.status_code == 422 and r.json()["error"]["code"] == "bad_input"
            assert c.get("/v1/rigs", headers=H.auth("read")).status_code == 200


def test_on_postgresql_a_nul_is_422_and_the_connection_stays_usable(
    db_url: str, tmp_path: Path
) -> None:
    if not db_url.startswith("postgresql"):
        pytest.skip("SQLite: the module's server above")
    cfg = H.write_config(tmp_path / "calwatch.yaml", H.fleet_config(db_url, tmp_path / "spool"))
    srv = H.Server(cfg, tmp_path / "serve.log")
    eye = {"matrix": [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]}
    try:
        with httpx.Client(base_url=srv.url, timeout=10.0, trust_env=False) as c:
            for q in ("camera=a%00b", "kind=a%00b"):
                r = c.get(f"/v1/rigs/{RIG}/drift?{q}", headers=H.auth("read"))
                assert r.status_code == 422 and r.json()["error"]["code"] == "bad_input"
                assert c.get("/v1/rigs", headers=H.auth("read")).status_code == 200
            state = {"timestamp": H.T0, "T_base_ee": eye, "links": {"he\x00ad": eye}}
            r = c.post(f"/v1/rigs/{RIG}/robot-states", json={"states": [state]},
                       headers=H.auth("ingest"))  # fmt: skip
            assert r.status_code == 422, r.text
            assert c.get("/v1/rigs", headers=H.auth("read")).status_code == 200
        assert "DataError" not in srv.tail(100_000)
    finally:
        srv.stop()
