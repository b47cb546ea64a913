"""A-ECMS: the PI equivalence-factor law and the documented grid search."""

from __future__ import annotations

import numpy as np
import pytest

from phevcal.control import analytic
from phevcal.control.aecms import PILambda, tune
from phevcal.control.ecms import CycleCandidates
from phevcal.cycles import load_cycle
from phevcal.evaluate.compare import simulate_ecms_batch
from phevcal.evaluate.rollout import cycle_steps


def test_pi_law_values_clip_and_anti_windup():
    pi = PILambda(1.0, 5.0, 0.1, soc_ref_frac=0.34, dt_s=1.0)
    lam = pi(0.33)                                # e = 0.01: 1 + 0.05 + 0.1 * 0.01
    assert lam[0] == pytest.approx(1.0 + 5 * 0.01 + 0.1 * 0.01)
    pi.reset()
    for _ in range(1000):                         # a large deficit saturates at 2; the integral stops growing
        lam = pi(0.10)
    assert lam[0] == 2.0
    integ = pi.integral.copy()
    pi(0.10)
    assert np.array_equal(pi.integral, integ)
    assert pi(0.60)[0] < 2.0                      # recovers at once when the error changes sign


def test_grid_search_over_paper_ranges_and_ranges_enforced():
    veh = analytic.vehicle()
    v, a = cycle_steps(load_cycle("nedc"))
    v, a = v[:400], a[:400]
    cc = CycleCandidates(veh, v, a, p_bat_grid_kw=np.linspace(-60, 60, 41), soc_nominal_frac=0.5,
                         candidates=analytic.evaluate_candidates, soc_dot=analytic.soc_dot_per_s,
                         power_feasible=analytic.power_feasible)

    def sim(ctrl, soc0):
        return simulate_ecms_batch(ctrl, v, a, soc0, ctrl.pi.lam0.size)

    def score(f, s):
        return f + (0.5 - s) * 6443.0
    res = tune(veh, v, a, soc0_frac=0.5, soc_ref_frac=0.5, simulate=sim, score=score, cycle_candidates=cc,
               n_lam0=4, kp_values=[2, 15], ki_values=[0.05, 0.5])
    assert res["n_configs"] == 16 and len(res["table"]) == 16
    best = min((r for r in res["table"] if r["admissible"]), key=lambda r: r["corrected_fuel_g"])
    assert (best["lam0"], best["kp"], best["ki"]) == (res["lam0"], res["kp"], res["ki"])
    with pytest.raises(ValueError, match="range"):
        tune(veh, v, a, soc0_frac=0.5, soc_ref_frac=0.5, simulate=sim, score=score, kp_values=[1.0])
