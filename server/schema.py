"""Every Zenoh key and every message of the system, defined once (DESIGN.md, "Zenoh contract").

The vehicle, the hardware bridge, replay, the operator service, the recorder, the Rerun sink and the tests all
import from here; nothing else spells a key or a field name. Payloads are UTF-8 JSON in SI units; degrees appear
only in REST bodies (``heading_deg``) and are converted here, once.

Extensions to DESIGN.md (documented in docs/interfaces.md): ``mpc.horizon_u_m`` / ``mpc.horizon_yaw_rad`` (the
MPC's predicted input and output over the horizon, for the panel), ``counters`` (rejected commands, deadline
misses, ... so that bad input is visible in telemetry), ``link`` (a bridge's serial link counters and timings,
docs/bridge.md), the ``stale`` notice (a bridge on hold), ``dive`` (the current dive's id), ``max_depth_m`` in the
configuration (where a dive ends), and an optional ``glider`` on every command (a command addressed to another
glider is refused). :func:`parse_command` is the one way to read a command off the bus: it refuses oversized,
malformed or invalid payloads with a short reason.
"""
from __future__ import annotations

import json
import math
import re
from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    NonNegativeInt,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

GLIDER_ID_RE = r"^[a-z0-9_-]{1,32}$"
_GLIDER_ID = re.compile(GLIDER_ID_RE)

# Hardware limits of the moving mass, Eqs. (33)-(34).
U_MAX_M = 0.005
DU_MAX_M = 0.0001
# Operator bounds on the dimensionless MPC weights of Eqs. (30)-(31).
WEIGHT_MAX = 1000.0

GliderId = Annotated[str, Field(pattern=GLIDER_ID_RE, description="glider id, [a-z0-9_-]{1,32}")]
CmdId = Annotated[str, Field(min_length=1, max_length=64, description="client-chosen id echoed by the ack")]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Weight = Annotated[float, Field(ge=0.0, le=WEIGHT_MAX, allow_inf_nan=False, description="dimensionless")]
Mode = Literal["auto", "manual", "off"]
Source = Literal["sim", "bridge", "replay"]


def is_glider_id(glider: str) -> bool:
    return bool(_GLIDER_ID.match(glider))


# --- keys -----------------------------------------------------------------------------------------------------
def _key(glider: str, leaf: str) -> str:
    if not is_glider_id(glider):
        raise ValueError(f"invalid glider id {glider!r}: must match {GLIDER_ID_RE}")
    return f"glider/{glider}/{leaf}"


def telemetry_key(glider: str) -> str:
    return _key(glider, "telemetry")


def cmd_key(glider: str) -> str:
    return _key(glider, "cmd")


def event_key(glider: str) -> str:
    return _key(glider, "event")


def config_key(glider: str) -> str:
    return _key(glider, "config")


def alive_key(glider: str) -> str:
    return _key(glider, "alive")


ALL_TELEMETRY = "glider/*/telemetry"
ALL_EVENTS = "glider/*/event"
ALL_CMDS = "glider/*/cmd"
ALL_CONFIG = "glider/*/config"
ALL_ALIVE = "glider/*/alive"


def glider_of_key(key: str) -> str:
    """The ``<id>`` of a ``glider/<id>/...`` key; ``ValueError`` if the key is not one of ours."""
    parts = str(key).split("/")
    if len(parts) != 3 or parts[0] != "glider" or not is_glider_id(parts[1]):
        raise ValueError(f"not a glider key: {key!r}")
    return parts[1]


def rerun_path(glider: str, signal: str) -> str:
    """Rerun entity path of one signal (Rerun paths start with '/', Zenoh keys do not)."""
    return f"/glider/{glider}/{signal}"


