"""Typed messages of the key space (see `zenflock.keys`), JSON UTF-8 on the wire.

Frame: local ENU, metres (x east, y north, h up), velocities m/s, heading degrees
clockwise from north, times in seconds of the run's clock (sim or wall, per clock mode).

Every message is a frozen msgspec Struct, declared once below with its units and bounds
(`msgspec.Meta`: ge/le, a description, the unit in `extra` and in the JSON schema). Its
schema name and version ("zenflock.State/1") is the Struct's tag and travels as the
`schema` member, first in the object, next to `stamp_s` and, where the sender is a UAV,
its `uav_id`. `encode(msg) -> bytes` and `decode(payload, expected)` are msgspec's JSON
codec plus the rules the wire has always had:

- float fields take JSON numbers (an int is converted); int fields take integers only
  (3.0 is refused); a bool is never a number; NaN/Infinity tokens and overflowing
  literals (1e999) are refused; encoding refuses non-finite numbers too;
- Literal fields take one of their strings; `X | None` fields may be null or absent and
  are omitted when None; fields with a default may be absent and are always written;
  unknown members are ignored (forward compatibility);
- any failure is a SchemaError whose `field` is the dotted path ("cov_diag[3]",
  "loop.period_max_s", "neighbour_ages_s.7"); failures of the payload as a whole use the
  field "<payload>". msgspec decides what is valid; `zenflock.wire_errors` only words
  its verdict the way zenflock always has, naming the value.

Members are written in declaration order (State and Truth start with the shared kinematic
block, so a State's `role` follows `vh_mps`); a float field given a Python int is written
as that integer (JSON-equal; it decodes as a float).

`encode` validates what it writes by decoding it again (what goes out is exactly what a
receiver accepts). `json_schema(name)` gives the JSON Schema of a wire type (the MCAP
recorder's channel schemas). The scenario files of `zenflock.config` reuse these types
(scripted commands, obstacles) and the same error wording.

Schema versions: SimCommand/2 adds `effective_s`; a SimCommand without it is written as
SimCommand/1, so /1 readers keep working and /1 messages round-trip as /1. A reader that
ignored effective_s would execute the command at the wrong time, hence the new version.
An optional member that a reader may ignore without misreading the rest keeps the version:
State/1's `formation` (issue 16; absent in a single-formation swarm, so its payloads are
byte-identical to before, and a reader without it sees one flat swarm) and Status/1's
`slot_error_m`.
"""

import json
from typing import Annotated, Any, ClassVar, Literal, Union

import msgspec
from msgspec import Meta, Struct

from onboard.core.types import KINEMATIC_FIELDS, KinematicState, Obstacle, Role, kinematic_state
from onboard.core.types import LeaderCommand as CoreLeaderCommand
from zenflock.errors import SchemaError
from zenflock.keys import UAV_ID_MAX, UAV_ID_MIN, uav_id_from_key
from zenflock.params import FormationParams, FormationShape, VerticalParams, WindParams
from zenflock.wire_errors import MISSING, PAYLOAD, find_bad_value, kind_of, schema_error

SEQ_MAX = 2**53  # integers a JSON reader in any language keeps exactly

# ---------------------------------------------------------------------------------------
# Quantities: unit, bounds and a sentence, declared once per kind of field.
# ---------------------------------------------------------------------------------------


def quantity(unit: str, doc: str | None = None, *, ge: float | None = None, le: float | None = None) -> Meta:
    """The msgspec Meta of a physical quantity: inclusive bounds, a sentence, its unit
    (in `extra` for code, in the JSON schema for tools)."""
    return Meta(ge=ge, le=le, description=doc, extra={"unit": unit}, extra_json_schema={"unit": unit})


def from_param(group: type, name: str) -> Any:
    """The type of parameter `name` of a `zenflock.params` group, as declared there
    (float, bounds, unit, sentence): a message carrying a parameter takes its declaration."""
    f = group.__dataclass_fields__[name]
    m = f.metadata
    return Annotated[float, quantity(m["unit"], m["doc"], ge=m.get("lo"), le=m.get("hi"))]


def always(default: Any) -> Any:
    """A default that is still written on the wire (structs omit only None members):
    msgspec's omit_defaults leaves a value alone when its default comes from a factory."""
    if isinstance(default, dict):
        return msgspec.field(default_factory=lambda: dict(default))
    return msgspec.field(default_factory=lambda: default)


