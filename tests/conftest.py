"""Suite-wide set-up: every ``glider`` process a test starts records into a temporary folder, not ./glider-data.

``glider serve`` and ``glider up`` record every dive by default into ``GLIDER_DATA`` (``./glider-data``), and
``glider up`` serves Rerun on the fixed ports 9876/9090. Tests that start them as subprocesses inherit this
environment: a session-wide temporary data folder and Rerun off (a test that wants either sets its own).

Numerics run as ``glider`` runs them: one OpenBLAS thread (``server.cli`` sets the same), set before
anything imports numpy. With OpenBLAS's default threads on this 2-core machine the recommended preset's 50 x 50
triangular solve costs milliseconds instead of microseconds per control step (the preview API tests took 67 s
instead of 19 s).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy (see above)

from collections.abc import Iterator

import pytest


@pytest.fixture(scope="session", autouse=True)
def _recordings_in_a_temporary_folder(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    saved = {k: os.environ.get(k) for k in ("GLIDER_DATA", "GLIDER_RERUN")}
    os.environ["GLIDER_DATA"] = str(tmp_path_factory.mktemp("glider-data"))
    os.environ["GLIDER_RERUN"] = "off"
    yield
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture(autouse=True)
def _a_data_folder_per_test(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """Each test's processes get their own data folder: a recorder refuses a folder another one holds, and a
    module's long-running service (started under the session's folder) may still run beside a test's own."""
    monkeypatch.setenv("GLIDER_DATA", str(tmp_path_factory.mktemp("glider-data")))
