"""ECMS core: the vectorised Hamiltonian minimisation against a brute-force loop, and its physics."""

from __future__ import annotations

import numpy as np

from phevcal.control import analytic
from phevcal.control.ecms import battery_power_grid_kw, ecms_split, hamiltonian_gps


def _brute(veh, v, a, s, lam, grid):
    best = None
    for p in grid:
        c = analytic.evaluate_candidates(veh, v, a, p, s)
        sn = s + c["soc_dot_per_s"]
        if not c["feasible"] or (sn < 0.2 and c["soc_dot_per_s"] < 0) or (sn > 0.8 and c["soc_dot_per_s"] > 0):
            continue
        h = hamiltonian_gps(c["fuel_rate_gps"], c["p_bat_kw"], lam, veh.engine_map.peak_efficiency)
        if best is None or h < best[0] - 1e-12:
            best = (h, float(c["p_bat_kw"]))
    return best


def test_vectorised_split_equals_brute_force():
    veh = analytic.vehicle()
    rng = np.random.default_rng(0)
    b = 40
    v = rng.uniform(0, 30, b)
    a = rng.uniform(-2, 2, b)
    s = rng.uniform(0.21, 0.79, b)
    lam = rng.uniform(0.5, 2.0, b)
    grid = battery_power_grid_kw(veh, 41)
    out = ecms_split(veh, v, a, s, lam, p_bat_grid_kw=grid, candidates=analytic.evaluate_candidates)
    for i in range(b):
        h, p = _brute(veh, v[i], a[i], s[i], lam[i], grid)
        assert np.isclose(out["h_gps"][i], h, rtol=1e-9, atol=1e-12)
        assert np.isclose(out["p_bat_kw"][i], p) or np.isclose(out["h_gps"][i], h)


def test_higher_lambda_means_less_battery_power():
    veh = analytic.vehicle()
    lams = np.linspace(0.5, 2.0, 16)
    out = ecms_split(veh, np.full(16, 15.0), np.full(16, 0.3), np.full(16, 0.5), lams,
                     candidates=analytic.evaluate_candidates)
    assert np.all(np.diff(out["p_bat_kw"]) <= 1e-9)
    assert out["p_bat_kw"][0] > 0 > out["p_bat_kw"][-1]   # cheap battery: discharge; dear: charge


def test_soc_bounds_forbid_discharge_at_minimum():
    veh = analytic.vehicle()
    out = ecms_split(veh, 15.0, 0.3, 0.2, 0.5, candidates=analytic.evaluate_candidates)
    assert out["p_bat_kw"][0] <= 0.0 and out["eng_power_kw"][0] > 0


def test_cycle_candidates_pick_what_the_live_kernel_picks():
    from phevcal.control.ecms import CycleCandidates
    from phevcal.cycles import load_cycle
    from phevcal.evaluate.rollout import cycle_steps
    veh = analytic.vehicle()
    v, a = cycle_steps(load_cycle("nedc"))
    grid = battery_power_grid_kw(veh, 41)
    cc = CycleCandidates(veh, v, a, p_bat_grid_kw=grid, soc_nominal_frac=0.5, candidates=analytic.evaluate_candidates,
                         soc_dot=analytic.soc_dot_per_s, power_feasible=analytic.power_feasible)
    rng = np.random.default_rng(1)
    ks = rng.integers(0, v.size, 50)
    socs = rng.uniform(0.21, 0.79, 50)
    lams = rng.uniform(0.5, 2.0, 50)
    live = ecms_split(veh, v[ks], a[ks], socs, lams, p_bat_grid_kw=grid, candidates=analytic.evaluate_candidates)
    for j, k in enumerate(ks):
        o = cc.split(int(k), socs[j], lams[j])
        assert np.isclose(o["h_gps"][0], live["h_gps"][j]) and o["mode"][0] == live["mode"][j]


def test_ecms_map_picks_what_the_live_kernel_picks_at_its_nodes_and_interpolates_between():
    from phevcal.control.ecms import ECMSMap
    from phevcal.vehicles import load_vehicle
    veh = load_vehicle("paper_phev")
    grid = battery_power_grid_kw(veh, 41)
    mp = ECMSMap(veh, speed_step_mps=1.0, accel_step_mps2=0.25, speed_max_mps=20.0, accel_range_mps2=(-1.0, 1.0),
                 p_bat_grid_kw=grid)
    rng = np.random.default_rng(0)
    for _ in range(25):   # on the nodes the map is the kernel
        v = float(rng.integers(1, 20))
        a = float(rng.choice(mp.a_nodes))
        soc, lam = float(rng.uniform(0.3, 0.4)), float(rng.uniform(0.8, 1.4))
        live = ecms_split(veh, v, a, soc, lam, p_bat_grid_kw=grid)
        m = mp.split(v, a, soc, lam)
        assert m["index"] == int(live["index"][0]) and m["mode"] == int(live["mode"][0])
        assert abs(m["fuel_rate_gps"] - float(live["fuel_rate_gps"][0])) < 1e-5
    # between nodes: the fuel of each candidate is the bilinear blend of its four nodes
    m = mp.split(10.5, 0.125, 0.34, 1.1)
    k = m["index"]
    i, j = 10, int(round((0.0 - mp.a_nodes[0]) / 0.25))
    blend = 0.25 * (mp.fuel[i, j, k] + mp.fuel[i, j + 1, k] + mp.fuel[i + 1, j, k] + mp.fuel[i + 1, j + 1, k])
    assert abs(m["fuel_rate_gps"] - blend) < 1e-9
