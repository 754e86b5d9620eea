"""The status page at /: access (cookie, ?token=, public), content, and a real browser."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from api_helpers import EXAMPLE, TOKENS
from fastapi.testclient import TestClient
from live import live_server
from status_seed import OVERHEAD_DRIFT_MM, RIG, RUN_DONE, RUN_POSES, seed

from service.config import load_settings
from service.daemon import Daemon, build

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def _daemon(tmp_path: Path, clock: Any, *, public: bool = False) -> Daemon:
    s = load_settings(EXAMPLE, {})
    s = s.model_copy(
        update={
            "database_url": f"sqlite:///{tmp_path}/page.db",
            "spool_dir": str(tmp_path / "spool"),
            "status_page": s.status_page.model_copy(update={"public": public}),
        }
    )
    d = build(s, clock=clock)
    seed(d.db, s, clock)
    return d


@pytest.fixture
def seeded(tmp_path: Path, clock: Any) -> Iterator[Daemon]:
    d = _daemon(tmp_path, clock)
    try:
        yield d
    finally:
        d.close()


def test_without_a_token_the_page_asks_for_one(seeded: Daemon) -> None:
    with TestClient(seeded.app) as c:
        r = c.get("/")
        assert r.status_code == 401
        assert 'name="token"' in r.text
        bad = c.get("/?token=not-a-token", follow_redirects=False)
        assert bad.status_code == 401 and "not one this service knows" in bad.text


def test_token_once_sets_a_cookie_that_also_opens_the_report_pages(seeded: Daemon) -> None:
    with TestClient(seeded.app) as c:
        r = c.get(f"/?token={TOKENS['read']}", follow_redirects=False)
        assert r.status_code == 303 and r.headers["location"] == "/"
        cookie = r.headers["set-cookie"]
        assert "calwatch_token=" in cookie and "HttpOnly" in cookie
        assert "samesite=strict" in cookie.lower()
        page = c.get("/")
        assert page.status_code == 200 and "Rig arm-1" in page.text
        report = c.get(f"/v1/rigs/{RIG}/calibrations/2/report", headers={"Accept": "text/html"})
        assert report.status_code == 200
        # the cookie is for reads only: an admin action still needs the header
        post = c.post(f"/v1/rigs/{RIG}/calibrations/1/activate")
        assert post.status_code == 401


def test_public_page_needs_no_token(tmp_path: Path, clock: Any) -> None:
    d = _daemon(tmp_path, clock, public=True)
    try:
        with TestClient(d.app) as c:
            r = c.get("/")
            assert r.status_code == 200
            assert 'data-gate-ok="false"' in r.text
            assert "Do not record" in r.text
    finally:
        d.close()


def test_page_content(seeded: Daemon) -> None:
    with TestClient(seeded.app) as c:
        html = c.get("/", headers={"Authorization": f"Bearer {TOKENS['read']}"}).text
    assert 'http-equiv="refresh"' in html
    # the bumped overhead camera: error tile, flagged episode, firing alert; wrist stays ok
    assert 'data-camera="overhead" data-health="error"' in html
    assert 'data-camera="wrist" data-health="ok"' in html
    assert "ep-5" in html and "fixed_tag_drift" in html
    assert 'class="threshold" data-threshold="2"' in html
    assert html.count('class="point') >= len(OVERHEAD_DRIFT_MM)
    assert "/v1/rigs/arm-1/calibrations/2/report" in html
    # each plot marks where version 2 begins
    assert html.count('class="version-change" data-version="2"') == 2
    assert "recording: ep-6" in html
    assert "Recalibration running" in html and f"pose {RUN_DONE} of {RUN_POSES}" in html
    assert f'<progress max="1" value="{RUN_DONE / RUN_POSES}">' in html


def _chromium_or_skip() -> None:
    if shutil.which("chromium") is None and not Path(CHROMIUM).exists():
        pytest.skip("Chromium is not installed (apt-get install -y chromium); .ci/run installs it")


def test_browser_shows_gate_tiles_and_drift_plot(seeded: Daemon) -> None:
    _chromium_or_skip()
    from playwright.sync_api import sync_playwright

    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "status_page.png"
    shot.unlink(missing_ok=True)
    with live_server(seeded.app) as url, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(f"{url}/?token={TOKENS['read']}")  # sets the cookie, redirects to /
            assert page.url == f"{url}/"
            gate = page.locator(f"#rig-{RIG} .gate")
            assert gate.get_attribute("data-gate-ok") == "false"
            assert "Do not record" in gate.inner_text()
            assert "fixed_tag_drift" in gate.inner_text()
            tiles = page.locator(".tile")
            assert tiles.count() == 3
            assert page.locator('.tile[data-camera="overhead"]').get_attribute("data-health") == (
                "error"
            )
            plot = page.locator('.tile[data-camera="overhead"] .plot svg.drift-plot').first
            assert plot.is_visible()
            line = plot.locator("line.threshold")
            assert line.count() == 1 and line.get_attribute("data-threshold") == "2"
            box = line.bounding_box()
            assert box is not None and box["width"] > 100
            assert plot.locator("circle.point.flagged").count() == 1
            assert page.locator("table.alerts tr.alert").count() == 1
            assert page.locator(".recalibration.running progress").count() == 1
            page.screenshot(path=str(shot), full_page=True)
        finally:
            browser.close()
    assert shot.stat().st_size > 10_000
