"""The agent's ArduPlane profile end to end without processes: what a real ArduPlane would
stream for the World's samples (sim_bridge.autopilot_mav.arduplane_sensor_messages), the
agent's input profile (zenflock.mav.sensor_input, profile "arduplane"), and the agent's
output path and flag (onboard.agent --autopilot)."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from onboard.agent import OnboardAgent, arduplane_stream_rates, build_parser, options_from_args
from onboard.core.measurements import AirspeedMeas, BaroAltitude, GpsFix, HeadingMeas, TrafficReport
from onboard.core.output_profile import AttitudeTarget
from onboard.core.types import KinematicState
from sim_bridge.autopilot_mav import arduplane_sensor_messages, sensor_messages, system_time
from sim_bridge.world import World
from tests.helpers_procs import REPO_ROOT
from zenflock.config import load_scenario
from zenflock.frames import GeodeticOrigin
from zenflock.mav import ardupilot, codec
from zenflock.mav.codec import ArduPlaneMode, as_received
from zenflock.mav.sensor_input import SensorInput

SC = load_scenario("default")
ORIGIN = GeodeticOrigin(lat_deg=SC.origin.lat_deg, lon_deg=SC.origin.lon_deg, alt_m=SC.origin.alt_m)
DT = 1.0 / SC.control_rate_hz
UID = 2
STAND_IN_TO_ARDUPLANE = {"HIL_GPS": "GPS_RAW_INT", "ALTITUDE": "GLOBAL_POSITION_INT", "ATTITUDE": "ATTITUDE",
                         "VFR_HUD": "VFR_HUD"}


class Core:
    """What SensorInput feeds: the measurements and traffic reports, in order."""

    def __init__(self) -> None:
        self.measurements: list[Any] = []
        self.traffic: list[Any] = []

    def on_measurement(self, m: Any) -> None:
        self.measurements.append(m)

    def on_traffic(self, rep: Any) -> None:
        self.traffic.append(rep)


def sensor_input(profile: str, core: Core, *, lockstep: bool = True, now_s: Any = lambda: 0.0) -> SensorInput:
    return SensorInput(core, origin=ORIGIN, sensors=SC.sensors, uav_ids=SC.uav_ids, lockstep=lockstep,
                       now_s=now_s, profile=profile)  # type: ignore[arg-type]


def fly(profile: str, seconds: float, *, scenario: Any = SC) -> tuple[World, Core, SensorInput, list[list[str]]]:
    """Lockstep ticks of a World without setpoints, uid's messages of the profile through
    as_received into SensorInput, SYSTEM_TIME closing each batch; per tick the types sent."""
    world = World(scenario, seed=7)
    core = Core()
    si = sensor_input(profile, core)
    last_fix: GpsFix | None = None
    types: list[list[str]] = []
    for k in range(round(seconds / DT)):
        t = k * DT
        boot_s = round(t * 1000.0) / 1000.0
        if profile == "arduplane":
            batch, fix = arduplane_sensor_messages(world, UID, t, stamp_s=t, boot_s=boot_s, origin=ORIGIN,
                                                   last_fix=last_fix)
            last_fix = fix if fix is not None else last_fix
        else:
            batch, _ = sensor_messages(world, UID, t, stamp_s=t, boot_s=boot_s, origin=ORIGIN)
        types.append([m.get_type() for m in batch])
        for m in batch:
            si.feed(as_received(m))
        si.feed(system_time(t))
        world.step(DT)
    return world, core, si, types


def by_type(ms: list[Any]) -> dict[type, list[Any]]:
    out: dict[type, list[Any]] = {}
    for m in ms:
        out.setdefault(type(m), []).append(m)
    return out


def test_arduplane_stream_carries_the_same_samples_as_the_stand_ins() -> None:
    """GIVEN two Worlds of the same seed WHEN 4 s of ticks go out as the stand-in's messages
    to the default profile and as an ArduPlane's to the "arduplane" profile THEN the same
    messages in the same order (GPS_RAW_INT for HIL_GPS, GLOBAL_POSITION_INT for ALTITUDE),
    the sensors' random streams end in the same state (no draw more, none less), and the
    measurements agree within the fields' quantisation: GPS position 1 cm, ground velocity
    1.5 cm/s (vel / cog), baro 1 mm, heading and airspeed exactly; a fix's vertical speed is
    (to 1 cm/s) the vz of the GLOBAL_POSITION_INT of its batch, which carries its own vh, or,
    where the batch has none (a fix between two baro samples), of the latest one before it,
    which carries the previous fix's."""
    w_s, core_s, si_s, types_s = fly("stand-in", 4.0)
    w_a, core_a, si_a, types_a = fly("arduplane", 4.0)
    assert [[STAND_IN_TO_ARDUPLANE[t] for t in tick] for tick in types_s] == types_a
    assert w_s.sensors[UID]._rng.bit_generator.state == w_a.sensors[UID]._rng.bit_generator.state
    s, a = by_type(core_s.measurements), by_type(core_a.measurements)
    assert {k: len(v) for k, v in s.items()} == {k: len(v) for k, v in a.items()}
    assert len(s[GpsFix]) == 40 and len(s[BaroAltitude]) == 100
    with_baro = [("GLOBAL_POSITION_INT" in tick) for tick in types_a if "GPS_RAW_INT" in tick]
    assert any(with_baro) and not all(with_baro)  # 10 Hz fixes on 25 Hz baro ticks: both cases
    for i, (fs, fa) in enumerate(zip(s[GpsFix], a[GpsFix], strict=True)):
        vh_from = fs if with_baro[i] else s[GpsFix][i - 1]
        assert abs(fa.vh_mps - vh_from.vh_mps) < 0.01
        assert fa.stamp_s == pytest.approx(fs.stamp_s, abs=1e-6) and fa.fix_ok
        assert abs(fa.x_m - fs.x_m) < 0.01 and abs(fa.y_m - fs.y_m) < 0.01 and abs(fa.h_m - fs.h_m) < 0.002
        assert abs(fa.vx_mps - fs.vx_mps) < 0.015 and abs(fa.vy_mps - fs.vy_mps) < 0.015
        assert (fa.hacc_m, fa.vacc_m) == pytest.approx((fs.hacc_m, fs.vacc_m), abs=0.005)
    for bs, ba in zip(s[BaroAltitude], a[BaroAltitude], strict=True):
        assert ba.stamp_s == pytest.approx(bs.stamp_s, abs=1e-9) and abs(ba.h_m - bs.h_m) < 1e-3
    assert [m.heading_deg for m in s[HeadingMeas]] == [m.heading_deg for m in a[HeadingMeas]]
    assert [m.airspeed_mps for m in s[AirspeedMeas]] == [m.airspeed_mps for m in a[AirspeedMeas]]
    assert not si_a.rejected and not si_s.rejected
    assert set(si_a.received) == set(codec.ARDUPLANE_STREAM)


