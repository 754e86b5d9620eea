"""Prometheus metrics: the instruments the pipeline calls, and the gauges read at scrape time.

Instruments (process-wide, call them from any thread)::

    from service.daemon.metrics import INGEST_FRAMES, DETECTION_SECONDS, ROBOT_STATES
    INGEST_FRAMES.labels(rig, camera, "queued").inc()      # or sampled_out / rejected
    with DETECTION_SECONDS.labels(rig, camera).time():     # or .observe(seconds)
        detect(...)
    ROBOT_STATES.labels(rig).inc(n)

Episode verdicts are the ``calwatch_episodes{status}`` gauge, read from storage.

The gauges come from storage when Prometheus scrapes (:class:`StorageCollector`): drift values
and thresholds per camera (the newest metric of each kind, in base units: metres, radians,
seconds, pixels), episodes by status, firing alerts by kind and severity, recalibration runs
by state and the running one's progress, the active version and when it was activated,
each camera's newest frame time, the gate, and the ingest queue's depth. Names follow
Prometheus's conventions: one ``calwatch_`` prefix, base units as plural suffixes, counters
end in ``_total``, times are ``_timestamp_seconds`` (compute ages in PromQL), labels are rig,
camera, kind, state and severity only (never an episode id).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Histogram,
    disable_created_metrics,
    generate_latest,
)
from prometheus_client.core import GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from service.alerts.rules import AlertKind, Severity
from service.storage import Database
from service.storage.tables import EPISODE_STATUSES, RUN_STATES

log = logging.getLogger("calwatch.metrics")

#: The outcomes of a frame upload that ``calwatch_ingest_frames_total`` counts.
INGEST_OUTCOMES = ("queued", "sampled_out", "rejected")

# No ``*_created`` series: a unitless extra family per counter that no dashboard here reads.
disable_created_metrics()  # type: ignore[no-untyped-call]

#: Process-wide instruments (counters and histograms), exposed beside the storage gauges.
INSTRUMENTS = CollectorRegistry(auto_describe=True)

INGEST_FRAMES = Counter(
    "calwatch_ingest_frames",
    "Frames received by POST /v1/rigs/{rig}/frames, by outcome: queued (spooled for "
    "analysis), sampled_out (beyond sample_hz), rejected (refused with an error).",
    ["rig", "camera", "outcome"],
    registry=INSTRUMENTS,
)
DETECTION_SECONDS = Histogram(
    "calwatch_detection_duration_seconds",
    "Time to detect one queued frame's tags (predicted regions, full-frame fallback, poses).",
    ["rig", "camera"],
    buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0),
    registry=INSTRUMENTS,
)
ROBOT_STATES = Counter(
    "calwatch_ingest_robot_states",
    "Robot states accepted by POST /v1/rigs/{rig}/robot-states.",
    ["rig"],
    registry=INSTRUMENTS,
)


def count_frame(rig: str, camera: str, outcome: str) -> None:
    """One frame's outcome (``queued``, ``sampled_out`` or ``rejected``)."""
    if outcome not in INGEST_OUTCOMES:
        raise ValueError(f"outcome must be one of {INGEST_OUTCOMES}, not {outcome!r}")
    INGEST_FRAMES.labels(rig, camera, outcome).inc()


@dataclass(frozen=True, slots=True)
class _Unit:
    """How a metric kind's unit is exposed: the base-unit suffix and the factor to it."""

    suffix: str
    factor: float


#: API.md metric units -> Prometheus base units (angles in radians throughout).
UNITS: dict[str, _Unit] = {
    "mm": _Unit("meters", 1e-3),
    "m": _Unit("meters", 1.0),
    "deg": _Unit("radians", math.pi / 180.0),
    "rad": _Unit("radians", 1.0),
    "ms": _Unit("seconds", 1e-3),
    "s": _Unit("seconds", 1.0),
    "px": _Unit("pixels", 1.0),
}


