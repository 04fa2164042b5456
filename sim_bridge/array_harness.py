"""Array harness: every UAV of a point-mass scenario stepped at once as numpy arrays.

A fast path for large N, beside the exact harness (`sim_bridge.harness.Harness`, one
`AgentCore` per UAV, the bridge's MAVLink and Zenoh payloads in between), which stays the
reference of the one-system equivalence test. This one flies the same law on the same
point-mass plant in the same lockstep order, with arrays of shape (N, ...) instead of
objects, and the vertical APF and the neighbour repulsion coupled only through the pairs a
spatial grid finds (`grid_pairs`), so a tick costs O(N), not O(N^2).

Frame: local ENU (x east, y north, h up), metres, m/s, m/s^2; headings degrees clockwise
from north; t in seconds of simulated time. UAV arrays are in ascending id (index n is the
n-th smallest id), which is the order the exact path sums in.

Tick k at t_k = k dt (the exact harness' order):
1. the scripted commands due at t_k (leader and formation commands, effective at at_s);
2. truth (ground velocity = air velocity + the current wind); the sensors due at t_k
   (GPS, baro, airspeed on their own schedules k / rate from t = 0);
3. the own-state Kalman filter of every UAV (onboard.core.estimator's equations, batched);
4. the decisions (every UAV reads every other's estimate stamped t_k: lockstep, no
   latency, as the exact harness publishes each tick):
   * vertical, follower i: Eq. 20, T_i/m = f_form_i + f_ca_i, with the consensus term of
     Eqs. 18/19/21, f_form_i = -sum_j a_ij [gamma0 (hh_i - hh_j) + gamma1 (vh_i - vh_j)],
     hh = h - d (over i's graph neighbours and the leader, to which every follower is
     linked, as `FlightController.step` links one whose configured leader is not a
     neighbour), and the improved APF of Eqs. 9-14,
     f_ca_i = 2/(N_all-1) sum_{j != i} -dU_ij/dh_i (`vertical_apf.pair_force_unchecked`),
     clipped to +-max_accel;
   * horizontal, follower: slot tracking (`horizontal.slot_accel`, the slot of
     `slots.slot_offset` by sorted follower id), the follower's radial last-resort obstacle
     field, the neighbour repulsion (Khatib form inside neighbour_margin_m while
     |dh| <= Dh), saturated to max_lateral_accel;
   * the leader (one UAV): the very `FlightController` of onboard.core on its estimate
     (altitude hold on its command, course keeping, the footprint obstacle field), with
     the geofence of `AgentCore.effective_command`;
5. the setpoints latched by the autopilot stand-ins, the wind stepped, the airframes
   integrated (`sim_bridge.plant.Airframe.step`'s sub-steps, limits and integration,
   vectorised).

Pairs. Under the default overlap test "and" (params.vertical.overlap_test, Eq. 9: the
safe-region cylinders overlap when |dh| <= Dh AND l <= 2r) a pair further apart than 2r
horizontally has U_ij = 0, and the neighbour repulsion vanishes beyond neighbour_margin_m;
so only pairs within R = max(2r, neighbour_margin_m) couple. With square cells of side
c >= R, |x_i - x_j| <= R <= c gives |floor(x_i/c) - floor(x_j/c)| <= 1 (and so for y):
every such pair lies in the same or an adjacent cell, and searching the 3 x 3 cells round
each UAV finds all of them; the candidates are then cut to l <= R and each force term
applies its own test (Eq. 9's, the repulsion's), as the exact path does for every pair.
The grid is exact, not an approximation: the pairs it drops have every term 0 (the test
`test_grid_path_equals_all_pairs_path` flies both and gets bit-identical trajectories).
Under the literal "or" a pair at any horizontal distance couples while |dh| <= Dh, so no
grid can bound it: that reading takes the all-pairs path (O(N^2), as the exact harness).
Below GRID_MIN_UAVS UAVs every pair is a candidate too (fewer array operations than the
grid's), and up to SCALAR_PLANT_MAX_UAVS the plant is integrated on Python floats.

Peers: every UAV reads every other's estimate of the same tick, unpredicted (age 0), as
`Harness` does without a delay model (lockstep publishes each tick; the scenario's
state_rate_hz is the realtime agents' rate, unused in lockstep); there is no delay model
here (no `delay` argument).

Speed (`zenflock.bench.sim.array_harness_rtf`; tests/test_array_harness.py holds the
agreement): simulated s per wall s on 2 shared cores, array (median of 5 interleaved runs)
/ exact harness (one run): 3 UAVs 31 / 7.8, 10: 27 / 2.4, 30: 17 / 0.65, 100: 12 / 0.10,
300: 9.0 / 0.003, 1000: 5.2 / not run (hours); the machine is shared, so wall figures move
with its load (simulated s per CPU s of the run, medians: 26, 23, 15, 11, 7.9, 5.1). The
cost per tick grows as N^0.4 from 100
to 1000 UAVs; below ~300 it is the fixed cost of some 400 small array operations
(~1-2 us each) and the leader's scalar controller, not N. Up to SCALAR_DECIDE_MAX_UAVS the
followers' decisions run on Python floats (`_followers_scalar`): at 3 UAVs 30 % less CPU per
tick than the array operations (5 interleaved pairs, 2026-12-17; `make bench` of that day, a
slow hour of the VM: 55.6 array / 11.6 exact at 3 UAVs). What is left at 3 UAVs, per tick:
the decisions ~35 % (the leader's `FlightController` ~12 %), the batched filter ~28 % (small
7 x 7 matrix products, ~2-3 us each), the plant ~16 %.

Deviations from the exact path (stated, measured in tests/test_array_harness.py):
* no MAVLink or JSON in between: the exact path's sensor messages carry lat/lon in 1e-7
  deg (~1 cm), altitude in mm, velocity in cm/s and setpoints in float32; here every value
  stays float64 (the GPS accuracy fields are rounded to cm as HIL_GPS carries them);
* the sensor noise has the same model and rates but its own random stream (one seeded
  Generator for all UAVs), so a noisy run is statistically, not sample by sample, the
  exact one; the heading sensor is not drawn (nothing in the law reads it: a state's
  heading is its course over ground);
* no transponder broadcasts (ADSB_VEHICLE): the agents use them only for the tracks of
  lost peers' airframes, and lost agents are refused;
* the Kalman filter's covariance P (7, 7) is one for all UAVs: the filter is linear, every
  UAV starts at the same fix time with the same R and takes its measurements on the same
  schedule, so P, and the gain K, do not depend on the data and are the same for every
  UAV (the states x are (N, 7));
* refused with a ValueError naming the feature, rather than flown differently: a JSBSim
  plant (`plant`), faults (lost agents), swarm and sim commands, a GPS dropout at t = 0,
  a delay model; the autopilot's hold (failsafe) is never entered, as every UAV commands
  every tick.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from onboard.core import horizontal as hz
from onboard.core.agent_core import LeaderTurnTracker, geofence_hold
from onboard.core.controller import FlightController
from onboard.core.estimator import DIM_X, OwnStateEstimator, kinematic_model
from onboard.core.graph import FormationGraph
from onboard.core.slots import slot_offset
from onboard.core.types import KinematicState, LeaderCommand, Obstacle
from sim_bridge.harness import HarnessResult
from sim_bridge.plant import MAX_SUBSTEP_S
from sim_bridge.sensors import SampleSchedule
from sim_bridge.wind import WindModel
from zenflock import messages as msgs
from zenflock.config import Scenario
from zenflock.errors import CommandRejectedError
from zenflock.evaluation import Trajectories
from zenflock.validate import validate_formation_command, validate_leader_command

__all__ = ["ArrayHarness", "all_pairs", "grid_pairs", "pair_radius_m"]

Progress = Callable[[float, float], None]
_EPS = 1e-9
_AIRSPEED_TAU_S = 0.2  # OwnStateEstimator's airspeed_tau_s default
_H_GPS = np.hstack([np.eye(6), np.zeros((6, 1))])
_H_BARO = np.array([[0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]])
_I7 = np.eye(DIM_X)
#: the half of the 3 x 3 neighbourhood that visits every unordered pair of cells once
_HALF_NEIGHBOURHOOD = ((0, 0), (1, -1), (1, 0), (1, 1), (0, 1))
#: below this many UAVs every pair is a candidate: fewer array operations than the grid's
#: (measured, V formations, CPU s: 50 UAVs 15.1 / 12.7 sim s per s all pairs / grid, 100:
#: 12.1 / 11.9, 200: 7.1 / 10.0, 300: 4.7 / 9.2)
GRID_MIN_UAVS = 100
#: up to this many UAVs the plant is integrated on Python floats, UAV by UAV
SCALAR_PLANT_MAX_UAVS = 12
#: up to this many UAVs the followers' decisions are computed on Python floats, pair by
#: pair (`ArrayHarness._followers_scalar`): below it ~45 array operations of ~1-2 us each
#: cost more than the loops (measured, default scenario: issue 15's closing note)
SCALAR_DECIDE_MAX_UAVS = 12


# ---------------------------------------------------------------------------- pairs
def grid_pairs(xy_m: np.ndarray, radius_m: float, *, cell_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Every pair (i, j), i < j, of the points xy_m (N, 2) (m, ENU) whose horizontal
    distance hypot(dx, dy) is <= radius_m, by a uniform grid of square cells of side
    cell_m (default radius_m; must be >= radius_m, see the module docstring for why the
    3 x 3 cells round a point then hold every partner). Returns (i, j), int arrays of the
    same length, sorted by (i, j). Cost O(N + pairs) after an O(N log N) sort."""
    xy = np.asarray(xy_m, dtype=float)
    n = xy.shape[0]
    c = float(radius_m if cell_m is None else cell_m)
    if not (math.isfinite(c) and c > 0.0 and c >= radius_m):
        raise ValueError(f"grid_pairs: cell_m must be finite, > 0 and >= radius_m ({radius_m}), got {c}")
    if n < 2:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty
    if not np.all(np.isfinite(xy)):
        raise ValueError("grid_pairs: non-finite position")
    cell = np.floor(xy / c).astype(np.int64)
    cell -= cell.min(axis=0) - 1  # cells from 1: a neighbour's cy - 1 >= 0
    width = int(cell[:, 1].max()) + 2  # cy + 1 < width: keys of different cells never alias
    key = cell[:, 0] * width + cell[:, 1]
    order = np.argsort(key, kind="stable")
    skey = key[order]
    # the occupied cells: key, first position in the sorted order, number of points
    first = np.flatnonzero(np.concatenate(([True], skey[1:] != skey[:-1])))
    ukey = skey[first]
    ucount = np.diff(np.append(first, n))
    offs = np.array([dx * width + dy for dx, dy in _HALF_NEIGHBOURHOOD], dtype=np.int64)
    # cells to search, offset-major: each block ascending (a sorted search is cheaper)
    target = (offs[:, None] + skey[None, :]).ravel()
    at = np.minimum(np.searchsorted(ukey, target), ukey.size - 1)
    counts = np.where(ukey[at] == target, ucount[at], 0)
    total = int(counts.sum())
    if total == 0:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty
    src = np.repeat(np.arange(target.size), counts)  # which (offset, point) each candidate comes from
    start = np.cumsum(counts) - counts
    q = first[at[src]] + (np.arange(total) - start[src])  # the partner's sorted position
    p = src % n  # the point's sorted position
    keep = (src >= n) | (q > p)  # in its own cell, each pair once
    i, j = order[p[keep]], order[q[keep]]
    d = np.hypot(xy[i, 0] - xy[j, 0], xy[i, 1] - xy[j, 1])
    near = d <= radius_m
    i, j = i[near], j[near]
    a, b = np.minimum(i, j), np.maximum(i, j)
    srt = np.lexsort((b, a))
    return a[srt], b[srt]


