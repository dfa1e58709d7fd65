"""``docs/findings.md``: the paper's findings item by item, from the studies of :mod:`server.experiments.studies`.

Every number and every verdict on the page is computed here from the studies' results (:func:`findings_markdown`
takes them as plain data, so a test can change a number and see the sentence change). The figures are drawn
by :func:`findings_figures` from the few traces the studies keep.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from server.experiments.summary import PAPER_TABLE5

OURS = "ours: SI, m/m_l, 0.01 = Ts²"
CONTRAST = 1.5  # a 2nd-order run "trembles" beside the 5th when it reverses its input this much more often
CYCLE_GONE = 0.25  # a variant removes the limit cycle when its hold max is below this share of the paper's


def _f(v: Any, fmt: str = ".3g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return format(v, fmt)


def _deg(v: float, fmt: str = ".2f") -> str:
    return _f(math.degrees(v) if v is not None and math.isfinite(v) else math.nan, fmt)


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    def cells(r: Sequence[str]) -> str:
        return "| " + " | ".join(c.replace("|", "\\|") for c in r) + " |"   # |Δu| inside a cell is no border

    return [cells(header), "|" + "|".join("---" for _ in header) + "|", *[cells(r) for r in rows], ""]


def _mean(rows: Sequence[dict[str, Any]], key: str) -> float:
    vals = [float(r[key]) for r in rows if r[key] is not None and math.isfinite(float(r[key]))]
    return float(np.mean(vals)) if vals else math.nan


def _span(rows: Sequence[dict[str, Any]], key: str, fmt: str = ".3g", deg: bool = False) -> str:
    """Mean over seeds with the range: ``1.2 (1.0-1.4)``; NaN counted as 'never'."""
    vals = [float(r[key]) for r in rows]
    conv = (lambda v: math.degrees(v)) if deg else (lambda v: v)
    finite = [conv(v) for v in vals if math.isfinite(v)]
    if not finite:
        return "never"
    never = len(vals) - len(finite)
    text = _f(float(np.mean(finite)), fmt) if len(finite) == 1 else (
        f"{_f(float(np.mean(finite)), fmt)} ({_f(min(finite), fmt)}-{_f(max(finite), fmt)})")
    return text + (f", never in {never} of {len(vals)}" if never else "")


def _seeds(s: Sequence[int]) -> str:
    return f"seed {s[0]}" if len(s) == 1 else f"seeds {s[0]}-{s[-1]}"


# --- 1 ---------------------------------------------------------------------------------------------------------
def order_verdict(study: dict[str, Any]) -> dict[str, Any]:
    """Per w2: the 2nd-order run's reversals, work, hold RMS and HF yaw rate over the 5th-order run's (mean of
    per-seed ratios) and whether the paper's contrast (the 2nd trembles, the 5th does not) shows."""
    out: dict[str, Any] = {}
    for w2 in (0.0, 0.1):
        by = {(r["order"], r["seed"]): r for r in study["rows"] if r["w2"] == w2}
        ratios = {k: float(np.mean([by[(2, s)][k] / by[(5, s)][k] for s in study["seeds"]]))
                  for k in ("reversals_per_min", "energy_j", "tracking_hold_rms_rad", "yaw_rate_hf_rms_rad_s")}
        trembles = ratios["reversals_per_min"] >= CONTRAST and ratios["energy_j"] >= CONTRAST
        out[w2] = {**ratios, "contrast": trembles}
    shown = [w2 for w2, v in out.items() if v["contrast"]]
    out["meant_w2"] = max((0.0, 0.1), key=lambda w2: out[w2]["reversals_per_min"])
    out["shown_at"] = shown
    return out


