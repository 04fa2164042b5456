"""In-process micro-benchmarks: the control step, the estimator, the State message.

Frame: local ENU metres; the UAVs of `zenflock.bench.scenarios.v_scenario` fly north at
56 m/s. Every figure is a distribution of single-call wall times (us).

- `control_step(n)`: one follower's `AgentCore.estimate(t)` + `control(t)` (estimator
  predict + the queued sensor updates, consensus, vertical APF over every UAV, guidance)
  with n other UAVs known, at the scenario's 50 Hz with the sensor suite's own schedule
  (GPS 10 Hz, baro and heading 25 Hz: the p99 is a tick with every update). Neighbour
  states are stamped one tick old, so the gap-bridging prediction runs as in realtime.
- `estimator()`: filterpy's KalmanFilter against `MinimalKalman` (the same equations in
  plain numpy) on the same 7-state model and inputs; every step's x and P are checked
  equal, then both are timed on predict + GPS update (6 measurements) in interleaved
  blocks; also the agent's `OwnStateEstimator` wrapper around filterpy on the same inputs.
- `messages()`: encode / decode of a State as the agent builds it, against the floor of
  `json.dumps` / `json.loads` of the same object, and its size on the wire.
"""

from __future__ import annotations

import gc
import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from onboard.core.agent_core import AgentCore
from onboard.core.estimator import OwnStateEstimator
from onboard.core.measurements import GpsFix
from onboard.core.types import KinematicState
from sim_bridge.plant import AirframeState
from sim_bridge.sensors import SensorSuite
from zenflock import keys
from zenflock import messages as msgs
from zenflock.agent_io import core_for
from zenflock.bench.measure import Dist, spread
from zenflock.bench.scenarios import AIRSPEED_MPS, v_scenario

OWN_ID = 2  # a first-rank follower: linked to the leader and along its arm


def _truth(uav_id: int, x0: float, y0: float, h0: float, t_s: float) -> KinematicState:
    return KinematicState(uav_id=uav_id, stamp_s=t_s, x_m=x0, y_m=y0 + AIRSPEED_MPS * t_s, h_m=h0,
                          vx_mps=0.0, vy_mps=AIRSPEED_MPS, vh_mps=0.0)


def make_core(n_uavs: int) -> tuple[AgentCore, Any]:
    sc = v_scenario(n_uavs)
    return core_for(sc, OWN_ID), sc  # the agents' own way of building a core


def control_step(neighbours: int, *, iterations: int = 2000, warmup: int = 100, seed: int = 1) -> dict[str, Any]:
    """Distribution of one agent's estimate + control with `neighbours` other UAVs."""
    core, sc = make_core(neighbours + 1)
    dt = 1.0 / sc.control_rate_hz
    sensors = SensorSuite(sc.sensors, np.random.default_rng(seed))
    own_spec = sc.uav(OWN_ID)
    others = [u for u in sc.uavs if u.id != OWN_ID]
    total: list[int] = []
    est: list[int] = []
    ctl: list[int] = []
    perf = time.perf_counter_ns
    for k in range(warmup + iterations):
        t = k * dt
        truth = _truth(OWN_ID, own_spec.x_m, own_spec.y_m, own_spec.h_m, t)
        af = AirframeState(x_m=truth.x_m, y_m=truth.y_m, h_m=truth.h_m, airspeed_mps=AIRSPEED_MPS, heading_deg=0.0)
        for m in sensors.sample(t, truth, af):
            core.on_measurement(m)
        for u in others:
            core.on_peer_state(_truth(u.id, u.x_m, u.y_m, u.h_m, max(0.0, t - dt)),
                               role="leader" if u.id == sc.leader_id else "follower", received_s=t)
        t0 = perf()
        core.estimate(t)
        t1 = perf()
        core.control(t)
        t2 = perf()
        if k >= warmup:
            total.append(t2 - t0)
            est.append(t1 - t0)
            ctl.append(t2 - t1)
    d = Dist.of_ns(total)
    return {"neighbours": neighbours, **d.as_dict(), "estimate_p50_us": Dist.of_ns(est).p50_us,
            "control_p50_us": Dist.of_ns(ctl).p50_us, "consensus_neighbours": len(core.graph.neighbours(OWN_ID))}


