"""``POST /api/gliders/{id}/preview``: what-if, the closed loop simulated forward for candidate weights.

Nothing is sent to the vehicle. The service takes the glider's latest θ̂, its recorded history (the fleet
view's bounded :attr:`server.service.fleet.GliderState.history`) and its MPC structure (the vehicle's config)
and runs :func:`sim.preview.preview` for each setting, and for the setting in force as the baseline, on the
identified ARX model and, when asked and the glider is simulated, on the six-DOF model. The work runs in a
worker thread, off the event loop; a preview costs CPU, so the bearer token is needed and each client (its
address and ``X-Client`` label) runs one at a time. Answers:

* 200 :class:`PreviewResult`: the predicted heading and y_G of each setting, its figures, the trade-off curve
  (RMS heading error against energy) with the setting in force marked;
* 401 without the right token, 404 for an unknown glider;
* 409 when there is nothing to preview from: no telemetry yet, no input effect in θ̂ (b = 0), a six-DOF preview
  of a glider that is not simulated, or a vehicle configuration the autopilot refuses;
* 422 naming the field: a weight or heading out of range, more than 100 settings, a span over 600 s;
* 429 while the same client's previous preview runs (or :data:`MAX_RUNNING` previews run service-wide).

``GET /api/gliders/{id}/model-health`` (open, like every read) answers :class:`ModelHealthOut`: the identified
model against persistence over the fleet view's last minute of records (``sim.model_health``); the
preview's answer carries the same figures.
"""
from __future__ import annotations

import asyncio
import math
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Literal

import numpy as np
from fastapi import APIRouter, HTTPException, Request, Response
from pydantic import BaseModel, ConfigDict, Field

from control.autopilot import AutopilotConfig
from control.mpc import MpcWeights
from server.schema import MpcStructure, PreviewBody, Telemetry, VehicleConfig, heading_to_yaw_rad
from server.service.fleet import HistoryRow
from server.service.routes.deps import Authorized, FleetDep
from server.service.routes.gliders import KnownGlider, known_glider
from sim.model_health import model_health
from sim.preview import PRIME_STEPS, Candidate, Prediction, PreviewStart, SixDofStart, preview_many

router = APIRouter(tags=["preview"])  # the POST needs the token; the model-health read is open

MAX_POINTS = 241  # samples per returned trajectory (decimated evenly; the figures use every step)
MAX_RUNNING = 2   # previews at once, service-wide (the machine has few cores)
# the second thread of each running preview (sim.preview.preview_many runs every other closed loop on it; the
# kernel runs a loop without the GIL): one preview uses two cores
_LOOPS = ThreadPoolExecutor(max_workers=MAX_RUNNING, thread_name_prefix="preview-loops")

_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"description": "missing or wrong bearer token"},
    404: {"description": "unknown glider"},
    409: {"description": "nothing to preview from (no estimate yet, not simulated for six-DOF); `detail` says"},
    422: {"description": "a field out of range (its `loc` names it), or more than 100 settings"},
    429: {"description": "this client's previous preview is still running"},
}


class _Out(BaseModel):
    model_config = ConfigDict(extra="forbid")


class PreviewFigures(_Out):
    """Figures of one predicted span (null where undefined, e.g. ``settle_s`` when it never settles)."""

    rms_err_rad: float | None = Field(description="RMS heading error over the span, rad")
    rms_err_after_rad: float | None = Field(description="the same after the transient (30 s, or half the span)")
    settle_s: float | None = Field(description="into ±1° for good, s from now")
    overshoot_rad: float | None = Field(description="furthest past the reference, rad")
    energy_j: float | None = Field(description="work moving the inner mass over the span, Eq. (44), J")
    limit_s: float | None = Field(description="time at the input or rate limit, s")