class _Msg(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# --- alarms -------------------------------------------------------------------------------------------------
# Raised by the party that knows: the vehicle for control, the operator service for presence (docs/operations.md).
VEHICLE_ALARMS = ("solver_hold", "input_saturated", "heading_error", "depth_limit", "estimator_reset",
                  "link_degraded")
SERVICE_ALARMS = ("stale", "lost")
AlarmId = Literal["solver_hold", "input_saturated", "heading_error", "depth_limit", "estimator_reset",
                  "link_degraded", "stale", "lost"]
AlarmLevel = Literal["info", "warning", "critical"]
ALARM_LEVELS: dict[str, AlarmLevel] = {"solver_hold": "warning", "input_saturated": "warning",
                                       "heading_error": "warning", "depth_limit": "critical",
                                       "estimator_reset": "warning", "link_degraded": "critical",
                                       "stale": "warning", "lost": "critical"}
Seconds = Annotated[float, Field(gt=0.0, le=3600.0, allow_inf_nan=False)]


class AlarmThresholds(_Msg):
    """When each alarm is raised; every alarm clears as soon as its cause ends. Per glider, set by command."""

    solver_hold_steps: Annotated[int, Field(ge=1, le=36000)] = Field(
        10, description="solver_hold: the MPC held its last command this many steps in a row")
    saturated_s: Seconds = Field(30.0, description="input_saturated: |y_G| at its limit for this long, s")
    heading_error_deg: Annotated[float, Field(gt=0.0, le=180.0, allow_inf_nan=False)] = Field(
        10.0, description="heading_error: |yaw - reference| beyond this in auto mode ...")
    heading_error_s: Seconds = Field(60.0, description="... for this long, s")
    estimator_reset_s: Seconds = Field(
        30.0, description="estimator_reset: raised at an automatic reset of θ̂, cleared this long after it, s")
    stale_s: Seconds = Field(5.0, description="stale (the service): no telemetry for this long, s")


# --- telemetry ------------------------------------------------------------------------------------------------
class Estimate(_Msg):
    """The online estimator's state, Eqs. (25)-(28): theta = [-A, B] published as a[] and b[]."""

    order: Annotated[int, Field(ge=1, le=10)]
    a: list[Finite] = Field(description="a_1..a_n of Eq. (23)")
    b: list[Finite] = Field(description="b_1..b_n of Eq. (23)")
    pred_yaw_rad: Finite | None = Field(None, description="one-step prediction of Eq. (26)")
    err_rad: Finite | None = Field(None, description="prediction error y(k) - y_hat(k)")
    cov_trace: Finite | None = Field(None, description="trace of P(k), Eq. (28)")


class MpcInfo(_Msg):
    """The QP of Eqs. (41)-(42) at this step."""

    status: Literal["solved", "held", "off"]
    solve_us: Finite | None = None
    iters: NonNegativeInt | None = None
    cost: Finite | None = None
    horizon_u_m: list[Finite] = Field(default_factory=list, description="z_k = u(k..k+p-1)")
    horizon_yaw_rad: list[Finite] = Field(default_factory=list, description="predicted y(k+1..k+p), Eq. (29)")


class Counters(_Msg):
    """Running counts since the vehicle started; bad input is counted, never fatal."""

    cmds_ok: NonNegativeInt = 0
    cmds_rejected: NonNegativeInt = Field(default=0, description="refused with an ack (ok: false)")
    cmds_dropped: NonNegativeInt = Field(default=0, description="dropped unread: the command queue was full")
    deadline_misses: NonNegativeInt = 0
    solver_holds: NonNegativeInt = 0
    samples_skipped: NonNegativeInt = 0
    estimate_resets: NonNegativeInt = Field(default=0, description="automatic resets of a non-finite θ̂ to θ(0)")


class Link(_Msg):
    """The serial link of a hardware bridge (docs/bridge.md): counts since the bridge started, and the timings
    of this step. ``null`` in telemetry of a source without a link."""

    connected: bool = Field(description="the port is open")
    sentences: NonNegativeInt = Field(description="valid sentences received")
    bad_checksums: NonNegativeInt = 0
    garbage: NonNegativeInt = Field(default=0, description="noise, truncated, over-long or malformed lines")
    unknown: NonNegativeInt = Field(default=0, description="well-formed sentences of another type, ignored")
    timeouts: NonNegativeInt = Field(default=0, description="commands neither acked nor refused in time")
    naks: NonNegativeInt = 0
    unsent: NonNegativeInt = Field(default=0, description="sentences not written: no port, or a write timeout")
    reconnects: NonNegativeInt = 0
    stale_holds: NonNegativeInt = Field(default=0, description="times the autopilot went on hold: stale data")
    board_t_s: Finite | None = Field(None, description="the board's clock at the measurement of this step, s")
    age_s: Finite | None = Field(None, description="age of that measurement by the board's clock, s")
    rtt_s: Finite | None = Field(None, description="round trip of the last acknowledged command, s")


NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]


