"""Zenoh key expressions of the swarm: the public key space of the brief, built in one place.

Every key lives under `zenflock/<swarm>/`. Builders validate their parts (a swarm id or
an obstacle id must be a single, wildcard-free chunk; a UAV id is a MAVLink system id,
1..254) and raise SchemaError naming the part. Parsers turn a received key back into ids.

| builder                 | key                                   |
|-------------------------|---------------------------------------|
| state(s, n)             | zenflock/<s>/uav/<n>/state            |
| alive(s, n)             | zenflock/<s>/uav/<n>/alive            |
| status(s, n)            | zenflock/<s>/uav/<n>/status           |
| cmd_leader(s)           | zenflock/<s>/cmd/leader               |
| cmd_formation(s)        | zenflock/<s>/cmd/formation            |
| cmd_swarm(s)            | zenflock/<s>/cmd/swarm                |
| formation_cmd(s, f, k)  | zenflock/<s>/formation/<f>/cmd/<k>    |
| sim_cmd(s)              | zenflock/<s>/sim/cmd                  |
| sim_truth(s, n)         | zenflock/<s>/sim/truth/<n>            |
| sim_obstacle(s, oid)    | zenflock/<s>/sim/obstacle/<oid>       |
| sim_clock(s)            | zenflock/<s>/sim/clock                |
"""

from __future__ import annotations

import re

from zenflock.errors import SchemaError

ROOT = "zenflock"
UAV_ID_MIN = 1
UAV_ID_MAX = 254

# Characters that would split a chunk or make it a wildcard/verbatim/selector.
_FORBIDDEN = frozenset("/*$#?")


def _chunk(value: object, what: str) -> str:
    """A single, literal key-expression chunk (no '/', '*', '$', '#', '?', not empty)."""
    if not isinstance(value, str):
        raise SchemaError(what, f"expected a string, got {type(value).__name__}")
    if not value:
        raise SchemaError(what, "must not be empty")
    bad = sorted(set(value) & _FORBIDDEN)
    if bad:
        raise SchemaError(what, f"{value!r} contains forbidden character(s) {''.join(bad)!r}")
    if value != value.strip() or any(ord(c) < 0x20 for c in value):
        raise SchemaError(what, f"{value!r} contains whitespace at its ends or control characters")
    return value


def validate_swarm(swarm: object) -> str:
    """The swarm id if it is a valid single key chunk, else SchemaError('swarm', ...)."""
    return _chunk(swarm, "swarm")


def validate_oid(oid: object) -> str:
    """The obstacle id if it is a valid single key chunk, else SchemaError('oid', ...)."""
    return _chunk(oid, "oid")


def validate_uav_id(uav_id: object) -> int:
    """The UAV id (MAVLink system id 1..254), else SchemaError('uav_id', ...)."""
    if type(uav_id) is not int:
        raise SchemaError("uav_id", f"expected an integer, got {type(uav_id).__name__}")
    if not UAV_ID_MIN <= uav_id <= UAV_ID_MAX:
        raise SchemaError("uav_id", f"{uav_id} is outside {UAV_ID_MIN}..{UAV_ID_MAX}")
    return uav_id


def _uav(swarm: str, uav_id: int, leaf: str) -> str:
    return f"{ROOT}/{validate_swarm(swarm)}/uav/{validate_uav_id(uav_id)}/{leaf}"


def state(swarm: str, uav_id: int) -> str:
    """Estimated state published by agent `uav_id`."""
    return _uav(swarm, uav_id, "state")


def alive(swarm: str, uav_id: int) -> str:
    """Liveliness token declared by agent `uav_id`."""
    return _uav(swarm, uav_id, "alive")


def status(swarm: str, uav_id: int) -> str:
    """Queryable of agent `uav_id` answering with its Status."""
    return _uav(swarm, uav_id, "status")


def cmd_leader(swarm: str) -> str:
    """GCS -> leader command (query/reply)."""
    return f"{ROOT}/{validate_swarm(swarm)}/cmd/leader"


def cmd_formation(swarm: str) -> str:
    """GCS -> all agents formation command (query/reply)."""
    return f"{ROOT}/{validate_swarm(swarm)}/cmd/formation"


def cmd_swarm(swarm: str) -> str:
    """GCS -> all agents hold / rtl / resume (query/reply)."""
    return f"{ROOT}/{validate_swarm(swarm)}/cmd/swarm"


FORMATION_COMMANDS = ("leader", "swarm", "formation")


def formation_cmd(swarm: str, formation: str, kind: str) -> str:
    """GCS -> one formation of a multi-formation swarm (query/reply; docs/formations.md):
    kind "leader" is served by that formation's leader when it flies its own command (a
    lead formation), "swarm" (hold / rtl / resume) by each of its members, "formation"
    (shape, spacing, offsets of that formation) by every agent (all keep the same
    formations). formation "*": the wildcard of every formation (access control)."""
    if kind not in FORMATION_COMMANDS:
        raise SchemaError("kind", f"{kind!r} is not one of {FORMATION_COMMANDS}")
    f = formation if formation == "*" else _formation_chunk(formation)
    return f"{ROOT}/{validate_swarm(swarm)}/formation/{f}/cmd/{kind}"


def _formation_chunk(formation: str) -> str:
    if not re.fullmatch(r"[A-Za-z0-9_-]{1,32}", formation):
        raise SchemaError("formation", f"{formation!r} is not a formation id (1-32 of [A-Za-z0-9_-])")
    return formation


