"""Scenario files: one typed TOML format, validated on load with errors naming the field.

Frame: local ENU in metres (x east, y north, h up) around the geodetic `[origin]`;
headings in degrees clockwise from north; times in seconds from the start of the run.

A file is a top-level table of run settings, one table per parameter group of
`zenflock.params` (`[vertical]`, `[formation]`, `[guidance]`, `[airframe]`, `[sensors]`,
`[wind]`, `[safety]`), `[origin]` (`zenflock.frames.GeodeticOrigin`), `[leader_command]`,
`[expect]`, and arrays of tables `[[uav]]`, `[[obstacle]]` (`zenflock.messages.ObstacleSpec`
plus `appear_s`), `[[command]]` (the wire commands of `zenflock.messages`, by `kind`),
`[[fault]]`; `edges = [[i, j], ...]` lists the bidirectional communication graph (default:
complete). A swarm of several formations (docs/formations.md, issue 16) declares them as
`[[formations]]` tables and links their leaders with `leader_edges = [["A", "B"], ...]`;
each formation then says its own graph and leader, so top-level `edges` and `role` in
`[[uav]]` are refused.

Each type is declared once, as a dataclass with `param()` metadata (type, unit, lo, hi,
doc) or as a msgspec Struct of the wire schema; the file format is derived from those
declarations (`file_type`: a strict msgspec Struct per type, unknown keys refused with a
suggestion) and msgspec validates a whole file in one pass (`scenario_json_schema()` is
its JSON Schema). Then the cross-field rules: unique UAV ids, exactly one leader, edges
between known UAVs with a spanning tree rooted at the leader, scripted commands inside
the run; with `[[formations]]`: every UAV in exactly one formation, and the formations and
the leaders' graph valid as `onboard.core.formations.FormationSet` (its FormationError
becomes a ConfigError naming the formation's field, e.g. `formations[1].follows`).

Every failure is a ConfigError naming the file and the field, e.g.
    default.toml: 'uav[2].h_m': expected a number, got string 'abc'
    default.toml: 'vertical.gama0': unknown field 'gama0' in [vertical] (did you mean 'gamma0'?)

`python -m zenflock.config FILE|NAME...` checks files and exits 2 on the first bad one.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import json
import sys
import tomllib
import types
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Union

import msgspec

from onboard.core.formations import Formation, FormationError, FormationSet
from onboard.core.graph import FormationGraph
from onboard.core.types import LeaderCommand as CoreLeaderCommand
from onboard.core.types import Role
from zenflock import keys
from zenflock import messages as msgs
from zenflock.errors import ConfigError, SchemaError
from zenflock.frames import GeodeticOrigin
from zenflock.params import (
    AirframeParams,
    DeconflictionParams,
    FormationParams,
    FormationShape,
    GuidanceParams,
    SafetyParams,
    SensorParams,
    VerticalParams,
    WindParams,
    param,
)
from zenflock.wire_errors import find_bad_value, schema_error

ClockMode = Literal["realtime", "lockstep"]
PlantKind = Literal["point-mass", "jsbsim"]
#: the agent's MAVLink profile each plant's autopilot speaks (`onboard.agent --autopilot`)
AUTOPILOT_OF_PLANT = {"point-mass": "stand-in", "jsbsim": "arduplane"}
CommandKind = Literal["leader", "formation", "swarm", "sim"]
SCENARIO_PACKAGE = "zenflock"
SCENARIO_DIR = "scenarios"


def _req(*, unit: str = "", doc: str, lo: float | None = None, hi: float | None = None,
         key: str | None = None) -> Any:
    """A required field with the same metadata as `param()` (and an optional file key)."""
    meta: dict[str, Any] = {"unit": unit, "doc": doc, "lo": lo, "hi": hi, "choices": None}
    if key is not None:
        meta["key"] = key
    return field(metadata=meta)


@dataclass(frozen=True, slots=True)
class UavSpec:
    """One UAV's identity and initial state."""

    id: int = _req(lo=1, hi=254, doc="MAVLink system id, unique")
    x_m: float = _req(unit="m", lo=-1e6, hi=1e6, doc="initial east position")
    y_m: float = _req(unit="m", lo=-1e6, hi=1e6, doc="initial north position")
    h_m: float = _req(unit="m", lo=-500.0, hi=30000.0, doc="initial altitude (ENU h)")
    role: Role = param("follower", choices=("leader", "follower"),  # noqa: RUF009 (param is a field specifier)
                       doc="exactly one leader per scenario; refused with [[formations]], where it is derived: "
                           "'leader' for every formation's leader")
    heading_deg: float = param(0.0, unit="deg", lo=0.0, hi=360.0, doc="initial heading, clockwise from north")
    airspeed_mps: float = param(56.0, unit="m/s", lo=0.0, hi=300.0, doc="initial airspeed")
    plant: PlantKind | None = param(None, choices=("point-mass", "jsbsim"), doc="this UAV's plant (default: the scenario's `plant`)")  # noqa: RUF009 (param is a field specifier)
    aircraft: str | None = param(None, doc="this UAV's JSBSim aircraft (default: the scenario's `aircraft`)")


_FORMATION_PARAM = {f.name: f.metadata for f in dataclasses.fields(FormationParams)}  # bounds declared once


