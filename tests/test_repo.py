"""Repository-wide checks: lint and the import contracts of the numerical core (STYLE.md §1)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _run(*cmd: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_ruff_clean() -> None:
    out = _run(str(BIN / "ruff"), "check", ".")
    assert out.returncode == 0, out.stdout + out.stderr


def test_core_imports_no_io() -> None:
    """control/ and sim/ import no transport, UI or server library; control does not know the plant."""
    out = _run(str(BIN / "lint-imports"), "--no-cache")
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.parametrize("package", ["control", "sim"])
def test_core_import_leaves_io_unloaded(package: str) -> None:
    code = (
        f"import sys, pkgutil, importlib, {package}\n"
        f"for m in pkgutil.walk_packages({package}.__path__, '{package}.'): importlib.import_module(m.name)\n"
        "io = ('zenoh', 'fastapi', 'uvicorn', 'rerun', 'serial', 'pydantic', 'cvxpy')\n"
        "bad = sorted(k for k in io if k in sys.modules)\n"
        "print(','.join(bad))\n"
    )
    out = _run(sys.executable, "-c", code)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"{package} pulls in {out.stdout.strip()}"
