"""Figures (matplotlib, Agg) of the paper's experiments.

:func:`figures` draws an experiment's figures (PNG, ~100 dpi, the paper's figure numbers in the titles, degrees
and millimetres on the axes) from its traces and the summary that :func:`server.experiments.summary.summarize`
made of them. The prose around them is :mod:`server.experiments.report`.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # after choosing the backend
import numpy as np

from control.autopilot import AutopilotConfig
from server.experiments.summary import PAPER_TABLE4, PAPER_TABLE6
from sim import experiments as ex
from sim import metrics as mx

# The long-horizon preset shown beside the paper's p = 5, named from the preset itself.
REC_P = f"p = {AutopilotConfig.recommended().horizon}"

DPI = 100


def _deg(x: np.ndarray) -> np.ndarray:
    return np.degrees(x)


def _mm(x: np.ndarray) -> np.ndarray:
    return np.asarray(x) * 1e3


def _save(fig: plt.Figure, path: Path, tight: bool = False) -> Path:
    if tight:
        fig.tight_layout()
    else:  # fixed margins: as good for our one-column figures and a third cheaper than tight_layout
        rows = len(fig.axes)
        fig.subplots_adjust(left=0.1, right=0.98, top=1 - 0.3 / fig.get_figheight(),
                            bottom=0.45 / fig.get_figheight(), hspace=0.35 if rows > 2 else 0.3)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _params(ax: plt.Axes, tr: ex.Trace, which: str, paper: Sequence[float] | None = None,
            span: tuple[float, float] | None = None) -> None:
    vals = tr.a if which == "a" else tr.b
    mask = slice(None) if span is None else mx.window(tr, *span)
    for i in range(vals.shape[1]):
        line, = ax.plot(tr.t_s[mask], vals[mask, i], lw=1.0, label=f"{which}{i + 1}")
        if paper is not None and i < len(paper):
            ax.axhline(paper[i], color=line.get_color(), ls=":", lw=0.8)
    if span is not None:
        ax.set_xlim(*span)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"{which}_i (dimensionless)" if which == "a" else "b_i (rad/m)")
    ax.legend(ncol=5, fontsize=7, loc="upper right")  # fixed corners everywhere: "best" scans every point
    ax.grid(alpha=0.3)


def _events(ax: plt.Axes, spec: ex.RunSpec) -> None:
    for t, _ in spec.env.buoyancy_steps:
        ax.axvline(t, color="grey", ls="--", lw=0.7)
    for t, d, _ in spec.env.yaw_impulses:
        ax.axvspan(t, t + d, color="orange", alpha=0.15)


def _heading(ax: plt.Axes, tr: ex.Trace, label: str = "yaw (measured)", ref: bool = True,
             mask: Any = slice(None), **kw: Any) -> None:
    ax.plot(tr.t_s[mask], _deg(tr.yaw_unwrapped_rad[mask]), lw=1.0, label=label, **kw)
    if ref:
        ax.plot(tr.t_s[mask], _deg(tr.ref_yaw_rad[mask]), "k--", lw=0.9, label="reference")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("yaw ψ (deg)")
    ax.grid(alpha=0.3)


def _input(ax: plt.Axes, tr: ex.Trace, label: str | None = None, mask: Any = slice(None)) -> None:
    ax.plot(tr.t_s[mask], _mm(tr.u_m[mask]), lw=0.9, label=label)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("y_G (mm)")
    ax.grid(alpha=0.3)


def _fig(nrows: int = 1, height: float = 3.2, sharex: bool = True) -> tuple[plt.Figure, Any]:
    return plt.subplots(nrows, 1, figsize=(8, height * nrows if nrows > 1 else height), sharex=sharex)


def figures(name: str, own: Sequence[ex.Trace], summary: dict[str, Any], out: Path) -> list[Path]:
    """Draw experiment ``name``'s figures into ``out``; returns their paths."""
    return {"estimator": _fig_estimator, "buoyancy-steps": _fig_buoyancy, "weight-sweep": _fig_sweep,
            "order": _fig_order, "disturbance": _fig_disturbance, "lake": _fig_lake}[name](own, summary, out)