@dataclass(frozen=True, slots=True)
class FormationDecl:
    """One `[[formations]]` table: a leader-follower formation of a multi-formation swarm
    and, when it follows another formation, its leader's place in that group
    (docs/formations.md; `onboard.core.formations.Formation` is the validated value).

    Frame of slot_m: the lead leader's (along_m, right_m), along < 0 = behind, right > 0 =
    right of its track. Resolved on load: an unset shape, spacing_m or altitude_offsets_m
    takes the `[formation]` table's (its offsets of this formation's followers), unset edges
    the complete graph among the members; edges normalised (i < j, sorted).
    """

    id: str = _req(doc="formation id, [A-Za-z0-9_-]{1,32}, unique in the scenario")
    members: tuple[int, ...] = _req(lo=1, hi=254, doc="UAV ids of the formation, its leader included; "
                                    "every [[uav]] is a member of exactly one formation")
    leader: int = _req(lo=1, hi=254, doc="the member that leads the formation (role 'leader')")
    shape: FormationShape | None = param(None, choices=_FORMATION_PARAM["shape"]["choices"],  # noqa: RUF009 (param is a field specifier)
                                         doc="'triangle' (3 members) or 'v' (default: [formation].shape)")
    spacing_m: float | None = param(None, unit="m", lo=_FORMATION_PARAM["spacing_m"]["lo"],
                                    hi=_FORMATION_PARAM["spacing_m"]["hi"],
                                    doc="triangle side / V arm spacing (default: [formation].spacing_m)")
    altitude_offsets_m: dict[int, float] | None = param(  # noqa: RUF009 (param is a field specifier)
        None, unit="m", doc="desired altitude offset d_i of follower i from this formation's leader, keyed by "
                            "UAV id (default: the [formation] table's, for this formation's followers)")
    edges: tuple[tuple[int, int], ...] | None = param(
        None, lo=1, hi=254, doc="the followers' graph (leader's links included): bidirectional links [i, j] "
                                "among the members; normalised; default complete")
    follows: str | None = param(None, doc="id of the lead formation whose leader this formation's leader "
                                          "follows (unset: a lead formation, flying its own command)")
    slot_m: tuple[float, float] = param((0.0, 0.0), unit="m", lo=-1e4, hi=1e4,
                                        doc="[along_m, right_m] of this formation's leader in the lead leader's "
                                            "frame (a following formation; [0, 40] = 40 m to its right)")
    altitude_offset_m: float = param(0.0, unit="m", lo=-1e4, hi=1e4,
                                     doc="D_F: this formation's leader's altitude offset from the lead leader "
                                         "(a following formation)")

    def to_core(self) -> Formation:
        """The validated core Formation (FormationError when it cannot fly)."""
        dflt = FormationParams()  # what a resolved declaration has filled in already
        return Formation(self.id, self.members, self.leader, self.edges, shape=self.shape or dflt.shape,
                         spacing_m=dflt.spacing_m if self.spacing_m is None else self.spacing_m,
                         altitude_offsets=self.altitude_offsets_m or {}, follows=self.follows,
                         slot_m=self.slot_m, altitude_offset_m=self.altitude_offset_m)


@dataclass(frozen=True, slots=True)
class LeaderCommandSpec:
    """The leader's initial command; unset targets take the leader's initial state.

    Reads like the core `LeaderCommand` (altitude_m, heading_deg, airspeed_mps, waypoint);
    `to_core()` gives one.
    """

    altitude_m: float | None = param(None, unit="m", lo=-500.0, hi=30000.0, doc="target altitude")
    heading_deg: float | None = param(None, unit="deg", lo=0.0, hi=360.0, doc="course to hold")
    airspeed_mps: float | None = param(None, unit="m/s", lo=0.0, hi=300.0, doc="target airspeed")
    waypoints: tuple[tuple[float, float], ...] = param((), unit="m", doc="[x_m, y_m] points flown in order (override heading)")

    @property
    def waypoint(self) -> tuple[float, float] | None:
        """The first waypoint, if any (what the core command flies to)."""
        return self.waypoints[0] if self.waypoints else None

    def to_core(self) -> CoreLeaderCommand:
        assert self.altitude_m is not None and self.heading_deg is not None and self.airspeed_mps is not None
        return CoreLeaderCommand(altitude_m=self.altitude_m, heading_deg=self.heading_deg,
                                 airspeed_mps=self.airspeed_mps, waypoint=self.waypoint)


class ScenarioObstacle(msgs.ObstacleSpec, frozen=True):
    """An `[[obstacle]]`: the wire's ObstacleSpec (centre at t = 0) sensed from appear_s on."""

    appear_s: Annotated[float, msgs.quantity("s", "the obstacle exists (is sensed) from this time on",
                                             ge=0.0, le=1e6)] = msgs.always(0.0)


FaultKind = Literal["agent_lost"]


@dataclass(frozen=True, slots=True)
class FaultSpec:
    """A fault of the run at at_s: ``agent_lost`` = UAV `uav`'s onboard agent dies for
    good (SIGKILL, not restarted: a crashed companion computer). Its airframe flies on
    under the autopilot's lost-link behaviour. `zenflock up` kills the agent process when
    the simulation clock reaches at_s; the in-process harness stops stepping that agent
    at the tick of at_s and tells the others it is lost (the liveliness loss)."""

    kind: FaultKind = _req(doc="'agent_lost'")  # noqa: RUF009 (a field specifier)
    uav: int = _req(lo=1, hi=254, doc="the UAV whose agent is lost")
    at_s: float = _req(unit="s", lo=0.0, hi=1e6, doc="run time of the fault")


@dataclass(frozen=True, slots=True)
class ScriptedCommand:
    """A command the ground station sends at at_s: `message` is the validated wire message
    (seq 0, stamp_s at_s, sender "script"; the runner re-stamps it). Its fields read
    through: `cmd.altitude_m` is `cmd.message.altitude_m`."""

    at_s: float
    kind: CommandKind
    message: msgs.Message
    #: several formations: the formation a "leader", "swarm" or "formation" command
    #: addresses (sent on formation/<to>/cmd/leader | swarm | formation); None = today's key
    #: (docs/formations.md)
    to: str | None = None

    MESSAGE_TYPES: ClassVar[dict[str, type[msgs.Message]]] = {
        "leader": msgs.LeaderCommand, "formation": msgs.FormationCommand,
        "swarm": msgs.SwarmCommand, "sim": msgs.SimCommand,
    }
    RUNNER_FIELDS: ClassVar[tuple[str, ...]] = ("seq", "stamp_s", "sender")

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name in ("message", "to"):
            raise AttributeError(name)
        return getattr(self.message, name)


