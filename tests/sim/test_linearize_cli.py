"""``glider linearize`` as a real process: the JSON contract and the readable summary."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from sim.linearize import PAPER_EQUILIBRIUM, linearize, paper_tf_s, trim
from sim.params import GliderParams


def _glider(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "server", "linearize", *args], capture_output=True, text=True,
                          timeout=60, check=False)


def test_json_at_the_paper_state() -> None:
    proc = _glider("--at", "paper", "--json")
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout.strip().splitlines()[-1])
    assert {"equilibrium", "tf_s", "poles_s", "zeros_s", "tf_z", "arx"} <= set(d)
    eq = d["equilibrium"]
    assert (eq["u"], eq["w"], eq["theta"], eq["x_g_m"], eq["buoyancy_n"]) == (0.83, 0.011, -0.65, 0.0023, 4.9)
    lin = linearize(GliderParams.paper_linearization(), PAPER_EQUILIBRIUM, 4.9)
    np.testing.assert_allclose(d["tf_s"]["num"], lin.tf_s.num, rtol=1e-12)
    np.testing.assert_allclose(d["tf_s"]["den"], lin.tf_s.den, rtol=1e-12)
    np.testing.assert_allclose(d["arx"]["a"], lin.arx_a, rtol=1e-12)
    np.testing.assert_allclose(d["arx"]["b"], lin.arx_b, rtol=1e-12)
    assert len(d["poles_s"]) == 5 and len(d["zeros_s"]) == 3 and len(d["tf_z"]["den"]) == 6
    assert d["paper"]["tf_s"]["num"] == list(paper_tf_s()[0])


def test_json_at_trim_with_x_g() -> None:
    proc = _glider("--at", "trim", "--x-g", "0.0013", "--json")
    assert proc.returncode == 0, proc.stderr
    eq = json.loads(proc.stdout.strip().splitlines()[-1])["equilibrium"]
    s = trim(GliderParams(x_g_m=0.0013), 4.9)
    assert eq["u"] == pytest.approx(s[3], rel=1e-12) and eq["theta"] == pytest.approx(s[7], rel=1e-12)
    assert eq["residual_max"] < 1e-12


def test_readable_summary_and_bad_input() -> None:
    proc = _glider()
    assert proc.returncode == 0 and "F(s) =" in proc.stdout and "ARX (Eq. 23)" in proc.stdout
    bad = _glider("--x-g", "nan")
    assert bad.returncode == 2 and "--x-g" in bad.stderr
    bad = _glider("--at", "trim", "--buoyancy", "0")
    assert bad.returncode == 2 and "buoyancy_n" in bad.stderr
