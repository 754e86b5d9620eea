"""GET .../calibrations/{id}/report: JSON, and the HTML page with every plot."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from api_helpers import EXAMPLE, auth, import_body
from fastapi.testclient import TestClient
from intrinsics_sim import render_views, with_640x480_wrist

from service.calibration.report import PLOTS
from service.config import load_settings
from service.daemon import Daemon, build

RIG = "arm-1"


@pytest.fixture(scope="module")
def pngs() -> list[tuple[str, bytes]]:
    spec = load_settings(EXAMPLE, {}).rigs[0].board.spec()  # type: ignore[union-attr]
    return [(f"view-{i}.png", b) for i, b in enumerate(render_views(spec, 8, seed=3))]


@pytest.fixture
def d640(tmp_path: Path, clock: Any) -> Iterator[Daemon]:
    """SQLite: the version's report round trip on both databases is test_intrinsics_job's."""
    s = with_640x480_wrist(load_settings(EXAMPLE, {}))
    url = f"sqlite:///{tmp_path}/report.db"
    d = build(
        s.model_copy(update={"database_url": url, "spool_dir": str(tmp_path / "spool")}),
        clock=clock,
    )
    try:
        yield d
    finally:
        d.close()


def _plots(html: str) -> dict[str, str]:
    """data-plot name -> the figure's markup."""
    return dict(re.findall(r'<figure data-plot="([a-z_]+)">(.*?)</figure>', html, flags=re.S))


def test_intrinsics_version_report_json_and_html(
    d640: Daemon, pngs: list[tuple[str, bytes]]
) -> None:
    with TestClient(d640.app) as c:
        files = [("images[]", (n, b, "image/png")) for n, b in pngs]
        job_id = c.post(
            f"/v1/rigs/{RIG}/cameras/wrist/intrinsics", files=files, headers=auth("admin")
        ).json()["job_id"]
        assert d640.app.state.jobs.join(60.0)
        job = c.get(f"/v1/jobs/{job_id}", headers=auth("read")).json()
        assert job["state"] == "succeeded", job["error"]
        url = job["links"]["report"]

        rep = c.get(url, headers=auth("read"))
        assert rep.status_code == 200 and rep.headers["content-type"].startswith("application/json")
        body = rep.json()
        assert body["version_id"] == job["result_version"] and body["source"] == "intrinsics"
        assert body["passed"] is True
        solve = body["validation"]["intrinsics"]
        assert solve["n_views"] == 8 and solve["rejected"] == []
        assert 0 < solve["rms_px"] < 0.3 and solve["coverage"]["fraction"] > 0.4
        views = body["report"]["per_view_rms_px"]["wrist"]
        assert [v["name"] for v in views] == [n for n, _ in pngs]
        assert body["report"]["uncertainties"]["fx"]["unit"] == "px"

        page = c.get(url, headers={**auth("read"), "Accept": "text/html"})
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        plots = _plots(page.text)
        assert set(plots) == set(PLOTS)
        for name, markup in plots.items():
            assert "<svg" in markup and "</svg>" in markup, name
        assert f"Version {job['result_version']} of {RIG}" in page.text


def test_imported_version_has_a_report_page_too(client: TestClient) -> None:
    v = client.post(
        f"/v1/rigs/{RIG}/calibrations", json=import_body(), headers=auth("admin")
    ).json()
    url = f"/v1/rigs/{RIG}/calibrations/{v['id']}/report"
    body = client.get(url, headers=auth("read")).json()
    assert body["source"] == "import" and body["passed"] is None
    assert {x["camera_id"] for x in body["cameras"]} == {"wrist", "overhead", "side"}
    page = client.get(url, headers={**auth("read"), "Accept": "text/html,application/xhtml+xml"})
    assert page.status_code == 200
    assert set(_plots(page.text)) == set(PLOTS)
    assert "wrist rms_px" in page.text
    missing = client.get(f"/v1/rigs/{RIG}/calibrations/999/report", headers=auth("read"))
    assert missing.status_code == 404 and missing.json()["error"]["code"] == "not_found"
    assert client.get(url).status_code == 401


def test_report_of_an_unknown_rig_is_404(client: TestClient) -> None:
    r = client.get("/v1/rigs/nope/calibrations/1/report", headers=auth("read"))
    assert r.status_code == 404
