"""Alert rules: one alert per (rig, camera, kind), resolved after N clean episodes or a new version."""

from __future__ import annotations

import itertools

import pytest

from service.alerts.events import EventType, events_of
from service.alerts.rules import (
    Alert,
    AlertKind,
    AlertState,
    MetricResult,
    RuleConfig,
    Severity,
    evaluate_episode,
    on_calibration_coverage,
    on_camera_health,
    on_recalibration_finished,
    on_version_activated,
)

RIG = "arm-1"
THRESHOLD_MM = 2.0


def drift(camera: str, value_mm: float | None) -> MetricResult:
    flagged = value_mm is not None and value_mm > THRESHOLD_MM
    return MetricResult(
        camera_id=camera,
        kind="fixed_tag_drift_mm",
        value=value_mm,
        unit="mm",
        threshold=THRESHOLD_MM,
        flagged=flagged,
    )


class Store:
    """What storage would hold: the alerts by id, and the events written."""

    def __init__(self) -> None:
        self.alerts: dict[str, Alert] = {}
        self.events: list[tuple[EventType, Alert]] = []
        self.ids = (f"al-{i}" for i in itertools.count())

    def firing(self) -> list[Alert]:
        return [a for a in self.alerts.values() if a.state is AlertState.FIRING]

    def episode(
        self, episode_id: str, metrics: list[MetricResult], now: float, cfg: RuleConfig
    ) -> None:
        d = evaluate_episode(
            rig_id=RIG,
            episode_id=episode_id,
            metrics=metrics,
            firing=self.firing(),
            now=now,
            config=cfg,
            new_id=lambda: next(self.ids),
        )
        for a in (*d.fired, *d.kept, *d.resolved):
            self.alerts[a.id] = a
        self.events += [(e.type, e.alert) for e in events_of(d, now)]


def test_hundred_flagged_episodes_fire_once_and_resolve_once_after_clearing() -> None:
    cfg = RuleConfig(clear_after_episodes=3)
    s = Store()
    for i in range(100):
        s.episode(
            f"ep-{i}", [drift("overhead", 3.0 + 0.01 * i), drift("side", 0.4)], 1000.0 + i, cfg
        )
    assert [t for t, _ in s.events] == [EventType.FIRING]
    firing = s.firing()
    assert len(firing) == 1 and firing[0].episode_id == "ep-99"  # kept with the latest value
    assert firing[0].value == pytest.approx(3.99)
    for i in range(100, 103):
        s.episode(f"ep-{i}", [drift("overhead", 0.5), drift("side", 0.4)], 1000.0 + i, cfg)
        resolved_yet = [t for t, _ in s.events].count(EventType.RESOLVED)
        assert resolved_yet == (1 if i == 102 else 0)
    assert [t for t, _ in s.events] == [EventType.FIRING, EventType.RESOLVED]
    ((_, resolved),) = [e for e in s.events if e[0] is EventType.RESOLVED]
    assert resolved.resolved_at == 1102.0 and resolved.camera_id == "overhead"
    assert s.firing() == []


def test_a_flagged_episode_resets_the_clean_count() -> None:
    cfg = RuleConfig(clear_after_episodes=2)
    s = Store()
    for i, v in enumerate([3.0, 0.5, 3.0, 0.5, 0.5]):
        s.episode(f"ep-{i}", [drift("overhead", v)], float(i), cfg)
    assert [t for t, _ in s.events] == [EventType.FIRING, EventType.RESOLVED]
    assert s.events[1][1].resolved_at == 4.0


def test_an_unobservable_value_neither_clears_nor_renews() -> None:
    cfg = RuleConfig(clear_after_episodes=1)
    s = Store()
    s.episode("ep-0", [drift("overhead", 3.0)], 0.0, cfg)
    s.episode("ep-1", [drift("overhead", None)], 1.0, cfg)  # e.g. temporal offset unobservable
    s.episode("ep-2", [], 2.0, cfg)  # the camera saw no tag
    assert len(s.firing()) == 1
    s.episode("ep-3", [drift("overhead", 0.1)], 3.0, cfg)
    assert s.firing() == []


