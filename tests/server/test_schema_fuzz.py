"""server.schema.parse_command fuzzed with valid-looking commands drawn from the commands' own JSON schema.

Random bytes only ever reach the JSON-syntax error; these examples are JSON objects of a real command type whose
fields are drawn in range, on a bound, just past a bound, of the wrong type, non-finite, missing or extra, so
that every validation branch is exercised. The expected verdict comes from an oracle in this file: a small
evaluator of the JSON schema (type, bounds, enum, const, lengths, pattern, required, extra fields) plus the two
documented rules a JSON schema cannot say (w1 = w2 = 0 is refused; a ``glider`` field must name the key's
glider). The parser must agree with it on every example, and name the offending field when it refuses.
"""
from __future__ import annotations

import json
import math
import re
from typing import Any

from hypothesis import HealthCheck, Phase, find, given, settings
from hypothesis import strategies as st

from server import schema

GLIDER = "sg-042"
# The numeric bounds as DESIGN.md and docs/interfaces.md give them, written here rather than read from the
# schema: an oracle that read them from the schema would move with a wrong bound and never see it.
DOCUMENTED_BOUNDS: dict[tuple[str, str], dict[str, float]] = {
    ("manual", "u_m"): {"minimum": -0.005, "maximum": 0.005},
    ("reference", "yaw_rad"): {"minimum": -2 * math.pi, "maximum": 2 * math.pi},
    ("weights", "w1"): {"minimum": 0.0, "maximum": 1000.0},
    ("weights", "w2"): {"minimum": 0.0, "maximum": 1000.0},
    ("estimator", "forgetting"): {"exclusiveMinimum": 0.0, "maximum": 1.0},
    # the alarm thresholds (docs/operations.md gives their defaults; these ranges are AlarmThresholds')
    ("alarms", "solver_hold_steps"): {"minimum": 1, "maximum": 36000},
    ("alarms", "saturated_s"): {"exclusiveMinimum": 0.0, "maximum": 3600.0},
    ("alarms", "heading_error_deg"): {"exclusiveMinimum": 0.0, "maximum": 180.0},
    ("alarms", "heading_error_s"): {"exclusiveMinimum": 0.0, "maximum": 3600.0},
    ("alarms", "estimator_reset_s"): {"exclusiveMinimum": 0.0, "maximum": 3600.0},
    ("alarms", "stale_s"): {"exclusiveMinimum": 0.0, "maximum": 3600.0},
}
BOUND_KEYS = ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum")


def _documented(kind: str, d: dict[str, Any]) -> dict[str, Any]:
    """The command's JSON schema (fields, types, lengths, enums) with the documented numeric bounds."""
    props = {}
    for name, prop in d["properties"].items():
        alts = []
        for alt in prop.get("anyOf", [prop]):
            if alt.get("type") in ("number", "integer") and "enum" not in alt:
                alt = {k: v for k, v in alt.items() if k not in BOUND_KEYS} | DOCUMENTED_BOUNDS[(kind, name)]
            alts.append(alt)
        props[name] = {"anyOf": alts} if "anyOf" in prop else alts[0]
    return {**d, "properties": props}


SCHEMA_TYPES = {d["properties"]["type"]["const"]: d for d in schema.COMMAND.json_schema()["$defs"].values()}
TYPES = {kind: _documented(kind, d) for kind, d in SCHEMA_TYPES.items()}


def _alternatives(prop: dict[str, Any]) -> list[dict[str, Any]]:
    return prop["anyOf"] if "anyOf" in prop else [prop]


