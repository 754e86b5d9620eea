"""Calwatch."""
