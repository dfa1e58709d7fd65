"""server.schema: golden JSON fixtures, round trips, refusals of bad input, and the keys' single home."""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from server import schema

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "tests" / "fixtures"


def fixture(name: str):
    return json.loads((FIXTURES / name).read_text())


# --- golden fixtures: the wire format, field for field --------------------------------------------------------
@pytest.mark.parametrize("name", ["telemetry.json", "telemetry_bridge.json"])
def test_telemetry_fixture_round_trips_exactly(name: str) -> None:
    doc = fixture(name)
    rec = schema.Telemetry.model_validate_json(json.dumps(doc))
    assert json.loads(rec.model_dump_json()) == doc
    assert list(json.loads(rec.model_dump_json())) == list(doc)  # field order too (CSV columns follow it)


def test_telemetry_fixture_has_every_design_field() -> None:
    design = ("glider source seq t_s wall_time yaw_rad roll_rad pitch_rad depth_m x_m y_m speed_m_s buoyancy_n "
              "ref_yaw_rad u_m mode w1 w2 estimate mpc").split()
    doc = fixture("telemetry.json")
    assert set(design) <= set(doc)
    assert set(doc["estimate"]) >= {"order", "a", "b", "pred_yaw_rad", "err_rad", "cov_trace"}
    assert set(doc["mpc"]) >= {"status", "solve_us", "iters", "cost"}
    assert set(doc) == set(schema.Telemetry.model_fields)


def test_command_fixtures_round_trip_and_cover_every_type() -> None:
    docs = fixture("commands.json")
    cmds = [schema.COMMAND.validate_json(json.dumps(d)) for d in docs]
    assert [json.loads(schema.COMMAND.dump_json(c)) for c in cmds] == docs
    assert {c.type for c in cmds} == {"weights", "reference", "controller", "manual", "estimator", "alarms"}


def test_design_command_examples_parse() -> None:
    """The DESIGN.md examples, with an id added (DESIGN: each command has an id)."""
    for text in ['{"type":"weights","w1":1,"w2":0.1}', '{"type":"reference","yaw_rad":1.57}',
                 '{"type":"controller","enabled":true}', '{"type":"manual","u_m":0.001}',
                 '{"type":"estimator","reset":true,"order":5,"forgetting":1.0}']:
        doc = {**json.loads(text), "id": "x"}
        assert schema.parse_command(json.dumps(doc).encode(), "sg-042").type == doc["type"]


def test_event_fixtures_round_trip() -> None:
    docs = fixture("events.json")
    evs = [schema.EVENT.validate_json(json.dumps(d)) for d in docs]
    assert [json.loads(schema.EVENT.dump_json(e)) for e in evs] == docs
    assert [type(e).__name__ for e in evs] == ["AckEvent", "AckEvent", "DiveEvent", "DiveEvent", "NoticeEvent",
                                               "NoticeEvent", "NoticeEvent", "AlarmEvent", "NoticeEvent"]
    assert {e.type for e in evs if isinstance(e, schema.NoticeEvent)} == {"solver", "estimator", "error", "stale"}


def test_config_fixture_round_trips() -> None:
    doc = fixture("config.json")
    cfg = schema.VehicleConfig.model_validate_json(json.dumps(doc))
    assert json.loads(cfg.model_dump_json()) == doc


# --- refusals -------------------------------------------------------------------------------------------------
def test_extra_fields_are_refused_everywhere() -> None:
    cases = [(schema.Telemetry, fixture("telemetry.json")), (schema.VehicleConfig, fixture("config.json"))]
    for model, doc in cases:
        with pytest.raises(ValidationError, match="Extra inputs"):
            model.model_validate({**doc, "surprise": 1})
    doc = fixture("telemetry.json")
    with pytest.raises(ValidationError, match="Extra inputs"):
        schema.Telemetry.model_validate({**doc, "mpc": {**doc["mpc"], "surprise": 1}})


@pytest.mark.parametrize(("field", "value"), [("yaw_rad", 3.2), ("yaw_rad", float("nan")), ("u_m", 0.0051),
                                              ("u_m", -0.0051), ("yaw_rad", -3.2),
                                              ("w1", -1.0), ("seq", -1), ("glider", "SG 42"), ("mode", "cruise"),
                                              ("source", "radio"), ("depth_m", float("inf"))])
