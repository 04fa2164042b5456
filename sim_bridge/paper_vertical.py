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
from onboard.core.vertical_apf import apf_force_on, pair_force_unchecked, total_potential
from zenflock.params import VerticalParams

PAPER_IDS = (1, 2, 3)
PAPER_LEADER = 1
PAPER_H0 = (600.0, 601.2, 598.8)
PAPER_VH0 = (0.0, 0.0, 0.0)
PAPER_OFFSETS = (0.0, 0.0, 0.0)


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
