"""``python -m missions.generators``: regenerate every shipped map with its default seed."""

from __future__ import annotations

import importlib
import sys

GENERATORS = ("paper_plant", "warehouse_maze", "open_field")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv:
        sys.stderr.write(
            "python -m missions.generators: error: takes no flags; use python -m missions.generators.<name> --help\n"
        )
        return 2
    for name in GENERATORS:
        importlib.import_module(f"missions.generators.{name}").main([])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
