"""Sinks: bodies (webhook, Slack Block Kit limits, Alertmanager's postableAlerts) and outcomes."""

from __future__ import annotations

import base64
import json
import logging
from collections.abc import Callable
from typing import Any

import httpx
import jsonschema_rs
import pytest
from alert_fakes import FakeClock

from service.alerts.events import AlertEvent, EventType, Links
from service.alerts.rules import Alert, AlertKind, Severity
from service.alerts.signing import WebhookSecret
from service.alerts.sinks import (
    AlertmanagerSink,
    LogSink,
    OutcomeKind,
    SlackSink,
    WebhookSink,
    parse_retry_after,
    sinks_from_config,
    slack_body,
)
from service.errors import InvalidConfig

SECRET = "whsec_" + base64.b64encode(b"k" * 32).decode()
LINKS = Links(base_url="http://calwatch.local:8080/")


def alert(**kw: Any) -> Alert:
    base: dict[str, Any] = dict(
        id="al-1",
        rig_id="arm-1",
        camera_id="overhead",
        kind=AlertKind.FIXED_TAG_DRIFT,
        severity=Severity.WARNING,
        summary="overhead: fixed-tag drift 2.6 mm (threshold 2 mm)",
        started_at=1_765_000_000.0,
        value=2.6,
        threshold=2.0,
        unit="mm",
        episode_id="ep-7",
    )
    base.update(kw)
    return Alert(**base)


def firing(**kw: Any) -> AlertEvent:
    return AlertEvent.of(alert(**kw), EventType.FIRING, 1_765_000_000.0)


def client(handler: Callable[[httpx.Request], httpx.Response]) -> httpx.Client:
    return httpx.Client(transport=httpx.MockTransport(handler))


# webhook --------------------------------------------------------------------------------------


def test_webhook_body_is_api_md_s() -> None:
    seen: list[httpx.Request] = []

    def handler(req: httpx.Request) -> httpx.Response:
        seen.append(req)
        return httpx.Response(204)

    sink = WebhookSink(
        name="wh",
        url="http://rx/hook",
        secret=WebhookSecret.parse(SECRET),
        links=LINKS,
        client=client(handler),
        clock=FakeClock(),
    )
    assert sink.deliver(firing()).kind is OutcomeKind.DELIVERED
    body = json.loads(seen[0].content)
    assert body["type"] == "calwatch.alert.firing"
    assert body["timestamp"] == "2025-12-06T05:46:40.000Z"
    assert set(body["data"]) == {
        "id",
        "rig_id",
        "camera_id",
        "kind",
        "severity",
        "summary",
        "value",
        "threshold",
        "unit",
        "episode_id",
        "started_at",
        "resolved_at",
        "links",
    }
    assert body["data"]["links"] == {
        "status": "http://calwatch.local:8080/v1/status",
        "episode": "http://calwatch.local:8080/v1/rigs/arm-1/episodes/ep-7",
    }
    assert seen[0].headers["webhook-id"] == "al-1.firing"
    assert seen[0].headers["content-type"] == "application/json"


@pytest.mark.parametrize(
    ("status", "headers", "kind", "retry_after"),
    [
        (200, {}, OutcomeKind.DELIVERED, None),
        (410, {}, OutcomeKind.GONE, None),
        (429, {"retry-after": "120"}, OutcomeKind.RETRY, 120.0),
        (503, {"retry-after": "Sat, 06 Dec 2025 05:47:40 GMT"}, OutcomeKind.RETRY, 60.0),
        (500, {}, OutcomeKind.RETRY, None),
        (400, {}, OutcomeKind.RETRY, None),  # Standard Webhooks: retry every non-2xx but 410
        (301, {"location": "http://elsewhere/"}, OutcomeKind.RETRY, None),  # never followed
    ],
)
def test_webhook_outcomes(
    status: int, headers: dict[str, str], kind: OutcomeKind, retry_after: float | None
) -> None:
    sink = WebhookSink(
        name="wh",
        url="http://rx/hook",
        secret=WebhookSecret.parse(SECRET),
        links=LINKS,
        client=client(lambda r: httpx.Response(status, headers=headers)),
        clock=FakeClock(),
    )
    out = sink.deliver(firing())
    assert (out.kind, out.retry_after_s, out.status) == (kind, retry_after, status)


