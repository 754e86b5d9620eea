"""The automated recalibration run as a persisted state machine, and validation-only runs.

- ``collector.FrameCollectors``: the ingest path's way in, ``wants(rig_id, camera_id,
  timestamp_s)`` and ``offer(rig_id, camera_id, timestamp_s, image_gray)``;
- ``manager.Recalibrations``: start (409 while a run is unfinished), recover at start-up,
  drift and cron triggers; ``runner.execute_run`` and ``validation_run.make_validator`` do the
  work; ``solve`` turns frames into a validated rig solution;
- ``simcapture`` / ``simrig``: the simulated capture loop and rig that tests and benches use.
"""

from service.recalibration.collector import (
    CameraSilent,
    CollectedFrame,
    CollectionWindow,
    FrameCollectors,
)

__all__ = ["CameraSilent", "CollectedFrame", "CollectionWindow", "FrameCollectors"]