def test_each_camera_and_kind_is_its_own_alert_and_metrics_map_to_kinds() -> None:
    cfg = RuleConfig()
    s = Store()
    metrics = [
        drift("overhead", 3.0),
        MetricResult(
            camera_id="overhead",
            kind="camera_shift_mm",
            value=2.5,
            unit="mm",
            threshold=2.0,
            flagged=True,
        ),
        MetricResult(
            camera_id="wrist",
            kind="wrist_discrepancy_mm",
            value=9.0,
            unit="mm",
            threshold=3.0,
            flagged=True,
        ),
        MetricResult(
            camera_id="wrist",
            kind="temporal_offset_ms",
            value=-12.0,
            unit="ms",
            threshold=5.0,
            flagged=True,
        ),
        MetricResult(
            camera_id="wrist",
            kind="reprojection_rms_px",
            value=9.0,
            unit="px",
            threshold=0.5,
            flagged=True,
        ),
    ]
    s.episode("ep-0", metrics, 0.0, cfg)
    got = sorted((a.camera_id, a.kind, a.severity) for a in s.firing())
    assert got == [
        ("overhead", AlertKind.FIXED_TAG_DRIFT, Severity.WARNING),  # worst of 1.5x and 1.25x
        ("wrist", AlertKind.TEMPORAL_OFFSET, Severity.CRITICAL),  # |-12| >= 2 x 5
        ("wrist", AlertKind.WRIST_KINEMATIC_DRIFT, Severity.CRITICAL),
    ]
    fixed = next(a for a in s.firing() if a.kind is AlertKind.FIXED_TAG_DRIFT)
    assert fixed.value == 3.0 and fixed.unit == "mm" and "fixed_tag_drift_mm" in fixed.summary


def test_severity_rises_while_firing_and_never_drops() -> None:
    cfg = RuleConfig(critical_ratio=2.0)
    s = Store()
    s.episode("ep-0", [drift("overhead", 2.5)], 0.0, cfg)
    s.episode("ep-1", [drift("overhead", 5.0)], 1.0, cfg)
    s.episode("ep-2", [drift("overhead", 2.5)], 2.0, cfg)
    (a,) = s.firing()
    assert a.severity is Severity.CRITICAL and len(s.events) == 1


def test_activating_a_version_resolves_drift_alerts_of_that_rig_only() -> None:
    cfg = RuleConfig(clear_after_episodes=5)
    s = Store()
    s.episode("ep-0", [drift("overhead", 3.0)], 0.0, cfg)
    other = Alert(
        id="x",
        rig_id="arm-2",
        camera_id="overhead",
        kind=AlertKind.FIXED_TAG_DRIFT,
        severity=Severity.WARNING,
        summary="s",
        started_at=0.0,
    )
    stale = Alert(
        id="y",
        rig_id=RIG,
        camera_id="side",
        kind=AlertKind.CAMERA_STALE,
        severity=Severity.WARNING,
        summary="s",
        started_at=0.0,
    )
    d = on_version_activated(
        rig_id=RIG,
        version_id="v7",
        cameras=["overhead"],
        firing=[*s.firing(), other, stale],
        now=10.0,
    )
    assert [(a.camera_id, a.kind) for a in d.resolved] == [("overhead", AlertKind.FIXED_TAG_DRIFT)]
    assert d.resolved[0].resolved_at == 10.0 and "v7" in d.resolved[0].summary
    # after the resolve, the same drift fires a new alert (new id)
    for a in d.resolved:
        s.alerts[a.id] = a
    s.episode("ep-1", [drift("overhead", 3.0)], 11.0, cfg)
    assert len(s.firing()) == 1 and s.firing()[0].id != d.resolved[0].id