def _valid_values(prop: dict[str, Any], name: str) -> st.SearchStrategy[Any]:
    """Values the schema allows for one property (bounds included)."""
    options = []
    for alt in _alternatives(prop):
        t = alt.get("type")
        if "const" in alt:
            options.append(st.just(alt["const"]))
        elif "enum" in alt:
            options.append(st.sampled_from(alt["enum"]))
        elif t == "null":
            options.append(st.none())
        elif t == "boolean":
            options.append(st.booleans())
        elif t == "number":
            lo, hi = alt.get("minimum", alt.get("exclusiveMinimum", -1e6)), alt.get("maximum", 1e6)
            inner = st.floats(lo, hi, exclude_min="exclusiveMinimum" in alt)
            ends = [hi] + ([] if "exclusiveMinimum" in alt else [lo])
            options.append(st.one_of(inner, st.sampled_from(ends), st.integers(math.ceil(lo), math.floor(hi))
                                     .filter(lambda v, a=alt: v > a.get("exclusiveMinimum", -math.inf))))
        elif t == "integer":
            options.append(st.one_of(st.integers(alt["minimum"], alt["maximum"]),
                                     st.sampled_from([alt["minimum"], alt["maximum"]])))
        elif t == "string" and name == "glider":
            options.append(st.just(GLIDER))
        elif t == "string":
            options.append(st.text(st.characters(codec="utf-8"), min_size=alt.get("minLength", 0),
                                   max_size=alt.get("maxLength", 64)))
    return st.one_of(options)


def _bad_values(prop: dict[str, Any], name: str) -> st.SearchStrategy[Any]:
    """Values just outside what the schema allows: past a bound (most often), the wrong type, non-finite."""
    bad: list[Any] = ["1", [], {}]
    for alt in _alternatives(prop):
        t = alt.get("type")
        if t == "number":
            past = []
            if "maximum" in alt:
                past.append(alt["maximum"] * (1 + 1e-6) + 1e-9)
            if "minimum" in alt:
                past.append(alt["minimum"] - abs(alt["minimum"]) * 1e-6 - 1e-9)
            if "exclusiveMinimum" in alt:
                past.append(alt["exclusiveMinimum"])
            bad += past * 3 + [math.nan, math.inf, -math.inf, True]
        elif t == "integer" and "enum" not in alt:
            bad += [alt["minimum"] - 1, alt["maximum"] + 1] * 3 + [1.5, 2.0, True]
        elif t == "boolean":
            bad += [0, 1, "true", None]
        elif "enum" in alt:
            bad += [3, 2.5, "5"]
        elif t == "string" and name == "glider":
            bad += ["other", "Bad Id", ""]
        elif t == "string":
            bad += ["", "x" * (alt.get("maxLength", 64) + 1), 7]
    return st.sampled_from(bad)


@st.composite
def commands(draw: st.DrawFn) -> dict[str, Any]:
    """A JSON object of a real command type, each field valid, bad or missing (mostly valid)."""
    kind = draw(st.sampled_from(sorted(TYPES)))
    d = TYPES[kind]
    doc: dict[str, Any] = {}
    for name, prop in d["properties"].items():
        choice = draw(st.sampled_from(["valid"] * 6 + ["bad", "bad", "missing"]))
        if name == "type":
            choice = "valid"
        if choice == "missing":
            continue
        doc[name] = draw(_valid_values(prop, name) if choice == "valid" else _bad_values(prop, name))
    if draw(st.integers(0, 9)) == 0:
        doc["unexpected"] = 1
    return doc


# --- the oracle -------------------------------------------------------------------------------------------------
def _fits(alt: dict[str, Any], v: Any) -> bool:
    t = alt.get("type")
    if "const" in alt:
        return v == alt["const"] and isinstance(v, str)
    if "enum" in alt:
        return isinstance(v, int) and not isinstance(v, bool) and v in alt["enum"]
    if t == "null":
        return v is None
    if t == "boolean":
        return isinstance(v, bool)
    if t == "number":
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            return False
        return (v <= alt.get("maximum", math.inf) and v >= alt.get("minimum", -math.inf)
                and v > alt.get("exclusiveMinimum", -math.inf))
    if t == "integer":  # strict: 2.0 is not an integer
        return isinstance(v, int) and not isinstance(v, bool) and alt["minimum"] <= v <= alt["maximum"]
    if t == "string":
        return (isinstance(v, str) and alt.get("minLength", 0) <= len(v) <= alt.get("maxLength", math.inf)
                and ("pattern" not in alt or re.search(alt["pattern"], v) is not None))
    raise AssertionError(f"the oracle does not know {alt}")


