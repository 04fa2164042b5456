"""The pure MAVLink codec: every message through real bytes (pack -> decode) and back."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.core.measurements import AirspeedMeas, BaroAltitude, GpsFix, HeadingMeas, TrafficReport
from onboard.core.types import AccelSetpoint, KinematicState
from zenflock.errors import ConfigError, SchemaError
from zenflock.frames import GeodeticOrigin
from zenflock.mav import codec
from zenflock.mav.codec import MavlinkError, VehicleMode
from zenflock.mav.ports import COMP_AUTOPILOT, COMP_ONBOARD, PortPlan, system_id

ORIGIN = GeodeticOrigin(lat_deg=47.397742, lon_deg=8.545594, alt_m=488.0)
F32_REL = 2.0**-23  # float32 relative precision


def wire(msg, *, sysid: int = 3, compid: int = COMP_AUTOPILOT):
    """Pack msg as (sysid, compid) and decode the bytes with a fresh parser."""
    buf = codec.pack(msg, codec.new_mavlink(sysid, compid))
    out = codec.decode(buf)
    assert len(out) == 1 and out[0].get_type() == msg.get_type()
    assert out[0].get_srcSystem() == sysid and out[0].get_srcComponent() == compid
    return out[0]


# ------------------------------------------------------------------ ports


def test_port_plan_defaults_and_offset() -> None:
    """GIVEN the default plan and one shifted by 1000
    WHEN asking for vehicle 1, 10 and 254's ports
    THEN they are 14600+k / 15600+k / 14550, shifted by the offset, never colliding."""
    p = PortPlan()
    assert (p.vehicle_port(1), p.agent_port(1), p.gcs_stream_port) == (14601, 15601, 14550)
    assert p.vehicle_port(10) == 14610 and p.agent_port(254) == 15854
    q = PortPlan(port_offset=1000)
    assert (q.vehicle_port(1), q.agent_port(1), q.gcs_stream_port) == (15601, 16601, 15550)
    ports = {p.vehicle_port(k) for k in range(1, 255)} | {p.agent_port(k) for k in range(1, 255)}
    assert len(ports) == 508 and p.gcs_stream_port not in ports
    assert system_id(7) == 7


def test_port_plan_validation() -> None:
    """GIVEN bad vehicle numbers, overlapping bases or ports off the range
    WHEN used
    THEN ConfigError (a ValueError) names the field."""
    for bad in (0, 255, -1, True):
        with pytest.raises(ConfigError, match="uav_id"):
            PortPlan().vehicle_port(bad)
    with pytest.raises(ConfigError, match="agent_base"):
        PortPlan(vehicle_base=14600, agent_base=14700)
    with pytest.raises(ConfigError, match="gcs_port"):
        PortPlan(vehicle_base=14540)  # PX4-style base reaches 14550 at the tenth vehicle
    with pytest.raises(ConfigError):
        PortPlan(port_offset=60000)
    with pytest.raises(ValueError):
        PortPlan(vehicle_base=100)


# ------------------------------------------------------------------ heartbeats


def test_agent_heartbeat() -> None:
    """GIVEN the agent's heartbeat
    WHEN sent from component 191 and parsed
    THEN it is an onboard controller with MAV_AUTOPILOT_INVALID and no vehicle mode."""
    hb = codec.parse_heartbeat(wire(codec.build_agent_heartbeat(), compid=COMP_ONBOARD))
    assert hb.is_onboard_controller
    assert hb.autopilot == codec.mavlink2.MAV_AUTOPILOT_INVALID
    assert hb.vehicle_mode is None


@pytest.mark.parametrize("mode", list(VehicleMode))
def test_vehicle_heartbeat_modes(mode: VehicleMode) -> None:
    """GIVEN each vehicle mode
    WHEN the bridge's heartbeat goes over the wire
    THEN it is a fixed wing with a real autopilot, the mode reads back, and failsafe hold
    shows as MAV_STATE_CRITICAL."""
    hb = codec.parse_heartbeat(wire(codec.build_vehicle_heartbeat(mode)))
    assert hb.mav_type == codec.mavlink2.MAV_TYPE_FIXED_WING
    assert hb.autopilot != codec.mavlink2.MAV_AUTOPILOT_INVALID
    assert hb.vehicle_mode is mode
    assert (hb.system_status == codec.mavlink2.MAV_STATE_CRITICAL) == (mode is VehicleMode.HOLD)


# ------------------------------------------------------------------ setpoints


def test_accel_setpoint_round_trip_float32_exact() -> None:
    """GIVEN random ENU acceleration setpoints
    WHEN ENU -> SET_POSITION_TARGET_LOCAL_NED (bytes) -> ENU
    THEN components match within float32 precision, the stamp to the ms, with
    type_mask 3135 and MAV_FRAME_LOCAL_NED on the wire."""
    rng = np.random.default_rng(3)
    for i in range(100):
        ax, ay, ah = (float(v) for v in rng.normal(0.0, 5.0, 3))
        sp = AccelSetpoint(stamp_s=0.05 * i, ax_mps2=ax, ay_mps2=ay, ah_mps2=ah)
        m = wire(codec.build_accel_setpoint(sp, target_system=3), compid=COMP_ONBOARD)
        assert m.type_mask == 3135 and m.coordinate_frame == 1
        assert m.afx == pytest.approx(ay, rel=F32_REL)  # north
        assert m.afz == pytest.approx(-ah, rel=F32_REL)  # down
        back = codec.parse_accel_setpoint(m, own_system=3)
        assert back.stamp_s == pytest.approx(sp.stamp_s, abs=5e-4)
        for a, b in ((back.ax_mps2, ax), (back.ay_mps2, ay), (back.ah_mps2, ah)):
            assert a == pytest.approx(b, rel=F32_REL, abs=1e-30)
    assert codec.parse_accel_setpoint(m, own_system=3).stamp_s == pytest.approx(4.95)


def test_accel_setpoint_validation() -> None:
    """GIVEN setpoints for another vehicle, another frame, another mask, or NaN
    WHEN parsed
    THEN MavlinkError (a SchemaError) names the offending field."""
    sp = AccelSetpoint(stamp_s=1.0, ax_mps2=1.0, ay_mps2=2.0, ah_mps2=0.5)
    m = wire(codec.build_accel_setpoint(sp, target_system=4))
    with pytest.raises(MavlinkError, match="target_system"):
        codec.parse_accel_setpoint(m, own_system=3)
    m.target_system, m.coordinate_frame = 3, 8  # MAV_FRAME_BODY_NED
    with pytest.raises(MavlinkError, match="coordinate_frame"):
        codec.parse_accel_setpoint(m, own_system=3)
    m.coordinate_frame, m.type_mask = 1, 0b110111111000  # position only
    with pytest.raises(SchemaError, match="type_mask"):
        codec.parse_accel_setpoint(m, own_system=3)
    m.type_mask, m.afz = 3135, math.nan
    with pytest.raises(ValueError, match="afz"):
        codec.parse_accel_setpoint(m, own_system=3)
    with pytest.raises(MavlinkError, match="ah_mps2"):
        codec.build_accel_setpoint(
            AccelSetpoint(stamp_s=0.0, ax_mps2=0.0, ay_mps2=0.0, ah_mps2=math.inf), target_system=3
        )
    with pytest.raises(MavlinkError, match="time_boot_ms"):
        codec.build_accel_setpoint(
            AccelSetpoint(stamp_s=-1.0, ax_mps2=0.0, ay_mps2=0.0, ah_mps2=0.0), target_system=3
        )
    with pytest.raises(MavlinkError, match="mavpackettype"):
        codec.parse_accel_setpoint(wire(codec.build_agent_heartbeat()), own_system=3)


# ------------------------------------------------------------------ sensors


def test_gps_fix_round_trip_within_quantisation() -> None:
    """GIVEN GPS fixes up to 10 km from the origin
    WHEN GpsFix -> HIL_GPS (bytes) -> GpsFix
    THEN position is within the 1e-7 deg / mm quantisation (<= 0.6 cm horizontally,
    0.5 mm up), velocity within 0.5 cm/s, accuracies within 0.5 cm, stamp to the us."""
    rng = np.random.default_rng(5)
    half_lsb_m = 0.5e-7 * math.radians(1.0) * ORIGIN.meridian_radius_m * (1 + 1e-6)
    for i in range(100):
        x, y = (float(v) for v in rng.uniform(-10_000, 10_000, 2))
        vx, vy, vh = (float(v) for v in rng.normal(0.0, 30.0, 3))
        fix = GpsFix(
            stamp_s=0.2 * i + 1e-6 * i,
            x_m=x,
            y_m=y,
            h_m=float(rng.uniform(0, 1500)),
            vx_mps=vx,
            vy_mps=vy,
            vh_mps=vh,
            hacc_m=1.234,
            vacc_m=2.5,
            sacc_mps=0.1,
        )
        m = wire(codec.build_hil_gps(fix, ORIGIN))
        assert m.fix_type == 3 and m.satellites_visible > 0
        back = codec.parse_hil_gps(m, ORIGIN, sacc_mps=0.1)
        assert back.fix_ok and back.is_finite()
        assert back.stamp_s == pytest.approx(fix.stamp_s, abs=5e-7)
        assert abs(back.y_m - fix.y_m) <= half_lsb_m
        assert abs(back.x_m - fix.x_m) <= half_lsb_m  # lon LSB is shorter (cos lat)
        assert abs(back.h_m - fix.h_m) <= 0.0005 + 1e-9
        for a, b in ((back.vx_mps, vx), (back.vy_mps, vy), (back.vh_mps, vh)):
            assert abs(a - b) <= 0.005 + 1e-9
        assert back.hacc_m == pytest.approx(1.23) and back.vacc_m == pytest.approx(2.5)
        assert back.sacc_mps == 0.1


def test_gps_dropout() -> None:
    """GIVEN a fix without a 3D solution (with and without numbers in it)
    WHEN sent as HIL_GPS
    THEN fix_type is 0 with no satellites and the parsed fix says fix_ok False."""
    lost = GpsFix(1.0, math.nan, math.nan, math.nan, 0, 0, 0, math.inf, math.inf, 0.1, fix_ok=False)
    m = wire(codec.build_hil_gps(lost, ORIGIN))
    assert m.fix_type == 0 and m.satellites_visible == 0
    assert not codec.parse_hil_gps(m, ORIGIN, sacc_mps=0.1).fix_ok
    stale = GpsFix(2.0, 10, 20, 30, 1, 2, 3, 5.0, 8.0, 0.1, fix_ok=False)
    m = wire(codec.build_hil_gps(stale, ORIGIN))
    assert m.fix_type == 0 and not codec.parse_hil_gps(m, ORIGIN, sacc_mps=0.1).fix_ok


def test_baro_round_trip() -> None:
    """GIVEN a baro altitude of 600.123 m over an origin at 488 m MSL
    WHEN BaroAltitude -> ALTITUDE -> BaroAltitude
    THEN amsl is 1088.123 m, local is 600.123 m, and h comes back within float32
    precision of ~1 km (0.1 mm)."""
    b = BaroAltitude(stamp_s=3.25, h_m=600.123, sigma_m=0.1)
    m = wire(codec.build_altitude(b, ORIGIN))
    assert m.altitude_amsl == pytest.approx(1088.123, abs=1e-4)
    assert m.altitude_local == pytest.approx(600.123, abs=1e-4)
    back = codec.parse_altitude(m, ORIGIN, sigma_m=0.1)
    assert back.stamp_s == 3.25 and back.sigma_m == 0.1
    assert back.h_m == pytest.approx(600.123, abs=1e-4)
    m.altitude_amsl = math.nan
    with pytest.raises(MavlinkError, match="altitude_amsl"):
        codec.parse_altitude(m, ORIGIN, sigma_m=0.1)


@pytest.mark.parametrize("heading_deg", [0.0, 45.0, 179.9, 180.0, 270.5, 359.99])
def test_attitude_round_trip(heading_deg: float) -> None:
    """GIVEN a heading measurement and a turning, climbing airframe
    WHEN HeadingMeas -> ATTITUDE -> HeadingMeas
    THEN heading comes back within 1e-4 deg (mod 360), yaw is NED radians, and roll
    follows the coordinated-turn law phi = atan(V psi_dot / g)."""
    roll = codec.fixed_wing_roll_rad(56.0, 12.0)
    assert math.degrees(roll) == pytest.approx(50.1, abs=0.1)  # 56 m/s at 12 deg/s
    pitch = codec.flight_path_rad(2.0, 56.0)
    h = HeadingMeas(stamp_s=7.5, heading_deg=heading_deg, sigma_deg=1.0)
    m = wire(codec.build_attitude(h, roll_rad=roll, pitch_rad=pitch, yaw_rate_rps=math.radians(12)))
    assert abs(m.yaw) <= math.pi + 1e-6  # float32(pi) is a hair above pi
    assert m.roll == pytest.approx(roll, rel=1e-6)
    back = codec.parse_attitude(m, sigma_deg=1.0)
    assert back.stamp_s == 7.5
    assert 0.0 <= back.heading_deg < 360.0
    assert abs((back.heading_deg - heading_deg + 180.0) % 360.0 - 180.0) < 1e-4


def test_vfr_hud_round_trip() -> None:
    """GIVEN an airspeed measurement
    WHEN AirspeedMeas -> VFR_HUD -> AirspeedMeas (VFR_HUD has no time field)
    THEN airspeed comes back within float32 precision, stamped with the tick given;
    a negative airspeed is rejected."""
    a = AirspeedMeas(stamp_s=4.0, airspeed_mps=56.37, sigma_mps=0.3)
    m = wire(
        codec.build_vfr_hud(a, groundspeed_mps=55.0, heading_deg=359.7, alt_m=1088.0, climb_mps=0.5)
    )
    assert m.heading == 0  # rounded, wrapped
    back = codec.parse_vfr_hud(m, stamp_s=4.0, sigma_mps=0.3)
    assert back.airspeed_mps == pytest.approx(56.37, rel=F32_REL) and back.stamp_s == 4.0
    m.airspeed = -1.0
    with pytest.raises(MavlinkError, match="airspeed"):
        codec.parse_vfr_hud(m, stamp_s=4.0, sigma_mps=0.3)


# ------------------------------------------------------------------ traffic (ADSB_VEHICLE)

ADSB = codec.mavlink2
TRAFFIC_SIGMAS = {"pos_sigma_m": 1.5, "alt_sigma_m": 3.0}


def _report(uav_id: int = 3, **kw: float) -> TrafficReport:
    base = {"stamp_s": 12.0, "x_m": 150.25, "y_m": -3200.5, "h_m": 601.75, "vx_mps": 3.0, "vy_mps": 55.9,
            "vh_mps": -0.45, **TRAFFIC_SIGMAS}
    return TrafficReport(uav_id=uav_id, **{**base, **kw})


def test_adsb_vehicle_fields_as_common_xml_defines_them() -> None:
    """GIVEN UAV 3's broadcast at 601.75 m over an origin at 488 m MSL, flying 3 m/s east,
    55.9 m/s north and sinking 0.45 m/s
    WHEN built as ADSB_VEHICLE and sent through real bytes
    THEN ICAO_address 3, callsign "UAV3", altitude (ASL, mm) 1089750 geometric, heading the
    course over ground in cdeg, hor_velocity cm/s, ver_velocity cm/s up positive, emitter
    UAV, tslc 0, flags coords|altitude|heading|velocity|callsign."""
    m = wire(codec.build_adsb_vehicle(_report(), ORIGIN), sysid=2)
    assert m.ICAO_address == 3 and m.callsign == "UAV3"
    assert m.altitude_type == ADSB.ADSB_ALTITUDE_TYPE_GEOMETRIC and m.altitude == 1_089_750
    assert m.heading == round(math.degrees(math.atan2(3.0, 55.9)) * 100.0)
    assert m.hor_velocity == round(math.hypot(3.0, 55.9) * 100.0) and m.ver_velocity == -45
    assert m.emitter_type == ADSB.ADSB_EMITTER_TYPE_UAV and m.tslc == 0 and m.squawk == 0
    assert m.flags == (ADSB.ADSB_FLAGS_VALID_COORDS | ADSB.ADSB_FLAGS_VALID_ALTITUDE | ADSB.ADSB_FLAGS_VALID_HEADING
                       | ADSB.ADSB_FLAGS_VALID_VELOCITY | ADSB.ADSB_FLAGS_VALID_CALLSIGN)
    lat, lon, _ = ORIGIN.local_to_geodetic(150.25, -3200.5, 601.75)
    assert (m.lat, m.lon) == (round(lat * 1e7), round(lon * 1e7))


def test_adsb_vehicle_round_trip_within_quantisation() -> None:
    """GIVEN broadcasts up to 10 km from the origin, any course, speeds up to ~60 m/s
    WHEN TrafficReport -> ADSB_VEHICLE (bytes) -> TrafficReport
    THEN the id comes back, position within the 1e-7 deg / mm quantisation, horizontal
    velocity within the cm/s speed and cdeg course quantisation, vertical within 0.5 cm/s,
    the stamp is the receiver's and the accuracies its configuration."""
    rng = np.random.default_rng(11)
    half_lsb_m = 0.5e-7 * math.radians(1.0) * ORIGIN.meridian_radius_m * (1 + 1e-6)
    for i in range(200):
        x, y = (float(v) for v in rng.uniform(-10_000, 10_000, 2))
        course = float(rng.uniform(0.0, 2.0 * math.pi))
        speed = float(rng.uniform(0.0, 60.0)) if i else 0.0
        rep = _report(uav_id=int(rng.integers(1, 255)), x_m=x, y_m=y, h_m=float(rng.uniform(0, 1500)),
                      vx_mps=speed * math.sin(course), vy_mps=speed * math.cos(course),
                      vh_mps=float(rng.normal(0.0, 5.0)))
        m = wire(codec.build_adsb_vehicle(rep, ORIGIN))
        back = codec.parse_adsb_vehicle(m, ORIGIN, stamp_s=7.5, **TRAFFIC_SIGMAS)
        assert back.is_finite() and back.uav_id == rep.uav_id
        assert back.stamp_s == 7.5 and (back.pos_sigma_m, back.alt_sigma_m) == (1.5, 3.0)
        assert abs(back.y_m - rep.y_m) <= half_lsb_m
        assert abs(back.x_m - rep.x_m) <= half_lsb_m  # lon LSB is shorter (cos lat)
        assert abs(back.h_m - rep.h_m) <= 0.0005 + 1e-9
        # speed to 0.5 cm/s, course to 0.005 deg (cross-track speed * 0.005 deg in rad)
        tol = 0.005 + speed * math.radians(0.005) + 1e-9
        assert math.hypot(back.vx_mps - rep.vx_mps, back.vy_mps - rep.vy_mps) <= tol
        assert abs(back.vh_mps - rep.vh_mps) <= 0.005 + 1e-9


