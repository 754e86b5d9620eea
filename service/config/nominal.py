"""The calibration a rig's configuration implies: nominal intrinsics and mountings.

This is what a rig looks like on paper before anything was measured. The demo imports it as a
first version; the simulator renders the same numbers. Cameras without a nominal mounting get
the identity in their parent frame.
"""

from __future__ import annotations

import numpy as np

from service.calibration.model import CameraCalibration, TagReference
from service.config.models import RigConfig


def nominal_cameras(rig: RigConfig) -> list[CameraCalibration]:
    """One :class:`CameraCalibration` per configured camera, from ``nominal``."""
    out = []
    for c in rig.cameras:
        T = (
            c.nominal.T_parent_camera.T()
            if c.nominal is not None and c.nominal.T_parent_camera is not None
            else np.eye(4)
        )
        out.append(
            CameraCalibration(
                camera_id=c.id,
                serial=c.serial,
                intrinsics=c.nominal_model(),
                parent=c.parent_frame,
                T_parent_camera=T,
                rms_px=None,
                time_offset_s=0.0,
            )
        )
    return out


def nominal_tag_references(rig: RigConfig) -> list[TagReference]:
    """Rig-wide references (``camera_id=None``) for the fixed tags with a nominal pose."""
    if rig.fixed_tags is None:
        return []
    return [
        TagReference(tag_id=i, camera_id=None, T_base_tag=pose.T(), n_frames=0)
        for i, pose in sorted(rig.fixed_tags.nominal.items())
    ]