def bad_fields(doc: dict[str, Any]) -> set[str]:
    """The fields an independent reading of the schema and the docs refuses (empty: a valid command)."""
    d = TYPES[doc["type"]]
    bad = {k for k in doc if k not in d["properties"]}
    bad |= {k for k in d["required"] if k not in doc}
    bad |= {k for k, v in doc.items() if k in d["properties"] and not any(_fits(a, v) for a in
                                                                          _alternatives(d["properties"][k]))}
    if not bad and doc["type"] == "weights" and doc["w1"] == 0 and doc["w2"] == 0:
        bad.add("w1 and w2")
    if not bad and doc.get("glider") not in (None, GLIDER):
        bad.add("glider")
    return bad


# --- the tests ------------------------------------------------------------------------------------------------
def test_the_schema_publishes_the_documented_bounds() -> None:
    declared = {(kind, name): {k: v for k, v in alt.items() if k in BOUND_KEYS}
                for kind, d in SCHEMA_TYPES.items() for name, prop in d["properties"].items()
                for alt in prop.get("anyOf", [prop])
                if alt.get("type") in ("number", "integer") and "enum" not in alt}
    assert declared == DOCUMENTED_BOUNDS


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(commands())
def test_the_parser_agrees_with_the_schema_on_valid_looking_commands(doc: dict[str, Any]) -> None:
    raw = json.dumps(doc).encode()  # NaN and Infinity as the JavaScript literals a sender might put
    assert len(raw) <= schema.MAX_COMMAND_BYTES  # (the size limit is tested on its own in test_schema.py)
    bad = bad_fields(doc)
    try:
        cmd = schema.parse_command(raw, GLIDER)
    except schema.CommandError as exc:
        assert bad, f"refused a valid command: {exc.reason}"
        assert any(f in exc.reason for f in bad), (exc.reason, bad)  # it names the offending field
        assert exc.cmd_id == (doc["id"] if "id" not in bad and isinstance(doc.get("id"), str) else None)
        return
    assert not bad, f"accepted a command with bad {sorted(bad)}: {cmd!r}"
    assert cmd.type == doc["type"] and cmd.id == doc["id"]
    for name, value in doc.items():  # every field arrives as it was sent (ints as floats are equal)
        assert getattr(cmd, name) == value


def test_the_strategy_reaches_acceptance_and_every_kind_of_refusal() -> None:
    """The strategy has teeth: it makes valid commands of each type, and refusals for a bound, a type, a
    missing field, an extra field and another glider's id (w1 = w2 = 0 is rare here: test_schema.py has it)."""
    # found is enough (no shrinking), and the same examples every run (derandomize): this test cannot flake
    quick = settings(max_examples=3_000, database=None, phases=[Phase.generate], derandomize=True)
    for kind in TYPES:
        find(commands(), lambda d, k=kind: d["type"] == k and not bad_fields(d), settings=quick)
    reached = {
        "past a bound": lambda d: d["type"] == "manual" and isinstance(d.get("u_m"), float)
        and math.isfinite(d["u_m"]) and d["u_m"] < -schema.U_MAX_M,
        "non-finite": lambda d: d["type"] == "weights" and isinstance(d.get("w1"), float) and math.isnan(d["w1"]),
        "wrong type": lambda d: d["type"] == "controller" and d.get("enabled") == 1,
        "missing": lambda d: d["type"] == "reference" and "yaw_rad" not in d,
        "extra": lambda d: "unexpected" in d,
        "another glider": lambda d: d.get("glider") == "other",
    }
    for what, cond in reached.items():
        assert find(commands(), cond, settings=quick) is not None, what
