"""codec.as_received: what the in-process harness gives its agents is what pymavlink gives
the agent processes.

GIVEN every MAVLink message the bridge builds for the agents over 3 s of the default
scenario (HIL_GPS, ALTITUDE, ATTITUDE, VFR_HUD, ADSB_VEHICLE, SYSTEM_TIME) and setpoints
as the agents build them (SET_POSITION_TARGET_LOCAL_NED, seeded random accelerations)
WHEN each is packed and decoded by pymavlink, and passed through `codec.as_received`
THEN every field of the two is equal (float fields to the bit: float32 on the wire), and
the parse functions the agents and the bridge run give equal results from both.
"""

from __future__ import annotations

import math
import struct

import numpy as np

from onboard.core.types import AccelSetpoint
from sim_bridge.autopilot_mav import sensor_messages, system_time, traffic_messages
from sim_bridge.world import World
from zenflock.config import load_scenario
from zenflock.frames import GeodeticOrigin
from zenflock.mav import codec


def _fields(msg) -> dict:
    return {n: getattr(msg, n) for n in msg.fieldnames}


def _bits_equal(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return struct.pack("<d", float(a)) == struct.pack("<d", float(b)) or (math.isnan(a) and math.isnan(b))
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_bits_equal(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def test_as_received_equals_pack_then_decode() -> None:
    sc = load_scenario("default")
    world = World(sc, seed=sc.seed)
    origin = GeodeticOrigin(lat_deg=sc.origin.lat_deg, lon_deg=sc.origin.lon_deg, alt_m=sc.origin.alt_m)
    mav = codec.new_mavlink(1, 1)
    rng = np.random.default_rng(12)
    built = []
    for k in range(151):
        t = k * 0.02
        for uid in world.ids:
            msgs, _ = sensor_messages(world, uid, t, stamp_s=t, boot_s=round(t * 1000) / 1000, origin=origin)
            built += msgs
        built += [m for _, m in traffic_messages(world.traffic(t), origin)]
        built.append(system_time(t))
        a = rng.normal(0.0, 3.0, 3)
        built.append(codec.build_accel_setpoint(AccelSetpoint(stamp_s=t, ax_mps2=a[0], ay_mps2=a[1], ah_mps2=a[2]),
                                                target_system=2))
        world.step(0.02)
    types = {m.get_type() for m in built}
    assert types == {"HIL_GPS", "ALTITUDE", "ATTITUDE", "VFR_HUD", "ADSB_VEHICLE", "SYSTEM_TIME",
                     "SET_POSITION_TARGET_LOCAL_NED"}
    rounded = 0
    for m in built:
        (wire,) = codec.decode(codec.pack(m, mav))
        built_fields = _fields(m)
        got = codec.as_received(m)
        assert _fields(codec.as_received(got)) == _fields(got)  # idempotent
        fw, fg = _fields(wire), _fields(got)
        bad = {n: (fw[n], fg[n]) for n in fw if not _bits_equal(fw[n], fg[n])}
        assert not bad, (m.get_type(), bad)
        rounded += any(isinstance(v, float) and v != built_fields[n] for n, v in fg.items())
    assert rounded > 100  # float32 rounding really happened (the built values are float64)
    # the parse the receivers run gives the same from both
    a = rng.normal(0.0, 3.0, 3)
    sp = codec.build_accel_setpoint(AccelSetpoint(stamp_s=1.0, ax_mps2=a[0], ay_mps2=a[1], ah_mps2=a[2]),
                                    target_system=2)
    (wire,) = codec.decode(codec.pack(sp, mav))
    assert codec.parse_accel_setpoint(codec.as_received(sp), own_system=2) == codec.parse_accel_setpoint(
        wire, own_system=2)


def test_arduplane_profile_messages_as_received_equal_pack_then_decode() -> None:
    """The arduplane profile's messages too: GPS_RAW_INT, GLOBAL_POSITION_INT and
    SET_ATTITUDE_TARGET, whose float array q sits at another place on the wire than in
    the declaration (array lengths are in wire order)."""
    from onboard.core.output_profile import AttitudeTarget
    from sim_bridge.autopilot_mav import arduplane_sensor_messages

    sc = load_scenario("default")
    world = World(sc, seed=sc.seed)
    origin = GeodeticOrigin(lat_deg=sc.origin.lat_deg, lon_deg=sc.origin.lon_deg, alt_m=sc.origin.alt_m)
    mav = codec.new_mavlink(1, 1)
    rng = np.random.default_rng(13)
    built, fix = [], None
    for k in range(51):
        t = k * 0.02
        msgs, f = arduplane_sensor_messages(world, 1, t, stamp_s=t, boot_s=round(t * 1000) / 1000, origin=origin,
                                            last_fix=fix)
        fix = f or fix
        built += msgs
        r, p, y = rng.uniform(-40.0, 40.0, 3)
        built.append(codec.build_attitude_target(
            AttitudeTarget(stamp_s=t, roll_deg=r, pitch_deg=p, yaw_deg=y + 180.0, thrust=rng.uniform(0.0, 1.0)),
            target_system=1))
        world.step(0.02)
    assert {"GPS_RAW_INT", "GLOBAL_POSITION_INT", "SET_ATTITUDE_TARGET"} <= {m.get_type() for m in built}
    for m in built:
        (wire,) = codec.decode(codec.pack(m, mav))
        fw, fg = _fields(wire), _fields(codec.as_received(m))
        bad = {n: (fw[n], fg[n]) for n in fw if not _bits_equal(fw[n], fg[n])}
        assert not bad, (m.get_type(), bad)