UavId = Annotated[int, Meta(ge=UAV_ID_MIN, le=UAV_ID_MAX, description="UAV id = its MAVLink system id")]
Seq = Annotated[int, Meta(ge=0, le=SEQ_MAX, description="sequence number; a reply echoes it")]
Stamp = Annotated[float, quantity("s", "time the message refers to, on the run's clock (sim or wall)")]
Sender = Annotated[str, Meta(description="who sends the command (gcs, script, ...)")]
RunTime = Annotated[float, quantity("s", "run time at which to execute; None = on receipt")]
NonNeg = Annotated[float, Meta(ge=0.0)]
Count = Annotated[int, Meta(ge=0)]
Heading = Annotated[float, quantity("deg", "heading, clockwise from north")]
Airspeed = Annotated[float, quantity("m/s", "airspeed", ge=0.0)]
Variance = Annotated[float, Meta(ge=0.0)]
Cov7 = tuple[Variance, Variance, Variance, Variance, Variance, Variance, Variance]
ObstacleId = Annotated[str, Meta(description="obstacle id (one key chunk: no '/', '*', '$', '#', '?')")]
FormationId = Annotated[str, Meta(pattern=r"^[A-Za-z0-9_-]{1,32}$",
                                  description="formation id (onboard.core.formations: [A-Za-z0-9_-]{1,32})")]
EastM = Annotated[float, quantity("m", "east position of the centre", ge=-1e7, le=1e7)]
NorthM = Annotated[float, quantity("m", "north position of the centre", ge=-1e7, le=1e7)]
EastMps = Annotated[float, quantity("m/s", "velocity towards east", ge=-500.0, le=500.0)]
NorthMps = Annotated[float, quantity("m/s", "velocity towards north", ge=-500.0, le=500.0)]
RadiusM = Annotated[float, quantity("m", "cylinder radius", ge=0.1, le=10000.0)]
BaseM = Annotated[float, quantity("m", "altitude of the cylinder's bottom", ge=-500.0, le=30000.0)]
HeightM = Annotated[float, quantity("m", "cylinder height", ge=0.1, le=30000.0)]
# Quantities a command sets as parameters take the parameter's declaration (zenflock.params).
Gamma0 = from_param(VerticalParams, "gamma0")  # 1/s^2
Gamma1 = from_param(VerticalParams, "gamma1")  # 1/s
KH = from_param(VerticalParams, "k_h")  # m^4/s^2
SpacingM = from_param(FormationParams, "spacing_m")  # m
WindEastMps = from_param(WindParams, "east_mps")
WindNorthMps = from_param(WindParams, "north_mps")
WindUpMps = from_param(WindParams, "up_mps")
GustSigmaMps = from_param(WindParams, "gust_sigma_mps")

Health = Literal["ok", "degraded", "failed"]
SwarmAction = Literal["hold", "rtl", "resume", "split", "merge"]
SimAction = Literal["add_obstacle", "remove_obstacle", "list_obstacles", "set_wind", "inject_fault", "clear_fault"]
FaultKind = Literal["gps_loss", "baro_bias", "autopilot_link_loss", "network_loss", "agent_freeze", "kill"]
LeaderRule = Literal["scenario", "lowest_live_id", "command"]


class Value(Struct, frozen=True, omit_defaults=True):
    """Base of the value types inside messages (no `schema` member of their own)."""


class Message(Struct, frozen=True, omit_defaults=True, tag_field="schema"):
    """Base of every wire message; `SCHEMA` (= the Struct's tag) is "<type>/<version>"."""

    SCHEMA: ClassVar[str]


# ---------------------------------------------------------------------------------------
# Messages.
# ---------------------------------------------------------------------------------------


class Kinematic(Message):
    """The kinematic block of every UAV state on the wire: the fields of the core's
    `KinematicState` (position m ENU, velocity m/s, stamp s), declared here once."""

    uav_id: UavId
    stamp_s: Stamp
    x_m: Annotated[float, quantity("m", "east position")]
    y_m: Annotated[float, quantity("m", "north position")]
    h_m: Annotated[float, quantity("m", "altitude (ENU up)")]
    vx_mps: Annotated[float, quantity("m/s", "velocity towards east")]
    vy_mps: Annotated[float, quantity("m/s", "velocity towards north")]
    vh_mps: Annotated[float, quantity("m/s", "climb rate")]


