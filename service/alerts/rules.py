"""Alert rules (pure): which alerts fire, stay or resolve after an episode or a rig event.

One alert per ``(rig, camera, kind)`` fires until it resolves. A drift alert resolves once the
condition has been clear for ``clear_after_episodes`` analysed episodes in a row, or when a new
calibration version is activated. An episode that says nothing about an alert (no metric of
its kind for that camera, or a value that was unobservable) neither clears nor renews it.

Rig-wide alerts (the recalibration kinds) carry ``camera_id=None``. Times are unix seconds of
the service's clock, passed in by the caller; ids come from ``new_id`` so that callers (and
tests) decide how they are made.
"""

from __future__ import annotations

import dataclasses
import math
import uuid
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol


class AlertKind(StrEnum):
    FIXED_TAG_DRIFT = "fixed_tag_drift"
    WRIST_KINEMATIC_DRIFT = "wrist_kinematic_drift"
    TEMPORAL_OFFSET = "temporal_offset"
    CAMERA_STALE = "camera_stale"
    RECALIBRATION_FAILED = "recalibration_failed"
    RECALIBRATION_SUCCEEDED = "recalibration_succeeded"
    CALIBRATION_MISSING = "calibration_missing"


class Severity(StrEnum):
    INFO = "info"
    WARNING = "warning"
    CRITICAL = "critical"


class AlertState(StrEnum):
    FIRING = "firing"
    RESOLVED = "resolved"


#: Which alert a flagged metric raises (API.md's metric kinds). ``ee_projection_px`` is the
#: fixed camera's view of the robot's ee tag: when it disagrees the kinematic chain (FK, hand-eye
#: or the ee tag's mount) is off, so it raises the kinematic alert on that camera.
#: ``temporal_skew_ms`` (cameras against each other, from an LED) is a temporal offset too.
METRIC_ALERT_KIND: Mapping[str, AlertKind] = {
    "fixed_tag_drift_mm": AlertKind.FIXED_TAG_DRIFT,
    "camera_shift_mm": AlertKind.FIXED_TAG_DRIFT,
    "camera_rotation_deg": AlertKind.FIXED_TAG_DRIFT,
    "wrist_discrepancy_mm": AlertKind.WRIST_KINEMATIC_DRIFT,
    "wrist_discrepancy_window_mm": AlertKind.WRIST_KINEMATIC_DRIFT,
    "ee_projection_px": AlertKind.WRIST_KINEMATIC_DRIFT,
    "temporal_offset_ms": AlertKind.TEMPORAL_OFFSET,
    "temporal_skew_ms": AlertKind.TEMPORAL_OFFSET,
}

#: Alerts that measure the calibration itself; activating a new version resolves them.
DRIFT_KINDS: frozenset[AlertKind] = frozenset(
    {AlertKind.FIXED_TAG_DRIFT, AlertKind.WRIST_KINEMATIC_DRIFT, AlertKind.TEMPORAL_OFFSET}
)


@dataclass(frozen=True, slots=True, kw_only=True)
class RuleConfig:
    """``clear_after_episodes``: clean episodes in a row that resolve a drift alert.

    ``critical_ratio``: a value at least this many times its threshold is ``critical``;
    anything flagged below it is ``warning``.
    """

    clear_after_episodes: int = 3
    critical_ratio: float = 2.0

    def __post_init__(self) -> None:
        if self.clear_after_episodes < 1:
            raise ValueError(f"clear_after_episodes must be >= 1 (got {self.clear_after_episodes})")
        if not (math.isfinite(self.critical_ratio) and self.critical_ratio > 1.0):
            raise ValueError(f"critical_ratio must be finite and > 1 (got {self.critical_ratio})")


class MetricLike(Protocol):
    """What the rules read of a metric (``service.monitoring``'s and storage's both fit)."""

    @property
    def camera_id(self) -> str | None:
        """The camera it measures (None: the whole rig)."""

    @property
    def kind(self) -> str:
        """API.md's metric kind, e.g. ``fixed_tag_drift_mm``."""

    @property
    def value(self) -> float | None:
        """None when it could not be measured."""

    @property
    def unit(self) -> str:
        """As the kind's name says (mm, deg, ms, px)."""

    @property
    def threshold(self) -> float | None:
        """The configured limit."""

    @property
    def flagged(self) -> bool:
        """The value broke its threshold."""


