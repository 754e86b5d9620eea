"""The automated recalibration run as a persisted state machine.

``FrameCollectors`` is the ingest path's way in: ``wants(rig_id, camera_id, timestamp_s)`` and
``offer(rig_id, camera_id, timestamp_s, image_gray)``.
"""

from service.recalibration.collector import (
    CameraSilent,
    CollectedFrame,
    CollectionWindow,
    FrameCollectors,
)

__all__ = ["CameraSilent", "CollectedFrame", "CollectionWindow", "FrameCollectors"]