class SettingCost(_Msg):
    """The measured cost of the weights in force, since they took effect (the vehicle's own figures).

    A setting begins when ``w1``/``w2`` change (and when the vehicle starts); the figures restart then.
    """

    since_t_s: Finite = Field(default=0.0, description="t_s of the first step under these weights, s")
    energy_j: NonNegative = Field(default=0.0, description="work moving the inner mass since then, Eq. (44), J")
    energy_60s_j: NonNegative = Field(
        default=0.0, description="the same over the last 60 s (or since the setting began, if later), J")
    rms_err_rad: Finite | None = Field(default=None, description="RMS of wrap(yaw - ref) since then, rad")
    limit_s: NonNegative = Field(default=0.0, description="time at |u| = u_max or |du| = du_max since then, s")


class Telemetry(_Msg):
    """One record per control step on ``glider/<id>/telemetry``; fields a source cannot know are null."""

    glider: GliderId
    source: Source
    seq: NonNegativeInt
    t_s: Finite = Field(description="time since the vehicle started, s")
    wall_time: Finite = Field(description="UNIX time of the record, s")
    dive: str | None = None
    yaw_rad: Annotated[float, Field(ge=-math.pi, le=math.pi)]
    roll_rad: Finite | None
    pitch_rad: Finite | None
    depth_m: Finite | None
    x_m: Finite | None = None
    y_m: Finite | None = None
    speed_m_s: Finite | None = None
    buoyancy_n: Finite | None = None
    ref_yaw_rad: Annotated[float, Field(ge=-math.pi, le=math.pi)]
    u_m: Annotated[float, Field(ge=-U_MAX_M, le=U_MAX_M, description="commanded y_G, m")]
    mode: Mode
    w1: Weight
    w2: Weight
    estimate: Estimate
    mpc: MpcInfo
    counters: Counters = Field(default_factory=Counters)
    alarms: list[AlarmId] = Field(default_factory=list, description="the vehicle's alarms active at this step")
    link: Link | None = None
    cost: SettingCost = Field(default_factory=SettingCost)


# --- commands (glider/<id>/cmd) -------------------------------------------------------------------------------
MAX_COMMAND_BYTES = 4096


class _Cmd(_Msg):
    """Commands are strict: ``"1"`` is not a number and ``"yes"`` is not a boolean (ints are fine for floats)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    id: CmdId
    glider: GliderId | None = Field(None, description="the addressee; if given it must be the key's glider")


def _check_weight_pair(w1: float, w2: float) -> None:
    """Refuse w1 = w2 = 0 (the one pair both weight messages forbid beyond each weight's own range)."""
    if w1 == 0.0 and w2 == 0.0:
        raise ValueError("w1 and w2 cannot both be 0: the cost of Eq. (32) would vanish")


class WeightsCmd(_Cmd):
    type: Literal["weights"]
    w1: Weight
    w2: Weight

    @model_validator(mode="after")
    def _not_both_zero(self) -> WeightsCmd:
        _check_weight_pair(self.w1, self.w2)
        return self


class ReferenceCmd(_Cmd):
    type: Literal["reference"]
    yaw_rad: Annotated[float, Field(ge=-2 * math.pi, le=2 * math.pi, allow_inf_nan=False)]


class ControllerCmd(_Cmd):
    type: Literal["controller"]
    enabled: bool


class ManualCmd(_Cmd):
    type: Literal["manual"]
    u_m: Annotated[float, Field(ge=-U_MAX_M, le=U_MAX_M, allow_inf_nan=False)]


class EstimatorCmd(_Cmd):
    type: Literal["estimator"]
    reset: bool = False
    order: Literal[2, 5] | None = None
    forgetting: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] | None = None


class AlarmsCmd(_Cmd):
    """Change some alarm thresholds (the fields given; :class:`AlarmThresholds` has their meaning)."""

    type: Literal["alarms"]
    solver_hold_steps: Annotated[int, Field(ge=1, le=36000)] | None = None
    saturated_s: Seconds | None = None
    heading_error_deg: Annotated[float, Field(gt=0.0, le=180.0, allow_inf_nan=False)] | None = None
    heading_error_s: Seconds | None = None
    estimator_reset_s: Seconds | None = None
    stale_s: Seconds | None = None

    def thresholds(self) -> dict[str, float]:
        """The thresholds this command sets (the fields given)."""
        return {k: v for k, v in self.model_dump(exclude={"type", "id", "glider"}).items() if v is not None}


Command = Annotated[
    WeightsCmd | ReferenceCmd | ControllerCmd | ManualCmd | EstimatorCmd | AlarmsCmd, Field(discriminator="type")
]
CommandType = Literal["weights", "reference", "controller", "manual", "estimator", "alarms"]
COMMAND = TypeAdapter(Command)