def test_telemetry_refuses_out_of_range_and_non_finite(field: str, value: object) -> None:
    with pytest.raises(ValidationError):
        schema.Telemetry.model_validate({**fixture("telemetry.json"), field: value})


BAD_COMMANDS = [
    (b"{", "Invalid JSON", None),
    (b"\xff\xfe{}", "Invalid JSON", None),
    (b"[1, 2]", "object", None),
    (b'{"type": "warp", "id": "w1"}', "does not match any of the expected tags", "w1"),
    (b'{"id": "w2", "w1": 1, "w2": 1}', "Unable to extract tag", "w2"),
    (b'{"type": "weights", "w1": 1, "w2": 1}', "weights.id: Field required", None),
    (b'{"type": "weights", "id": "w3", "w1": NaN, "w2": 1}', "weights.w1: Input should be a finite number", "w3"),
    (b'{"type": "weights", "id": "w4", "w1": Infinity, "w2": 1}', "finite", "w4"),
    (b'{"type": "weights", "id": "w5", "w1": 1e9, "w2": 1}', "less than or equal to 1000", "w5"),
    (b'{"type": "weights", "id": "w6", "w1": 0, "w2": 0}', "cannot both be 0", "w6"),
    (b'{"type": "weights", "id": "w7", "w1": "1", "w2": 1}', "valid number", "w7"),
    (b'{"type": "weights", "id": "w8", "w1": 1, "w2": 1, "x": 0}', "Extra inputs", "w8"),
    (b'{"type": "manual", "id": "m1", "u_m": 0.0051}', "less than or equal to 0.005", "m1"),
    (b'{"type": "manual", "id": "m2", "u_m": -0.0051}', "greater than or equal to -0.005", "m2"),
    (b'{"type": "reference", "id": "r1", "yaw_rad": 7.0}', "less than or equal to 6.28", "r1"),
    (b'{"type": "controller", "id": "k1", "enabled": "yes"}', "valid boolean", "k1"),
    (b'{"type": "estimator", "id": "e1", "order": 3}', "estimator.order", "e1"),
    (b'{"type": "estimator", "id": "e2", "forgetting": 0}', "greater than 0", "e2"),
    (b'{"type": "weights", "id": "g1", "glider": "other", "w1": 1, "w2": 1}', "for glider 'other' sent to", "g1"),
    (b'{"type": "weights", "id": "g2", "glider": "Bad Id", "w1": 1, "w2": 1}', "weights.glider", "g2"),
    (b'{"type": "weights", "id": "' + b"x" * 65 + b'", "w1": 1, "w2": 1}', "at most 64", None),
    (b'{"type": "weights", "id": "big", "pad": "' + b"x" * 5000 + b'"}', "exceeds 4096", None),
    (b"[" * 2000 + b"]" * 2000, "recursion limit exceeded", None),  # deeper than json.loads recurses
    (b'{"type": "weights", "id": "n1", "w1": ' + b"[" * 1500 + b"]" * 1500 + b', "w2": 1}', "recursion", None),
]


@pytest.mark.parametrize(("raw", "reason", "cmd_id"), BAD_COMMANDS)
def test_parse_command_refuses_bad_input_with_a_reason(raw: bytes, reason: str, cmd_id: str | None) -> None:
    with pytest.raises(schema.CommandError) as info:
        schema.parse_command(raw, "sg-042")
    assert reason in info.value.reason
    assert info.value.cmd_id == cmd_id
    assert len(info.value.reason) < 300


@pytest.mark.parametrize("u_m", [-schema.U_MAX_M, schema.U_MAX_M])
def test_the_travel_bounds_are_inclusive_on_both_sides_everywhere(u_m: float) -> None:
    """Telemetry, the manual command on the bus and its REST body accept +-5 mm and refuse 0.1 mm beyond, on
    the negative side as on the positive one (a loosened lower bound went unnoticed before)."""
    assert schema.Telemetry.model_validate({**fixture("telemetry.json"), "u_m": u_m}).u_m == u_m
    assert schema.parse_command(json.dumps({"type": "manual", "id": "m", "u_m": u_m}).encode(), "g").u_m == u_m
    assert schema.ManualBody(u_m=u_m).u_m == u_m
    beyond = u_m * 1.02
    with pytest.raises(ValidationError):
        schema.Telemetry.model_validate({**fixture("telemetry.json"), "u_m": beyond})
    with pytest.raises(schema.CommandError, match="u_m"):
        schema.parse_command(json.dumps({"type": "manual", "id": "m", "u_m": beyond}).encode(), "g")
    with pytest.raises(ValidationError):
        schema.ManualBody(u_m=beyond)


