"""The alert event: one state change of one alert, as written to the outbox and delivered.

An event's id is derived from its alert and its type (``<alert id>.firing`` /
``<alert id>.resolved``): writing the same change twice gives the same id, and that id is the
``webhook-id`` on every retry, so receivers can deduplicate on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, datetime
from enum import StrEnum
from typing import Any
from urllib.parse import quote

from service.alerts.rules import Alert, AlertKind, Decision, Severity

#: what the outbox keeps of a ``webhook-id`` (an alert id of up to 55 characters fits)
MAX_EVENT_ID_CHARS = 64


class EventType(StrEnum):
    FIRING = "calwatch.alert.firing"
    RESOLVED = "calwatch.alert.resolved"


def iso8601(t_s: float) -> str:
    """Unix seconds as ISO 8601 UTC with milliseconds and a ``Z``."""
    return (
        datetime.fromtimestamp(t_s, tz=UTC)
        .isoformat(timespec="milliseconds")
        .replace("+00:00", "Z")
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class AlertEvent:
    """``alert`` as it was when the change happened at ``occurred_at`` (unix seconds)."""

    id: str
    type: EventType
    occurred_at: float
    alert: Alert

    def __post_init__(self) -> None:
        if not 1 <= len(self.id) <= MAX_EVENT_ID_CHARS:
            raise ValueError(f"event id {self.id!r} must have 1 to {MAX_EVENT_ID_CHARS} characters")
        if not math.isfinite(self.occurred_at):
            raise ValueError("occurred_at must be finite")
        if self.type is EventType.RESOLVED and self.alert.resolved_at is None:
            raise ValueError(f"resolved event {self.id} of an alert that is not resolved")

    @classmethod
    def of(cls, alert: Alert, type: EventType, occurred_at: float) -> AlertEvent:
        suffix = "firing" if type is EventType.FIRING else "resolved"
        return cls(id=f"{alert.id}.{suffix}", type=type, occurred_at=occurred_at, alert=alert)

    def to_json(self) -> dict[str, Any]:
        """What the outbox stores (everything a sink needs, without links or base URL)."""
        a = self.alert
        return {
            "id": self.id,
            "type": self.type.value,
            "occurred_at": self.occurred_at,
            "alert": {
                "id": a.id,
                "rig_id": a.rig_id,
                "camera_id": a.camera_id,
                "kind": a.kind.value,
                "severity": a.severity.value,
                "summary": a.summary,
                "value": a.value,
                "threshold": a.threshold,
                "unit": a.unit,
                "episode_id": a.episode_id,
                "started_at": a.started_at,
                "resolved_at": a.resolved_at,
            },
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> AlertEvent:
        """Inverse of :meth:`to_json`."""
        a = d["alert"]
        alert = Alert(
            id=a["id"],
            rig_id=a["rig_id"],
            camera_id=a.get("camera_id"),
            kind=AlertKind(a["kind"]),
            severity=Severity(a["severity"]),
            summary=a["summary"],
            value=a.get("value"),
            threshold=a.get("threshold"),
            unit=a.get("unit"),
            episode_id=a.get("episode_id"),
            started_at=float(a["started_at"]),
            resolved_at=None if a.get("resolved_at") is None else float(a["resolved_at"]),
        )
        return cls(
            id=d["id"], type=EventType(d["type"]), occurred_at=float(d["occurred_at"]), alert=alert
        )


def events_of(decision: Decision, now: float) -> tuple[AlertEvent, ...]:
    """The outbox events of a decision: one per fired and one per resolved alert."""
    fired = tuple(AlertEvent.of(a, EventType.FIRING, now) for a in decision.fired)
    resolved = tuple(AlertEvent.of(a, EventType.RESOLVED, now) for a in decision.resolved)
    return fired + resolved


@dataclass(frozen=True, slots=True, kw_only=True)
class Links:
    """Where a receiver can look: the status page and the episode that raised the alert."""

    base_url: str

    def status(self) -> str:
        return f"{self.base_url.rstrip('/')}/v1/status"

    def episode(self, alert: Alert) -> str | None:
        if alert.episode_id is None:
            return None
        rig = quote(alert.rig_id, safe="")
        ep = quote(alert.episode_id, safe="")
        return f"{self.base_url.rstrip('/')}/v1/rigs/{rig}/episodes/{ep}"


def webhook_body(event: AlertEvent, links: Links) -> dict[str, Any]:
    """API.md's webhook body: ``{"type", "timestamp", "data": {...}}``.

    ``timestamp`` is when the change happened (ISO 8601); ``started_at`` and ``resolved_at``
    are unix seconds, as every other time in the API.
    """
    a = event.alert
    return {
        "type": event.type.value,
        "timestamp": iso8601(event.occurred_at),
        "data": {
            "id": a.id,
            "rig_id": a.rig_id,
            "camera_id": a.camera_id,
            "kind": a.kind.value,
            "severity": a.severity.value,
            "summary": a.summary,
            "value": a.value,
            "threshold": a.threshold,
            "unit": a.unit,
            "episode_id": a.episode_id,
            "started_at": a.started_at,
            "resolved_at": a.resolved_at,
            "links": {"status": links.status(), "episode": links.episode(a)},
        },
    }
