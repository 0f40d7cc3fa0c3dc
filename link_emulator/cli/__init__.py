"""Command-line entry points of ``python -m link_emulator``."""
