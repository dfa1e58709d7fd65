"""The ``report.md`` of the paper's experiments.

:func:`write_report` writes ``report.md`` (and :func:`write_docs` ``docs/results.md``): the paper's Tables 4, 5
and 6 beside ours, every figure (drawn by :mod:`server.experiments.figures`), and the differences explained.
"""
from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from control.energy import INNER_MASS_KG
from server.experiments.figures import REC_P
from server.experiments.summary import PAPER_CONVERGENCE_S, PAPER_TABLE4, PAPER_TABLE6, SETTLE_TOL_RAD
from sim import experiments as ex
from sim.experiments import DT_S, DU_MAX_M

GLIDER_MASS_KG = 49.193  # Table 2 (the m of Eqs. 45-46)


def _f(v: Any, fmt: str = ".3g", scale: float = 1.0) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return format(v * scale, fmt)


def _pow10(v: float) -> str:
    """``1e9`` rather than ``1e+09``."""
    exp = round(math.log10(v))
    return f"1e{exp}" if math.isclose(v, 10.0**exp) else f"{v:g}"


def _deg_s(v: Any, fmt: str = ".2f") -> str:
    return _f(v, fmt, 180.0 / math.pi)


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return lines + ["| " + " | ".join(r) + " |" for r in rows]


def _images(summary: dict[str, Any], name: str, prefix: str) -> list[str]:
    base = f"{prefix}/" if prefix else f"{name}/"
    return [f"![{p}]({base}{p})" for p in summary.get("figures", [])] + [""]


def _theta_rows(paper: dict[str, list[float]], cols: Sequence[dict[str, list[float]]]) -> list[list[str]]:
    rows = []
    for which in ("a", "b"):
        for i, pv in enumerate(paper[which]):
            rows.append([f"{which}{i + 1}", _f(pv), *[_f(c[which][i]) for c in cols]])
    return rows


def report_markdown(summaries: dict[str, dict[str, Any]], *, seed: int, quick: bool, timing: dict[str, Any],
                    image_prefix: str = "") -> str:
    """The text of ``report.md``. Images link to ``NAME/fig.png`` (or ``image_prefix/fig.png`` if given)."""
    s = summaries
    L: list[str] = ["# The paper's experiments, reproduced", ""]
    L += [f"Produced by `glider experiment all --seed {seed}{' --quick' if quick else ''}`: "
          f"{timing['steps']} control steps in {timing['runs_wall_s']:.1f} s of runs, "
          f"{timing['total_wall_s']:.1f} s with all files, on {timing['workers']} worker process(es). "
          "Every experiment's `DIR/NAME/` also holds `telemetry.csv`, `summary.json` (all numbers below and "
          "more) and `recording.rrd` (open with `rerun recording.rrd`). This page in the repository is "
          "regenerated with `glider experiment all --out /tmp/exp --docs docs`.", "",
          "The paper's findings that these runs do not reproduce are each put to an experiment in "
          "[findings.md](findings.md) (`glider findings --out DIR --docs docs`).", ""]
    if timing.get("paper_start"):
        L += ["**Run with `--paper-start`:** the 5th-order MPC runs start from the printed Tables 4 and 6, "
              "not from our own estimates as described below.", ""]
    L += ["## Choices where the paper is silent", "",
          "- **Reference headings** (Secs. 5.2-5.4): 0 until 10 s, +10° from 10 s, -10° from 230 s; the buoyancy "
          "steps (200 s, 350 s) and the disturbance (110-125 s) fall on constant references. Lake: 0, +10° from "
          "25 s (when the controller starts), -10° from 110 s.",
          "- **Spans**: 400 s for Secs. 5.1-5.4 (Eq. 44 sums 3998 terms, i.e. 4000 samples); 200 s for each lake "
          "step (the 800 ml tank fills in 200 s at 4 ml/s). `--quick` divides every time by 4.",
          "- **Start parameters**: Secs. 5.2-5.4 start from *our* Sec. 5.1 final estimate, as the paper starts "
          "from its own Sec. 5.1 result (Table 4); the 2nd-order run from a 2nd-order estimator fed the same "
          "Sec. 5.1 data. The lake run starts from our calibration run (the role of Table 6). The printed "
          "tables are kept as `start=\"table4\"`/`\"table6\"` in `sim.experiments`.",
          "- **Environment** (`sim.environment`): buoyancy steps of +1 N each on 4.9 N; two +0.2 rad impulses "
          "on the *measured* yaw; lake: B from 1 N rising ρ·g·4 ml/s until 800 ml, surface waves (3° RMS yaw, "
          "decaying with depth), compass noise 0.3°.",
          "- **Calibration command** (Fig. 23): random levels in ±1.5 mm held 4-12 s, slewed at 0.1 mm/step.",
          "- **Controller**: the vehicle's own `control.autopilot.Autopilot` with `AutopilotConfig.paper` (ARX "
          "order 5 or 2, p = 5, s1 = 2π rad, s2 = 0.01 m, |u| ≤ 5 mm, |Δu| ≤ 0.1 mm per step, λ = 1, "
          "P(0) = 1000 I). Beyond the paper, Sec. 5.2 also shows `AutopilotConfig.recommended` ("
          f"{REC_P} with ramp move blocking). The open-loop runs (Sec. 5.1, lake step 1) drive "
          "`control.rls.RlsEstimator` directly: "
          "the Sec. 5.1 excitation jumps up to 3 mm per step, which the autopilot's rate-limited manual mode "
          "would not pass.",
          "- **Metrics**: tracking error y - r of the measured yaw; *hold* excludes the first 60 s (15 % of the "
          "span) after each reference step; *settle* = time until |y - r| stays within 2°; *vibration* = RMS of "
          "Δu, reversals of Δu per minute (moves under 1 µm ignored) and the RMS of the yaw rate's part above "
          "~0.2 Hz (rate minus its 5 s moving mean); *work* = Eqs. (44)-(46) with m = 49.193 kg, Ts = 0.1 s.",
          ""]
    for name, section in SECTIONS.items():
        if name in s:
            L += section(s, image_prefix)
    L += _files_section(timing)
    return "\n".join(L) + "\n"


