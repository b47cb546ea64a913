"""Plant benchmark: simulated seconds per wall second for the nominal PhysicsPlant at 1 s steps over WLTC.

    python benchmarks/bench_plant.py [--json] [--repeats 3] [--batch 64]

Measures, in one run and on the same cycle:

* baseline: a plain-numpy road-load loop (per step: the road-load power of Table 1's vehicle from
  speed and acceleration, scalar numpy, and the same with arrays of the batch size);
* the plant, scalar (one vehicle) and batched (``--batch`` vehicles stepped together), driven with a
  fixed power-split request (hold the battery at 0 kW and let the plant pick the mode; the
  batch gets speed traces scaled 0.9..1.1 and requests -10..10 kW so its members differ).

Reports steps per wall second and per CPU second of this process (the "per core" figure: the
machine is shared, wall time includes waiting), best of ``--repeats``, and each figure's ratio to its
baseline. Target (docs/issue #2): >= 50,000 plant steps per CPU second in the batched form.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from phevcal.cycles import load_cycle  # noqa: E402
from phevcal.physics.plant import PhysicsPlant  # noqa: E402
from phevcal.physics.road_load import road_load_power_kw  # noqa: E402
from phevcal.vehicles import load_vehicle  # noqa: E402

TARGET_BATCH_STEPS_PER_CPU_S = 50_000


def _timed(fn, repeats):
    best_wall, best_cpu = np.inf, np.inf
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best_wall, best_cpu


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--cycle", default="wltc")
    ap.add_argument("--backend", default="auto", choices=["auto", "numba", "numpy"])
    args = ap.parse_args(argv)

    veh = load_vehicle("paper_phev")
    cyc = load_cycle(args.cycle)
    v, a = cyc.speed_mps, cyc.accel_mps2()
    n, B = v.size, args.batch
    rd = veh.road
    scale = np.linspace(0.9, 1.1, B)
    vb, ab = v[:, None] * scale[None, :], a[:, None] * scale[None, :]
    preq_b = np.linspace(-10.0, 10.0, B)

    def baseline_scalar():
        s = 0.0
        for k in range(n):
            s += float(road_load_power_kw(veh.mass_kg, rd.crr, rd.cd, rd.frontal_area_m2, v[k], a[k],
                                          inertia_mass_factor=veh.inertia_mass_factor))
        return s

    def baseline_batch():
        s = 0.0
        for k in range(n):
            s += float(road_load_power_kw(veh.mass_kg, rd.crr, rd.cd, rd.frontal_area_m2, vb[k], ab[k],
                                          inertia_mass_factor=veh.inertia_mass_factor).sum())
        return s

    ps = PhysicsPlant(veh, dt_s=1.0, backend=args.backend)
    pb = PhysicsPlant(veh, dt_s=1.0, batch=B, backend=args.backend)
    # warm-up (loads / compiles the numba kernel) outside the timing
    ps.step(10.0, 0.5, 0.0)
    pb.step(np.full(B, 10.0), np.full(B, 0.5), preq_b)
    fuel = {}

    def plant_scalar():
        ps.reset(soc_frac=0.34, coolant_temp_c=90.0, ambient_temp_c=25.0)
        f = 0.0
        for k in range(n):
            f += ps.step(v[k], a[k], 0.0)["fuel_rate_gps"]
        fuel["scalar_l_per_100km"] = f / veh.spec.engine.mvm.fuel_density_gpl / cyc.distance_km * 100

    def plant_batch():
        pb.reset(soc_frac=np.full(B, 0.34), coolant_temp_c=90.0, ambient_temp_c=25.0)
        for k in range(n):
            pb.step(vb[k], ab[k], preq_b)

    res = {}
    for name, fn, steps in (("baseline_road_load_scalar", baseline_scalar, n),
                            ("baseline_road_load_batch", baseline_batch, n * B),
                            ("plant_scalar", plant_scalar, n),
                            ("plant_batch", plant_batch, n * B)):
        wall, cpu = _timed(fn, args.repeats)
        res[name] = {"steps": steps, "wall_s": wall, "cpu_s": cpu, "steps_per_wall_s": steps / wall,
                     "steps_per_cpu_s": steps / cpu}
    # simulated seconds per wall second (dt = 1 s: one step is one simulated second)
    res["plant_scalar"]["simulated_s_per_wall_s"] = res["plant_scalar"]["steps_per_wall_s"]
    res["plant_batch"]["simulated_s_per_wall_s"] = res["plant_batch"]["steps_per_wall_s"]
    res["plant_scalar"]["ratio_to_baseline_cpu"] = (res["plant_scalar"]["steps_per_cpu_s"]
                                                   / res["baseline_road_load_scalar"]["steps_per_cpu_s"])
    res["plant_batch"]["ratio_to_baseline_cpu"] = (res["plant_batch"]["steps_per_cpu_s"]
                                                  / res["baseline_road_load_batch"]["steps_per_cpu_s"])
    out = {
        "cycle": cyc.name, "cycle_steps": n, "dt_s": 1.0, "batch": B, "backend": ps.backend, "repeats": args.repeats,
        "results": res,
        "target_batch_steps_per_cpu_s": TARGET_BATCH_STEPS_PER_CPU_S,
        "target_met": res["plant_batch"]["steps_per_cpu_s"] >= TARGET_BATCH_STEPS_PER_CPU_S,
        "wltc_hold_soc_l_per_100km": fuel.get("scalar_l_per_100km"),
        "machine": {"python": platform.python_version(), "numpy": np.__version__, "cpus": os.cpu_count(),
                    "load_avg": os.getloadavg() if hasattr(os, "getloadavg") else None},
    }
    if args.json:
        sys.stdout.write(json.dumps(out, indent=2) + "\n")
    else:
        print(f"plant benchmark: {cyc.name}, {n} steps of 1 s, batch {B}, backend {ps.backend}, best of {args.repeats}")
        print(f"{'case':28s} {'steps/wall-s':>14s} {'steps/cpu-s':>13s} {'x baseline(cpu)':>16s}")
        for name, r in res.items():
            ratio = r.get("ratio_to_baseline_cpu")
            print(f"{name:28s} {r['steps_per_wall_s']:14,.0f} {r['steps_per_cpu_s']:13,.0f} "
                  f"{'' if ratio is None else f'{ratio:16.3f}'}")
        print(f"simulated s per wall s: scalar {res['plant_scalar']['simulated_s_per_wall_s']:,.0f}, "
              f"batch of {B} {res['plant_batch']['simulated_s_per_wall_s']:,.0f} (summed over the batch)")
        print(f"target >= {TARGET_BATCH_STEPS_PER_CPU_S:,} batched plant steps per CPU second: "
              f"{'met' if out['target_met'] else 'NOT met'}; load average {out['machine']['load_avg']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
