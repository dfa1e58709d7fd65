"""POST /api/gliders/{id}/preview and the measured cost per setting, against real uvicorn and real vehicles.

One module-scoped system like tests/server/test_api.py: a simulated glider on Zenoh (4x real time), the
service on uvicorn, and a test session that can put its own messages on the bus (a glider known only by its
liveliness token, one whose estimate has no input effect).
"""
from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from typing import Any

import httpx2 as httpx
import pytest
from support import ServiceThread, free_port, wait_for

from control.energy import inner_mass_work_j
from server.bus import ZenohOptions, open_session
from server.schema import Telemetry, alive_key, telemetry_key
from server.service.app import create_app
from server.service.history import ChangeHistory
from server.service.settings import Settings

pytestmark = pytest.mark.timeout(120)

TOKEN = "test-token-preview-0123"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
SIM = "pa"
NO_TEL = "pnotel"    # liveliness only: known, no telemetry
ZERO_B = "pzero"     # telemetry with b = 0
BRIDGE = "pbridge"   # a hardware glider's records (put by the test): previewable on its identified model only
UNSTABLE = "punstable"   # records whose θ̂ has a pole at 2: its predictions diverge


def _record(glider: str, seq: int, b: list[float], source: str = "sim", a: tuple[float, float] = (-1.9, 0.9),
            yaw_rad: float = 0.0, u_m: float = 0.0) -> str:
    est = {"order": 2, "a": list(a), "b": b, "pred_yaw_rad": None, "err_rad": None, "cov_trace": 1.0}
    return Telemetry(glider=glider, source=source, seq=seq, t_s=0.1 * seq, wall_time=0.0,  # type: ignore[arg-type]
                     yaw_rad=yaw_rad, roll_rad=0.0, pitch_rad=0.0, depth_m=1.0, ref_yaw_rad=0.0, u_m=u_m,
                     mode="auto", w1=1.0, w2=0.1, estimate=est, mpc={"status": "solved"}).model_dump_json()


def _feed(bus: Any, http: httpx.Client, glider: str, records: list[str]) -> None:
    """Put a glider's records as a vehicle would, not as a flood: the first until the service knows the glider,
    then a few at a time, each batch seen before the next (the ingest keeps a bounded queue per key)."""
    def seen(seq: int) -> bool:
        r = http.get(f"/api/gliders/{glider}")
        return r.status_code == 200 and (r.json()["telemetry"] or {}).get("seq") == seq

    bus.put(telemetry_key(glider), records[0])
    wait_for(lambda: seen(0), 10.0, f"{glider}'s first record")
    for k0 in range(1, len(records), 8):
        batch = records[k0:k0 + 8]
        last = k0 + len(batch) - 1
        for rec in batch:
            bus.put(telemetry_key(glider), rec)
        wait_for(lambda last=last: seen(last), 10.0, f"{glider}'s records")


@pytest.fixture(scope="module")
def system() -> Iterator[dict[str, Any]]:
    from server.vehicle.runtime import start_fleet

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(ZenohOptions(listen=(endpoint,))) as service_bus, \
            open_session(ZenohOptions(connect=(endpoint,))) as vehicle_bus:
        fleet = start_fleet(vehicle_bus, [SIM], scenario="calm", speed=4.0, seed=3)
        token = vehicle_bus.liveliness().declare_token(alive_key(NO_TEL))
        history = ChangeHistory()
        app = create_app(Settings(token=TOKEN), service_bus, history)  # type: ignore[arg-type]
        with ServiceThread(app, free_port()) as svc, httpx.Client(base_url=svc.url, timeout=60.0) as http:
            try:
                feed = lambda glider, make, n: _feed(vehicle_bus, http, glider, [make(k) for k in range(n)])  # noqa: E731
                feed(ZERO_B, lambda k: _record(ZERO_B, k, [0.0, 0.0]), 3)
                feed(BRIDGE, lambda k: _record(BRIDGE, k, [-0.002, -0.002], "bridge"), 70)
                feed(UNSTABLE, lambda k: _record(UNSTABLE, k, [-0.002, -0.002], "bridge", (-2.5, 1.0), 0.001 * k,
                                                 0.001), 70)
                everyone = {SIM, NO_TEL, ZERO_B, BRIDGE, UNSTABLE}
                known = lambda: {g["glider"] for g in http.get("/api/gliders").json()} >= everyone  # noqa: E731
                wait_for(known, 20.0, "the gliders to appear")
                # enough history to prime from (64 records at 4x: 1.6 s)
                wait_for(lambda: (http.get(f"/api/gliders/{SIM}").json()["telemetry"] or {}).get("seq", 0) > 80,
                         30.0, "the simulated glider's history")
                yield {"http": http, "history": history, "app": app}
            finally:
                token.undeclare()
                fleet.stop()