def test_arduplane_profile_refuses_autopilot_inputs_counted() -> None:
    """GIVEN the stand-in's HIL_GPS and ALTITUDE WHEN fed to the "arduplane" profile THEN
    refused and counted by type, nothing reaches the core; AND GIVEN an ArduPlane's
    GPS_RAW_INT and GLOBAL_POSITION_INT to the default profile THEN ignored, as before."""
    world = World(SC, seed=3)
    batch, _ = sensor_messages(world, UID, 0.0, stamp_s=0.0, boot_s=0.0, origin=ORIGIN)
    core = Core()
    si = sensor_input("arduplane", core)
    for m in batch:
        si.feed(as_received(m))
    si.feed(system_time(0.0))
    assert si.rejected == Counter({"refused_hil_gps": 1, "refused_altitude": 1})
    assert {type(m) for m in core.measurements} == {HeadingMeas, AirspeedMeas}
    world = World(SC, seed=3)
    batch, _ = arduplane_sensor_messages(world, UID, 0.0, stamp_s=0.0, boot_s=0.0, origin=ORIGIN)
    core = Core()
    si = sensor_input("stand-in", core)
    for m in batch:
        si.feed(as_received(m))
    assert not si.rejected and {type(m) for m in core.measurements} == {HeadingMeas, AirspeedMeas}
    with pytest.raises(ValueError, match="px4"):
        sensor_input("px4", Core())