class CommandError(ValueError):
    """A command refused before it reaches the autopilot; ``cmd_id`` is its id when one could be read."""

    def __init__(self, reason: str, cmd_id: str | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.cmd_id = cmd_id


def parse_command(raw: bytes, glider: str) -> Command:
    """Read one command put on ``cmd_key(glider)``.

    Raises
    ------
    CommandError
        With a short reason (at most one per payload) for oversized, non-UTF-8, malformed or invalid JSON, an
        unknown ``type``, out-of-range or non-finite values, unknown fields, or another glider's id.
    """
    if len(raw) > MAX_COMMAND_BYTES:
        raise CommandError(f"command of {len(raw)} bytes exceeds {MAX_COMMAND_BYTES}")
    try:
        cmd = COMMAND.validate_json(raw)
    except ValidationError as exc:
        raise CommandError(_reason(exc), _id_of(raw)) from None
    if cmd.glider is not None and cmd.glider != glider:
        raise CommandError(f"command for glider {cmd.glider!r} sent to {glider!r}", cmd.id)
    return cmd


def _id_of(raw: bytes) -> str | None:
    """The ``id`` of a refused command, if the payload is a JSON object with a usable one (for its ack)."""
    try:
        doc = json.loads(raw)
    except (ValueError, RecursionError):  # ValueError includes UnicodeDecodeError; deep nesting recurses
        return None
    cmd_id = doc.get("id") if isinstance(doc, dict) else None
    return cmd_id if isinstance(cmd_id, str) and 0 < len(cmd_id) <= 64 else None


def _reason(exc: ValidationError) -> str:
    """The first validation error as ``field: message`` (the full list can be long and repetitive)."""
    err = exc.errors(include_url=False, include_input=False)[0]
    loc = ".".join(str(p) for p in err["loc"])
    more = f" (+{exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    return f"{loc}: {err['msg']}{more}" if loc else f"{err['msg']}{more}"


# --- events (glider/<id>/event) -------------------------------------------------------------------------------
class Change(_Msg):
    old: object = None
    new: object = None


class AckEvent(_Msg):
    """The answer to one command, put when the command arrives (before it is applied).

    ``ok: true``: accepted; it applies at the control step ``t_s`` (the next step), whose record is the first to
    show it; ``changes`` are old -> new against the vehicle's pending settings. ``ok: false``: refused, ``error``.
    """

    type: Literal["ack"] = "ack"
    glider: GliderId
    t_s: Finite = Field(description="the control step that applies the command (the next one), s")
    wall_time: Finite = Field(description="UNIX time the ack was put, s")
    cmd_id: str | None = Field(description="the command's id, null if it had none readable")
    ok: bool
    error: str | None = None
    changes: dict[str, Change] = Field(default_factory=dict, description="field -> old, new")


class DiveEvent(_Msg):
    type: Literal["dive"] = "dive"
    glider: GliderId
    t_s: Finite
    wall_time: Finite
    phase: Literal["start", "end"]
    dive: str
    source: Source


class NoticeEvent(_Msg):
    """Solver fallbacks, estimator resets or repairs, errors, and a stale measurement holding the autopilot
    (``stale``: on hold, then resumed): something an operator should see."""

    type: Literal["solver", "estimator", "error", "stale"]
    glider: GliderId
    t_s: Finite
    wall_time: Finite
    detail: str


class AlarmEvent(_Msg):
    """An alarm raised (``active: true``) or cleared; each is raised once and cleared once."""

    type: Literal["alarm"] = "alarm"
    glider: GliderId
    t_s: Finite
    wall_time: Finite
    alarm: AlarmId
    level: AlarmLevel
    active: bool
    detail: str


Event = Annotated[AckEvent | DiveEvent | NoticeEvent | AlarmEvent, Field(discriminator="type")]
EVENT = TypeAdapter(Event)


# --- configuration (glider/<id>/config queryable) -------------------------------------------------------------
class EstimatorConfig(_Msg):
    order: Annotated[int, Field(ge=1, le=10)]
    forgetting: Annotated[float, Field(gt=0.0, le=1.0)]
    adapting: bool


class Limits(_Msg):
    u_max_m: Finite = U_MAX_M
    du_max_m: Finite = DU_MAX_M


class MpcStructure(_Msg):
    """The MPC's fixed structure beyond the horizon (``control.autopilot.AutopilotConfig``), for previews."""

    s1_rad: Finite = Field(default=2 * math.pi, description="scale factor of Eq. (30), rad")
    s2_m: Finite = Field(default=0.01, description="scale factor of Eq. (31), m")
    blocks: list[Annotated[int, Field(ge=1)]] | None = Field(default=None, description="ramp move blocking, steps")
    terminal_weight: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] = 0.0
    backend: Literal["daqp", "osqp"] = "daqp"