def _files_section(timing: dict[str, Any]) -> list[str]:
    from server.records.telemetry_csv import telemetry_columns

    cols = telemetry_columns()
    return [
        "## The files", "",
        f"- `telemetry.csv`: {len(cols)} columns derived from `server.schema.Telemetry` by "
        "`server.records.telemetry_csv.telemetry_columns()` (the same writer the live recorder uses). "
        "Scalars by dotted path (`yaw_rad`, `estimate.err_rad`, `counters.cmds_ok`); lists as 1-based, "
        "paper-numbered columns: `estimate.a[1]`..`estimate.a[10]` are a_1..a_n of Eq. (23) (width: the "
        "schema's bound on the order; unused cells empty), `mpc.horizon_u_m[i]` is u(k+i-1) and "
        "`mpc.horizon_yaw_rad[i]` is y(k+i) (width p = 5). Empty cell = null. One `glider` per run; "
        "`wall_time` = start of the run + t_s.",
        "- `recording.rrd`: the same signals under `/glider/<run>/...` on the `sim_time` and `wall_time` "
        "timelines, scheduled changes as text lines under `/glider/<run>/events`, and the default blueprint of "
        "`server.records.rerun_sink.blueprint` (one tab per run).",
        "- `summary.json`: every number of this page and the runs' specifications.",
        f"- Time: {timing['steps']} control steps; runs done after {timing['runs_wall_s']:.1f} s, everything "
        f"after {timing['total_wall_s']:.1f} s on {timing['workers']} worker(s) (wall clock from the command's "
        "start, imports included, on a 2-core machine shared with other work; `bench/experiments.py` measures "
        "one worker against two).", ""]