class State(Kinematic, tag="zenflock.State/1"):
    """An agent's estimated state (key uav/<id>/state), Kalman-filtered, never truth.

    cov_diag: variances of (x, y, h, vx, vy, vh, baro bias) in m^2, (m/s)^2 and m^2.
    valid=False: the estimate is not to be used (no fix, shutting down).
    seq: publication counter; leader_id: the leader this agent follows (in a swarm of
    several formations: its formation's leader; for a following formation's leader, the
    lead formation's leader it follows). formation: the id of the agent's formation in a
    swarm of several formations (docs/formations.md); None, and so absent on the wire, in a
    single-formation swarm, whose payloads are those of before formations existed.
    """

    role: Role
    heading_deg: Heading
    airspeed_mps: Airspeed
    valid: bool
    cov_diag: Cov7
    seq: Seq | None = None
    leader_id: UavId | None = None
    formation: FormationId | None = None


class Alive(Message, tag="zenflock.Alive/1"):
    """Presence of agent uav_id. On the wire a liveliness token (key uav/<id>/alive)
    without payload: build one with `Alive.from_key`; encoding it is allowed for logs."""

    uav_id: UavId
    stamp_s: Stamp = always(0.0)

    @classmethod
    def from_key(cls, key: str, stamp_s: float = 0.0) -> "Alive":
        """The Alive of the agent whose token key this is."""
        return cls(uav_id=uav_id_from_key(key), stamp_s=stamp_s)


class LoopStats(Value):
    """Control-loop timing over the last reporting window (s)."""

    rate_hz: Annotated[float, quantity("Hz", "achieved loop rate", ge=0.0)] = always(0.0)
    period_mean_s: Annotated[float, quantity("s", ge=0.0)] = always(0.0)
    period_max_s: Annotated[float, quantity("s", ge=0.0)] = always(0.0)
    compute_mean_s: Annotated[float, quantity("s", "time from inputs to setpoint sent", ge=0.0)] = always(0.0)
    compute_max_s: Annotated[float, quantity("s", ge=0.0)] = always(0.0)
    overruns: Annotated[int, Meta(ge=0, description="ticks whose computation exceeded the period")] = always(0)
    ticks: Annotated[int, Meta(ge=0, description="loop iterations since start")] = always(0)


class LinkFlags(Value):
    """True while the link is up."""

    autopilot: Annotated[bool, Meta(description="MAVLink to the bridge / autopilot")]
    ground: Annotated[bool, Meta(description="commands from the ground station seen recently")]
    leader_path: Annotated[bool, Meta(description="the graph still links this agent to the leader")]
    mesh: Annotated[bool, Meta(description="at least one neighbour's state is fresh")] = always(True)


class Status(Message, tag="zenflock.Status/1"):
    """Answer of the uav/<id>/status queryable: health, timing, neighbours, counters.

    neighbour_ages_s: age (s) of each neighbour's latest state, keyed by UAV id, against the
    common time base (sim clock in lockstep; in realtime the peer's stamp corrected by
    clock_offsets_s). clock_offsets_s: realtime estimate of this agent's clock minus each
    peer's (s). neighbour_age_errors_s: realtime, reported age minus the age on the host's
    unskewed clock (from the sender's Zenoh HLC stamp), when known (issue 4, item 5).
    dropped / rejected: input messages dropped (queue full, stale...) or rejected
    (schema, signing, out of range...) since start, by reason. slot_error_m: the agent's
    horizontal distance (m) from its slot in its leader's frame at its last control step
    (the controller's diagnostics), None for a lead leader or when unknown (and absent).
    """

    uav_id: UavId
    stamp_s: Stamp
    role: Role
    health: Health
    loop: LoopStats
    links: LinkFlags
    neighbour_ages_s: dict[int, NonNeg] = always({})
    dropped: dict[str, Count] = always({})
    rejected: dict[str, Count] = always({})
    leader_id: UavId | None = None
    mode: Annotated[str, Meta(description="formation, hold, rtl, loiter, last_command...")] = always("formation")
    notes: Annotated[tuple[str, ...], Meta(description="human-readable reasons for a degraded health")] = always(())
    clock_offsets_s: dict[int, float] = always({})
    neighbour_age_errors_s: dict[int, float] = always({})
    slot_error_m: Annotated[float, quantity("m", "distance from the own slot, leader frame", ge=0.0)] | None = None