@dataclass(frozen=True, slots=True)
class Expectations:
    """Optional pass/fail criteria of a run (None = not judged)."""

    min_separation_m: float | None = param(None, unit="m", lo=0.0, hi=1e6, doc="smallest 3D distance between any two UAVs")
    min_vertical_gap_m: float | None = param(None, unit="m", lo=0.0, hi=1e4, doc="smallest vertical gap while two safe regions overlap horizontally")
    min_obstacle_clearance_m: float | None = param(None, unit="m", lo=-1e4, hi=1e6, doc="smallest horizontal distance to an obstacle's surface while heights overlap")
    max_formation_error_m: float | None = param(None, unit="m", lo=0.0, hi=1e6, doc="largest slot error after safety.settle_time_s")
    max_altitude_error_m: float | None = param(None, unit="m", lo=0.0, hi=1e4, doc="largest altitude consensus error after settling")
    no_contact: bool = param(True, doc="no pair closer than safety.contact_radius_m")
    deterministic: bool | None = param(None, doc="lockstep: the run must be reported deterministic")


@dataclass(frozen=True, slots=True)
class Scenario:
    """A whole run: settings, parameter groups, UAVs, graph, commands, obstacles."""

    name: str = _req(doc="scenario name (default: the file's stem)")
    uavs: tuple[UavSpec, ...] = _req(doc="the UAVs, as [[uav]] tables", key="uav")
    description: str = param("", doc="one paragraph for humans")
    swarm: str = param("demo", doc="swarm id: the <swarm> chunk of every key")
    seed: int = param(1, lo=0, hi=2**63 - 1, doc="seed of every random stream of the run")
    duration_s: float = param(90.0, unit="s", lo=0.1, hi=1e6, doc="length of the run")
    clock: ClockMode = param("lockstep", choices=("realtime", "lockstep"), doc="clock mode (see the brief)")  # noqa: RUF009 (param is a field specifier)
    control_rate_hz: float = param(50.0, unit="Hz", lo=1.0, hi=1000.0, doc="control loop rate = lockstep tick rate")
    state_rate_hz: float = param(20.0, unit="Hz", lo=0.1, hi=1000.0, doc="rate of the state each agent publishes")
    plant: PlantKind = param(  # noqa: RUF009 (param is a field specifier)
        "point-mass", choices=("point-mass", "jsbsim"),
        doc="every UAV's plant: 'point-mass' (the autopilot stand-in taking acceleration setpoints) or "
            "'jsbsim' (a 6-DoF JSBSim airframe behind the ArduPlane-like autopilot)")
    aircraft: str = param("zenflock_uav", doc="JSBSim aircraft of a 'jsbsim' plant: a name shipped with zenflock "
                          "(sim_bridge/aircraft) or the jsbsim wheel, or a folder holding NAME/NAME.xml")
    physics_hz: float = param(150.0, unit="Hz", lo=1.0, hi=10000.0,
                              doc="JSBSim physics rate: an integer multiple of control_rate_hz")
    neighbour_max_age_s: float = param(0.5, unit="s", lo=0.001, hi=60.0, doc="older neighbour states leave the law")
    origin: GeodeticOrigin = field(default_factory=GeodeticOrigin, metadata={"doc": "geodetic origin of the local frame"})
    vertical: VerticalParams = field(default_factory=VerticalParams, metadata={"doc": "vertical consensus + APF"})
    formation: FormationParams = field(default_factory=FormationParams, metadata={"doc": "formation geometry"})
    guidance: GuidanceParams = field(default_factory=GuidanceParams, metadata={"doc": "horizontal guidance"})
    airframe: AirframeParams = field(default_factory=AirframeParams, metadata={"doc": "airframe limits"})
    sensors: SensorParams = field(default_factory=SensorParams, metadata={"doc": "sensor noise and rates"})
    wind: WindParams = field(default_factory=WindParams, metadata={"doc": "wind"})
    safety: SafetyParams = field(default_factory=SafetyParams, metadata={"doc": "safety criteria"})
    deconfliction: DeconflictionParams = field(default_factory=DeconflictionParams, metadata={
        "doc": "deconfliction between groups of formations (docs/formations.md)"})
    edges: tuple[tuple[int, int], ...] | None = param(
        None, lo=1, hi=254, doc="bidirectional links [i, j]; normalised (i < j, sorted); default complete. Refused "
                                "with [[formations]], where it is resolved to the swarm's communication graph "
                                "(every formation's edges and the leaders' graph between their leaders' UAV ids)")
    formations: tuple[FormationDecl, ...] = field(default=(), metadata={
        "doc": "the swarm's formations, as [[formations]] tables (sorted by id); none = one formation "
               "(the [formation] table, edges, the [[uav]] roles)", "key": "formations"})
    leader_edges: tuple[tuple[str, str], ...] = param(
        (), doc="the leaders' graph: bidirectional links [A, B] between formation leaders, by formation id "
                "(Assumption 2); normalised (A < B, sorted); with [[formations]] only")
    leader_command: LeaderCommandSpec = field(default_factory=LeaderCommandSpec, metadata={"doc": "the leader's initial command"})
    obstacles: tuple[ScenarioObstacle, ...] = field(default=(), metadata={"doc": "obstacles, as [[obstacle]] tables", "key": "obstacle"})
    commands: tuple[ScriptedCommand, ...] = field(default=(), metadata={
        "doc": "scripted commands, as [[command]] tables (sorted by at_s)", "key": "command"})
    expect: Expectations = field(default_factory=Expectations, metadata={"doc": "pass/fail criteria"})
    faults: tuple[FaultSpec, ...] = field(default=(), metadata={"doc": "faults of the run, as [[fault]] tables (sorted by at_s)", "key": "fault"})

    @property
    def is_multi_formation(self) -> bool:
        """True when the scenario declares [[formations]] (even a single one)."""
        return bool(self.formations)

    @property
    def leader_id(self) -> int:
        """The leader: with [[formations]], the leader of the first lead formation (ids sorted)."""
        if self.formations:
            return next(f.leader for f in sorted(self.formations, key=lambda f: f.id) if f.follows is None)
        return next(u.id for u in self.uavs if u.role == "leader")

    @property
    def follower_ids(self) -> tuple[int, ...]:
        """Every UAV whose role is 'follower' (with [[formations]]: no formation's leader)."""
        return tuple(sorted(u.id for u in self.uavs if u.role == "follower"))

    def formation_set(self) -> FormationSet:
        """The validated formations of the swarm (`onboard.core.formations.FormationSet`).

        A scenario without [[formations]] is one formation with id MAIN: its leader, `edges`
        and the [formation] table (the leader's own altitude offset, which the law ignores,
        left out). Raises FormationError only for a Scenario that did not come through the
        loader."""
        if self.formations:
            return FormationSet([d.to_core() for d in self.formations], self.leader_edges)
        lead = self.leader_id
        graph = (FormationGraph.complete(self.uav_ids, lead) if self.edges is None
                 else FormationGraph(lead, self.uav_ids, self.edges))
        fp = self.formation
        offsets = {int(u): d for u, d in fp.altitude_offsets_m.items() if int(u) != lead}
        return FormationSet.single(graph, shape=fp.shape, spacing_m=fp.spacing_m, altitude_offsets=offsets)

    def initial_command_of(self, fid: str) -> LeaderCommandSpec:
        """The initial command of lead formation fid's leader: `leader_command` for the first
        lead formation (the one `leader_id` leads; MAIN in a single-formation scenario), for
        any other lead formation its leader's initial altitude, heading and airspeed held.
        FormationError for an unknown or a following formation (its leader flies a slot)."""
        fs = self.formation_set()
        f = fs.get(fid)
        if f.follows is not None:
            raise FormationError(fid, f"follows {f.follows!r}: its leader flies a slot, not a command")
        if f.leader_id == self.leader_id:
            return self.leader_command
        u = self.uav(f.leader_id)
        return LeaderCommandSpec(altitude_m=u.h_m, heading_deg=u.heading_deg, airspeed_mps=u.airspeed_mps)

    @property
    def uav_ids(self) -> tuple[int, ...]:
        return tuple(sorted(u.id for u in self.uavs))

    def plant_of(self, uav_id: int) -> tuple[str, str]:
        """(plant, aircraft) of UAV uav_id: its own `plant` / `aircraft`, else the scenario's."""
        u = self.uav(uav_id)
        return (u.plant or self.plant, u.aircraft or self.aircraft)

    def autopilot_of(self, uav_id: int) -> str:
        """The MAVLink profile of uav_id's autopilot: 'stand-in' (point mass) or 'arduplane' (jsbsim)."""
        return AUTOPILOT_OF_PLANT[self.plant_of(uav_id)[0]]

    def uav(self, uav_id: int) -> UavSpec:
        """The spec of UAV uav_id (KeyError if none)."""
        for u in self.uavs:
            if u.id == uav_id:
                return u
        raise KeyError(uav_id)

    def neighbours(self, uav_id: int) -> tuple[int, ...]:
        """Neighbours of uav_id in `edges`, the swarm's communication graph (sorted)."""
        edges = self.edges or ()
        return tuple(sorted({j for i, j in edges if i == uav_id} | {i for i, j in edges if j == uav_id}))