def test_adsb_vehicle_tslc_ages_the_stamp() -> None:
    """GIVEN an ADSB_VEHICLE that its autopilot says is 2 s old (tslc 2)
    WHEN parsed on arrival at 20 s
    THEN the report is stamped 18 s."""
    m = wire(codec.build_adsb_vehicle(_report(), ORIGIN))
    m.tslc = 2
    assert codec.parse_adsb_vehicle(m, ORIGIN, stamp_s=20.0, **TRAFFIC_SIGMAS).stamp_s == 18.0


@pytest.mark.parametrize(("field", "value"), [
    ("lat", math.nan), ("lon", math.inf), ("altitude", math.nan), ("heading", math.nan),
    ("hor_velocity", math.inf), ("ver_velocity", math.nan), ("tslc", math.nan),
    ("lat", 900_000_001), ("lon", -1_800_000_001), ("heading", 36000), ("hor_velocity", 65535),
    ("ICAO_address", 0), ("ICAO_address", 255), ("ICAO_address", 0xABCDEF),
    ("altitude_type", ADSB.ADSB_ALTITUDE_TYPE_PRESSURE_QNH), ("callsign", "UAV7"),
    ("flags", ADSB.ADSB_FLAGS_VALID_ALTITUDE | ADSB.ADSB_FLAGS_VALID_HEADING | ADSB.ADSB_FLAGS_VALID_VELOCITY),
    ("flags", ADSB.ADSB_FLAGS_VALID_COORDS | ADSB.ADSB_FLAGS_VALID_HEADING | ADSB.ADSB_FLAGS_VALID_VELOCITY),
    ("flags", ADSB.ADSB_FLAGS_VALID_COORDS | ADSB.ADSB_FLAGS_VALID_ALTITUDE | ADSB.ADSB_FLAGS_VALID_VELOCITY),
    ("flags", ADSB.ADSB_FLAGS_VALID_COORDS | ADSB.ADSB_FLAGS_VALID_ALTITUDE | ADSB.ADSB_FLAGS_VALID_HEADING),
    ("flags", 0),
])
def test_adsb_vehicle_malformed_is_refused_naming_the_field(field: str, value: object) -> None:
    """GIVEN a received ADSB_VEHICLE with one bad field: non-finite or out of range, an id
    that is not a UAV's (0, 255, a manned aircraft's 24-bit address), a barometric (QNH)
    altitude, a callsign that is not its id's, or flags without valid coordinates,
    altitude, heading or velocity
    WHEN parsed
    THEN MavlinkError (a SchemaError) names that field."""
    m = wire(codec.build_adsb_vehicle(_report(), ORIGIN))
    setattr(m, field, value)
    with pytest.raises(MavlinkError, match=field) as ei:
        codec.parse_adsb_vehicle(m, ORIGIN, stamp_s=1.0, **TRAFFIC_SIGMAS)
    assert isinstance(ei.value, SchemaError)
    assert ei.value.schema == "ADSB_VEHICLE" and field in ei.value.field


