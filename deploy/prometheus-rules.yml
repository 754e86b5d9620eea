# Prometheus alert rules over Calwatch's /metrics. Calwatch raises its own drift alerts (and
# pushes them to Alertmanager with the alertmanager sink); these rules watch the service itself
# and give dashboards-only sites the same signals.
groups:
  - name: calwatch
    rules:
      - alert: CalwatchDown
        expr: up{job="calwatch"} == 0
        for: 2m
        labels: {severity: critical}
        annotations:
          summary: "Calwatch at {{ $labels.instance }} does not answer /metrics"

      - alert: CalwatchStorageUnreadable
        expr: calwatch_storage_up == 0
        for: 2m
        labels: {severity: critical}
        annotations:
          summary: "Calwatch at {{ $labels.instance }} cannot read its database"

      - alert: CalwatchRecordingGateClosed
        expr: calwatch_gate_open == 0
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "rig {{ $labels.rig }} may not record (see its gate on the status page)"

      - alert: CalwatchFixedTagDrift
        expr: calwatch_fixed_tag_drift_meters > on(rig, camera, instance, job) calwatch_threshold_fixed_tag_drift_meters
        labels: {severity: critical}
        annotations:
          summary: "{{ $labels.rig }}/{{ $labels.camera }}: fixed-tag drift {{ $value | humanize }}m over its threshold"

      - alert: CalwatchWristDiscrepancy
        expr: calwatch_wrist_discrepancy_window_meters > on(rig, camera, instance, job) calwatch_threshold_wrist_discrepancy_window_meters
        labels: {severity: critical}
        annotations:
          summary: "{{ $labels.rig }}/{{ $labels.camera }}: wrist camera disagrees with the kinematics by {{ $value | humanize }}m"

      - alert: CalwatchCalibrationAgeing
        # 90 % of the default gate.max_calibration_age_h (168 h)
        expr: time() - calwatch_calibration_created_timestamp_seconds > 0.9 * 168 * 3600
        labels: {severity: warning}
        annotations:
          summary: "rig {{ $labels.rig }}: the active calibration is {{ $value | humanizeDuration }} old; schedule a recalibration"

      - alert: CalwatchCameraSilent
        expr: (time() - calwatch_camera_last_frame_timestamp_seconds > 300) and on(rig, instance, job) calwatch_episodes{status="recording"} > 0
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.rig }}/{{ $labels.camera }} sent no frame for 5 min while an episode records"

      - alert: CalwatchRecalibrationFailed
        expr: delta(calwatch_recalibration_runs{state="failed"}[1h]) > 0
        labels: {severity: warning}
        annotations:
          summary: "rig {{ $labels.rig }}: a recalibration run failed in the last hour (the active calibration is unchanged)"

      - alert: CalwatchIngestQueueNearlyFull
        expr: calwatch_ingest_queue_depth / calwatch_ingest_queue_capacity > 0.9
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "Calwatch at {{ $labels.instance }}: the detection queue is over 90 % full (capture workers get 429)"

      - alert: CalwatchFramesRejected
        expr: sum by (rig, camera) (rate(calwatch_ingest_frames_total{outcome="rejected"}[10m])) > 0.1
        for: 10m
        labels: {severity: warning}
        annotations:
          summary: "{{ $labels.rig }}/{{ $labels.camera }}: frames refused (bad images?) at {{ $value | humanize }}/s"

      - alert: CalwatchDetectionSlow
        expr: histogram_quantile(0.95, sum by (le) (rate(calwatch_detection_duration_seconds_bucket[10m]))) > 1
        for: 15m
        labels: {severity: warning}
        annotations:
          summary: "Calwatch at {{ $labels.instance }}: 95th percentile tag detection over 1 s"
