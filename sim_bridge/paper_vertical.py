"""The paper's vertical scenario (Sec. VI, Figs. 7-8) on its own model, with exact states.

Frame: altitude h up (ENU) in metres, vertical speed vh in m/s (positive up),
accelerations in m/s^2. No sensors, estimator, network or saturation: every UAV knows
every state exactly, the plant is the double integrator of Eq. 6, the followers run
Eq. 21 (consensus of Eq. 18 plus f_ca of Eq. 13, evaluated by the very functions the
onboard controller calls: `onboard.core.consensus.consensus_accel` and
`onboard.core.vertical_apf.apf_force_on`), the leader flies at a constant climb
rate (0 in the paper: constant 600 m). Horizontal distances are frozen, so the safe
regions overlap horizontally all the time when they are below 2r (default 0 m).
Integration: classic fourth-order Runge-Kutta at dt = 1 ms, sampled every 10 ms.

The same experiment flown on other plants (the harness's point mass and JSBSim airframes,
`sim_bridge.paper`) is compared with this model through `AltitudeTrace`: the measures
(`plant_figures`: settling, overshoot, steady consensus error against the paper's 1.2 m,
vertical gaps, how closely h'' follows the commanded acceleration of Eq. 6) are pure
functions of sampled arrays; flying, files and figures stay outside them.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from onboard.core.analysis import lyapunov_v, m_matrix
from onboard.core.consensus import consensus_accel
from onboard.core.graph import FormationGraph
from onboard.core.vertical_apf import apf_force_on, overlaps, pair_force_unchecked, total_potential
from zenflock.params import VerticalParams

PAPER_IDS = (1, 2, 3)
PAPER_LEADER = 1
PAPER_H0 = (600.0, 601.2, 598.8)
PAPER_VH0 = (0.0, 0.0, 0.0)
PAPER_OFFSETS = (0.0, 0.0, 0.0)
#: Sec. VI-A: "the altitude gap between them was constrained to be no more than 1.2 m" (m)
PAPER_MAX_ALT_GAP_M = 1.2


@dataclass(frozen=True)
class VerticalRun:
    """Sampled trajectories of one run; arrays are (T, N) with columns in `ids` order.

    t_s (T,): sample times (s); h_m: altitudes (m); vh_mps: vertical speeds (m/s);
    ah_mps2: applied vertical accelerations (m/s^2, 0 for the leader); f_ca_mps2: the
    collision-avoidance part of it (Eq. 13, 0 for the leader and without CA);
    V (T,): Eq. 28 with U_c included when CA is on (without CA the potential plays no
    part in the dynamics and V is the quadratic part alone).
    """

    t_s: np.ndarray
    ids: tuple[int, ...]
    roles: tuple[str, ...]
    h_m: np.ndarray
    vh_mps: np.ndarray
    ah_mps2: np.ndarray
    f_ca_mps2: np.ndarray
    V: np.ndarray
    with_ca: bool
    offsets_m: tuple[float, ...]
    params: VerticalParams

    @property
    def leader_index(self) -> int:
        return self.roles.index("leader")

    def gap(self, i_id: int, j_id: int) -> np.ndarray:
        """Vertical gap h_i - h_j over time (m)."""
        return self.h_m[:, self.ids.index(i_id)] - self.h_m[:, self.ids.index(j_id)]

    def pairs(self) -> list[tuple[int, int]]:
        return [(a, b) for k, a in enumerate(self.ids) for b in self.ids[k + 1 :]]


def _aligned(name: str, values: Sequence[float], n: int) -> list[float]:
    out = [float(v) for v in values]
    if len(out) != n:
        raise ValueError(f"simulate_vertical: {name} has {len(out)} values for {n} UAVs")
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"simulate_vertical: {name} must be finite, got {out}")
    return out


def _equidistant_xy(n: int, distance_m: float) -> list[tuple[float, float]]:
    """Horizontal positions (m) with every pair `distance_m` apart.

    In the plane that exists for n <= 3 (a point, a segment, an equilateral triangle) or
    distance 0 (all on top of each other); otherwise ValueError: give xy_m.
    """
    if distance_m == 0.0:
        return [(0.0, 0.0)] * n
    if n > 3:
        raise ValueError(
            f"simulate_vertical: {n} UAVs cannot all be horizontal_distance_m = {distance_m} m apart in the plane; give xy_m"
        )
    corners = [(0.0, 0.0), (distance_m, 0.0), (0.5 * distance_m, 0.5 * math.sqrt(3.0) * distance_m)]
    return corners[:n]


def simulate_vertical(
    *,
    with_ca: bool,
    params: VerticalParams = VerticalParams(),  # noqa: B008 (frozen, immutable)
    duration_s: float = 60.0,
    dt_s: float = 1e-3,
    sample_dt_s: float = 0.01,
    h0: Sequence[float] = PAPER_H0,
    vh0: Sequence[float] = PAPER_VH0,
    offsets: Sequence[float] = PAPER_OFFSETS,
    horizontal_distance_m: float = 0.0,
    graph: FormationGraph | None = None,
    xy_m: Sequence[tuple[float, float]] | None = None,
) -> VerticalRun:
    """Integrate Eq. 6 with Eq. 21 by RK4 and sample it.

    graph: the communication graph (default: the paper's complete graph on ids 1, 2, 3
    with leader 1); h0 (m), vh0 (m/s), offsets (m) are aligned with graph.uav_ids; the
    leader's offset must be 0 and its vh0 is its constant climb rate. Every pair is
    `horizontal_distance_m` apart horizontally (possible for up to 3 UAVs, or at 0 m)
    unless xy_m gives fixed positions (m, aligned with graph.uav_ids).
    The followers' acceleration is evaluated by the flight code's own functions,
    `onboard.core.consensus.consensus_accel` (Eq. 18/19) and
    `onboard.core.vertical_apf.apf_force_on` (Eq. 13, N_all = the number of UAVs), as
    `onboard.core.controller.FlightController` calls them; U_c in V by
    `vertical_apf.total_potential`. Raises ValueError on inconsistent inputs.
    """
    g = graph if graph is not None else FormationGraph.complete(PAPER_IDS, PAPER_LEADER)
    ids = g.uav_ids
    n = len(ids)
    h = _aligned("h0", h0, n)
    v = _aligned("vh0", vh0, n)
    d = _aligned("offsets", offsets, n)
    lead = ids.index(g.leader_id)
    if d[lead] != 0.0:
        raise ValueError(f"simulate_vertical: the leader's offset must be 0, got {d[lead]}")
    if not (0.0 < dt_s <= 0.1) or not (duration_s > 0.0) or not (sample_dt_s >= dt_s):
        raise ValueError(
            f"simulate_vertical: need 0 < dt_s <= 0.1, sample_dt_s >= dt_s and duration_s > 0 "
            f"(got dt_s={dt_s}, sample_dt_s={sample_dt_s}, duration_s={duration_s})"
        )
    steps_per_sample = round(sample_dt_s / dt_s)
    n_samples = round(duration_s / sample_dt_s)
    if abs(steps_per_sample * dt_s - sample_dt_s) > 1e-9 * sample_dt_s or abs(n_samples * sample_dt_s - duration_s) > 1e-9 * duration_s:
        raise ValueError("simulate_vertical: sample_dt_s must be a multiple of dt_s and duration_s a multiple of sample_dt_s")

    if xy_m is None:
        if not (horizontal_distance_m >= 0.0 and math.isfinite(horizontal_distance_m)):
            raise ValueError(f"simulate_vertical: horizontal_distance_m must be finite and >= 0, got {horizontal_distance_m}")
        xy = _equidistant_xy(n, float(horizontal_distance_m))
    else:
        xy = [(float(x), float(y)) for x, y in xy_m]
        if len(xy) != n:
            raise ValueError(f"simulate_vertical: xy_m has {len(xy)} positions for {n} UAVs")

    g0, g1 = params.gamma0, params.gamma1
    followers = [k for k in range(n) if k != lead]
    # graph neighbours of each follower (Eq. 18's a_ij, the leader included when linked)
    nbrs = {k: [ids.index(j) for j in g.neighbours(ids[k])] for k in followers}

    def forces(hs: list[float], vs: list[float]) -> tuple[list[float], list[float]]:
        # the flight code's law, the functions the onboard controller calls
        acc = [0.0] * n
        fca = [0.0] * n
        states = [(ids[j], hs[j], xy[j]) for j in range(n)]  # for Eq. 13, in id order
        for k in followers:
            # Eq. 18 with Eq. 19
            a = consensus_accel(h_m=hs[k], vh_mps=vs[k], d_m=d[k], neighbours=[(hs[j], vs[j], d[j]) for j in nbrs[k]],
                                gamma0=g0, gamma1=g1)
            if with_ca:
                # Eq. 13 over every other UAV (Eq. 10 sums over all j), N_all = n
                fca[k] = apf_force_on(ids[k], hs[k], xy[k], states[:k] + states[k + 1:], n, params)
            acc[k] = a + fca[k]  # Eq. 21
        return acc, fca

    M = m_matrix(g)
    d_f = np.array([d[k] for k in followers])

    def v_of(hs: list[float], vs: list[float]) -> float:
        # Eq. 28 with errors from leader + offsets; U_c of Eqs. 10-12 over all pairs
        e = np.array([hs[k] for k in followers]) - d_f - hs[lead]
        ev = np.array([vs[k] for k in followers]) - vs[lead]
        u_c = total_potential(ids, hs, xy, params) if with_ca else 0.0
        return lyapunov_v(e, ev, M, gamma0=g0, U_c=u_c)

    T = n_samples + 1
    t_out = np.arange(T) * sample_dt_s
    H = np.empty((T, n))
    VH = np.empty((T, n))
    AH = np.empty((T, n))
    FCA = np.empty((T, n))
    VV = np.empty(T)

    def record(s: int) -> None:
        acc, fca = forces(h, v)
        H[s] = h
        VH[s] = v
        AH[s] = acc
        FCA[s] = fca
        VV[s] = v_of(h, v)

    record(0)
    half = 0.5 * dt_s
    sixth = dt_s / 6.0
    rng = range(n)
    for s in range(1, T):
        for _ in range(steps_per_sample):
            # classic RK4 on x = (h, v), x' = (v, a(h, v))
            a1, _f = forces(h, v)
            h2 = [h[i] + half * v[i] for i in rng]
            v2 = [v[i] + half * a1[i] for i in rng]
            a2, _f = forces(h2, v2)
            h3 = [h[i] + half * v2[i] for i in rng]
            v3 = [v[i] + half * a2[i] for i in rng]
            a3, _f = forces(h3, v3)
            h4 = [h[i] + dt_s * v3[i] for i in rng]
            v4 = [v[i] + dt_s * a3[i] for i in rng]
            a4, _f = forces(h4, v4)
            h = [h[i] + sixth * (v[i] + 2.0 * v2[i] + 2.0 * v3[i] + v4[i]) for i in rng]
            v = [v[i] + sixth * (a1[i] + 2.0 * a2[i] + 2.0 * a3[i] + a4[i]) for i in rng]
        record(s)

    roles = tuple("leader" if k == lead else "follower" for k in range(n))
    return VerticalRun(
        t_s=t_out, ids=ids, roles=roles, h_m=H, vh_mps=VH, ah_mps2=AH, f_ca_mps2=FCA, V=VV,
        with_ca=with_ca, offsets_m=tuple(d), params=params,
    )


def hand_equilibrium_gap(params: VerticalParams = VerticalParams()) -> float:  # noqa: B008
    """Settled follower gap a of the paper's scenario with CA, solved by hand.

    Leader at 0, followers at +a and -a (symmetry), all linked, regions overlapping
    horizontally: the consensus pull on the upper follower, 3 gamma0 a, balances the
    pair forces from the leader (gap a) and the other follower (gap 2a), with factor
    2/(N_all-1) = 1: 3 gamma0 a = F(a) + F(2a), F(s) = k_h (1/(s+1) - 1/(Dh+1))/(s+1)^2.
    Valid while 2a <= Dh. Solved by bisection (m).
    """
    inv = 1.0 / (params.safe_height_m + 1.0)

    def residual(a: float) -> float:
        return pair_force_unchecked(a, 1.0, params.k_h, inv) + pair_force_unchecked(2 * a, 1.0, params.k_h, inv) - 3 * params.gamma0 * a

    lo, hi = 1e-12, params.safe_height_m / 2.0
    if residual(lo) <= 0.0 or residual(hi) >= 0.0:
        raise ValueError("hand_equilibrium_gap: no sign change on (0, Dh/2]")
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if residual(mid) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def write_vertical_csv(path: Path, run: VerticalRun) -> None:
    """Long format, one row per UAV per sample, sample-major, UAVs in id order.

    Columns: t_s, uav_id, role, h_m, vh_mps, ah_mps2, f_ca_mps2, then h_err_m (altitude
    minus leader minus offset) and V (Eq. 28, repeated on each row of a sample).
    """
    path = Path(path)
    lead = run.leader_index
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "uav_id", "role", "h_m", "vh_mps", "ah_mps2", "f_ca_mps2", "h_err_m", "V"])
        for s, t in enumerate(run.t_s):
            h_l = run.h_m[s, lead]
            for k, uid in enumerate(run.ids):
                w.writerow([
                    f"{t:.3f}", uid, run.roles[k],
                    f"{run.h_m[s, k]:.10f}", f"{run.vh_mps[s, k]:.10e}",
                    f"{run.ah_mps2[s, k]:.10e}", f"{run.f_ca_mps2[s, k]:.10e}",
                    f"{run.h_m[s, k] - h_l - run.offsets_m[k]:.10e}", f"{run.V[s]:.12e}",
                ])


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_fig7(run_no_ca: VerticalRun, run_ca: VerticalRun, path: Path) -> None:
    """Fig. 7: altitude of each UAV relative to the leader, (a) without, (b) with CA."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for ax, run, title in ((axes[0], run_no_ca, "(a) without collision avoidance"), (axes[1], run_ca, "(b) with collision avoidance")):
        lead = run.leader_index
        for k, uid in enumerate(run.ids):
            rel = run.h_m[:, k] - run.h_m[:, lead]
            style = "k--" if k == lead else "-"
            ax.plot(run.t_s, rel, style, label=f"UAV {uid} ({run.roles[k]})")
        ax.set_title(title)
        ax.set_ylabel("h - h_leader (m)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right")
    axes[1].set_xlabel("t (s)")
    fig.suptitle("Vertical relative distance (paper Fig. 7, exact-state model)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_fig8(run_no_ca: VerticalRun, run_ca: VerticalRun, path: Path) -> None:
    """Fig. 8: pairwise vertical gaps h_i - h_j with the +-dh band and the zero line."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for ax, run, title in ((axes[0], run_no_ca, "(a) without collision avoidance"), (axes[1], run_ca, "(b) with collision avoidance")):
        dh = run.params.safe_height_m
        ax.axhspan(-dh, dh, color="tab:red", alpha=0.08, label=f"|gap| <= dh = {dh:g} m")
        ax.axhline(0.0, color="k", lw=0.8)
        for i_id, j_id in run.pairs():
            ax.plot(run.t_s, run.gap(i_id, j_id), label=f"h{i_id} - h{j_id}")
        ax.set_title(title)
        ax.set_ylabel("vertical gap (m)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[1].set_xlabel("t (s)")
    fig.suptitle("Pairwise vertical gaps (paper Fig. 8, exact-state model)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_lyapunov(run: VerticalRun, path: Path, *, compare: VerticalRun | None = None) -> None:
    """V of Eq. 28 over time (log scale) for `run` and optionally a second run."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    for r in (run, compare):
        if r is None:
            continue
        label = "with CA (V incl. U_c)" if r.with_ca else "without CA"
        ax.semilogy(r.t_s, np.maximum(r.V, 1e-300), label=label)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("V (m^2/s^2)")
    ax.set_title("Lyapunov function V of Eq. 28 (leader input zero)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def v_increase(run: VerticalRun) -> tuple[float, float]:
    """Largest increase of V between consecutive samples: (absolute, relative to max V)."""
    inc = float(max(0.0, np.max(np.diff(run.V)))) if run.V.size > 1 else 0.0
    scale = float(np.max(np.abs(run.V))) or 1.0
    return inc, inc / scale


def _run_summary(run: VerticalRun, *, transient_s: float, settle_window_s: float, v_rel_tol: float) -> dict[str, Any]:
    after = run.t_s >= transient_s
    last = run.t_s >= run.t_s[-1] - settle_window_s
    out: dict[str, Any] = {"final_gap_m": {}, "min_abs_gap_after_transient_m": {}, "min_abs_gap_m": {},
                           "settled_gap_m": {}, "settle_change_last_window_m": {}}
    for i_id, j_id in run.pairs():
        key = f"{i_id}-{j_id}"
        gap = run.gap(i_id, j_id)
        out["final_gap_m"][key] = float(gap[-1])
        out["min_abs_gap_after_transient_m"][key] = float(np.min(np.abs(gap[after])))
        out["min_abs_gap_m"][key] = float(np.min(np.abs(gap)))
        out["settled_gap_m"][key] = float(np.mean(gap[last]))
        out["settle_change_last_window_m"][key] = float(np.ptp(gap[last]))
    inc, rel = v_increase(run)
    out["V_initial"] = float(run.V[0])
    out["V_final"] = float(run.V[-1])
    out["V_max_increase"] = inc
    out["V_max_increase_rel"] = rel
    out["V_non_increasing"] = bool(rel <= v_rel_tol)
    return out


def vertical_summary(
    run_no_ca: VerticalRun,
    run_ca: VerticalRun,
    *,
    transient_s: float = 20.0,
    settle_window_s: float = 10.0,
    v_rel_tol: float = 1e-9,
) -> dict[str, Any]:
    """JSON-ready figures of the two runs: gaps per pair (h_i - h_j, i < j), settling, V.

    Per run: final gap, minimum |gap| after `transient_s` and overall, settled gap (mean
    over the last `settle_window_s`) and its peak-to-peak change there, V's first and last
    value, its largest sample-to-sample increase (absolute and relative to max V) and
    whether that stays within `v_rel_tol` (RK4 roundoff). Adds the hand equilibrium gap
    of hand_equilibrium_gap() for comparison with the CA run.
    """
    p = run_ca.params
    summary: dict[str, Any] = {
        "model": "exact states, Eq. 6 double integrator, Eq. 21 (Eq. 18 + Eq. 13), RK4",
        "sample_dt_s": float(run_ca.t_s[1] - run_ca.t_s[0]) if run_ca.t_s.size > 1 else 0.0,
        "duration_s": float(run_ca.t_s[-1]),
        "params": {"gamma0": p.gamma0, "gamma1": p.gamma1, "k_h": p.k_h, "safe_height_m": p.safe_height_m,
                   "safe_radius_m": p.safe_radius_m, "overlap_test": p.overlap_test},
        "no_ca": _run_summary(run_no_ca, transient_s=transient_s, settle_window_s=settle_window_s, v_rel_tol=v_rel_tol),
        "ca": _run_summary(run_ca, transient_s=transient_s, settle_window_s=settle_window_s, v_rel_tol=v_rel_tol),
    }
    try:
        summary["hand_equilibrium_follower_gap_m"] = hand_equilibrium_gap(p)
    except ValueError:
        summary["hand_equilibrium_follower_gap_m"] = None
    return summary


def run_paper_vertical(out_dir: Path) -> dict[str, Any]:
    """Run the paper's vertical scenario with and without CA and write its artefacts.

    Writes vertical_no_ca.csv, vertical_ca.csv, fig7_vertical.png, fig8_vertical_gaps.png
    and fig_lyapunov.png into out_dir (created if missing); returns vertical_summary().
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run_no_ca = simulate_vertical(with_ca=False)
    run_ca = simulate_vertical(with_ca=True)
    write_vertical_csv(out / "vertical_no_ca.csv", run_no_ca)
    write_vertical_csv(out / "vertical_ca.csv", run_ca)
    plot_fig7(run_no_ca, run_ca, out / "fig7_vertical.png")
    plot_fig8(run_no_ca, run_ca, out / "fig8_vertical_gaps.png")
    plot_lyapunov(run_ca, out / "fig_lyapunov.png", compare=run_no_ca)
    summary = vertical_summary(run_no_ca, run_ca)
    summary["files"] = ["vertical_no_ca.csv", "vertical_ca.csv", "fig7_vertical.png", "fig8_vertical_gaps.png", "fig_lyapunov.png"]
    return summary


# ---- the same experiment across plants ---------------------------------------------------


@dataclass(frozen=True)
class AltitudeTrace:
    """The vertical experiment as flown on one plant, sampled on a uniform time base.

    plant: the plant's key ("linear", "point-mass", "jsbsim": the CSV's plant column);
    label: its name in the legends; t_s (T,): sample times (s); ids (N,): UAV ids, the
    columns of every array; leader_id; h_m (T, N): true altitude (m, up); vh_mps (T, N):
    true vertical speed (m/s, up); ah_cmd_mps2 (T, N): the vertical acceleration the law
    commanded at the sample (m/s^2, up; Eq. 21 at the followers, the leader's altitude
    hold at the leader), held until the next sample; xy_m (T, N, 2): true horizontal
    position (m, ENU); offsets_m (N,): desired offsets d_hi of Eq. 19 (m, 0 at the leader).
    """

    plant: str
    label: str
    t_s: np.ndarray
    ids: tuple[int, ...]
    leader_id: int
    h_m: np.ndarray
    vh_mps: np.ndarray
    ah_cmd_mps2: np.ndarray
    xy_m: np.ndarray
    offsets_m: tuple[float, ...]

    @property
    def leader_index(self) -> int:
        return self.ids.index(self.leader_id)

    @property
    def follower_ids(self) -> tuple[int, ...]:
        return tuple(u for u in self.ids if u != self.leader_id)

    def pairs(self) -> list[tuple[int, int]]:
        return [(a, b) for k, a in enumerate(self.ids) for b in self.ids[k + 1 :]]

    def gap(self, i_id: int, j_id: int) -> np.ndarray:
        """Vertical gap h_i - h_j over time (m)."""
        return self.h_m[:, self.ids.index(i_id)] - self.h_m[:, self.ids.index(j_id)]

    def horizontal_distance(self, i_id: int, j_id: int) -> np.ndarray:
        """Horizontal distance l between UAVs i and j over time (m, Eq. 9's l_r)."""
        d = self.xy_m[:, self.ids.index(i_id)] - self.xy_m[:, self.ids.index(j_id)]
        return np.hypot(d[:, 0], d[:, 1])


def trace_of_run(run: VerticalRun, *, xy_m: Sequence[tuple[float, float]], plant: str = "linear",
                 label: str = "linear model (Eq. 6, exact states)") -> AltitudeTrace:
    """A run of `simulate_vertical` as an AltitudeTrace; xy_m: its frozen horizontal
    positions (m, aligned with run.ids), the ones it was simulated with."""
    xy = np.asarray(xy_m, dtype=float)
    if xy.shape != (len(run.ids), 2):
        raise ValueError(f"trace_of_run: xy_m has shape {xy.shape}, expected ({len(run.ids)}, 2)")
    return AltitudeTrace(
        plant=plant, label=label, t_s=run.t_s, ids=run.ids, leader_id=run.ids[run.leader_index],
        h_m=run.h_m, vh_mps=run.vh_mps, ah_cmd_mps2=run.ah_mps2,
        xy_m=np.broadcast_to(xy, (run.t_s.size, *xy.shape)).copy(), offsets_m=run.offsets_m,
    )


def consensus_error(tr: AltitudeTrace) -> np.ndarray:
    """Altitude consensus error e_i = h_i - h_L - d_hi (m, (T, N)), the follower error of
    Eq. 19 and Eq. 28 against the leader L; NaN in the leader's column."""
    e = tr.h_m - tr.h_m[:, [tr.leader_index]] - np.asarray(tr.offsets_m, dtype=float)[None, :]
    e[:, tr.leader_index] = np.nan
    return e


def settling_time(t_s: np.ndarray, e_m: np.ndarray, *, band_m: float) -> float | None:
    """First sample time (s) from which |e| stays within band_m to the end; None when the
    last sample is outside it (not settled within the run)."""
    outside = np.abs(e_m) > band_m
    if outside[-1]:
        return None
    if not outside.any():
        return float(t_s[0])
    return float(t_s[int(np.flatnonzero(outside)[-1]) + 1])


def overshoot(t_s: np.ndarray, e_m: np.ndarray, *, until_s: float) -> tuple[float, float | None]:
    """Largest excursion of e past zero, opposite to its initial sign, before until_s:
    (overshoot in m >= 0, its time in s or None when there is none). After until_s an
    excursion is the steady error (measured apart), not an overshoot."""
    sign = float(np.sign(e_m[0]))
    window = t_s < until_s
    if sign == 0.0 or not window.any():
        return 0.0, None
    past = -sign * e_m[window]
    k = int(np.argmax(past))
    if past[k] <= 0.0:
        return 0.0, None
    return float(past[k]), float(t_s[k])


def accel_tracking(t_s: np.ndarray, vh_mps: np.ndarray, ah_cmd_mps2: np.ndarray, *,
                   max_lag_s: float = 2.0) -> dict[str, float]:
    """How closely the realised vertical acceleration follows the command (Eq. 6 says
    h'' = T_total / m exactly: the paper's model tracks with no error and no lag).

    Realised a_k = (vh_{k+1} - vh_k) / dt over each sample interval (the command is held
    over it); for every lag L = 0 .. max_lag_s in whole samples, the rms of
    a_k - ah_cmd_{k-L} over the same samples k >= max_lag. Returns rms_cmd_mps2 (the
    command's rms there), rms_error_mps2 (at lag 0), best_lag_s and rms_error_best_lag_mps2
    (the lag of least rms error: the plant's delay at the sample resolution).
    Raises ValueError unless t_s is uniform and longer than max_lag_s.
    """
    dt = np.diff(t_s)
    if dt.size < 2 or not np.allclose(dt, dt[0], rtol=1e-6, atol=1e-9) or dt[0] <= 0.0:
        raise ValueError("accel_tracking: t_s must be uniform and increasing with at least 3 samples")
    a = np.diff(vh_mps) / dt[0]
    lmax = round(max_lag_s / dt[0])
    if lmax >= a.size:
        raise ValueError(f"accel_tracking: max_lag_s {max_lag_s} is not shorter than the run")
    k = np.arange(lmax, a.size)
    rms = [float(np.sqrt(np.mean((a[k] - ah_cmd_mps2[k - lag]) ** 2))) for lag in range(lmax + 1)]
    best = int(np.argmin(rms))
    return {"rms_cmd_mps2": float(np.sqrt(np.mean(ah_cmd_mps2[k] ** 2))), "rms_error_mps2": rms[0],
            "best_lag_s": best * float(dt[0]), "rms_error_best_lag_mps2": rms[best]}


def close_pair(tr: AltitudeTrace) -> tuple[int, int]:
    """The pair (i < j) that comes closest horizontally over the run: the one whose
    vertical separation would matter first (Eq. 9 needs l <= 2r)."""
    return min(tr.pairs(), key=lambda p: float(np.min(tr.horizontal_distance(*p))))


def plant_figures(
    tr: AltitudeTrace,
    *,
    params: VerticalParams,
    steady_from_s: float,
    settle_band_m: float,
    paper_bound_m: float = PAPER_MAX_ALT_GAP_M,
    max_lag_s: float = 2.0,
) -> dict[str, Any]:
    """JSON-ready measures of one plant's flight of the vertical experiment.

    Per follower (e_i of `consensus_error`, m): initial error, settling time into
    +-settle_band_m (s, None if never), overshoot before steady_from_s (m and % of the
    initial error, with its time), largest |e_i| over the run (above the initial error
    when the follower first moved away), largest and rms |e_i| from steady_from_s on; over all
    followers the largest steady |e| and whether it stays within paper_bound_m (Sec. VI-A:
    1.2 m). The leader's largest departure from its initial altitude (m; the paper's leader
    holds 600 m exactly). Per pair: smallest |h_i - h_j| (m) overall and from
    steady_from_s, smallest horizontal distance l (m) and the samples whose safe regions
    overlap (Eq. 9's test, `vertical_apf.overlaps`: only then does the APF of Eq. 13 act);
    the smallest vertical gap of all pairs; the close pair (`close_pair`) and its numbers.
    Per UAV: `accel_tracking` of the commanded vertical acceleration (Eq. 6).
    """
    e = consensus_error(tr)
    t = tr.t_s
    steady = t >= steady_from_s
    if not steady.any():
        raise ValueError(f"plant_figures: steady_from_s {steady_from_s} is after the run's end {t[-1]}")
    followers: dict[str, Any] = {}
    for uid in tr.follower_ids:
        ei = e[:, tr.ids.index(uid)]
        e0 = float(ei[0])
        over, over_t = overshoot(t, ei, until_s=steady_from_s)
        followers[str(uid)] = {
            "initial_error_m": e0,
            "settling_time_s": settling_time(t, ei, band_m=settle_band_m),
            "overshoot_m": over,
            "overshoot_pct": 100.0 * over / abs(e0) if e0 != 0.0 else 0.0,
            "overshoot_at_s": over_t,
            "max_abs_error_m": float(np.max(np.abs(ei))),
            "max_abs_error_steady_m": float(np.max(np.abs(ei[steady]))),
            "rms_error_steady_m": float(np.sqrt(np.mean(ei[steady] ** 2))),
        }
    worst = max(f["max_abs_error_steady_m"] for f in followers.values())
    pairs: dict[str, Any] = {}
    for i_id, j_id in tr.pairs():
        g = tr.gap(i_id, j_id)
        lr = tr.horizontal_distance(i_id, j_id)
        pairs[f"{i_id}-{j_id}"] = {
            "min_abs_vertical_gap_m": float(np.min(np.abs(g))),
            "min_abs_vertical_gap_steady_m": float(np.min(np.abs(g[steady]))),
            "min_horizontal_distance_m": float(np.min(lr)),
            "overlap_samples": sum(overlaps(float(dh), float(lk), params) for dh, lk in zip(g, lr, strict=True)),
        }
    cp = f"{close_pair(tr)[0]}-{close_pair(tr)[1]}"
    h_l = tr.h_m[:, tr.leader_index]
    return {
        "plant": tr.plant,
        "label": tr.label,
        "followers": followers,
        "max_abs_consensus_error_steady_m": worst,
        "within_paper_bound": bool(worst <= paper_bound_m),
        "leader_max_deviation_m": float(np.max(np.abs(h_l - h_l[0]))),
        "pairs": pairs,
        "min_vertical_gap_m": min(p["min_abs_vertical_gap_m"] for p in pairs.values()),
        "close_pair": cp,
        "close_pair_safe_regions_overlap": pairs[cp]["overlap_samples"] > 0,
        "accel_tracking": {str(uid): accel_tracking(t, tr.vh_mps[:, n], tr.ah_cmd_mps2[:, n], max_lag_s=max_lag_s)
                           for n, uid in enumerate(tr.ids)},
    }


def altitude_difference(a: AltitudeTrace, b: AltitudeTrace) -> dict[str, float]:
    """Largest |h_a - h_b| per UAV (m) of two flights on the same time base (ValueError
    otherwise): with the same seed the sensor noise is the same, so it is the plants'."""
    if a.ids != b.ids or a.t_s.shape != b.t_s.shape or not np.allclose(a.t_s, b.t_s, atol=1e-9):
        raise ValueError(f"altitude_difference: {a.plant} and {b.plant} are not on one time base and id set")
    return {str(uid): float(np.max(np.abs(a.h_m[:, n] - b.h_m[:, n]))) for n, uid in enumerate(a.ids)}


def write_plants_csv(path: Path, traces: Sequence[AltitudeTrace]) -> None:
    """Long format, one row per plant per sample per UAV (plant-major, UAVs in id order).

    Columns: plant, t_s, uav_id, role, h_m, vh_mps, ah_cmd_mps2, h_err_m (e_i of
    `consensus_error`, empty for the leader), x_m, y_m.
    """
    with Path(path).open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["plant", "t_s", "uav_id", "role", "h_m", "vh_mps", "ah_cmd_mps2", "h_err_m", "x_m", "y_m"])
        for tr in traces:
            e = consensus_error(tr)
            lead = tr.leader_index
            for s, t in enumerate(tr.t_s):
                for k, uid in enumerate(tr.ids):
                    w.writerow([
                        tr.plant, f"{t:.3f}", uid, "leader" if k == lead else "follower",
                        f"{tr.h_m[s, k]:.6f}", f"{tr.vh_mps[s, k]:.6f}", f"{tr.ah_cmd_mps2[s, k]:.6f}",
                        "" if k == lead else f"{e[s, k]:.6f}", f"{tr.xy_m[s, k, 0]:.3f}", f"{tr.xy_m[s, k, 1]:.3f}",
                    ])


PLANT_COLOUR = {"linear": "k", "point-mass": "tab:blue", "jsbsim": "tab:orange"}


def plot_plants(
    traces: Sequence[AltitudeTrace],
    path: Path,
    *,
    params: VerticalParams,
    steady_from_s: float,
    settle_band_m: float,
    paper_bound_m: float = PAPER_MAX_ALT_GAP_M,
) -> None:
    """The experiment on every plant, on shared axes: top row, the altitude h (m) of each
    UAV; bottom row, each follower's consensus error e_i (m) with the paper's +-1.2 m and
    the settling band, and the vertical gap of the close pair (of the last trace) with its
    smallest horizontal distance against 2r."""
    plt = _plt()
    ref = traces[-1]
    n = len(ref.ids)
    fig, axes = plt.subplots(2, n, figsize=(4.6 * n, 7.5), sharex=True)
    for col, uid in enumerate(ref.ids):
        ax = axes[0, col]
        for tr in traces:
            ax.plot(tr.t_s, tr.h_m[:, tr.ids.index(uid)], color=PLANT_COLOUR.get(tr.plant), lw=1.1, label=tr.label)
        role = "leader" if uid == ref.leader_id else "follower"
        ax.set_title(f"UAV {uid} ({role}): altitude")
        ax.set_ylabel("h (m)")
        ax.grid(True, alpha=0.3)
    y0, y1 = zip(*(axes[0, c].get_ylim() for c in range(n)), strict=True)
    for c in range(n):
        axes[0, c].set_ylim(min(y0), max(y1))
    followers = ref.follower_ids
    for col, uid in enumerate(followers):
        ax = axes[1, col]
        for tr in traces:
            ax.plot(tr.t_s, consensus_error(tr)[:, tr.ids.index(uid)], color=PLANT_COLOUR.get(tr.plant), lw=1.1,
                    label=tr.label)
        ax.axhspan(-settle_band_m, settle_band_m, color="tab:green", alpha=0.10, label=f"+-{settle_band_m:g} m (settled)")
        for sgn in (-1.0, 1.0):
            ax.axhline(sgn * paper_bound_m, color="tab:red", ls=":", lw=1.0,
                       label=f"+-{paper_bound_m:g} m (paper)" if sgn > 0 else None)
        ax.axvline(steady_from_s, color="grey", ls="--", lw=0.8, label=f"steady from {steady_from_s:g} s")
        ax.set_title(f"UAV {uid}: consensus error h_{uid} - h_L - d_{uid}")
        ax.set_ylabel("e (m)")
        ax.set_ylim(-1.5 * paper_bound_m, 1.5 * paper_bound_m)
        ax.grid(True, alpha=0.3)
    ax = axes[1, len(followers)] if len(followers) < n else None
    if ax is not None:
        i_id, j_id = close_pair(ref)
        l_min = float(np.min(ref.horizontal_distance(i_id, j_id)))
        for tr in traces:
            ax.plot(tr.t_s, tr.gap(i_id, j_id), color=PLANT_COLOUR.get(tr.plant), lw=1.1, label=tr.label)
        ax.axhline(0.0, color="k", lw=0.6)
        two_r = 2.0 * params.safe_radius_m
        side = "<=" if l_min <= two_r else ">"
        note = "regions overlap: Eq. 13 acts" if l_min <= two_r else "regions never overlap: Eq. 13 idle"
        ax.set_title(f"close pair h{i_id} - h{j_id}: min l {l_min:.1f} m {side} 2r = {two_r:g} m\n({note})",
                     fontsize=9)
        ax.set_ylabel("vertical gap (m)")
        ax.grid(True, alpha=0.3)
    for c in range(n):
        axes[1, c].set_xlabel("t (s)")
    handles, labels = axes[1, 0].get_legend_handles_labels()  # the plants, then the bands
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 6), fontsize=8)
    fig.suptitle("Paper vertical scenario (Sec. VI-A) on three plants, same initial conditions")
    fig.tight_layout(rect=(0.0, 0.05, 1.0, 1.0))
    fig.savefig(path, dpi=110)
    plt.close(fig)