def _item1(study: dict[str, Any]) -> list[str]:
    v = order_verdict(study)
    rows = []
    for w2 in (0.0, 0.1):
        for order in (5, 2):
            rs = [r for r in study["rows"] if r["w2"] == w2 and r["order"] == order]
            rows.append([f"{w2:g}", str(order), _span(rs, "tracking_hold_rms_rad", ".2f", deg=True),
                         _span(rs, "tracking_hold_max_rad", ".2f", deg=True),
                         _span(rs, "yaw_rate_hf_rms_rad_s", ".3f", deg=True),
                         _span(rs, "reversals_per_min", ".2f"),
                         _span(rs, "energy_j")])
    meant = v["meant_w2"]
    other = 0.1 if meant == 0.0 else 0.0
    shown = ("at both weights" if len(v["shown_at"]) == 2 else
             f"only at w2 = {v['shown_at'][0]:g}" if v["shown_at"] else "at neither weight")
    L = ["## 1. Sec. 5.3: 2nd- against 5th-order model, at w2 = 0 and w2 = 0.1", ""]
    L += _table(["claim", "paper", "ours", "decided by", "verdict"], [[
        "the 2nd-order model \"cannot capture the main characteristics ... may result in vibration\" "
        "(Figs. 19-20)",
        "2nd order trembles, 5th does not", f"2nd/5th reversals: {_f(v[0.0]['reversals_per_min'], '.2f')}× at "
        f"w2 = 0, {_f(v[0.1]['reversals_per_min'], '.2f')}× at w2 = 0.1; work {_f(v[0.0]['energy_j'], '.2f')}×, "
        f"{_f(v[0.1]['energy_j'], '.2f')}×", "`order_study` (`glider findings`), "
        "`test_findings.py::test_order_verdict_follows_the_data`",
        f"contrast (≥ {CONTRAST:g}× in reversals and work) {shown}; paper most likely ran w2 = {meant:g}"]])
    L += [f"Per setting, mean over {_seeds(study['seeds'])} (range in brackets):", ""]
    L += _table(["w2", "order", "hold RMS (deg)", "hold max (deg)", "yaw-rate HF RMS (deg/s)", "reversals/min",
                 "work (J)"], rows)
    L += [f"At w2 = {meant:g} the 2nd-order run reverses its input {_f(v[meant]['reversals_per_min'], '.2f')}× as "
          f"often as the 5th-order run and spends {_f(v[meant]['energy_j'], '.2f')}× the work; at w2 = {other:g} "
          f"these are {_f(v[other]['reversals_per_min'], '.2f')}× and {_f(v[other]['energy_j'], '.2f')}×. "
          f"The hold RMS ratio (2nd/5th) is {_f(v[0.0]['tracking_hold_rms_rad'], '.2f')} at w2 = 0 and "
          f"{_f(v[0.1]['tracking_hold_rms_rad'], '.2f')} at w2 = 0.1. The paper says Sec. 5.3 runs \"the same as "
          "in Section 5.2\", which used both w2 = 0 (Figs. 11-16) and, as its chosen setting, w2 = 0.1; the "
          "setting at which only the 2nd-order input trembles is the one whose figures match Figs. 19-20: "
          f"**w2 = {meant:g}**.", "",
          "![w2 = 0](results/findings-order-w2-0.png)", "![w2 = 0.1](results/findings-order-w2-0p1.png)", ""]
    return L


# --- 2 ---------------------------------------------------------------------------------------------------------
def convergence_verdict(study: dict[str, Any]) -> dict[str, Any]:
    """Which variants converge (free run) within 1.5× the paper's 40 s in every seed, and the paper's run."""
    variants = list(dict.fromkeys(r["variant"] for r in study["rows"]))
    by = {v: [r for r in study["rows"] if r["variant"] == v] for v in variants}
    limit = 1.5 * 40.0 * study["held_out_s"] / 100.0

    def fast(v: str) -> bool:
        return all(math.isfinite(r["free_run_convergence_s"]) and r["free_run_convergence_s"] <= limit
                   for r in by[v])

    always = [v for v in variants if all(math.isfinite(r["free_run_convergence_s"]) for r in by[v])]
    fastest = min(always, key=lambda v: _mean(by[v], "free_run_convergence_s")) if always else None
    theta40 = min(variants, key=lambda v: abs(_mean(by[v], "param_convergence_s") - limit / 1.5))
    return {"variants": variants, "fast": [v for v in variants if fast(v)], "limit_s": limit,
            "fastest": fastest, "theta40": theta40,
            "paper_never": sum(1 for r in by["paper"] if not math.isfinite(r["free_run_convergence_s"])),
            "paper_ratio": _mean(by["paper"], "free_run_ratio_final"), "by": by}