# ---------------------------------------------------------------------------------------
# The file format, derived from the declarations above and the wire schema's Structs.
# ---------------------------------------------------------------------------------------

_COMMAND_KEY = "command"
_FILE_STRUCTS: dict[type, Any] = {}  # declared type -> its strict file Struct
_BUILDERS: dict[type, Callable[[Any], Any]] = {}  # file Struct -> builder of the declared value
# Hints in params.py too loose for a file format (bare dict / list).
_HINTS: dict[tuple[type, str], Any] = {
    (FormationParams, "altitude_offsets_m"): dict[int, float],
    (SensorParams, "gps_dropouts_s"): list[tuple[float, float]],
}


def _bounded(tp: Any, lo: float | None, hi: float | None) -> Any:
    """`tp` with the inclusive bounds of a `param()` on its numbers (also the elements of
    sequences and the values of mappings)."""
    if lo is None and hi is None:
        return tp
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp in (int, float):
        return Annotated[tp, msgspec.Meta(ge=lo, le=hi)]
    if origin in (Union, types.UnionType):
        return Union[tuple(_bounded(a, lo, hi) for a in args)]  # noqa: UP007
    if origin in (tuple, list):
        return origin[tuple(a if a is Ellipsis else _bounded(a, lo, hi) for a in args)]
    if origin is dict:
        return dict[args[0], _bounded(args[1], lo, hi)]  # type: ignore[valid-type]
    return tp


def file_type(tp: Any) -> Any:
    """The type a scenario file holds for a declared type: every dataclass (with its
    `param()` metadata) and every msgspec Struct becomes a strict Struct of its own (file
    keys, bounds, units, docs; unknown keys refused; absent = the declared default)."""
    if tp in _BUILDERS:
        return tp
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Annotated:
        return Annotated[(file_type(args[0]), *tp.__metadata__)]
    if origin in (Union, types.UnionType):
        return Union[tuple(file_type(a) for a in args)]  # noqa: UP007
    if origin in (tuple, list, dict):
        return origin[tuple(a if a is Ellipsis else file_type(a) for a in args)]
    if isinstance(tp, type) and (dataclasses.is_dataclass(tp) or issubclass(tp, msgspec.Struct)):
        if tp not in _FILE_STRUCTS:
            _FILE_STRUCTS[tp] = _file_struct(tp)
        return _FILE_STRUCTS[tp]
    return tp