@dataclass(frozen=True, slots=True, kw_only=True)
class MetricResult:
    """One metric of an analysed episode, as API.md's metric object (``value`` may be None)."""

    camera_id: str | None
    kind: str
    value: float | None
    unit: str
    threshold: float | None
    flagged: bool


@dataclass(frozen=True, slots=True, kw_only=True)
class Alert:
    """One alert of one ``(rig_id, camera_id, kind)``.

    ``clean_episodes``: analysed episodes in a row that found its condition clear (rules state).
    """

    id: str
    rig_id: str
    camera_id: str | None
    kind: AlertKind
    severity: Severity
    summary: str
    started_at: float
    value: float | None = None
    threshold: float | None = None
    unit: str | None = None
    episode_id: str | None = None
    resolved_at: float | None = None
    clean_episodes: int = 0

    def __post_init__(self) -> None:
        if not self.id or not self.rig_id:
            raise ValueError("an alert needs an id and a rig_id")
        if not math.isfinite(self.started_at):
            raise ValueError(f"alert {self.id}: started_at must be finite")
        if self.resolved_at is not None and not self.resolved_at >= self.started_at:
            raise ValueError(f"alert {self.id}: resolved_at precedes started_at")

    @property
    def state(self) -> AlertState:
        return AlertState.FIRING if self.resolved_at is None else AlertState.RESOLVED

    @property
    def key(self) -> tuple[str, str | None, AlertKind]:
        return (self.rig_id, self.camera_id, self.kind)


@dataclass(frozen=True, slots=True, kw_only=True)
class Decision:
    """What changed: ``fired`` are new, ``resolved`` ended, ``kept`` still fire with new state.

    Every alert in ``fired`` and ``resolved`` is one outbox event; ``kept`` only updates rows.
    An info notice (``recalibration_succeeded``) is in ``fired`` already resolved: it tells
    once and never fires on.
    """

    fired: tuple[Alert, ...] = ()
    kept: tuple[Alert, ...] = ()
    resolved: tuple[Alert, ...] = ()

    @property
    def changed(self) -> bool:
        return bool(self.fired or self.resolved)


@dataclass(frozen=True, slots=True, kw_only=True)
class _Reading:
    """The worst flagged metric (or the evidence of a clean one) of one camera and alert kind."""

    flagged: tuple[MetricLike, ...] = field(default=())
    clean: bool = False


def _new_id() -> str:
    return uuid.uuid4().hex


def severity_of(metric: MetricLike, config: RuleConfig) -> Severity:
    """``critical`` at ``critical_ratio`` times the threshold or more, else ``warning``."""
    if metric.value is None or metric.threshold is None or metric.threshold <= 0:
        return Severity.WARNING
    ratio = abs(metric.value) / metric.threshold
    return Severity.CRITICAL if ratio >= config.critical_ratio else Severity.WARNING


def _ratio(metric: MetricLike) -> float:
    if metric.value is None or metric.threshold is None or metric.threshold <= 0:
        return 0.0
    return abs(metric.value) / metric.threshold


def _format(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3g}"


def _drift_summary(kind: AlertKind, rig_id: str, metric: MetricLike, episode_id: str) -> str:
    what = {
        AlertKind.FIXED_TAG_DRIFT: "fixed-tag drift",
        AlertKind.WRIST_KINEMATIC_DRIFT: "kinematic discrepancy",
        AlertKind.TEMPORAL_OFFSET: "temporal offset",
    }[kind]
    return (
        f"{rig_id}/{metric.camera_id or 'rig'}: {what} {metric.kind} = {_format(metric.value)} "
        f"{metric.unit} (threshold {_format(metric.threshold)} {metric.unit}) "
        f"in episode {episode_id}"
    )


def _readings(metrics: Iterable[MetricLike]) -> dict[tuple[str | None, AlertKind], _Reading]:
    """Group an episode's metrics by (camera, alert kind)."""
    out: dict[tuple[str | None, AlertKind], _Reading] = {}
    for m in metrics:
        kind = METRIC_ALERT_KIND.get(m.kind)
        if kind is None:
            continue
        r = out.get((m.camera_id, kind), _Reading())
        if m.flagged:
            r = dataclasses.replace(r, flagged=(*r.flagged, m))
        elif m.value is not None and math.isfinite(m.value):
            r = dataclasses.replace(r, clean=True)
        out[(m.camera_id, kind)] = r
    return out