class PreviewTrace(_Out):
    plant: Literal["arx", "sixdof"]
    figures: PreviewFigures
    yaw_rad: list[float | None] = Field(
        description="predicted yaw at t_s, unwrapped (continuous; ref_yaw_rad's frame); null once it diverged")
    u_m: list[float | None] = Field(description="predicted y_G command at t_s, m")
    steps_solved: int = Field(description="closed-loop steps computed; the rest held a fixed point")
    primed: bool = Field(description="the autopilot's past inputs matched the record exactly")


class PreviewRow(_Out):
    w1: float
    w2: float
    ref_yaw_rad: float = Field(description="the reference, in the frame of yaw_rad (nearest the current yaw)")
    current: bool = Field(description="the setting in force (the baseline)")
    arx: PreviewTrace
    sixdof: PreviewTrace | None = None


class CurvePoint(_Out):
    w1: float
    w2: float
    rms_err_rad: float | None
    energy_j: float | None
    current: bool


class PreviewStartInfo(_Out):
    seq: int
    t_s: float
    yaw_rad: float
    u_m: float
    ref_yaw_rad: float
    w1: float
    w2: float
    order: int
    history: int = Field(description="records the preview was primed from (at most 600)")


class ModelHealthOut(_Out):
    """The identified model against persistence over the last minute of records (sim.model_health)."""

    samples: int = Field(description="records of the window (consecutive, at most 600)")
    horizon: int | None = Field(description="p of the p-step-ahead figure")
    pred_p_rms_rad: float | None = Field(description="RMS of the MPC's y(k+p|k) minus the y(k+p) measured, rad")
    pred_p_persist_rms_rad: float | None = Field(description="the same for the guess y(k+p) = y(k), rad")
    free_run_rms_rad: float | None = Field(
        description="RMS of θ̂ run on the recorded inputs minus the yaw, rad (null: too few records, or diverges)")
    free_run_persist_rms_rad: float | None = Field(description="the same for the window's first yaw held, rad")
    no_better_than_persistence: bool | None
    warning: str | None = Field(description="set when the model is no better than persistence")


class PreviewResult(_Out):
    glider: str
    span_s: float
    dt_s: float
    t_s: list[float] = Field(description="time after the latest record of each trajectory sample, s")
    start: PreviewStartInfo
    current: PreviewRow
    candidates: list[PreviewRow]
    curve: list[CurvePoint] = Field(description="the trade-off: every setting, in order of energy")
    health: ModelHealthOut = Field(description="how far to trust the identified model's predictions")
    elapsed_ms: float = Field(description="compute time of the preview, ms")


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def autopilot_config(tel: Telemetry, cfg: VehicleConfig | None) -> AutopilotConfig:
    """The vehicle's autopilot structure as far as the bus tells it (the paper's where it says nothing)."""
    mpc = cfg.mpc if cfg is not None and cfg.mpc is not None else MpcStructure()
    horizon = cfg.horizon if cfg is not None else max(len(tel.mpc.horizon_u_m), 1)
    return AutopilotConfig(
        order=tel.estimate.order, horizon=horizon, dt_s=cfg.dt_s if cfg is not None else 0.1,
        weights=MpcWeights(tel.w1, tel.w2), s1_rad=mpc.s1_rad, s2_m=mpc.s2_m,
        u_max_m=cfg.limits.u_max_m if cfg is not None else 0.005,
        du_max_m=cfg.limits.du_max_m if cfg is not None else 1e-4,
        backend=mpc.backend,
        blocks=tuple(mpc.blocks) if mpc.blocks else None, terminal_weight=mpc.terminal_weight)


def _start_of(tel: Telemetry, rows: list[HistoryRow]) -> PreviewStart:
    est = tel.estimate
    if not rows:
        raise HTTPException(409, "no estimate yet: no telemetry of this glider")
    if not any(b != 0.0 for b in est.b):
        raise HTTPException(409, "no estimate yet: θ̂ has no input coefficients (b = 0), nothing to predict")
    theta = tuple(-a for a in est.a) + tuple(est.b)
    recent = rows[-PRIME_STEPS:]   # all a preview reads of its start (sim.preview: the priming window)
    return PreviewStart(theta, tuple(r.yaw_rad for r in recent), tuple(r.u_m for r in recent), tel.ref_yaw_rad,
                        MpcWeights(tel.w1, tel.w2))