def _fig_estimator(own: Sequence[ex.Trace], summary: dict[str, Any], out: Path) -> list[Path]:
    tr = own[0]
    paths = []
    fig, ax = _fig()
    ax.step(tr.t_s, _mm(tr.u_m), where="post", lw=0.4)
    ax.set(title="Fig. 6 (Sec. 5.1): excitation y_G, uniform in ±1.5 mm", xlabel="t (s)", ylabel="y_G (mm)")
    paths.append(_save(fig, out / "fig06_excitation.png"))
    for fig_no, which in ((7, "a"), (8, "b")):
        fig, ax = _fig()
        _params(ax, tr, which, PAPER_TABLE4[which])
        ax.set_title(f"Fig. {fig_no} (Sec. 5.1): estimated {which}_1..{which}_5 (dotted: paper's Table 4)")
        paths.append(_save(fig, out / f"fig{fig_no:02d}_params_{which}.png"))
    fig, axs = _fig(2, 2.8)
    axs[0].plot(tr.t_s, _deg(tr.yaw_unwrapped_rad), lw=1.2, label="y1: 6-DOF model")
    axs[0].plot(tr.t_s, _deg(tr.pred_yaw_rad), "--", lw=1.0, label="y2: ARX one-step prediction, Eq. (26)")
    axs[0].set(title="Fig. 9 (Sec. 5.1): 6-DOF output y1 and ARX prediction y2", ylabel="yaw ψ (deg)")
    axs[0].legend(fontsize=8, loc="lower left")
    axs[0].grid(alpha=0.3)
    axs[1].plot(tr.t_s, _deg(tr.err_rad), lw=0.6)
    lim = 5 * summary["pred_err_rms_rad"] * 180 / math.pi
    axs[1].set(ylabel="y1 - y2 (deg)", xlabel="t (s)", ylim=(-lim, lim))
    axs[1].grid(alpha=0.3)
    paths.append(_save(fig, out / "fig09_prediction.png"))
    return paths


def _fig_buoyancy(own: Sequence[ex.Trace], summary: dict[str, Any], out: Path) -> list[Path]:
    tr = own[0]
    paths = []
    fig, ax = _fig(height=2.6)
    ax.plot(tr.t_s, tr.buoyancy_n)
    ax.set(title="Fig. 11 (Sec. 5.2): net buoyancy B", xlabel="t (s)", ylabel="B (N)")
    ax.grid(alpha=0.3)
    paths.append(_save(fig, out / "fig11_buoyancy.png"))
    steps = [t for t, _ in tr.spec.env.buoyancy_steps]
    pad = 0.025 * tr.spec.duration_s
    zooms = [(13, (steps[0] - pad, steps[0] + 4 * pad)), (14, (steps[1] - pad, tr.spec.duration_s))]
    for fig_no, which, span, title in [(12, "a", None, "estimated a_1..a_5"),
                                       *[(n, "a", s, f"step {i + 1} of Fig. 12 (zoom)")
                                         for i, (n, s) in enumerate(zooms)],
                                       (15, "b", None, "estimated b_1..b_5")]:
        fig, ax = _fig()
        _params(ax, tr, which, span=span)
        _events(ax, tr.spec)
        ax.set_title(f"Fig. {fig_no} (Sec. 5.2): {title}, MPC with w1 = 1, w2 = 0")
        paths.append(_save(fig, out / f"fig{fig_no}_{'params_' + which if span is None else 'zoom'}.png"))
    fig, axs = _fig(2, 2.8)
    _heading(axs[0], tr)
    _events(axs[0], tr.spec)
    axs[0].legend(fontsize=8, loc="lower left")
    axs[0].set_title("Fig. 16 (Sec. 5.2): output and reference (dashed lines: buoyancy steps)")
    _input(axs[1], tr)
    paths.append(_save(fig, out / "fig16_tracking.png"))
    if len(own) > 1:  # beyond the paper: the same run with the autopilot's long-horizon configuration
        fig, axs = _fig(2, 2.8)
        _heading(axs[0], own[0], label="p = 5 (the paper)")
        _heading(axs[0], own[1], label=f"{REC_P}, move blocking", ref=False)
        _events(axs[0], tr.spec)
        axs[0].legend(fontsize=8, loc="lower left")
        axs[0].set_title("Fig. 16 beside AutopilotConfig.recommended (beyond the paper), w1 = 1, w2 = 0")
        _input(axs[1], own[0], label="p = 5")
        _input(axs[1], own[1], label=REC_P)
        axs[1].legend(fontsize=8, loc="upper left")
        paths.append(_save(fig, out / "fig16b_recommended.png"))
    return paths


def _fig_sweep(own: Sequence[ex.Trace], summary: dict[str, Any], out: Path) -> list[Path]:
    fig, axs = _fig(len(own), 1.5)
    for ax, tr in zip(axs, own, strict=True):
        _input(ax, tr)
        ax.set_ylabel(f"w2={tr.spec.w2:g}\ny_G (mm)", fontsize=8)
    axs[0].set_title("Fig. 17 (Sec. 5.2): input y_G for w2 = 0 ... 0.4 (w1 = 1)")
    p17 = _save(fig, out / "fig17_inputs.png")
    fig, ax = _fig(height=3.6)
    for tr in own:
        ax.plot(tr.t_s, _deg(tr.yaw_unwrapped_rad), lw=1.0, label=f"w2 = {tr.spec.w2:g}")
    ax.plot(own[0].t_s, _deg(own[0].ref_yaw_rad), "k--", lw=0.9, label="reference")
    ax.set(title="Fig. 18 (Sec. 5.2): output yaw for w2 = 0 ... 0.4 (w1 = 1)", xlabel="t (s)",
           ylabel="yaw ψ (deg)")
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(alpha=0.3)
    return [p17, _save(fig, out / "fig18_outputs.png")]


