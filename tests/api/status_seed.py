"""A rig with history, written through the repositories: what the status page tests look at.

Versions 1 (superseded; episodes 1-3) and 2 (active; 4-5): five analysed episodes on the
overhead and wrist cameras with drift values, the fifth flagged on overhead (a bumped camera)
with its alert firing, and a sixth recording; a recalibration run is capturing (3 of 12 poses).
"""

from __future__ import annotations

from service.alerts.episode_alerts import record_episode_alerts
from service.config import Settings, nominal_cameras, nominal_tag_references
from service.storage import Database
from service.storage.repos.metrics import MetricIn

RIG = "arm-1"
#: fixed_tag_drift_mm of the overhead camera per episode; the threshold is 2 mm.
OVERHEAD_DRIFT_MM = (0.21, 0.34, 0.18, 0.29, 3.7)
WRIST_DISCREPANCY_MM = (0.8, 1.1, 0.9, 1.2, 1.0)
#: Episodes from this index on are pinned to version 2 (the first ones to version 1).
VERSION_2_FROM = 3
#: A recalibration run in progress: poses done of poses planned.
RUN_POSES, RUN_DONE = 12, 3


def seed(db: Database, settings: Settings, clock: object) -> None:
    rig = settings.rig(RIG)
    assert rig is not None
    thr = rig.thresholds

    def new_version(note: str) -> None:
        with db.write() as uow:
            v = uow.calibrations.create(
                RIG,
                cameras=nominal_cameras(rig),
                tag_references=nominal_tag_references(rig),
                source="import",
                note=f"status page test: {note}",
            )
            uow.calibrations.activate(RIG, v.id)

    new_version("first")
    t0 = db.clock()
    for i, (d_mm, w_mm) in enumerate(zip(OVERHEAD_DRIFT_MM, WRIST_DISCREPANCY_MM, strict=True)):
        if i == VERSION_2_FROM:
            new_version("second")
        ep = f"ep-{i + 1}"
        start = t0 + 60.0 * i
        metrics = [
            MetricIn(
                camera_id="overhead",
                kind="fixed_tag_drift_mm",
                value=d_mm,
                unit="mm",
                threshold=thr.fixed_tag_drift_mm,
                flagged=d_mm > thr.fixed_tag_drift_mm,
                n_samples=40,
                detail={},
            ),
            MetricIn(
                camera_id="wrist",
                kind="wrist_discrepancy_mm",
                value=w_mm,
                unit="mm",
                threshold=thr.wrist_discrepancy_mm,
                flagged=w_mm > thr.wrist_discrepancy_mm,
                n_samples=40,
                detail={},
            ),
        ]
        flagged = any(m.flagged for m in metrics)
        with db.write() as uow:
            uow.episodes.start(RIG, ep, start)
            uow.episodes.end(RIG, ep, start + 30.0)
            e = uow.episodes.get(RIG, ep)
            uow.metrics.record(
                rig_id=RIG,
                episode_pk=e.pk,
                version_id=e.calibration_version,
                metrics=metrics,
                status="flagged" if flagged else "ok",
                flagged=flagged,
                timestamp=start + 30.0,
                now=uow.now(),
            )
            record_episode_alerts(uow, rig_id=RIG, episode_id=ep, metrics=metrics, now=uow.now())
    with db.write() as uow:
        uow.episodes.start(RIG, "ep-6", t0 + 400.0)
        run = uow.recalibrations.create(
            RIG, reason="overhead drift", trigger="drift", poses_total=RUN_POSES
        )
        uow.recalibrations.advance(run.id, state="capturing", poses_done=RUN_DONE)