def formation_of_cmd_key(key: str) -> str:
    """The formation id of a formation/<id>/cmd/<kind> key (SchemaError if it is not one)."""
    parts = key.split("/")
    if len(parts) != 6 or parts[0] != ROOT or parts[2] != "formation" or parts[4] != "cmd":
        raise SchemaError("key", f"{key!r} is not a formation command key")
    return _formation_chunk(parts[3])


def sim_cmd(swarm: str) -> str:
    """GCS -> bridge simulation command (query/reply)."""
    return f"{ROOT}/{validate_swarm(swarm)}/sim/cmd"


def sim_truth(swarm: str, uav_id: int) -> str:
    """Ground truth of UAV `uav_id` (bridge -> evaluation tools; never read by agents)."""
    return f"{ROOT}/{validate_swarm(swarm)}/sim/truth/{validate_uav_id(uav_id)}"


def sim_obstacle(swarm: str, oid: str) -> str:
    """Sensed obstacle `oid` (bridge -> agents)."""
    return f"{ROOT}/{validate_swarm(swarm)}/sim/obstacle/{validate_oid(oid)}"


def sim_clock(swarm: str) -> str:
    """Lockstep clock ticks (bridge -> all)."""
    return f"{ROOT}/{validate_swarm(swarm)}/sim/clock"


# Wildcard forms, for subscribers.

def leader_announcement(swarm: str, uav_id: int) -> str:
    """`zenflock/<swarm>/uav/<id>/leader`: LeaderAnnouncement of a UAV that takes the lead."""
    return _uav(swarm, uav_id, "leader")


def clock(swarm: str, uav_id: int) -> str:
    """`zenflock/<swarm>/uav/<id>/clock`: queryable answering two-way time probes."""
    return _uav(swarm, uav_id, "clock")


def gcs_alive(swarm: str, name: str) -> str:
    """`zenflock/<swarm>/gcs/<name>/alive`: liveliness token of a ground station that keeps
    a session open (watch, record, `zenflock up`); the leader's ground link."""
    return f"{ROOT}/{validate_swarm(swarm)}/gcs/{_chunk(name, 'ground station name')}/alive"


def all_gcs_alive(swarm: str) -> str:
    """Every ground station's liveliness token."""
    return f"{ROOT}/{validate_swarm(swarm)}/gcs/*/alive"


def all_leader_announcements(swarm: str) -> str:
    """Every UAV's leader announcements."""
    return f"{ROOT}/{validate_swarm(swarm)}/uav/*/leader"



def all_states(swarm: str) -> str:
    """`zenflock/<swarm>/uav/*/state`."""
    return f"{ROOT}/{validate_swarm(swarm)}/uav/*/state"


def all_alive(swarm: str) -> str:
    """`zenflock/<swarm>/uav/*/alive` (liveliness subscriber)."""
    return f"{ROOT}/{validate_swarm(swarm)}/uav/*/alive"


def all_status(swarm: str) -> str:
    """`zenflock/<swarm>/uav/*/status` (one get reaches every agent's queryable)."""
    return f"{ROOT}/{validate_swarm(swarm)}/uav/*/status"


def all_truth(swarm: str) -> str:
    """`zenflock/<swarm>/sim/truth/*`."""
    return f"{ROOT}/{validate_swarm(swarm)}/sim/truth/*"


def all_obstacles(swarm: str) -> str:
    """`zenflock/<swarm>/sim/obstacle/*`."""
    return f"{ROOT}/{validate_swarm(swarm)}/sim/obstacle/*"


def everything(swarm: str) -> str:
    """`zenflock/<swarm>/**` (recorders, `z_sub`)."""
    return f"{ROOT}/{validate_swarm(swarm)}/**"


# Parsers.


def _parts(key: object) -> list[str]:
    if not isinstance(key, str):
        raise SchemaError("key", f"expected a string, got {type(key).__name__}")
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise SchemaError("key", f"{key!r} is not under '{ROOT}/<swarm>/'")
    return parts


def _parse_uav_id(text: str, key: str) -> int:
    # Canonical decimal only: '07', '+7' or ' 7' would alias another UAV's key.
    if not text.isdigit() or not text.isascii() or (len(text) > 1 and text[0] == "0"):
        raise SchemaError("uav_id", f"{text!r} in key {key!r} is not a decimal UAV id")
    return validate_uav_id(int(text))


def swarm_from_key(key: str) -> str:
    """The swarm id of any zenflock key."""
    return validate_swarm(_parts(key)[1])


def uav_id_from_key(key: str) -> int:
    """The UAV id of a `.../uav/<id>/<leaf>` or `.../sim/truth/<id>` key, else SchemaError."""
    parts = _parts(key)
    if len(parts) == 5 and parts[2] == "uav":
        return _parse_uav_id(parts[3], key)
    if len(parts) == 5 and parts[2] == "sim" and parts[3] == "truth":
        return _parse_uav_id(parts[4], key)
    raise SchemaError("key", f"{key!r} does not name a UAV")


def oid_from_key(key: str) -> str:
    """The obstacle id of a `.../sim/obstacle/<oid>` key, else SchemaError."""
    parts = _parts(key)
    if len(parts) == 5 and parts[2] == "sim" and parts[3] == "obstacle":
        return validate_oid(parts[4])
    raise SchemaError("key", f"{key!r} does not name an obstacle")
