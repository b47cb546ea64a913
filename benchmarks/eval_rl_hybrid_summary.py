"""Markdown tables from the JSON that benchmarks/eval_rl_hybrid.sh writes (one file per step).

    python3 benchmarks/eval_rl_hybrid_summary.py /tmp/h6/out

Trainings: agent, episodes, training wall time (s, as measured by train-agent), env steps, the checkpoint
kept by the validation rule and its validation figures. Evaluations: one row per run (strategy, seed,
disturbance) with final SOC, fuel, SOC-corrected fuel, starts, saving vs RB, ratio to DP, electric
energy, unmet-demand and limit-violation steps; per strategy the mean, sample std, min and max over seeds.
"""
from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path


def _f(x, fmt):
    return "–" if x is None else format(x, fmt)


def _training_files(out: Path) -> list:
    """train-agent outputs (train-*.json, p7-*.json) that are complete JSON with an 'agents' list."""
    files = []
    for p in sorted(out.glob("train-*.json")) + sorted(out.glob("p7-*.json")):
        try:
            if "agents" in json.loads(p.read_text()):
                files.append(p)
        except json.JSONDecodeError:
            continue
    return files


def trainings(out: Path) -> None:
    for p in _training_files(out):
        d = json.loads(p.read_text())
        wall = (out / (p.stem + ".wall_s"))
        print(f"\n### {p.stem}  (command wall time {wall.read_text().strip() if wall.exists() else '?'} s)\n")
        print("| agent | algo | episodes | train wall s | env steps | kept after ep. | val corrected L/100 km | "
              "val max abs ΔSOC | evaluations (ep: val L/100 km, max abs ΔSOC, CS) |")
        print("|---|---|---|---|---|---|---|---|---|")
        for a in d["agents"]:
            sel = a.get("selected") or {}
            ev = "; ".join(f"{e['after_episode']}: {_f(e.get('val_corrected_l_per_100km'), '.3f')}, "
                           f"{_f(e.get('val_max_soc_dev_frac'), '.3f')}, {'y' if e.get('val_charge_sustaining') else 'n'}"
                           for e in a.get("evaluations", []))
            print(f"| {a['name']} | {a['config'].get('algo', 'td3')} | {a['episodes']} | {a['train_wall_s']:.0f} | "
                  f"{a['env_steps']} | {sel.get('after_episode', '–')} | "
                  f"{_f(sel.get('val_corrected_l_per_100km'), '.3f')} | {_f(sel.get('val_max_soc_dev_frac'), '.4f')} | {ev} |")


def curves(out: Path, block: int = 16, min_episodes: int = 0) -> None:
    """Fig. 16 in numbers: mean training-episode return per block of `block` episodes (one lockstep round),
    first 8 blocks; only runs of at least `min_episodes` episodes (64-episode blocks for the 500-episode runs)."""
    print(f"\n### learning curves: mean training return per {block} episodes"
          f"{f' (runs of {min_episodes}+ episodes)' if min_episodes else ''}\n")
    print("| agent | algo | " + " | ".join(f"ep {i * block + 1}-{(i + 1) * block}" for i in range(8)) + " |")
    print("|---|---|" + "---|" * 8)
    for p in _training_files(out):
        d = json.loads(p.read_text())
        for a in d["agents"]:
            r = [c["return"] for c in a["curve"]]
            if len(r) < min_episodes:
                continue
            blocks = [statistics.mean(r[i:i + block]) for i in range(0, len(r), block)][:8]
            print(f"| {a['name']} | {a['config'].get('algo', 'td3')} | "
                  + " | ".join(f"{b:.1f}" for b in blocks) + " |" * (9 - len(blocks)))


def evaluations(out: Path) -> None:
    for p in sorted(out.glob("*eval*.json")):
        try:
            d = json.loads(p.read_text())
        except json.JSONDecodeError:
            continue
        wall = (out / (p.stem + ".wall_s"))
        m = d["meta"]
        print(f"\n### {p.stem}: plant {m['plant'].get('ref')}, {m['cycle']} ({m['distance_km']:.2f} km), "
              f"SOC0 {m['soc0_frac']}, wall {wall.read_text().strip() if wall.exists() else '?'} s\n")
        dist = any(r.get("disturbance_pct") for r in d["results"])
        hdr = ("| strategy | agent | seed | dist % | final SOC | fuel L | L/100 km | corrected L/100 km | starts | "
               "saving vs RB % | ICE fluct. % | fuel change % | kWh/100 km | unmet steps | viol. steps |")
        print(hdr)
        print("|" + "---|" * (hdr.count("|") - 1))
        for r in d["results"]:
            ag = Path(r["agent"]).parent.name if r.get("agent") else ""
            print(f"| {r['strategy']} | {ag} | {_f(r['seed'], 'd') if r['seed'] is not None else '–'} | "
                  f"{_f(r.get('disturbance_pct'), '.0f')} | {r['final_soc_frac']:.4f} | {r['fuel_l']:.3f} | "
                  f"{r['fuel_l_per_100km']:.3f} | {r['corrected_fuel_l_per_100km']:.3f} | {r['engine_starts']} | "
                  f"{_f(r.get('fuel_savings_pct'), '.2f')} | {_f(r.get('ice_power_fluctuation_pct'), '.2f')} | "
                  f"{_f(r.get('fuel_change_pct'), '.2f')} | {r['electric_energy_kwh_per_100km']:.2f} | "
                  f"{r['unmet_demand_steps']} | {r['limit_violation_steps']} |")
        # mean / spread over seeds per (strategy, disturbance)
        groups: dict = {}
        for r in d["results"]:
            if r["seed"] is None:
                continue
            groups.setdefault((r["strategy"], r.get("disturbance_pct") or 0), []).append(r)
        if groups:
            print("\n| strategy | dist % | n | final SOC mean [min, max] | corrected L/100 km mean ± std [min, max] | "
                  "starts mean | ICE fluct. % mean | fuel change % mean |")
            print("|---|---|---|---|---|---|---|---|")
            for (s, dp), rs in groups.items():
                soc = [r["final_soc_frac"] for r in rs]
                c = [r["corrected_fuel_l_per_100km"] for r in rs]
                fl = [r["ice_power_fluctuation_pct"] for r in rs if r.get("ice_power_fluctuation_pct") is not None]
                fc = [r["fuel_change_pct"] for r in rs if r.get("fuel_change_pct") is not None]
                sd = statistics.stdev(c) if len(c) > 1 else 0.0
                print(f"| {s} | {dp:.0f} | {len(rs)} | {statistics.mean(soc):.4f} [{min(soc):.4f}, {max(soc):.4f}] | "
                      f"{statistics.mean(c):.3f} ± {sd:.3f} [{min(c):.3f}, {max(c):.3f}] | "
                      f"{statistics.mean(r['engine_starts'] for r in rs):.1f} | "
                      f"{_f(statistics.mean(fl) if fl else None, '.2f')} | {_f(statistics.mean(fc) if fc else None, '.2f')} |")


if __name__ == "__main__":
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/h6/out")
    trainings(out)
    curves(out)
    curves(out, block=64, min_episodes=256)
    evaluations(out)
