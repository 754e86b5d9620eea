"""Fuzzing the HTML pages and the robot-states ``links``/``joints`` maps: never a 5xx.

On SQLite and PostgreSQL (``db_url``; PostgreSQL refuses a NUL in text, which SQLite keeps), a
daemon built from a config whose ``wrist`` camera rides on link ``head``:

- ``POST /v1/rigs/{rig}/robot-states`` from a hand-written strategy: ``links`` maps whose keys
  are the known link, unknown names, NUL, unicode, 65+ characters, and whose values are valid
  poses, non-rigid matrices, wrong shapes, NaN, strings; ``joints`` maps of any values (the
  route does not take joints: API.md's joints are not built, so each is refused 422); a
  timestamp of any float and an episode id of any text. Every answer is 202 or a 4xx with
  API.md's error body, and some are each (the run reached acceptance and refusal);
- the HTML pages, ``/`` (any ``token`` query, cookie, Accept) and a version's report with
  ``Accept: text/html`` (any version id, rig id, extra query), between posts of episodes and
  states with odd but valid ids, so that the pages render what the fuzz wrote. Every page
  answer is below 500 with API.md's error body where it is JSON, and both pages answer 200
  some of the time and 401 some of the time.

Bounded: ``EXAMPLES`` (``PAGE_EXAMPLES`` for the pages) examples, derandomized.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
import pytest
import rel_helpers as rh
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from service.api.auth import TOKEN_COOKIE
from service.config import load_settings
from service.daemon import Daemon, build

EXAMPLES = 60
PAGE_EXAMPLES = 30  # each renders a page: ~0.4 s
RIG = "rig-01"
LINK = "head"

FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=list(HealthCheck),
    derandomize=True,
    database=None,
)


@pytest.fixture
def daemon(db_url: str, tmp_path: Path) -> Iterator[Daemon]:
    doc = rh.fleet_config(db_url, tmp_path / "spool")
    for cam in doc["rigs"][0]["cameras"]:
        if cam["id"] == "wrist":
            cam["link"] = LINK
    d = build(load_settings(rh.write_config(tmp_path / "calwatch.yaml", doc), {}))
    try:
        yield d
    finally:
        d.close()


def _error_body_ok(r: Any) -> bool:
    if r.status_code < 400 or "json" not in r.headers.get("content-type", ""):
        return True
    body = r.json()
    return isinstance(body, dict) and set(body.get("error", {})) == {"code", "message", "details"}


def _seed(c: TestClient) -> str:
    r = c.post(
        f"/v1/rigs/{RIG}/calibrations?activate=true",
        json=rh.calibration_body(),
        headers=rh.auth("admin"),
    )
    assert r.status_code == 201, r.text
    r = c.post(
        f"/v1/rigs/{RIG}/episodes",
        json={"episode_id": "ep-1", "started_at": rh.T0},
        headers=rh.auth("ingest"),
    )
    assert r.status_code == 201, r.text
    return str(c.get(f"/v1/rigs/{RIG}/calibrations/active", headers=rh.auth("read")).json()["id"])


_numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**20), 10**20),
    st.text(max_size=8),
    st.none(),
    st.booleans(),
)
_RIGID = {"translation": [0.1, 0.2, 0.3], "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0]}
_pose = st.one_of(
    st.just(_RIGID),
    st.just({"matrix": np.eye(4).tolist()}),
    st.lists(st.lists(_numbers, min_size=4, max_size=4), min_size=4, max_size=4).map(
        lambda m: {"matrix": m}
    ),
    st.fixed_dictionaries(
        {
            "translation": st.lists(_numbers, min_size=0, max_size=4),
            "quaternion_xyzw": st.lists(_numbers, min_size=0, max_size=5),
        }
    ),
    st.dictionaries(st.text(max_size=12), _numbers, max_size=3),
    _numbers,
    st.lists(_numbers, max_size=4),
)
_link_name = st.one_of(
    st.just(LINK),
    st.sampled_from(["ee", "base", "head\x00", "he\x00ad", "a" * 65, "../x", "tête", ""]),
    st.text(max_size=70),
)
_links = st.dictionaries(_link_name, _pose, max_size=4)
_joints = st.dictionaries(st.text(max_size=20), _numbers, max_size=4)


def _state() -> st.SearchStrategy[dict[str, Any]]:
    return st.fixed_dictionaries(
        {
            "timestamp": st.one_of(
                st.floats(rh.T0, rh.T0 + 100), st.floats(allow_nan=False), st.just(rh.T0 + 1)
            ),
            "T_base_ee": st.one_of(st.just(_RIGID), _pose),
        },
        optional={
            "links": st.one_of(_links, _numbers),
            "joints": st.one_of(_joints, _numbers),
            "episode_id": st.one_of(st.just("ep-1"), st.text(max_size=20)),
        },
    )


def test_robot_states_links_and_joints_maps_never_give_a_5xx(daemon: Daemon) -> None:
    failures: list[str] = []
    statuses: Counter[int] = Counter()
    with TestClient(daemon.app, raise_server_exceptions=False) as c:
        _seed(c)

        @given(states=st.lists(_state(), min_size=1, max_size=4))
        @FUZZ
        def run(states: list[dict[str, Any]]) -> None:
            body = json.dumps({"states": states}, allow_nan=True)
            r = c.post(
                f"/v1/rigs/{RIG}/robot-states",
                content=body.encode(),
                headers={**rh.auth("ingest"), "content-type": "application/json"},
            )
            statuses[r.status_code] += 1
            if r.status_code >= 500 or not _error_body_ok(r):
                failures.append(f"{r.status_code} {r.text[:200]} for {body[:300]}")
            if r.status_code == 202 and any("joints" in s for s in states):
                failures.append(f"joints accepted though not built: {body[:300]}")

        run()
        # the known link with a rigid pose is stored; the same with a NUL in the name is a 422
        ok = c.post(
            f"/v1/rigs/{RIG}/robot-states",
            json={"states": [{"timestamp": rh.T0, "T_base_ee": _RIGID, "links": {LINK: _RIGID}}]},
            headers=rh.auth("ingest"),
        )
        nul = c.post(
            f"/v1/rigs/{RIG}/robot-states",
            json={
                "states": [{"timestamp": rh.T0, "T_base_ee": _RIGID, "links": {"h\x00": _RIGID}}]
            },
            headers=rh.auth("ingest"),
        )
    assert failures == [], failures[:10]
    assert ok.status_code == 202, ok.text
    assert nul.status_code == 422 and _error_body_ok(nul), nul.text
    assert statuses[202] > 0 and statuses[422] > 0, statuses


_ids = st.from_regex(r"\A[A-Za-z0-9][A-Za-z0-9_.:-]{0,30}\Z", fullmatch=True)
_query = st.dictionaries(
    st.sampled_from(["token", "rig", "since", "limit", "x", "camera"]),
    st.one_of(st.text(max_size=30), st.sampled_from([rh.TOKENS["read"], rh.TOKENS["admin"]])),
    max_size=3,
)
_accept = st.sampled_from(["text/html", "*/*", "application/json", "text/html;q=0.1", ""])


def test_html_pages_never_give_a_5xx(daemon: Daemon) -> None:
    failures: list[str] = []
    statuses: Counter[tuple[str, int]] = Counter()
    with TestClient(daemon.app, raise_server_exceptions=False) as c:
        version = _seed(c)

        @given(
            page=st.sampled_from(["status", "report"]),
            query=_query,
            accept=_accept,
            auth=st.sampled_from(["header", "cookie", "none", "wrong"]),
            version_id=st.one_of(st.just(version), st.text(max_size=12), st.integers()),
            rig=st.one_of(st.just(RIG), st.text(max_size=12)),
            episode=_ids,
            t=st.floats(rh.T0 - 10, rh.T0 + 1e5),
        )
        @settings(FUZZ, max_examples=PAGE_EXAMPLES)
        def run(
            page: str,
            query: dict[str, str],
            accept: str,
            auth: str,
            version_id: Any,
            rig: str,
            episode: str,
            t: float,
        ) -> None:
            # data the pages then render: an episode with an odd (valid) id and a state
            c.post(
                f"/v1/rigs/{RIG}/episodes",
                json={"episode_id": episode, "started_at": t},
                headers=rh.auth("ingest"),
            )
            headers: dict[str, str] = {"accept": accept} if accept else {}
            c.cookies.clear()
            if auth == "header":
                headers.update(rh.auth("read"))
            elif auth == "wrong":
                headers["Authorization"] = "Bearer <script>"
            elif auth == "cookie":
                c.cookies.set(TOKEN_COOKIE, rh.TOKENS["read"])
            if page == "status":
                url = "/"
            else:
                url = f"/v1/rigs/{quote(rig, safe='')}/calibrations/{quote(str(version_id), safe='')}/report"
                headers.setdefault("accept", "text/html")
            r = c.get(url, params=query, headers=headers)
            statuses[(page, r.status_code)] += 1
            if r.status_code >= 500 or not _error_body_ok(r):
                failures.append(f"{url} {query} {headers}: {r.status_code} {r.text[:200]}")

        run()
    assert failures == [], failures[:10]
    assert statuses[("status", 200)] > 0 and statuses[("report", 200)] > 0, statuses
    assert any(s == 401 for _, s in statuses), statuses
