"""What the writers of alerts need from the configuration: sink names and each rig's rules.

A :class:`service.storage.Database` carries one :class:`AlertPolicy` (the daemon builds it from
the settings); every unit of work hands it to the code that records alerts, so the cause's
transaction writes one outbox entry per configured sink with the rig's own rule settings.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from service.alerts.rules import RuleConfig
from service.config import Settings


@dataclass(frozen=True, slots=True, kw_only=True)
class AlertPolicy:
    """``sinks``: names of the configured sinks (``AlertSinkConfig.sink_name``), each of which
    gets an outbox entry per event; ``rules``: per-rig rule settings (others get ``default``).

    The empty policy (no sinks) still records alert rows; it only delivers nothing.
    """

    sinks: tuple[str, ...] = ()
    rules: Mapping[str, RuleConfig] = field(default_factory=dict)
    default: RuleConfig = field(default_factory=RuleConfig)

    def for_rig(self, rig_id: str) -> RuleConfig:
        return self.rules.get(rig_id, self.default)

    @classmethod
    def from_settings(cls, settings: Settings) -> AlertPolicy:
        """Sinks of ``alerts:``; ``thresholds.resolve_after_episodes`` of each rig."""
        return cls(
            sinks=tuple(s.sink_name for s in settings.alerts),
            rules={
                r.id: RuleConfig(clear_after_episodes=r.thresholds.resolve_after_episodes)
                for r in settings.rigs
            },
        )