def _fig_order(own: Sequence[ex.Trace], summary: dict[str, Any], out: Path) -> list[Path]:
    paths = []
    t0, t1 = summary["vibration_window_s"]
    for fig_no, span in ((19, None), (20, (t0, t1))):
        fig, axs = _fig(2, 2.8)
        for i, tr in enumerate(sorted(own, key=lambda t: -t.spec.order)):
            mask = slice(None) if span is None else mx.window(tr, *span)
            _heading(axs[0], tr, label=f"order {tr.spec.order}", ref=i == 0, mask=mask)
            _input(axs[1], tr, label=f"order {tr.spec.order}", mask=mask)
        axs[0].legend(fontsize=8, loc="lower left")
        axs[1].legend(fontsize=8, loc="upper left")
        what = "outputs, 5th- and 2nd-order ARX model" if span is None else f"zoom on {t0:.0f}-{t1:.0f} s"
        axs[0].set_title(f"Fig. {fig_no} (Sec. 5.3): {what}")
        paths.append(_save(fig, out / f"fig{fig_no}_{'outputs' if span is None else 'zoom'}.png"))
    return paths


def _fig_disturbance(own: Sequence[ex.Trace], summary: dict[str, Any], out: Path) -> list[Path]:
    tr = own[0]
    fig, ax = _fig(height=2.6)
    ax.plot(tr.t_s, _deg(tr.yaw_disturbance_rad))
    ax.set(title="Fig. 21 (Sec. 5.4): disturbance added to the measured yaw", xlabel="t (s)",
           ylabel="disturbance (deg)")
    ax.grid(alpha=0.3)
    p21 = _save(fig, out / "fig21_disturbance.png")
    fig, axs = _fig(2, 2.8)
    _heading(axs[0], tr)
    axs[0].plot(tr.t_s, _deg(tr.true_yaw_rad), lw=0.9, label="yaw (true, 6-DOF)")
    _events(axs[0], tr.spec)
    axs[0].legend(fontsize=8, loc="lower left")
    rec = summary["disturbance"]["recovery_s"]
    rec_txt = "not recovered" if rec is None or not math.isfinite(rec) else f"recovered {rec:.1f} s after"
    axs[0].set_title(f"Fig. 22 (Sec. 5.4): response to the disturbance ({rec_txt})")
    _input(axs[1], tr)
    return [p21, _save(fig, out / "fig22_response.png")]


def _fig_lake(own: Sequence[ex.Trace], summary: dict[str, Any], out: Path) -> list[Path]:
    calib, lake = own
    paths = []
    fig, ax = _fig(height=2.6)
    _input(ax, calib)
    ax.set_title("Fig. 23 (Sec. 6 step 1): calibration command, controller off")
    paths.append(_save(fig, out / "fig23_calibration_command.png"))
    for fig_no, which in ((25, "a"), (26, "b")):
        fig, ax = _fig()
        _params(ax, calib, which, PAPER_TABLE6[which])
        ax.axvline(calib.spec.active_from_s, color="grey", ls="--", lw=0.7)
        ax.set_title(f"Fig. {fig_no} (Sec. 6 step 1): estimated {which}_i (dotted: paper's Table 6)")
        paths.append(_save(fig, out / f"fig{fig_no}_calibration_{which}.png"))
    fig, axs = plt.subplots(3, 2, figsize=(10, 7.5), sharex=True)
    panels = [(27, "net buoyancy", "B (N)", lake.buoyancy_n), (28, "depth", "depth (m)", lake.depth_m),
              (29, "roll angle", "roll φ (deg)", _deg(lake.roll_rad)),
              (30, "pitch angle", "pitch θ (deg)", _deg(lake.pitch_rad))]
    for ax, (no, what, unit, y) in zip(axs.flat, panels, strict=False):
        ax.plot(lake.t_s, y, lw=0.8)
        ax.set(title=f"Fig. {no}: {what}", ylabel=unit)
        ax.grid(alpha=0.3)
    _heading(axs[2, 0], lake)
    axs[2, 0].set_title("Fig. 31: yaw angle and reference")
    axs[2, 0].legend(fontsize=7, loc="lower left")
    _input(axs[2, 1], lake)
    axs[2, 1].set_title("Fig. 32: control command y_G")
    for ax in axs.flat:
        ax.axvline(lake.spec.active_from_s, color="grey", ls="--", lw=0.7)
    fig.suptitle("Figs. 27-32 (Sec. 6 step 2): steering with the buoyancy ramp, w1 = 1, w2 = 0.1")
    paths.append(_save(fig, out / "fig27-32_lake.png", tight=True))
    return paths