def _trace(pred: Prediction, idx: np.ndarray) -> PreviewTrace:
    f = pred.figures
    figs = PreviewFigures(rms_err_rad=_num(f.rms_err_rad), rms_err_after_rad=_num(f.rms_err_after_rad),
                          settle_s=_num(f.settle_s), overshoot_rad=_num(f.overshoot_rad),
                          energy_j=_num(f.energy_j), limit_s=_num(f.limit_s))
    return PreviewTrace(plant=pred.plant, figures=figs, yaw_rad=_finite(pred.yaw_rad[idx]),
                        u_m=_finite(pred.u_m[idx]), steps_solved=pred.steps_solved, primed=pred.primed)


def _finite(values: np.ndarray) -> list[float | None]:
    """JSON has no inf or NaN: a diverging prediction (an unstable θ̂) is null from where it diverged."""
    return [v if math.isfinite(v) else None for v in values.tolist()]


_DIVERGES = "the identified model diverges in free run: do not trust the preview"
_NO_BETTER = ("the identified model predicts no better than 'the yaw stays where it is': "
              "treat the preview with caution")


def health_of(tel: Telemetry, rows: list[HistoryRow]) -> ModelHealthOut:
    """Model health over the fleet view's record of the glider (p: the longest horizon the records show)."""
    p = max((r.p for r in rows), default=0)
    theta = tuple(-a for a in tel.estimate.a) + tuple(tel.estimate.b)
    h = model_health(theta, [r.yaw_rad for r in rows], [r.u_m for r in rows],
                     [r.pred_p_rad if r.p == p else math.nan for r in rows], p or None)
    bad = h.no_better_than_persistence
    diverges = h.free_run_rms_rad == math.inf
    return ModelHealthOut(samples=h.samples, horizon=h.horizon, pred_p_rms_rad=h.pred_p_rms_rad,
                          pred_p_persist_rms_rad=h.pred_p_persist_rms_rad,
                          free_run_rms_rad=None if diverges else h.free_run_rms_rad,
                          free_run_persist_rms_rad=h.free_run_persist_rms_rad, no_better_than_persistence=bad,
                          warning=_DIVERGES if diverges else _NO_BETTER if bad else None)