def _preview(http: httpx.Client, glider: str = SIM, headers: dict[str, str] | None = None,
             **body: Any) -> httpx.Response:
    return http.post(f"/api/gliders/{glider}/preview", json=body, headers=AUTH if headers is None else headers)


def test_candidates_and_a_sweep_answer_predictions_figures_and_the_trade_off(system: dict[str, Any]) -> None:
    http = system["http"]
    r = _preview(http, candidates=[{"w1": 1.0, "w2": 0.05}, {"w1": 1.0, "w2": 2.0, "heading_deg": 10.0}],
                 heading_deg=20.0, span_s=40.0)
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["glider"] == SIM and doc["span_s"] == 40.0 and doc["dt_s"] == pytest.approx(0.1)
    assert 2 <= len(doc["t_s"]) <= 241 and doc["t_s"][-1] == pytest.approx(40.0)
    assert doc["start"]["history"] >= 64 and doc["start"]["order"] == 5
    assert doc["current"]["current"] is True and not any(c["current"] for c in doc["candidates"])
    assert [(c["w1"], c["w2"]) for c in doc["candidates"]] == [(1.0, 0.05), (1.0, 2.0)]
    # the per-candidate heading wins over the body's
    assert math.degrees(doc["candidates"][0]["ref_yaw_rad"]) % 360 == pytest.approx(20.0)
    assert math.degrees(doc["candidates"][1]["ref_yaw_rad"]) % 360 == pytest.approx(10.0)
    sweep = [{"w1": 1.0, "w2": w2} for w2 in (0.05, 0.5, 5.0)]
    r = _preview(http, candidates=sweep, heading_deg=20.0, span_s=40.0)
    assert r.status_code == 200, r.text
    doc = r.json()
    assert [(c["w1"], c["w2"]) for c in doc["candidates"]] == [(1.0, 0.05), (1.0, 0.5), (1.0, 5.0)]
    rows = [doc["current"], *doc["candidates"]]
    for row in rows:
        assert len(row["arx"]["yaw_rad"]) == len(row["arx"]["u_m"]) == len(doc["t_s"])
        assert row["sixdof"] is None
        assert all(abs(u) <= 0.005 + 1e-12 for u in row["arx"]["u_m"])
    # Table 5's trade-off on the identified model: more move suppression, less energy, slower tracking
    sweep = doc["candidates"]
    energy = [c["arx"]["figures"]["energy_j"] for c in sweep]
    rms_err = [c["arx"]["figures"]["rms_err_rad"] for c in sweep]
    assert energy[0] > energy[1] > energy[2] and rms_err[0] < rms_err[1] < rms_err[2]
    curve = doc["curve"]
    assert len(curve) == len(rows) and sum(p["current"] for p in curve) == 1
    assert [p["energy_j"] for p in curve] == sorted(p["energy_j"] for p in curve)


