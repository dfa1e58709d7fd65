"""The experiments' metrics against physically meaningful bounds (quick runs, seed 0)."""
from __future__ import annotations

import csv
import itertools
import json
import math
from pathlib import Path

import numpy as np

from server.schema import DU_MAX_M, U_MAX_M
from sim import experiments as ex


def _summary(out: Path, name: str) -> dict:
    return json.loads((out / name / "summary.json").read_text())


def _columns(out: Path, name: str, glider: str, *cols: str) -> list[np.ndarray]:
    with (out / name / "telemetry.csv").open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["glider"] == glider]
    return [np.array([r[c] for r in rows]) for c in cols]


def test_estimator_predicts_after_convergence(quick_all: tuple[Path, object]) -> None:
    s = _summary(quick_all[0], "estimator")
    assert s["pred_err_rms_rad"] < 0.1 * s["yaw_span_rad"]       # Fig. 9: y1 ≈ y2
    assert s["pred_err_max_rad"] < 0.01                            # well under a degree per step
    assert math.isfinite(s["param_convergence_s"])
    # With a weak prior the same RLS predicts the next step far better than "no change" (docs/results.md).
    assert s[f"order5_p0_{ex.DIAGNOSTIC_P0:g}"]["pred_err_ratio"] < 0.2
    # Table 4's sign pattern: every b_i negative (y_G > 0 turns the glider to negative yaw).
    assert all(b < 0 for b in s["final"]["b"])


def test_inputs_never_violate_eqs_33_34(quick_all: tuple[Path, object]) -> None:
    out = quick_all[0]
    for name, runs in ex.experiments(quick=True).items():
        for spec in runs:
            if spec.drive != "mpc":
                continue
            (u,) = _columns(out, name, spec.glider, "u_m")
            u = u.astype(float)
            assert np.max(np.abs(u)) <= U_MAX_M * (1 + 1e-9), (name, spec.key)
            assert np.max(np.abs(np.diff(u))) <= DU_MAX_M * (1 + 1e-9), (name, spec.key)


def test_energy_falls_and_tracking_degrades_with_w2(quick_all: tuple[Path, object]) -> None:
    rows = _summary(quick_all[0], "weight-sweep")["by_w2"]
    assert [r["w2"] for r in rows] == list(ex.SWEEP_W2)
    energy = [r["energy_j"] for r in rows]
    assert all(b < a for a, b in itertools.pairwise(energy)), energy   # the trend of Table 5
    assert energy[0] > 10 * energy[-1]
    du = [r["du_rms_m"] for r in rows]
    assert du[0] > du[-1]                                                          # Fig. 17: calmer input
    assert rows[-1]["tracking_rms_rad"] > rows[0]["tracking_rms_rad"]              # Fig. 18: poorer tracking


def test_buoyancy_steps_tracked(quick_all: tuple[Path, object]) -> None:
    s = _summary(quick_all[0], "buoyancy-steps")
    assert s["run"]["tracking_hold_rms_rad"] < math.radians(2.0)
    assert s["run"]["mpc_held"] == 0
    assert [x["t_s"] for x in s["buoyancy_steps"]] == [50.0, 87.5]   # 200 s and 350 s, quick (÷4)


def test_second_order_tracks_worse(quick_all: tuple[Path, object]) -> None:
    by = _summary(quick_all[0], "order")["by_order"]
    assert by["2"]["order"] == 2 and by["5"]["order"] == 5
    assert by["2"]["tracking_hold_rms_rad"] > by["5"]["tracking_hold_rms_rad"]
    t0, t1 = _summary(quick_all[0], "order")["vibration_window_s"]
    assert 0.0 <= t0 < t1 <= 100.0


def test_disturbance_recovered(quick_all: tuple[Path, object]) -> None:
    d = _summary(quick_all[0], "disturbance")["disturbance"]
    assert d["disturbance_from_s"] == 27.5 and d["disturbance_to_s"] == 31.25
    assert d["recovery_s"] is not None and 0.0 <= d["recovery_s"] <= d["window_to_s"] - d["disturbance_to_s"]
    assert d["true_yaw_excursion_max_rad"] < 2 * d["impulse_rad"]


def test_lake_phases(quick_all: tuple[Path, object]) -> None:
    out = quick_all[0]
    t, u, mode, b, depth, a1 = _columns(out, "lake", "lake", "t_s", "u_m", "mode", "buoyancy_n", "depth_m",
                                        "estimate.a[1]")
    t, u, b, depth, a1 = (x.astype(float) for x in (t, u, b, depth, a1))
    off = t < ex.LAKE_ACTIVE_S / 4
    assert set(mode[off]) == {"off"} and set(mode[~off]) == {"auto"}
    assert np.all(u[off] == 0.0) and np.all(a1[off] == a1[0])       # controller and estimator off
    assert np.all(np.diff(b) >= 0) and b[-1] > b[0] + 1.0            # the pump's ramp (Fig. 27)
    assert depth[-1] > depth[0] + 1.0                                 # it dives (Fig. 28)
    s = _summary(out, "lake")
    assert len(s["calibration"]["final"]["a"]) == 5
    assert s["lake"]["tracking_hold_rms_rad"] < math.radians(10.0)


def test_long_horizon_removes_the_limit_cycle(quick_all: tuple[Path, object]) -> None:
    """Beyond the paper: the recommended (long-horizon) preset holds the heading far better than p = 5."""
    s = _summary(quick_all[0], "buoyancy-steps")
    rec, paper = s["recommended"], s["run"]
    assert s["runs"][1]["pilot"] == "recommended"
    assert rec["tracking_hold_rms_rad"] < 0.5 * paper["tracking_hold_rms_rad"]
    assert rec["du_rms_m"] < paper["du_rms_m"]
    assert rec["du_abs_max_m"] <= DU_MAX_M * (1 + 1e-9) and rec["u_abs_max_m"] <= U_MAX_M * (1 + 1e-9)
