"""Dependency direction and clock discipline, checked on the source (ast), not by convention."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# package -> packages of this project it must never import
FORBIDDEN = {
    "host": {"emulator", "firmware_stub", "auvhil"},
    "emulator": {"host", "auvhil"},
    "firmware_stub": {"host", "auvhil"},
    "protocol": {"host", "emulator", "firmware_stub", "vehicle", "auvhil"},
    "vehicle": {"host", "emulator", "firmware_stub", "protocol", "auvhil"},
}


def imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_dependencies_point_one_way(package):
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        wrong = imported_packages(path) & FORBIDDEN[package]
        if wrong:
            bad.append(f"{path.relative_to(ROOT)} imports {sorted(wrong)}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_wall_clock_reads(package):
    """Time comes from the board (lockstep) or is measured with perf_counter, never read."""
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and node.attr in {"time", "now", "utcnow"} and \
                    isinstance(node.value, ast.Name) and node.value.id in {"time", "datetime"}:
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.value.id}.{node.attr}")
    assert not bad, "\n".join(bad)
