"""The package layering: which layer may import which, and what loads the compiled kernel.

The folders tell the architecture (README "Layout"); these tests keep them honest. They read
the import statements of every module (no execution) and, for the numba rule, import the
light modules in a fresh interpreter.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SERVER = ROOT / "server"


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
    return found


def _modules_under(folder: str) -> list[Path]:
    return sorted((SERVER / folder).rglob("*.py"))


@pytest.mark.parametrize(
    ("folder", "forbidden"),
    [
        # the numerics sit below the devices and know nothing of the web, storage or runs
        ("controllers", ("server.devices", "server.api", "server.storage", "server.runs")),
        # storage records runs; it does not reach up into scheduling or the web layer
        ("storage", ("server.scheduling", "server.api")),
        # the devices know the controllers and parameters, never the run worker or the web
        ("devices", ("server.runs", "server.api", "server.storage", "server.scheduling")),
    ],
)
def test_layer_does_not_import_upwards(folder: str, forbidden: tuple[str, ...]) -> None:
    offenders = [
        f"{path.relative_to(ROOT)} imports {name}"
        for path in _modules_under(folder)
        for name in sorted(_imports(path))
        if name.startswith(forbidden)
    ]
    assert offenders == []


def test_every_server_folder_is_a_regular_package() -> None:
    """A folder without ``__init__.py`` is left out of a non-editable install (the container)."""
    missing = [
        str(d.relative_to(ROOT))
        for d in SERVER.rglob("*")
        if d.is_dir() and d.name != "__pycache__" and any(d.glob("*.py"))
        if not (d / "__init__.py").exists()
    ]
    assert missing == []


@pytest.mark.parametrize(
    "module",
    ["server.devices.rig", "server.storage.export", "server.spec", "server.controllers.gains"],
)
def test_light_modules_do_not_load_numba(module: str) -> None:
    code = f"import sys, {module}; print('numba' in sys.modules)"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert out.stdout.strip() == "False", out.stderr


def test_the_server_starts_without_the_pdf_library_or_scipy_signal() -> None:
    """fpdf (0.3 s) loads with the first PDF and scipy.signal (0.9 s) not at all: the app's
    import is most of a server's start."""
    code = "import sys, server.app; print(sorted({'fpdf', 'scipy.signal'} & set(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert out.stdout.strip() == "[]", out.stderr
