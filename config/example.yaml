# Calwatch example: one arm with a wrist camera and two fixed cameras, four table tags, a board.
# All distances in metres, angles in radians unless a key says otherwise. Poses are either
# {matrix: 4x4 row-major} or {translation: [x, y, z], quaternion_xyzw: [qx, qy, qz, qw]}.
# Check a config with `calwatch config check FILE`.

database_url: "${CALWATCH_DB:-sqlite:///./var/calwatch.db}"   # postgresql+psycopg://... for a fleet
spool_dir: ./var/spool                                          # frames waiting for analysis

rigs:
  - id: arm-1
    robot: {adapter: sim}                   # or {adapter: http, base_url: http://127.0.0.1:9100}
    cameras:
      - id: wrist
        serial: "W-21094"
        role: wrist                          # rides on the end effector: parent frame "ee"
        width: 1280
        height: 720
        model: pinhole
        # Nominal mounting from the drawings: 65 mm off the flange axis, 35 mm up,
        # tilted 15 deg toward the tool axis. Used by the simulator and the demo.
        nominal:
          hfov_deg: 87.0
          T_parent_camera: {translation: [0.0, 0.065, 0.035], quaternion_xyzw: [0.130526, 0.0, 0.0, 0.991445]}
      - id: overhead
        serial: "F-50311"
        role: fixed                          # parent frame "base"
        width: 1920
        height: 1080
        model: rational
        nominal:
          hfov_deg: 70.0
          # 1.25 m above the table centre, looking straight down, image x along -y of the base.
          T_parent_camera: {translation: [0.55, 0.0, 1.25], quaternion_xyzw: [0.707107, 0.707107, 0.0, 0.0]}
      - id: side
        serial: "F-50312"
        role: fixed
        width: 1280
        height: 800
        model: pinhole
        nominal:
          hfov_deg: 65.0
          # 0.95 m to the right of the table, 0.55 m up, looking at the table centre.
          T_parent_camera: {translation: [0.55, -0.95, 0.55], quaternion_xyzw: [-0.856080, 0.0, 0.0, 0.516843]}

    # The measured square length (calipers over 5 squares / 5), not the nominal one.
    board: {squares_x: 8, squares_y: 6, square_length: 0.0345, marker_length: 0.026,
            dictionary: DICT_6X6_250, legacy_pattern: false}

    fixed_tags:
      family: tag36h11
      size: 0.060                            # edge of the black border
      ids: [0, 1, 2, 3]
      # Where the tags were glued (the table corners, face up); the calibrations hold the
      # measured references, these are the nominal positions for the simulator.
      nominal:
        0: {translation: [0.35, -0.25, 0.0], quaternion_xyzw: [0.0, 0.0, 0.0, 1.0]}
        1: {translation: [0.75, -0.25, 0.0], quaternion_xyzw: [0.0, 0.0, 0.0, 1.0]}
        2: {translation: [0.75, 0.25, 0.0], quaternion_xyzw: [0.0, 0.0, 0.0, 1.0]}
        3: {translation: [0.35, 0.25, 0.0], quaternion_xyzw: [0.0, 0.0, 0.0, 1.0]}

    # A tag on the gripper's side plate, seen by the fixed cameras.
    ee_tag: {id: 20, size: 0.040, family: tag36h11,
             T_ee_tag: {translation: [0.0, -0.05, 0.06], quaternion_xyzw: [0.0, 0.707107, 0.0, 0.707107]}}

    # AprilTag settings for the fixed tags and the ee tag. auto (the default) chooses per tag from
    # its expected size in pixels (its reference pose projected through the calibration):
    # decimate 2 (then 1 if its region gives nothing) for tags of 24 px and more on their
    # shortest side, 1 below; refine_edges on when decimating, off at 1. min_tag_px is the
    # smallest tag a whole-frame search is set up for (a tag missing from its region, or with no
    # expected size: no reference or nominal pose, a wrist frame without a robot state near it);
    # under 24 those searches run at decimate 1, about 4.5x slower. A camera's own `detection:`
    # overrides the keys it gives, e.g. `- id: side ... detection: {min_tag_px: 16}`.
    detection: {decimate: auto, refine_edges: auto, min_tag_px: 24}

    thresholds: {fixed_tag_drift_mm: 2.0, wrist_discrepancy_mm: 3.0, wrist_window_episodes: 10,
                 temporal_offset_ms: 5.0, reprojection_rms_px: 0.5}
    monitoring: {sample_hz: 5}

    recalibration:
      # T_base_ee poses on a ring over the table, tool pointing down, tilted up to ~20 deg.
      poses:
        - {translation: [0.6700, 0.0000, 0.3700], quaternion_xyzw: [-0.993264, 0.0, -0.104485, 0.050093]}
        - {translation: [0.6539, 0.0600, 0.4200], quaternion_xyzw: [-0.980529, 0.150168, -0.090101, 0.088848]}
        - {translation: [0.6100, 0.1039, 0.4700], quaternion_xyzw: [-0.981782, 0.150231, -0.052042, 0.104054]}
        - {translation: [0.5500, 0.1200, 0.3700], quaternion_xyzw: [-0.995780, 0.0, 0.0, 0.091771]}
        - {translation: [0.4900, 0.1039, 0.4200], quaternion_xyzw: [-0.985756, -0.150432, 0.052111, 0.054226]}
        - {translation: [0.4461, 0.0600, 0.4700], quaternion_xyzw: [-0.984502, -0.150368, 0.090221, 0.002458]}
        - {translation: [0.4300, 0.0000, 0.3700], quaternion_xyzw: [0.993264, 0.0, -0.104485, 0.050093]}
        - {translation: [0.4461, -0.0600, 0.4200], quaternion_xyzw: [0.980529, -0.150168, -0.090101, 0.088848]}
        - {translation: [0.4900, -0.1039, 0.4700], quaternion_xyzw: [0.981782, -0.150231, -0.052042, 0.104054]}
        - {translation: [0.5500, -0.1200, 0.3700], quaternion_xyzw: [0.995780, 0.0, 0.0, 0.091771]}
        - {translation: [0.6100, -0.1039, 0.4200], quaternion_xyzw: [0.985756, 0.150432, 0.052111, 0.054226]}
        - {translation: [0.6539, -0.0600, 0.4700], quaternion_xyzw: [0.984502, 0.150368, 0.090221, 0.002458]}
      holdout: 3
      settle_s: 0.5
      frames_per_pose: 3
      auto_on_drift: true
      schedule_cron: "0 6 * * *"
      max_duration_s: 900
      auto_activate: true
      # An automatic run (drift or schedule) moves the robot only while an operator has armed
      # the rig (POST /v1/rigs/arm-1/recalibrations/arm {"for_s": 3600}, or
      # `calwatch recalibrate --arm 3600`) and no episode records; until then it waits as
      # waiting_for_arm. Omitted: true for adapter http, false for the simulator.
      require_armed: true

    gate: {max_calibration_age_h: 168, enforce: false}

alerts:
  - {kind: log}
  # - {kind: slack, url: "${SLACK_WEBHOOK_URL}"}
  # - {kind: webhook, url: "https://alerts.example.com/calwatch", secret: "${WEBHOOK_SECRET}"}
  # - {kind: alertmanager, url: "http://127.0.0.1:9093"}

# SHA-256 of each token, never the token. These are the development tokens
# dev-read-token, dev-ingest-token and dev-admin-token: replace them for any real use
# (`calwatch token new --role admin` prints a new token and its line).
auth:
  tokens:
    - {name: ops, role: read, sha256: "${CALWATCH_READ_SHA256:-55b31cd43866d183d7644f99242beb0f8ca0847597c3e6eb4b5788ef4844aeaf}"}
    - {name: capture, role: ingest, sha256: "${CALWATCH_INGEST_SHA256:-250137701da9b842b4ebb0ac1646d2fa798ddc50df0e54c2a29ae9cc249cadff}"}
    - {name: admin, role: admin, sha256: "${CALWATCH_ADMIN_SHA256:-1734d503f6aa6a047c36d113cbad769f719c93784b469b771c4c3e7c63adbefd}"}

metrics: {public: false}
