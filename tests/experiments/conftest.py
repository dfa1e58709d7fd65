"""One quick run of ``glider experiment all`` shared by the tests of this folder (about 10 s on 2 cores)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def quick_all(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """``python -m server experiment all --quick --out DIR`` run as a real process; (DIR, its result)."""
    out = tmp_path_factory.mktemp("exp")
    proc = subprocess.run([sys.executable, "-m", "server", "experiment", "all", "--quick", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return out, proc