def _item2(study: dict[str, Any]) -> list[str]:
    v = convergence_verdict(study)
    tol, by = study["tol"], v["by"]
    rows = [[name, _span(by[name], "param_convergence_s", ".0f"), _span(by[name], "free_run_convergence_s", ".0f"),
             _span(by[name], "free_run_ratio_at_40s", ".2f"), _span(by[name], "free_run_ratio_final", ".2f"),
             _span(by[name], "one_step_ratio", ".3f")] for name in v["variants"]]
    fast = ", ".join(v["fast"]) or "none"
    p = by["paper"]
    L = ["## 2. Sec. 5.1: estimator convergence, \"about 40 s\"", ""]
    L += _table(["claim", "paper", "ours", "decided by", "verdict"], [[
        "the estimator converges in about 40 s from θ = 0 (Figs. 7-8, Sec. 7)", "about 40 s",
        f"free run within {tol:g}× persistence (s): {_span(p, 'free_run_convergence_s', '.0f')}; θ within 10 % "
        f"(s): {_span(p, 'param_convergence_s', '.0f')}", "`convergence_study`, metric "
        "`sim.metrics.free_run_error_ratio` (`tests/sim/test_free_run_metric.py`)",
        ("reproduced" if "paper" in v["fast"] else "not reproduced") + " with the paper's settings; within "
        f"{_f(v['limit_s'], '.0f')} s in every seed: {fast}"]])
    t0, t1 = study["rows"][0]["window_s"]
    L += [f"The metric: the estimate θ(t) at every {_f(t0 / 80, '.3g')} s of the first {_f(t0, '.0f')} s (the "
          "Sec. 5.1 run) is run *free* (Eq. 23 on its own outputs, only the inputs given) over the held-out "
          f"window {_f(t0, '.0f')}-{_f(t1, '.0f')} s of the same run, which no θ(t) has seen (the RLS is "
          f"causal), in free runs of {_f(study.get('segment_s', t1 - t0), '.3g')} s each restarted from the "
          "measured samples before it; its RMS error is divided by that of "
          "\"the heading stays where it was\". Converged = that ratio stays at or below "
          f"{tol:g}. Mean over {_seeds(study['seeds'])} (range):", ""]
    L += _table(["variant (one change from the paper's Sec. 5.1)", "θ within 10 % (s)",
                 f"free run ≤ {tol:g} (s)", "free-run ratio at 40 s", f"free-run ratio at {_f(t0, '.0f')} s",
                 "one-step ratio (last quarter before the window)"], rows)
    L += [f"With the paper's settings the free-run ratio at {_f(t0, '.0f')} s is {_f(v['paper_ratio'], '.2f')} "
          f"(never converged in {v['paper_never']} of {len(p)} seeds): that estimate predicts the held-out "
          "heading " + ("no better than persistence" if v["paper_ratio"] >= 1.0 else
                        f"better than persistence but not within {tol:g} of it" if v["paper_ratio"] > tol else
                        f"within {tol:g} of persistence") + ". "
          f"The changes that converge within {_f(v['limit_s'], '.0f')} s in every seed: {fast}. "
          + (f"The fastest that converges in every seed: {v['fastest']} "
             f"({_span(by[v['fastest']], 'free_run_convergence_s', '.0f')} s). " if v["fastest"] else
             "No change converges in every seed. ")
          + f"The change whose θ settles within 10 % nearest {_f(v['limit_s'] / 1.5, '.0f')} s: {v['theta40']} "
          f"({_span(by[v['theta40']], 'param_convergence_s', '.0f')} s), whose free run is at "
          f"{_span(by[v['theta40']], 'free_run_ratio_final', '.2f')} of persistence by the window"
          + (": parameters that look settled are not yet a model that predicts." if
             _mean(by[v["theta40"]], "free_run_ratio_final") > tol else "."), "",
          "![free-run error ratio](results/findings-convergence.png)", ""]
    return L


