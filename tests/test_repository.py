"""Rules of the repository itself: tests read only files in it or files they make, and imports
run one way (the pure core and the adapters never import a driver or the CLI)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "groundstation"

# A path literal into a scratch or home location of some machine: tmp_path, the repository
# (REPO / ...) or the package's resources are what tests and code may read instead. System
# paths (/usr/bin/chromium, /proc, /dev/null) name the machine's programs, not its files.
SCRATCH_PATH = re.compile(
    r"""["'](/(?:tmp|work|home|root|mnt|media|scratch|data|srv|opt|var|Users|notes)(?:/[^"'\s]*)?)["']"""
)

DRIVERS = ("cli", "live", "sim", "mock", "bench")
LOWER = ("core", "config", "edges", "analysis")


def _sources() -> list[Path]:
    files = sorted(PACKAGE.rglob("*.py")) + sorted((REPO / "tests").rglob("*.py"))
    return [f for f in files if "__pycache__" not in f.parts]


def test_scratch_path_pattern_finds_what_it_must() -> None:
    # Built from parts so that this file holds no scratch path itself.
    work, tmp = "/" + "work", "/" + "tmp"
    assert SCRATCH_PATH.search(f'SNIPPET = Path("{work}/notes/controllers_cfo.toml")')
    assert SCRATCH_PATH.search(f"open('{tmp}/x.mcap')")
    assert not SCRATCH_PATH.search('CHROMIUM = "/usr/bin/chromium"')
    assert not SCRATCH_PATH.search('tmp_path / "tmp" / "x.toml"')


def test_no_absolute_paths_to_scratch_locations() -> None:
    found = [
        f"{f.relative_to(REPO)}:{n}: {m.group(1)}"
        for f in _sources()
        for n, line in enumerate(f.read_text().splitlines(), 1)
        for m in SCRATCH_PATH.finditer(line)
    ]
    assert not found, "absolute paths outside the repository:\n" + "\n".join(found)


def _imported_packages(path: Path) -> set[str]:
    """The groundstation sub-packages a module imports (``groundstation.X...`` -> ``X``)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names: list[str] = []
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = (
                [f"groundstation.{a.name}" for a in node.names]
                if node.module == "groundstation"
                else [node.module]
            )
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        out.update(n.split(".")[1] for n in names if n.startswith("groundstation."))
    return out


@pytest.mark.parametrize("layer", LOWER)
def test_lower_layers_never_import_a_driver_or_the_cli(layer: str) -> None:
    bad = {
        str(f.relative_to(REPO)): sorted(_imported_packages(f) & set(DRIVERS))
        for f in sorted((PACKAGE / layer).rglob("*.py"))
    }
    assert not {k: v for k, v in bad.items() if v}


def test_core_imports_only_core() -> None:
    bad = {
        str(f.relative_to(REPO)): sorted(_imported_packages(f) - {"core", "errors"})
        for f in sorted((PACKAGE / "core").rglob("*.py"))
    }
    assert not {k: v for k, v in bad.items() if v}


def test_the_driver_packages_exist_and_drivers_is_gone() -> None:
    assert all((PACKAGE / d / "__init__.py").is_file() for d in DRIVERS)
    assert not list((PACKAGE / "drivers").glob("*.py"))


def test_import_graph_check_sees_a_violation(tmp_path: Path) -> None:
    mod = tmp_path / "m.py"
    mod.write_text("from groundstation.live.service import LiveService\nimport groundstation.sim\n")
    assert _imported_packages(mod) == {"live", "sim"}


MAX_MODULE_LINES = 700


def test_no_module_is_over_700_lines() -> None:
    """A module past this size does more than one job (STYLE.md): split it by concern."""
    long = {
        str(f.relative_to(REPO)): n
        for f in sorted(PACKAGE.rglob("*.py"))
        if "__pycache__" not in f.parts
        and (n := len(f.read_text().splitlines())) > MAX_MODULE_LINES
    }
    assert not long