class LeaderCommand(Message, tag="zenflock.LeaderCommand/1"):
    """GCS -> leader (cmd/leader): each target optional, unset ones keep their value.

    waypoint: (x_m, y_m) to fly to, overriding heading while set.
    """

    seq: Seq
    stamp_s: Stamp
    sender: Sender
    altitude_m: Annotated[float, quantity("m", "target altitude (ENU h)")] | None = None
    heading_deg: Annotated[float, quantity("deg", "course to hold, clockwise from north", ge=-360.0, le=360.0)] | None = None
    airspeed_mps: Airspeed | None = None
    waypoint: Annotated[tuple[float, float], quantity("m", "(x_m, y_m) to fly to")] | None = None
    effective_s: RunTime | None = None

    def applied_to(self, previous: CoreLeaderCommand) -> CoreLeaderCommand:
        """The core command after this one: unset targets keep the previous values."""
        return CoreLeaderCommand(
            altitude_m=previous.altitude_m if self.altitude_m is None else self.altitude_m,
            heading_deg=previous.heading_deg if self.heading_deg is None else self.heading_deg % 360.0,
            airspeed_mps=previous.airspeed_mps if self.airspeed_mps is None else self.airspeed_mps,
            waypoint=previous.waypoint if self.waypoint is None else self.waypoint,
        )


class Gains(Value):
    """Consensus/APF gains (Eqs. 9, 21) as `zenflock.params.VerticalParams` declares them
    (gamma0 1/s^2, gamma1 1/s, k_h m^4/s^2); unset ones are left unchanged."""

    gamma0: Gamma0 | None = None  # 1/s^2
    gamma1: Gamma1 | None = None  # 1/s
    k_h: KH | None = None  # m^4/s^2


class FormationCommand(Message, tag="zenflock.FormationCommand/1"):
    """GCS -> all agents (cmd/formation): shape, spacing (m), gains, altitude offsets
    d_i (m, keyed by UAV id)."""

    seq: Seq
    stamp_s: Stamp
    sender: Sender
    shape: FormationShape
    spacing_m: SpacingM
    gains: Gains | None = None
    altitude_offsets_m: Annotated[dict[int, float], quantity("m", "desired offset d_i from the leader")] | None = None
    effective_s: RunTime | None = None


class SwarmCommand(Message, tag="zenflock.SwarmCommand/1"):
    """GCS -> all agents (cmd/swarm): hold (loiter), rtl (return to launch), resume; and
    the formations' structure (issue 16, docs/formations.md): split (`members` of
    `formation` leave it and form `new_formation`, led by `leader` or the lowest of them)
    and merge (`formation` joins `into`). The split/merge arguments are optional members:
    a reader that does not know them refuses the unknown action, it misreads nothing."""

    seq: Seq
    stamp_s: Stamp
    sender: Sender
    action: SwarmAction
    effective_s: RunTime | None = None
    formation: FormationId | None = None
    members: Annotated[tuple[UavId, ...], Meta(min_length=1, max_length=254)] | None = None
    new_formation: FormationId | None = None
    leader: UavId | None = None
    into: FormationId | None = None

    _NEEDS: ClassVar[dict[str, tuple[str, ...]]] = {
        "split": ("formation", "members", "new_formation"), "merge": ("formation", "into"),
    }
    _ARGS: ClassVar[tuple[str, ...]] = ("formation", "members", "new_formation", "leader", "into")

    def _check(self) -> None:
        need = self._NEEDS.get(self.action, ())
        for name in need:
            if getattr(self, name) is None:
                raise SchemaError(name, f"required by action {self.action!r}", schema=schema_of(self))
        allowed = {"split": {"formation", "members", "new_formation", "leader"}, "merge": {"formation", "into"}}
        for name in self._ARGS:
            if getattr(self, name) is not None and name not in allowed.get(self.action, set()):
                raise SchemaError(name, f"not an argument of action {self.action!r}", schema=schema_of(self))