def test_adsb_vehicle_callsign_may_be_absent_and_wrong_types_are_refused() -> None:
    """GIVEN an ADSB_VEHICLE without the callsign flag (any callsign), a HIL_GPS, and a
    report that does not fit the message
    WHEN parsed / built
    THEN the first is accepted, the others refused naming the field."""
    m = wire(codec.build_adsb_vehicle(_report(), ORIGIN))
    m.flags &= ~ADSB.ADSB_FLAGS_VALID_CALLSIGN
    m.callsign = ""
    assert codec.parse_adsb_vehicle(m, ORIGIN, stamp_s=1.0, **TRAFFIC_SIGMAS).uav_id == 3
    gps = wire(codec.build_hil_gps(GpsFix(1.0, 0, 0, 600, 0, 56, 0, 1, 2, 0.1), ORIGIN))
    with pytest.raises(MavlinkError, match="mavpackettype"):
        codec.parse_adsb_vehicle(gps, ORIGIN, stamp_s=1.0, **TRAFFIC_SIGMAS)
    with pytest.raises(MavlinkError, match="stamp_s"):
        codec.parse_adsb_vehicle(m, ORIGIN, stamp_s=math.nan, **TRAFFIC_SIGMAS)
    for bad, fld in ((_report(x_m=math.nan), "x_m"), (_report(vh_mps=math.inf), "vh_mps"),
                     (_report(uav_id=0), "ICAO_address"), (_report(uav_id=300), "ICAO_address"),
                     (_report(vh_mps=400.0), "ver_velocity"), (_report(vx_mps=700.0), "hor_velocity")):
        with pytest.raises(MavlinkError, match=fld):
            codec.build_adsb_vehicle(bad, ORIGIN)


