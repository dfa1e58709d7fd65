"""bench/pil.py's runner on a short span: a real board and bridge over the null modem produce the findings'
metrics, and the run is the in-process run of the same spec and seed with the link's one tick of dead time (so
the study's board simulates the spec's glider, environment and noise, and the host follows its schedule).
docs/pil.md.
"""
from __future__ import annotations

import dataclasses
import importlib.util
import math
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from server.experiments import studies as st
from sim import experiments as ex

pytestmark = pytest.mark.timeout(180)

ROOT = Path(__file__).resolve().parents[2]
SECONDS, SEED = 10.0, 1


def _pil_module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_pil", ROOT / "bench" / "pil.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_pil"] = mod
    spec.loader.exec_module(mod)
    return mod


def _rms_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.mean((a - b) ** 2))))


def test_pil_runner_gives_the_findings_metrics_of_the_in_process_run_with_one_tick_of_dead_time(
        tmp_path: Path) -> None:
    pil = _pil_module()
    theta0 = ex.final_estimates(st._run(ex.providers(True)["sec51"], SEED))[5]
    spec = pil.spec_for(5, 0.1, SECONDS)
    assert spec.steps == 100 and spec.reference.steps[0] == (0.25, math.radians(10.0))
    tr, link = pil.run_pil(spec, SEED, theta0, speed=1.0, folder=tmp_path)
    assert link["timeouts"] == 0 and link["bad_checksums"] == 0, link
    assert link["dead_1_share"] >= 0.8 and link["missing_records"] <= 0.2 * spec.steps, link
    r = pil.row(tr)
    assert all(math.isfinite(v) for v in r.values()), r
    assert r["work_j"] > 0.0 and r["reversals_per_min"] > 0.0, r
    assert link["ref_mismatches"] == 0, "the host followed the run's schedule on the board's clock"
    # the same spec in-process with the command one step late: the bridge's run, to a small part of the 10° turn
    model = st._run(dataclasses.replace(spec, delay_steps=1), SEED, theta0)
    diff = _rms_deg(tr.yaw_unwrapped_rad, model.yaw_unwrapped_rad)
    assert diff <= 0.3, f"bridge vs the 1-step model: {diff:.3f}° RMS; link {link}"
    assert _rms_deg(tr.true_yaw_rad, model.true_yaw_rad) <= 0.3, "the board's true yaw is the model's"
    work_model = pil.row(model)["work_j"]
    assert abs(r["work_j"] - work_model) <= 0.5 * work_model, f"the mass moved alike: {r}; link {link}"


def test_verdicts_compare_the_bridge_with_the_in_process_run_against_the_paper() -> None:
    pil = _pil_module()

    def run(hold: float, work: float, rev: float) -> dict[str, float]:
        return {"hold_max_deg": hold, "work_j": work, "reversals_per_min": rev}

    runs = {"o5-w2-0": {"in_process": run(1.3, 0.08, 12.0), "pil": run(2.3, 0.06, 10.0)},
            "o5-w2-0p1": {"in_process": run(2.5, 0.0014, 2.7), "pil": run(2.5, 0.0028, 2.7)},
            "o2-w2-0p1": {"in_process": run(1.7, 0.0048, 7.0), "pil": run(1.7, 0.0049, 7.0)}}
    v = pil.verdicts(runs)
    assert v["sec52_limit_cycle"] == "further" and v["table5_work_w2_0"] == "further"
    assert v["table5_work_w2_0.1"] == "closer"
    assert v["sec53_contrast_reversals_per_min"].startswith("kept, unchanged (2.59x in-process, 2.59x PIL")
    assert v["sec53_contrast_work_j"].startswith("kept, weaker (3.43x in-process, 1.75x PIL")
