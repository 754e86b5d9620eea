"""A bounded schemathesis run over the OpenAPI schema: no input gives a 5xx.

Runs as the admin (so every operation reaches its handler, not just auth) against a database
holding an active version and an episode, so that valid ids also lead somewhere.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator

import pytest
import schemathesis
from api_helpers import auth, import_body
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings

from service.daemon import Daemon


@pytest.fixture
def api_schema(daemon: Daemon) -> Iterator[schemathesis.BaseSchema]:
    with TestClient(daemon.app) as c:
        r = c.post(
            "/v1/rigs/arm-1/calibrations?activate=true", json=import_body(), headers=auth("admin")
        )
        assert r.status_code == 201
        r = c.post(
            "/v1/rigs/arm-1/episodes",
            json={"episode_id": "ep-1", "started_at": 1.0},
            headers=auth("ingest"),
        )
        assert r.status_code == 201
    yield schemathesis.openapi.from_asgi("/openapi.json", daemon.app)


def test_no_input_gives_a_server_error(api_schema: schemathesis.BaseSchema) -> None:
    """Every operation, positive and negative cases, a bounded number of examples each."""
    from hypothesis import given
    from hypothesis import strategies as st

    failures: list[str] = []
    statuses: Counter[int] = Counter()
    operations = [r.ok() for r in api_schema.get_all_operations()]
    assert len(operations) >= 14
    known = {"rig": "arm-1", "version_id": 1, "episode": "ep-1", "cam": "overhead"}
    for op in operations:
        names = {p.name for p in op.path_parameters}
        strategies = [
            op.as_strategy(schemathesis.GenerationMode.POSITIVE),
            op.as_strategy(schemathesis.GenerationMode.NEGATIVE),
        ]
        if names:  # also aim at what exists, so handlers run past their lookups
            strategies.append(
                op.as_strategy(
                    schemathesis.GenerationMode.POSITIVE,
                    path_parameters={k: v for k, v in known.items() if k in names},
                )
            )

        @given(case=st.one_of(strategies))
        @settings(
            max_examples=15,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            derandomize=True,
            database=None,
        )
        def run(case) -> None:
            response = case.call(headers=auth("admin"))
            statuses[response.status_code] += 1
            if response.status_code >= 500:
                failures.append(f"{case.method} {case.formatted_path}: {response.text[:300]}")
            elif response.status_code >= 400 and "json" in response.headers.get("content-type", ""):
                assert set(response.json()["error"]) == {"code", "message", "details"}

        run()
    assert failures == []
    # The run reached handlers, not only validation: successes and lookups both happened.
    assert statuses[200] + statuses[201] > 20 and statuses[404] > 0, statuses
