"""The recording gate: may a rig record now, and if not, why not.

Not ok while a drift alert fires for the rig (``fixed_tag_drift``, ``wrist_kinematic_drift``,
``temporal_offset``), while a configured camera has no calibration in the active version (or
there is no active version), or while the active version is older than
``gate.max_calibration_age_h`` (its age counts from its ``created_at``: a rollback to an old
version is old). :func:`evaluate` is the pure decision; :func:`check` reads what it needs
through a unit of work.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from service.alerts.rules import DRIFT_KINDS, Alert
from service.config import GateConfig, Settings
from service.storage import RigRecord, UnitOfWork, VersionRecord

#: Alert kinds that close the gate: the calibration itself is in doubt.
GATE_ALERT_KINDS = DRIFT_KINDS


@dataclass(frozen=True, slots=True, kw_only=True)
class GateReason:
    """One reason the gate is closed: a stable ``code`` and a sentence for people."""

    code: str
    message: str
    camera_id: str | None = None
    alert_id: str | None = None

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {"code": self.code, "message": self.message}
        if self.camera_id is not None:
            d["camera_id"] = self.camera_id
        if self.alert_id is not None:
            d["alert_id"] = self.alert_id
        return d


@dataclass(frozen=True, slots=True, kw_only=True)
class Gate:
    """The answer; ``age_h`` is the active version's age (None without one)."""

    rig_id: str
    ok: bool
    reasons: tuple[GateReason, ...]
    enforce: bool
    calibration_version: int | None
    age_h: float | None
    max_calibration_age_h: float

    def to_json(self) -> dict[str, Any]:
        """What ``POST .../episodes`` carries as ``gate``: ``{"ok", "reasons"}``."""
        return {"ok": self.ok, "reasons": [r.to_json() for r in self.reasons]}

    def detail_json(self) -> dict[str, Any]:
        """What ``GET .../gate`` answers: the same, plus what the decision was made from."""
        return {
            "rig_id": self.rig_id,
            **self.to_json(),
            "enforce": self.enforce,
            "calibration_version": self.calibration_version,
            "calibration_age_h": self.age_h,
            "max_calibration_age_h": self.max_calibration_age_h,
        }


def evaluate(
    *,
    rig: RigRecord,
    config: GateConfig,
    active: VersionRecord | None,
    firing: Sequence[Alert],
    now_s: float,
) -> Gate:
    """The gate of ``rig`` at service time ``now_s`` (Unix seconds)."""
    reasons: list[GateReason] = []
    for a in firing:
        if a.kind in GATE_ALERT_KINDS:
            where = f" on camera {a.camera_id}" if a.camera_id else ""
            reasons.append(
                GateReason(
                    code="drift_alert",
                    message=f"{a.kind.value} alert {a.id} fires{where}: {a.summary}",
                    camera_id=a.camera_id,
                    alert_id=a.id,
                )
            )
    age_h: float | None = None
    if active is None:
        reasons.append(
            GateReason(
                code="no_active_calibration",
                message=f"rig {rig.id} has no active calibration; import and activate one",
            )
        )
    else:
        for c in rig.cameras:
            if c.in_config and active.camera(c.camera_id) is None:
                reasons.append(
                    GateReason(
                        code="camera_uncalibrated",
                        message=(
                            f"camera {c.camera_id} has no calibration in active version "
                            f"{active.id}; calibrate it (POST .../cameras/{c.camera_id}/"
                            "intrinsics, then a recalibration) or import a version with it"
                        ),
                        camera_id=c.camera_id,
                    )
                )
        age_h = max(0.0, (now_s - active.created_at.timestamp()) / 3600.0)
        if age_h > config.max_calibration_age_h:
            reasons.append(
                GateReason(
                    code="calibration_too_old",
                    message=(
                        f"active version {active.id} is {age_h:.1f} h old, more than "
                        f"gate.max_calibration_age_h = {config.max_calibration_age_h:g} h; "
                        "recalibrate the rig"
                    ),
                )
            )
    return Gate(
        rig_id=rig.id,
        ok=not reasons,
        reasons=tuple(reasons),
        enforce=config.enforce,
        calibration_version=active.id if active else None,
        age_h=age_h,
        max_calibration_age_h=config.max_calibration_age_h,
    )


def check(uow: UnitOfWork, settings: Settings, rig_id: str) -> Gate:
    """Read the rig, its active version and its firing alerts, and decide."""
    rig = uow.rigs.require(rig_id)
    cfg = settings.rig(rig_id)
    return evaluate(
        rig=rig,
        config=cfg.gate if cfg is not None else GateConfig(),
        active=uow.calibrations.active(rig_id),
        firing=uow.alerts.firing(rig_id),
        now_s=uow.clock(),
    )