def drift_metric_name(kind: str, unit: str) -> tuple[str, float] | None:
    """The gauge name of a metric kind (``fixed_tag_drift_mm`` -> ``calwatch_fixed_tag_drift_meters``)
    and the factor to its base unit; None for a unit there is no base unit for."""
    u = UNITS.get(unit)
    if u is None:
        return None
    stem = kind[: -len(unit) - 1] if kind.endswith("_" + unit) else kind
    return f"calwatch_{stem}_{u.suffix}", u.factor


class StorageCollector(Collector):
    """Gauges read from the database at every scrape (a failed read is logged and skipped).

    ``queue_depth``: the ingest queue's frames queued or being detected, and its capacity
    (absent when the daemon runs no pipeline). ``gate``: per rig, whether it may record.
    """

    def __init__(
        self,
        db: Database,
        rig_ids: Callable[[], Iterable[str]],
        *,
        queue_depth: Callable[[], tuple[int, int]] | None = None,
        gate_open: Callable[[str], bool | None] | None = None,
    ) -> None:
        self.db = db
        self.rig_ids = rig_ids
        self.queue_depth = queue_depth
        self.gate_open = gate_open

    def describe(self) -> list[Metric]:
        # The families depend on the stored kinds: no up-front description (collect on register
        # would touch the database).
        return []

    def collect(self) -> Iterator[Metric]:
        try:
            yield from self._collect()
        except Exception:
            log.exception("reading the storage gauges failed; this scrape goes without them")
            up = GaugeMetricFamily(
                "calwatch_storage_up", "Whether the last scrape could read the database."
            )
            up.add_metric([], 0.0)
            yield up

    def _collect(self) -> Iterator[Metric]:
        rigs = sorted(self.rig_ids())
        out: list[Metric] = []
        with self.db.read() as uow:
            obs = uow.observability
            drift: dict[str, GaugeMetricFamily] = {}
            thresholds: dict[str, GaugeMetricFamily] = {}
            flagged = GaugeMetricFamily(
                "calwatch_drift_flagged",
                "1 when the camera's newest metric of this kind was over its threshold.",
                labels=["rig", "camera", "kind"],
            )
            for rig in rigs:
                for camera, records in uow.metrics.latest(rig).items():
                    for m in records:
                        flagged.add_metric([rig, camera, m.kind], 1.0 if m.flagged else 0.0)
                        named = drift_metric_name(m.kind, m.unit)
                        if named is None:
                            continue
                        name, factor = named
                        if m.value is not None:
                            fam = drift.setdefault(
                                name,
                                GaugeMetricFamily(
                                    name,
                                    f"Newest {m.kind} of each camera (episode analysis), "
                                    f"in base units.",
                                    labels=["rig", "camera"],
                                ),
                            )
                            fam.add_metric([rig, camera], m.value * factor)
                        if m.threshold is not None:
                            tname = name.replace("calwatch_", "calwatch_threshold_", 1)
                            tfam = thresholds.setdefault(
                                tname,
                                GaugeMetricFamily(
                                    tname,
                                    f"The threshold {m.kind} is judged against.",
                                    labels=["rig", "camera"],
                                ),
                            )
                            tfam.add_metric([rig, camera], m.threshold * factor)
            out += [*drift.values(), *thresholds.values(), flagged]

            episodes = GaugeMetricFamily(
                "calwatch_episodes", "Stored episodes by status.", labels=["rig", "status"]
            )
            ep_counts = obs.episode_counts()
            for rig in rigs:
                for status in EPISODE_STATUSES:
                    episodes.add_metric([rig, status], float(ep_counts.get((rig, status), 0)))
            out.append(episodes)

            alerts = GaugeMetricFamily(
                "calwatch_alerts_firing",
                "Alerts that fire now, by kind and severity.",
                labels=["rig", "kind", "severity"],
            )
            firing = obs.firing_counts()
            for rig in rigs:
                for kind in AlertKind:
                    for sev in Severity:
                        n = firing.get((rig, kind.value, sev.value), 0)
                        alerts.add_metric([rig, kind.value, sev.value], float(n))
            out.append(alerts)

            runs = GaugeMetricFamily(
                "calwatch_recalibration_runs",
                "Recalibration runs stored, by state.",
                labels=["rig", "state"],
            )
            run_counts = obs.run_counts()
            for rig in rigs:
                for state in RUN_STATES:
                    runs.add_metric([rig, state], float(run_counts.get((rig, state), 0)))
            out.append(runs)

            progress = GaugeMetricFamily(
                "calwatch_recalibration_progress_ratio",
                "The running recalibration's poses done over poses planned (0-1).",
                labels=["rig"],
            )
            active_version = GaugeMetricFamily(
                "calwatch_calibration_active_version",
                "The id of the rig's active calibration version (absent: none active).",
                labels=["rig"],
            )
            activated = GaugeMetricFamily(
                "calwatch_calibration_activated_timestamp_seconds",
                "When the rig's active calibration version was activated (Unix time).",
                labels=["rig"],
            )
            created = GaugeMetricFamily(
                "calwatch_calibration_created_timestamp_seconds",
                "When the rig's active calibration version was made (Unix time; the gate's "
                "age counts from it).",
                labels=["rig"],
            )
            for rig in rigs:
                run = uow.recalibrations.running(rig)
                if run is not None:
                    frac = run.poses_done / run.poses_total if run.poses_total else 0.0
                    progress.add_metric([rig], frac)
                v = uow.calibrations.active(rig)
                if v is not None:
                    active_version.add_metric([rig], float(v.id))
                    created.add_metric([rig], v.created_at.timestamp())
                    if v.activated_at is not None:
                        activated.add_metric([rig], v.activated_at.timestamp())
            out += [progress, active_version, activated, created]

            last = GaugeMetricFamily(
                "calwatch_camera_last_frame_timestamp_seconds",
                "Robot time of the camera's newest acknowledged frame.",
                labels=["rig", "camera"],
            )
            for (rig, camera), t_s in sorted(obs.last_frame_times().items()):
                if rig in rigs:
                    last.add_metric([rig, camera], t_s)
            out.append(last)

        if self.gate_open is not None:
            gate = GaugeMetricFamily(
                "calwatch_gate_open",
                "1 when the rig may record (the recording gate is ok), 0 when it may not.",
                labels=["rig"],
            )
            for rig in rigs:
                ok = self.gate_open(rig)
                if ok is not None:
                    gate.add_metric([rig], 1.0 if ok else 0.0)
            out.append(gate)
        if self.queue_depth is not None:
            depth, capacity = self.queue_depth()
            q = GaugeMetricFamily(
                "calwatch_ingest_queue_depth",
                "Frames queued or being detected now.",
            )
            q.add_metric([], float(depth))
            cap = GaugeMetricFamily(
                "calwatch_ingest_queue_capacity",
                "Frames the ingest queue holds before answering 429.",
            )
            cap.add_metric([], float(capacity))
            out += [q, cap]
        up = GaugeMetricFamily(
            "calwatch_storage_up", "Whether the last scrape could read the database."
        )
        up.add_metric([], 1.0)
        out.append(up)
        yield from out


class _Exposition(Collector):
    """The instruments and one daemon's storage gauges, as one registry's content."""

    def __init__(self, storage: StorageCollector) -> None:
        self.storage = storage

    def collect(self) -> Iterator[Metric]:
        yield from INSTRUMENTS.collect()
        yield from self.storage.collect()


def exposition_registry(storage: StorageCollector) -> CollectorRegistry:
    """A registry for one daemon's ``/metrics``: instruments plus its storage gauges."""
    reg = CollectorRegistry(auto_describe=False)
    reg.register(_Exposition(storage))
    return reg


def render(registry: CollectorRegistry) -> bytes:
    """The classic text exposition of ``registry``."""
    return generate_latest(registry)
