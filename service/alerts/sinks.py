"""Where alert events go: a signed webhook, Alertmanager, Slack, the log.

Every sink takes an ``httpx.Client`` (tests inject a ``MockTransport``; the daemon passes one
with bounded timeouts) and a clock, sends one event, and answers an :class:`Outcome` instead
of raising: ``delivered``, ``retry`` (with the receiver's ``Retry-After``), ``permanent`` (this
event will never be accepted) or ``gone`` (410: the destination no longer exists; the worker
disables the sink).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from email.utils import parsedate_to_datetime
from enum import StrEnum
from typing import Any, ClassVar, Protocol

import httpx

from service.alerts.events import AlertEvent, EventType, Links, iso8601, webhook_body
from service.alerts.ordering import Ordering
from service.alerts.rules import Alert, AlertState, Severity
from service.alerts.signing import WebhookSecret, signed_headers
from service.errors import InvalidConfig

Clock = Callable[[], float]

#: connect, write and pool waits and the wait for each read; the daemon's default client.
DEFAULT_TIMEOUT = httpx.Timeout(connect=3.0, read=10.0, write=10.0, pool=3.0)
USER_AGENT = "calwatch-alerts/1"

log = logging.getLogger("calwatch.alerts")


def make_client(transport: httpx.BaseTransport | None = None) -> httpx.Client:
    """The client sinks share: bounded timeouts, no redirects followed, no proxies from env."""
    return httpx.Client(
        timeout=DEFAULT_TIMEOUT, transport=transport, follow_redirects=False, trust_env=False
    )


class OutcomeKind(StrEnum):
    DELIVERED = "delivered"
    RETRY = "retry"
    PERMANENT = "permanent"
    GONE = "gone"


@dataclass(frozen=True, slots=True, kw_only=True)
class Outcome:
    """What one attempt gave. ``retry_after_s``: the receiver asked to wait that long."""

    kind: OutcomeKind
    detail: str = ""
    status: int | None = None
    retry_after_s: float | None = None


class Sink(Protocol):
    """One configured destination."""

    @property
    def name(self) -> str:
        """Unique among the configured sinks; outbox entries name their sink by it."""

    def deliver(self, event: AlertEvent) -> Outcome:
        """One attempt; never raises for what the receiver or the network did."""


def parse_retry_after(value: str | None, now: float) -> float | None:
    """``Retry-After`` as seconds from ``now``: delta-seconds or an HTTP date; None if absent."""
    if value is None:
        return None
    text = value.strip()
    try:
        seconds = float(text)
    except ValueError:
        try:
            seconds = parsedate_to_datetime(text).timestamp() - now
        except (TypeError, ValueError, IndexError, OverflowError):
            return None
    if not math.isfinite(seconds):
        return None
    return max(0.0, seconds)


def _post(
    client: httpx.Client, url: str, body: bytes, headers: Mapping[str, str]
) -> httpx.Response:
    return client.post(
        url,
        content=body,
        headers={"content-type": "application/json", "user-agent": USER_AGENT, **headers},
        follow_redirects=False,
    )


def _transport_failure(exc: httpx.HTTPError) -> Outcome:
    kind = "timed out" if isinstance(exc, httpx.TimeoutException) else "failed"
    return Outcome(kind=OutcomeKind.RETRY, detail=f"request {kind}: {type(exc).__name__}: {exc}")


def _classify(response: httpx.Response, now: float, *, client_errors_permanent: bool) -> Outcome:
    """2xx delivered; 410 gone; 429, 408 and 5xx retry; other 4xx permanent when asked."""
    status = response.status_code
    text = response.text[:200]
    if 200 <= status < 300:
        return Outcome(kind=OutcomeKind.DELIVERED, status=status)
    if status == 410:
        return Outcome(kind=OutcomeKind.GONE, status=status, detail=f"410 Gone: {text}")
    retry_after = parse_retry_after(response.headers.get("retry-after"), now)
    if status in (408, 429) or status >= 500 or status < 400:
        return Outcome(
            kind=OutcomeKind.RETRY,
            status=status,
            retry_after_s=retry_after,
            detail=f"HTTP {status}: {text}",
        )
    if client_errors_permanent:
        return Outcome(kind=OutcomeKind.PERMANENT, status=status, detail=f"HTTP {status}: {text}")
    return Outcome(
        kind=OutcomeKind.RETRY,
        status=status,
        retry_after_s=retry_after,
        detail=f"HTTP {status}: {text}",
    )


def _dumps(body: Any) -> bytes:
    return json.dumps(body, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode()


@dataclass(frozen=True, slots=True, kw_only=True)
class WebhookSink:
    """Standard Webhooks: the JSON body of API.md, signed per attempt under the event's id.

    Any non-2xx answer but 410 is retried, as the Standard Webhooks spec asks of senders.
    """

    name: str
    url: str
    secret: WebhookSecret
    links: Links
    client: httpx.Client
    clock: Clock

    def deliver(self, event: AlertEvent) -> Outcome:
        body = _dumps(webhook_body(event, self.links))
        now = self.clock()
        headers = signed_headers(self.secret, event.id, now, body)
        try:
            response = _post(self.client, self.url, body, headers)
        except httpx.HTTPError as e:
            return _transport_failure(e)
        return _classify(response, now, client_errors_permanent=False)


# Alertmanager ---------------------------------------------------------------------------------

ALERTNAME_PREFIX = "Calwatch"
#: Alertmanager's zero time: "no end set".
ZERO_TIME = "0001-01-01T00:00:00Z"


def _alertname(alert: Alert) -> str:
    # fixed_tag_drift -> CalwatchFixedTagDrift, as Prometheus alert names read
    return ALERTNAME_PREFIX + "".join(p.capitalize() for p in alert.kind.value.split("_"))


def alertmanager_alert(
    alert: Alert, *, links: Links, now: float, valid_for_s: float
) -> dict[str, Any]:
    """One postableAlert. Firing: ``endsAt`` is ``now + valid_for_s``, renewed by re-sending.

    A resolved alert (also an info notice, which is born resolved) ends at its ``resolved_at``;
    a notice is held ``valid_for_s`` so that Alertmanager gets to route it.
    """
    labels = {
        "alertname": _alertname(alert),
        "rig": alert.rig_id,
        "kind": alert.kind.value,
        "severity": alert.severity.value,
    }
    if alert.camera_id is not None:
        labels["camera"] = alert.camera_id
    if alert.state is AlertState.FIRING:
        ends = now + valid_for_s
    elif alert.severity is Severity.INFO:
        ends = max(alert.resolved_at or now, alert.started_at + valid_for_s)
    else:
        ends = alert.resolved_at or now
    return {
        "labels": labels,
        "annotations": {"summary": alert.summary},
        "startsAt": iso8601(alert.started_at),
        "endsAt": iso8601(ends),
        "generatorURL": links.episode(alert) or links.status(),
    }


@dataclass(frozen=True, slots=True, kw_only=True)
class AlertmanagerSink:
    """Pushes into Alertmanager's v2 API (``POST <url>/api/v2/alerts``).

    Alertmanager expects clients to re-send firing alerts before their ``endsAt`` and resolved
    ones for a while after (so that a restarted Alertmanager still learns of the end):
    :meth:`resend` does that for the alerts a scheduled job passes it, every
    ``resend_interval_s``; ``valid_for_s`` (4 intervals, as Prometheus does) lets a few re-sends
    fail before Alertmanager resolves the alert on its own. 4xx answers are permanent (the body
    was refused), 5xx are retried.
    """

    #: one alert per label set, only its latest state counts (service.alerts.ordering)
    ordering: ClassVar[Ordering] = Ordering.STATE

    name: str
    url: str
    links: Links
    client: httpx.Client
    clock: Clock
    resend_interval_s: float = 60.0

    @property
    def valid_for_s(self) -> float:
        return 4.0 * self.resend_interval_s

    @property
    def endpoint(self) -> str:
        return self.url.rstrip("/") + "/api/v2/alerts"

    def body(self, alerts: Sequence[Alert], now: float) -> list[dict[str, Any]]:
        return [
            alertmanager_alert(a, links=self.links, now=now, valid_for_s=self.valid_for_s)
            for a in alerts
        ]

    def _send(self, alerts: Sequence[Alert]) -> Outcome:
        now = self.clock()
        try:
            response = _post(self.client, self.endpoint, _dumps(self.body(alerts, now)), {})
        except httpx.HTTPError as e:
            return _transport_failure(e)
        return _classify(response, now, client_errors_permanent=True)

    def deliver(self, event: AlertEvent) -> Outcome:
        return self._send([event.alert])

    def resend(self, firing: Sequence[Alert], recently_resolved: Sequence[Alert]) -> Outcome:
        """Re-send the state of every alert Alertmanager should still hear of (one request)."""
        alerts = [*firing, *recently_resolved]
        if not alerts:
            return Outcome(kind=OutcomeKind.DELIVERED, detail="nothing to re-send")
        return self._send(alerts)


# Slack ----------------------------------------------------------------------------------------

SLACK_MAX_BLOCKS = 50
SLACK_MAX_SECTION_TEXT = 3000
SLACK_MAX_HEADER_TEXT = 150
SLACK_MAX_FIELD_TEXT = 2000
SLACK_MAX_FIELDS = 10
SLACK_MAX_CONTEXT_ELEMENTS = 10
SLACK_MAX_TEXT = 40000

_SEVERITY_EMOJI = {
    Severity.INFO: ":information_source:",
    Severity.WARNING: ":warning:",
    Severity.CRITICAL: ":rotating_light:",
}


def _clip(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _mrkdwn_escape(text: str) -> str:
    # Slack's three control characters; everything else is literal
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _fmt(value: float | None, unit: str | None) -> str:
    if value is None:
        return "n/a"
    return f"{value:.3g} {unit or ''}".strip()


def slack_body(event: AlertEvent, links: Links) -> dict[str, Any]:
    """An incoming-webhook body: ``text`` (the notification fallback) and Block Kit ``blocks``.

    Four blocks: a header, the summary, fields (camera, value against threshold, episode,
    severity) and the links; every text is clipped to Slack's limits.
    """
    a = event.alert
    state = "FIRING" if event.type is EventType.FIRING else "RESOLVED"
    if a.severity is Severity.INFO:
        state = "NOTICE"
    title = f"[{state}] {a.kind.value} on {a.rig_id}" + (f"/{a.camera_id}" if a.camera_id else "")
    emoji = (
        ":white_check_mark:" if event.type is EventType.RESOLVED else _SEVERITY_EMOJI[a.severity]
    )
    fields = [
        f"*Camera*\n{_mrkdwn_escape(a.camera_id or '(whole rig)')}",
        f"*Value / threshold*\n{_fmt(a.value, a.unit)} / {_fmt(a.threshold, a.unit)}",
        f"*Episode*\n{_mrkdwn_escape(a.episode_id or 'n/a')}",
        f"*Severity*\n{a.severity.value}",
    ]
    link_items = [f"<{links.status()}|status>"]
    episode_url = links.episode(a)
    if episode_url is not None:
        link_items.append(f"<{episode_url}|episode {_mrkdwn_escape(a.episode_id or '')}>")
    blocks: list[dict[str, Any]] = [
        {
            "type": "header",
            "text": {"type": "plain_text", "text": _clip(title, SLACK_MAX_HEADER_TEXT)},
        },
        {
            "type": "section",
            "text": {
                "type": "mrkdwn",
                "text": _clip(f"{emoji} {_mrkdwn_escape(a.summary)}", SLACK_MAX_SECTION_TEXT),
            },
        },
        {
            "type": "section",
            "fields": [
                {"type": "mrkdwn", "text": _clip(f, SLACK_MAX_FIELD_TEXT)}
                for f in fields[:SLACK_MAX_FIELDS]
            ],
        },
        {
            "type": "context",
            "elements": [
                {"type": "mrkdwn", "text": _clip(t, SLACK_MAX_SECTION_TEXT)}
                for t in link_items[:SLACK_MAX_CONTEXT_ELEMENTS]
            ],
        },
    ]
    return {"text": _clip(f"{title}: {a.summary}", SLACK_MAX_TEXT), "blocks": blocks}


@dataclass(frozen=True, slots=True, kw_only=True)
class SlackSink:
    """Slack incoming webhook. 4xx are permanent but 429 (wait ``Retry-After``) and 410 (gone)."""

    name: str
    url: str
    links: Links
    client: httpx.Client
    clock: Clock

    def deliver(self, event: AlertEvent) -> Outcome:
        now = self.clock()
        try:
            response = _post(self.client, self.url, _dumps(slack_body(event, self.links)), {})
        except httpx.HTTPError as e:
            return _transport_failure(e)
        return _classify(response, now, client_errors_permanent=True)


# log ------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class LogSink:
    """One JSON log line per event on ``calwatch.alerts`` (WARNING firing, INFO otherwise)."""

    name: str
    links: Links
    logger: logging.Logger = log

    def deliver(self, event: AlertEvent) -> Outcome:
        body = webhook_body(event, self.links)
        line = json.dumps({"event_id": event.id, **body}, separators=(",", ":"), sort_keys=True)
        firing = event.type is EventType.FIRING and event.alert.severity is not Severity.INFO
        self.logger.log(logging.WARNING if firing else logging.INFO, line)
        return Outcome(kind=OutcomeKind.DELIVERED)


# configuration --------------------------------------------------------------------------------

SINK_KINDS = ("webhook", "alertmanager", "slack", "log")


def sinks_from_config(
    entries: Sequence[Mapping[str, Any]], *, links: Links, client: httpx.Client, clock: Clock
) -> dict[str, Sink]:
    """The ``alerts:`` list of the rig config to sinks keyed by name.

    Each entry is a mapping (``AlertSinkConfig.model_dump()`` fits): ``kind`` (webhook |
    alertmanager | slack | log), ``url`` (not for log), ``secret`` (webhook: ``whsec_...``),
    optional ``name`` (defaults to the kind, as ``AlertSinkConfig.sink_name``; two sinks may not
    share a name, since outbox entries name their sink) and, for alertmanager,
    ``resend_interval_s``.
    """
    sinks: dict[str, Sink] = {}
    for i, entry in enumerate(entries):
        where = f"alerts[{i}]"
        kind = entry.get("kind")
        if kind not in SINK_KINDS:
            raise InvalidConfig(f"{where}.kind", kind, f"must be one of {', '.join(SINK_KINDS)}")
        name = str(entry.get("name") or kind)
        if name in sinks:
            raise InvalidConfig(
                f"{where}.name", name, "another sink has this name; give each sink its own name"
            )
        url = entry.get("url")
        if kind != "log" and not (isinstance(url, str) and url.startswith(("http://", "https://"))):
            raise InvalidConfig(f"{where}.url", url, "needs an http:// or https:// URL")
        sink: Sink
        if kind == "log":
            sink = LogSink(name=name, links=links)
        elif kind == "webhook":
            secret = entry.get("secret")
            if not isinstance(secret, str):
                raise InvalidConfig(f"{where}.secret", secret, "a webhook needs a whsec_ secret")
            sink = WebhookSink(
                name=name,
                url=str(url),
                secret=WebhookSecret.parse(secret, config_key=f"{where}.secret"),
                links=links,
                client=client,
                clock=clock,
            )
        elif kind == "alertmanager":
            interval = entry.get("resend_interval_s", 60.0)
            if not isinstance(interval, int | float) or not 1.0 <= float(interval) <= 3600.0:
                raise InvalidConfig(
                    f"{where}.resend_interval_s", interval, "must be between 1 and 3600 seconds"
                )
            sink = AlertmanagerSink(
                name=name,
                url=str(url),
                links=links,
                client=client,
                clock=clock,
                resend_interval_s=float(interval),
            )
        else:
            sink = SlackSink(name=name, url=str(url), links=links, client=client, clock=clock)
        sinks[name] = sink
    return sinks