def test_a_simulated_glider_is_previewed_on_the_six_dof_model_too(system: dict[str, Any]) -> None:
    r = _preview(system["http"], candidates=[{"w1": 1.0, "w2": 0.3}], heading_deg=15.0, span_s=20.0, sixdof=True)
    assert r.status_code == 200, r.text
    row = r.json()["candidates"][0]
    six, arx = row["sixdof"], row["arx"]
    assert six["plant"] == "sixdof" and len(six["yaw_rad"]) == len(arx["yaw_rad"])
    assert six["figures"]["energy_j"] > 0.0
    # both turn toward 15°: the heading moves the same way on both models
    assert (six["yaw_rad"][-1] - six["yaw_rad"][0]) * (row["ref_yaw_rad"] - six["yaw_rad"][0]) > 0


@pytest.mark.parametrize(("body", "field"), [
    ({"candidates": [{"w1": -1.0, "w2": 0.1}]}, "w1"),
    ({"candidates": [{"w1": 1.0, "w2": 1e9}]}, "w2"),
    ({"candidates": [{"w1": 1.0, "w2": 0.1}], "span_s": 0.0}, "span_s"),
    ({"candidates": [{"w1": 1.0, "w2": 0.1}], "span_s": 601.0}, "span_s"),
    ({"candidates": [{"w1": 1.0, "w2": 0.1}], "heading_deg": 360.0}, "heading_deg"),
    ({"candidates": [{"w1": 1.0, "w2": 0.1, "heading_deg": -1.0}]}, "heading_deg"),
    ({"candidates": [{"w1": 1.0, "w2": 0.1}] * 101}, "candidates"),
    ({"candidates": [{"w1": 1.0, "w2": 0.1, "colour": "red"}]}, "colour"),
    ({"candidates": [{"w1": "1", "w2": 0.1}]}, "w1"),                     # strict: a string is not a number
])
def test_out_of_range_input_is_422_naming_the_field(system: dict[str, Any], body: dict[str, Any],
                                                    field: str) -> None:
    r = _preview(system["http"], **body)
    assert r.status_code == 422, r.text
    assert any(field in [str(p) for p in e["loc"]] for e in r.json()["detail"]), r.text


@pytest.mark.parametrize("body", [
    {"candidates": [{"w1": 1.0, "w2": 0.01 * (i + 1)} for i in range(101)]},
    {},
    {"candidates": []},
    {"sweep": {"w2": [0.1]}},          # not a field: a sweep is a list of candidates
])
def test_too_many_or_no_settings_is_422_naming_candidates(system: dict[str, Any], body: dict[str, Any]) -> None:
    r = _preview(system["http"], **body)
    assert r.status_code == 422
    assert "candidates" in r.text


def test_the_token_is_needed_and_unknown_gliders_are_404(system: dict[str, Any]) -> None:
    http = system["http"]
    body = {"candidates": [{"w1": 1.0, "w2": 0.1}]}
    assert _preview(http, headers={}, **body).status_code == 401
    assert _preview(http, headers={"Authorization": "Bearer nope"}, **body).status_code == 401
    assert _preview(http, glider="nobody", **body).status_code == 404


@pytest.mark.parametrize(("glider", "why"), [(NO_TEL, "no telemetry"), (ZERO_B, "b = 0")])
def test_a_glider_without_an_estimate_is_409(system: dict[str, Any], glider: str, why: str) -> None:
    r = _preview(system["http"], glider=glider, candidates=[{"w1": 1.0, "w2": 0.1}])
    assert r.status_code == 409
    assert "no estimate yet" in r.json()["detail"] and why in r.json()["detail"]


def test_a_hardware_glider_is_previewed_on_its_identified_model_only(system: dict[str, Any]) -> None:
    http = system["http"]
    wait_for(lambda: http.get(f"/api/gliders/{BRIDGE}").json()["telemetry"]["seq"] == 69, 10.0, "its records")
    r = _preview(http, glider=BRIDGE, candidates=[{"w1": 1.0, "w2": 0.1}], heading_deg=10.0, span_s=10.0)
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["start"]["history"] == len(system["app"].state.fleet.get(BRIDGE).history) == 70
    assert doc["start"]["order"] == 2 and doc["candidates"][0]["sixdof"] is None
    assert doc["candidates"][0]["arx"]["yaw_rad"][-1] > 0.0   # it turns toward 10° on its own model
    r = _preview(http, glider=BRIDGE, candidates=[{"w1": 1.0, "w2": 0.1}], span_s=10.0, sixdof=True)
    assert r.status_code == 409 and "simulated glider" in r.json()["detail"]


