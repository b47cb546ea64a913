"""Control benchmarks (issue #6), each beside a baseline measured in the same run.

1. ECMS decision time per step on the paper's vehicle (target < 1 ms; the ECU has 10 ms):
   live kernel (``ecms_split``, one state), known-route table (``CycleCandidates.split``), the
   ECU-style map (``ECMSMap``: candidates precomputed over a speed x acceleration grid, with the
   fraction of decisions that pick the same candidate as the exact table), and a batch of 64 states
   per call -- against a plain Python loop over the candidates (baseline).
2. DP on WLTC at 0.1 % SOC resolution: numba kernel (with and without candidate compaction) beside
   the plain-numpy reference of the same recursion; state-control evaluations per second.
3. RL training throughput (environment steps/s) with stable-baselines3 TD3: its default loop
   (one env, 1 s decisions, one update per step) beside the batched lockstep env (B envs on one
   batched plant, one update round per vector step), same network and batch size, same run.

Run:  OMP_NUM_THREADS=1 python benchmarks/bench_control.py [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def bench_ecms(h, v, a, n=200):
    from phevcal.control.ecms import battery_power_grid_kw, ecms_split, hamiltonian_gps
    from phevcal.physics.quasi_static import evaluate_candidates
    veh = h.veh
    grid = battery_power_grid_kw(veh)
    idx = np.linspace(10, v.size - 10, n).astype(int)
    ecms_split(veh, v[idx[0]], a[idx[0]], 0.34, 1.1, p_bat_grid_kw=grid)
    t = time.perf_counter()
    for k in idx:
        ecms_split(veh, v[k], a[k], 0.34, 1.1, p_bat_grid_kw=grid)
    live = (time.perf_counter() - t) / n
    cc = h.cycle_candidates(v, a, p_bat_grid_kw=grid)
    t = time.perf_counter()
    for k in idx:
        cc.split(int(k), 0.34, 1.1)
    table = (time.perf_counter() - t) / n
    b = 64
    t = time.perf_counter()
    for k in idx[:50]:
        ecms_split(veh, np.full(b, v[k]), np.full(b, a[k]), np.full(b, 0.34), np.linspace(0.5, 2, b), p_bat_grid_kw=grid)
    batched = (time.perf_counter() - t) / (50 * b)
    # ECU-style map (control.ecms.ECMSMap): candidates precomputed over a (speed, accel) grid, bilinear
    from phevcal.control.ecms import ECMSMap
    t = time.perf_counter()
    mp = ECMSMap(veh, p_bat_grid_kw=grid)
    map_build = time.perf_counter() - t
    mp.split(v[idx[0]], a[idx[0]], 0.34, 1.1)
    t = time.perf_counter()
    for k in idx:
        mp.split(v[k], a[k], 0.34, 1.1)
    map_ms = (time.perf_counter() - t) / n
    same = np.mean([mp.split(v[k], a[k], 0.34, 1.1)["index"] == int(cc.split(int(k), 0.34, 1.1)["index"][0])
                    for k in idx])
    # baseline: the same minimisation as a Python loop over the candidates (one kernel call each)
    m = 10
    t = time.perf_counter()
    for k in idx[:m]:
        best = np.inf
        for p in grid:
            c = evaluate_candidates(veh, v[k], a[k], p, 0.34)
            if c["feasible"]:
                best = min(best, float(hamiltonian_gps(c["fuel_rate_gps"], c["p_bat_kw"], 1.1, 0.393)))
    loop = (time.perf_counter() - t) / m
    return {"candidates": int(grid.size), "live_ms_per_decision": live * 1e3, "table_ms_per_decision": table * 1e3,
            "batched64_ms_per_state": batched * 1e3, "python_loop_ms_per_decision": loop * 1e3,
            "speedup_live_vs_loop": loop / live, "target_ms": 1.0, "map_ms_per_decision": map_ms * 1e3,
            "map_build_s": map_build, "map_same_pick_frac": float(same), "speedup_map_vs_loop": loop / map_ms}


def bench_dp(h, v, a, quick=False):
    from phevcal.control import dp
    prep = dp.prepare(h.veh, v, a, soc_nominal_frac=0.34, n_controls=161)
    out = {"steps": int(v.size), "controls": 161, "soc_step_frac": 0.001}
    dp.solve(h.veh, v[:50], a[:50], soc_step_frac=0.01)  # JIT warm-up (cached on disk after the first run)
    res = {}
    for label, kernel, compact in (("numba_compact", "numba", True), ("numba_full", "numba", False),
                                   ("numpy_full", "numpy", False)):
        if quick and kernel == "numpy":
            sub = {k: (val[:300] if isinstance(val, np.ndarray) and val.ndim == 2 else val) for k, val in prep.items()}
            sol = dp.solve(h.veh, v[:300], a[:300], prepared=sub, kernel=kernel, compact=compact)
            scale = v.size / 300
        else:
            sol = dp.solve(h.veh, v, a, prepared=prep, kernel=kernel, compact=compact)
            scale = 1.0
        n_soc = sol.soc_grid.size
        res[label] = {"wall_s": sol.wall_s * scale, "fuel_g": sol.fuel_from(0.34) if scale == 1 else None,
                      "soc_points": n_soc}
        res[label]["state_control_evals_per_s"] = v.size * n_soc * 161 / (sol.wall_s * scale)
    out.update(res)
    out["speedup_numba_full_vs_numpy"] = res["numpy_full"]["wall_s"] / res["numba_full"]["wall_s"]
    out["speedup_numba_compact_vs_numpy"] = res["numpy_full"]["wall_s"] / res["numba_compact"]["wall_s"]
    out["note"] = ("evals/s counts the full grid (T x SOC points x 161 controls) for every variant, so the compact "
                   "kernel's figure includes the candidates it skips as duplicates")
    return out


def bench_rl(h, quick=False):
    import torch
    from stable_baselines3 import TD3

    from phevcal.cycles import load_cycle
    from phevcal.env.agents import NET_ARCH, make_env, make_vec_env, TrainConfig
    torch.set_num_threads(1)
    n_steps = 150 if quick else 400
    pk = {"net_arch": {"pi": NET_ARCH, "qf": NET_ARCH}}
    common = dict(learning_rate=1e-4, batch_size=256, gamma=0.995, tau=0.005, policy_delay=4, target_noise_clip=0.5,
                  policy_kwargs=pk, device="cpu", seed=0, learning_starts=50, buffer_size=100_000)
    env = make_env("rl-ecms", h, "nedc", tau=3.0, decision_s=1.0)
    m = TD3("MlpPolicy", env, train_freq=1, gradient_steps=1, **common)
    m.learn(60)
    t = time.perf_counter()
    m.learn(n_steps, reset_num_timesteps=False)
    default_sps = n_steps / (time.perf_counter() - t)
    out = {"sb3_default_loop": {"env_steps_per_s": default_sps, "decision_s": 1.0, "updates_per_env_step": 1.0}}
    ep_steps = load_cycle("nedc").n_samples - 1
    out["sb3_default_loop"]["est_500_nedc_episodes_min"] = 500 * ep_steps / default_sps / 60
    for b in (16,):
        cfg = TrainConfig(cycle="nedc", n_envs=b, decision_s=1.0, tau=3.0)
        venv = make_vec_env(cfg, h)
        mb = TD3("MlpPolicy", venv, train_freq=1, gradient_steps=1, **common)
        mb.learn(60 * b)
        t = time.perf_counter()
        mb.learn(n_steps * b // 4, reset_num_timesteps=False)
        sps = (n_steps * b // 4) / (time.perf_counter() - t)
        out[f"batched_{b}"] = {"env_steps_per_s": sps, "decision_s": 1.0, "updates_per_env_step": 1.0 / b,
                               "speedup_vs_default": sps / default_sps,
                               "est_500_nedc_episodes_min": 500 * ep_steps / sps / 60}
        # raw environment stepping (no learning), both forms
        venv.reset()
        t = time.perf_counter()
        for _ in range(100):
            venv.step_async(np.full((b, 1), 1.1, np.float32))
            venv.step_wait()
        out[f"batched_{b}"]["raw_env_steps_per_s"] = 100 * b / (time.perf_counter() - t)
    env.reset()
    t = time.perf_counter()
    for _ in range(100):
        _, _, term, _, _ = env.step(np.array([1.1], np.float32))
        if term:
            env.reset()
    out["sb3_default_loop"]["raw_env_steps_per_s"] = 100 / (time.perf_counter() - t)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--only", choices=("ecms", "dp", "rl"), default=None)
    args = ap.parse_args()
    from phevcal.cycles import load_cycle
    from phevcal.evaluate.plants import load_plant
    from phevcal.evaluate.rollout import cycle_steps
    h = load_plant("physics")
    v, a = cycle_steps(load_cycle("wltc"))
    res = {}
    if args.only in (None, "ecms"):
        res["ecms"] = bench_ecms(h, v, a, n=60 if args.quick else 200)
    if args.only in (None, "dp"):
        res["dp"] = bench_dp(h, v, a, quick=args.quick)
    if args.only in (None, "rl"):
        res["rl"] = bench_rl(h, quick=args.quick)
    print(json.dumps(res, indent=2) if args.json else "\n".join(f"{k}: {json.dumps(v, indent=1)}" for k, v in res.items()))


if __name__ == "__main__":
    main()
