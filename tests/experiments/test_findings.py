"""``glider findings`` (issue 15): a real quick run of some studies, and verdicts that follow the data."""
from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from server.cli import main
from server.experiments import findings as fd
from server.experiments.studies import PAPER_TABLE5, reading_fit

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def quick_findings(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``glider findings --quick`` on one seed, the cheap studies only (the full page: docs/findings.md)."""
    out = tmp_path_factory.mktemp("findings")
    proc = subprocess.run([sys.executable, "-m", "server", "findings", "--quick", "--seeds", "0", "--out",
                           str(out), "--docs", str(out / "docs"), "--only", "order,table6,equilibrium"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_the_page_and_its_figures(quick_findings: Path) -> None:
    text = (quick_findings / "docs" / "findings.md").read_text()
    for heading in ("## 1. Sec. 5.3", "## 4. Table 6", "## 6. The position"):
        assert heading in text
    assert text.count("| claim | paper | ours | decided by | verdict |") == 4   # items 1, 4, 6 and 7
    for name in ("findings-order-w2-0.png", "findings-order-w2-0p1.png", "findings-table6.png"):
        assert (quick_findings / "docs" / "results" / name).read_bytes()[:4] == b"\x89PNG"
        assert f"(results/{name})" in text and (quick_findings / name).is_file()
    data = json.loads((quick_findings / "findings.json").read_text())
    assert {r["order"] for r in data["order"]["rows"]} == {2, 5}
    assert data["equilibrium"]["paper_xz_m"] == [321.58, 255.86]


def test_equilibrium_x_is_where_the_glide_is_after_500_s(quick_findings: Path) -> None:
    eq = json.loads((quick_findings / "findings.json").read_text())["equilibrium"]
    assert abs(eq["from_sec51"]["x_at_500s_m"] / 321.58 - 1) < 0.01
    assert eq["listed_state_slope"] > eq["trim_slope"]   # the listed glide is steeper than our trim


def test_bad_arguments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["findings", "--out", str(tmp_path), "--seeds", "x"]) == 2
    assert main(["findings", "--out", str(tmp_path), "--only", "nope"]) == 2
    assert "unknown study" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def _order(rev2: float, work2: float) -> dict[str, Any]:
    base = {"tracking_hold_rms_rad": 0.01, "tracking_hold_max_rad": 0.02, "yaw_rate_hf_rms_rad_s": 0.004,
            "reversals_per_min": 3.0, "energy_j": 1e-3}
    rows = []
    for w2 in (0.0, 0.1):
        rows.append({"w2": w2, "order": 5, "seed": 0, **base})
        two = dict(base, reversals_per_min=3.0 * (rev2 if w2 == 0.1 else 1.0),
                   energy_j=1e-3 * (work2 if w2 == 0.1 else 1.0))
        rows.append({"w2": w2, "order": 2, "seed": 0, **two})
    return {"rows": rows, "seeds": [0]}


def test_order_verdict_follows_the_data() -> None:
    v = fd.order_verdict(_order(3.0, 3.0))
    assert v["shown_at"] == [0.1] and v["meant_w2"] == 0.1
    assert "paper most likely ran w2 = 0.1" in "\n".join(fd._item1(_order(3.0, 3.0)))
    v = fd.order_verdict(_order(1.0, 1.0))
    assert v["shown_at"] == []
    assert "contrast (≥ 1.5× in reversals and work) at neither weight" in "\n".join(fd._item1(_order(1.0, 1.0)))


def test_limit_cycle_verdict_follows_the_data() -> None:
    def row(variant: str, peak: float) -> dict[str, Any]:
        return {"variant": variant, "seed": 0, "tracking_hold_rms_rad": peak / 2, "tracking_hold_max_rad": peak,
                "reversals_per_min": 1.0, "energy_j": 1e-3, "mpc_held": 0.0}

    study = {"rows": [row("paper (p = 5)", 0.02), row("p = 20", 0.001), row("PIL delay 1 step", 0.04)],
             "seeds": [0]}
    v = fd.limit_cycle_verdict(study)
    assert v["gone"] == ["p = 20"] and v["delays"] == {"PIL delay 1 step": pytest.approx(2.0)}
    study["rows"][1]["tracking_hold_max_rad"] = 0.019
    assert fd.limit_cycle_verdict(study)["gone"] == []
    assert "removed (hold max < 0.25× ours) by: none" in "\n".join(fd._item5(study))


def test_table5_readings() -> None:
    exact = dict(PAPER_TABLE5)
    fit = reading_fit(exact)
    assert fit["max_abs_log10"] == pytest.approx(0.0) and fit["cliff"] == pytest.approx(fit["paper_cliff"])
    scaled = {w: 1e3 * v for w, v in exact.items()}    # a unit factor: all off, nothing left after the factor
    fit = reading_fit(scaled)
    assert fit["max_abs_log10"] == pytest.approx(3.0)
    assert fit["max_abs_log10_after_factor"] == pytest.approx(0.0, abs=1e-12)
    assert fit["best_factor"] == pytest.approx(1e-3)
    assert math.isinf(reading_fit(dict.fromkeys(exact, 0.0))["max_abs_log10"])


def test_convergence_verdict_follows_the_data() -> None:
    def row(variant: str, t: float) -> dict[str, Any]:
        return {"variant": variant, "seed": 0, "param_convergence_s": 10.0, "free_run_convergence_s": t,
                "free_run_ratio_at_40s": 0.4, "free_run_ratio_final": 0.3, "one_step_ratio": 0.1,
                "window_s": [400.0, 500.0]}

    study = {"rows": [row("paper", math.nan), row("P(0) = 1e9 I", 30.0)], "seeds": [0], "held_out_s": 100.0,
             "tol": 0.5}
    assert fd.convergence_verdict(study)["fast"] == ["P(0) = 1e9 I"]
    assert "not reproduced with the paper's settings" in "\n".join(fd._item2(study))
    fast = copy.deepcopy(study)
    fast["rows"][0]["free_run_convergence_s"] = 40.0
    assert "| reproduced with the paper's settings" in "\n".join(fd._item2(fast))