def _file_struct(cls: type, *, kind: str | None = None, drop: tuple[str, ...] = (),
                 extra: tuple[tuple[str, str, Any, bool], ...] = (),
                 build: Callable[[dict[str, Any]], Any] | None = None) -> Any:
    """The strict file Struct of a dataclass or Struct `cls` (tagged by `kind` in the
    `[[command]]` union, without the fields `drop`, with the `extra` ones), and the builder
    of the declared value from an instance of it."""
    specs: list[tuple[str, str, Any, bool]] = list(extra)  # attribute, file key, type, required
    if dataclasses.is_dataclass(cls):
        hints = typing.get_type_hints(cls, include_extras=True)
        for f in dataclasses.fields(cls):
            m = f.metadata
            tp = _bounded(_HINTS.get((cls, f.name), hints[f.name]), m.get("lo"), m.get("hi"))
            if m.get("doc"):
                unit = {"unit": m["unit"]} if m.get("unit") else None
                tp = Annotated[tp, msgspec.Meta(description=m["doc"], extra_json_schema=unit)]
            required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            specs.append((f.name, m.get("key", f.name), tp, required))
    else:
        specs += [(f.name, f.encode_name, f.type, f.required) for f in msgspec.structs.fields(cls)
                  if f.name not in drop]
    fields_ = []
    for name, key, tp, required in specs:
        ftp = file_type(tp)
        if required:
            fields_.append((name, ftp, msgspec.field(name=key)))
        else:
            fields_.append((name, Union[ftp, msgspec.UnsetType], msgspec.field(name=key, default=msgspec.UNSET)))  # noqa: UP007
    tagged: dict[str, Any] = {"tag_field": "kind", "tag": kind} if kind else {}
    struct = msgspec.defstruct(f"{cls.__name__}File", fields_, kw_only=True, frozen=True,
                               forbid_unknown_fields=True, module=__name__, **tagged)
    names = tuple(name for name, *_ in specs)
    make = build or (lambda kw: cls(**kw))
    _BUILDERS[struct] = lambda v: make({n: _build(getattr(v, n)) for n in names
                                         if getattr(v, n) is not msgspec.UNSET})
    return struct


def _build(v: Any) -> Any:
    """The declared value of a decoded file value."""
    builder = _BUILDERS.get(type(v))
    if builder is not None:
        return builder(v)
    if isinstance(v, tuple | list):
        return type(v)(_build(x) for x in v)
    if isinstance(v, dict):
        return {k: _build(x) for k, x in v.items()}
    return v


def _command_file_types() -> Any:
    """The `[[command]]` tables, one tagged Struct per `kind`: the wire message's fields
    but the runner's (seq, stamp_s, sender), plus at_s."""
    at_s = ("at_s", "at_s", Annotated[float, msgs.quantity("s", "run time of the command", ge=0.0, le=1e6)], True)
    to = ("to", "to", Annotated[str, msgspec.Meta(
        pattern=r"^[A-Za-z0-9_-]{1,32}$",
        description="several formations: the formation this command addresses (its leader, or its members)")], False)
    out = []
    for kind, cls in ScriptedCommand.MESSAGE_TYPES.items():
        def build(kw: dict[str, Any], kind: str = kind, cls: type = cls) -> ScriptedCommand:
            t = kw.pop("at_s")
            target = kw.pop("to", None)
            return ScriptedCommand(at_s=t, kind=kind, message=cls(seq=0, stamp_s=t, sender="script", **kw),  # type: ignore[arg-type]
                                   to=target)

        extra = (at_s, to) if kind in ("leader", "swarm", "formation") else (at_s,)
        out.append(_file_struct(cls, kind=kind, drop=ScriptedCommand.RUNNER_FIELDS, extra=extra, build=build))
    return Union[tuple(out)]  # noqa: UP007


_HINTS[(Scenario, "commands")] = tuple[_command_file_types(), ...]  # type: ignore[misc]
SCENARIO_FILE = file_type(Scenario)
_SCENARIO_DECODER = msgspec.json.Decoder(SCENARIO_FILE)


def scenario_json_schema() -> dict[str, Any]:
    """The JSON Schema of a scenario file (as parsed TOML), generated from the declarations."""
    return msgspec.json.schema(SCENARIO_FILE)


def _err(field_name: str, reason: str, source: str | None) -> ConfigError:
    return ConfigError(field_name, reason, source=source)


def _json_default(v: Any) -> Any:  # TOML dates and times: strings, refused where a number is due
    return v.isoformat() if hasattr(v, "isoformat") else str(v)


def scenario_from_dict(data: dict[str, Any], *, source: str | None = None, default_name: str | None = None) -> Scenario:
    """A validated Scenario from a parsed TOML document (or `scenario_to_dict`'s output)."""
    if not isinstance(data, dict):
        raise _err("<file>", "expected a table", source)
    data = dict(data)
    if "name" not in data and default_name is not None:
        data["name"] = default_name
    raw_commands = data.get(_COMMAND_KEY)
    for i, item in enumerate(raw_commands if isinstance(raw_commands, list) else ()):
        for name in ScriptedCommand.RUNNER_FIELDS:
            if isinstance(item, dict) and name in item:
                raise _err(f"{_COMMAND_KEY}[{i}].{name}", "is set by the runner, not in the file", source)
    bad = find_bad_value(data)  # TOML has nan and inf; JSON (and msgspec) has not
    if bad is not None:
        raise _err(*bad, source)
    try:
        doc = json.dumps(data, default=_json_default)
    except (TypeError, ValueError) as e:  # a dict built in code, with keys TOML cannot have
        raise _err("<file>", f"not a TOML document: {e}", source) from None
    try:
        parsed = _SCENARIO_DECODER.decode(doc)
    except msgspec.ValidationError as e:
        err = schema_error(str(e), data, SCENARIO_FILE)
        raise _err(err.field, err.reason, source) from None
    if parsed.formations is not msgspec.UNSET and parsed.formations:
        # Only the file value knows what was written, not defaulted: the formations say both.
        if parsed.edges is not msgspec.UNSET:
            raise _err("edges", "refused with [[formations]]: each formation declares its own `edges` and "
                       "`leader_edges` links their leaders", source)
        for i, u in enumerate(parsed.uavs):
            if u.role is not msgspec.UNSET:
                raise _err(f"uav[{i}].role", "refused with [[formations]]: each formation's `leader` says who "
                           "leads (role 'leader'); every other member is a follower", source)
    sc: Scenario = _build(parsed)
    for i, c in enumerate(sc.commands):
        try:
            msgs.check(c.message)
        except SchemaError as e:
            raise _err(f"{_COMMAND_KEY}[{i}].{e.field}", e.reason, source) from None
    sc = dataclasses.replace(sc, commands=tuple(sorted(sc.commands, key=lambda c: c.at_s)))
    return _resolve(sc, source)


