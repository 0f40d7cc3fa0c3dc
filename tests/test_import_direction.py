"""Imports point down only (docs/ARCHITECTURE.md, "Dependency direction").

Every module of the four packages is parsed (ast, so lazy imports inside functions count
too) and each import of one of our packages is checked against the allowed edges:
missions -> nothing of ours; link_emulator -> missions (+ the vehicle's dialect, to read
frames); uav_firmware_sim -> missions, link_emulator; gcs_mec -> all. The generated dialect
bindings are exempt (mavgen output).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("missions", "link_emulator", "uav_firmware_sim", "gcs_mec")
ALLOWED = {
    "missions": set(),
    "link_emulator": {"missions", "uav_firmware_sim.dialect"},
    "uav_firmware_sim": {"missions", "link_emulator"},
    "gcs_mec": {"missions", "link_emulator", "uav_firmware_sim"},
}
EXEMPT = (ROOT / "uav_firmware_sim" / "dialect" / "generated",)


def _modules():
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            if not any(path.is_relative_to(e) for e in EXEMPT):
                yield pkg, path


def _imported(path: Path, root: Path = ROOT) -> list[tuple[int, str]]:
    """(line, absolute dotted target) of every import; ``from a.b import c`` gives ``a.b.c``
    (so ``from uav_firmware_sim import dialect`` names the dialect), relative imports resolved."""
    tree = ast.parse(path.read_text(), filename=str(path))
    parts = list(path.relative_to(root).with_suffix("").parts)
    here = parts[:-1]  # the package this module is in
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = here[: len(here) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]
    return out


def _violation(pkg: str, name: str) -> bool:
    top = name.split(".")[0]
    if top not in PACKAGES or top == pkg:
        return False
    return not any(name == a or name.startswith(a + ".") for a in ALLOWED[pkg])


def test_no_upward_imports():
    bad = [f"{path.relative_to(ROOT)}:{line} imports {name}"
           for pkg, path in _modules() for line, name in _imported(path) if _violation(pkg, name)]
    assert not bad, "upward imports (docs/ARCHITECTURE.md, Dependency direction):\n" + "\n".join(bad)


def test_parser_sees_lazy_and_relative_imports(tmp_path):
    mod = tmp_path / "uav_firmware_sim" / "x.py"
    mod.parent.mkdir()
    mod.write_text("from .brain import observe\n\ndef f():\n    from gcs_mec.twin import init_twin\n")
    names = [n for _, n in _imported(mod, root=tmp_path)]
    assert names == ["uav_firmware_sim.brain.observe", "gcs_mec.twin.init_twin"]
    assert _violation("uav_firmware_sim", names[1]) and not _violation("uav_firmware_sim", names[0])


@pytest.mark.parametrize("pkg, name, upward", [
    ("uav_firmware_sim", "gcs_mec.batch.modes", True),
    ("link_emulator", "gcs_mec.cli.common", True),
    ("missions", "link_emulator", True),
    ("link_emulator", "uav_firmware_sim.dialect", False),
    ("link_emulator", "uav_firmware_sim.brain", True),
    ("uav_firmware_sim", "link_emulator.delivery", False),
    ("gcs_mec", "uav_firmware_sim.brain.modes", False),
    ("uav_firmware_sim", "numpy", False),
])
def test_rule_itself(pkg, name, upward):
    assert _violation(pkg, name) is upward


def _module_file(name: str) -> Path | None:
    parts = name.split(".")
    while parts:
        base = ROOT.joinpath(*parts)
        for cand in (base.with_suffix(".py"), base / "__init__.py"):
            if cand.is_file():
                return cand
        parts = parts[:-1]
    return None


def _closure(entry_points) -> set[str]:
    """Our modules a process starting at ``entry_points`` can import (lazy imports included,
    package ``__init__`` files of every module on the way)."""
    seen: set[Path] = set()
    todo = [f for f in map(_module_file, entry_points) if f is not None]
    while todo:
        path = todo.pop()
        if path in seen or any(path.is_relative_to(e) for e in EXEMPT):
            continue
        seen.add(path)
        rel = path.relative_to(ROOT).parts
        for i in range(1, len(rel)):
            init = ROOT.joinpath(*rel[:i], "__init__.py")
            if init.is_file():
                todo.append(init)
        for _, name in _imported(path):
            if name.split(".")[0] in PACKAGES:
                f = _module_file(name)
                if f is not None:
                    todo.append(f)
    return {".".join(p.relative_to(ROOT).with_suffix("").parts) for p in seen}


SITL_ENTRY_POINTS = ("gcs_mec.cli.swarm", "gcs_mec.swarm.session", "gcs_mec.mec.coordinator",
                     "gcs_mec.mec.lockstep", "gcs_mec.swarm.orchestrator", "gcs_mec.cli.serve",
                     "uav_firmware_sim.cli", "uav_firmware_sim.host", "uav_firmware_sim.swarm_agent",
                     "link_emulator.cli.emulate")


def test_sitl_path_never_imports_the_batch_engine():
    """The SITL's numbers come from frames and emulator records only: nothing a SITL process
    can import reaches gcs_mec.batch (issue 8)."""
    mods = _closure(SITL_ENTRY_POINTS)
    assert "gcs_mec.mec.coordinator" in mods and "uav_firmware_sim.brain.step" in mods  # the walk works
    assert not [m for m in mods if m.startswith("gcs_mec.batch")], sorted(m for m in mods if "batch" in m)