# ------------------------------------------------------------------ GCS stream


def test_global_position_int_for_gcs() -> None:
    """GIVEN a state 1 km north, 2 km east, 600 m up, flying east at 56 m/s, climbing
    WHEN encoded as GLOBAL_POSITION_INT
    THEN lat/lon map back to the local point, alt is MSL and relative_alt above home,
    velocity is NED cm/s and hdg 90 deg."""
    s = KinematicState(
        uav_id=2,
        stamp_s=9.0,
        x_m=2000.0,
        y_m=1000.0,
        h_m=600.0,
        vx_mps=56.0,
        vy_mps=0.0,
        vh_mps=1.5,
    )
    m = wire(codec.build_global_position_int(s, ORIGIN), sysid=2)
    x, y, h = ORIGIN.geodetic_to_local(m.lat * 1e-7, m.lon * 1e-7, m.alt / 1000)
    assert (x, y, h) == pytest.approx((2000.0, 1000.0, 600.0), abs=0.01)
    assert m.relative_alt == 600_000 and m.alt == 1_088_000
    assert (m.vx, m.vy, m.vz) == (0, 5600, -150)
    assert m.hdg == 9000 and m.time_boot_ms == 9000


def test_gps_raw_int_for_gcs() -> None:
    """GIVEN a good fix and a dropout
    WHEN encoded as GPS_RAW_INT
    THEN the fix has fix_type 3 and accuracies in mm, the dropout fix_type 1."""
    fix = GpsFix(1.0, 10.0, 20.0, 30.0, 0.0, 10.0, 0.0, 1.5, 2.0, 0.1)
    m = wire(codec.build_gps_raw_int(fix, ORIGIN))
    assert m.fix_type == 3 and m.h_acc == 1500 and m.v_acc == 2000 and m.vel_acc == 100
    assert m.vel == 1000 and m.cog == 0
    lost = GpsFix(1.0, 10.0, 20.0, 30.0, 0.0, 10.0, 0.0, 1.5, 2.0, 0.1, fix_ok=False)
    assert wire(codec.build_gps_raw_int(lost, ORIGIN)).fix_type == 1