def _resolve(sc: Scenario, source: str | None) -> Scenario:
    """Cross-field rules, and the defaults that depend on other fields."""
    try:
        keys.validate_swarm(sc.swarm)
    except SchemaError as e:
        raise _err("swarm", e.reason, source) from None
    if not sc.uavs:
        raise _err("uav", "at least one [[uav]] is required", source)
    first: dict[int, int] = {}
    for i, u in enumerate(sc.uavs):
        if u.id in first:
            raise _err(f"uav[{i}].id", f"duplicate id {u.id} (also uav[{first[u.id]}])", source)
        first[u.id] = i
    ids = set(first)
    if sc.leader_edges and not sc.formations:
        raise _err("leader_edges", "links formation leaders: it needs [[formations]]", source)
    if sc.formations:
        sc = _resolve_formations(sc, ids, source)
    else:
        sc = dataclasses.replace(sc, edges=_resolve_single_graph(sc, ids, source))
    leader = sc.uav(sc.leader_id)

    for uid in sc.formation.altitude_offsets_m:
        if uid not in ids:
            raise _err(f"formation.altitude_offsets_m.{uid}", f"unknown UAV id {uid}", source)
    if not sc.formations and sc.formation.shape == "triangle" and len(ids) != 3:
        raise _err("formation.shape", f"'triangle' needs 3 UAVs, the scenario has {len(ids)} (use 'v')", source)
    af = sc.airframe
    if not af.airspeed_min_mps <= af.airspeed_nominal_mps <= af.airspeed_max_mps:
        raise _err("airframe.airspeed_nominal_mps", "must lie within [airspeed_min_mps, airspeed_max_mps]", source)
    if sc.safety.altitude_floor_m >= sc.safety.altitude_ceiling_m:
        raise _err("safety.altitude_floor_m", "must be below safety.altitude_ceiling_m", source)
    if any(sc.plant_of(u)[0] == "jsbsim" for u in ids):
        ratio = sc.physics_hz / sc.control_rate_hz
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise _err("physics_hz", f"{sc.physics_hz:g} Hz is not an integer multiple of control_rate_hz "
                       f"{sc.control_rate_hz:g} Hz (a JSBSim plant steps whole physics steps per tick)", source)
    if sc.state_rate_hz > sc.control_rate_hz:
        raise _err("state_rate_hz", f"{sc.state_rate_hz} is above control_rate_hz {sc.control_rate_hz}", source)
    seen_oid: set[str] = set()
    for k, ob in enumerate(sc.obstacles):
        try:
            keys.validate_oid(ob.oid)
        except SchemaError as e:
            raise _err(f"obstacle[{k}].oid", e.reason, source) from None
        if ob.oid in seen_oid:
            raise _err(f"obstacle[{k}].oid", f"duplicate obstacle id {ob.oid!r}", source)
        seen_oid.add(ob.oid)
    lost_seen: set[int] = set()
    for k, ft in enumerate(sc.faults):
        if ft.uav not in ids:
            raise _err(f"fault[{k}].uav", f"unknown UAV id {ft.uav} (ids: {sorted(ids)})", source)
        if ft.uav in lost_seen:
            raise _err(f"fault[{k}].uav", f"the agent of UAV {ft.uav} is already lost by an earlier fault", source)
        lost_seen.add(ft.uav)
        if ft.at_s > sc.duration_s:
            raise _err(f"fault[{k}].at_s", f"{ft.at_s:g} s is after the end of the run ({sc.duration_s:g} s)", source)
    if lost_seen and lost_seen >= ids:
        raise _err("fault", "every agent is lost: nothing would fly the formation", source)
    known = {f.id for f in sc.formations} or {"main"}
    several = bool(sc.formations)  # one formation: its keys are the swarm-wide ones until a split
    for k, c in sorted(enumerate(sc.commands), key=lambda kc: kc[1].at_s):
        if c.at_s > sc.duration_s:
            raise _err(f"command[{k}].at_s", f"{c.at_s:g} s is after the end of the run ({sc.duration_s:g} s)", source)
        if c.to is not None and not several and c.kind in ("leader", "swarm"):
            # nobody serves formation/<id>/cmd/leader|swarm in a swarm of one formation
            # (`command_path.serves`): the command would reach no agent
            raise _err(f"command[{k}].to", f"at {c.at_s:g} s the swarm flies one formation: a {c.kind} command "
                       "goes swarm-wide (leave out 'to')", source)
        if c.kind == "swarm" and c.message.action == "split" and c.message.new_formation is not None:
            known.add(c.message.new_formation)  # a later command may address it
            several = True
        if c.to is not None and c.kind == "swarm" and c.message.action in ("split", "merge"):
            raise _err(f"command[{k}].to", f"a {c.message.action} changes every formation: it goes to every agent "
                       "(leave out 'to')", source)
        if c.to is not None and c.to not in known:
            raise _err(f"command[{k}].to", f"no formation {c.to!r} at {c.at_s:g} s (formations: {sorted(known)})",
                       source)

    lc = sc.leader_command
    lc = dataclasses.replace(
        lc,
        altitude_m=leader.h_m if lc.altitude_m is None else lc.altitude_m,
        heading_deg=leader.heading_deg if lc.heading_deg is None else lc.heading_deg,
        airspeed_mps=leader.airspeed_mps if lc.airspeed_mps is None else lc.airspeed_mps,
    )
    return dataclasses.replace(sc, leader_command=lc,
                               faults=tuple(sorted(sc.faults, key=lambda f: (f.at_s, f.uav))))