class CommandReply(Message, tag="zenflock.CommandReply/1"):
    """An agent's reply to a command: echoes seq; duplicate=True when seq was seen."""

    seq: Seq
    stamp_s: Stamp
    uav_id: UavId
    accepted: bool
    reason: str
    duplicate: bool = always(False)


class ObstacleSpec(Value):
    """A cylinder to create: centre (x_m, y_m) at a reference time (the command's time on
    sim/cmd, t = 0 in a scenario file) moving at (vx_mps, vy_mps), occupying altitudes
    [base_m, base_m + height_m]. Radius and height: zenflock's defaults (15 m, 60 m)."""

    oid: ObstacleId
    x_m: EastM
    y_m: NorthM
    vx_mps: EastMps = always(0.0)
    vy_mps: NorthMps = always(0.0)
    radius_m: RadiusM = always(15.0)
    base_m: BaseM = always(0.0)
    height_m: HeightM = always(60.0)

    def to_obstacle(self, stamp_s: float = 0.0) -> Obstacle:
        """The core Obstacle, its centre at (x_m, y_m) at stamp_s."""
        return Obstacle(oid=self.oid, x_m=self.x_m, y_m=self.y_m, radius_m=self.radius_m,
                        base_m=self.base_m, height_m=self.height_m, vx_mps=self.vx_mps,
                        vy_mps=self.vy_mps, stamp_s=stamp_s)

    @classmethod
    def from_obstacle(cls, ob: Obstacle) -> "ObstacleSpec":
        """The spec of a core Obstacle, its centre as of the obstacle's stamp_s."""
        return cls(oid=ob.oid, x_m=ob.x_m, y_m=ob.y_m, vx_mps=ob.vx_mps, vy_mps=ob.vy_mps,
                   radius_m=ob.radius_m, base_m=ob.base_m, height_m=ob.height_m)


class WindSpec(Value):
    """Constant wind towards east/north/up plus gust sigma, as `zenflock.params.WindParams`
    declares them (m/s)."""

    east_mps: WindEastMps = always(0.0)
    north_mps: WindNorthMps = always(0.0)
    up_mps: WindUpMps = always(0.0)
    gust_sigma_mps: GustSigmaMps = always(0.0)


class FaultSpec(Value):
    """A fault on UAV uav_id; duration_s None = until cleared; magnitude per kind
    (baro_bias: m)."""

    uav_id: UavId
    kind: FaultKind
    duration_s: Annotated[float, quantity("s", "None = until cleared", ge=0.0)] | None = None
    magnitude: float | None = None


class _SimCommand1(Message, tag="zenflock.SimCommand/1"):
    """SimCommand/1: a SimCommand without effective_s (see SimCommand)."""

    seq: Seq
    stamp_s: Stamp
    sender: Sender
    action: SimAction
    obstacle: ObstacleSpec | None = None
    oid: ObstacleId | None = None
    wind: WindSpec | None = None
    fault: FaultSpec | None = None

    _NEEDS: ClassVar[dict[str, str]] = {
        "add_obstacle": "obstacle", "remove_obstacle": "oid",
        "set_wind": "wind", "inject_fault": "fault",
    }

    def _check(self) -> None:
        need = self._NEEDS.get(self.action)
        if need is not None and getattr(self, need) is None:
            raise SchemaError(need, f"required by action {self.action!r}", schema=schema_of(self))


class SimCommand(_SimCommand1, tag="zenflock.SimCommand/2"):
    """GCS -> bridge (sim/cmd). Arguments by action: add_obstacle: obstacle;
    remove_obstacle: oid; list_obstacles: none; set_wind: wind; inject_fault: fault;
    clear_fault: fault (None clears every fault).

    effective_s (schema /2): run time (s) at which the bridge applies the command; None =
    on receipt, and the message is written as SimCommand/1."""

    effective_s: RunTime | None = None


class SimReply(Message, tag="zenflock.SimReply/1"):
    """The bridge's reply to a SimCommand; obstacles answers list_obstacles."""

    seq: Seq
    stamp_s: Stamp
    accepted: bool
    reason: str
    obstacles: tuple[ObstacleSpec, ...] | None = None


class Truth(Kinematic, tag="zenflock.Truth/1"):
    """Ground truth of a UAV (sim/truth/<id>), for evaluation only."""

    heading_deg: Heading
    airspeed_mps: Airspeed
    flight_path_deg: Annotated[float, quantity("deg", "climb angle, positive up", ge=-90.0, le=90.0)]


