"""Wiring: app factory, worker pool, scheduler, lifecycle."""