def _sec_estimator(s: dict[str, dict[str, Any]], image_prefix: str) -> list[str]:
    L: list[str] = []
    e = s["estimator"]
    big = e[f"order5_p0_{ex.DIAGNOSTIC_P0:g}"]
    p0 = _pow10(ex.DIAGNOSTIC_P0)
    L += ["## Sec. 5.1: online estimator (Figs. 6-9, Table 4)", ""]
    L += _table(["parameter", "paper, Table 4", "ours, P(0) = 1000 I", f"ours, P(0) = {p0} I",
                 "batch least squares"], _theta_rows(PAPER_TABLE4, [e["final"], big, e["offline_ls"]]))
    L += ["", "- Parameter convergence (within 10 % of the final θ for good): "
          f"**{_f(e['param_convergence_s'])} s** (paper: about {PAPER_CONVERGENCE_S:g} s).",
          f"- One-step prediction error after {_f(e['eval_from_s'])} s: RMS {_f(e['pred_err_rms_rad'])} rad, "
          f"max {_f(e['pred_err_max_rad'])} rad, against a yaw span of {_f(e['yaw_span_rad'])} rad: "
          + ("y1 and y2 of Fig. 9 lie on top of each other, as in the paper."
             if e["pred_err_rms_rad"] < 0.1 * e["yaw_span_rad"] else
             "y1 and y2 of Fig. 9 visibly differ, unlike the paper's."),
          f"- But relative to the yaw *increment* per step (RMS {_f(e['yaw_increment_rms_rad'])} rad) the ratio "
          f"is {_f(e['pred_err_ratio'])} with the paper's P(0) = 1000 I, against {_f(big['pred_err_ratio'])} "
          f"with P(0) = {p0} I, and the batch fit leaves {_f(e['offline_ls']['residual_rms_rad'])}"
          " rad.", "",
          "**Differences explained.** " + _table4_text(e["final"]) + " It is not the ARX model that a weak prior "
          f"or the batch fit find: they give a_1 = {_f(big['a'][0])} and {_f(e['offline_ls']['a'][0])}, and "
          f"1 + Σa_i = {_f(1 + sum(big['a']), '.2g')} and {_f(1 + sum(e['offline_ls']['a']), '.2g')} (an "
          f"integrator has 0; ours: {_f(1 + sum(e['final']['a']), '.2g')}). With u ≈ 1e-3 m the data's "
          "information on the b_i (Σu² ≈ 4000 · (1.5 mm)²/3 = 3e-3 m²) is of the order of the prior's "
          "1/P(0) = 1e-3, so θ(0) = 0 regularizes b strongly and the a_i absorb the rest. We read Table 4 as that "
          "prior-dominated estimate, which our run " + ("reproduces" if _table4_signs(e["final"]) >= 8
                                                        else "does not reproduce")
          + "; its one-step predictions are "
          + ("no better than" if e["pred_err_ratio"] >= 0.9 else "somewhat better than")
          + " y(k) = y(k-1). Against the paper's \"about 40 s\": within 10 % of the final θ after "
          f"{_f(e['param_convergence_s'])} s; [findings.md](findings.md) (item 2) judges convergence by the "
          "free-run prediction over a held-out window and tests what could make the difference.", ""]
    L += _images(e, "estimator", image_prefix)
    return L


def _sec_buoyancy_steps(s: dict[str, dict[str, Any]], image_prefix: str) -> list[str]:
    L: list[str] = []
    b = s["buoyancy-steps"]
    r = b["run"]
    L += ["## Sec. 5.2: buoyancy steps, w1 = 1, w2 = 0 (Figs. 11-16)", ""]
    L += _table(["buoyancy step", "θ change in the window (relative)", "largest tracking error (deg)"],
                [[f"{x['t_s']:g} s, {x['delta_n']:+g} N (to {x['window_to_s']:g} s)", _f(x["theta_change_rel"]),
                  _deg_s(x["tracking_max_after_rad"])] for x in b["buoyancy_steps"]])
    L += ["", f"- Tracking RMS {_deg_s(r['tracking_rms_rad'])}° (holds: {_deg_s(r['tracking_hold_rms_rad'])}°, "
          f"max {_deg_s(r['tracking_hold_max_rad'])}°); settle times {', '.join(_f(v) for v in r['settle_s'])} s;"
          f" |u| ≤ {_f(r['u_abs_max_m'], '.2f', 1e3)} mm, |Δu| ≤ {_f(r['du_abs_max_m'], '.3f', 1e3)} mm; "
          f"QP solved {r['mpc_solved']}×, held {r['mpc_held']}×, median {_f(r['solve_us_median'])} µs.", "",
          "**Differences explained.** " + _follows_text(b["buoyancy_steps"]) + " With w2 = 0 it "
          + _cycle_text(r) + " [findings.md](findings.md) (item 5) reruns it with longer horizons, without the "
          "rate bound and with a late link. " + _recommended_text(b, s) + "The paper's Fig. 16 is "
          "too coarse to show or exclude such a cycle. " + _steps_text(b["buoyancy_steps"]), ""]
    L += _images(b, "buoyancy-steps", image_prefix)
    return L