def test_a_gps_fix_waits_for_the_vz_of_its_batch() -> None:
    """GIVEN GPS_RAW_INT then GLOBAL_POSITION_INT of another fix's vz WHEN fed THEN the fix
    goes to the core with that vz, after the GLOBAL_POSITION_INT arrived; GIVEN a
    GPS_RAW_INT with no GLOBAL_POSITION_INT before the batch closes THEN refused, counted."""
    fix = GpsFix(stamp_s=1.0, x_m=0.0, y_m=0.0, h_m=600.0, vx_mps=0.0, vy_mps=56.0, vh_mps=2.0, hacc_m=1.0,
                 vacc_m=2.0, sacc_mps=0.1)
    ekf = codec.build_global_position_int(KinematicState(
        uav_id=UID, stamp_s=1.0, x_m=0.0, y_m=0.0, h_m=600.2, vx_mps=0.0, vy_mps=56.0, vh_mps=-1.25), ORIGIN)
    core = Core()
    si = sensor_input("arduplane", core)
    si.feed(as_received(codec.build_gps_raw_int(fix, ORIGIN)))
    assert core.measurements == []  # held for its vz
    si.feed(as_received(ekf))
    gps, baro = core.measurements
    assert isinstance(gps, GpsFix) and gps.vh_mps == pytest.approx(-1.25) and gps.stamp_s == 1.0
    assert isinstance(baro, BaroAltitude) and baro.h_m == pytest.approx(600.2, abs=1e-3)
    core = Core()
    si = sensor_input("arduplane", core)
    si.feed(as_received(codec.build_gps_raw_int(fix, ORIGIN)))
    si.feed(system_time(1.0))
    assert core.measurements == [] and si.rejected["gps_raw_int_no_vz"] == 1
    # a vz older than GPS_VZ_MAX_AGE_S does not complete a fix either
    core = Core()
    si = sensor_input("arduplane", core)
    si.feed(as_received(ekf))
    si.feed(as_received(codec.build_gps_raw_int(dataclasses.replace(fix, stamp_s=2.5), ORIGIN)))
    si.feed(system_time(2.5))
    assert [type(m) for m in core.measurements] == [BaroAltitude] and si.rejected["gps_raw_int_no_vz"] == 1


def test_realtime_stamps_on_receipt() -> None:
    """GIVEN realtime (the agent's clock) WHEN GPS_RAW_INT arrives at 10.0 s and its
    GLOBAL_POSITION_INT at 10.01 s THEN the fix is stamped 10.0 (its receipt), the baro 10.01."""
    clock = iter([10.0, 10.01, 10.01, 10.02])
    core = Core()
    si = sensor_input("arduplane", core, lockstep=False, now_s=lambda: next(clock))
    world = World(SC, seed=1)
    batch, _ = arduplane_sensor_messages(world, UID, 0.0, stamp_s=0.0, boot_s=0.0, origin=ORIGIN)
    gps_raw, gpi = batch[0], batch[1]
    assert (gps_raw.get_type(), gpi.get_type()) == ("GPS_RAW_INT", "GLOBAL_POSITION_INT")
    si.feed(as_received(gps_raw))
    si.feed(as_received(gpi))
    gps, baro = core.measurements
    assert isinstance(gps, GpsFix) and gps.stamp_s == 10.0
    assert isinstance(baro, BaroAltitude) and baro.stamp_s == 10.01


def test_no_position_report_before_the_first_fix() -> None:
    """GIVEN a GPS dropout over the first second WHEN an ArduPlane's stream is built THEN no
    GLOBAL_POSITION_INT (an EKF without a position reports none) until the first fix,
    then one per baro sample with that fix's position and velocity."""
    sc = dataclasses.replace(SC, sensors=dataclasses.replace(SC.sensors, gps_dropouts_s=[[0.0, 1.0]]))
    _, core, _, types = fly("arduplane", 1.5, scenario=sc)
    first_fix = next(k for k, tick in enumerate(types) if "GPS_RAW_INT" in tick)
    assert first_fix * DT > 1.0
    assert all("GLOBAL_POSITION_INT" not in tick for tick in types[:first_fix])
    assert any("GLOBAL_POSITION_INT" in tick for tick in types[first_fix:])
    assert all(isinstance(m, HeadingMeas | AirspeedMeas) for m in core.measurements[:10])


# ------------------------------------------------------------------ the agent


