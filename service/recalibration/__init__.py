"""The automated recalibration run as a persisted state machine."""
