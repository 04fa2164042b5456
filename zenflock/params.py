"""Every tunable parameter, declared once: default, bounds, unit and a sentence each.

Each parameter group is a frozen dataclass whose fields are made with `param(...)`; the
scenario loader (`zenflock.config`) validates TOML sections against this metadata, so a
field's bounds and unit live here and nowhere else. Frame: local ENU (x east, y north,
h up), metres, seconds, degrees clockwise from north for headings.

Values marked "paper" come from Sec. VI-A of the paper; the others are zenflock's
defaults where the paper gives none (see the README).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

OverlapTest = Literal["and", "or"]
FormationShape = Literal["triangle", "v"]
LostPeerPolicy = Literal["avoid", "drop"]


def param(
    default: Any,
    *,
    unit: str = "",
    doc: str,
    lo: float | None = None,
    hi: float | None = None,
    choices: tuple[str, ...] | None = None,
) -> Any:
    """A dataclass field carrying its unit, bounds (inclusive) and a one-line doc."""
    meta = {"unit": unit, "doc": doc, "lo": lo, "hi": hi, "choices": choices}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


def describe(group: type) -> list[tuple[str, Any, str, float | None, float | None, str]]:
    """(name, default, unit, lo, hi, doc) for every parameter of a group, for docs/CLI."""
    rows = []
    for f in dataclasses.fields(group):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        m = f.metadata
        rows.append((f.name, default, m.get("unit", ""), m.get("lo"), m.get("hi"), m.get("doc", "")))
    return rows


@dataclass(frozen=True, slots=True)
class VerticalParams:
    """Vertical consensus law (Eqs. 18-21) and its improved APF (Eqs. 9-14)."""

    gamma0: float = param(1.5, unit="1/s^2", lo=0.0, hi=100.0, doc="consensus position gain gamma0 (paper)")
    gamma1: float = param(3.0, unit="1/s", lo=0.0, hi=100.0, doc="consensus rate gain gamma1 (paper)")
    k_h: float = param(5.5, unit="m^4/s^2", lo=0.0, hi=1000.0, doc="APF gain k_h of Eq. 9 (paper; U_ij in m^2/s^2 with a bracket in 1/m)")
    safe_height_m: float = param(3.0, unit="m", lo=0.1, hi=100.0, doc="height dh of a UAV's safe-region cylinder (paper)")
    safe_radius_m: float = param(3.5, unit="m", lo=0.1, hi=100.0, doc="radius r of a UAV's safe-region cylinder (paper)")
    overlap_test: OverlapTest = param(
        "and", choices=("and", "or"),
        doc="Eq. 9 activation: 'and' = both cylinders overlap (physical, default); 'or' = the paper's literal text",
    )
    max_accel_mps2: float = param(9.0, unit="m/s^2", lo=0.1, hi=50.0, doc="saturation of the commanded vertical acceleration")


@dataclass(frozen=True, slots=True)
class FormationParams:
    """Formation geometry in the leader's frame."""

    shape: FormationShape = param("triangle", choices=("triangle", "v"), doc="'triangle' (3 UAVs, leader in front) or 'v' (leader at the apex)")
    spacing_m: float = param(10.0, unit="m", lo=2.0, hi=500.0, doc="triangle side / spacing along each arm of the V (zenflock default: the paper's 10 m bound)")
    altitude_offsets_m: dict = param({}, unit="m", doc="desired altitude offset d_i of follower i from the leader, keyed by UAV id (paper: 0)")


