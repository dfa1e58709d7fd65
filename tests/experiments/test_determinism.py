"""Runs are reproducible under --seed, in-process or on workers, and differ across seeds."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from server.cli import main
from server.cli.experiment import run_experiments
from sim import experiments as ex

TIMING = ("solve_us_median", "solve_us_p99")


def _strip(obj: object) -> object:
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in TIMING}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def test_same_seed_same_results_on_one_or_two_workers(tmp_path: Path, quick_all: tuple[Path, object]) -> None:
    run_experiments(["disturbance"], tmp_path / "a", seed=0, quick=True, workers=1, progress=False)
    fixture = json.loads((quick_all[0] / "disturbance" / "summary.json").read_text())
    mine = json.loads((tmp_path / "a" / "disturbance" / "summary.json").read_text())
    assert _strip(mine) == _strip(fixture)


def test_other_seed_other_excitation(tmp_path: Path, quick_all: tuple[Path, object]) -> None:
    assert main(["experiment", "estimator", "--quick", "--seed", "7", "--out", str(tmp_path), "--workers", "1",
                 "--no-progress"]) == 0
    seven = json.loads((tmp_path / "estimator" / "summary.json").read_text())
    zero = json.loads((quick_all[0] / "estimator" / "summary.json").read_text())
    assert seven["seed"] == 7
    assert seven["final"] != zero["final"]


def test_run_is_a_pure_function_of_its_generator() -> None:
    spec = ex.experiments(quick=True)["lake"][0]
    a = ex.run(spec, ex.paper_params(), ex.rng_for(3, spec))
    b = ex.run(spec, ex.paper_params(), ex.rng_for(3, spec))
    np.testing.assert_array_equal(a.u_m, b.u_m)
    np.testing.assert_array_equal(a.yaw_rad, b.yaw_rad)
    np.testing.assert_array_equal(a.theta, b.theta)


def test_paper_start_uses_the_printed_tables(tmp_path: Path) -> None:
    """--paper-start: the Sec. 5.2 run starts from Table 4 as printed (b0..b4 read as b1..b5)."""
    s = run_experiments(["buoyancy-steps"], tmp_path, quick=True, workers=1, progress=False, paper_start=True)
    run = s["buoyancy-steps"]["run"]
    assert run["start"] == {"a": [-0.58, -0.37, -0.18, -0.0095, 0.16], "b": [-0.080, -0.17, -0.17, -0.13, -0.093]}
    assert s["buoyancy-steps"]["runs"][0]["key"].endswith("-paper-start")
    assert run["mpc_held"] == 0 and run["du_abs_max_m"] <= 1e-4 * (1 + 1e-9)


def test_bad_arguments_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["experiment", "estimator", "--out", str(tmp_path), "--workers", "0"]) == 2
    assert "--workers must be >= 1" in capsys.readouterr().err
    assert main(["experiment", "estimator", "--out", str(tmp_path), "--seed", "-1"]) == 2
    with pytest.raises(SystemExit):
        main(["experiment", "no-such-experiment", "--out", str(tmp_path)])
    assert not any(tmp_path.iterdir())  # nothing written