class ObstacleMsg(Message, tag="zenflock.Obstacle/1"):
    """A sensed cylindrical obstacle (sim/obstacle/<oid>): the core `Obstacle` on the
    wire, centre at stamp_s (the obstacle quantities of ObstacleSpec)."""

    oid: ObstacleId
    stamp_s: Stamp
    x_m: EastM
    y_m: NorthM
    vx_mps: EastMps
    vy_mps: NorthMps
    radius_m: RadiusM
    base_m: BaseM
    height_m: HeightM


class ClockPong(Message, tag="zenflock.ClockPong/1"):
    """Reply of uav/<id>/clock to a two-way time probe: the probe's send time t1_s (the
    asker's clock) echoed and the replier's clock t2_s = stamp_s when it answered (s)."""

    uav_id: UavId
    stamp_s: Stamp
    t1_s: Annotated[float, quantity("s", "the probe's send time, on the asker's clock")]


class ClockTick(Message, tag="zenflock.ClockTick/1"):
    """Lockstep tick k (sim/clock): the control period [stamp_s, stamp_s + dt_s].

    obstacles: how many obstacle samples the bridge published for this tick on
    sim/obstacle/* (every live obstacle, each stamped stamp_s), so that an agent knows
    when it has the tick's obstacles: the samples come on another subscription, which
    zenoh hands over on another thread than this one, so their arrival order is not the
    publication order. None (a sender that does not count): take what has come."""

    tick: Seq
    stamp_s: Stamp
    dt_s: Annotated[float, quantity("s", "control period", ge=0.0)]
    obstacles: Count | None = None


class LeaderAnnouncement(Message, tag="zenflock.LeaderAnnouncement/1"):
    """Who leads, by which rule (scenario, lowest_live_id after a loss, command); epoch
    grows with every change so late announcements lose. uav_id: the announcer."""

    uav_id: UavId
    stamp_s: Stamp
    leader_id: UavId
    rule: LeaderRule
    epoch: Seq
    previous_leader_id: UavId | None = None


_WIRE_TYPES: tuple[type[Message], ...] = (
    State, Alive, Status, LeaderCommand, FormationCommand, SwarmCommand, CommandReply,
    _SimCommand1, SimCommand, SimReply, Truth, ObstacleMsg, ClockPong, ClockTick, LeaderAnnouncement,
)
_BY_SCHEMA: dict[str, type[Message]] = {}
for _t in _WIRE_TYPES:
    _t.SCHEMA = _t.__struct_config__.tag  # type: ignore[misc]
    _BY_SCHEMA[_t.SCHEMA] = _t
_PUBLIC: dict[str, type[Message]] = {s: SimCommand if t is _SimCommand1 else t for s, t in _BY_SCHEMA.items()}
_SIM1_FIELDS = _SimCommand1.__struct_fields__

_DECODER = msgspec.json.Decoder(Union[_WIRE_TYPES])  # noqa: UP007 (a runtime tuple of types)
_TYPED = {t: msgspec.json.Decoder(t) for t in _WIRE_TYPES}
_ENCODER = msgspec.json.Encoder()


def replace(msg: Any, /, **changes: Any) -> Any:
    """A copy of a message (or value) with `changes` (Structs are not dataclasses:
    `dataclasses.replace` does not take them)."""
    return msgspec.structs.replace(msg, **changes)


def asdict(msg: Any) -> dict[str, Any]:
    """The fields of a message (or value) as a dict, nested values as plain builtins."""
    return msgspec.to_builtins(msgspec.structs.asdict(msg))


def message_types() -> dict[str, type[Message]]:
    """Every schema name on the wire and the class it decodes into."""
    return dict(_PUBLIC)


def _wire_form(msg: Message) -> Message:
    """The struct that goes on the wire: a SimCommand without effective_s is a /1."""
    if type(msg) is SimCommand and msg.effective_s is None:
        return _SimCommand1(**{n: getattr(msg, n) for n in _SIM1_FIELDS})
    return msg


def schema_of(msg: Message) -> str:
    """The `schema` member `msg` is written with ("zenflock.SimCommand/1" for a
    SimCommand without effective_s)."""
    return _wire_form(msg).SCHEMA


