"""DP on the paper's vehicle (physics quasi-static kernel): grid resolution, final SOC, and the
DP-consistent constant lambda inside the RL action range."""

from __future__ import annotations

import numpy as np
import pytest

from phevcal.control import dp
from phevcal.cycles import load_cycle
from phevcal.evaluate.compare import optimal_constant_lambda
from phevcal.evaluate.plants import load_plant
from phevcal.evaluate.rollout import cycle_steps


@pytest.fixture(scope="module")
def nedc():
    h = load_plant("physics")
    v, a = cycle_steps(load_cycle("nedc"))
    return h, v, a


def test_halving_soc_step_changes_fuel_by_less_than_half_a_percent(nedc):
    h, v, a = nedc
    prep = dp.prepare(h.veh, v, a, soc_nominal_frac=0.34, n_controls=161)
    fuels = []
    for step in (0.002, 0.001):
        sol = dp.solve(h.veh, v, a, prepared=prep, soc_step_frac=step, soc0_frac=0.34)
        f, socs = sol.rollout_quasi_static(0.34)
        assert socs[-1] >= 0.34 - 1e-3          # final-SOC constraint held by the replayed policy
        assert np.all(socs >= 0.1) and np.all(socs <= 0.95)
        fuels.append(f)
    assert abs(fuels[1] / fuels[0] - 1.0) < 0.005


def test_dp_consistent_constant_lambda_in_action_range(nedc):
    h, v, a = nedc
    cc = h.cycle_candidates(v, a, soc_nominal_frac=0.34)
    oc = optimal_constant_lambda(h.veh, v, a, soc0_frac=0.34, soc_target_frac=0.34, cycle_candidates=cc)
    assert oc["bracketed"] and 0.5 <= oc["lambda"] <= 2.0
    assert abs(oc["final_soc_frac"] - 0.34) < 0.01
