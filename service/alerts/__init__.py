"""Alerts: rules (pure), events, Standard Webhooks signing, sinks, retry schedule, delivery.

The flow: :mod:`rules` turns an analysed episode (or a rig event) into a :class:`Decision`;
:func:`events_of` makes its outbox events, which storage writes with :func:`entries_for` in the
same transaction as their cause; the :class:`DeliveryWorker` job sends them through the sinks.
"""

from service.alerts.delivery import (
    AlertReader,
    DeliveryWorker,
    OutboxEntry,
    OutboxStore,
    RunReport,
    entries_for,
    install,
    resend_to_alertmanager,
)
from service.alerts.events import AlertEvent, EventType, Links, events_of, webhook_body
from service.alerts.rules import (
    METRIC_ALERT_KIND,
    Alert,
    AlertKind,
    AlertState,
    Decision,
    MetricResult,
    RuleConfig,
    Severity,
    evaluate_episode,
    on_calibration_coverage,
    on_camera_health,
    on_recalibration_finished,
    on_version_activated,
)
from service.alerts.schedule import RetrySchedule
from service.alerts.signing import WebhookSecret, signed_headers
from service.alerts.sinks import (
    DEFAULT_TIMEOUT,
    AlertmanagerSink,
    LogSink,
    Outcome,
    OutcomeKind,
    Sink,
    SlackSink,
    WebhookSink,
    make_client,
    sinks_from_config,
    slack_body,
)

__all__ = [
    "DEFAULT_TIMEOUT",
    "METRIC_ALERT_KIND",
    "Alert",
    "AlertEvent",
    "AlertKind",
    "AlertReader",
    "AlertState",
    "AlertmanagerSink",
    "Decision",
    "DeliveryWorker",
    "EventType",
    "Links",
    "LogSink",
    "MetricResult",
    "OutboxEntry",
    "OutboxStore",
    "Outcome",
    "OutcomeKind",
    "RetrySchedule",
    "RuleConfig",
    "RunReport",
    "Severity",
    "Sink",
    "SlackSink",
    "WebhookSecret",
    "WebhookSink",
    "entries_for",
    "evaluate_episode",
    "events_of",
    "install",
    "make_client",
    "on_calibration_coverage",
    "on_camera_health",
    "on_recalibration_finished",
    "on_version_activated",
    "resend_to_alertmanager",
    "signed_headers",
    "sinks_from_config",
    "slack_body",
    "webhook_body",
]