def _table4_signs(final: dict[str, list[float]]) -> int:
    """How many of the 10 coefficients have Table 4's sign."""
    return sum(1 for w in ("a", "b") for x, y in zip(final[w], PAPER_TABLE4[w], strict=True) if (x < 0) == (y < 0))


def _table4_text(final: dict[str, list[float]]) -> str:
    """How our P(0) = 1000 I estimate compares with Table 4: signs and the ranges the data show."""
    same = _table4_signs(final)
    a, b = final["a"], final["b"]
    return (f"Our P(0) = 1000 I estimate has Table 4's sign in {same} of 10 coefficients; its a_i run from "
            f"{_f(a[0], '.2g')} (a_1) to {_f(a[-1], '.2g')} (a_5) (Table 4: {PAPER_TABLE4['a'][0]:g} to "
            f"{PAPER_TABLE4['a'][-1]:g}), its b_i lie in [{_f(min(b), '.2g')}, {_f(max(b), '.2g')}] (Table 4: "
            f"[{min(PAPER_TABLE4['b']):g}, {max(PAPER_TABLE4['b']):g}]).")


def _follows_text(steps: list[dict[str, Any]]) -> str:
    """Whether the output stays within the settling tolerance through the buoyancy steps (Fig. 16)."""
    worst = max((x["tracking_max_after_rad"] for x in steps), default=math.nan)
    if math.isfinite(worst) and worst <= SETTLE_TOL_RAD:
        return (f"The output stays within {_deg_s(SETTLE_TOL_RAD, '.0f')}° of the reference through the buoyancy "
                f"steps (largest error {_deg_s(worst)}°), as in Fig. 16.")
    return (f"The output leaves the reference by up to {_deg_s(worst)}° after a buoyancy step, more than the "
            f"{_deg_s(SETTLE_TOL_RAD, '.0f')}° tolerance, unlike Fig. 16.")


def _cycle_text(r: dict[str, Any]) -> str:
    """The w2 = 0 hold: the oscillation and how much of the time Δu works at its bound."""
    share = r["du_rms_m"] / DU_MAX_M
    bound = ("at its bound most of the time" if share >= 0.8 else "mostly inside its bound")
    return (f"oscillates about the reference by up to ±{_deg_s(r['tracking_hold_max_rad'])}° (hold RMS "
            f"{_deg_s(r['tracking_hold_rms_rad'])}°) with Δu {bound} (Δu RMS {_f(r['du_rms_m'], '.3f', 1e3)} mm "
            f"of {DU_MAX_M * 1e3:g} mm, {r['reversals_per_min']:.1f} reversals a minute).")


def _recommended_text(b: dict[str, Any], s: dict[str, dict[str, Any]]) -> str:
    rec = b.get("recommended")
    if rec is None:
        return ""
    run = b["run"]
    hold, peak = _deg_s(rec["tracking_hold_rms_rad"], ".2g"), _deg_s(rec["tracking_hold_max_rad"], ".2g")
    better = rec["tracking_hold_rms_rad"] < run["tracking_hold_rms_rad"]
    text = (f"From the same start model the autopilot's `recommended` configuration ({REC_P} with ramp move "
            f"blocking) holds the heading with a hold RMS of {hold}° (max {peak}°, Δu RMS "
            f"{_f(rec['du_rms_m'], '.3f', 1e3)} mm) against {_deg_s(run['tracking_hold_rms_rad'])}° at p = 5 "
            f"({'better' if better else 'not better'}; last figure of this section). ")
    if "disturbance" in s:
        after, before = (s["disturbance"]["run"]["tracking_last_quarter_rms_rad"],
                         run["tracking_last_quarter_rms_rad"])
        text += (f"Over the last quarter of the run the p = 5 tracking RMS is {_deg_s(after)}° after the Sec. 5.4 "
                 f"disturbance has excited the estimator, against {_deg_s(before)}° without it. ")
    return text


def _steps_text(steps: list[dict[str, Any]]) -> str:
    moves = [x["theta_change_rel"] for x in steps]
    if moves and max(moves) < 0.05:
        return (f"The estimate barely moves at the steps (relative change {', '.join(_f(m, '.1%') for m in moves)}"
                " within the windows), unlike the visible jumps of the paper's Figs. 13-14: with λ = 1, P(k) has "
                "shrunk by then and the closed loop excites little; the model of a near-integrator plant does not "
                "need to change much for the MPC to keep the heading.")
    changes = ", ".join(_f(m, ".1%") for m in moves)
    return f"The estimate responds to the steps (relative change {changes}), as in the paper's Figs. 13-14."