def run_preview(glider: str, tel: Telemetry, cfg: VehicleConfig | None, rows: list[HistoryRow],
                body: PreviewBody) -> PreviewResult:
    """The whole preview (worker thread): every setting of ``body`` and the setting in force."""
    t0 = time.perf_counter()
    start = _start_of(tel, rows)
    try:
        pcfg = autopilot_config(tel, cfg)
    except ValueError as exc:
        raise HTTPException(409, f"the vehicle's configuration cannot be previewed: {exc}") from None
    six: SixDofStart | None = None
    if body.sixdof:
        if tel.source != "sim" or tel.buoyancy_n is None:
            raise HTTPException(409, f"a six-DOF preview needs a simulated glider; {glider!r} is {tel.source!r}")
        six = SixDofStart(tel.buoyancy_n, tel.depth_m or 0.0, tel.x_m or 0.0, tel.y_m or 0.0)
    default_ref = tel.ref_yaw_rad if body.heading_deg is None else heading_to_yaw_rad(body.heading_deg)
    settings = [(tel.w1, tel.w2, default_ref, True)] + [
        (w1, w2, default_ref if h is None else heading_to_yaw_rad(h), False) for w1, w2, h in body.settings()]
    steps = max(1, round(body.span_s / pcfg.dt_s))
    every = max(1, math.ceil(steps / (MAX_POINTS - 1)))
    idx = np.arange(steps - 1, -1, -every)[::-1]   # evenly spaced, always ending at the span's last step
    cands = [Candidate(w1, w2, ref) for w1, w2, ref, _ in settings]
    arx = preview_many(pcfg, start, cands, body.span_s, executor=_LOOPS)
    sixdof: list[Prediction | None] = [None] * len(cands)
    if six is not None:
        try:
            sixdof = list(preview_many(pcfg, start, cands, body.span_s, plant="sixdof", sixdof=six))
        except (ValueError, FloatingPointError) as exc:   # no steady motion to start from, or it diverged
            raise HTTPException(409, f"the six-DOF model cannot be previewed from here: {exc}") from None
    t_s = arx[0].t_s[idx].tolist()
    rows_out = [PreviewRow(w1=w1, w2=w2, ref_yaw_rad=a.ref_yaw_rad, current=current, arx=_trace(a, idx),
                           sixdof=_trace(s6, idx) if s6 is not None else None)
                for (w1, w2, _, current), a, s6 in zip(settings, arx, sixdof, strict=True)]
    curve = sorted((CurvePoint(w1=r.w1, w2=r.w2, rms_err_rad=r.arx.figures.rms_err_rad,
                               energy_j=r.arx.figures.energy_j, current=r.current) for r in rows_out),
                   key=lambda p: (math.inf if p.energy_j is None else p.energy_j))
    last = rows[-1]
    info = PreviewStartInfo(seq=last.seq, t_s=last.t_s, yaw_rad=last.yaw_rad, u_m=last.u_m,
                            ref_yaw_rad=tel.ref_yaw_rad, w1=tel.w1, w2=tel.w2, order=tel.estimate.order,
                            history=len(rows))
    return PreviewResult(glider=glider, span_s=body.span_s, dt_s=pcfg.dt_s, t_s=t_s, start=info,
                         current=rows_out[0], candidates=rows_out[1:], curve=curve,
                         health=health_of(tel, rows), elapsed_ms=(time.perf_counter() - t0) * 1e3)


def _client_key(request: Request) -> str:
    host = request.client.host if request.client else "unknown"
    return f"{host}|{request.headers.get('x-client', '')[:64]}"


@router.post("/api/gliders/{glider}/preview", responses=_ERRORS, response_model=PreviewResult,
             dependencies=[Authorized],
             summary="what-if: the closed loop simulated forward for candidate weights (sends nothing)")
async def post_preview(glider: KnownGlider, body: PreviewBody, request: Request,
                       fleet: FleetDep) -> Response:
    st = known_glider(fleet, glider)
    tel = st.telemetry
    if tel is None:
        raise HTTPException(409, "no estimate yet: no telemetry of this glider")
    cfg = st.config if st.config is not None else await fleet.fetch_config(glider)
    rows = list(st.history)     # a snapshot, taken on the loop thread that appends to it
    state = request.app.state
    running: set[str] | None = getattr(state, "previews_running", None)  # loop thread only
    if running is None:
        running = state.previews_running = set()
    key = _client_key(request)
    if key in running:
        raise HTTPException(429, "a preview of this client is still running; wait for its answer")
    if len(running) >= MAX_RUNNING:
        raise HTTPException(429, f"{MAX_RUNNING} previews are running; try again shortly")
    running.add(key)
    try:
        result = await asyncio.to_thread(run_preview, glider, tel, cfg, rows, body)
    finally:
        running.discard(key)
    # serialized as built: FastAPI would dump the validated model and validate it again (~1 ms of a 20 ms answer)
    return Response(result.model_dump_json(), media_type="application/json")


@router.get("/api/gliders/{glider}/model-health", response_model=ModelHealthOut,
            responses={404: _ERRORS[404], 409: {"description": "no telemetry of this glider yet"}},
            summary="the identified model against persistence over the last minute (p steps ahead, free run)")
def get_model_health(glider: KnownGlider, fleet: FleetDep) -> ModelHealthOut:
    st = known_glider(fleet, glider)
    if st.telemetry is None or not st.history:
        raise HTTPException(409, "no estimate yet: no telemetry of this glider")
    return health_of(st.telemetry, list(st.history))