def test_transport_errors_are_retried_not_raised() -> None:
    def handler(req: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("connection refused", request=req)

    sink = WebhookSink(
        name="wh",
        url="http://rx/hook",
        secret=WebhookSecret.parse(SECRET),
        links=LINKS,
        client=client(handler),
        clock=FakeClock(),
    )
    out = sink.deliver(firing())
    assert out.kind is OutcomeKind.RETRY and "ConnectError" in out.detail


def test_retry_after_forms() -> None:
    assert parse_retry_after(None, 0.0) is None
    assert parse_retry_after("  7 ", 0.0) == 7.0
    assert parse_retry_after("garbage", 0.0) is None
    assert parse_retry_after("-5", 0.0) == 0.0


# Slack ----------------------------------------------------------------------------------------


def check_block_kit(body: dict[str, Any]) -> None:
    """Slack's structural limits for an incoming-webhook message (Block Kit reference)."""
    assert isinstance(body.get("text"), str) and 0 < len(body["text"]) <= 40000
    blocks = body["blocks"]
    assert isinstance(blocks, list) and 1 <= len(blocks) <= 50
    for b in blocks:
        assert b["type"] in {"header", "section", "context", "divider", "actions"}
        if b["type"] == "header":
            assert b["text"]["type"] == "plain_text" and 1 <= len(b["text"]["text"]) <= 150
        elif b["type"] == "section":
            assert "text" in b or "fields" in b
            if "text" in b:
                assert b["text"]["type"] in {"mrkdwn", "plain_text"}
                assert 1 <= len(b["text"]["text"]) <= 3000
            fields = b.get("fields", [])
            assert len(fields) <= 10
            for f in fields:
                assert f["type"] in {"mrkdwn", "plain_text"} and 1 <= len(f["text"]) <= 2000
        elif b["type"] == "context":
            assert 1 <= len(b["elements"]) <= 10
            for e in b["elements"]:
                assert e["type"] in {"mrkdwn", "plain_text"} and 1 <= len(e["text"]) <= 3000


@pytest.mark.parametrize("summary_len", [10, 2999, 3000, 10_000, 60_000])
def test_slack_body_stays_within_block_kit_limits(summary_len: int) -> None:
    ev = firing(
        summary="x" * summary_len, episode_id="e" * 128, rig_id="r" * 64, camera_id="c" * 64
    )
    body = slack_body(ev, LINKS)
    check_block_kit(body)
    section = body["blocks"][1]["text"]["text"]
    assert section.endswith("…") == (summary_len > 2990)


def test_slack_body_shows_camera_value_threshold_episode_and_links() -> None:
    body = slack_body(firing(), LINKS)
    flat = json.dumps(body)
    for part in ["overhead", "2.6 mm / 2 mm", "ep-7", "/v1/status", "/v1/rigs/arm-1/episodes/ep-7"]:
        assert part in flat
    resolved = AlertEvent.of(
        alert(resolved_at=1_765_000_100.0), EventType.RESOLVED, 1_765_000_100.0
    )
    assert slack_body(resolved, LINKS)["text"].startswith("[RESOLVED]")


def test_slack_escapes_its_control_characters() -> None:
    body = slack_body(firing(summary="a <b> & c"), LINKS)
    assert "a &lt;b&gt; &amp; c" in body["blocks"][1]["text"]["text"]


@pytest.mark.parametrize(
    ("status", "kind"),
    [
        (200, OutcomeKind.DELIVERED),
        (400, OutcomeKind.PERMANENT),
        (404, OutcomeKind.PERMANENT),
        (403, OutcomeKind.PERMANENT),
        (410, OutcomeKind.GONE),
        (429, OutcomeKind.RETRY),
        (500, OutcomeKind.RETRY),
    ],
)
def test_slack_outcomes(status: int, kind: OutcomeKind) -> None:
    headers = {"retry-after": "30"} if status == 429 else {}
    sink = SlackSink(
        name="slack",
        url="https://hooks.slack.test/x",
        links=LINKS,
        client=client(lambda r: httpx.Response(status, headers=headers, text="invalid_blocks")),
        clock=FakeClock(),
    )
    out = sink.deliver(firing())
    assert out.kind is kind
    if status == 429:
        assert out.retry_after_s == 30.0


# Alertmanager ---------------------------------------------------------------------------------

# postableAlerts from Alertmanager's published OpenAPI v2 spec (api/v2/openapi.yaml,
# definitions postableAlerts, postableAlert, alert, labelSet), written out as JSON Schema.
POSTABLE_ALERTS_SCHEMA: dict[str, Any] = {
    "type": "array",
    "items": {
        "allOf": [
            {
                "type": "object",
                "properties": {
                    "startsAt": {"type": "string", "format": "date-time"},
                    "endsAt": {"type": "string", "format": "date-time"},
                    "annotations": {"$ref": "#/$defs/labelSet"},
                },
            },
            {
                "type": "object",
                "properties": {
                    "labels": {"$ref": "#/$defs/labelSet"},
                    "generatorURL": {"type": "string", "format": "uri"},
                },
                "required": ["labels"],
            },
        ]
    },
    "$defs": {"labelSet": {"type": "object", "additionalProperties": {"type": "string"}}},
}


def am_sink(
    handler: Callable[[httpx.Request], httpx.Response], clock: FakeClock
) -> AlertmanagerSink:
    return AlertmanagerSink(
        name="am", url="http://am:9093/", links=LINKS, client=client(handler), clock=clock
    )


def test_alertmanager_body_validates_against_postable_alerts() -> None:
    seen: list[httpx.Request] = []

    def handler(req: httpx.Request) -> httpx.Response:
        seen.append(req)
        return httpx.Response(200)

    clock = FakeClock(1_765_000_030.0)
    sink = am_sink(handler, clock)
    rig_wide = alert(
        id="al-2", camera_id=None, kind=AlertKind.RECALIBRATION_FAILED, episode_id=None
    )
    resolved = alert(id="al-3", resolved_at=1_765_000_020.0)
    assert sink.resend([alert(), rig_wide], [resolved]).kind is OutcomeKind.DELIVERED
    assert seen[0].url == "http://am:9093/api/v2/alerts"
    body = json.loads(seen[0].content)
    validator = jsonschema_rs.validator_for(POSTABLE_ALERTS_SCHEMA, validate_formats=True)
    validator.validate(body)
    assert not validator.is_valid([{"annotations": {}}])  # the schema does refuse a bad body
    first = body[0]
    assert first["labels"] == {
        "alertname": "CalwatchFixedTagDrift",
        "rig": "arm-1",
        "camera": "overhead",
        "kind": "fixed_tag_drift",
        "severity": "warning",
    }
    assert first["annotations"] == {"summary": alert().summary}
    assert first["endsAt"] == "2025-12-06T05:51:10.000Z"  # now + 4 x 60 s: renewed by re-sends
    assert "camera" not in body[1]["labels"]
    assert body[2]["endsAt"] == "2025-12-06T05:47:00.000Z"  # resolved_at
    assert first["generatorURL"].endswith("/v1/rigs/arm-1/episodes/ep-7")


def test_alertmanager_4xx_is_permanent() -> None:
    out = am_sink(lambda r: httpx.Response(400, text="bad"), FakeClock()).deliver(firing())
    assert out.kind is OutcomeKind.PERMANENT


# log and config --------------------------------------------------------------------------------


def test_log_sink_writes_one_structured_line(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="calwatch.alerts"):
        assert LogSink(name="log", links=LINKS).deliver(firing()).kind is OutcomeKind.DELIVERED
    (rec,) = caplog.records
    assert rec.levelno == logging.WARNING
    line = json.loads(rec.getMessage())
    assert line["event_id"] == "al-1.firing" and line["data"]["kind"] == "fixed_tag_drift"


def test_sinks_from_config() -> None:
    sinks = sinks_from_config(
        [
            {"kind": "log"},
            {"kind": "webhook", "url": "https://rx/h", "secret": SECRET},
            {"kind": "webhook", "name": "webhook-2", "url": "https://rx/h2", "secret": SECRET},
            {"kind": "alertmanager", "url": "http://am:9093"},
            {"kind": "slack", "url": "https://hooks/x"},
        ],
        links=LINKS,
        client=client(lambda r: httpx.Response(200)),
        clock=FakeClock(),
    )
    assert list(sinks) == ["log", "webhook", "webhook-2", "alertmanager", "slack"]


@pytest.mark.parametrize(
    ("entry", "key"),
    [
        ({"kind": "email"}, "alerts[0].kind"),
        ({"kind": "log", "name": "first"}, "alerts[0].name"),
        ({"kind": "slack"}, "alerts[0].url"),
        ({"kind": "webhook", "url": "https://x"}, "alerts[0].secret"),
        ({"kind": "webhook", "url": "https://x", "secret": "nope"}, "alerts[0].secret"),
        (
            {"kind": "alertmanager", "url": "http://x", "resend_interval_s": 0},
            "alerts[0].resend_interval_s",
        ),
    ],
)
def test_bad_sink_config_names_the_key(entry: dict[str, Any], key: str) -> None:
    with pytest.raises(InvalidConfig) as e:
        sinks_from_config(
            [{"kind": "log", "name": "first"}, entry],
            links=LINKS,
            client=client(lambda r: httpx.Response(200)),
            clock=FakeClock(),
        )
    assert e.value.key == key.replace("alerts[0]", "alerts[1]")


def test_sinks_from_the_config_model() -> None:
    from service.config import AlertSinkConfig

    entries = [
        AlertSinkConfig(kind="webhook", url="https://rx/h", secret=SECRET),
        AlertSinkConfig(kind="log"),
    ]
    sinks = sinks_from_config(
        [e.model_dump() for e in entries],
        links=LINKS,
        client=client(lambda r: httpx.Response(200)),
        clock=FakeClock(),
    )
    assert list(sinks) == [e.sink_name for e in entries]


def test_the_shared_client_has_bounded_timeouts() -> None:
    from service.alerts.sinks import make_client

    c = make_client(httpx.MockTransport(lambda r: httpx.Response(200)))
    t = c.timeout
    assert all(v is not None and 0 < v <= 10.0 for v in (t.connect, t.read, t.write, t.pool))
    assert c.follow_redirects is False