def test_a_diverging_estimate_answers_nulls_and_a_warning_not_a_500(system: dict[str, Any]) -> None:
    http = system["http"]
    last = lambda: http.get(f"/api/gliders/{UNSTABLE}").json()["telemetry"]  # noqa: E731
    wait_for(lambda: last()["seq"] == 69, 10.0, f"its records ({last()})")
    r = _preview(http, glider=UNSTABLE, candidates=[{"w1": 1.0, "w2": 0.1}], heading_deg=10.0, span_s=120.0)
    assert r.status_code == 200, r.text
    doc = r.json()
    assert None in doc["candidates"][0]["arx"]["yaw_rad"]
    # over its 7 s of records the free run grows like 2^k, far past persistence's error: flagged
    assert doc["health"]["no_better_than_persistence"] is True and doc["health"]["warning"]
    assert doc["health"]["free_run_rms_rad"] > 1e3 * doc["health"]["free_run_persist_rms_rad"]


def test_one_preview_at_a_time_per_client(system: dict[str, Any]) -> None:
    """While a client's preview runs, its next one is refused (429) and another client's is not. A 100-setting
    sweep takes a fraction of a second here, so it may end before the small requests arrive: a round counts only
    if the big preview was still running after both had been answered (else it is tried again)."""
    http, app = system["http"], system["app"]
    big: dict[str, Any] = {"candidates": [{"w1": 1.0, "w2": 0.01 * (i + 1)} for i in range(100)],
                           "heading_deg": 30.0, "span_s": 120.0}
    small = {"candidates": [{"w1": 1.0, "w2": 0.1}], "span_s": 1.0}

    def running() -> set[str]:   # the service's own record of running previews (a test's look, not an API)
        return set(getattr(app.state, "previews_running", ()))

    def one_round() -> tuple[set[str], httpx.Response, httpx.Response, bool]:
        results: dict[str, int] = {}
        worker = threading.Thread(target=lambda: results.update(big=_preview(http, **big).status_code))
        worker.start()
        wait_for(lambda: running() or not worker.is_alive(), 30.0, "the big preview to start")
        seen = running()
        refused = _preview(http, **small)
        other = _preview(http, headers={**AUTH, "X-Client": "another panel"}, **small)
        during = bool(seen) and worker.is_alive() and running() == seen   # both answered while it ran
        worker.join(60)
        assert results["big"] == 200
        return seen, refused, other, during

    checked = 0
    for _ in range(20):
        seen, refused, other, during = one_round()
        if during:
            assert len(seen) == 1
            assert refused.status_code == 429 and "still running" in refused.json()["detail"]
            assert other.status_code == 200   # another client is not refused
            checked += 1
            break
    assert checked == 1, "the big preview never outlasted the two small requests"
    assert _preview(http, **small).status_code == 200   # and the first may preview again once it is done