def _resolve_single_graph(sc: Scenario, ids: set[int], source: str | None) -> tuple[tuple[int, int], ...]:
    """One formation: exactly one [[uav]] leader; `edges` between known UAVs, no self loops,
    normalised (default complete), with a spanning tree rooted at the leader."""
    leaders = [i for i, u in enumerate(sc.uavs) if u.role == "leader"]
    if len(leaders) != 1:
        if not leaders:
            raise _err("uav", "no UAV has role 'leader'; exactly one is required", source)
        ids = ", ".join(str(sc.uavs[i].id) for i in leaders)
        raise _err(f"uav[{leaders[1]}].role", f"{len(leaders)} leaders (ids {ids}); exactly one is required", source)
    leader = sc.uavs[leaders[0]]

    # Graph: known ids, no self loops, normalised; a spanning tree rooted at the leader.
    if sc.edges is None:
        srt = sorted(ids)
        edges = tuple((a, b) for k, a in enumerate(srt) for b in srt[k + 1:])
    else:
        norm: set[tuple[int, int]] = set()
        for k, (a, b) in enumerate(sc.edges):
            for u in (a, b):
                if u not in ids:
                    raise _err(f"edges[{k}]", f"unknown UAV id {u} (ids: {sorted(ids)})", source)
            if a == b:
                raise _err(f"edges[{k}]", f"self-loop on UAV {a}", source)
            norm.add((min(a, b), max(a, b)))
        edges = tuple(sorted(norm))
    reached = {leader.id}
    frontier = [leader.id]
    while frontier:
        u = frontier.pop()
        for a, b in edges:
            for x, y in ((a, b), (b, a)):
                if x == u and y not in reached:
                    reached.add(y)
                    frontier.append(y)
    if reached != ids:
        lost = ", ".join(str(u) for u in sorted(ids - reached))
        raise _err("edges", f"UAV(s) {lost} cannot be reached from the leader {leader.id}: "
                   "the graph has no spanning tree rooted at the leader", source)
    return edges


def _formation_field(d: FormationDecl) -> str:
    """The field of declaration d that Formation refuses: Formation is built from d's
    fields added one at a time, in the order it checks them (shape 'v', which fits any
    member count, until the shape is added); the first addition that fails is at fault."""
    def refused(*args: Any, **kw: Any) -> bool:
        try:
            Formation(*args, **kw)
        except FormationError:
            return True
        return False

    if refused(d.id, (d.leader,), d.leader, shape="v"):
        return "id"
    if not d.members or refused(d.id, d.members, d.members[0], shape="v"):
        return "members"
    kw: dict[str, Any] = {"shape": "v"}
    if refused(d.id, d.members, d.leader, **kw):
        return "leader"
    for name, arg, value in (("edges", "edges", d.edges), ("shape", "shape", d.shape),
                             ("spacing_m", "spacing_m", d.spacing_m),
                             ("altitude_offsets_m", "altitude_offsets", d.altitude_offsets_m or {}),
                             ("follows", "follows", d.follows), ("slot_m", "slot_m", d.slot_m),
                             ("altitude_offset_m", "altitude_offset_m", d.altitude_offset_m)):
        kw[arg] = value
        if refused(d.id, d.members, d.leader, **kw):
            return name
    return "id"  # unreachable for a refused declaration


def _leader_edges_field(cores: list[Formation], leader_edges: Sequence[tuple[str, str]]) -> str:
    """The field a FormationSet refuses: `formations[k].follows` when it refuses even a
    complete leaders' graph (who follows whom is wrong), else the first `leader_edges[i]`
    that a complete graph cannot take (an unknown id or a self loop), else `leader_edges`
    (the graph lacks a spanning tree rooted at a lead leader)."""
    fids = [f.id for f in cores]
    complete = [(a, b) for k, a in enumerate(fids) for b in fids[k + 1:]]
    try:
        FormationSet(cores, complete)
    except FormationError:
        return "follows"
    for i, e in enumerate(leader_edges):
        try:
            FormationSet(cores, [*complete, e])
        except FormationError:
            return f"leader_edges[{i}]"
    return "leader_edges"


def _resolve_formations(sc: Scenario, ids: set[int], source: str | None) -> Scenario:
    """Several formations (docs/formations.md): every [[uav]] a member of exactly one
    formation, each formation and the set valid (`onboard.core.formations`), the
    formations' defaults filled in and sorted by id; roles derived ('leader' for every
    formation's leader); `edges` = the swarm's communication graph, every formation's
    edges and the leaders' graph mapped to the leaders' UAV ids."""
    where: dict[str, int] = {}
    owner: dict[int, int] = {}
    for k, d in enumerate(sc.formations):
        if d.id in where:
            raise _err(f"formations[{k}].id", f"duplicate formation id {d.id!r} (also formations[{where[d.id]}])",
                       source)
        where[d.id] = k
        for u in d.members:
            if u not in ids:
                raise _err(f"formations[{k}].members", f"formation {d.id!r}: UAV {u} is not a [[uav]] "
                           f"(ids: {sorted(ids)})", source)
            if u in owner:
                also = "twice in it" if owner[u] == k else \
                    f"also in formation {sc.formations[owner[u]].id!r} (formations[{owner[u]}])"
                raise _err(f"formations[{k}].members", f"formation {d.id!r}: UAV {u} is listed {also}; "
                           "every UAV is a member of exactly one formation", source)
            owner[u] = k
    for i, u in enumerate(sc.uavs):
        if u.id not in owner:
            raise _err(f"uav[{i}].id", f"UAV {u.id} is a member of no formation (add it to the members "
                       "of one of the [[formations]])", source)

    fp = sc.formation
    table_offsets = {int(u): d for u, d in fp.altitude_offsets_m.items()}
    decls: list[FormationDecl] = []
    cores: list[Formation] = []
    for k, d in enumerate(sc.formations):
        d = dataclasses.replace(
            d, shape=fp.shape if d.shape is None else d.shape,
            spacing_m=fp.spacing_m if d.spacing_m is None else d.spacing_m,
            altitude_offsets_m=({u: x for u, x in table_offsets.items() if u in d.members and u != d.leader}
                                if d.altitude_offsets_m is None else d.altitude_offsets_m))
        try:
            core = d.to_core()
        except FormationError as e:
            raise _err(f"formations[{k}].{_formation_field(d)}", str(e), source) from None
        cores.append(core)
        decls.append(dataclasses.replace(d, members=core.members, edges=tuple(sorted(core.edges)),
                                         altitude_offsets_m=dict(core.altitude_offsets)))
    try:
        fs = FormationSet(cores, sc.leader_edges)
    except FormationError as e:
        name = _leader_edges_field(cores, sc.leader_edges)
        if name == "follows":
            name = f"formations[{where[e.formation]}].follows" if e.formation in where else "formations"
        raise _err(name, str(e), source) from None

    leaders = {f.leader_id for f in fs.formations}
    uavs = tuple(dataclasses.replace(u, role="leader" if u.id in leaders else "follower") for u in sc.uavs)
    edges = {e for f in fs.formations for e in f.edges}
    for a, b in fs.leader_edges:
        la, lb = fs.get(a).leader_id, fs.get(b).leader_id
        edges.add((min(la, lb), max(la, lb)))
    return dataclasses.replace(sc, uavs=uavs, edges=tuple(sorted(edges)),
                               formations=tuple(sorted(decls, key=lambda d: d.id)),
                               leader_edges=tuple(sorted(fs.leader_edges)))


