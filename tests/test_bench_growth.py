"""Cost growth of the bench (zenflock.bench.growth): the power-law fit and the plot.

GIVEN costs made exactly as a N^b WHEN fitted on log-log THEN a and b come back (known
answer, tolerances); GIVEN a bench document THEN its series are read from the keys the bench
writes, a saturated realtime run is not fitted, and the plot writes a PNG.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from zenflock.bench import growth


@pytest.mark.parametrize("a,b", [(0.8, 1.0), (3.1, 2.0), (12.5, 1.37), (0.002, 0.5)])
def test_fit_recovers_an_exact_power_law(a: float, b: float) -> None:
    # GIVEN cost = a N^b at N = 3 .. 1000
    n = np.array([3, 10, 30, 100, 300, 1000], dtype=float)
    # WHEN fitted
    f = growth.fit_power_law(n, a * n ** b)
    # THEN the exponent and the factor are recovered, every point on the line
    assert_allclose(f.b, b, rtol=1e-10)
    assert_allclose(f.a, a, rtol=1e-9)
    assert_allclose(f.r2, 1.0, atol=1e-12)
    assert f.n == 6
    assert_allclose(f.predict(50.0), a * 50.0 ** b, rtol=1e-9)


def test_fit_of_noisy_points_is_near_the_exponent() -> None:
    # GIVEN a quadratic cost with 5 % multiplicative noise (fixed seed)
    rng = np.random.default_rng(7)
    n = np.array([3, 10, 20, 30, 100, 300, 1000], dtype=float)
    cost = 4.0 * n ** 2 * np.exp(rng.normal(0.0, 0.05, n.size))
    # THEN b within 0.05 of 2
    f = growth.fit_power_law(n, cost)
    assert abs(f.b - 2.0) < 0.05 and 0.99 < f.r2 <= 1.0


@pytest.mark.parametrize("n,cost,msg", [
    ([3], [1.0], "2 distinct N"),
    ([3, 3], [1.0, 2.0], "2 distinct N"),
    ([3, 10], [1.0, 0.0], "positive and finite"),
    ([3, 10], [1.0, float("nan")], "positive and finite"),
    ([3, 10, 30], [1.0, 2.0], "one length"),
])
def test_fit_refuses_what_a_log_log_fit_cannot_take(n: list[float], cost: list[float], msg: str) -> None:
    with pytest.raises(ValueError, match=msg):
        growth.fit_power_law(n, cost)


def _doc() -> dict[str, object]:
    """A bench document with the keys the growth series read: lockstep ~ N^1.5, realtime
    agents ~ 0.05 N (the 40-agent run saturated), exact harness ~ N^2, array ~ N^1."""
    def harness(ns: list[int], per_tick_us: object) -> dict[str, object]:
        return {str(n): {"uavs": n, "us_per_uav_tick": per_tick_us(n) / n} for n in ns}  # type: ignore[operator]

    return {
        "lockstep_cpu_ms_per_tick": {"3": 2.0 * 3 ** 1.5, "10": 2.0 * 10 ** 1.5, "30": 2.0 * 30 ** 1.5, "20": None},
        "realtime": {"runs": {
            str(n): {"cpu": {"agents_cores": 0.05 * n, "machine_busy_cores": 0.06 * n, "cores": 2}}
            for n in (5, 10, 20)} | {"40": {"cpu": {"agents_cores": 1.9, "machine_busy_cores": 1.99, "cores": 2}}}},
        "harness": harness([3, 10, 100, 1000], lambda n: 50.0 * n ** 2),
        "harness_array": harness([3, 10, 100, 1000], lambda n: 80.0 * n),
    }


def test_growth_of_a_bench_document_fits_each_series() -> None:
    g = growth.growth(_doc())
    assert list(g) == ["lockstep_cpu_ms_per_tick", "realtime_agents_cores", "harness_exact_us_per_tick",
                       "harness_array_us_per_tick"]
    # THEN the known exponents; the None lockstep figure is skipped
    assert g["lockstep_cpu_ms_per_tick"]["n"] == [3, 10, 30]
    assert_allclose(g["lockstep_cpu_ms_per_tick"]["b"], 1.5, rtol=1e-9)
    assert_allclose(g["harness_exact_us_per_tick"]["b"], 2.0, rtol=1e-9)
    assert_allclose(g["harness_array_us_per_tick"]["b"], 1.0, rtol=1e-9)
    # AND the saturated realtime run is shown, not fitted
    rt = g["realtime_agents_cores"]
    assert rt["n"] == [5, 10, 20] and "40" in rt["excluded"] and "saturated" in rt["excluded"]["40"]["why"]
    assert_allclose(rt["b"], 1.0, rtol=1e-9)


def test_growth_with_too_few_points_says_so() -> None:
    g = growth.growth({"harness": {"3": {"uavs": 3, "us_per_uav_tick": 100.0}}})
    assert "2 distinct N" in g["harness_exact_us_per_tick"]["error"]
    assert g["lockstep_cpu_ms_per_tick"]["points"] == 0 and "b" not in g["lockstep_cpu_ms_per_tick"]


def test_plot_writes_a_png(tmp_path) -> None:
    # GIVEN the growth of a full document and of an empty one (panels without data)
    for name, doc in (("full.png", _doc()), ("empty.png", {})):
        p = growth.plot_growth(growth.growth(doc), tmp_path / "sub" / name)
        # THEN a PNG file is written
        data = p.read_bytes()
        assert p == tmp_path / "sub" / name and data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