# ---------------------------------------------------------------------- estimator

class MinimalKalman:
    """The linear Kalman filter of `onboard.core.estimator` in plain numpy.

    x (7, 1) state, P (7, 7) covariance; the same equations as filterpy's KalmanFilter:
    predict x = F x + B u, P = F P F^T + Q; update y = z - H x, S = H P H^T + R,
    K = P H^T S^-1, x = x + K y, P = (I - K H) P (I - K H)^T + K R K^T (Joseph form).
    """

    __slots__ = ("P", "_I", "x")

    def __init__(self, x: np.ndarray, P: np.ndarray) -> None:
        self.x = x.copy()
        self.P = P.copy()
        self._I = np.eye(x.shape[0])

    def predict(self, F: np.ndarray, B: np.ndarray, u: np.ndarray, Q: np.ndarray) -> None:
        # x = F x + B u ; P = F P F^T + Q
        self.x = F @ self.x + B @ u
        self.P = F @ self.P @ F.T + Q

    def update(self, z: np.ndarray, R: np.ndarray, H: np.ndarray) -> None:
        # y = z - H x ; S = H P H^T + R ; K = P H^T S^-1
        y = z - H @ self.x
        PHT = self.P @ H.T
        S = H @ PHT + R
        K = PHT @ np.linalg.inv(S)
        # x = x + K y ; P = (I - K H) P (I - K H)^T + K R K^T
        self.x = self.x + K @ y
        I_KH = self._I - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T


def _estimator_inputs(steps: int, seed: int) -> tuple[list[tuple], OwnStateEstimator]:
    """A sequence of (dt, u (3, 1), GpsFix, z (6, 1), R (6, 6)) from a 56 m/s track."""
    rng = np.random.default_rng(seed)
    dt = 0.02
    seq = []
    for k in range(1, steps + 1):
        t = k * dt
        u = rng.normal(0.0, 0.5, size=(3, 1))
        fix = GpsFix(stamp_s=t, x_m=float(rng.normal(0, 1.5)), y_m=float(AIRSPEED_MPS * t + rng.normal(0, 1.5)),
                     h_m=float(600.0 + rng.normal(0, 3.0)), vx_mps=float(rng.normal(0, 0.3)),
                     vy_mps=float(AIRSPEED_MPS + rng.normal(0, 0.3)), vh_mps=float(rng.normal(0, 0.3)),
                     hacc_m=1.5, vacc_m=3.0, sacc_mps=0.3)
        z = np.array([[fix.x_m], [fix.y_m], [fix.h_m], [fix.vx_mps], [fix.vy_mps], [fix.vh_mps]])
        R = np.diag([fix.hacc_m**2, fix.hacc_m**2, fix.vacc_m**2, fix.sacc_mps**2, fix.sacc_mps**2, fix.sacc_mps**2])
        seq.append((dt, u, fix, z, R))
    est = OwnStateEstimator()
    est.update_gps(GpsFix(stamp_s=0.0, x_m=0.0, y_m=0.0, h_m=600.0, vx_mps=0.0, vy_mps=AIRSPEED_MPS, vh_mps=0.0,
                          hacc_m=1.5, vacc_m=3.0, sacc_mps=0.3))
    return seq, est