def all_pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Every pair (i, j), i < j, of n points: the literal "or" reading's path (O(N^2))."""
    return np.triu_indices(n, 1)


def pair_radius_m(scenario: Scenario) -> float:
    """Horizontal distance (m) beyond which two UAVs do not couple under the "and" test:
    max(2r, neighbour_margin_m) (Eq. 9's 2r, the neighbour repulsion's margin)."""
    return max(2.0 * scenario.vertical.safe_radius_m, scenario.guidance.neighbour_margin_m)


# ---------------------------------------------------------------------------- the run
def _refuse_unsupported(sc: Scenario) -> None:
    for u in sc.uavs:
        plant, _ = sc.plant_of(u.id)
        if plant != "point-mass":
            raise ValueError(f"ArrayHarness: plant {plant!r} of UAV {u.id} is not supported (plant: only "
                             f"'point-mass'; fly it with sim_bridge.harness.Harness)")
    if sc.faults:
        raise ValueError(f"ArrayHarness: faults ({', '.join(f.kind for f in sc.faults)}) are not supported")
    for c in sc.commands:
        if c.kind not in ("leader", "formation"):
            raise ValueError(f"ArrayHarness: scripted {c.kind!r} commands (at {c.at_s:g} s) are not supported "
                             f"(only leader and formation commands)")
    if any(a <= 0.0 <= b for a, b in sc.sensors.gps_dropouts_s):
        raise ValueError("ArrayHarness: sensors.gps_dropouts_s covering t = 0 is not supported "
                         "(every filter must start on the fix at t = 0)")