def test_agent_flag_help_and_a_bad_choice(tmp_path: Path) -> None:
    """GIVEN the agent's parser THEN --autopilot takes stand-in or arduplane, by default the
    profile of the UAV's plant in the scenario (point-mass: stand-in, jsbsim: arduplane);
    GIVEN `python -m onboard.agent --autopilot px4` THEN exit 2 naming the option."""
    p = build_parser()
    assert options_from_args(p.parse_args(["--uav", "1", "--insecure"])).autopilot == "stand-in"
    assert options_from_args(p.parse_args(["--uav", "1", "--insecure", "--autopilot", "arduplane"])).autopilot == "arduplane"
    jsb = tmp_path / "jsb.toml"
    jsb.write_text('plant = "jsbsim"\n' + (REPO_ROOT / "zenflock" / "scenarios" / "default.toml").read_text())
    assert options_from_args(p.parse_args(["--uav", "2", "--insecure", "--scenario", str(jsb)])).autopilot == "arduplane"
    assert "--autopilot {stand-in,arduplane}" in p.format_help()
    r = subprocess.run([sys.executable, "-m", "onboard.agent", "--uav", "1", "--autopilot", "px4"], cwd=REPO_ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "argument --autopilot: invalid choice: 'px4'" in r.stderr


class FakeLink:
    """The agent's MAVLink endpoint, recording what it sends."""

    def __init__(self) -> None:
        self.sent: list[Any] = []
        self.last_heartbeat: Any = None
        self.counters: dict[str, int] = {}

    def send(self, msg: Any) -> None:
        self.sent.append(msg)

    def batch(self) -> contextlib.AbstractContextManager[None]:
        """MavlinkEndpoint.batch: one datagram per block; here every message is recorded."""
        return contextlib.nullcontext()

    def peer_alive(self) -> bool:
        return True


def agent(autopilot: str) -> tuple[OnboardAgent, FakeLink]:
    ns = build_parser().parse_args(["--uav", str(UID), "--insecure", "--clock", "lockstep", "--autopilot", autopilot])
    a = OnboardAgent(options_from_args(ns))
    link = FakeLink()
    a.mav = link  # type: ignore[assignment]
    a._boot = 0.0
    return a, link


def test_stream_rates_and_requests_until_the_stream_arrives() -> None:
    """GIVEN an arduplane agent WHEN it requests its stream THEN one
    MAV_CMD_SET_MESSAGE_INTERVAL per message at the scenario's sensor rates (GPS 10 Hz,
    the rest 25 Hz) to component 1; once each message has come, no more requests."""
    assert arduplane_stream_rates(SC.sensors) == {"GPS_RAW_INT": 10.0, "GLOBAL_POSITION_INT": 25.0,
                                                  "ATTITUDE": 25.0, "VFR_HUD": 25.0}
    a, link = agent("arduplane")
    assert a._request_stream() == list(codec.ARDUPLANE_STREAM)
    asked = [codec.parse_message_interval_request(m, own_system=UID) for m in link.sent]
    assert asked == [(24, 100_000), (33, 40_000), (30, 40_000), (74, 40_000)]
    world = World(SC, seed=2)
    batch, _ = arduplane_sensor_messages(world, UID, 0.0, stamp_s=0.0, boot_s=0.0, origin=ORIGIN)
    for m in batch:
        a.on_mavlink(as_received(m))
    a.on_mavlink(system_time(0.0))
    link.sent.clear()
    assert a._request_stream() == [] and link.sent == [] and a.stream_requests == 4


def run_ticks(a: OnboardAgent, n: int) -> None:
    """n lockstep ticks of the agent's core on an ArduPlane's (or the stand-in's) stream
    of a World without setpoints, sending each tick's setpoint."""
    world = World(SC, seed=4)
    last: GpsFix | None = None
    for k in range(n):
        t = k * DT
        if a.arduplane:
            batch, fix = arduplane_sensor_messages(world, UID, t, stamp_s=t, boot_s=round(t * 1e3) / 1e3,
                                                   origin=ORIGIN, last_fix=last)
            last = fix or last
        else:
            batch, _ = sensor_messages(world, UID, t, stamp_s=t, boot_s=round(t * 1e3) / 1e3, origin=ORIGIN)
        for m in batch:
            a.on_mavlink(as_received(m))
        a.on_mavlink(system_time(t))
        a.core.estimate(t)
        a._send_setpoint(a.core.control(t).setpoint)
        world.step(DT)


def test_arduplane_agent_sends_attitude_targets_stamped_as_the_setpoint() -> None:
    """GIVEN an arduplane agent on an ArduPlane's stream in lockstep WHEN it runs 1 s of
    ticks THEN each tick sends one SET_ATTITUDE_TARGET, type_mask 7, time_boot_ms the
    tick's (as the setpoint is stamped), a finite attitude near level trim with a thrust
    in [0, 1], yaw the estimated heading; no acceleration setpoint; no input refused."""
    a, link = agent("arduplane")
    run_ticks(a, 50)
    targets = [m for m in link.sent if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert len(targets) == 50 and not [m for m in link.sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert [m.time_boot_ms for m in targets] == [round(k * DT * 1000) for k in range(50)]
    assert {m.type_mask for m in targets} == {7} and {m.target_system for m in targets} == {UID}
    last = codec.parse_attitude_target(targets[-1], own_system=UID)
    assert isinstance(last, AttitudeTarget)
    assert abs(last.roll_deg) < 45.0 and -25.0 <= last.pitch_deg <= 20.0 and 0.0 <= last.thrust <= 1.0
    assert abs((last.yaw_deg - a.core.estimator.heading_deg + 180.0) % 360.0 - 180.0) < 1e-3
    assert a.outer is not None and a.outer.counters["steps"] == 50 and a.outer.counters["invalid_input"] == 0
    assert not a.rejected and a.core.counters["rejected_measurements"] == 0
    assert a.core.estimator.valid


def test_stand_in_agent_sends_acceleration_setpoints_as_before() -> None:
    """GIVEN the default profile WHEN it runs ticks THEN SET_POSITION_TARGET_LOCAL_NED, no
    attitude target, no stream request loop, no outer loop."""
    a, link = agent("stand-in")
    run_ticks(a, 5)
    assert [m.get_type() for m in link.sent] == ["SET_POSITION_TARGET_LOCAL_NED"] * 5
    assert a.outer is None and not a.arduplane


def test_status_notes_an_arduplane_outside_guided() -> None:
    """GIVEN an arduplane agent whose autopilot's heartbeat says FBWA and whose stream has
    not come WHEN its status is asked THEN both are noted; in GUIDED with the stream in,
    neither."""
    a, link = agent("arduplane")
    link.last_heartbeat = ardupilot.build_plane_heartbeat(ArduPlaneMode.FLY_BY_WIRE_A, armed=True)
    notes = a._arduplane_notes()
    assert any("FLY_BY_WIRE_A" in n and "not GUIDED" in n for n in notes)
    assert any("stream missing" in n for n in notes)
    link.last_heartbeat = ardupilot.build_plane_heartbeat(ArduPlaneMode.GUIDED, armed=True)
    for m in codec.ARDUPLANE_STREAM:
        a.mav_in.received[m] += 1
    assert a._arduplane_notes() == []
    assert not math.isnan(a.status().stamp_s)


@pytest.mark.parametrize("profile", ["stand-in", "arduplane"])
def test_a_malformed_adsb_vehicle_is_counted_not_raised(profile: str) -> None:
    """GIVEN an ADSB_VEHICLE whose flags lack the required validity bits WHEN either
    profile's input takes it THEN it is refused and counted (mavlink_adsb_vehicle), nothing
    raises, and a good one after it reaches the core (the arduplane path used to raise)."""
    rep = TrafficReport(uav_id=3, stamp_s=0.0, x_m=10.0, y_m=200.0, h_m=600.0, vx_mps=0.0, vy_mps=56.0, vh_mps=0.0,
                        pos_sigma_m=1.5, alt_sigma_m=3.0)
    good = codec.as_received(codec.build_adsb_vehicle(rep, ORIGIN))
    bad = codec.as_received(codec.build_adsb_vehicle(rep, ORIGIN))
    bad.flags = 0
    core = Core()
    si = sensor_input(profile, core, lockstep=False)
    si.feed(bad)
    si.feed(good)
    assert si.rejected["mavlink_adsb_vehicle"] == 1
    assert [r.uav_id for r in core.traffic] == [3]
