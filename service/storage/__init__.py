"""Persistence: SQLAlchemy models, repositories and sessions."""
