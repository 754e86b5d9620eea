"""Request bodies built from the example rig's nominal calibration."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from service.config import load_settings, nominal_cameras, nominal_tag_references

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "example.yaml"
#: The development tokens whose SHA-256 config/example.yaml holds.
TOKENS = {"read": "dev-read-token", "ingest": "dev-ingest-token", "admin": "dev-admin-token"}


def auth(role: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {TOKENS[role]}"}


def import_body(*, fx_scale: float = 1.0) -> dict[str, Any]:
    rig = load_settings(EXAMPLE, {}).rigs[0]
    cams = []
    for c in nominal_cameras(rig):
        d = c.to_json()
        d["K"][0][0] *= fx_scale
        d["K"][1][1] *= fx_scale
        d["rms_px"] = 0.21
        cams.append(d)
    refs = [t.to_json() for t in nominal_tag_references(rig)]
    return {"cameras": cams, "tag_references": refs}