@dataclass(frozen=True, slots=True)
class GuidanceParams:
    """Horizontal guidance: slot tracking, leader course keeping, APF avoidance."""

    slot_kp: float = param(0.4, unit="1/s^2", lo=0.0, hi=10.0, doc="slot position gain (follower)")
    slot_kd: float = param(1.2, unit="1/s", lo=0.0, hi=10.0, doc="slot velocity gain (follower)")
    course_gain: float = param(1.0, unit="1/s", lo=0.0, hi=20.0, doc="leader: heading error to lateral acceleration, per unit airspeed")
    speed_gain: float = param(0.5, unit="1/s", lo=0.0, hi=10.0, doc="airspeed error to along-track acceleration")
    altitude_kp: float = param(0.25, unit="1/s^2", lo=0.0, hi=10.0, doc="leader altitude-hold position gain")
    altitude_kd: float = param(1.0, unit="1/s", lo=0.0, hi=10.0, doc="leader altitude-hold rate gain")
    climb_rate_limit_mps: float = param(5.0, unit="m/s", lo=0.1, hi=20.0, doc="leader's commanded climb/descent rate limit")
    obstacle_gain: float = param(4000.0, unit="m^4/s^2", lo=0.0, hi=1e7, doc="obstacle APF gain (repulsive, Khatib form on predicted distance)")
    obstacle_influence_m: float = param(60.0, unit="m", lo=1.0, hi=2000.0, doc="distance to the obstacle's surface inside which the obstacle APF acts")
    obstacle_buffer_m: float = param(5.0, unit="m", lo=0.0, hi=1000.0, doc="extra keep-out added to the leader's inflated obstacle radius for tracking and estimation errors")
    follower_obstacle_influence_m: float = param(12.0, unit="m", lo=0.0, hi=2000.0, doc="a follower with a leader keeps its slot (the formation moves as a rigid body around the obstacle) and only feels a radial last-resort field this close to the obstacle's surface")
    obstacle_lookahead_s: float = param(8.0, unit="s", lo=0.0, hi=60.0, doc="horizon of the closest-approach prediction for moving obstacles")
    neighbour_gain: float = param(40.0, unit="m^4/s^2", lo=0.0, hi=1e6, doc="UAV-UAV horizontal repulsion gain inside the safety margin")
    neighbour_margin_m: float = param(7.0, unit="m", lo=0.0, hi=100.0, doc="horizontal distance inside which neighbours repel (default 2r)")
    max_lateral_accel_mps2: float = param(11.0, unit="m/s^2", lo=0.1, hi=50.0, doc="saturation of the horizontal acceleration command")
    waypoint_radius_m: float = param(30.0, unit="m", lo=1.0, hi=5000.0, doc="a waypoint counts as reached inside this radius")


@dataclass(frozen=True, slots=True)
class DeconflictionParams:
    """Deconfliction between groups of formations (zenflock's extension, beyond the paper;
    `onboard.core.formations.Deconflictor`): coordinated vertical layers taken before two
    groups meet, computed alike by every lead leader from the lead leaders' states."""

    enabled: bool = param(True, doc="lead leaders deconflict their groups (only with several groups and avoidance on)")
    lookahead_s: float = param(40.0, unit="s", lo=0.0, hi=600.0, doc="a predicted closest approach this soon starts a resolution")
    vertical_gap_m: float = param(15.0, unit="m", lo=0.0, hi=1000.0, doc="vertical gap between the two groups' layers (each moves half of it)")


@dataclass(frozen=True, slots=True)
class AirframeParams:
    """Point-mass fixed-wing airframe and its autopilot stand-in limits (Sec. VI-A)."""

    airspeed_nominal_mps: float = param(56.0, unit="m/s", lo=1.0, hi=200.0, doc="cruise airspeed (paper)")
    airspeed_min_mps: float = param(40.0, unit="m/s", lo=1.0, hi=200.0, doc="lowest airspeed of the envelope")
    airspeed_max_mps: float = param(72.0, unit="m/s", lo=1.0, hi=300.0, doc="highest airspeed of the envelope")
    yaw_rate_limit_dps: float = param(12.0, unit="deg/s", lo=0.1, hi=90.0, doc="heading-rate limit (paper)")
    pitch_rate_limit_dps: float = param(10.0, unit="deg/s", lo=0.1, hi=90.0, doc="flight-path-angle rate limit (paper's pitch-rate limit)")
    flight_path_limit_deg: float = param(20.0, unit="deg", lo=1.0, hi=60.0, doc="largest climb/dive flight-path angle")
    accel_along_limit_mps2: float = param(3.0, unit="m/s^2", lo=0.01, hi=30.0, doc="largest along-track (airspeed) acceleration")
    mass_kg: float = param(90.0, unit="kg", lo=0.1, hi=10000.0, doc="mass m of Eq. 6 (paper)")


