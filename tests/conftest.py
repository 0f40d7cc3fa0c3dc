"""Shared test set-up: puts this folder on sys.path so tests import ``mission_helpers``."""