def test_a_refusal_reason_is_the_first_error_with_a_count_of_the_rest() -> None:
    def reason(raw: bytes) -> str:
        with pytest.raises(schema.CommandError) as info:
            schema.parse_command(raw, "g")
        return info.value.reason

    assert reason(b'{"type": "weights", "id": "a", "w1": -1, "w2": 1}') == \
        "weights.w1: Input should be greater than or equal to 0"  # one error: no count
    assert reason(b'{"type": "weights", "id": "a", "w1": -1, "w2": -1, "x": 0}').endswith(" (+2 more)")
    assert reason(b'{"type": "weights", "id": "a", "w1": -1, "w2": -1}').endswith(" (+1 more)")
    assert reason(b"{").startswith("Invalid JSON: ")  # no field: no "loc: " prefix
    assert reason(b'{"type": "weights", "id": "a", "w1": 0, "w2": 0}') == \
        "weights: Value error, w1 and w2 cannot both be 0: the cost of Eq. (32) would vanish"


def test_a_command_of_exactly_the_size_limit_is_read() -> None:
    head = b'{"type": "controller", "id": "'
    tail = b'", "enabled": true}'
    cid = "x" * 64
    raw = (head + cid.encode() + tail).ljust(schema.MAX_COMMAND_BYTES, b" ")  # JSON allows trailing blanks
    assert len(raw) == schema.MAX_COMMAND_BYTES
    assert schema.parse_command(raw, "g").id == cid
    with pytest.raises(schema.CommandError, match="exceeds 4096"):
        schema.parse_command(raw + b" ", "g")


def test_a_refused_command_keeps_an_id_of_the_longest_allowed_length() -> None:
    for cmd_id, expected in [("x" * 64, "x" * 64), ("x" * 65, None), ("", None)]:
        with pytest.raises(schema.CommandError) as info:
            schema.parse_command(json.dumps({"type": "weights", "id": cmd_id, "w1": -1, "w2": 1}).encode(), "g")
        assert info.value.cmd_id == expected


def test_parse_command_accepts_its_own_glider() -> None:
    cmd = schema.parse_command(b'{"type":"weights","id":"a","glider":"sg-042","w1":2,"w2":0}', "sg-042")
    assert isinstance(cmd, schema.WeightsCmd) and (cmd.w1, cmd.w2) == (2.0, 0.0)


finite = st.floats(allow_nan=False, allow_infinity=False)


@given(w1=st.floats(0.0, schema.WEIGHT_MAX), w2=st.floats(0.0, schema.WEIGHT_MAX).filter(lambda w: w > 0),
       yaw=st.floats(-2 * math.pi, 2 * math.pi), u=st.floats(-schema.U_MAX_M, schema.U_MAX_M),
       cid=st.text(st.characters(codec="utf-8"), min_size=1, max_size=64))
def test_commands_round_trip_through_the_wire(w1: float, w2: float, yaw: float, u: float, cid: str) -> None:
    for cmd in [schema.WeightsCmd(type="weights", id=cid, w1=w1, w2=w2),
                schema.ReferenceCmd(type="reference", id=cid, yaw_rad=yaw),
                schema.ManualCmd(type="manual", id=cid, u_m=u)]:
        assert schema.parse_command(cmd.model_dump_json().encode(), "g") == cmd


@given(st.binary(max_size=200))
def test_parse_command_never_raises_anything_but_command_error(raw: bytes) -> None:
    try:
        schema.parse_command(raw, "g")
    except schema.CommandError:
        pass