class VehicleConfig(_Msg):
    glider: GliderId
    source: Source
    dt_s: Finite
    horizon: Annotated[int, Field(ge=1)]
    mode: Mode
    w1: Weight
    w2: Weight
    ref_yaw_rad: Annotated[float, Field(ge=-math.pi, le=math.pi)]
    manual_u_m: Annotated[float, Field(ge=-U_MAX_M, le=U_MAX_M)]
    estimator: EstimatorConfig
    limits: Limits = Field(default_factory=Limits)
    scenario: str | None = None
    max_depth_m: Finite | None = Field(None, description="a dive ends at this depth, m; the next starts on top")
    alarms: AlarmThresholds = Field(default_factory=AlarmThresholds)
    mpc: MpcStructure | None = Field(None, description="the MPC's structure (null: the paper's, Sec. 4)")


# --- REST bodies (the operator service turns these into Commands) ---------------------------------------------
class _Body(_Msg):
    """REST bodies are strict like commands: ``"off"`` is not a boolean, ``true`` is not a number (ints are fine
    for floats). Cross-field rules are also written into the JSON schema (``json_schema_extra``), so that
    ``/openapi.json`` states every rule the service applies."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class WeightsBody(_Body):
    """Not both weights zero: at least one of them is > 0."""

    model_config = ConfigDict(json_schema_extra={"anyOf": [
        {"properties": {"w1": {"exclusiveMinimum": 0}}}, {"properties": {"w2": {"exclusiveMinimum": 0}}}]})

    w1: Weight = Field(description="output tracking weight of Eq. (30), dimensionless")
    w2: Weight = Field(description="move suppression weight of Eq. (31), dimensionless")

    @model_validator(mode="after")
    def _not_both_zero(self) -> WeightsBody:
        _check_weight_pair(self.w1, self.w2)
        return self


class ReferenceBody(_Body):
    """Exactly one of ``heading_deg`` (compass, [0, 360)) or ``yaw_rad`` ((-pi, pi])."""

    # "Exactly one is a number" (a null counts as absent, as the model reads it).
    model_config = ConfigDict(json_schema_extra={"oneOf": [
        {"required": ["heading_deg"], "properties": {"heading_deg": {"type": "number"}}},
        {"required": ["yaw_rad"], "properties": {"yaw_rad": {"type": "number"}}}]})
    heading_deg: Annotated[float, Field(ge=0.0, lt=360.0, allow_inf_nan=False)] | None = None
    yaw_rad: Annotated[float, Field(gt=-math.pi, le=math.pi, allow_inf_nan=False)] | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> ReferenceBody:
        if (self.heading_deg is None) == (self.yaw_rad is None):
            raise ValueError("give exactly one of heading_deg or yaw_rad")
        return self

    def to_yaw_rad(self) -> float:
        """Yaw psi is the compass heading (z down, clockwise from north), wrapped to (-pi, pi]."""
        if self.yaw_rad is not None:
            return self.yaw_rad
        assert self.heading_deg is not None
        return heading_to_yaw_rad(self.heading_deg)


class ControllerBody(_Body):
    enabled: bool


class ManualBody(_Body):
    u_m: Annotated[float, Field(ge=-U_MAX_M, le=U_MAX_M, allow_inf_nan=False, description="y_G command, m")]


class EstimatorBody(_Body):
    reset: bool = False
    order: Literal[2, 5] | None = None
    forgetting: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] | None = None


# A replay's speed: dive seconds per second (server.records.replay; the panel offers 0.25x-100x).
ReplaySpeed = Annotated[float, Field(ge=0.25, le=1000.0, allow_inf_nan=False, description="dive s per s")]


class ReplayBody(_Body):
    """Play a recorded dive back onto the bus (``from_s < to_s`` when both are given)."""

    speed: ReplaySpeed = 1.0
    from_s: Finite | None = Field(None, description="start at this t_s of the dive, s (default: its first)")
    to_s: Finite | None = Field(None, description="end at this t_s, s (default: the dive's last)")
    loop: bool = Field(False, description="start again at from_s after to_s")
    glider: GliderId | None = Field(None, description="the replay's glider id (default replay-<glider>)")

    @field_validator("to_s")
    @classmethod
    def _after_from(cls, to_s: float | None, info: ValidationInfo) -> float | None:
        from_s = info.data.get("from_s")
        if to_s is not None and from_s is not None and not from_s < to_s:
            raise ValueError(f"to_s must be greater than from_s ({from_s})")
        return to_s


class ReplayPatchBody(_Body):
    """Change a running replay: at least one of ``speed``, ``paused``, ``seek_s``."""

    model_config = ConfigDict(json_schema_extra={"anyOf": [
        {"required": [f], "properties": {f: {"not": {"type": "null"}}}} for f in ("speed", "paused", "seek_s")]})

    speed: ReplaySpeed | None = None
    paused: bool | None = None
    seek_s: Finite | None = Field(None, description="go to this t_s of the dive (within the replay's window), s")

    @model_validator(mode="after")
    def _at_least_one(self) -> ReplayPatchBody:
        if not self.model_dump(exclude_none=True):
            raise ValueError("give at least one of speed, paused, seek_s")
        return self


_ALARM_FIELDS = ("solver_hold_steps", "saturated_s", "heading_error_deg", "heading_error_s", "estimator_reset_s",
                 "stale_s")


def _whole(value: object) -> object:
    """A JSON number that is a whole number (``15.0``) as an int, as JSON Schema's "integer" reads it; a bool or a
    string stays what it is, for the strict int to refuse."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