def encode(msg: Message) -> bytes:
    """The message as compact UTF-8 JSON, validated first (SchemaError on bad values)."""
    if type(msg) not in _TYPED or type(msg) is _SimCommand1:
        raise SchemaError(PAYLOAD, f"{type(msg).__name__} is not a registered message")
    wire = _wire_form(msg)
    try:
        data = _ENCODER.encode(wire)
    except (TypeError, OverflowError) as e:
        field, reason = find_bad_value(wire, json_types=True) or (PAYLOAD, f"cannot encode: {e}")
        raise SchemaError(field, reason, schema=wire.SCHEMA) from None
    if b"null" in data:  # msgspec writes NaN/inf as null: refuse them by name
        bad = find_bad_value(wire)
        if bad is not None:
            raise SchemaError(*bad, schema=wire.SCHEMA)
    try:
        _TYPED[type(wire)].decode(data)
    except msgspec.ValidationError as e:
        raise schema_error(str(e), msgspec.json.decode(data), type(wire), schema=wire.SCHEMA) from None
    check(msg)
    return data


def decode(payload: bytes | bytearray | memoryview | str, expected: type[Message] | None = None) -> Message:
    """The typed message in a payload, dispatched on its `schema` member.

    With `expected`, any other schema is refused. Raises SchemaError naming the field.
    """
    try:
        msg = _DECODER.decode(payload)
    except msgspec.ValidationError as e:
        raise _decode_error(payload, str(e)) from None
    except msgspec.DecodeError as e:
        raise _malformed(payload, str(e)) from None
    except TypeError:
        raise SchemaError(PAYLOAD, f"expected bytes or str, got {type(payload).__name__}") from None
    cls = type(msg)
    if cls is _SimCommand1:
        msg = SimCommand(**{n: getattr(msg, n) for n in _SIM1_FIELDS})
        cls = SimCommand
    if expected is not None and cls is not expected:
        want = getattr(expected, "SCHEMA", expected.__name__)
        raise SchemaError("schema", f"expected {want!r}, got {schema_of(msg)!r}", schema=schema_of(msg))
    if cls is SimCommand or cls is SwarmCommand:
        msg._check()  # type: ignore[attr-defined]
    return msg


def check(msg: Message) -> None:
    """The rules across fields that types cannot say (a SimCommand's action needs its
    argument), else SchemaError naming the field. `encode` and `decode` apply them."""
    if isinstance(msg, _SimCommand1 | SwarmCommand):
        msg._check()


