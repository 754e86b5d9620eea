"""Reliability tests: real ``calwatch serve`` processes (see rel_helpers.py)."""