def _plain(v: Any) -> Any:
    """A TOML-able value: file keys, no None, lists, string keys."""
    if isinstance(v, msgspec.Struct):
        out = msgspec.to_builtins(v, str_keys=True)
        out.pop("schema", None)
        return out
    if dataclasses.is_dataclass(v):
        return {f.metadata.get("key", f.name): _plain(x) for f in dataclasses.fields(v)
                if (x := getattr(v, f.name)) is not None}
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    return v


def scenario_to_dict(sc: Scenario) -> dict[str, Any]:
    """A plain TOML-able dict (file keys, no None) that `scenario_from_dict` loads back equal.

    With [[formations]], `edges` and the UAVs' `role` are left out: the loader derives them."""
    out = _plain(dataclasses.replace(sc, commands=()))
    if sc.formations:
        out.pop("edges", None)
        for u in out["uav"]:
            u.pop("role", None)
    else:  # the file of one formation, exactly as before
        out.pop("formations", None)
        out.pop("leader_edges", None)
    out.pop(_COMMAND_KEY, None)
    commands = []
    for c in sc.commands:
        body = _plain(c.message)
        for name in ScriptedCommand.RUNNER_FIELDS:
            body.pop(name, None)
        commands.append({"at_s": c.at_s, "kind": c.kind, **({"to": c.to} if c.to is not None else {}), **body})
    if commands:
        out[_COMMAND_KEY] = commands
    return out


def _shipped_dir() -> Any:
    return importlib.resources.files(SCENARIO_PACKAGE) / SCENARIO_DIR


def list_shipped() -> list[str]:
    """Names of the scenarios shipped in zenflock/scenarios (sorted)."""
    return sorted(p.name[: -len(".toml")] for p in _shipped_dir().iterdir() if p.name.endswith(".toml"))


def load_scenario(path_or_name: str | Path) -> Scenario:
    """Load and validate a scenario file, or a shipped scenario by its bare name.

    A str that ends in ".toml" or contains a path separator is a path; otherwise a name.
    Raises ConfigError (file, field, reason) on any problem.
    """
    text = str(path_or_name)
    is_path = isinstance(path_or_name, Path) or text.endswith(".toml") or "/" in text or "\\" in text
    if is_path:
        source = text
        try:
            raw = Path(text).read_bytes()
        except OSError as e:
            raise _err("<file>", f"cannot read: {e.strerror or e}", source) from None
        stem = Path(text).stem
    else:
        res = _shipped_dir() / f"{text}.toml"
        source = f"{SCENARIO_PACKAGE}/{SCENARIO_DIR}/{text}.toml"
        if not res.is_file():
            raise _err("<name>", f"no shipped scenario {text!r} (shipped: {', '.join(list_shipped())})", source)
        raw = res.read_bytes()
        stem = text
    return loads_scenario(raw, source=source, default_name=stem)


def loads_scenario(raw: bytes | str, *, source: str | None = None, default_name: str | None = None) -> Scenario:
    """Parse and validate scenario TOML text."""
    try:
        text = raw.decode("utf-8") if isinstance(raw, bytes) else raw
    except UnicodeDecodeError as e:
        raise _err("<file>", f"not valid UTF-8 (byte {e.start})", source) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise _err("<file>", f"malformed TOML: {e}", source) from None
    return scenario_from_dict(data, source=source, default_name=default_name)


def check_scenario_main(argv: Sequence[str] | None = None) -> int:
    """CLI: validate scenario files or shipped names; 0 if all load, 2 on the first error."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print("usage: python -m zenflock.config FILE|NAME...   (--list: shipped scenarios)",
              file=sys.stderr if not args else sys.stdout)
        return 2 if not args else 0
    if args == ["--list"]:
        print("\n".join(list_shipped()))
        return 0
    for arg in args:
        try:
            sc = load_scenario(arg)
        except ConfigError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        forms = (f"{len(sc.formations)} formations ({', '.join(f.id for f in sc.formations)}), "
                 if sc.formations else "")
        print(f"{arg}: ok ({sc.name}: {len(sc.uavs)} UAVs, {forms}leader {sc.leader_id}, "
              f"{len(sc.edges or ())} edges, {len(sc.obstacles)} obstacles, "
              f"{len(sc.commands)} commands, {sc.duration_s:g} s, {sc.clock})")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(check_scenario_main())
    except BrokenPipeError:  # `python -m zenflock.config --list | head`
        from zenflock.pipes import stdout_closed

        sys.exit(stdout_closed())
