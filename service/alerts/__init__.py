"""Alerts: rules, outbox and sinks."""