WholeSteps = Annotated[int, Field(ge=1, le=36000), BeforeValidator(_whole)]


class AlarmsBody(_Body):
    """Some alarm thresholds (at least one); see :class:`AlarmThresholds`."""

    # "At least one is given, not null" (a null counts as absent, as the model reads it).
    model_config = ConfigDict(json_schema_extra={"anyOf": [
        {"required": [f], "properties": {f: {"not": {"type": "null"}}}} for f in _ALARM_FIELDS]})

    solver_hold_steps: WholeSteps | None = None
    saturated_s: Seconds | None = None
    heading_error_deg: Annotated[float, Field(gt=0.0, le=180.0, allow_inf_nan=False)] | None = None
    heading_error_s: Seconds | None = None
    estimator_reset_s: Seconds | None = None
    stale_s: Seconds | None = None

    @model_validator(mode="after")
    def _at_least_one(self) -> AlarmsBody:
        if not self.model_dump(exclude_none=True):
            raise ValueError("give at least one threshold")
        return self


# --- the what-if preview (POST /api/gliders/{id}/preview; nothing is sent to the vehicle) ----------------------
MAX_PREVIEW_CANDIDATES = 100
MAX_PREVIEW_SPAN_S = 600.0
HeadingDeg = Annotated[float, Field(ge=0.0, lt=360.0, allow_inf_nan=False, description="compass heading, deg")]


def heading_to_yaw_rad(heading_deg: float) -> float:
    """Compass heading (deg, [0, 360)) to yaw (rad, (-pi, pi]): the one conversion of REST headings."""
    yaw = math.radians(heading_deg)
    return yaw - 2 * math.pi if yaw > math.pi else yaw


class PreviewCandidate(_Body):
    """One setting; not both weights zero (as :class:`WeightsBody`)."""

    model_config = ConfigDict(json_schema_extra=WeightsBody.model_config["json_schema_extra"])

    w1: Weight
    w2: Weight
    heading_deg: HeadingDeg | None = Field(None, description="this candidate's reference (default: the body's)")

    @model_validator(mode="after")
    def _not_both_zero(self) -> PreviewCandidate:
        _check_weight_pair(self.w1, self.w2)
        return self


class PreviewBody(_Body):
    """1 to 100 candidate settings (a sweep like Table 5 is a list of them), simulated over ``span_s``."""

    candidates: list[PreviewCandidate] = Field(min_length=1, max_length=MAX_PREVIEW_CANDIDATES)
    span_s: Annotated[float, Field(gt=0.0, le=MAX_PREVIEW_SPAN_S, allow_inf_nan=False)] = 120.0
    heading_deg: HeadingDeg | None = Field(None, description="reference of every candidate (default: the current)")
    sixdof: bool = Field(False, description="also on the six-DOF model (simulated gliders only)")

    def settings(self) -> list[tuple[float, float, float | None]]:
        """Every setting as (w1, w2, heading_deg or None), in order."""
        return [(c.w1, c.w2, c.heading_deg if c.heading_deg is not None else self.heading_deg)
                for c in self.candidates]
