"""Item 7 of issue 15: the report's sentences that state a result are computed from the run they describe.

Each test takes the summaries of the shared quick run, changes one number, renders the report again and sees
the sentence follow the data.
"""
from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import pytest

from server.cli.experiment import NAMES
from server.experiments.report import report_markdown

TIMING = {"steps": 1, "runs_wall_s": 1.0, "total_wall_s": 1.0, "workers": 1}


@pytest.fixture(scope="module")
def summaries(quick_all: tuple[Path, object]) -> dict[str, Any]:
    return {n: json.loads((quick_all[0] / n / "summary.json").read_text()) for n in NAMES}


def _text(s: dict[str, Any]) -> str:
    return report_markdown(s, seed=0, quick=True, timing=TIMING)


def test_the_rendered_summaries_are_the_written_report(quick_all: tuple[Path, object],
                                                       summaries: dict[str, Any]) -> None:
    written = (quick_all[0] / "report.md").read_text()
    for line in _text(summaries).splitlines():
        if line.startswith("**Differences explained.**"):
            assert line in written


def test_lake_settling_sentence_follows_the_run(summaries: dict[str, Any]) -> None:
    s = copy.deepcopy(summaries)
    s["lake"]["lake"]["settle_s"] = [math.nan, 12.5]
    assert "does **not** settle within 2° after 1 of the 2 reference steps" in _text(s)
    s["lake"]["lake"]["settle_s"] = [10.0, 12.5]
    text = _text(s)
    assert "settles within 2° after every reference step (10, 12.5 s)" in text
    assert "does **not** settle" not in text


def test_table4_ranges_are_the_estimates(summaries: dict[str, Any]) -> None:
    s = copy.deepcopy(summaries)
    s["estimator"]["final"]["a"] = [-0.5, -0.3, -0.2, -0.01, 0.1]
    s["estimator"]["final"]["b"] = [-0.2, -0.15, -0.1, -0.05, -0.01]
    text = _text(s)
    assert "its a_i run from -0.5 (a_1) to 0.1 (a_5)" in text
    assert "its b_i lie in [-0.2, -0.01]" in text
    assert "Table 4's sign in 10 of 10 coefficients" in text
    s["estimator"]["final"]["b"] = [0.2, 0.15, 0.1, 0.05, 0.01]
    text = _text(s)
    assert "Table 4's sign in 5 of 10" in text and "which our run does not reproduce" in text


def test_buoyancy_steps_and_limit_cycle_sentences(summaries: dict[str, Any]) -> None:
    s = copy.deepcopy(summaries)
    s["buoyancy-steps"]["buoyancy_steps"][0]["tracking_max_after_rad"] = math.radians(5.0)
    assert "leaves the reference by up to 5.00° after a buoyancy step" in _text(s)
    s["buoyancy-steps"]["run"]["du_rms_m"] = 0.3e-4
    assert "Δu mostly inside its bound (Δu RMS 0.030 mm" in _text(s)


def test_sweep_sentence_follows_the_inputs(summaries: dict[str, Any]) -> None:
    s = copy.deepcopy(summaries)
    assert "More w2 gives a calmer input" in _text(s)
    s["weight-sweep"]["by_w2"][2]["du_rms_m"] = 1.0
    assert "More w2 does not calm the input at every step of w2" in _text(s)


def test_disturbance_recovery_sentence(summaries: dict[str, Any]) -> None:
    s = copy.deepcopy(summaries)
    s["disturbance"]["disturbance"]["recovery_s"] = None
    text = _text(s)
    assert "does **not** return within 2.00°" in text and "the closed loop is stable" not in text


def test_order_verdict_sentence(summaries: dict[str, Any]) -> None:
    s = copy.deepcopy(summaries)
    by = s["order"]["by_order"]
    by["2"]["tracking_hold_rms_rad"] = 0.5 * by["5"]["tracking_hold_rms_rad"]
    assert "Unlike the paper, the 2nd-order model does not track worse" in _text(s)