def estimator(*, steps: int = 2000, blocks: int = 5, seed: int = 2) -> dict[str, Any]:
    """filterpy KalmanFilter vs MinimalKalman (and the agent's wrapper), same inputs."""
    from filterpy.kalman import KalmanFilter

    from onboard.core.estimator import _H_GPS

    seq, est0 = _estimator_inputs(steps, seed)
    F, B, Q = est0._model(0.02)
    x0, P0 = est0.kf.x.copy(), est0.kf.P.copy()

    def fresh_filterpy() -> KalmanFilter:
        kf = KalmanFilter(dim_x=7, dim_z=6, dim_u=3)
        kf.x, kf.P = x0.copy(), P0.copy()
        return kf

    # same inputs, same outputs: every step's x and P compared
    kf, mk = fresh_filterpy(), MinimalKalman(x0, P0)
    max_dx = max_dP = 0.0
    for _dt, u, _fix, z, R in seq:
        kf.predict(u=u, B=B, F=F, Q=Q)
        mk.predict(F, B, u, Q)
        kf.update(z, R=R, H=_H_GPS)
        mk.update(z, R, _H_GPS)
        max_dx = max(max_dx, float(np.max(np.abs(kf.x - mk.x))))
        max_dP = max(max_dP, float(np.max(np.abs(kf.P - mk.P)) / max(1e-300, float(np.max(np.abs(kf.P))))))
    equal = bool(np.allclose(kf.x, mk.x, rtol=1e-9, atol=1e-9) and np.allclose(kf.P, mk.P, rtol=1e-9, atol=1e-12))

    def time_filterpy() -> list[int]:
        f = fresh_filterpy()
        out = []
        perf = time.perf_counter_ns
        for _dt, u, _fix, z, R in seq:
            t0 = perf()
            f.predict(u=u, B=B, F=F, Q=Q)
            f.update(z, R=R, H=_H_GPS)
            out.append(perf() - t0)
        return out

    def time_minimal() -> list[int]:
        f = MinimalKalman(x0, P0)
        out = []
        perf = time.perf_counter_ns
        for _dt, u, _fix, z, R in seq:
            t0 = perf()
            f.predict(F, B, u, Q)
            f.update(z, R, _H_GPS)
            out.append(perf() - t0)
        return out

    def time_wrapper() -> list[int]:
        _, e = _estimator_inputs(0, seed)
        out = []
        perf = time.perf_counter_ns
        for dt, u, fix, _z, _R in seq:
            t0 = perf()
            e.predict(dt, u.ravel())
            e.update_gps(fix)
            out.append(perf() - t0)
        return out

    runs: dict[str, list[int]] = {"filterpy": [], "numpy": [], "wrapper": []}
    medians: dict[str, list[float]] = {k: [] for k in runs}
    fns: dict[str, Callable[[], list[int]]] = {"filterpy": time_filterpy, "numpy": time_minimal, "wrapper": time_wrapper}
    for b in range(blocks + 1):
        for name in (list(fns) if b % 2 == 0 else list(fns)[::-1]):
            s = fns[name]()
            if b == 0:
                continue  # warm-up block
            runs[name] += s
            medians[name].append(Dist.of_ns(s).p50_us)
    fp, npd, wr = (Dist.of_ns(runs[k]) for k in ("filterpy", "numpy", "wrapper"))
    return {
        **filterpy_sim_second(seq, F, B, Q, x0, P0),
        "what": "predict + GPS update, 7 states, 6 measurements",
        "filterpy_us_p50": fp.p50_us, "filterpy_us_p99": fp.p99_us,
        "numpy_us_p50": npd.p50_us, "numpy_us_p99": npd.p99_us,
        "ratio_filterpy_vs_numpy": fp.p50_us / npd.p50_us,
        "agent_wrapper_us_p50": wr.p50_us,
        "outputs_equal": equal, "max_abs_diff_x": max_dx, "max_rel_diff_P": max_dP,
        "steps_compared": len(seq),
        "noise_block_spread": {k: spread(v) for k, v in medians.items()},
    }