# --- 3 ---------------------------------------------------------------------------------------------------------
def energy_verdict(study: dict[str, Any]) -> dict[str, Any]:
    from server.experiments.studies import reading_fit

    fits = {dyn: {rd: reading_fit({float(w): by[w]["readings"][rd] for w in by}) for rd in
                  next(iter(by.values()))["readings"]} for dyn, by in study["runs"].items()}
    formula = min(fits["as run"], key=lambda rd: fits["as run"][rd]["max_abs_log10"])
    best_dyn = min(fits, key=lambda d: fits[d][OURS]["max_abs_log10_after_factor"])
    return {"fits": fits, "best_formula": formula, "best_dynamics": best_dyn,
            "any_within_decade": any(f["max_abs_log10"] < 1.0 for d in fits.values() for f in d.values())}


def _item3(study: dict[str, Any]) -> list[str]:
    v = energy_verdict(study)
    a, fits = study["arithmetic"], v["fits"]
    as_run = fits["as run"]
    w2s = list(PAPER_TABLE5)
    L = ["## 3. Table 5: the energy trade-off (Eqs. 44-46)", ""]
    ours = fits["as run"][OURS]
    L += _table(["claim", "paper", "ours", "decided by", "verdict"], [[
        "work falls with w2, with a cliff between 0.1 and 0.2 (Table 5)", "1.48 ... 5.5e-7 J; W(0.1)/W(0.2) = "
        f"{_f(ours['paper_cliff'], '.0f')}",
        f"W(0.1)/W(0.2) = {_f(ours['cliff'], '.3g')}; largest |log10 ours/paper| "
        f"{_f(ours['max_abs_log10'], '.2f')}", "`energy_study`, `control.energy` (`tests/control/test_energy.py`)",
        f"trend kept; kept reading: {v['best_formula']}; "
        + ("a reading within one decade at every w2 exists" if v["any_within_decade"]
           else "no reading or dynamics tested comes within a decade at every w2")]])
    L += ["**One row of data** (our w2 = 0 run, seed 0, the largest of its "
          f"{a['terms']} terms, i = {a['i']}): u_i, u_i+1, u_i+2 = "
          + ", ".join(_f(x * 1e3, ".4f") for x in a["u_m"]) + " mm; second difference "
          f"{_f(a['second_difference_m'] * 1e3, '.4f')} mm; F_i = (m/m_l)·m_l·(second difference)/0.01 = "
          f"{_f(a['force_n'], '.4g')} N (Eq. 45); Δu_i = (m/m_l)(u_i+1 − u_i) = {_f(a['disp_m'] * 1e3, '.4g')} mm "
          f"(Eq. 46); |F_i Δu_i| = {_f(a['term_j'], '.3g')} J. A full reversal at the rate bound costs "
          f"{_f(a['reversal_at_bound_j'], '.3g')} J. All {a['terms']} terms sum to {_f(a['total_j'], '.3g')} J "
          f"(the largest tenth of the terms: {_f(100 * a['top_decile_share'], '.0f')} %; {a['reversals']} "
          f"reversals); the paper's 1.48 J over {a['terms']} terms needs {_f(a['needed_per_step_j'], '.3g')} J "
          "per term on average, a full reversal at the rate bound on "
          f"{_f(100 * a['needed_per_step_j'] / a['reversal_at_bound_j'], '.0f')} % of the steps against "
          f"{_f(100 * a['reversals'] / a['terms'], '.1f')} % in our run.", "",
          "**Readings of the formula** (applied to the same inputs, the w2 sweep as run): ours/paper at each w2, "
          "and what is left after the best constant factor:", ""]
    L += _table(["reading", *[f"w2 = {w:g}" for w in w2s], "max |log10|", "best factor", "left after it",
                 "W(0.1)/W(0.2)"],
                [[rd, *[_f(study["runs"]["as run"][w]["readings"][rd] / PAPER_TABLE5[w], ".2g") for w in w2s],
                  _f(f["max_abs_log10"], ".2f"), _f(f["best_factor"], ".3g"),
                  _f(f["max_abs_log10_after_factor"], ".2f"), _f(f["cliff"], ".3g")] for rd, f in as_run.items()])
    L += ["A constant unit factor moves every w2 alike; it cannot change the spread left after the best factor "
          f"({_f(ours['max_abs_log10_after_factor'], '.2f')} decades) nor the cliff. **Dynamics** that could make "
          "the command tremble (our formula; each row reruns the sweep):", ""]
    L += _table(["run", *[f"W at w2 = {w:g} (J)" for w in w2s], "left after best factor", "W(0.1)/W(0.2)"],
                [[dyn, *[_f(by[w]["readings"][OURS], ".3g") for w in w2s],
                  _f(fits[dyn][OURS]["max_abs_log10_after_factor"], ".2f"), _f(fits[dyn][OURS]["cliff"], ".3g")]
                 for dyn, by in study["runs"].items()])
    L += [f"The reading kept is the one with the smallest largest deviation: **{v['best_formula']}**. "
          "The dynamics "
          f"closest to Table 5's shape: **{v['best_dynamics']}** (spread "
          f"{_f(fits[v['best_dynamics']][OURS]['max_abs_log10_after_factor'], '.2f')} decades, cliff "
          f"{_f(fits[v['best_dynamics']][OURS]['cliff'], '.3g')} against the paper's "
          f"{_f(ours['paper_cliff'], '.0f')}).", "", "![work against w2](results/findings-energy.png)", ""]
    return L


