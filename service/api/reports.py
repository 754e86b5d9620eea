"""Calibration reports kept with a version: the stored document, and the page rebuilt from it.

A version's ``validation`` holds ``report``: the figures :func:`service.calibration.report.
report_json` gives, plus ``residuals_px`` (camera -> (N, 2) list) and ``thresholds_px``
([good, suspect]), which is everything the HTML page plots. Versions without one (imports) get
a page with their cameras' summary and empty plots.
"""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np

from service.calibration.report import ReportData, render_html, report_json
from service.storage import VersionRecord

#: matplotlib's pyplot state is process-wide: one page is drawn at a time.
_PLOT_LOCK = threading.Lock()


def _finite(v: Any) -> Any:
    """JSON both databases take: non-finite floats become None (PostgreSQL JSONB refuses them)."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {str(k): _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    return v


def report_document(d: ReportData) -> dict[str, Any]:
    """What is stored with the version: report_json plus residuals and thresholds."""
    doc = report_json(d)
    doc["residuals_px"] = {
        cam: np.round(np.asarray(r, dtype=np.float64).reshape(-1, 2), 5).tolist()
        for cam, r in d.residuals_px.items()
    }
    doc["thresholds_px"] = list(d.thresholds_px)
    return dict(_finite(doc))


def report_data(doc: dict[str, Any]) -> ReportData:
    """Inverse of :func:`report_document`."""
    per_view = {
        cam: ([str(x["name"]) for x in views], np.array([float(x["rms_px"]) for x in views]))
        for cam, views in doc.get("per_view_rms_px", {}).items()
    }
    unc = {
        k: (float(x["sigma"]), str(x.get("unit", "")))
        for k, x in doc.get("uncertainties", {}).items()
        if x.get("sigma") is not None
    }
    good, suspect = doc.get("thresholds_px", [0.3, 0.5])
    return ReportData(
        title=str(doc.get("title", "Calibration report")),
        summary=dict(doc.get("summary", {})),
        per_view_rms_px=per_view,
        residuals_px={
            cam: np.asarray(r, dtype=np.float64).reshape(-1, 2)
            for cam, r in doc.get("residuals_px", {}).items()
        },
        coverage={cam: np.asarray(c, dtype=np.int64) for cam, c in doc.get("coverage", {}).items()},
        uncertainties=unc,
        thresholds_px=(float(good), float(suspect)),
    )


def version_report_data(v: VersionRecord) -> ReportData:
    """The page's content for any version: its stored report, or its cameras' summary."""
    doc = (v.validation or {}).get("report")
    if isinstance(doc, dict):
        d = report_data(doc)
        return ReportData(
            title=f"Version {v.id} of {v.rig_id}: {d.title}",
            summary={"version": v.id, "source": v.source, "status": v.status, **d.summary},
            per_view_rms_px=d.per_view_rms_px,
            residuals_px=d.residuals_px,
            coverage=d.coverage,
            uncertainties=d.uncertainties,
            thresholds_px=d.thresholds_px,
        )
    summary: dict[str, Any] = {"version": v.id, "source": v.source, "status": v.status}
    for c in v.cameras:
        summary[f"{c.camera_id} model"] = c.intrinsics.model
        summary[f"{c.camera_id} rms_px"] = c.rms_px if c.rms_px is not None else "not given"
    for k, x in (v.validation or {}).items():
        if isinstance(x, (str, int, float, bool)):
            summary[f"validation {k}"] = x
    return ReportData(title=f"Version {v.id} of {v.rig_id} ({v.source})", summary=summary)


def version_report_json(v: VersionRecord) -> dict[str, Any]:
    """GET .../calibrations/{id}/report as JSON."""
    validation = v.validation or {}
    return {
        "version_id": v.id,
        "rig_id": v.rig_id,
        "source": v.source,
        "status": v.status,
        "created_at": v.created_at.isoformat().replace("+00:00", "Z"),
        "passed": validation.get("passed"),
        "cameras": [
            {"camera_id": c.camera_id, "model": c.intrinsics.model, "rms_px": c.rms_px}
            for c in v.cameras
        ],
        "validation": validation or None,
        "report": report_json(version_report_data(v)),
    }


def version_report_html(v: VersionRecord) -> str:
    with _PLOT_LOCK:
        return render_html(version_report_data(v))