class ArrayHarness:
    """Runs a point-mass scenario with all UAVs as arrays (module docstring).

    avoidance: the law, as `Harness`'s ("composite", "improved", "classic", "off");
    seed: the sensor noise and gust streams (default the scenario's); sample_every: keep
    every n-th tick, as `Harness`."""

    def __init__(self, scenario: Scenario, *, avoidance: hz.Avoidance = "composite", seed: int | None = None,
                 sample_every: int = 5) -> None:
        _refuse_unsupported(scenario)
        sc = scenario
        self.scenario = sc
        self.avoidance = avoidance
        self.seed = sc.seed if seed is None else seed
        self.sample_every = max(1, sample_every)
        self.dt_s = 1.0 / sc.control_rate_hz
        self.ids = list(sc.uav_ids)
        n = len(self.ids)
        self.n = n
        self.graph = FormationGraph(sc.leader_id, self.ids, sc.edges if sc.edges is not None else
                                    FormationGraph.complete(self.ids, sc.leader_id).edges)
        self.leader_id = sc.leader_id
        index = {u: k for k, u in enumerate(self.ids)}
        self.li = index[self.leader_id]
        self.followers = [u for u in self.ids if u != self.leader_id]
        self.fi: np.ndarray | slice = np.array([index[u] for u in self.followers], dtype=np.intp)  # follower rows
        if self.li == 0:
            self.fi = slice(1, n)  # the leader has the smallest id: a view, not a gather
        # follower-follower edges (rows); every follower is also linked to the leader
        fe = [(index[a], index[b]) for a, b in sorted(self.graph.edges)
              if a != self.leader_id and b != self.leader_id]
        self.ea = np.array([a for a, _ in fe], dtype=np.intp)
        self.eb = np.array([b for _, b in fe], dtype=np.intp)
        self._fi_list = [index[u] for u in self.followers]
        self._edge_list = fe
        self._pair_list = [(i, j) for i in range(n) for j in range(i + 1, n)]
        self.formation = sc.formation
        self.vertical = sc.vertical
        self.controller = FlightController(uav_id=self.leader_id, graph=self.graph, vertical=sc.vertical,
                                           formation=sc.formation, guidance=sc.guidance, safety=sc.safety,
                                           avoidance=avoidance)
        self.command = LeaderCommand(sc.leader_command.altitude_m, sc.leader_command.heading_deg,
                                     sc.leader_command.airspeed_mps, sc.leader_command.waypoint)
        self.geofence_active = False
        self.geofence_breaches = 0
        self._set_slots()
        # plant state (N,): position, airspeed, heading psi (rad), flight-path gamma (rad)
        af = sc.airframe
        specs = sorted(sc.uavs, key=lambda u: u.id)
        self.pos = np.array([[u.x_m, u.y_m, u.h_m] for u in specs], dtype=float)
        self.v = np.clip(np.array([u.airspeed_mps for u in specs], dtype=float), af.airspeed_min_mps,
                         af.airspeed_max_mps)
        self.psi = np.radians(np.array([u.heading_deg for u in specs], dtype=float))
        self.gamma = np.zeros(n)
        self.sp = np.zeros((n, 3))  # the autopilots' latched setpoints (m/s^2 ENU)
        # sensors, wind: one seeded stream each
        ss = np.random.SeedSequence([int(self.seed), 0xA77A])
        wind_ss, sens_ss = ss.spawn(2)
        self.wind = WindModel(sc.wind, np.random.default_rng(wind_ss))
        self.rng = np.random.default_rng(sens_ss)
        s = sc.sensors
        self._gps = SampleSchedule(s.gps_rate_hz)
        self._baro = SampleSchedule(s.baro_rate_hz)
        self._airspeed = SampleSchedule(s.baro_rate_hz)
        self.baro_bias = np.zeros(n)
        self._baro_bias_t: float | None = None
        # own-state filter: x (N, 7), one P (7, 7) (module docstring)
        est = OwnStateEstimator.for_models(s, sc.wind)
        self._q_a, self._q_b = est.accel_psd_m2ps3, est.baro_drift_psd_m2ps
        self._sigma_b0, self._max_pos_sigma = est.baro_bias_sigma0_m, est.max_pos_sigma_m
        self.x = np.zeros((n, DIM_X))
        self.P = np.zeros((DIM_X, DIM_X))
        # the GPS noise sigmas (6,), the R of its accuracy fields (m, m/s; HIL_GPS carries
        # eph/epv in cm) as (6,) and (6, 6), None when update_gps would refuse it; baro R (1, 1)
        hacc, vacc = round(s.gps_pos_sigma_m * 100.0) / 100.0, round(s.gps_alt_sigma_m * 100.0) / 100.0
        sacc = s.gps_vel_sigma_mps
        r_gps = np.array([hacc, hacc, vacc, sacc, sacc, sacc]) ** 2
        self._gps_noise = (np.array([s.gps_pos_sigma_m, s.gps_pos_sigma_m, s.gps_alt_sigma_m, s.gps_vel_sigma_mps,
                                     s.gps_vel_sigma_mps, s.gps_vel_sigma_mps]), r_gps,
                           np.diag(r_gps) if hacc > 0.0 and vacc > 0.0 and sacc > 0.0 else None)
        self._baro_R = np.array([[s.baro_sigma_m**2]])
        self.initialised = False
        self._est_t: float | None = None
        self._model_dt: float | None = None
        self.airspeed_est = np.full(n, np.nan)
        self._airspeed_t = 0.0
        self.leader_turn = LeaderTurnTracker()
        self.script = sorted(sc.commands, key=lambda c: c.at_s)
        self.replies: list[tuple[float, str, bool, str]] = []  # (at_s, kind, accepted, reason)
        self.obstacles = [(ob.appear_s, ob.to_obstacle()) for ob in sorted(sc.obstacles, key=lambda o: o.oid)]
        self.counters = {"ticks": 0, "pairs_max": 0, "geofence_breaches": 0}
        self._setup_pairs()

    # ------------------------------------------------------------------ configuration
    def _set_slots(self) -> None:
        """Slot (along_m, right_m) of every follower: canonical slot k for the k-th smallest
        follower id (`slots.slot_offset`, the agents' common start plan)."""
        sp = self.formation.spacing_m
        offs = np.array([slot_offset(k, sp) for k in range(len(self.followers))], dtype=float).reshape(-1, 2)
        self.slot_along, self.slot_right = offs[:, 0], offs[:, 1]
        # Eq. 19's d_i of every UAV (the leader's is 0)
        d = np.zeros(self.n)
        for k, u in enumerate(self.ids):
            if u != self.leader_id:
                d[k] = self.controller.offset_of(u, self.leader_id)
        self.d = d
        # the same as Python lists, for `_followers_scalar`
        self._d_list = d.tolist()
        self._slot_list = list(zip(self.slot_along.tolist(), self.slot_right.tolist(), strict=True))

    def _setup_pairs(self) -> None:
        v = self.vertical
        self.literal_or = v.overlap_test == "or"
        self.pair_radius = pair_radius_m(dataclasses.replace(self.scenario, vertical=v))
        self._all_pairs = all_pairs(self.n) if (self.literal_or or self.n < GRID_MIN_UAVS) else None

    # ------------------------------------------------------------------ commands
    def _apply_script(self, t: float) -> None:
        """The scripted commands effective at t (at_s <= t), as the command path applies
        them: checked (a refused one is recorded, not applied), unset fields kept."""
        sc = self.scenario
        while self.script and self.script[0].at_s <= t + _EPS:
            c = self.script.pop(0)
            try:
                if c.kind == "leader":
                    validate_leader_command(c.message, safety=sc.safety, airframe=sc.airframe)
                    self.command = c.message.applied_to(self.command)
                else:
                    m = c.message
                    validate_formation_command(m, uav_ids=sc.uav_ids, safety=sc.safety)
                    self._formation(m)
            except CommandRejectedError as e:
                self.replies.append((c.at_s, c.kind, False, str(e)))
                continue
            self.replies.append((c.at_s, c.kind, True, ""))

    def _formation(self, m: msgs.FormationCommand) -> None:
        """`AgentCore.set_formation` on every agent at once."""
        f = dataclasses.replace(self.formation, shape=m.shape, spacing_m=m.spacing_m)
        if m.altitude_offsets_m is not None:
            f = dataclasses.replace(f, altitude_offsets_m=dict(m.altitude_offsets_m))
        v = self.vertical
        g = m.gains
        if g is not None:
            v = dataclasses.replace(v, gamma0=v.gamma0 if g.gamma0 is None else g.gamma0,
                                    gamma1=v.gamma1 if g.gamma1 is None else g.gamma1,
                                    k_h=v.k_h if g.k_h is None else g.k_h)
        self.formation, self.vertical = f, v
        self.controller.formation, self.controller.vertical = f, v
        self._set_slots()
        self._setup_pairs()

    # ------------------------------------------------------------------ estimation
    def _model(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """F (7, 7), B^T (3, 7), Q (7, 7) of `estimator.kinematic_model` for a step of dt (s),
        cached for a repeated dt."""
        if self._model_dt is None or abs(dt - self._model_dt) > 1e-9 * dt:
            F, B, Q = kinematic_model(dt, accel_psd_m2ps3=self._q_a, baro_drift_psd_m2ps=self._q_b)
            self._F, self._FT, self._BT, self._Q, self._model_dt = F, F.T.copy(), B.T.copy(), Q, dt
        return self._F, self._BT, self._Q

    def _update(self, z: np.ndarray, H: np.ndarray, R: np.ndarray) -> None:
        """Kalman update of every UAV with z (N, m), H (m, 7), R (m, m) (filterpy's form):
        y = z - H x ; S = H P H^T + R ; K = P H^T S^-1 ; x = x + K y ;
        P = (I - K H) P (I - K H)^T + K R K^T  (P and K shared, module docstring)."""
        P = self.P
        PHT = P @ H.T
        S = H @ PHT + R
        K = PHT / S[0, 0] if S.shape == (1, 1) else PHT @ np.linalg.inv(S)
        self.x += (z - self.x @ H.T) @ K.T
        I_KH = _I7 - K @ H
        self.P = I_KH @ P @ I_KH.T + K @ R @ K.T

    def _estimate(self, t: float, truth_pos: np.ndarray, truth_vel: np.ndarray) -> None:
        """Predict every filter to t with its last setpoint, then the measurements due at
        t (GPS, baro: onboard.core.estimator; airspeed: its low-pass)."""
        s = self.scenario.sensors
        n = self.n
        if self._est_t is not None and t > self._est_t and self.initialised:
            F, BT, Q = self._model(t - self._est_t)
            # x = F x + B u ;  P = F P F^T + Q
            self.x = self.x @ self._FT + self.sp_cmd @ BT
            self.P = F @ self.P @ self._FT + Q
        self._est_t = t if self._est_t is None else max(self._est_t, t)
        if self._gps.due(t) and not any(a <= t <= b for a, b in s.gps_dropouts_s):
            noise = self.rng.standard_normal((n, 6))
            sig, r, R = self._gps_noise
            z = np.hstack([truth_pos, truth_vel]) + noise * sig
            if R is not None:  # else refused, as update_gps does
                if not self.initialised:
                    # x0 = [z_gps, 0] ;  P0 = diag(R_gps, sigma_b0^2)
                    self.x[:, :6] = z
                    self.P = np.diag([*r, self._sigma_b0**2])
                    self.initialised = True
                else:
                    self._update(z, _H_GPS, R)
        if self._baro.due(t):
            noise = self.rng.standard_normal((n, 2))
            if self._baro_bias_t is not None:
                # b_{k+1} = b_k + q sqrt(dt) n   (random walk)
                self.baro_bias += s.baro_drift_sigma_m_per_sqrt_s * math.sqrt(max(0.0, t - self._baro_bias_t)) * noise[:, 0]
            self._baro_bias_t = t
            if self.initialised and s.baro_sigma_m > 0.0:
                z = (truth_pos[:, 2] + self.baro_bias + s.baro_sigma_m * noise[:, 1])[:, None]
                self._update(z, _H_BARO, self._baro_R)
        if self._airspeed.due(t):
            tas = self.v + s.airspeed_sigma_mps * self.rng.standard_normal(n)
            if np.isnan(self.airspeed_est[0]):
                self.airspeed_est = tas
            else:
                alpha = 1.0 - math.exp(-max(0.0, t - self._airspeed_t) / _AIRSPEED_TAU_S)
                self.airspeed_est = self.airspeed_est + alpha * (tas - self.airspeed_est)
            self._airspeed_t = t

    @property
    def valid(self) -> bool:
        """The estimates' validity (`OwnStateEstimator.valid`; one P for all)."""
        return self.initialised and math.sqrt(max(self.P[0, 0], self.P[1, 1])) <= self._max_pos_sigma

    # ------------------------------------------------------------------ decisions
    def _leader_command(self, own: KinematicState) -> LeaderCommand:
        """`AgentCore.effective_command` of the leader in formation mode: the command, or
        home (the origin) while the geofence is active (on beyond 90 %, off inside 80 % of
        the radius)."""
        self.geofence_active, breached = geofence_hold(self.geofence_active, own.x_m, own.y_m,
                                                       self.scenario.safety.geofence_radius_m)
        self.counters["geofence_breaches"] += breached
        if self.geofence_active:
            c = self.command
            return LeaderCommand(c.altitude_m, c.heading_deg, c.airspeed_mps, waypoint=(0.0, 0.0))
        return self.command

    def _track_leader_turn(self, leader: KinematicState) -> None:
        """The followers' low-passed turn rate of the leader (deg/s): `AgentCore`'s own
        tracker (every follower sees the same leader state, so one value serves them all)."""
        self.leader_turn.update(leader)

    def _pairs(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Candidate pairs (i < j) of the tick: all pairs under "or" and for a small swarm
        (below GRID_MIN_UAVS the grid costs more than it saves; the force terms test every
        pair's distance anyway), else the grid's pairs within the coupling radius."""
        if self.literal_or or self.n < GRID_MIN_UAVS:
            return self._all_pairs
        return grid_pairs(xy, self.pair_radius)

    def _decide(self, t: float, live_obs: list[Obstacle]) -> tuple[np.ndarray, np.ndarray]:
        """Setpoints (N, 3) m/s^2 ENU of every UAV from the estimates at t, and f_ca (N,)."""
        sc = self.scenario
        g, v, sf = sc.guidance, self.vertical, sc.safety
        x = self.x
        n = self.n
        valid = self.valid
        li = self.li
        out = np.zeros((n, 3))
        fca = np.zeros(n)
        lx = x[li].tolist()
        leader = KinematicState(self.leader_id, t, lx[0], lx[1], lx[2], lx[3], lx[4], lx[5], valid=valid)
        if valid:
            self._track_leader_turn(leader)
        # ---- the leader: the core's own controller (peers unused by a leader without hazards)
        lo = self.controller.step(
            t_s=t, own=leader, peers={}, leader_id=self.leader_id, command=self._leader_command(leader),
            obstacles=live_obs, live_followers=self.followers,
            airspeed_mps=float(self.airspeed_est[li]) if not math.isnan(self.airspeed_est[li]) else None,
        )
        out[li] = (lo.setpoint.ax_mps2, lo.setpoint.ay_mps2, lo.setpoint.ah_mps2)
        if not self.followers:
            return out, fca
        if not valid:
            # the exact agents would drop each other's invalid states: not modelled, refused
            raise ValueError(f"ArrayHarness: the estimates are not valid at t = {t:g} s (position sigma above "
                             f"max_pos_sigma_m after a long GPS dropout): not supported")
        if n <= SCALAR_DECIDE_MAX_UAVS:
            self._followers_scalar(leader, live_obs, out, fca)
            return out, fca
        fi = self.fi
        px, py, ph, vx, vy, vh = x[:, 0], x[:, 1], x[:, 2], x[:, 3], x[:, 4], x[:, 5]
        # ---- vertical: Eqs. 18/19/21 over the graph and the leader link
        hh = ph - self.d
        e_pos = hh[fi] - hh[li]
        e_vel = vh[fi] - vh[li]
        if self.ea.size:
            dp = hh[self.ea] - hh[self.eb]
            dv = vh[self.ea] - vh[self.eb]
            e_pos = e_pos + (np.bincount(self.ea, dp, n) - np.bincount(self.eb, dp, n))[fi]
            e_vel = e_vel + (np.bincount(self.ea, dv, n) - np.bincount(self.eb, dv, n))[fi]
        ah = -(v.gamma0 * e_pos + v.gamma1 * e_vel)
        # ---- pairs (grid under "and", all pairs under "or")
        pi, pj = self._pairs(x[:, :2])
        self.counters["pairs_max"] = max(self.counters["pairs_max"], int(pi.size))
        ddx, ddy = px[pi] - px[pj], py[pi] - py[pj]
        dh = ph[pi] - ph[pj]
        dist = np.hypot(ddx, ddy)
        if self.avoidance == "composite" and pi.size:
            # Eq. 9's overlap test, then -dU_ij/dh_i of Eq. 13 (pair_force_unchecked); i < j
            # by index = by id, so at dh == 0 i (the smaller id) goes down, j up
            vert = np.abs(dh) <= v.safe_height_m
            horiz = dist <= 2.0 * v.safe_radius_m
            on = (vert | horiz) if self.literal_or else (vert & horiz)
            if on.any():
                s1 = np.abs(dh[on]) + 1.0
                mag = v.k_h * (1.0 / s1 - 1.0 / (v.safe_height_m + 1.0)) / (s1 * s1)
                f = np.where(dh[on] > 0.0, mag, -mag)
                f_all = np.bincount(pi[on], f, n) - np.bincount(pj[on], f, n)
                # Eq. 13 with Eqs. 10-12: U_ij counted in U_i and U_j, each over N_all - 1
                f_ca = 2.0 / (n - 1) * f_all[fi]
                fca[fi] = f_ca
                ah = ah + f_ca
        ah = np.minimum(np.maximum(ah, -v.max_accel_mps2), v.max_accel_mps2)
        # ---- horizontal: slot tracking (horizontal.slot_accel)
        (fx, fy), (rx_, ry_) = hz.forward_right(leader.heading_deg)
        rx = self.slot_along * fx + self.slot_right * rx_
        ry = self.slot_along * fy + self.slot_right * ry_
        w = -math.radians(self.leader_turn.rate_dps)
        vsx = leader.vx_mps - w * ry
        vsy = leader.vy_mps + w * rx
        ax = g.slot_kp * (leader.x_m + rx - px[fi]) + g.slot_kd * (vsx - vx[fi]) - w * vsy
        ay = g.slot_kp * (leader.y_m + ry - py[fi]) + g.slot_kd * (vsy - vy[fi]) + w * vsx
        # ---- the follower's radial last-resort obstacle field (horizontal.classic_obstacle_accel)
        if self.avoidance != "off":
            rho0 = g.follower_obstacle_influence_m
            for ob in live_obs:
                ox, oy = px[fi] - ob.x_m, py[fi] - ob.y_m
                d = np.hypot(ox, oy)
                rho = d - ob.radius_m
                act = (rho < rho0) & (rho <= sf.sensing_range_m)  # Khatib's field is 0 beyond rho0
                if not act.any():
                    continue
                hf = ph[fi]
                act &= (ob.base_m - v.safe_height_m <= hf) & (hf <= ob.top_m + v.safe_height_m) & (d >= _EPS)
                rr = np.maximum(rho, 1.0)
                mag = act * (g.obstacle_gain * (1.0 / rr - 1.0 / rho0) / (rr * rr))
                dd = np.maximum(d, _EPS)
                ax = ax + mag * ox / dd
                ay = ay + mag * oy / dd
            # ---- neighbour repulsion (horizontal.neighbour_accel), followers only
            if pi.size:
                near = (np.abs(dh) <= v.safe_height_m) & (dist < g.neighbour_margin_m)
                if near.any():
                    a, b, dxn, dyn, dn = pi[near], pj[near], ddx[near], ddy[near], dist[near]
                    rho = np.maximum(dn, 0.5)
                    mag = g.neighbour_gain * (1.0 / rho - 1.0 / g.neighbour_margin_m) / (rho * rho)
                    coincident = dn < _EPS
                    # coincident: the larger id (b) is pushed east, a west
                    ux = np.where(coincident, -1.0, dxn / np.where(coincident, 1.0, dn))
                    uy = np.where(coincident, 0.0, dyn / np.where(coincident, 1.0, dn))
                    nx = np.bincount(a, mag * ux, n) - np.bincount(b, mag * ux, n)
                    ny = np.bincount(a, mag * uy, n) - np.bincount(b, mag * uy, n)
                    ax = ax + nx[fi]
                    ay = ay + ny[fi]
        # saturate (horizontal.saturate)
        norm = np.hypot(ax, ay)
        scale = np.minimum(1.0, g.max_lateral_accel_mps2 / np.maximum(norm, _EPS))
        out[fi, 0] = ax * scale
        out[fi, 1] = ay * scale
        out[fi, 2] = ah
        return out, fca

    def _followers_scalar(self, leader: KinematicState, live_obs: list[Obstacle], out: np.ndarray,
                          fca: np.ndarray) -> None:
        """`_decide`'s follower part on Python floats, for a small swarm: the same equations
        in the same order of operations and summation (`np.bincount` adds a row's terms in
        pair order from 0.0, as the loops here do); the only difference is `math.hypot` for
        `np.hypot` (they differ by an ulp on ~0.6 % of arguments: setpoints agree to ~1e-15
        m/s^2). Writes the followers' rows of out (N, 3) m/s^2 and
        fca (N,); the pairs are every pair (n < GRID_MIN_UAVS). tests/test_array_harness.py
        holds both paths together."""
        sc = self.scenario
        g, v, sf = sc.guidance, self.vertical, sc.safety
        n, li = self.n, self.li
        hypot = math.hypot
        rows = self.x.tolist()
        px = [r[0] for r in rows]
        py = [r[1] for r in rows]
        ph = [r[2] for r in rows]
        vx = [r[3] for r in rows]
        vy = [r[4] for r in rows]
        vh = [r[5] for r in rows]
        fi = self._fi_list
        # ---- vertical: Eqs. 18/19/21 over the graph and the leader link
        hh = [h - d for h, d in zip(ph, self._d_list, strict=True)]
        e_pos = [hh[i] - hh[li] for i in fi]
        e_vel = [vh[i] - vh[li] for i in fi]
        if self._edge_list:
            sp_a, sp_b, sv_a, sv_b = [0.0] * n, [0.0] * n, [0.0] * n, [0.0] * n
            for a, b in self._edge_list:
                dp, dv = hh[a] - hh[b], vh[a] - vh[b]
                sp_a[a] += dp
                sp_b[b] += dp
                sv_a[a] += dv
                sv_b[b] += dv
            e_pos = [e + (sp_a[i] - sp_b[i]) for e, i in zip(e_pos, fi, strict=True)]
            e_vel = [e + (sv_a[i] - sv_b[i]) for e, i in zip(e_vel, fi, strict=True)]
        g0, g1 = v.gamma0, v.gamma1
        ah = [-(g0 * ep + g1 * ev) for ep, ev in zip(e_pos, e_vel, strict=True)]
        # ---- every pair i < j (row order, as `all_pairs`)
        pairs = [(i, j, px[i] - px[j], py[i] - py[j], ph[i] - ph[j]) for i, j in self._pair_list]
        dists = [hypot(dx, dy) for _, _, dx, dy, _ in pairs]
        self.counters["pairs_max"] = max(self.counters["pairs_max"], len(pairs))
        dh_safe = v.safe_height_m
        if self.avoidance == "composite" and pairs:
            # Eq. 9's overlap test, then -dU_ij/dh_i of Eq. 13 (pair_force_unchecked)
            two_r = 2.0 * v.safe_radius_m
            fa, fb = [0.0] * n, [0.0] * n
            acted = False
            for (i, j, _, _, dh), dist in zip(pairs, dists, strict=True):
                vert, horiz = abs(dh) <= dh_safe, dist <= two_r
                if (vert or horiz) if self.literal_or else (vert and horiz):
                    s1 = abs(dh) + 1.0
                    mag = v.k_h * (1.0 / s1 - 1.0 / (dh_safe + 1.0)) / (s1 * s1)
                    f = mag if dh > 0.0 else -mag
                    fa[i] += f
                    fb[j] += f
                    acted = True
            if acted:
                # Eq. 13 with Eqs. 10-12: U_ij counted in U_i and U_j, each over N_all - 1
                c = 2.0 / (n - 1)
                for k, i in enumerate(fi):
                    f_ca = c * (fa[i] - fb[i])
                    fca[i] = f_ca
                    ah[k] = ah[k] + f_ca
        amax = v.max_accel_mps2
        ah = [min(max(a, -amax), amax) for a in ah]
        # ---- horizontal: slot tracking (horizontal.slot_accel)
        (fx, fy), (rx_, ry_) = hz.forward_right(leader.heading_deg)
        w = -math.radians(self.leader_turn.rate_dps)
        kp, kd = g.slot_kp, g.slot_kd
        ax, ay = [], []
        for i, (along, right) in zip(fi, self._slot_list, strict=True):
            rx = along * fx + right * rx_
            ry = along * fy + right * ry_
            vsx = leader.vx_mps - w * ry
            vsy = leader.vy_mps + w * rx
            ax.append(kp * (leader.x_m + rx - px[i]) + kd * (vsx - vx[i]) - w * vsy)
            ay.append(kp * (leader.y_m + ry - py[i]) + kd * (vsy - vy[i]) + w * vsx)
        if self.avoidance != "off":
            # ---- the follower's radial last-resort obstacle field (horizontal.classic_obstacle_accel)
            rho0 = g.follower_obstacle_influence_m
            for ob in live_obs:
                lo, hi = ob.base_m - dh_safe, ob.top_m + dh_safe
                for k, i in enumerate(fi):
                    ox, oy = px[i] - ob.x_m, py[i] - ob.y_m
                    d = hypot(ox, oy)
                    rho = d - ob.radius_m
                    if not (rho < rho0 and rho <= sf.sensing_range_m and lo <= ph[i] <= hi and d >= _EPS):
                        continue
                    rr = max(rho, 1.0)
                    mag = g.obstacle_gain * (1.0 / rr - 1.0 / rho0) / (rr * rr)
                    dd = max(d, _EPS)
                    ax[k] = ax[k] + mag * ox / dd
                    ay[k] = ay[k] + mag * oy / dd
            # ---- neighbour repulsion (horizontal.neighbour_accel), followers only
            margin, gain = g.neighbour_margin_m, g.neighbour_gain
            nxa, nxb, nya, nyb = [0.0] * n, [0.0] * n, [0.0] * n, [0.0] * n
            near = False
            for (a, b, dxn, dyn, dh), dn in zip(pairs, dists, strict=True):
                if abs(dh) <= dh_safe and dn < margin:
                    rho = max(dn, 0.5)
                    mag = gain * (1.0 / rho - 1.0 / margin) / (rho * rho)
                    # coincident: the larger id (b) is pushed east, a west
                    ux, uy = (-1.0, 0.0) if dn < _EPS else (dxn / dn, dyn / dn)
                    nxa[a] += mag * ux
                    nxb[b] += mag * ux
                    nya[a] += mag * uy
                    nyb[b] += mag * uy
                    near = True
            if near:
                for k, i in enumerate(fi):
                    ax[k] = ax[k] + (nxa[i] - nxb[i])
                    ay[k] = ay[k] + (nya[i] - nyb[i])
        # saturate (horizontal.saturate)
        lat = g.max_lateral_accel_mps2
        for k, i in enumerate(fi):
            scale = min(1.0, lat / max(hypot(ax[k], ay[k]), _EPS))
            out[i] = (ax[k] * scale, ay[k] * scale, ah[k])

    # ------------------------------------------------------------------ plant
    def _air_velocity(self) -> np.ndarray:
        """Air velocity (N, 3) m/s ENU: V (cos g sin psi, cos g cos psi, sin g)."""
        out = np.empty((self.n, 3))
        vcg = self.v * np.cos(self.gamma)
        np.multiply(vcg, np.sin(self.psi), out=out[:, 0])
        np.multiply(vcg, np.cos(self.psi), out=out[:, 1])
        np.multiply(self.v, np.sin(self.gamma), out=out[:, 2])
        return out

    def _step_plant(self, dt_s: float, wind: np.ndarray) -> None:
        """`Airframe.step` of every airframe (`_step_plant_scalar` below SCALAR_PLANT_MAX_UAVS,
        where a loop over Python floats costs less than the array operations)."""
        if self.n <= SCALAR_PLANT_MAX_UAVS:
            self._step_plant_scalar(dt_s, wind)
        else:
            self._step_plant_array(dt_s, wind)

    def _plant_limits(self, dt_s: float) -> tuple[int, float, float, float, float, float, float, float]:
        """(sub-steps, sub-step s, flight-path limit rad, yaw and pitch rate limits rad/s,
        along-track accel limit m/s^2, min and max airspeed m/s) of `Airframe.step`."""
        p = self.scenario.airframe
        nsub = max(1, math.ceil(dt_s / MAX_SUBSTEP_S - 1e-9))
        return (nsub, dt_s / nsub, math.radians(p.flight_path_limit_deg), math.radians(p.yaw_rate_limit_dps),
                math.radians(p.pitch_rate_limit_dps), p.accel_along_limit_mps2, p.airspeed_min_mps,
                p.airspeed_max_mps)

    def _step_plant_scalar(self, dt_s: float, wind: np.ndarray) -> None:
        """`_step_plant_array`'s integration, one UAV after the other on Python floats
        (`Airframe.step`'s very loop)."""
        nsub, h, glim, yaw_lim, pitch_lim, along, vmin, vmax = self._plant_limits(dt_s)
        we, wn, wu = (float(c) for c in wind)
        cos, sin = math.cos, math.sin
        two_pi = 2.0 * math.pi
        vs, psis, gams = self.v.tolist(), self.psi.tolist(), self.gamma.tolist()
        pos = self.pos.tolist()
        for n, (ax, ay, ah) in enumerate(self.sp.tolist()):
            v, psi, gam = vs[n], psis[n], gams[n]
            x, y, z = pos[n]
            cg, sg, sp, cp = cos(gam), sin(gam), sin(psi), cos(psi)
            vax, vay, vah = v * cg * sp, v * cg * cp, v * sg
            for _ in range(nsub):
                vcg = v * cg
                if vcg < 1e-3:
                    vcg = 1e-3
                vdot = (ax * sp + ay * cp) * cg + ah * sg
                psi_dot = (ax * cp - ay * sp) / vcg
                vdot = along if vdot > along else (-along if vdot < -along else vdot)
                if (v >= vmax and vdot > 0.0) or (v <= vmin and vdot < 0.0):
                    vdot = 0.0
                psi_dot = yaw_lim if psi_dot > yaw_lim else (-yaw_lim if psi_dot < -yaw_lim else psi_dot)
                gd = (ah - vdot * sg) / vcg
                gd = pitch_lim if gd > pitch_lim else (-pitch_lim if gd < -pitch_lim else gd)
                if (gam >= glim and gd > 0.0) or (gam <= -glim and gd < 0.0):
                    gd = 0.0
                v += vdot * h
                v = vmin if v < vmin else (vmax if v > vmax else v)
                psi = (psi + psi_dot * h) % two_pi
                gam += gd * h
                gam = -glim if gam < -glim else (glim if gam > glim else gam)
                cg, sg, sp, cp = cos(gam), sin(gam), sin(psi), cos(psi)
                bx, by, bh = v * cg * sp, v * cg * cp, v * sg
                # trapezoidal position: exact for constant acceleration
                x += (0.5 * (vax + bx) + we) * h
                y += (0.5 * (vay + by) + wn) * h
                z += (0.5 * (vah + bh) + wu) * h
                vax, vay, vah = bx, by, bh
            vs[n], psis[n], gams[n] = v, psi, gam
            pos[n] = [x, y, z]
        self.v, self.psi, self.gamma = np.array(vs), np.array(psis), np.array(gams)
        self.pos = np.array(pos)

    def _step_plant_array(self, dt_s: float, wind: np.ndarray) -> None:
        """`Airframe.step` of every airframe as arrays (N,): sub-steps <= MAX_SUBSTEP_S, the stand-in's
        rates (Vdot = a . u_a, psi' = a . n / (V cos g), g' = (ah - Vdot sin g) / (V cos g),
        each clamped; the airspeed and flight-path envelopes), semi-implicit Euler on
        (V, psi, gamma), trapezoidal position with the wind held."""
        nsub, h, glim, yaw_lim, pitch_lim, along, vmin, vmax = self._plant_limits(dt_s)
        ax, ay, ah = self.sp[:, 0].copy(), self.sp[:, 1].copy(), self.sp[:, 2].copy()
        mn, mx, cos, sin = np.minimum, np.maximum, np.cos, np.sin
        v, psi, gam = self.v, self.psi, self.gamma
        cg, sg, sp, cp = cos(gam), sin(gam), sin(psi), cos(psi)
        vcg = v * cg
        # trapezoidal position (exact for constant acceleration) summed over the sub-steps:
        # sum_k (v_k + v_k+1)/2 = v_0/2 + v_1 + ... + v_n-1 + v_n/2
        sx, sy, sh = 0.5 * vcg * sp, 0.5 * vcg * cp, 0.5 * v * sg
        two_pi = 2.0 * math.pi
        for _ in range(nsub):
            inv = 1.0 / mx(vcg, 1e-3)
            # Vdot = a . u_a, clamped, none out of [airspeed_min, airspeed_max]
            vdot = (ax * sp + ay * cp) * cg + ah * sg
            vdot = mn(mx(vdot, (v > vmin) * -along), (v < vmax) * along)
            # psi' = a . n / (V cos g), n = (cos psi, -sin psi)
            psi_dot = mn(mx((ax * cp - ay * sp) * inv, -yaw_lim), yaw_lim)
            # gamma' = (ah - Vdot sin g) / (V cos g)   (h'' = ah, Eq. 6), none beyond +-gamma_max
            gd = mn(mx((ah - vdot * sg) * inv, (gam > -glim) * -pitch_lim), (gam < glim) * pitch_lim)
            v = mn(mx(v + vdot * h, vmin), vmax)
            psi = np.mod(psi + psi_dot * h, two_pi)
            gam = mn(mx(gam + gd * h, -glim), glim)
            cg, sg, sp, cp = cos(gam), sin(gam), sin(psi), cos(psi)
            vcg = v * cg
            bx, by, bh = vcg * sp, vcg * cp, v * sg
            sx += bx
            sy += by
            sh += bh
        sx -= 0.5 * bx  # the last sub-step's end counts half
        sy -= 0.5 * by
        sh -= 0.5 * bh
        pos = self.pos
        we, wn, wu = (float(c) for c in wind)
        pos[:, 0] += sx * h + we * dt_s
        pos[:, 1] += sy * h + wn * dt_s
        pos[:, 2] += sh * h + wu * dt_s
        self.v, self.psi, self.gamma = v, psi, gam

    # ------------------------------------------------------------------ run
    def _live_obstacles(self, t: float) -> list[Obstacle]:
        return [ob.at(t) for t0, ob in self.obstacles if t >= t0 - _EPS]

    def run(self, duration_s: float | None = None, *, progress: Progress | None = None) -> HarnessResult:
        """Simulate duration_s (default: the scenario's) and return the sampled result in
        `Harness.run`'s form (truth (T, N, 3) positions and velocities, estimates, the
        setpoints, f_ca; no theorem monitors; counters of the whole swarm under key 0)."""
        sc = self.scenario
        dur = sc.duration_s if duration_s is None else duration_s
        steps = round(dur / self.dt_s)
        n = self.n
        n_samples = steps // self.sample_every + 1
        t_arr = np.zeros(n_samples)
        pos = np.zeros((n_samples, n, 3))
        vel = np.zeros((n_samples, n, 3))
        epos = np.zeros((n_samples, n, 3))
        evel = np.zeros((n_samples, n, 3))
        ecov = np.zeros((n_samples, n, 7))
        acc = np.zeros((n_samples, n, 3))
        fca = np.zeros((n_samples, n))
        obs_series: dict[str, list[Obstacle | None]] = {ob.oid: [None] * n_samples for _, ob in self.obstacles}
        self.sp_cmd = np.zeros((n, 3))
        sample = 0
        for k in range(steps + 1):
            t = k * self.dt_s
            self._apply_script(t)
            live_obs = self._live_obstacles(t)
            wind = self.wind.current()
            truth_vel = self._air_velocity() + wind
            self._estimate(t, self.pos, truth_vel)
            cmd, f_ca = self._decide(t, live_obs)
            self.sp_cmd = cmd
            self.counters["ticks"] += 1
            if k % self.sample_every == 0:
                t_arr[sample] = t
                pos[sample] = self.pos
                vel[sample] = truth_vel
                epos[sample] = self.x[:, 0:3]
                evel[sample] = self.x[:, 3:6]
                ecov[sample] = np.diag(self.P)
                acc[sample] = cmd
                fca[sample] = f_ca
                for ob in live_obs:
                    obs_series[ob.oid][sample] = ob
                sample += 1
                if progress is not None:
                    progress(t, dur)
            if k == steps:
                break
            # the autopilot stand-in latches the setpoint (non-finite reads as 0)
            self.sp = np.where(np.isfinite(cmd), cmd, 0.0)
            self._step_plant(self.dt_s, self.wind.step(self.dt_s))
        tr = Trajectories(t_s=t_arr[:sample], ids=list(self.ids), pos_m=pos[:sample], vel_mps=vel[:sample],
                          leader_id=np.full(sample, self.leader_id, dtype=int),
                          obstacles={k: v[:sample] for k, v in obs_series.items()})
        return HarnessResult(
            scenario=sc, avoidance=self.avoidance, truth=tr, est_pos_m=epos[:sample], est_vel_mps=evel[:sample],
            est_cov=ecov[:sample], accel_cmd=acc[:sample], f_ca=fca[:sample],
            counters={0: dict(self.counters)}, lost_at_s={},
        )
