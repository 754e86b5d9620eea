"""What the status page shows, gathered in one pass: ``/v1/status`` plus gate, plots, history.

Everything ``GET /v1/status`` answers (health, cameras, alerts, the running recalibration) comes
from that route's own function, so the page and the API never disagree; the page adds each
rig's gate, the drift series per camera and kind with its threshold, flagged episodes, the
latest recalibration runs and the versions whose report pages it links.
"""

from __future__ import annotations

from collections import defaultdict
from datetime import UTC, datetime
from typing import Any

from service.api import gate
from service.api.context import ApiContext
from service.api.pages.svg import DriftSample, drift_plot
from service.api.routes.rigs import status as api_status
from service.storage import UnitOfWork

#: Metric kinds plotted first (the checks of the seeds); others follow in name order.
PLOT_ORDER = (
    "fixed_tag_drift_mm",
    "wrist_discrepancy_mm",
    "wrist_discrepancy_window_mm",
    "camera_shift_mm",
    "temporal_offset_ms",
    "ee_projection_px",
    "camera_rotation_deg",
)
#: At most this many plots per camera, and this many episodes per plot.
PLOTS_PER_CAMERA = 3
SERIES_LIMIT = 60


def _age(seconds: float | None) -> str | None:
    if seconds is None:
        return None
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 172800:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} d"


def _when(t: datetime) -> str:
    return t.astimezone(UTC).strftime("%Y-%m-%d %H:%M:%S")


def _plots(uow: UnitOfWork, rig_id: str, camera_id: str) -> list[dict[str, Any]]:
    points = uow.metrics.series(rig_id, camera_id=camera_id, limit=SERIES_LIMIT * 8)
    by_kind: dict[str, list[Any]] = defaultdict(list)
    for p in points:
        by_kind[p.kind].append(p)
    rank = {k: i for i, k in enumerate(PLOT_ORDER)}
    kinds = sorted(
        (k for k, ps in by_kind.items() if any(p.value is not None for p in ps)),
        key=lambda k: (rank.get(k, len(rank)), k),
    )
    out = []
    for kind in kinds[:PLOTS_PER_CAMERA]:
        ps = by_kind[kind][-SERIES_LIMIT:]
        samples = [
            DriftSample(
                value=float(p.value),
                flagged=p.flagged,
                label=f"{p.episode_id or '-'}: {p.value:.3g} {p.unit} (version {p.calibration_version})",
                version=p.calibration_version,
            )
            for p in ps
            if p.value is not None
        ]
        thr = next((p.threshold for p in reversed(ps) if p.threshold is not None), None)
        unit = ps[-1].unit
        out.append(
            {
                "kind": kind,
                "threshold": thr,
                "svg": drift_plot(samples, threshold=thr, unit=unit, title=kind),
            }
        )
    return out


def status_view(ctx: ApiContext) -> dict[str, Any]:
    """The page's model: ``{"generated_at", "rigs": [...]}``, one entry per rig."""
    now_s = ctx.db.clock()
    base = api_status(ctx)["rigs"]
    rigs = []
    with ctx.db.read() as uow:
        for r in base:
            rig_id = r["rig_id"]
            g = gate.check(uow, ctx.settings, rig_id)
            active = uow.calibrations.active(rig_id)
            versions = uow.calibrations.history(rig_id, limit=6)
            flagged = uow.episodes.recent(rig_id, flagged=True, limit=8)
            runs = uow.recalibrations.list(rig_id, limit=3)
            cameras = []
            for c in r["cameras"]:
                cameras.append({**c, "plots": _plots(uow, rig_id, c["camera_id"])})
            rigs.append(
                {
                    **r,
                    "cameras": cameras,
                    "gate": g.detail_json(),
                    "active": None
                    if active is None
                    else {
                        "id": active.id,
                        "source": active.source,
                        "created_at": _when(active.created_at),
                        "age": _age(now_s - active.created_at.timestamp()),
                        "activated_age": _age(now_s - active.activated_at.timestamp())
                        if active.activated_at
                        else None,
                    },
                    "versions": [
                        {
                            "id": v.id,
                            "status": v.status,
                            "source": v.source,
                            "created_at": _when(v.created_at),
                            "report_url": f"/v1/rigs/{rig_id}/calibrations/{v.id}/report",
                        }
                        for v in versions
                    ],
                    "flagged_episodes": [
                        {
                            "episode_id": e.episode_id,
                            "status": e.status,
                            "calibration_version": e.calibration_version,
                            "started_at": _when(datetime.fromtimestamp(e.started_at, UTC)),
                            "url": f"/v1/rigs/{rig_id}/episodes/{e.episode_id}",
                        }
                        for e in flagged
                    ],
                    "runs": [
                        {
                            "run_id": run.id,
                            "state": run.state,
                            "trigger": run.trigger,
                            "reason": run.reason,
                            "poses_done": run.poses_done,
                            "poses_total": run.poses_total,
                            "result_version": run.result_version_id,
                            "error": (run.error or {}).get("message"),
                        }
                        for run in runs
                    ],
                }
            )
    return {
        "generated_at": datetime.fromtimestamp(now_s, UTC).strftime("%Y-%m-%d %H:%M:%S"),
        "rigs": rigs,
    }
