"""DP with an engine-start cost (control README, "Engine starts"): for a range of per-start charges, the
quasi-static optimum's fuel and starts, and the policy replayed in closed loop on the physics plant
(final SOC, fuel, SOC-corrected L/100 km, starts, limit violations).

Run:  OMP_NUM_THREADS=1 python benchmarks/eval_dp_starts.py [CYCLE] [--json]
"""

from __future__ import annotations

import json
import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def main():
    from phevcal.control import dp
    from phevcal.control.strategies import DPController
    from phevcal.cycles import load_cycle
    from phevcal.evaluate.compare import _record, scoring_for
    from phevcal.evaluate.plants import load_plant
    from phevcal.evaluate.rollout import cycle_steps, rollout
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    cyc = args[0] if args else "wltc"
    h = load_plant("physics")
    v, a = cycle_steps(load_cycle(cyc))
    sc = scoring_for(h.veh, 0.34)
    prep = dp.prepare(h.veh, v, a, soc_nominal_frac=0.34, n_controls=161)
    rows = []
    for c in [None, 0.0, dp.start_cost_g(h.veh), 0.5, 1.0, 2.0, 4.0]:
        sol = dp.solve(h.veh, v, a, soc0_frac=0.34, soc_target_frac=0.34, prepared=prep, start_cost_g=c)
        fq, _ = sol.rollout_quasi_static(0.34)
        tr = rollout(h.make(1.0), DPController(sol), v, a, soc0_frac=0.34)
        r = _record("dp", cyc, None, tr, dt_s=1.0, distance_km=float(np.sum(v)) / 1000, sc=sc)
        rows.append({"start_cost_g": c, "kernel_wall_s": sol.wall_s, "quasi_static_fuel_g": fq,
                     "quasi_static_starts": sol.starts_quasi_static, "final_soc_frac": r["final_soc_frac"],
                     "fuel_g": r["fuel_g"], "corrected_fuel_l_per_100km": r["corrected_fuel_l_per_100km"],
                     "engine_starts": r["engine_starts"], "limit_violation_steps": r["limit_violation_steps"]})
        if "--json" not in sys.argv:
            x = rows[-1]
            print(f"start cost {c}: quasi-static {fq:.1f} g, {x['quasi_static_starts']} starts; plant SOC "
                  f"{x['final_soc_frac']:.4f}, {x['fuel_g']:.1f} g, {x['corrected_fuel_l_per_100km']:.3f} L/100 km "
                  f"corrected, {x['engine_starts']} starts, {x['limit_violation_steps']} violations", flush=True)
    if "--json" in sys.argv:
        print(json.dumps({"cycle": cyc, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