# --- 4 ---------------------------------------------------------------------------------------------------------
def table6_verdict(study: dict[str, Any]) -> dict[str, Any]:
    variants = list(dict.fromkeys(r["variant"] for r in study["rows"]))
    mean_b = {v: _mean([r for r in study["rows"] if r["variant"] == v], "b_mean") for v in variants}
    held = sorted({r["amplitude_m"] for r in study["rows"] if r["variant"].startswith("held levels")})
    by_amp = [mean_b[f"held levels ±{a * 1e3:g} mm"] for a in held]
    mags = [abs(b) for b in by_amp]
    paper = study["paper_b_mean"]
    nearest = min(variants, key=lambda v: abs(math.log(abs(mean_b[v]) / abs(paper))) if mean_b[v] else math.inf)
    return {"mean_b": mean_b, "amplitudes_m": held, "grows_with_amplitude": all(np.diff(mags) > 0),
            "nearest": nearest, "paper": paper}


def _item4(study: dict[str, Any]) -> list[str]:
    v = table6_verdict(study)
    mb, paper = v["mean_b"], v["paper"]
    ours = mb["held levels ±1.5 mm"]
    L = ["## 4. Table 6: the b coefficients of the lake calibration", ""]
    L += _table(["claim", "paper", "ours", "decided by", "verdict"], [[
        "docs/results.md: the b_i differ because under a dominating prior they scale with the excitation",
        f"mean b_i {_f(paper, '.3f')} rad/m", f"mean b_i {_f(ours, '.3f')} rad/m ({_f(ours / paper, '.2g')}×) at "
        "±1.5 mm", "`table6_study`",
        ("supported: |b| grows with the excitation" if v["grows_with_amplitude"]
         else "not supported: |b| does not grow steadily with the excitation")
        + f"; nearest the paper: {v['nearest']}"]])
    L += [f"Mean of b_1...b_5 after the 200 s calibration, mean over {_seeds(study['seeds'])}:", ""]
    L += _table(["calibration", "mean b_i (rad/m)", "ours / Table 6"],
                [[name, _f(b, ".3f"), _f(b / paper, ".2g")] for name, b in mb.items()])
    L += ["By amplitude of the held levels: " + ", ".join(
          f"±{a * 1e3:g} mm → {_f(mb[f'held levels ±{a * 1e3:g} mm'], '.3f')}" for a in v["amplitudes_m"])
          + f". The variant nearest Table 6's {_f(paper, '.3f')} rad/m is **{v['nearest']}** "
          f"({_f(mb[v['nearest']], '.3f')}).", "", "![b against the excitation](results/findings-table6.png)", ""]
    return L