def _sec_weight_sweep(s: dict[str, dict[str, Any]], image_prefix: str) -> list[str]:
    L: list[str] = []
    w = s["weight-sweep"]
    L += ["## Sec. 5.2: weight sweep (Figs. 17-18, Table 5)", ""]
    L += _table(["w2", "paper work (J)", "our work (J)", "tracking RMS (deg)", "hold RMS (deg)",
                 "Δu RMS (mm)", "reversals/min"],
                [[f"{x['w2']:g}", _f(x["paper_energy_j"]), _f(x["energy_j"]), _deg_s(x["tracking_rms_rad"]),
                  _deg_s(x["tracking_hold_rms_rad"]), _f(x["du_rms_m"], ".4f", 1e3),
                  _f(x["reversals_per_min"], ".2f")] for x in w["by_w2"]])
    rows = w["by_w2"]
    falls = "falls monotonically" if w["energy_falls_with_w2"] else "does **not** fall monotonically"
    ratios = ", ".join(f"{x['energy_j'] / x['paper_energy_j']:.2g}" for x in rows if x["paper_energy_j"])
    L += ["", f"Our work {falls} with w2, as in Table 5. Ours / paper's, w2 = 0 ... 0.4: {ratios}.", "",
          "**Differences explained.** " + _sweep_text(rows), ""]
    L += _images(w, "weight-sweep", image_prefix)
    return L


def _sweep_text(rows: list[dict[str, Any]]) -> str:
    """Table 5's trend in our sweep, and why the absolute works differ (the cost of a reversal)."""
    du = [x["du_rms_m"] for x in rows]
    calmer = all(b <= a for a, b in itertools.pairwise(du))
    poorer = [x["w2"] for x in rows if x["tracking_rms_rad"] > rows[0]["tracking_rms_rad"]]
    reversal_j = GLIDER_MASS_KG * 2 * DU_MAX_M / DT_S**2 * GLIDER_MASS_KG / INNER_MASS_KG * DU_MAX_M
    still = [x for x in rows if x["w2"] >= 0.2]
    return (("More w2 gives a calmer input (Δu RMS falls at every step of w2)" if calmer
             else "More w2 does not calm the input at every step of w2")
            + ("; tracking RMS is above the w2 = 0 run's for w2 = " + ", ".join(f"{w:g}" for w in poorer)
               if poorer else "; tracking RMS is nowhere above the w2 = 0 run's")
            + " (Fig. 18). The work of Eqs. (44)-(46) counts *reversals*: one at the rate bound costs "
            f"m·(2·{DU_MAX_M * 1e3:g} mm)/Ts² · (m/m_l)·{DU_MAX_M * 1e3:g} mm = {_f(reversal_j, '.2g')} J, so the "
            f"paper's {_f(rows[0]['paper_energy_j'])} J at w2 = 0 would take "
            f"{_f(rows[0]['paper_energy_j'] / reversal_j, '.0f')} of them; our w2 = 0 input reverses "
            f"{_f(rows[0]['reversals_per_min'], '.0f')} times a minute. At w2 ≥ 0.2 ours spends "
            f"{_f(min(x['energy_j'] for x in still), '.2g')} ... {_f(max(x['energy_j'] for x in still), '.2g')} J "
            "(the two turns of the reference schedule), the paper "
            f"{_f(min(x['paper_energy_j'] for x in still), '.2g')} ... "
            f"{_f(max(x['paper_energy_j'] for x in still), '.2g')} J. [findings.md](findings.md) (item 3) "
            "lays out "
            "Eqs. (44)-(46) on one row of data and tests the readings of the formula.")


