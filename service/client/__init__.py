"""Typed HTTP client for capture workers and recording software."""
