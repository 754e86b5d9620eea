"""Drift and clock monitors: pure functions over detections, robot states and a calibration."""