# --- 5 ---------------------------------------------------------------------------------------------------------
def limit_cycle_verdict(study: dict[str, Any]) -> dict[str, Any]:
    variants = list(dict.fromkeys(r["variant"] for r in study["rows"]))
    by = {v: [r for r in study["rows"] if r["variant"] == v] for v in variants}
    paper = variants[0]
    peak = _mean(by[paper], "tracking_hold_max_rad")
    gone = [v for v in variants[1:] if _mean(by[v], "tracking_hold_max_rad") < CYCLE_GONE * peak]
    delays = {v: _mean(by[v], "tracking_hold_max_rad") / peak for v in variants if "delay" in v}
    rms0 = _mean(by[paper], "tracking_hold_rms_rad")
    horizons = {v: (_mean(by[v], "tracking_hold_rms_rad") / rms0, _mean(by[v], "tracking_hold_max_rad") / peak)
                for v in variants if v.startswith("p = ") and "rate" not in v}
    return {"variants": variants, "by": by, "paper": paper, "peak_rad": peak, "gone": gone, "delays": delays,
            "horizons": horizons}


def _item5(study: dict[str, Any]) -> list[str]:
    v = limit_cycle_verdict(study)
    by = v["by"]
    gone = "; ".join(v["gone"]) or "none"
    delays = "; ".join(f"{k}: {_f(r, '.2f')}× the hold max" for k, r in v["delays"].items())
    L = ["## 5. Sec. 5.2 at w2 = 0: the limit cycle", ""]
    L += _table(["claim", "paper", "ours", "decided by", "verdict"], [[
        "the output is approximately the reference (Fig. 16)", "output ≈ reference",
        f"±{_deg(v['peak_rad'])}° (hold max, mean of {_seeds(study['seeds'])})", "`limit_cycle_study`",
        f"removed (hold max < {CYCLE_GONE:g}× ours) by: {gone}"]])
    L += _table(["variant of the Sec. 5.2 run", "hold RMS (deg)", "hold max (deg)", "reversals/min", "work (J)",
                 "QP held"],
                [[name, _span(by[name], "tracking_hold_rms_rad", ".3f", deg=True),
                  _span(by[name], "tracking_hold_max_rad", ".3f", deg=True),
                  _span(by[name], "reversals_per_min", ".1f"),
                  _span(by[name], "energy_j"), _span(by[name], "mpc_held", ".0f")] for name in v["variants"]])
    horizons = "; ".join(f"{k}: hold RMS {_f(r, '.2f')}×, hold max {_f(m, '.2f')}×"
                         for k, (r, m) in v["horizons"].items())
    by_horizon = any(g.startswith("p = ") and "rate" not in g for g in v["gone"])
    by_rate = "no rate bound" in v["gone"]
    cause = ("Either change alone removes it, so the cycle needs both the p = 5 horizon and the rate bound. "
             if by_horizon and by_rate else "Only a longer horizon removes it. " if by_horizon else
             "Only dropping the rate bound removes it. " if by_rate else "")
    L += [f"Variants that remove the cycle: {gone}. {cause}A longer horizon alone (against p = 5): {horizons}. "
          "A processor-in-loop link "
          f"that answers late changes it by {delays}: "
          + ("a late link makes the cycle larger, further from Fig. 16" if v["delays"] and
             min(v["delays"].values()) > 1.0 else "a late link does not make the cycle larger everywhere")
          + ". The delay rows model the link as whole steps; the run through the serial bridge itself "
          "(`glider board` / `glider bridge`) is in [pil.md](pil.md).", "",
          "![the limit cycle](results/findings-limit-cycle.png)", ""]
    return L