def _index(firing: Iterable[Alert]) -> dict[tuple[str, str | None, AlertKind], Alert]:
    return {a.key: a for a in firing if a.state is AlertState.FIRING}


def evaluate_episode(
    *,
    rig_id: str,
    episode_id: str,
    metrics: Sequence[MetricLike],
    firing: Iterable[Alert],
    now: float,
    config: RuleConfig,
    new_id: Callable[[], str] = _new_id,
) -> Decision:
    """Decide the drift alerts after one analysed episode of ``rig_id``.

    ``firing``: the rig's alerts that fire now (others are ignored). A flagged metric fires its
    alert unless one already fires for that camera and kind, in which case the alert is kept
    with the latest value, its severity raised if worse (never lowered while it fires) and its
    clean count reset. A clean reading counts towards resolving it.
    """
    current = _index(a for a in firing if a.rig_id == rig_id)
    fired: list[Alert] = []
    kept: list[Alert] = []
    resolved: list[Alert] = []
    readings = _readings(metrics)
    for camera_id, kind in sorted(readings, key=lambda k: (k[0] or "", k[1].value)):
        reading = readings[(camera_id, kind)]
        alert = current.get((rig_id, camera_id, kind))
        if reading.flagged:
            worst = max(reading.flagged, key=_ratio)
            severity = severity_of(worst, config)
            summary = _drift_summary(kind, rig_id, worst, episode_id)
            if alert is None:
                fired.append(
                    Alert(
                        id=new_id(),
                        rig_id=rig_id,
                        camera_id=camera_id,
                        kind=kind,
                        severity=severity,
                        summary=summary,
                        started_at=now,
                        value=worst.value,
                        threshold=worst.threshold,
                        unit=worst.unit,
                        episode_id=episode_id,
                    )
                )
            else:
                worse = _SEVERITY_RANK[severity] > _SEVERITY_RANK[alert.severity]
                kept.append(
                    dataclasses.replace(
                        alert,
                        severity=severity if worse else alert.severity,
                        summary=summary,
                        value=worst.value,
                        threshold=worst.threshold,
                        unit=worst.unit,
                        episode_id=episode_id,
                        clean_episodes=0,
                    )
                )
        elif reading.clean and alert is not None:
            clean = alert.clean_episodes + 1
            if clean >= config.clear_after_episodes:
                resolved.append(
                    dataclasses.replace(
                        alert,
                        clean_episodes=clean,
                        resolved_at=now,
                        summary=(
                            f"{rig_id}/{camera_id}: {kind.value} clear for {clean} episodes "
                            f"(last {episode_id})"
                        ),
                    )
                )
            else:
                kept.append(dataclasses.replace(alert, clean_episodes=clean))
    return Decision(fired=tuple(fired), kept=tuple(kept), resolved=tuple(resolved))


_SEVERITY_RANK = {Severity.INFO: 0, Severity.WARNING: 1, Severity.CRITICAL: 2}


def on_version_activated(
    *,
    rig_id: str,
    version_id: str,
    cameras: Iterable[str],
    firing: Iterable[Alert],
    now: float,
) -> Decision:
    """A new version of ``rig_id`` went active: its drift alerts and a failed run resolve.

    ``calibration_missing`` resolves for the cameras the new version calibrates.
    """
    covered = set(cameras)
    resolved: list[Alert] = []
    for alert in _index(a for a in firing if a.rig_id == rig_id).values():
        ends = (
            alert.kind in DRIFT_KINDS
            or alert.kind is AlertKind.RECALIBRATION_FAILED
            or (alert.kind is AlertKind.CALIBRATION_MISSING and alert.camera_id in covered)
        )
        if ends:
            resolved.append(
                dataclasses.replace(
                    alert,
                    resolved_at=now,
                    summary=f"{alert.summary} — resolved: version {version_id} activated",
                )
            )
    resolved.sort(key=lambda a: (a.camera_id or "", a.kind.value))
    return Decision(resolved=tuple(resolved))


