"""Own-state Kalman filter (onboard.core.estimator): consistency on the plant, dropouts, guards.

Truth comes from sim_bridge.plant.Airframe flying a scripted, unsaturated manoeuvre
sequence in gusty wind, measurements from sim_bridge.sensors.SensorSuite: data the
filter's own model did not generate. Frame: ENU metres.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pytest
from numpy.testing import assert_allclose

from onboard.core.estimator import OwnStateEstimator, accel_psd_for_wind, chi2_band, nees
from onboard.core.measurements import AirspeedMeas, BaroAltitude, GpsFix, HeadingMeas
from onboard.core.types import AccelSetpoint
from sim_bridge.plant import Airframe, AirframeState
from sim_bridge.sensors import SensorSuite
from sim_bridge.wind import WindModel
from zenflock.params import AirframeParams, SensorParams, WindParams

DT_S = 0.02  # control / predict rate 50 Hz
T_RUN_S = 40.0
WARMUP_S = 2.0
N_RUNS = 50
WIND = WindParams(east_mps=5.0, north_mps=-3.0, up_mps=0.0, gust_sigma_mps=0.5, gust_tau_s=2.0)


def manoeuvre(t_s: float) -> tuple[float, float, float]:
    """(along-track, right-normal, up) acceleration (m/s^2) of the scripted flight:
    straight, right turn, climb and level-off, speed up, slowing left turn, straight.
    All unsaturated (turn rate 3 deg/s, flight-path rate < 1 deg/s, airspeed 56-61 m/s)."""
    if 5.0 <= t_s < 12.0:
        return 0.0, 3.0, 0.0
    if 15.0 <= t_s < 20.0:
        return 0.0, 0.0, 0.8
    if 20.0 <= t_s < 25.0:
        return 0.0, 0.0, -0.8
    if 25.0 <= t_s < 30.0:
        return 1.0, 0.0, 0.0
    if 30.0 <= t_s < 35.0:
        return -1.0, -3.0, 0.0
    return 0.0, 0.0, 0.0


@dataclass
class Run:
    t_s: np.ndarray  # (n,)
    err: np.ndarray  # (n, 6) truth - estimate, [x y h vx vy vh]
    P6: np.ndarray  # (n, 6, 6) marginal covariance of the kinematic states
    gps_nis: dict[int, float]  # tick index -> NIS of the GPS update there
    baro_nis: dict[int, float]
    valid: np.ndarray  # (n,)


def simulate(seed: int, sensor: SensorParams = SensorParams(), t_run_s: float = T_RUN_S) -> Run:  # noqa: B008
    """Fly the script on the plant, feed the sensors to the estimator, record errors."""
    rng = np.random.default_rng(seed)
    af = Airframe(AirframeParams(), AirframeState(0.0, 0.0, 600.0, 56.0, 0.0, 0.0))
    wind = WindModel(WIND, rng)
    sensors = SensorSuite(sensor, rng)
    est = OwnStateEstimator.for_models(sensor, WIND)
    n = round(t_run_s / DT_S) + 1
    err = np.zeros((n, 6))
    P6 = np.zeros((n, 6, 6))
    valid = np.zeros(n, dtype=bool)
    gps_nis: dict[int, float] = {}
    baro_nis: dict[int, float] = {}
    w = wind.current()
    for k in range(n):
        t = k * DT_S
        truth = af.true_state(1, t, w)
        for m in sensors.sample(t, truth, af.state):
            was = est.counts["gps"]
            ok = est.update(m)
            if ok and isinstance(m, GpsFix) and was > 0:
                gps_nis[k] = est.last_nis["gps"]
            elif ok and isinstance(m, BaroAltitude):
                baro_nis[k] = est.last_nis["baro"]
        s = est.state(1, t)
        err[k] = [truth.x_m - s.x_m, truth.y_m - s.y_m, truth.h_m - s.h_m,
                  truth.vx_mps - s.vx_mps, truth.vy_mps - s.vy_mps, truth.vh_mps - s.vh_mps]
        P6[k] = est.kf.P[:6, :6]
        valid[k] = s.valid
        if k == n - 1:
            break
        a_t, a_n, a_h = manoeuvre(t)
        psi = math.radians(af.state.heading_deg)
        a = np.array([a_t * math.sin(psi) + a_n * math.cos(psi), a_t * math.cos(psi) - a_n * math.sin(psi), a_h])
        af.command(AccelSetpoint(t, float(a[0]), float(a[1]), float(a[2])))
        est.predict(DT_S, a)
        af.step(DT_S, w)
        w = wind.step(DT_S)
    return Run(np.arange(n) * DT_S, err, P6, gps_nis, baro_nis, valid)


def ensemble_nees(runs: list[Run]) -> np.ndarray:
    """Average over runs of e^T P^-1 e at each tick, (n,)."""
    e = np.stack([r.err for r in runs])
    P = np.stack([r.P6 for r in runs])
    return np.einsum("rki,rki->rk", e, np.linalg.solve(P, e[..., None])[..., 0]).mean(axis=0)


@pytest.fixture(scope="module")
def monte_carlo() -> list[Run]:
    return [simulate(seed) for seed in range(N_RUNS)]


def test_nees_is_consistent_on_the_plant_monte_carlo(monte_carlo):
    """GIVEN 50 seeded runs of the plant flying turns, a climb and speed changes in gusts
    WHEN the estimator tracks them from SensorSuite data at 50 Hz predict
    THEN the ensemble-averaged NEES (6 kinematic states, marginal P) lies in its two-sided
    95 % chi-square band (300 dof) on >= 90 % of the steps after a 2 s warm-up."""
    runs = monte_carlo
    avg = ensemble_nees(runs)
    lo, hi = chi2_band(6, N_RUNS, 0.95)
    k0 = round(WARMUP_S / DT_S)
    inside = float(np.mean((avg[k0:] >= lo) & (avg[k0:] <= hi)))
    e = np.stack([r.err for r in runs])[:, k0:]
    rms = np.sqrt(np.mean(e**2, axis=(0, 1)))
    print(f"\nNEES band [{lo:.2f}, {hi:.2f}], mean {avg[k0:].mean():.2f}, fraction inside {inside:.3f}")
    print(f"RMS pos {math.hypot(rms[0], rms[1]):.3f} m (horizontal), alt {rms[2]:.3f} m, "
          f"vel {math.sqrt(rms[3]**2 + rms[4]**2):.3f} m/s (horizontal), vh {rms[5]:.3f} m/s")
    assert inside >= 0.9
    assert lo < avg[k0:].mean() < hi
    assert all(r.valid[1:].all() for r in runs)


def test_gps_and_baro_nis_are_consistent(monte_carlo):
    """GIVEN the same Monte Carlo
    WHEN the NIS of every GPS update (6 dof) and baro update (1 dof) is averaged over runs
    THEN each ensemble NIS lies in its 95 % band on >= 90 % of the epochs."""
    runs = monte_carlo
    k0 = round(WARMUP_S / DT_S)
    ticks = sorted(k for k in runs[0].gps_nis if k >= k0)
    avg = np.array([np.mean([r.gps_nis[k] for r in runs]) for k in ticks])
    lo, hi = chi2_band(6, N_RUNS)
    inside = float(np.mean((avg >= lo) & (avg <= hi)))
    b_ticks = sorted(k for k in runs[0].baro_nis if k >= k0)
    b_avg = np.array([np.mean([r.baro_nis[k] for r in runs]) for k in b_ticks])
    blo, bhi = chi2_band(1, N_RUNS)
    b_inside = float(np.mean((b_avg >= blo) & (b_avg <= bhi)))
    print(f"\nGPS NIS mean {avg.mean():.2f} (band [{lo:.2f}, {hi:.2f}]), fraction inside {inside:.3f}; "
          f"baro NIS mean {b_avg.mean():.3f} (band [{blo:.2f}, {bhi:.2f}]), fraction inside {b_inside:.3f}")
    assert inside >= 0.9
    assert b_inside >= 0.9
    assert lo < avg.mean() < hi and blo < b_avg.mean() < bhi


def test_gps_dropout_degrades_gracefully_and_recovers():
    """GIVEN 20 seeded runs with a 5 s GPS dropout during the turn (8-13 s)
    WHEN the estimator runs on through it
    THEN the horizontal position error and its sigma grow during the dropout, altitude
    stays good (baro), the ensemble NEES stays bounded (never above the 95 % upper bound
    from the dropout to 3 s after it; the white-acceleration model is conservative while
    the Gauss-Markov gusts mean-revert), the estimate stays valid, and the error is back
    near its pre-dropout level 3 s after the fix returns."""
    sensor = SensorParams(gps_dropouts_s=[[8.0, 13.0]])
    runs = [simulate(100 + s, sensor, t_run_s=20.0) for s in range(20)]
    e = np.stack([r.err for r in runs])
    sig = np.sqrt(np.stack([r.P6[:, 0, 0] for r in runs]))

    def k(t: float) -> int:
        return round(t / DT_S)

    pos_rms = np.sqrt(np.mean(e[:, :, 0] ** 2 + e[:, :, 1] ** 2, axis=0))
    alt_rms = np.sqrt(np.mean(e[:, :, 2] ** 2, axis=0))
    before, end, after = pos_rms[k(7.9)], pos_rms[k(13.0)], pos_rms[k(16.0)]
    print(f"\ndropout: pos RMS before {before:.3f} m, at end {end:.3f} m, 3 s after {after:.3f} m; "
          f"sigma_x {sig[0, k(7.9)]:.3f} -> {sig[0, k(13.0)]:.3f} m; alt RMS before {alt_rms[k(7.9)]:.3f} m, "
          f"max during {alt_rms[k(8.0):k(13.0)].max():.3f} m")
    assert end > 5.0 * before
    assert sig[0, k(13.0)] > 5.0 * sig[0, k(7.9)]
    assert np.all(np.diff(sig[0, k(8.05):k(13.0)]) > 0.0)  # sigma grows monotonically
    assert alt_rms[k(8.0):k(13.0)].max() < max(0.5, 1.5 * alt_rms[k(7.9)])
    assert after < 2.0 * before
    avg = ensemble_nees(runs)
    _, hi = chi2_band(6, len(runs), 0.999)
    lo95, hi95 = chi2_band(6, len(runs), 0.95)
    seg = avg[k(8.0):k(16.0)]
    print(f"dropout NEES: max after warm-up {avg[k(2.0):].max():.2f} (99.9 % upper {hi:.2f}); "
          f"8-16 s max {seg.max():.2f}, mean over 8-13 s {avg[k(8.0):k(13.0)].mean():.2f} "
          f"(95 % band [{lo95:.2f}, {hi95:.2f}]: conservative while gusts mean-revert)")
    # bounded: never over-confident during the dropout and its recovery
    assert seg.max() < hi95
    assert np.all(avg[k(2.0):] < hi)
    assert all(r.valid[1:].all() for r in runs)


def test_predict_update_cost_is_small():
    """GIVEN an initialised estimator
    WHEN predict + GPS update and predict + baro update are timed
    THEN each costs well under a millisecond (printed in microseconds)."""
    est = OwnStateEstimator(accel_psd_m2ps3=0.3)
    fix = GpsFix(0.0, 0.0, 0.0, 600.0, 0.0, 56.0, 0.0, 1.0, 2.0, 0.1)
    est.update_gps(fix)
    a = np.array([0.1, 0.2, 0.0])
    baro = BaroAltitude(0.0, 600.0, 0.1)
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        est.predict(DT_S, a)
    t1 = time.perf_counter()
    for _ in range(n):
        est.update_gps(fix)
    t2 = time.perf_counter()
    for _ in range(n):
        est.update_baro(baro)
    t3 = time.perf_counter()
    us_p, us_g, us_b = ((t1 - t0) / n * 1e6, (t2 - t1) / n * 1e6, (t3 - t2) / n * 1e6)
    print(f"\npredict {us_p:.1f} us, GPS update {us_g:.1f} us, baro update {us_b:.1f} us")
    assert us_p + us_g < 1000.0


def test_invalid_until_first_fix_and_non_finite_inputs_are_rejected():
    """GIVEN a fresh estimator
    WHEN it is predicted and given baro before any fix, then NaN measurements, bad dt
    and a NaN acceleration
    THEN it stays invalid until the first fix, every bad input is refused and counted,
    and the state never holds a non-finite value."""
    est = OwnStateEstimator()
    assert not est.valid and not est.predict(DT_S, np.zeros(3))
    assert not est.update_baro(BaroAltitude(0.0, 600.0, 0.1))
    assert not est.state(2, 0.0).valid
    nan = float("nan")
    assert not est.update_gps(GpsFix(0.0, nan, 0.0, 600.0, 0.0, 56.0, 0.0, 1.0, 2.0, 0.1))
    assert not est.initialised and est.rejected["gps"] == 1
    assert est.update_gps(GpsFix(0.0, 10.0, 20.0, 600.0, 0.0, 56.0, 0.0, 1.0, 2.0, 0.1))
    assert est.valid
    x0 = est.x
    assert not est.update_gps(GpsFix(0.1, 10.0, 20.0, math.inf, 0.0, 56.0, 0.0, 1.0, 2.0, 0.1))
    assert not est.update_gps(GpsFix(0.1, 10.0, 20.0, 600.0, 0.0, 56.0, 0.0, 0.0, 2.0, 0.1))
    assert not est.update_baro(BaroAltitude(0.1, nan, 0.1))
    assert not est.update_heading(HeadingMeas(0.1, nan, 1.0))
    assert not est.update_airspeed(AirspeedMeas(0.1, math.inf, 0.3))
    for dt in (0.0, -0.02, nan, 5.0):
        assert not est.predict(dt, np.zeros(3))
    assert_allclose(est.x, x0)
    assert est.predict(DT_S, np.array([nan, 0.0, 0.0]))  # propagates without the input
    assert est.rejected == {"dt": 4, "accel": 1, "gps": 3, "baro": 1, "heading": 1, "airspeed": 1}
    assert np.all(np.isfinite(est.x)) and np.all(np.isfinite(est.P))
    assert not est.update_gps(GpsFix(0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.1, fix_ok=False))


def test_valid_goes_false_when_position_sigma_exceeds_threshold():
    """GIVEN an estimator with a 5 m position-sigma threshold
    WHEN it predicts for a long time without GPS
    THEN it turns invalid once sigma_x > 5 m, and valid again after a fix."""
    est = OwnStateEstimator(accel_psd_m2ps3=0.5, max_pos_sigma_m=5.0)
    est.update_gps(GpsFix(0.0, 0.0, 0.0, 600.0, 0.0, 56.0, 0.0, 1.0, 2.0, 0.1))
    flips = None
    for k in range(1, 1000):
        est.predict(DT_S, None)
        if not est.valid:
            flips = k * DT_S
            break
    assert flips is not None and est.pos_sigma_m > 5.0
    # sigma_x^2 ~ 1 + 0.01 t^2 + q t^3 / 3 = 25  ->  t ~ 5 s
    assert 4.0 < flips < 6.5
    est.update_gps(GpsFix(flips, 0.0, 280.0, 600.0, 0.0, 56.0, 0.0, 1.0, 2.0, 0.1))
    assert est.valid


def test_heading_and_airspeed_are_smoothed_with_wrap_around():
    """GIVEN heading measurements alternating 358 / 2 deg and airspeeds 55 / 57 m/s
    WHEN fed at 25 Hz
    THEN the smoothed heading stays near 0 deg (not 180) and airspeed near 56 m/s."""
    est = OwnStateEstimator()
    for k in range(100):
        est.update_heading(HeadingMeas(k * 0.04, 358.0 if k % 2 else 2.0, 1.0))
        est.update_airspeed(AirspeedMeas(k * 0.04, 55.0 if k % 2 else 57.0, 0.3))
    d = (est.heading_deg + 180.0) % 360.0 - 180.0
    assert abs(d) < 1.5
    assert est.airspeed_mps == pytest.approx(56.0, abs=0.5)


def test_covariance_diag_and_known_answers():
    """GIVEN a first fix with accuracies 1 m / 2 m / 0.1 m/s
    WHEN the covariance diagonal is read, and nees / chi2_band are evaluated on known inputs
    THEN P0 = diag(R, sigma_b0^2), NEES = e^T P^-1 e and the chi-square band matches tables."""
    est = OwnStateEstimator(baro_bias_sigma0_m=3.0)
    est.update_gps(GpsFix(0.0, 1.0, 2.0, 600.0, 3.0, 4.0, 0.5, 1.0, 2.0, 0.1))
    assert_allclose(est.covariance_diag(), [1.0, 1.0, 4.0, 0.01, 0.01, 0.01, 9.0])
    s = est.state(4, 0.0)
    assert (s.x_m, s.y_m, s.h_m, s.vx_mps, s.vy_mps, s.vh_mps) == (1.0, 2.0, 600.0, 3.0, 4.0, 0.5)
    P = np.diag([1.0, 4.0, 9.0, 1.0, 1.0, 1.0])
    assert nees(np.array([1.0, 2.0, 3.0, 0, 0, 0]), np.zeros(6), P) == pytest.approx(3.0)
    lo, hi = chi2_band(1)
    assert (lo, hi) == (pytest.approx(0.000982, rel=1e-3), pytest.approx(5.0239, rel=1e-4))
    lo, hi = chi2_band(6, 50)
    assert (lo, hi) == (pytest.approx(5.078, rel=1e-3), pytest.approx(6.997, rel=1e-3))
    assert accel_psd_for_wind(WindParams(gust_sigma_mps=1.0, gust_tau_s=2.0), floor_m2ps3=0.0) == 1.0


def test_same_seed_gives_identical_estimates():
    """GIVEN the scripted flight on the same seed twice
    WHEN simulated for 5 s
    THEN the error histories are bit-identical."""
    a = simulate(9, t_run_s=5.0)
    b = simulate(9, t_run_s=5.0)
    assert np.array_equal(a.err, b.err) and np.array_equal(a.P6, b.P6)


def test_kinematic_model_in_place_is_bit_identical_to_filterpy_for_any_dt() -> None:
    """GIVEN the filter's model written in place for a new dt on every step (a realtime tick)
    WHEN it is compared with F, B and Q built the textbook way (filterpy's
    Q_discrete_white_noise, numpy's eye) for the same dt
    THEN every entry is bit-identical, whatever dt came before."""
    from filterpy.common import Q_discrete_white_noise

    from onboard.core.estimator import DIM_X, IDX_B, kinematic_model, kinematic_model_into

    q_a, q_b = 0.37, 2.5e-4
    F, B, Q = kinematic_model(0.02, accel_psd_m2ps3=q_a, baro_drift_psd_m2ps=q_b)
    rng = np.random.default_rng(7)
    for dt in [0.001, 0.02, 0.0499, 0.05, 0.1, 0.37, 1.0, *rng.uniform(0.001, 1.0, 50)]:
        dt = float(dt)
        kinematic_model_into(F, B, Q, dt, accel_psd_m2ps3=q_a, baro_drift_psd_m2ps=q_b)
        F_ref = np.eye(DIM_X)
        F_ref[0:3, 3:6] = dt * np.eye(3)
        B_ref = np.zeros((DIM_X, 3))
        B_ref[0:3, :] = 0.5 * dt * dt * np.eye(3)
        B_ref[3:6, :] = dt * np.eye(3)
        Q_ref = np.zeros((DIM_X, DIM_X))
        Q_ref[0:6, 0:6] = Q_discrete_white_noise(dim=2, dt=dt, var=q_a / dt, block_size=3, order_by_dim=False)
        Q_ref[IDX_B, IDX_B] = q_b * dt
        assert np.array_equal(F, F_ref) and np.array_equal(B, B_ref) and np.array_equal(Q, Q_ref), dt
        fresh = kinematic_model(dt, accel_psd_m2ps3=q_a, baro_drift_psd_m2ps=q_b)
        assert all(np.array_equal(a, b) for a, b in zip(fresh, (F, B, Q), strict=True))