@dataclass(frozen=True, slots=True)
class SensorParams:
    """Noisy sensors the bridge emits (never ground truth)."""

    gps_rate_hz: float = param(10.0, unit="Hz", lo=0.1, hi=100.0, doc="GPS fix rate")
    gps_pos_sigma_m: float = param(1.0, unit="m", lo=0.0, hi=100.0, doc="GPS horizontal position noise (1 sigma, per axis)")
    gps_alt_sigma_m: float = param(2.0, unit="m", lo=0.0, hi=100.0, doc="GPS altitude noise (1 sigma)")
    gps_vel_sigma_mps: float = param(0.1, unit="m/s", lo=0.0, hi=10.0, doc="GPS velocity noise (1 sigma, per axis)")
    gps_dropouts_s: list = param([], unit="s", doc="list of [start_s, end_s] intervals without GPS fixes")
    baro_rate_hz: float = param(25.0, unit="Hz", lo=0.1, hi=200.0, doc="barometric altitude rate")
    baro_sigma_m: float = param(0.1, unit="m", lo=0.0, hi=10.0, doc="baro altitude white noise (1 sigma)")
    baro_drift_sigma_m_per_sqrt_s: float = param(0.01, unit="m/sqrt(s)", lo=0.0, hi=10.0, doc="baro bias random-walk intensity")
    heading_rate_hz: float = param(25.0, unit="Hz", lo=0.1, hi=200.0, doc="heading (attitude yaw) rate")
    heading_sigma_deg: float = param(1.0, unit="deg", lo=0.0, hi=45.0, doc="heading noise (1 sigma)")
    airspeed_sigma_mps: float = param(0.3, unit="m/s", lo=0.0, hi=10.0, doc="airspeed noise (1 sigma)")
    transponder_rate_hz: float = param(1.0, unit="Hz", lo=0.0, hi=50.0, doc="each autopilot's own position broadcast (ADS-B out / Remote ID style), received by the others' autopilots and forwarded as ADSB_VEHICLE; 0 = none")
    transponder_pos_sigma_m: float = param(1.5, unit="m", lo=0.0, hi=100.0, doc="noise of the broadcast horizontal position (1 sigma, per axis)")
    transponder_alt_sigma_m: float = param(3.0, unit="m", lo=0.0, hi=100.0, doc="noise of the broadcast altitude (1 sigma)")


@dataclass(frozen=True, slots=True)
class WindParams:
    """Wind in ENU: constant part plus optional first-order Gauss-Markov gusts."""

    east_mps: float = param(0.0, unit="m/s", lo=-60.0, hi=60.0, doc="constant wind towards east")
    north_mps: float = param(0.0, unit="m/s", lo=-60.0, hi=60.0, doc="constant wind towards north")
    up_mps: float = param(0.0, unit="m/s", lo=-10.0, hi=10.0, doc="constant vertical wind")
    gust_sigma_mps: float = param(0.0, unit="m/s", lo=0.0, hi=20.0, doc="gust standard deviation per axis (0 = off)")
    gust_tau_s: float = param(2.0, unit="s", lo=0.01, hi=600.0, doc="gust correlation time")


@dataclass(frozen=True, slots=True)
class SafetyParams:
    """Safety criteria and monitors."""

    contact_radius_m: float = param(1.0, unit="m", lo=0.0, hi=100.0, doc="3D distance below which two UAVs are in contact (zenflock default)")
    xi_m: float = param(5.0, unit="m", lo=0.0, hi=1000.0, doc="Theorem 1 margin xi (zenflock default)")
    zeta_m: float = param(5.0, unit="m", lo=0.0, hi=1000.0, doc="Theorem 2 margin zeta (zenflock default)")
    sensing_range_m: float = param(500.0, unit="m", lo=1.0, hi=100000.0, doc="obstacles farther than this are not sensed (zenflock default)")
    altitude_floor_m: float = param(100.0, unit="m", lo=-500.0, hi=20000.0, doc="lowest commandable altitude")
    altitude_ceiling_m: float = param(1500.0, unit="m", lo=-500.0, hi=30000.0, doc="highest commandable altitude")
    geofence_radius_m: float = param(20000.0, unit="m", lo=10.0, hi=1e7, doc="horizontal geofence: circle around the origin")
    settle_time_s: float = param(20.0, unit="s", lo=0.0, hi=3600.0, doc="formation error is judged after this time")
    max_formation_error_m: float = param(15.0, unit="m", lo=0.0, hi=10000.0, doc="safety criterion on formation error after settling")
    lost_peer_policy: LostPeerPolicy = param("avoid", choices=("avoid", "drop"), doc="'avoid': a peer whose agent is lost or silent stays an airborne hazard (predicted by its autopilot's lost-link behaviour, corrected by its broadcast), blocks the slot it flies in, and followers re-slot by least travel without crossings; 'drop': the old behaviour (lost peers leave the avoidance, re-slot by sorted ids), kept to show the collision it causes")
    lost_drift_mps: float = param(1.0, unit="m/s", lo=0.0, hi=50.0, doc="growth rate of a lost airframe's horizontal uncertainty radius (gusts, heading-hold error)")
    slot_block_margin_m: float = param(1.0, unit="m", lo=0.0, hi=100.0, doc="a slot is blocked while a lost airframe is predicted within 2r + its uncertainty + this margin of it; released beyond 3 m more")