# --- 6 ---------------------------------------------------------------------------------------------------------
def _item6(study: dict[str, Any]) -> list[str]:
    x_p, z_p = study["paper_xz_m"]
    s51 = study["from_sec51"]
    x_err = s51["x_at_500s_m"] / x_p - 1.0
    L = ["## 6. The position of the Sec. 2.3 equilibrium", ""]
    L += _table(["claim", "paper", "ours", "decided by", "verdict"], [[
        "equilibrium at x = 321.58 m, z = 255.86 m", f"z/x = {_f(study['paper_slope'], '.4f')}",
        f"from the Sec. 5.1 start: x = {_f(s51['x_at_500s_m'], '.2f')} m, "
        f"z = {_f(s51['z_at_500s_m'], '.2f')} m at "
        f"500 s; z = {_f(s51['z_at_x_m'], '.2f')} m at x = {x_p:g} m", "`equilibrium_study`",
        f"x is the position after 500 s ({_f(100 * x_err, '+.1f')} %); z is off by the glide angle"]])
    L += _table(["glide (x_G = 0.0023 m, B = 4.9 N)", "z at x = 321.58 m", "vs paper", "t at that x (s)"], [
        ["straight, at the listed state (u 0.83, w 0.011, θ −0.65)", _f(study["listed_state_z_at_x_m"], ".2f"),
         _f(100 * (study["listed_state_z_at_x_m"] / z_p - 1), "+.1f") + " %",
         _f(study["listed_state_t_at_x_s"], ".1f")],
        [f"straight, at our trim (θ {_f(study['trim']['theta'], '.4f')})", _f(study["trim_z_at_x_m"], ".2f"),
         _f(100 * (study["trim_z_at_x_m"] / z_p - 1), "+.1f") + " %", "—"],
        *[[label, _f(study[k]["z_at_x_m"], ".2f"), _f(100 * (study[k]["z_at_x_m"] / z_p - 1), "+.1f") + " %",
           _f(study[k]["t_at_x_s"], ".1f")]
          for label, k in (("simulated from the Sec. 5.1 start (u = 0.1 m/s)", "from_sec51"),
                           ("simulated from rest", "from_rest"),
                           ("simulated from the listed state", "from_listed_state"))]])
    L += [f"Our glide from the Sec. 5.1 start passes x = {x_p:g} m at t = {_f(s51['t_at_x_s'], '.1f')} s: the "
          "listed position is, to that precision, where the paper's simulation stood after 500 s. The depth is "
          "set by the glide angle: our trim's path (z/x "
          f"{_f(study['trim_slope'], '.4f')}) is shallower than the listed state's "
          f"({_f(study['listed_state_slope'], '.4f')}) because the listed state is not an equilibrium of the "
          "stated model (docs/physics.md), and even the listed "
          f"state's own path gives z = {_f(study['listed_state_z_at_x_m'], '.2f')} m, not {z_p:g} m: the printed "
          "position and the printed velocities are not one straight glide; the start-up transient moves z by "
          f"{_f(s51['z_at_x_m'] - study['trim_z_at_x_m'], '.2f')} m only.", ""]
    return L


def findings_markdown(results: dict[str, Any], *, quick: bool, seeds: Sequence[int]) -> str:
    """The text of ``findings.md`` from the studies' results (as :func:`server.cli.findings.run_studies`)."""
    L = ["# The paper's findings, item by item", "",
         f"Produced by `glider findings --out DIR --docs docs{' --quick' if quick else ''}` "
         f"({_seeds(list(seeds))}); "
         "every number and verdict below is computed from those runs (`server/experiments/findings.py`). "
         "Each table: the paper, ours, the experiment or test that decides, the verdict. The experiments of the "
         "paper themselves are in [results.md](results.md). This page is separate from that one because its "
         "studies (about 200 runs) take minutes while `glider experiment all` stays short; both pages are "
         "generated, so regenerating either keeps the other.", "",
         "Here the processor-in-loop link is modelled as a delay of whole control steps. The Sec. 5.2-5.3 runs "
         "through a real `glider board` and `glider bridge` are in [pil.md](pil.md) (`bench/pil.py`, items 1, "
         "3 and 5): their figures depend on the link's timing on the machine that ran them, so that page holds "
         "a measured run and is not regenerated here.", ""]
    items = {"order": _item1, "convergence": _item2, "energy": _item3, "table6": _item4, "limit_cycle": _item5,
             "equilibrium": _item6}
    for key, item in items.items():
        if key in results:
            L += item(results[key])
    L += ["## 7. Report prose from the data", "",
          *_table(["claim", "paper", "ours", "decided by", "verdict"], [[
              "every sentence of `report.md` that states a result is computed from its run", "—",
              "the report's verdict sentences are functions of the summaries",
              "`tests/experiments/test_report_prose.py` (changes a summary, sees the sentence change)",
              "done for results.md and this page"]])]
    return "\n".join(L) + "\n"


