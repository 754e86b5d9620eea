"""Calibration reports: a JSON document and an HTML page with its plots embedded (inline SVG).

Plots (each an ``<svg>`` inside a ``<figure data-plot="...">``, so the page needs no files and a
test can find every plot): per-view error bars, residual scatter per camera, the corner
coverage map, and the 1-sigma uncertainty of each parameter.
"""

from __future__ import annotations

import html
import io
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from service.calibration.handeye import HandEyeResult
from service.calibration.intrinsics import (
    IntrinsicsConfig,
    IntrinsicsResult,
    coverage_counts,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

Array = NDArray[np.float64]


def _pyplot() -> ModuleType:
    """matplotlib's pyplot on the Agg backend, imported on first use (it costs ~0.4 s of
    start-up for every process that imports the API, most of which never draw a plot)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


PLOTS = ("per_view_errors", "residual_scatter", "coverage_map", "parameter_uncertainty")


@dataclass(frozen=True, slots=True, kw_only=True)
class ReportData:
    """What a report shows, from any solve (intrinsics, hand-eye, rig).

    per_view_rms_px: camera -> (names, (M,) rms); residuals_px: camera -> (N, 2) all residuals;
    coverage: camera -> (rows, cols) corner counts; uncertainties: parameter -> (1-sigma, unit).
    """

    title: str
    summary: Mapping[str, Any]
    per_view_rms_px: Mapping[str, tuple[Sequence[str], Array]] = field(default_factory=dict)
    residuals_px: Mapping[str, Array] = field(default_factory=dict)
    coverage: Mapping[str, NDArray[np.int64]] = field(default_factory=dict)
    uncertainties: Mapping[str, tuple[float, str]] = field(default_factory=dict)
    thresholds_px: tuple[float, float] = (0.3, 0.5)


def _svg(fig: Figure) -> str:
    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight")
    _pyplot().close(fig)
    text = buf.getvalue()
    return text[text.find("<svg") :]


def _per_view(d: ReportData) -> str:
    n = max(len(d.per_view_rms_px), 1)
    fig, axes = _pyplot().subplots(n, 1, figsize=(8, 2.6 * n), squeeze=False)
    good, suspect = d.thresholds_px
    for ax, (cam, (names, rms)) in zip(axes[:, 0], d.per_view_rms_px.items(), strict=False):
        x = np.arange(len(rms))
        colours = ["#2a9d8f" if r < good else "#e9c46a" if r <= suspect else "#e76f51" for r in rms]
        ax.bar(x, rms, color=colours)
        ax.axhline(good, color="#2a9d8f", ls="--", lw=1, label=f"good {good} px")
        ax.axhline(suspect, color="#e76f51", ls="--", lw=1, label=f"suspect {suspect} px")
        ax.set_xticks(x, [str(s) for s in names], rotation=60, fontsize=7)
        ax.set_ylabel("rms (px)")
        ax.set_title(f"{cam}: per-view reprojection error")
        ax.legend(fontsize=7)
    if not d.per_view_rms_px:
        axes[0, 0].text(0.5, 0.5, "no views", ha="center")
    fig.tight_layout()
    return _svg(fig)


def _scatter(d: ReportData) -> str:
    n = max(len(d.residuals_px), 1)
    fig, axes = _pyplot().subplots(1, n, figsize=(3.6 * n, 3.6), squeeze=False)
    for ax, (cam, r) in zip(axes[0], d.residuals_px.items(), strict=False):
        r = np.asarray(r).reshape(-1, 2)
        ax.scatter(r[:, 0], r[:, 1], s=3, alpha=0.5, color="#264653")
        lim = float(np.percentile(np.abs(r), 99.5)) * 1.2 if r.size else 1.0
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.axhline(0, color="grey", lw=0.5)
        ax.axvline(0, color="grey", lw=0.5)
        ax.set_xlabel("du (px)")
        ax.set_ylabel("dv (px)")
        ax.set_title(f"{cam}: residuals")
    fig.tight_layout()
    return _svg(fig)


def _coverage(d: ReportData) -> str:
    n = max(len(d.coverage), 1)
    fig, axes = _pyplot().subplots(1, n, figsize=(4.2 * n, 3.0), squeeze=False)
    for ax, (cam, counts) in zip(axes[0], d.coverage.items(), strict=False):
        im = ax.imshow(counts, cmap="viridis", interpolation="nearest")
        ax.set_title(f"{cam}: corners per image cell")
        ax.set_xticks([])
        ax.set_yticks([])
        for (i, j), c in np.ndenumerate(counts):
            ax.text(
                j,
                i,
                str(int(c)),
                ha="center",
                va="center",
                fontsize=6,
                color="white" if c == 0 else "black",
            )
        fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    return _svg(fig)


def _uncertainty(d: ReportData) -> str:
    items = list(d.uncertainties.items())
    fig, ax = _pyplot().subplots(figsize=(8, 0.3 * max(len(items), 3) + 1))
    if items:
        y = np.arange(len(items))
        ax.barh(y, [v for _, (v, _) in items], color="#457b9d")
        ax.set_yticks(y, [f"{k} ({u})" for k, (_, u) in items], fontsize=7)
        ax.invert_yaxis()
        ax.set_xscale("log")
    ax.set_xlabel("1-sigma")
    ax.set_title("parameter uncertainty (1 sigma)")
    fig.tight_layout()
    return _svg(fig)


def render_html(d: ReportData) -> str:
    """The page: summary table, then every plot of PLOTS as inline SVG."""
    plots = {
        "per_view_errors": _per_view(d),
        "residual_scatter": _scatter(d),
        "coverage_map": _coverage(d),
        "parameter_uncertainty": _uncertainty(d),
    }
    rows = "".join(
        f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(_fmt(v))}</td></tr>"
        for k, v in d.summary.items()
    )
    figs = "".join(
        f'<figure data-plot="{name}"><figcaption>{name.replace("_", " ")}</figcaption>{svg}</figure>'
        for name, svg in plots.items()
    )
    title = html.escape(d.title)
    return (
        "<!doctype html><html lang=en><head><meta charset=utf-8>"
        f"<title>{title}</title><style>body{{font-family:sans-serif;margin:2em;max-width:1100px}}"
        "table{border-collapse:collapse}th,td{border:1px solid #ccc;padding:4px 8px;text-align:left}"
        "figure{margin:1.5em 0}figcaption{font-weight:bold}</style></head><body>"
        f"<h1>{title}</h1><table>{rows}</table>{figs}</body></html>"
    )


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v, default=str)
    return str(v)


def report_json(d: ReportData) -> dict[str, Any]:
    """The report's figures as JSON (what the HTML page plots)."""
    return {
        "title": d.title,
        "summary": dict(d.summary),
        "per_view_rms_px": {
            cam: [{"name": str(n), "rms_px": float(r)} for n, r in zip(names, rms, strict=True)]
            for cam, (names, rms) in d.per_view_rms_px.items()
        },
        "coverage": {cam: np.asarray(c).tolist() for cam, c in d.coverage.items()},
        "uncertainties": {k: {"sigma": v, "unit": u} for k, (v, u) in d.uncertainties.items()},
    }


def intrinsics_report(r: IntrinsicsResult, camera_id: str) -> ReportData:
    """ReportData of an intrinsics solve."""
    fixed = set(r.model_selection["fixed_at_zero"]) if r.model_selection else set()
    unc = {
        k: (v, "px" if k in ("fx", "fy", "cx", "cy") else "")
        for k, v in r.std_devs.items()
        if k not in fixed  # held at 0, not known exactly: listed in the summary instead
    }
    x = r.extrapolation
    extra: dict[str, Any] = {
        "data_reach": f"{x.data_radius_px:.0f} of {x.corner_radius_px:.0f} px from the "
        "principal point to the image corners",
        "corner_projection_sigma_px": x.corner_sigma_px,
        "warnings": list(r.warnings),
        **_refinement_summary(r),
    }
    if r.model_selection:
        ms = r.model_selection
        extra["held_at_zero"] = (
            f"{', '.join(ms['fixed_at_zero'])} (F-test p = {ms['p_value']:.3g})"
            if ms["fixed_at_zero"]
            else f"none: the data need all coefficients (F-test p = {ms['p_value']:.3g})"
        )
    return ReportData(
        title=f"Intrinsics of {camera_id} ({r.camera.model})",
        summary={
            "camera": camera_id,
            "model": r.camera.model,
            "rms_px": r.rms_px,
            "verdict": r.verdict,
            "views": len(r.names),
            "rejected": [f"{x.name}: {x.reason}" for x in r.rejected],
            "coverage_fraction": r.coverage.fraction,
            "K": r.camera.K.tolist(),
            "dist": r.camera.dist.tolist(),
            **extra,
        },
        per_view_rms_px={camera_id: (r.names, r.per_view_rms_px)},
        residuals_px={camera_id: np.concatenate(r.residuals_px)},
        coverage={camera_id: r.coverage.counts},
        uncertainties=unc,
        thresholds_px=(r.config.good_px, r.config.suspect_px),
    )


def _refinement_summary(r: IntrinsicsResult) -> dict[str, Any]:
    """The refinement's findings in words: corners left out, the board's warp, the projection
    uncertainty (rotation removed) and the two halves' cross-validation."""
    out: dict[str, Any] = {
        "outlier_corners": f"{r.n_outlier_corners} of {r.n_corners} corners left out "
        f"(beyond {r.config.corner_outlier_k:g} robust sigmas)",
    }
    w = r.board_warp
    if w.get("p_value") is not None:
        fx, fy = w["fitted_mm"]
        sx, sy = w["sigma_mm"]
        out["board_warp"] = (
            f"{fx:+.3f} +- {sx:.3f} mm along x, {fy:+.3f} +- {sy:.3f} mm along y "
            f"(centre-line deflection; p = {w['p_value']:.3g} against a flat board: "
            + ("fitted)" if w["used"] else "held flat)")
        )
    p = r.to_json()["projection_sigma_px"]
    if p:
        out["projection_sigma_px"] = (
            f"{p['centre']:.3g} px at the principal point, up to {p['image_corners_max']:.3g} px "
            "at the image corners (1-sigma, worst direction, best-aligning rotation removed)"
        )
    if r.std_devs_leave_out is not None:
        raised = [
            k for k in r.std_devs if r.std_devs[k] > r.std_devs_formal.get(k, 0.0) * (1 + 1e-9)
        ]
        out["uncertainty_from_views"] = (
            f"raised to the leave-views-out spread for {', '.join(raised)}"
            if raised
            else "the leave-views-out spread agrees with the formal 1-sigma"
        )
    cv = r.cross_validation
    out["cross_validation"] = (
        f"{cv.rms_px:.3g} px rms ({cv.max_px:.3g} max) between the halves of "
        f"{cv.n_views[0]} and {cv.n_views[1]} views, {cv.ratio:.2f} x their predicted "
        f"{cv.predicted_rms_px:.3g} px: {cv.verdict}"
        if cv is not None
        else r.cross_validation_note
    )
    return out


def handeye_report(
    r: HandEyeResult,
    camera_id: str,
    names: Sequence[str],
    corners_px: Sequence[Array],
    image_size: tuple[int, int],
    extra: Mapping[str, Any] | None = None,
) -> ReportData:
    """ReportData of a hand-eye solve (corners_px: the detections, per view)."""
    unc: dict[str, tuple[float, str]] = {}
    for label, t, rr in (
        (r.x_name, r.sigma_X_t_mm, r.sigma_X_r_deg),
        (r.z_name, r.sigma_Z_t_mm, r.sigma_Z_r_deg),
    ):
        for axis, v in zip("xyz", t, strict=True):
            unc[f"{label} t{axis}"] = (float(v), "mm")
        for axis, v in zip("xyz", rr, strict=True):
            unc[f"{label} r{axis}"] = (float(v), "deg")
    cov = coverage_counts(corners_px, image_size, IntrinsicsConfig().grid)
    return ReportData(
        title=f"Hand-eye ({r.setup}) of {camera_id}",
        summary={
            "camera": camera_id,
            "setup": r.setup,
            "initial method": r.method,
            "rms_px": r.rms_px,
            r.x_name: r.X.tolist(),
            **(dict(extra) if extra else {}),
        },
        per_view_rms_px={camera_id: (list(names), r.per_view_rms_px)},
        residuals_px={camera_id: np.concatenate(r.residuals_px)},
        coverage={camera_id: cov},
        uncertainties=unc,
    )
