"""Synthetic rigs: renderer, robot, capture worker and scenarios."""