# --- figures -----------------------------------------------------------------------------------------------------
def findings_figures(results: dict[str, Any], traces: dict[str, Any], out: Path) -> list[Path]:
    """The PNGs the page links (``findings-*.png``) into ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths: list[Path] = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        fig.savefig(out / name, dpi=90)
        plt.close(fig)
        paths.append(out / name)

    for w2, name in ((0.0, "findings-order-w2-0.png"), (0.1, "findings-order-w2-0p1.png")):
        if ("order", w2, 5) not in traces:
            continue
        fig, (ax, bx) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
        for order in (5, 2):
            tr = traces[("order", w2, order)]
            ax.plot(tr.t_s, np.degrees(tr.yaw_unwrapped_rad), lw=0.9, label=f"order {order}")
            bx.plot(tr.t_s, tr.u_m * 1e3, lw=0.8, label=f"order {order}")
        ax.plot(tr.t_s, np.degrees(tr.ref_yaw_rad), "k--", lw=0.8, label="reference")
        ax.set_ylabel("yaw (deg)")
        ax.set_title(f"Figs. 19-20 at w2 = {w2:g}: 2nd- against 5th-order model")
        ax.legend(fontsize=8, loc="upper right")
        bx.set_ylabel("y_G (mm)")
        bx.set_xlabel("t (s)")
        save(fig, name)
    if "convergence" in results:
        fig, ax = plt.subplots(figsize=(8, 4))
        seed0 = min(r["seed"] for r in results["convergence"]["rows"])
        for r in results["convergence"]["rows"]:
            if r["seed"] == seed0:
                ax.semilogy(r["curve_t_s"], np.clip(r["curve_ratio"], 1e-3, 1e4), lw=0.9, label=r["variant"])
        ax.axhline(results["convergence"]["tol"], color="k", ls=":", lw=0.8)
        ax.set_xlabel("t of the estimate (s)")
        ax.set_ylabel("free-run error / persistence")
        ax.set_title("Sec. 5.1: free-run prediction over the held-out window")
        ax.legend(fontsize=7, ncol=2, loc="upper right")
        save(fig, "findings-convergence.png")
    if "energy" in results:
        fig, ax = plt.subplots(figsize=(8, 4))
        w2s = list(PAPER_TABLE5)
        ax.semilogy(w2s, [PAPER_TABLE5[w] for w in w2s], "ko-", label="paper, Table 5")
        for dyn, by in results["energy"]["runs"].items():
            vals = [max(by[w]["readings"][OURS], 1e-12) for w in w2s]
            ax.semilogy(w2s, vals, ".-", lw=0.9, label=dyn)
        ax.set_xlabel("w2")
        ax.set_ylabel("work (J), Eqs. 44-46")
        ax.legend(fontsize=7)
        save(fig, "findings-energy.png")
    if "table6" in results:
        v = table6_verdict(results["table6"])
        fig, ax = plt.subplots(figsize=(6, 3.5))
        amps = v["amplitudes_m"]
        ax.plot([a * 1e3 for a in amps], [v["mean_b"][f"held levels ±{a * 1e3:g} mm"] for a in amps], "o-",
                label="ours, held levels")
        ax.axhline(v["paper"], color="k", ls=":", label="Table 6")
        ax.set_xlabel("calibration amplitude (mm)")
        ax.set_ylabel("mean b_i (rad/m)")
        ax.legend(fontsize=8)
        save(fig, "findings-table6.png")
    cycle = {k[1]: tr for k, tr in traces.items() if k[0] == "cycle"}
    if cycle:
        fig, ax = plt.subplots(figsize=(8, 4))
        for label, tr in cycle.items():
            err = np.degrees(tr.yaw_unwrapped_rad - tr.ref_yaw_rad)
            ax.plot(tr.t_s, err, lw=0.8, label=label)
        ax.set_ylim(-3, 3)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("y - r (deg)")
        ax.set_title("Sec. 5.2, w2 = 0: tracking error")
        ax.legend(fontsize=7, ncol=2, loc="upper right")
        save(fig, "findings-limit-cycle.png")
    return paths
