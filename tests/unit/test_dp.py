"""DP: numba kernel equals the numpy reference; DP is no worse than any charge-sustaining constant-λ
ECMS on its own representation; the closed-loop policy reaches the final-SOC target."""

from __future__ import annotations

import numpy as np

from phevcal.control import analytic, dp
from phevcal.control.ecms import battery_power_grid_kw, ecms_split
from phevcal.cycles import load_cycle


def _trace(n=400):
    c = load_cycle("nedc")
    v = c.speed_mps[: n + 1]
    return 0.5 * (v[1:] + v[:-1]), np.diff(v)


def _solve(kernel="numba", step=0.002):
    veh = analytic.vehicle()
    v, a = _trace()
    return dp.solve(veh, v, a, soc0_frac=0.5, soc_step_frac=step, n_controls=41,
                    candidates=analytic.evaluate_candidates, soc_dot=analytic.soc_dot_per_s, kernel=kernel,
                    soc_bounds=(0.45, 0.55))


def test_numba_kernel_equals_numpy_reference():
    a = _solve("numba")
    b = _solve("numpy")
    assert np.allclose(a.value_g, b.value_g, rtol=1e-10, atol=1e-9)


def test_dp_beats_constant_lambda_ecms_and_holds_final_soc():
    veh = analytic.vehicle()
    sol = _solve()
    fuel_dp, socs = sol.rollout_quasi_static(0.5)
    assert socs[-1] >= 0.5 - 0.002
    v, a = _trace()
    grid = battery_power_grid_kw(veh, 41)
    # constant-lambda ECMS, batched over lambdas, on the same representation
    lams = np.linspace(0.5, 2.0, 61)
    s = np.full(lams.size, 0.5)
    fuel = np.zeros(lams.size)
    for k in range(v.size):
        o = ecms_split(veh, np.full(lams.size, v[k]), np.full(lams.size, a[k]), s, lams, p_bat_grid_kw=grid,
                       candidates=analytic.evaluate_candidates, soc_bounds=(0.45, 0.55))
        fuel += o["fuel_rate_gps"]
        s = s + o["soc_dot_per_s"]
    sustaining = s >= 0.5 - 0.002
    assert sustaining.any()
    assert fuel_dp <= fuel[sustaining].min() * 1.005


def _solve_onoff(start):
    veh = analytic.vehicle()
    v, a = _trace()
    return dp.solve(veh, v, a, soc0_frac=0.5, soc_step_frac=0.002, n_controls=41,
                    candidates=analytic.evaluate_candidates, soc_dot=analytic.soc_dot_per_s,
                    soc_bounds=(0.45, 0.55), start_cost_g=start)


def test_engine_state_dp_with_zero_start_cost_is_the_soc_only_dp():
    one = _solve()
    two = _solve_onoff(0.0)
    assert two.value_g.shape == (one.value_g.shape[0], 2, one.value_g.shape[1])
    assert np.allclose(two.value_g[:, 0], one.value_g, rtol=1e-10, atol=1e-9)
    assert np.allclose(two.value_g[:, 1], one.value_g, rtol=1e-10, atol=1e-9)


def test_start_cost_cuts_engine_starts_and_is_charged_once_per_start():
    free = _solve_onoff(0.0)
    dear = _solve_onoff(5.0)
    f0, s0 = free.rollout_quasi_static(0.5)
    f1, s1 = dear.rollout_quasi_static(0.5)
    assert dear.starts_quasi_static < free.starts_quasi_static
    assert s1[-1] >= 0.5 - 0.002
    # the objective with the start charge is optimal: the charged cost of the start-cost policy is no more
    # than the free policy's fuel plus its starts charged (within the interpolation error of the grid)
    assert f1 + 5.0 * dear.starts_quasi_static <= f0 + 5.0 * free.starts_quasi_static + 1.0
    # from engine-off the cost to go of the first step carries at most one start more than from engine-on
    assert np.all(dear.value_g[0, 0] - dear.value_g[0, 1] <= 5.0 + 1e-6)