def test_sys_status_bits_consistent() -> None:
    """GIVEN SYS_STATUS normal and during a GPS dropout
    WHEN sent
    THEN present = enabled = {gyro, accel, mag, abs pressure, GPS}, health equals them
    (less GPS in a dropout), never all zero."""
    mm = codec.mavlink2
    expected = (
        mm.MAV_SYS_STATUS_SENSOR_3D_GYRO
        | mm.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | mm.MAV_SYS_STATUS_SENSOR_3D_MAG
        | mm.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        | mm.MAV_SYS_STATUS_SENSOR_GPS
    )
    m = wire(codec.build_sys_status())
    assert codec.sensor_bits_consistent(m)
    assert (
        m.onboard_control_sensors_present
        == m.onboard_control_sensors_enabled
        == m.onboard_control_sensors_health
        == expected
    )
    d = wire(codec.build_sys_status(gps_healthy=False))
    assert codec.sensor_bits_consistent(d)
    assert d.onboard_control_sensors_health == expected & ~mm.MAV_SYS_STATUS_SENSOR_GPS
    d.onboard_control_sensors_present = 0
    assert not codec.sensor_bits_consistent(d)


def test_decode_garbage_never_raises() -> None:
    """GIVEN garbage, a truncated packet and a packet with a broken CRC
    WHEN decoded
    THEN only BAD_DATA items (or nothing) come out, no exception."""
    good = codec.pack(codec.build_agent_heartbeat(), codec.new_mavlink(1, 191))
    broken = bytearray(good)
    broken[-1] ^= 0xFF
    for junk in (b"\x00\x01garbage\xff", bytes(good[:7]), bytes(broken), b"", bytes(range(256))):
        out = codec.decode(junk)
        assert all(m.get_type() == "BAD_DATA" for m in out)
    assert codec.message_types(codec.decode(good + good)) == ["HEARTBEAT", "HEARTBEAT"]