def _sec_order(s: dict[str, dict[str, Any]], image_prefix: str) -> list[str]:
    L: list[str] = []
    o = s["order"]
    L += ["## Sec. 5.3: 2nd- against 5th-order model, w2 = 0 (Figs. 19-20)", ""]
    L += _table(["order", "tracking RMS (deg)", "hold RMS (deg)", "hold max (deg)", "yaw-rate HF RMS (deg/s)",
                 "Δu RMS (mm)", "reversals/min", "work (J)"],
                [[k, _deg_s(x["tracking_rms_rad"]), _deg_s(x["tracking_hold_rms_rad"]),
                  _deg_s(x["tracking_hold_max_rad"]), _deg_s(x["yaw_rate_hf_rms_rad_s"]),
                  _f(x["du_rms_m"], ".4f", 1e3), _f(x["reversals_per_min"], ".2f"), _f(x["energy_j"])]
                 for k, x in sorted(o["by_order"].items(), key=lambda kv: -int(kv[0]))])
    t0, t1 = o["vibration_window_s"]
    L += ["", f"Fig. 20 zooms on {t0:.0f}-{t1:.0f} s, where the 2nd-order run's high-frequency yaw rate is "
          "largest.",
          "", "**Differences explained.** " + _order_text(o["by_order"]), ""]
    L += _images(o, "order", image_prefix)
    return L


def _order_text(by: dict[str, dict[str, Any]]) -> str:
    two, five = by["2"], by["5"]
    worse = two["tracking_hold_rms_rad"] > five["tracking_hold_rms_rad"]
    verdict = ("As in the paper, the 2nd-order model tracks worse" if worse
               else "Unlike the paper, the 2nd-order model does not track worse")
    return (f"{verdict}: hold RMS {_deg_s(two['tracking_hold_rms_rad'])}° against "
            f"{_deg_s(five['tracking_hold_rms_rad'])}°, hold max {_deg_s(two['tracking_hold_max_rad'])}° against "
            f"{_deg_s(five['tracking_hold_max_rad'])}°. With w2 = 0 the two inputs work at "
            f"{_f(100 * two['du_rms_m'] / DU_MAX_M, '.0f')} % and "
            f"{_f(100 * five['du_rms_m'] / DU_MAX_M, '.0f')} % "
            "of the rate bound (Δu RMS), reversing "
            f"{_f(two['reversals_per_min'], '.1f')} and {_f(five['reversals_per_min'], '.1f')} times a minute; "
            "the "
            f"high-frequency yaw rate is {_deg_s(two['yaw_rate_hf_rms_rad_s'])} against "
            f"{_deg_s(five['yaw_rate_hf_rms_rad_s'])} deg/s. [findings.md](findings.md) (item 1) runs both orders "
            "at w2 = 0.1 too, on several seeds.")


def _sec_disturbance(s: dict[str, dict[str, Any]], image_prefix: str) -> list[str]:
    L: list[str] = []
    d = s["disturbance"]["disturbance"]
    L += ["## Sec. 5.4: disturbance (Figs. 21-22)", "",
          f"- Two impulses of {_deg_s(d['impulse_rad'])}° on the measured yaw from {d['disturbance_from_s']:g} s"
          f" to {d['disturbance_to_s']:g} s; the true heading moved by up to "
          f"{_deg_s(d['true_yaw_excursion_max_rad'])}°.",
          f"- Recovery (measured tracking error within {_deg_s(d['recovery_tol_rad'])}° for good, until "
          f"{d['window_to_s']:g} s): **{_f(d['recovery_s'])} s** after the disturbance ends.", "",
          "**Differences explained.** As in Fig. 22 the heading leaves the reference while the impulses "
          "act (the controller steers the *measured* yaw back, so the true heading moves the other way) and "
          + (f"returns within {_deg_s(d['recovery_tol_rad'])}° {_f(d['recovery_s'])} s after they end: the "
             "closed loop is stable. " if d["recovery_s"] is not None and math.isfinite(d["recovery_s"]) else
             f"does **not** return within {_deg_s(d['recovery_tol_rad'])}° before {d['window_to_s']:g} s. ")
          + "The impulses also excite the estimator: over the last quarter of the run the tracking RMS is "
          f"{_deg_s(s['disturbance']['run']['tracking_last_quarter_rms_rad'])}° here against "
          + (f"{_deg_s(s['buoyancy-steps']['run']['tracking_last_quarter_rms_rad'])}° in the same run without "
             "them (Sec. 5.2)." if "buoyancy-steps" in s else "that of Sec. 5.2."), ""]
    L += _images(s["disturbance"], "disturbance", image_prefix)
    return L