def json_schema(schema: str | type[Message]) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a wire type, by schema name or class, generated
    from the Struct by msgspec, references inlined: typed properties with their bounds,
    units and descriptions, the required members, the constant `schema` member."""
    cls = _BY_SCHEMA[schema] if isinstance(schema, str) else schema
    doc = msgspec.json.schema(cls)
    defs = doc.get("$defs", {})
    out = _inline(doc, defs)
    out.pop("$defs", None)
    out["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    out["title"] = cls.__name__.lstrip("_").rstrip("1") if cls is _SimCommand1 else cls.__name__
    out["properties"]["schema"] = {"type": "string", "const": cls.SCHEMA}
    return out


def _inline(node: Any, defs: dict[str, Any]) -> Any:
    if isinstance(node, dict):
        ref = node.get("$ref")
        if isinstance(ref, str) and ref.startswith("#/$defs/"):
            return _inline(defs[ref[len("#/$defs/"):]], defs)
        return {k: _inline(v, defs) for k, v in node.items() if k != "$defs"}
    if isinstance(node, list):
        return [_inline(v, defs) for v in node]
    return node


# ---------------------------------------------------------------------------------------
# Errors of payloads msgspec refused, worded by `zenflock.wire_errors`.
# ---------------------------------------------------------------------------------------


def _decode_error(payload: Any, text: str) -> SchemaError:
    """A SchemaError for a payload msgspec parsed but refused."""
    try:
        obj = json.loads(bytes(payload) if not isinstance(payload, str) else payload)
    except (ValueError, RecursionError):
        obj = MISSING
    schema = obj.get("schema") if isinstance(obj, dict) else None
    cls = _BY_SCHEMA.get(schema) if isinstance(schema, str) else None
    return schema_error(text, obj, cls, schema=schema if cls is not None else None)


def _malformed(payload: Any, text: str) -> SchemaError:
    """A SchemaError for a payload msgspec could not parse: not UTF-8, not JSON, or JSON
    with NaN/Infinity tokens or lone surrogates (found and named by Python's parser)."""
    if isinstance(payload, str):
        doc = payload
    else:
        try:
            doc = bytes(payload).decode("utf-8")
        except UnicodeDecodeError as e:
            return SchemaError(PAYLOAD, f"not valid UTF-8 (byte {e.start})")
    try:
        obj = json.loads(doc)
    except json.JSONDecodeError as e:
        return SchemaError(PAYLOAD, f"invalid JSON: {e.msg} at line {e.lineno} column {e.colno}")
    except (ValueError, RecursionError) as e:  # int digit limit, nesting depth
        return SchemaError(PAYLOAD, f"invalid JSON: {e}")
    if not isinstance(obj, dict):
        return SchemaError(PAYLOAD, f"expected a JSON object, got {kind_of(obj)}")
    schema = obj.get("schema", MISSING)
    if schema is MISSING:
        return SchemaError("schema", "missing required field")
    if type(schema) is not str:
        return SchemaError("schema", f"expected a string, got {kind_of(schema)}")
    if schema not in _BY_SCHEMA:
        return SchemaError("schema", f"unknown schema {schema[:60]!r}")
    bad = find_bad_value(obj)
    if bad is not None:
        return SchemaError(*bad, schema=schema)
    return SchemaError(PAYLOAD, f"invalid JSON: {text}", schema=schema)


# ---------------------------------------------------------------------------------------
# Conversions to and from the control core's value types.
# ---------------------------------------------------------------------------------------

ZERO_COV: Cov7 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
assert set(KINEMATIC_FIELDS) <= set(Kinematic.__struct_fields__), "wire and core kinematic blocks drifted"


def to_kinematic(msg: State | Truth) -> KinematicState:
    """The core's KinematicState from a State (or Truth) message."""
    # every received state goes through here: the positional builder (the frozen __init__
    # with keywords costs ~4x; the decoded message's values are already validated)
    return kinematic_state(msg.uav_id, msg.stamp_s, msg.x_m, msg.y_m, msg.h_m, msg.vx_mps, msg.vy_mps,
                           msg.vh_mps, msg.valid if isinstance(msg, State) else True)


def from_kinematic(
    ks: KinematicState,
    *,
    role: Role,
    cov_diag: Cov7 = ZERO_COV,
    heading_deg: float | None = None,
    airspeed_mps: float | None = None,
    seq: int | None = None,
    leader_id: int | None = None,
    valid: bool | None = None,
    formation: str | None = None,
) -> State:
    """A State message from a KinematicState. heading defaults to the course over
    ground, airspeed to the ground speed (the estimator knows no wind), valid to ks.valid."""
    return State(
        uav_id=ks.uav_id, role=role, stamp_s=ks.stamp_s,
        x_m=ks.x_m, y_m=ks.y_m, h_m=ks.h_m, vx_mps=ks.vx_mps, vy_mps=ks.vy_mps, vh_mps=ks.vh_mps,
        heading_deg=ks.heading_deg if heading_deg is None else heading_deg,
        airspeed_mps=ks.ground_speed_mps if airspeed_mps is None else airspeed_mps,
        valid=ks.valid if valid is None else valid, cov_diag=tuple(cov_diag),  # type: ignore[arg-type]
        seq=seq, leader_id=leader_id, formation=formation,
    )


def to_obstacle(msg: ObstacleMsg) -> Obstacle:
    """The core's Obstacle from an ObstacleMsg."""
    return Obstacle(
        oid=msg.oid, x_m=msg.x_m, y_m=msg.y_m, radius_m=msg.radius_m, base_m=msg.base_m,
        height_m=msg.height_m, vx_mps=msg.vx_mps, vy_mps=msg.vy_mps, stamp_s=msg.stamp_s,
    )


def from_obstacle(ob: Obstacle) -> ObstacleMsg:
    """An ObstacleMsg from the core's Obstacle."""
    return ObstacleMsg(
        oid=ob.oid, stamp_s=ob.stamp_s, x_m=ob.x_m, y_m=ob.y_m, vx_mps=ob.vx_mps,
        vy_mps=ob.vy_mps, radius_m=ob.radius_m, base_m=ob.base_m, height_m=ob.height_m,
    )