def test_measured_cost_restarts_with_a_new_setting_and_the_history_keeps_the_old_ones(
        system: dict[str, Any]) -> None:
    http = system["http"]
    tel0 = http.get(f"/api/gliders/{SIM}").json()["telemetry"]
    assert tel0["cost"]["rms_err_rad"] is not None and tel0["cost"]["since_t_s"] <= tel0["t_s"]
    w2 = 0.25 if tel0["w2"] != 0.25 else 0.35
    r = http.put(f"/api/gliders/{SIM}/weights", json={"w1": 1.0, "w2": w2}, headers=AUTH)
    assert r.status_code == 200, r.text
    record = system["history"].records(glider=SIM)[-1]
    assert record.type == "weights" and record.setting_cost is not None
    assert record.setting_cost.since_t_s == tel0["cost"]["since_t_s"]
    assert record.setting_cost.energy_j >= tel0["cost"]["energy_j"]   # figures as of the change, not before
    assert http.get("/api/history").json()[-1]["setting_cost"]["energy_j"] >= 0.0

    def applied() -> dict[str, Any] | None:
        tel = http.get(f"/api/gliders/{SIM}").json()["telemetry"]
        return tel if tel["w2"] == w2 else None

    tel1 = wait_for(applied, 10.0, "the new weights in telemetry")
    cost = tel1["cost"]
    assert cost["since_t_s"] > record.setting_cost.since_t_s
    assert cost["since_t_s"] <= tel1["t_s"] and cost["energy_60s_j"] <= cost["energy_j"] + 1e-15
    # the next history record (another change of weights) keeps this setting's figures
    r = http.put(f"/api/gliders/{SIM}/weights", json={"w1": 1.0, "w2": 0.1}, headers=AUTH)
    assert r.status_code == 200
    assert system["history"].records(glider=SIM)[-1].setting_cost.since_t_s == cost["since_t_s"]
    wait_for(lambda: http.get(f"/api/gliders/{SIM}").json()["telemetry"]["w2"] == 0.1, 10.0, "w2 = 0.1 applied")
    # the same weights again end nothing: no figures
    assert http.put(f"/api/gliders/{SIM}/weights", json={"w1": 1.0, "w2": 0.1}, headers=AUTH).status_code == 200
    assert system["history"].records(glider=SIM)[-1].setting_cost is None


def test_model_health_is_an_open_read_and_rides_along_with_the_preview(system: dict[str, Any]) -> None:
    http = system["http"]
    r = http.get(f"/api/gliders/{SIM}/model-health")   # no token: reads are open
    assert r.status_code == 200, r.text
    h = r.json()
    assert 64 <= h["samples"] <= 600 and h["horizon"] == 50   # the recommended preset's p
    for key in ("pred_p_persist_rms_rad", "free_run_rms_rad", "free_run_persist_rms_rad"):
        assert h[key] is not None and h[key] >= 0.0
    assert h["no_better_than_persistence"] in (True, False)
    assert (h["warning"] is not None) == h["no_better_than_persistence"]
    doc = _preview(http, candidates=[{"w1": 1.0, "w2": 0.1}], span_s=5.0).json()
    assert set(doc["health"]) == set(h)
    assert http.get(f"/api/gliders/{NO_TEL}/model-health").status_code == 409
    assert http.get("/api/gliders/nobody/model-health").status_code == 404


HONEST_SPAN_S = 30.0


