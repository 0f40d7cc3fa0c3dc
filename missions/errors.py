"""Errors that carry data: which file, which field, what is wrong."""

from __future__ import annotations


class MissionError(ValueError):
    """A mission or map file that cannot be used. ``str()`` is one line for the CLI."""

    def __init__(self, path: str, field: str, problem: str) -> None:
        self.path = str(path)
        self.field = field
        self.problem = " ".join(str(problem).split())  # always one line
        super().__init__(f"{self.path}: {field}: {self.problem}" if field else f"{self.path}: {self.problem}")