def test_camera_stale_fires_once_and_resolves_on_the_next_frame() -> None:
    ids = iter(["st-1", "st-2"])
    d1 = on_camera_health(
        rig_id=RIG,
        camera_id="wrist",
        stale=True,
        last_frame_at=100.0,
        stale_after_s=30.0,
        firing=[],
        now=160.0,
        new_id=lambda: next(ids),
    )
    (a,) = d1.fired
    assert a.kind is AlertKind.CAMERA_STALE and a.value == 60.0 and a.unit == "s"
    d2 = on_camera_health(
        rig_id=RIG,
        camera_id="wrist",
        stale=True,
        last_frame_at=100.0,
        stale_after_s=30.0,
        firing=[a],
        now=170.0,
    )
    assert not d2.changed
    d3 = on_camera_health(
        rig_id=RIG,
        camera_id="wrist",
        stale=False,
        last_frame_at=171.0,
        stale_after_s=30.0,
        firing=[a],
        now=171.0,
    )
    assert [r.id for r in d3.resolved] == ["st-1"]


def test_calibration_missing_is_critical_and_resolves_when_covered() -> None:
    d = on_calibration_coverage(
        rig_id=RIG, cameras=["wrist", "overhead"], calibrated=["wrist"], firing=[], now=1.0
    )
    (a,) = d.fired
    assert (a.camera_id, a.kind, a.severity) == (
        "overhead",
        AlertKind.CALIBRATION_MISSING,
        Severity.CRITICAL,
    )
    d2 = on_version_activated(
        rig_id=RIG, version_id="v2", cameras=["wrist", "overhead"], firing=[a], now=2.0
    )
    assert [r.id for r in d2.resolved] == [a.id]


def test_recalibration_failure_fires_and_success_is_an_info_notice_that_resolves_it() -> None:
    f = on_recalibration_finished(
        rig_id=RIG, run_id="r1", succeeded=False, detail="robot stopped", firing=[], now=1.0
    )
    (failed,) = f.fired
    assert failed.kind is AlertKind.RECALIBRATION_FAILED and failed.camera_id is None
    again = on_recalibration_finished(
        rig_id=RIG, run_id="r2", succeeded=False, detail="again", firing=[failed], now=2.0
    )
    assert not again.changed and "r2" in again.kept[0].summary
    ok = on_recalibration_finished(
        rig_id=RIG, run_id="r3", succeeded=True, detail="rms 0.21 px", firing=[failed], now=3.0
    )
    (notice,) = ok.fired
    assert notice.severity is Severity.INFO and notice.state is AlertState.RESOLVED
    assert [r.id for r in ok.resolved] == [failed.id]
    types = [e.type for e in events_of(ok, 3.0)]
    assert types == [EventType.FIRING, EventType.RESOLVED]


def test_bad_rule_config_is_refused() -> None:
    with pytest.raises(ValueError, match="clear_after_episodes"):
        RuleConfig(clear_after_episodes=0)
    with pytest.raises(ValueError, match="critical_ratio"):
        RuleConfig(critical_ratio=1.0)


def test_every_monitored_metric_kind_maps_to_an_alert_and_monitoring_metrics_fit() -> None:
    from service.alerts.rules import METRIC_ALERT_KIND
    from service.monitoring.types import UNITS, make_metric

    assert set(UNITS) <= set(METRIC_ALERT_KIND)
    metrics = [
        make_metric("fixed_tag_drift_mm", "overhead", 2.4, 2.0, n_samples=30),
        make_metric(
            "temporal_offset_ms", "wrist", None, 5.0, n_samples=0, detail={"reason": "unobservable"}
        ),
    ]
    d = evaluate_episode(
        rig_id=RIG, episode_id="ep-0", metrics=metrics, firing=[], now=0.0, config=RuleConfig()
    )
    assert [(a.camera_id, a.kind) for a in d.fired] == [("overhead", AlertKind.FIXED_TAG_DRIFT)]