def _sec_lake(s: dict[str, dict[str, Any]], image_prefix: str) -> list[str]:
    L: list[str] = []
    k = s["lake"]
    c, lk = k["calibration"], k["lake"]
    L += ["## Sec. 6: lake test, simulated (Table 6, Figs. 23, 25-32)", ""]
    L += _table(["parameter", "paper, Table 6", "ours (calibration run)"], _theta_rows(PAPER_TABLE6, [c["final"]]))
    L += ["", f"- Calibration: prediction error RMS {_f(c['pred_err_rms_rad'])} rad (ratio to the yaw "
          f"increment {_f(c['pred_err_ratio'])}), noise and waves included.",
          f"- Steering from 25 s with w1 = 1, w2 = 0.1 while B rises from {lk['buoyancy_range_n'][0]:.2f} to "
          f"{lk['buoyancy_range_n'][1]:.2f} N: hold RMS {_deg_s(lk['tracking_hold_rms_rad'])}°, settle "
          f"{', '.join(_f(v) for v in lk['settle_s'])} s, Δu RMS {_f(lk['du_rms_m'], '.4f', 1e3)} mm, depth "
          f"{lk['depth_max_m']:.0f} m at the end.", "",
          "**Differences explained.** The lake is simulated here: the same 6-DOF plant with a buoyancy ramp, "
          "waves and compass noise stands in for the lake and the glider. " + _table6_text(c["final"]) + " "
          + _lake_text(lk), ""]
    L += _images(k, "lake", image_prefix)
    return L


def _table6_text(final: dict[str, list[float]]) -> str:
    b = final["b"]
    negative = sum(1 for x in b if x < 0)
    mean_b, paper = sum(b) / len(b), sum(PAPER_TABLE6["b"]) / len(PAPER_TABLE6["b"])
    return (f"{negative} of our {len(b)} b_i are negative (Table 6: all); their mean is {_f(mean_b, '.3g')} rad/m "
            f"against Table 6's {_f(paper, '.3g')} ({_f(mean_b / paper, '.2g')}×); [findings.md](findings.md) "
            "(item 4) tests what sets it.")


def _lake_text(lk: dict[str, Any]) -> str:
    """Whether the lake run settles after each reference step, its command's trembling and the roll."""
    settle = lk["settle_s"]
    done = [v for v in settle if v is not None and math.isfinite(v)]
    if len(done) == len(settle):
        head = ("The controller settles within 2° after every reference step (" + ", ".join(_f(v) for v in done)
                + " s) while the buoyancy ramps")
    else:
        head = (f"The controller does **not** settle within 2° after {len(settle) - len(done)} of the "
                f"{len(settle)} reference steps while the buoyancy ramps")
    text = (head + f", its command reversing {lk['reversals_per_min']:.1f} times a minute (Δu RMS "
            f"{_f(lk['du_rms_m'], '.3f', 1e3)} mm).")
    if "roll_abs_max_rad" in lk:
        tilt = math.atan(lk["u_abs_max_m"] / ex.paper_params().z_g_m)
        text += (f" The largest roll is {_deg_s(lk['roll_abs_max_rad'], '.1f')}°; the static tilt "
                 f"atan(max|y_G| / z_G) is {_deg_s(tilt, '.1f')}°.")
    return text


SECTIONS: dict[str, Callable[[dict[str, dict[str, Any]], str], list[str]]] = {
    "estimator": _sec_estimator,
    "buoyancy-steps": _sec_buoyancy_steps,
    "weight-sweep": _sec_weight_sweep,
    "order": _sec_order,
    "disturbance": _sec_disturbance,
    "lake": _sec_lake,
}


def write_report(out: Path, summaries: dict[str, dict[str, Any]], *, seed: int, quick: bool,
                 timing: dict[str, Any]) -> Path:
    """Write ``out/report.md`` (images linked as ``NAME/fig.png``)."""
    path = out / "report.md"
    path.write_text(report_markdown(summaries, seed=seed, quick=quick, timing=timing))
    return path


def write_docs(docs: Path, out: Path, summaries: dict[str, dict[str, Any]], *, seed: int, quick: bool,
               timing: dict[str, Any]) -> Path:
    """Write ``docs/results.md`` with the figures copied flat into ``docs/results/`` (relative links)."""
    import shutil

    img = docs / "results"
    img.mkdir(parents=True, exist_ok=True)
    for name, summ in summaries.items():
        for fig in summ.get("figures", []):
            shutil.copyfile(out / name / fig, img / fig)
    path = docs / "results.md"
    path.write_text(report_markdown(summaries, seed=seed, quick=quick, timing=timing, image_prefix="results"))
    return path