def on_camera_health(
    *,
    rig_id: str,
    camera_id: str,
    stale: bool,
    last_frame_at: float | None,
    stale_after_s: float,
    firing: Iterable[Alert],
    now: float,
    new_id: Callable[[], str] = _new_id,
) -> Decision:
    """``camera_stale`` fires when no frame came for ``stale_after_s`` and resolves on the next."""
    alert = _index(firing).get((rig_id, camera_id, AlertKind.CAMERA_STALE))
    if stale and alert is None:
        since = "never" if last_frame_at is None else f"{now - last_frame_at:.0f} s ago"
        return Decision(
            fired=(
                Alert(
                    id=new_id(),
                    rig_id=rig_id,
                    camera_id=camera_id,
                    kind=AlertKind.CAMERA_STALE,
                    severity=Severity.WARNING,
                    summary=(
                        f"{rig_id}/{camera_id}: no frame for over {stale_after_s:.0f} s "
                        f"(last frame {since})"
                    ),
                    started_at=now,
                    value=None if last_frame_at is None else now - last_frame_at,
                    threshold=stale_after_s,
                    unit="s",
                ),
            )
        )
    if not stale and alert is not None:
        return Decision(
            resolved=(
                dataclasses.replace(
                    alert, resolved_at=now, summary=f"{rig_id}/{camera_id}: frames arrive again"
                ),
            )
        )
    return Decision()


def on_calibration_coverage(
    *,
    rig_id: str,
    cameras: Iterable[str],
    calibrated: Iterable[str],
    firing: Iterable[Alert],
    now: float,
    new_id: Callable[[], str] = _new_id,
) -> Decision:
    """``calibration_missing`` (critical) for each configured camera the active version lacks."""
    have = set(calibrated)
    current = _index(firing)
    fired: list[Alert] = []
    resolved: list[Alert] = []
    for camera_id in sorted(set(cameras)):
        alert = current.get((rig_id, camera_id, AlertKind.CALIBRATION_MISSING))
        if camera_id not in have and alert is None:
            fired.append(
                Alert(
                    id=new_id(),
                    rig_id=rig_id,
                    camera_id=camera_id,
                    kind=AlertKind.CALIBRATION_MISSING,
                    severity=Severity.CRITICAL,
                    summary=(
                        f"{rig_id}/{camera_id}: the active calibration has no entry for this "
                        "camera; import or recalibrate it"
                    ),
                    started_at=now,
                )
            )
        elif camera_id in have and alert is not None:
            resolved.append(
                dataclasses.replace(
                    alert, resolved_at=now, summary=f"{rig_id}/{camera_id}: calibration present"
                )
            )
    return Decision(fired=tuple(fired), resolved=tuple(resolved))


def on_recalibration_finished(
    *,
    rig_id: str,
    run_id: str,
    succeeded: bool,
    detail: str,
    firing: Iterable[Alert],
    now: float,
    new_id: Callable[[], str] = _new_id,
) -> Decision:
    """A run ended: a failure fires ``recalibration_failed``; a success is an info notice.

    A success also resolves a firing ``recalibration_failed``.
    """
    current = _index(firing).get((rig_id, None, AlertKind.RECALIBRATION_FAILED))
    if not succeeded:
        summary = f"{rig_id}: recalibration run {run_id} failed: {detail}"
        if current is not None:
            return Decision(kept=(dataclasses.replace(current, summary=summary),))
        return Decision(
            fired=(
                Alert(
                    id=new_id(),
                    rig_id=rig_id,
                    camera_id=None,
                    kind=AlertKind.RECALIBRATION_FAILED,
                    severity=Severity.WARNING,
                    summary=summary,
                    started_at=now,
                ),
            )
        )
    notice = Alert(
        id=new_id(),
        rig_id=rig_id,
        camera_id=None,
        kind=AlertKind.RECALIBRATION_SUCCEEDED,
        severity=Severity.INFO,
        summary=f"{rig_id}: recalibration run {run_id} succeeded: {detail}",
        started_at=now,
        resolved_at=now,
    )
    resolved: tuple[Alert, ...] = ()
    if current is not None:
        resolved = (
            dataclasses.replace(
                current, resolved_at=now, summary=f"{rig_id}: recalibration run {run_id} succeeded"
            ),
        )
    return Decision(fired=(notice,), resolved=resolved)