def filterpy_sim_second(seq: list[tuple], F: np.ndarray, B: np.ndarray, Q: np.ndarray, x0: np.ndarray,
                        P0: np.ndarray) -> dict[str, Any]:
    """CPU (ms) filterpy alone spends on one UAV's estimate per simulated second at the
    default scenario's rates: a predict per control tick, a GPS update per fix and a baro
    update per sample, as filterpy calls with the estimator's matrices (its scalar
    S^-1 hook `kf.inv` included). The floor of the exact harness: N UAVs cannot run faster
    than 1000 / (N x this) simulated s per wall s on the estimator the project names."""
    from filterpy.kalman import KalmanFilter

    from onboard.core.estimator import _H_BARO, _H_GPS, _inv
    from zenflock.params import SensorParams

    kf = KalmanFilter(dim_x=7, dim_z=6, dim_u=3)
    kf.x, kf.P = x0.copy(), P0.copy()
    kf.inv = _inv
    z_baro, r_baro = np.array([[600.0]]), np.array([[1.0]])
    perf = time.perf_counter_ns
    t_pred: list[int] = []
    t_gps: list[int] = []
    t_baro: list[int] = []
    for _dt, u, _fix, z, R in seq:
        t0 = perf()
        kf.predict(u=u, B=B, F=F, Q=Q)
        t1 = perf()
        kf.update(z, R=R, H=_H_GPS)
        t2 = perf()
        kf.update(z_baro, R=r_baro, H=_H_BARO)
        t3 = perf()
        t_pred.append(t1 - t0)
        t_gps.append(t2 - t1)
        t_baro.append(t3 - t2)
    sp = SensorParams()
    control_hz = 50.0  # the default scenario's control_rate_hz
    pred, gps, baro = (Dist.of_ns(v).p50_us for v in (t_pred, t_gps, t_baro))
    ms = (control_hz * pred + sp.gps_rate_hz * gps + sp.baro_rate_hz * baro) / 1e3
    return {"filterpy_predict_us_p50": pred, "filterpy_gps_update_us_p50": gps, "filterpy_baro_update_us_p50": baro,
            "filterpy_ms_per_sim_s": ms,
            "filterpy_rates_hz": {"predict": control_hz, "gps": sp.gps_rate_hz, "baro": sp.baro_rate_hz}}


# ---------------------------------------------------------------------- messages

def sample_state(uav_id: int = OWN_ID) -> msgs.State:
    """A State as `OnboardAgent._publish_state` builds it (covariance from a live filter)."""
    core, _sc = make_core(3)
    core.on_measurement(GpsFix(stamp_s=0.0, x_m=5.0, y_m=-8.66, h_m=600.0, vx_mps=0.0, vy_mps=AIRSPEED_MPS,
                               vh_mps=0.0, hacc_m=1.5, vacc_m=3.0, sacc_mps=0.3))
    core.estimate(0.0)
    core.estimate(0.02)
    est = core.estimator
    assert core.own is not None
    return msgs.from_kinematic(core.own, role="follower", cov_diag=est.covariance_diag(),  # type: ignore[arg-type]
                               heading_deg=est.heading_deg, airspeed_mps=est.airspeed_mps,
                               seq=123456, leader_id=1)


def messages(*, iterations: int = 5000) -> dict[str, Any]:
    """Encode/decode cost (us) and size (bytes) of one State, against raw json."""
    st = sample_state()
    payload = msgs.encode(st)
    obj = json.loads(payload)
    key = keys.state("bench", st.uav_id)
    core, _ = make_core(3)

    def agent_receive(p: bytes) -> None:  # what OnboardAgent._states_task does per sample
        sender = keys.uav_id_from_key(key)
        s = msgs.decode(p, msgs.State)
        assert isinstance(s, msgs.State) and s.uav_id == sender
        core.on_peer_state(msgs.to_kinematic(s), role=s.role, received_s=0.0)

    cases: dict[str, Callable[[], Any]] = {
        "encode": lambda: msgs.encode(st),
        "decode": lambda: msgs.decode(payload, msgs.State),
        "agent_receive": lambda: agent_receive(payload),
        "json_dumps": lambda: json.dumps(obj, separators=(",", ":"), allow_nan=False).encode("utf-8"),
        "json_loads": lambda: json.loads(payload),
    }
    out: dict[str, Any] = {"state_bytes": len(payload)}
    perf = time.perf_counter_ns
    gc_was = gc.isenabled()
    for name, fn in cases.items():
        for _ in range(200):
            fn()
        samples = []
        for _ in range(iterations):
            t0 = perf()
            fn()
            samples.append(perf() - t0)
        d = Dist.of_ns(samples)
        out[f"{name}_us_p50"] = d.p50_us
        out[f"{name}_us_p99"] = d.p99_us
    if gc_was:
        gc.enable()
    out["encode_vs_json_dumps"] = out["encode_us_p50"] / out["json_dumps_us_p50"]
    out["decode_vs_json_loads"] = out["decode_us_p50"] / out["json_loads_us_p50"]
    return out
