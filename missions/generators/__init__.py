"""Seeded map generators for the shipped missions (``python -m missions.generators.<name>``)."""