# --- keys -----------------------------------------------------------------------------------------------------
def test_keys_and_their_inverse() -> None:
    for fn, leaf in [(schema.telemetry_key, "telemetry"), (schema.cmd_key, "cmd"), (schema.event_key, "event"),
                     (schema.config_key, "config"), (schema.alive_key, "alive")]:
        assert fn("sg-042") == f"glider/sg-042/{leaf}"
        assert schema.glider_of_key(fn("sg-042")) == "sg-042"
        with pytest.raises(ValueError, match="invalid glider id 'sg/042'"):
            fn("sg/042")
    for bad in ["glider/sg-042", "glider//cmd", "robot/a/cmd", "glider/A B/cmd", "glider/" + "a" * 33 + "/cmd"]:
        with pytest.raises(ValueError, match=f"not a glider key: {re.escape(repr(bad))}"):  # it says which
            schema.glider_of_key(bad)


def test_reference_body_converts_degrees_once() -> None:
    assert schema.ReferenceBody(heading_deg=90.0).to_yaw_rad() == pytest.approx(math.pi / 2)
    assert schema.ReferenceBody(heading_deg=270.0).to_yaw_rad() == pytest.approx(-math.pi / 2)
    assert schema.ReferenceBody(heading_deg=180.0).to_yaw_rad() == math.pi  # (-pi, pi]: south is +pi, not -pi
    assert schema.ReferenceBody(heading_deg=180.0 + 1e-9).to_yaw_rad() < 0.0
    assert schema.ReferenceBody(yaw_rad=1.0).to_yaw_rad() == 1.0
    with pytest.raises(ValidationError):
        schema.ReferenceBody(heading_deg=10.0, yaw_rad=1.0)


def test_no_other_server_module_spells_a_key() -> None:
    """Keys are built by schema's functions only; a literal "glider/..." elsewhere in server/ is a second home."""
    literal = re.compile(r"""["'](glider/|glider\*)""")
    offenders = [str(p.relative_to(ROOT)) for p in (ROOT / "server").rglob("*.py")
                 if p.name != "schema.py" and literal.search(p.read_text())]
    assert offenders == []


def test_bridge_telemetry_carries_the_link_and_the_simulator_none() -> None:
    """``link`` (docs/bridge.md): every counter of the serial link in the bridge fixture, null for the sim."""
    bridge = schema.Telemetry.model_validate(fixture("telemetry_bridge.json"))
    assert bridge.link is not None
    assert set(fixture("telemetry_bridge.json")["link"]) == set(schema.Link.model_fields)
    assert schema.Telemetry.model_validate(fixture("telemetry.json")).link is None
    with pytest.raises(ValidationError, match="garbage"):
        schema.Link.model_validate({**fixture("telemetry_bridge.json")["link"], "garbage": -1})


# --- REST bodies whose code runs in functions (mutmut survivors "no tests", docs/testing.md) -------------------
@pytest.mark.parametrize(("given_", "want"), [(15, 15), (15.0, 15), (1.0, 1), (36000.0, 36000)])
def test_alarm_steps_take_a_whole_number_written_as_a_float(given_: object, want: int) -> None:
    """JSON Schema's "integer" accepts 15.0: the body reads it as the int 15."""
    got = schema.AlarmsBody.model_validate({"solver_hold_steps": given_}).solver_hold_steps
    assert got == want and type(got) is int


@pytest.mark.parametrize("bad", [15.5, True, "15", 0.0, 36001.0])
def test_alarm_steps_refuse_a_fraction_a_bool_a_string_or_out_of_range(bad: object) -> None:
    with pytest.raises(ValidationError) as err:
        schema.AlarmsBody.model_validate({"solver_hold_steps": bad})
    assert err.value.errors()[0]["loc"] == ("solver_hold_steps",)


def test_a_preview_candidate_takes_the_bodys_heading_unless_it_has_its_own() -> None:
    body = schema.PreviewBody.model_validate({"heading_deg": 90.0, "candidates": [
        {"w1": 1.0, "w2": 0.1}, {"w1": 0.5, "w2": 0.2, "heading_deg": 270.0}, {"w1": 2.0, "w2": 0.0}]})
    assert body.settings() == [(1.0, 0.1, 90.0), (0.5, 0.2, 270.0), (2.0, 0.0, 90.0)]
    none = schema.PreviewBody.model_validate({"candidates": [{"w1": 1.0, "w2": 0.1, "heading_deg": 10.0},
                                                             {"w1": 1.0, "w2": 0.3}]})
    assert none.settings() == [(1.0, 0.1, 10.0), (1.0, 0.3, None)]