def test_honesty_end_to_end_the_preview_of_the_applied_setting_against_the_glider(system: dict[str, Any]) -> None:
    """Through the service and the vehicle: preview a 20° turn with w2 = 0.3 on both models, apply it, and
    compare with the records of the same span (docs/operator.md, *Preview honesty*)."""
    http, app = system["http"], system["app"]
    tel = http.get(f"/api/gliders/{SIM}").json()["telemetry"]
    heading = (math.degrees(tel["ref_yaw_rad"]) + 20.0) % 360.0
    r = _preview(http, candidates=[{"w1": 1.0, "w2": 0.3}], heading_deg=heading, span_s=HONEST_SPAN_S,
                 sixdof=True)
    assert r.status_code == 200, r.text
    doc = r.json()
    row = doc["candidates"][0]
    assert http.put(f"/api/gliders/{SIM}/weights", json={"w1": 1.0, "w2": 0.3}, headers=AUTH).status_code == 200
    ref = http.put(f"/api/gliders/{SIM}/reference", json={"heading_deg": heading}, headers=AUTH)
    assert ref.status_code == 200
    cmd_id = ref.json()["cmd_id"]
    ack = wait_for(lambda: next((e for e in http.get(f"/api/gliders/{SIM}").json()["events"]
                                 if e.get("cmd_id") == cmd_id), None), 5.0, "the reference's ack")
    t_apply = ack["t_s"]
    state = app.state.fleet.get(SIM)   # the service's own record of the glider (a test's look, loop-owned)

    def span_recorded() -> list[Any] | None:
        rows = [h for h in list(state.history) if h.t_s >= t_apply - 1e-9]
        return rows if rows and rows[-1].t_s >= t_apply + HONEST_SPAN_S else None

    rows = wait_for(span_recorded, 30.0, "the span after the change in the service's record")
    by_t = {round(h.t_s, 3): h for h in rows}
    actual_y = []
    prev = None
    for t in doc["t_s"]:     # the preview's t = 0.1 is the first step under the new settings
        h = by_t[round(t_apply + t - doc["dt_s"], 3)]
        prev = h.yaw_rad if prev is None else prev + math.remainder(h.yaw_rad - prev, 2 * math.pi)
        actual_y.append(prev)
    base = row["arx"]["yaw_rad"][0] - actual_y[0]   # both frames are continuous: align the first sample's turn
    offset = 2 * math.pi * round(base / (2 * math.pi))
    figures = {}
    for plant in ("arx", "sixdof"):
        pred = [y - offset for y in row[plant]["yaw_rad"]]
        rms = math.sqrt(sum((a - b) ** 2 for a, b in zip(pred, actual_y, strict=True)) / len(pred))
        figures[plant] = rms
    u0 = by_t.get(round(t_apply - doc["dt_s"], 3)) or next(h for h in reversed(list(state.history))
                                                             if h.t_s < t_apply)
    steps = round(HONEST_SPAN_S / doc["dt_s"])
    every_u = [by_t[round(t_apply + i * doc["dt_s"], 3)].u_m for i in range(steps)]   # all steps, not the samples
    energy = inner_mass_work_j([u0.u_m, *every_u])
    ratio = {p: row[p]["figures"]["energy_j"] / energy for p in ("arx", "sixdof")}
    assert abs(math.degrees(actual_y[-1] - actual_y[0]) - 20.0) < 3.0, "the glider made the turn"
    # This glider has only held its heading since it started: θ̂ is nearly Table 4's and learns during the
    # turn, which the preview (θ̂ frozen) cannot know. Measured: six-DOF 2.2°, identified model 8.3°; energy
    # ratio 0.47 on both (the learning glider's commands move more than the frozen plan's).
    assert figures["sixdof"] < math.radians(3.5)
    assert figures["sixdof"] < figures["arx"] < math.radians(15.0)
    assert 0.25 < ratio["sixdof"] < 2.0 and 0.25 < ratio["arx"] < 2.0, ratio
    system["honesty"] = {"rms_deg": {p: math.degrees(v) for p, v in figures.items()}, "energy_ratio": ratio}


def test_the_fleet_view_keeps_the_last_figures_of_the_weights_before_the_ones_in_force() -> None:
    """The race the history guards against: the new weights may show in telemetry before the ack's handler
    runs; the fleet view then still has the old setting's final figures."""
    from server.service.fleet import GliderState

    st = GliderState("g")
    recs = [Telemetry.model_validate_json(_record("g", k, [-0.002, -0.002])) for k in range(3)]
    recs = [r.model_copy(update={"cost": r.cost.model_copy(update={"energy_j": 0.001 * r.seq})}) for r in recs]
    recs.append(recs[2].model_copy(update={"seq": 3, "w2": 0.5}))
    for r in recs:
        st.remember(r)
        st.telemetry = r
    assert st.ended_cost is not None and st.ended_cost.energy_j == pytest.approx(0.002)
    assert [h.seq for h in st.history] == [0, 1, 2, 3]
    st.remember(recs[0].model_copy(update={"seq": 9}))   # a gap: the history starts afresh
    assert [h.seq for h in st.history] == [9]
