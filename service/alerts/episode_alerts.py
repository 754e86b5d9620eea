"""Recording alerts inside the transaction of their cause: the entry points other code calls.

Each function here takes the caller's :class:`~service.storage.UnitOfWork`, decides with the
pure rules of :mod:`service.alerts.rules`, writes the alert rows (``uow.alerts``) and one outbox
entry per configured sink and event (``uow.outbox``), and returns the events it wrote. None of
them commits: the change, its cause (an analysed episode, an activation, a finished run) and its
delivery commit together or not at all. The delivery job sends the entries later, apart from
the request or analysis that wrote them.

Which sinks and rule settings apply comes from ``uow.alerting`` (an
:class:`~service.alerts.policy.AlertPolicy` the daemon builds from its settings). Each function
first locks the rig's row, so two writers of one rig's alerts queue up (PostgreSQL) or are
serialised already (SQLite), and the rules always see the alerts that fire now.

``now`` is an aware datetime (the service clock: ``uow.now()``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from datetime import datetime
from typing import TYPE_CHECKING

from service.alerts.delivery import entries_for
from service.alerts.events import AlertEvent, events_of
from service.alerts.rules import (
    Decision,
    MetricLike,
    evaluate_episode,
    on_calibration_coverage,
    on_camera_health,
    on_recalibration_finished,
    on_version_activated,
)

if TYPE_CHECKING:
    from service.storage.uow import UnitOfWork


def _seconds(now: datetime) -> float:
    if now.tzinfo is None:
        raise ValueError("now must be an aware datetime (UTC), e.g. uow.now()")
    t = now.timestamp()
    if not math.isfinite(t):
        raise ValueError("now must be a finite time")
    return t


def _apply(uow: UnitOfWork, decision: Decision, now_s: float) -> list[AlertEvent]:
    """Write a decision: new rows (their ids replace the rules' placeholders), updated rows,
    then the events and their outbox entries."""
    fired = tuple(uow.alerts.add(a) for a in decision.fired)
    for a in (*decision.kept, *decision.resolved):
        uow.alerts.update(a)
    events = list(
        events_of(Decision(fired=fired, kept=decision.kept, resolved=decision.resolved), now_s)
    )
    sinks = uow.alerting.sinks
    if events and sinks:
        uow.outbox.add(entries_for(events, sinks, now_s))
    return events


def record_episode_alerts(
    uow: UnitOfWork,
    *,
    rig_id: str,
    episode_id: str,
    metrics: Sequence[MetricLike],
    now: datetime,
) -> list[AlertEvent]:
    """The alerts of one analysed episode of ``rig_id``, in the analysis's unit of work.

    ``metrics``: the episode's metrics (anything with ``camera_id``, ``kind``, ``value``,
    ``unit``, ``threshold``, ``flagged``). A flagged metric fires its (camera, kind) alert, or
    renews the one that fires; a clean measured value counts a clean episode, and
    ``thresholds.resolve_after_episodes`` clean episodes in a row resolve it. A metric that
    could not be measured (``value`` None) neither clears nor renews. Call it once per
    analysed episode: a second call counts the episode twice.

    Returns the events written (firing, resolved); an episode that changes nothing returns [].
    Raises ``NotFound`` for an unknown rig.
    """
    now_s = _seconds(now)
    uow.rigs.lock(rig_id)
    decision = evaluate_episode(
        rig_id=rig_id,
        episode_id=episode_id,
        metrics=metrics,
        firing=uow.alerts.firing(rig_id),
        now=now_s,
        config=uow.alerting.for_rig(rig_id),
    )
    return _apply(uow, decision, now_s)


def _configured_cameras(uow: UnitOfWork, rig_id: str) -> list[str]:
    rig = uow.rigs.require(rig_id)
    return [c.camera_id for c in rig.cameras if c.in_config]


def record_version_activated(
    uow: UnitOfWork,
    *,
    rig_id: str,
    version_id: int | str,
    cameras: Iterable[str],
    now: datetime,
) -> list[AlertEvent]:
    """A version of ``rig_id`` that calibrates ``cameras`` went active (also a rollback).

    Resolves the rig's drift alerts (fixed-tag, kinematic, temporal) and a firing
    ``recalibration_failed``; ``calibration_missing`` resolves for the cameras it covers and
    fires (critical) for configured cameras it lacks. Called by the storage layer's activation
    itself (``uow.calibrations.activate``), so every path that activates gets it.
    """
    now_s = _seconds(now)
    uow.rigs.lock(rig_id)
    covered = list(cameras)
    firing = uow.alerts.firing(rig_id)
    activated = on_version_activated(
        rig_id=rig_id, version_id=str(version_id), cameras=covered, firing=firing, now=now_s
    )
    gone = {a.id for a in activated.resolved}
    coverage = on_calibration_coverage(
        rig_id=rig_id,
        cameras=_configured_cameras(uow, rig_id),
        calibrated=covered,
        firing=[a for a in firing if a.id not in gone],
        now=now_s,
    )
    decision = Decision(fired=coverage.fired, resolved=(*activated.resolved, *coverage.resolved))
    return _apply(uow, decision, now_s)


def record_calibration_coverage(uow: UnitOfWork, *, rig_id: str, now: datetime) -> list[AlertEvent]:
    """``calibration_missing`` for each configured camera that the active version lacks
    (and resolved for those it has again). A rig with no active version is left alone: the
    gate already refuses it, and its first import is expected. The daemon calls this at start.
    """
    now_s = _seconds(now)
    uow.rigs.lock(rig_id)
    active = uow.calibrations.active(rig_id)
    if active is None:
        return []
    decision = on_calibration_coverage(
        rig_id=rig_id,
        cameras=_configured_cameras(uow, rig_id),
        calibrated=[c.camera_id for c in active.cameras],
        firing=uow.alerts.firing(rig_id),
        now=now_s,
    )
    return _apply(uow, decision, now_s)


def record_camera_health(
    uow: UnitOfWork,
    *,
    rig_id: str,
    camera_id: str,
    stale: bool,
    last_frame_at: datetime | None,
    stale_after_s: float,
    now: datetime,
) -> list[AlertEvent]:
    """``camera_stale``: fires when ``stale`` (no frame for ``stale_after_s``; ``last_frame_at``
    None if it never sent one) and resolves on a call with ``stale=False``. Idempotent: a
    camera already known stale (or fresh) writes nothing."""
    now_s = _seconds(now)
    if not (math.isfinite(stale_after_s) and stale_after_s > 0):
        raise ValueError(f"stale_after_s must be positive (got {stale_after_s})")
    uow.rigs.lock(rig_id)
    decision = on_camera_health(
        rig_id=rig_id,
        camera_id=camera_id,
        stale=stale,
        last_frame_at=None if last_frame_at is None else _seconds(last_frame_at),
        stale_after_s=stale_after_s,
        firing=uow.alerts.firing(rig_id),
        now=now_s,
    )
    return _apply(uow, decision, now_s)


def record_recalibration_failed(
    uow: UnitOfWork, *, rig_id: str, run_id: int | str, error: str, now: datetime
) -> list[AlertEvent]:
    """A recalibration run of ``rig_id`` failed or was interrupted (``error``: why, one line).

    Fires ``recalibration_failed`` (warning, rig-wide); while one fires, a later failure only
    updates its summary (no new event). Call it in the transaction that marks the run failed.
    """
    return _recalibration(uow, rig_id=rig_id, run_id=run_id, ok=False, detail=error, now=now)


def record_recalibration_succeeded(
    uow: UnitOfWork, *, rig_id: str, run_id: int | str, detail: str, now: datetime
) -> list[AlertEvent]:
    """A recalibration run of ``rig_id`` succeeded (``detail``: e.g. "version 8, rms 0.21 px").

    Sends an info notice (``recalibration_succeeded``, born resolved) and resolves a firing
    ``recalibration_failed``. Activating the result version (``uow.calibrations.activate``)
    resolves the drift alerts by itself; call this in the same transaction.
    """
    return _recalibration(uow, rig_id=rig_id, run_id=run_id, ok=True, detail=detail, now=now)


def _recalibration(
    uow: UnitOfWork, *, rig_id: str, run_id: int | str, ok: bool, detail: str, now: datetime
) -> list[AlertEvent]:
    now_s = _seconds(now)
    uow.rigs.lock(rig_id)
    decision = on_recalibration_finished(
        rig_id=rig_id,
        run_id=str(run_id),
        succeeded=ok,
        detail=detail,
        firing=uow.alerts.firing(rig_id),
        now=now_s,
    )
    return _apply(uow, decision, now_s)


__all__ = [
    "record_calibration_coverage",
    "record_camera_health",
    "record_episode_alerts",
    "record_recalibration_failed",
    "record_recalibration_succeeded",
    "record_version_activated",
]
