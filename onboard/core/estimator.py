"""Own-state estimator: a linear Kalman filter (filterpy) on GPS and barometer.

Frame: local ENU metres (x east, y north, h up), velocities m/s ENU, heading degrees
clockwise from north. State (7,):

    x = [x, y, h, vx, vy, vh, b_baro]^T

a constant-velocity model driven by the commanded acceleration u = a_cmd (3,) as a known
input and by white acceleration noise, plus the baro bias b as a random walk:

    x_{k+1} = F x_k + B u_k + w_k,   w_k ~ N(0, Q)
    F = [[I3, dt I3, 0], [0, I3, 0], [0, 0, 1]],  B = [[dt^2/2 I3], [dt I3], [0]]
    Q = discrete white-noise acceleration (Bar-Shalom) per axis with acceleration variance
        q_a / dt, i.e. G G^T q_a / dt with G = [dt^2/2, dt]^T, so that the velocity
        random-walk intensity q_a (m^2/s^3) does not depend on the predict rate;
        Q[b, b] = q_b dt (q_b in m^2/s).

Measurements: GPS z = [x, y, h, vx, vy, vh] (H = [I6 0]); baro z = h + b (H = [0 0 1 0 0 0 1]).
Heading and airspeed are not in the filter: they are low-pass smoothed for publishing.
Tuning: with Gauss-Markov gusts of sigma s and correlation time tau, the ground velocity
moves like a random walk of intensity 2 s^2 / tau at the time scales the filter sees, so
`accel_psd_for_wind` gives q_a = 2 s^2 / tau + a floor for the autopilot's model error.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2

from onboard.core.measurements import AirspeedMeas, BaroAltitude, GpsFix, HeadingMeas, Measurement
from onboard.core.types import KinematicState
from zenflock.frames import wrap_deg_180
from zenflock.params import SensorParams, WindParams

DIM_X: Final = 7
IDX_B: Final = 6
#: Floor of the white-acceleration intensity (m^2/s^3): unmodelled autopilot response.
ACCEL_PSD_FLOOR_M2PS3: Final = 0.02

_H_GPS = np.hstack([np.eye(6), np.zeros((6, 1))])
_H_BARO = np.array([[0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]])


def _inv(S: np.ndarray) -> np.ndarray:
    """S^-1 for filterpy's update: 1 / S of a (1, 1) S (the baro update), LAPACK's inverse
    otherwise (numpy.linalg.inv, filterpy's default)."""
    if S.shape == (1, 1):
        return 1.0 / S
    return np.linalg.inv(S)


def accel_psd_for_wind(wind: WindParams, *, floor_m2ps3: float = ACCEL_PSD_FLOOR_M2PS3) -> float:
    """White-acceleration intensity q_a (m^2/s^3) matching Gauss-Markov gusts: 2 sigma^2 / tau + floor."""
    return 2.0 * wind.gust_sigma_mps**2 / wind.gust_tau_s + floor_m2ps3


def nees(x_true6: np.ndarray, x_est6: np.ndarray, P6: np.ndarray) -> float:
    """Normalised estimation error squared: e^T P^-1 e, e = x_true - x_est (any dim n)."""
    e = np.asarray(x_true6, dtype=float).ravel() - np.asarray(x_est6, dtype=float).ravel()
    # eps = e^T P^-1 e
    return float(e @ np.linalg.solve(np.asarray(P6, dtype=float), e))


def chi2_band(dof: int, n_runs: int = 1, prob: float = 0.95) -> tuple[float, float]:
    """Two-sided `prob` band of the average of n_runs chi-square(dof) values.

    n_runs * mean ~ chi2(n_runs * dof), so the band is chi2.ppf((1 -+ prob)/2, n dof) / n.
    """
    n_dof = dof * n_runs
    lo = float(chi2.ppf(0.5 * (1.0 - prob), n_dof)) / n_runs
    hi = float(chi2.ppf(0.5 * (1.0 + prob), n_dof)) / n_runs
    return lo, hi


def kinematic_model(dt: float, *, accel_psd_m2ps3: float, baro_drift_psd_m2ps: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """F (7, 7), B (7, 3), Q (7, 7) of the filter's model for a step of dt (s): constant
    velocity per ENU axis driven by the commanded acceleration, white acceleration noise of
    PSD q_a (m^2/s^3) and a random-walk baro bias of PSD q_b (m^2/s). Shared by
    `OwnStateEstimator` and the array harness' batched filter."""
    F, B, Q = np.eye(DIM_X), np.zeros((DIM_X, 3)), np.zeros((DIM_X, DIM_X))
    kinematic_model_into(F, B, Q, dt, accel_psd_m2ps3=accel_psd_m2ps3, baro_drift_psd_m2ps=baro_drift_psd_m2ps)
    return F, B, Q


def kinematic_model_into(F: np.ndarray, B: np.ndarray, Q: np.ndarray, dt: float, *, accel_psd_m2ps3: float,
                         baro_drift_psd_m2ps: float) -> None:
    """Write the dt-dependent entries of `kinematic_model`'s F, B, Q into arrays that hold
    its constant ones (F = I elsewhere, zeros elsewhere in B and Q): in place, without
    allocating (a realtime agent's dt changes on every tick).

        F = [[I3, dt I3, 0], [0, I3, 0], [0, 0, 1]],  B = [[dt^2/2 I3], [dt I3], [0]]
        Q_kin = filterpy's Q_discrete_white_noise(dim=2, dt, var=q_a/dt, block_size=3,
                order_by_dim=False): per axis [[dt^4/4, dt^3/2], [dt^3/2, dt^2]] var,
                order [x y h vx vy vh]; Q[b, b] = q_b dt

    Each entry is computed as filterpy computes it, so the result is bit-identical
    (tests/test_estimator.py holds it against filterpy's function)."""
    var = accel_psd_m2ps3 / dt
    q_pp, q_pv, q_vv = .25 * dt**4 * var, .5 * dt**3 * var, dt**2 * var
    b_p = 0.5 * dt * dt
    for i in range(3):
        F[i, i + 3] = dt
        B[i, i] = b_p
        B[i + 3, i] = dt
        Q[i, i] = q_pp
        Q[i, i + 3] = Q[i + 3, i] = q_pv
        Q[i + 3, i + 3] = q_vv
    Q[IDX_B, IDX_B] = baro_drift_psd_m2ps * dt


class _AngleSmoother:
    """First-order low-pass on an angle (deg), through the shortest wrapped difference."""

    __slots__ = ("stamp_s", "tau_s", "value")

    def __init__(self, tau_s: float) -> None:
        self.tau_s = tau_s
        self.value: float | None = None
        self.stamp_s = 0.0

    def update(self, stamp_s: float, v: float, *, wrap: bool) -> None:
        if self.value is None:
            self.value = v % 360.0 if wrap else v
        else:
            dt = max(0.0, stamp_s - self.stamp_s)
            alpha = 1.0 - math.exp(-dt / self.tau_s) if self.tau_s > 0 else 1.0
            d = wrap_deg_180(v - self.value) if wrap else (v - self.value)
            self.value = self.value + alpha * d
            if wrap:
                self.value %= 360.0
        self.stamp_s = stamp_s


class OwnStateEstimator:
    """Kalman filter of one UAV's own kinematic state from GPS + baro (see module doc).

    Attributes: kf (filterpy KalmanFilter: x (7, 1), P (7, 7), F (7, 7), Q (7, 7),
    B (7, 3)); last_nis: {"gps": NIS of the last GPS update (6 dof), "baro": (1 dof)};
    rejected: counts of refused inputs by reason; gated: counts of NIS-gated updates.
    """

    def __init__(
        self,
        *,
        accel_psd_m2ps3: float = 0.5,
        baro_drift_psd_m2ps: float = 1e-4,
        baro_bias_sigma0_m: float = 5.0,
        max_pos_sigma_m: float = 50.0,
        max_dt_s: float = 1.0,
        gps_gate_prob: float | None = None,
        heading_tau_s: float = 0.2,
        airspeed_tau_s: float = 0.2,
    ) -> None:
        for name, v in (("accel_psd_m2ps3", accel_psd_m2ps3), ("baro_drift_psd_m2ps", baro_drift_psd_m2ps),
                        ("baro_bias_sigma0_m", baro_bias_sigma0_m), ("max_pos_sigma_m", max_pos_sigma_m),
                        ("max_dt_s", max_dt_s)):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        self.accel_psd_m2ps3 = float(accel_psd_m2ps3)
        self.baro_drift_psd_m2ps = float(baro_drift_psd_m2ps)
        self.baro_bias_sigma0_m = float(baro_bias_sigma0_m)
        self.max_pos_sigma_m = float(max_pos_sigma_m)
        self.max_dt_s = float(max_dt_s)
        self._gps_gate = None if gps_gate_prob is None else float(chi2.ppf(gps_gate_prob, 6))
        self.kf = KalmanFilter(dim_x=DIM_X, dim_z=6, dim_u=3)
        self.kf.inv = _inv  # S^-1 of the scalar baro update without a LAPACK call
        self._initialised = False
        self._cache_dt: float | None = None
        self._F = np.eye(DIM_X)
        self._B = np.zeros((DIM_X, 3))
        self._Q = np.zeros((DIM_X, DIM_X))
        # NIS of the last update per sensor: a float, or filterpy's (y, S^-1) of that
        # update, evaluated only when read (`last_nis`)
        self._nis: dict[str, float | tuple[np.ndarray, np.ndarray]] = {"gps": math.nan, "baro": math.nan}
        # buffers of z and R, filled per update (filterpy copies z and keeps no R it is given)
        self._z_gps = np.zeros((6, 1))
        self._R_gps = np.zeros((6, 6))
        self._z_baro = np.zeros((1, 1))
        self._R_baro = np.zeros((1, 1))
        self.rejected: dict[str, int] = {"dt": 0, "accel": 0, "gps": 0, "baro": 0, "heading": 0, "airspeed": 0}
        self.gated: dict[str, int] = {"gps": 0}
        self.counts: dict[str, int] = {"predict": 0, "gps": 0, "baro": 0}
        self._heading = _AngleSmoother(heading_tau_s)
        self._airspeed = _AngleSmoother(airspeed_tau_s)

    @classmethod
    def for_models(cls, sensor: SensorParams, wind: WindParams, **kw: float) -> OwnStateEstimator:
        """An estimator tuned to the given sensor and wind models (q_a from the gusts,
        q_b from the baro drift); keyword arguments override."""
        args: dict = {
            "accel_psd_m2ps3": accel_psd_for_wind(wind),
            "baro_drift_psd_m2ps": max(sensor.baro_drift_sigma_m_per_sqrt_s**2, 1e-10),
        }
        args.update(kw)
        return cls(**args)

    # ---- model --------------------------------------------------------------------
    def _model(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """F (7, 7), B (7, 3), Q (7, 7) for a step of dt (s), cached for a repeated dt."""
        if self._cache_dt is None or abs(dt - self._cache_dt) > 1e-9 * dt:
            # in place: filterpy's predict keeps no reference to the F, B, Q it is given
            kinematic_model_into(self._F, self._B, self._Q, dt, accel_psd_m2ps3=self.accel_psd_m2ps3,
                                 baro_drift_psd_m2ps=self.baro_drift_psd_m2ps)
            self._cache_dt = dt
        return self._F, self._B, self._Q

    # ---- inputs -------------------------------------------------------------------
    def predict(self, dt_s: float, accel_enu: np.ndarray | None = None) -> bool:
        """Propagate by dt_s (s) with the commanded ENU acceleration (3,) m/s^2 as input.

        Refused (counted in rejected["dt"], returns False) unless 0 < dt_s <= max_dt_s;
        a non-finite acceleration is counted and replaced by none. Does nothing before
        the first GPS fix.
        """
        if not (math.isfinite(dt_s) and 0.0 < dt_s <= self.max_dt_s):
            self.rejected["dt"] += 1
            return False
        u = None
        if accel_enu is not None:
            if isinstance(accel_enu, tuple) and len(accel_enu) == 3:
                # the agent's own (ax, ay, ah): checked as floats, no array round-trip
                try:
                    finite = all(map(math.isfinite, accel_enu))
                except TypeError:
                    finite = False
                if finite:
                    u = np.array(accel_enu, dtype=float).reshape(3, 1)
            else:
                u = np.asarray(accel_enu, dtype=float).reshape(3, 1)
                if not np.all(np.isfinite(u)):
                    u = None
            if u is None:
                self.rejected["accel"] += 1
        if not self._initialised:
            return False
        F, B, Q = self._model(float(dt_s))
        # x = F x + B u ;  P = F P F^T + Q
        self.kf.predict(u=u, B=B, F=F, Q=Q)
        self.counts["predict"] += 1
        return True

    def _initialise(self, fix: GpsFix) -> None:
        kf = self.kf
        # x0 = [z_gps, 0]
        kf.x = np.array([[fix.x_m], [fix.y_m], [fix.h_m], [fix.vx_mps], [fix.vy_mps], [fix.vh_mps], [0.0]])
        # P0 = diag(R_gps, sigma_b0^2)
        kf.P = np.diag([fix.hacc_m**2, fix.hacc_m**2, fix.vacc_m**2,
                        fix.sacc_mps**2, fix.sacc_mps**2, fix.sacc_mps**2, self.baro_bias_sigma0_m**2])
        self._initialised = True

    def update_gps(self, fix: GpsFix) -> bool:
        """Fuse a GPS fix: z (6, 1) = position + velocity, H (6, 7), R (6, 6) diagonal from
        the fix's accuracies. The first valid fix initialises the filter. Non-finite or
        non-positive accuracies are rejected and counted; returns True when fused."""
        if not fix.fix_ok:
            return False
        if not fix.is_finite() or fix.hacc_m <= 0.0 or fix.vacc_m <= 0.0 or fix.sacc_mps <= 0.0:
            self.rejected["gps"] += 1
            return False
        if not self._initialised:
            self._initialise(fix)
            self.counts["gps"] += 1
            return True
        z = self._z_gps
        z[:, 0] = (fix.x_m, fix.y_m, fix.h_m, fix.vx_mps, fix.vy_mps, fix.vh_mps)
        R = self._R_gps
        h2, s2 = fix.hacc_m * fix.hacc_m, fix.sacc_mps * fix.sacc_mps
        R.flat[::7] = (h2, h2, fix.vacc_m * fix.vacc_m, s2, s2, s2)  # the diagonal
        kf = self.kf
        if self._gps_gate is not None:
            # y = z - H x ;  S = H P H^T + R ;  NIS = y^T S^-1 y
            y = z - _H_GPS @ kf.x
            S = _H_GPS @ kf.P @ _H_GPS.T + R
            nis_pre = float(y.T @ np.linalg.solve(S, y))
            if nis_pre > self._gps_gate:
                self._nis["gps"] = nis_pre
                self.gated["gps"] += 1
                return False
        # y = z - H x ; S = H P H^T + R ; K = P H^T S^-1 ; x = x + K y ; P = (I-KH)P(I-KH)^T + K R K^T
        kf.update(z, R=R, H=_H_GPS)
        self._nis["gps"] = (kf.y, kf.SI)  # NIS = y^T S^-1 y, when read
        self.counts["gps"] += 1
        return True

    def update_baro(self, meas: BaroAltitude) -> bool:
        """Fuse a baro altitude: z = h + b, H (1, 7), R = sigma_m^2. Ignored before the
        first GPS fix; non-finite input rejected and counted. Returns True when fused."""
        if not meas.is_finite() or meas.sigma_m <= 0.0:
            self.rejected["baro"] += 1
            return False
        if not self._initialised:
            return False
        kf = self.kf
        # y = z - H x ; S = H P H^T + R ; K = P H^T S^-1 ; x = x + K y ; P = (I-KH)P(I-KH)^T + K R K^T
        self._z_baro[0, 0] = meas.h_m
        self._R_baro[0, 0] = meas.sigma_m * meas.sigma_m
        kf.update(self._z_baro, R=self._R_baro, H=_H_BARO)
        self._nis["baro"] = (kf.y, kf.SI)  # NIS = y^T S^-1 y, when read
        self.counts["baro"] += 1
        return True

    def update_heading(self, meas: HeadingMeas) -> bool:
        """Smooth the heading (deg) for publishing (not in the filter)."""
        if not meas.is_finite():
            self.rejected["heading"] += 1
            return False
        self._heading.update(meas.stamp_s, meas.heading_deg, wrap=True)
        return True

    def update_airspeed(self, meas: AirspeedMeas) -> bool:
        """Smooth the airspeed (m/s) for publishing (not in the filter)."""
        if not meas.is_finite() or meas.airspeed_mps < 0.0:
            self.rejected["airspeed"] += 1
            return False
        self._airspeed.update(meas.stamp_s, meas.airspeed_mps, wrap=False)
        return True

    def update(self, meas: Measurement) -> bool:
        """Dispatch any measurement to its update."""
        if isinstance(meas, GpsFix):
            return self.update_gps(meas)
        if isinstance(meas, BaroAltitude):
            return self.update_baro(meas)
        if isinstance(meas, HeadingMeas):
            return self.update_heading(meas)
        if isinstance(meas, AirspeedMeas):
            return self.update_airspeed(meas)
        raise TypeError(f"not a measurement: {type(meas).__name__}")

    # ---- outputs ------------------------------------------------------------------
    @property
    def last_nis(self) -> dict[str, float]:
        """{"gps": NIS of the last GPS update (6 dof), "baro": of the last baro update (1 dof)}:
        NIS = y^T S^-1 y of the update's innovation y and its covariance S; NaN before one."""
        return {k: v if isinstance(v, float) else float((v[0].T @ v[1] @ v[0]).item()) for k, v in self._nis.items()}

    @property
    def initialised(self) -> bool:
        """True once a GPS fix started the filter."""
        return self._initialised

    @property
    def pos_sigma_m(self) -> float:
        """Largest horizontal position 1-sigma (m)."""
        P = self.kf.P
        return math.sqrt(max(P[0, 0], P[1, 1]))

    @property
    def valid(self) -> bool:
        """False before the first GPS fix or when the position sigma exceeds max_pos_sigma_m."""
        if not self._initialised:
            return False
        P = self.kf.P
        if not max(P[0, 0], P[1, 1]) <= self.max_pos_sigma_m**2:  # a NaN variance too
            return False
        return all(map(math.isfinite, self.kf.x.ravel().tolist()))

    @property
    def x(self) -> np.ndarray:
        """State estimate (7,): [x, y, h, vx, vy, vh, b_baro]."""
        return self.kf.x.ravel().copy()

    @property
    def P(self) -> np.ndarray:  # noqa: N802 (textbook name)
        """State covariance (7, 7)."""
        return self.kf.P.copy()

    def covariance_diag(self) -> tuple[float, ...]:
        """Diagonal of P: variances of [x, y, h, vx, vy, vh, b_baro] (m^2, m^2/s^2)."""
        return tuple(self.kf.P.diagonal().tolist())  # Python floats

    @property
    def heading_deg(self) -> float:
        """Smoothed heading (deg cw from north); course over ground until one is measured."""
        if self._heading.value is not None:
            return float(self._heading.value)
        x = self.kf.x.ravel()
        return math.degrees(math.atan2(x[3], x[4])) % 360.0

    @property
    def airspeed_mps(self) -> float:
        """Smoothed airspeed (m/s); ground speed until one is measured."""
        if self._airspeed.value is not None:
            return float(self._airspeed.value)
        x = self.kf.x.ravel()
        return math.hypot(x[3], x[4])

    def state(self, uav_id: int, stamp_s: float) -> KinematicState:
        """The estimate as a KinematicState stamped stamp_s (valid as `valid`)."""
        x = self.kf.x.ravel().tolist()
        return KinematicState(uav_id, stamp_s, x[0], x[1], x[2], x[3], x[4], x[5], self.valid)
